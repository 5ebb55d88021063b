"""Play agents: they choose one action per environment and step, from a seeded generator.

Every agent has ``act(obs, new_episode)``; actions are indices into the game's minimal action
set. The scripted agents ignore the frames; ``policy`` plays a trained ``navlab-rl`` run.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from navlab.rl.policy import RunPolicy


class Agent(Protocol):
    """What the recorder asks of an agent."""

    def act(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
        """Returns (num_envs,) int64 actions.

        Args:
            obs: (num_envs, 84, 84) uint8, each env's current frame.
            new_episode: (num_envs,) bool, the frame starts an episode.
        """
        ...


class RandomAgent:
    """Uniform over the minimal action set.

    Args:
        action_names: ALE names of the minimal action set, e.g. ``["NOOP", "FIRE", ...]``.
        num_envs: environments acted for at once.
        rng: the generator behind every choice.
    """

    def __init__(self, action_names: Sequence[str], num_envs: int, rng: np.random.Generator):
        self.num_actions, self.num_envs, self.rng = len(action_names), num_envs, rng

    def act(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
        """Returns (num_envs,) int64 actions; ``obs`` is unused (see ``Agent.act``)."""
        return self.rng.integers(0, self.num_actions, size=self.num_envs)


class StickyFireAgent(RandomAgent):
    """Random play that holds actions and favours firing, so shooters score.

    Each step, with probability ``repeat_prob`` it repeats its previous action (never across an
    episode start); otherwise it draws a fresh one, uniformly from the actions containing FIRE
    with probability ``fire_prob`` and uniformly from all actions otherwise. Games without a FIRE
    action get plain sticky random play.

    Args:
        action_names: ALE names of the minimal action set.
        num_envs: environments acted for at once.
        rng: the generator behind every choice.
        repeat_prob: chance of repeating the previous action.
        fire_prob: chance that a fresh action is drawn among the FIRE actions.
    """

    def __init__(
        self,
        action_names: Sequence[str],
        num_envs: int,
        rng: np.random.Generator,
        *,
        repeat_prob: float = 0.75,
        fire_prob: float = 0.5,
    ):
        super().__init__(action_names, num_envs, rng)
        fire = [i for i, name in enumerate(action_names) if "FIRE" in name]
        self.fire_actions = np.array(fire or range(len(action_names)), dtype=np.int64)
        self.repeat_prob, self.fire_prob = repeat_prob, fire_prob
        self.previous = np.zeros(num_envs, dtype=np.int64)

    def act(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
        """Returns (num_envs,) int64 actions; ``obs`` is unused (see ``Agent.act``)."""
        n = self.num_envs
        uniform = self.rng.integers(0, self.num_actions, size=n)
        fire = self.fire_actions[self.rng.integers(0, len(self.fire_actions), size=n)]
        fresh = np.where(self.rng.random(n) < self.fire_prob, fire, uniform)
        repeat = (self.rng.random(n) < self.repeat_prob) & ~new_episode
        self.previous = np.where(repeat, self.previous, fresh)
        return self.previous


def policy_agent(
    action_names: Sequence[str],
    num_envs: int,
    rng: np.random.Generator,
    *,
    policy: RunPolicy | str | os.PathLike,
    epsilon: float = 0.05,
) -> Agent:
    """The ``policy`` agent: a trained ``navlab-rl`` run (``navlab.rl.policy.PolicyAgent``).

    Args:
        action_names: ALE names of the minimal action set.
        num_envs: environments acted for at once.
        rng: the generator behind every choice.
        policy: the run directory (or its checkpoint), or a ``navlab.rl.policy.RunPolicy``.
        epsilon: probability of a uniform action instead of the policy's.
    """
    # Imported on use: navlab.rl imports this package, and torch is only needed here.
    from navlab.rl.policy import PolicyAgent

    return PolicyAgent(action_names, num_envs, rng, policy=policy, epsilon=epsilon)


AGENTS = {"random": RandomAgent, "sticky_fire": StickyFireAgent, "policy": policy_agent}
