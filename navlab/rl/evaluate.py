"""Deterministic evaluation of a PPO checkpoint: N finished games, their raw returns, a JSON."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from navlab.rl.networks import rebuild_actor
from navlab.storage.atomic import atomic_write_json


def evaluate_policy(
    env: EnvBase,
    actor: torch.nn.Module,
    *,
    episodes: int,
    max_steps: int = 100_000,
    allow_partial: bool = False,
) -> list[float]:
    """Plays the actor's deterministic action until ``episodes`` games have ended.

    The deterministic action is the distribution's ``deterministic_sample``: the most likely
    action of a ``Categorical`` policy; for a continuous (tanh-squashed Gaussian) one the
    tanh of the Gaussian's mean, scaled into the bounds (the squashed distribution's median,
    which for a wide Gaussian is not its mode).

    Args:
        env: a batched env (with the FrozenEncoder transform, or the pixel stacks of an
            end-to-end actor) reporting ``episode_reward`` and ``episode_done``; it is reset
            first.
        actor: the policy, as built by ``make_heads``.
        episodes: games to finish.
        max_steps: batched steps after which evaluation gives up (a policy that never ends a game).
        allow_partial: when ``max_steps`` runs out, return the games that ended (maybe none)
            instead of raising.

    Returns:
        The raw returns of the first ``episodes`` games to end.

    Raises:
        RuntimeError: fewer than ``episodes`` games ended in ``max_steps`` steps and
            ``allow_partial`` is False.
    """
    if episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    returns: list[float] = []
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        for _ in range(max_steps):
            stepped, td = env.step_and_maybe_reset(actor(td))
            done = stepped["next", "episode_done"].reshape(-1)
            returns += stepped["next", "episode_reward"].reshape(-1)[done].tolist()
            if len(returns) >= episodes:
                return returns[:episodes]
    if allow_partial:
        return returns
    raise RuntimeError(
        f"evaluation: only {len(returns)} of {episodes} games ended in {max_steps} steps"
    )


def evaluate_checkpoint(
    checkpoint: str | Path, env: EnvBase, out: str | Path, *, episodes: int = 10
) -> dict:
    """Loads the policy of a ``navlab-rl`` checkpoint, evaluates it and writes ``out`` (JSON).

    Args:
        checkpoint: a ``checkpoints/last.pt``.
        env: the env the run trained on (another seed): with the FrozenEncoder transform for
            a frozen-encoder run, the raw pixel stacks for an end-to-end (``encoder=e2e``) one;
            its action spec must be the one the checkpoint records.
        out: the JSON file to write.
        episodes: games to finish.

    Returns:
        ``{"checkpoint", "frames", "episodes", "returns", "mean", "std"}`` as written.
    """
    state = torch.load(checkpoint, weights_only=True)
    actor = rebuild_actor(state, env, source=str(checkpoint))
    returns = evaluate_policy(env, actor, episodes=episodes)
    result = {
        "checkpoint": str(checkpoint),
        "frames": int(state["frames"]),
        "episodes": episodes,
        "returns": returns,
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
    }
    atomic_write_json(out, result)
    return result
