"""Trained ``navlab-rl`` policies: ``load_actor`` for any env, and the recorder's play agent.

``load_actor`` rebuilds a run's policy (Categorical or continuous, frozen-encoder or end to
end) for an env the caller builds like the run's. The rest serves the Atari recorder
(``navlab-data data.agent=policy``), whose games have Categorical actions.

A run directory holds ``config.yaml`` (the resolved ``navlab-rl`` config) and
``checkpoints/last.pt``. ``load_policy`` rebuilds what the policy saw in training: the frozen
encoder named by ``encoder.artifact`` over stacks of ``env.frame_stack`` grey frames, and the
last ``env.embedding_stack`` embeddings concatenated into the policy head that ``make_heads``
builds. ``PolicyAgent`` feeds it the recorder's single frames and keeps both stacks per env,
reset at each episode start as in training.

Two differences from the training env remain: the recorder does not press FIRE at reset, and it
never ends an episode at a life loss, so a run trained with ``env.episodic_life`` keeps its
embedding stack across lives here.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from torch import nn
from torchrl.envs import EnvBase, TransformedEnv
from torchrl.modules import ProbabilisticActor

from navlab.encoders import load_encoder
from navlab.envs.atari.record import FRAME_SHAPE
from navlab.rl.atari_vector_env import BatchedAtariEnv
from navlab.rl.envs import make_env
from navlab.rl.frozen_encoder import FrozenEncoder
from navlab.rl.networks import rebuild_actor
from navlab.rl.ppo import LAST_CHECKPOINT
from navlab.storage.atomic import sha256_file

RUN_CONFIG = "config.yaml"
RUN_MANIFEST = "manifest.json"  # written by navlab-rl; its inputs.encoder is the artifact's hash


@dataclass(frozen=True)
class RunPolicy:
    """The frozen pieces of a ``navlab-rl`` run (see ``load_policy``).

    Args:
        run_dir: the run directory.
        checkpoint: the checkpoint the head came from.
        checkpoint_sha256: its SHA-256.
        encoder_path: the encoder artifact.
        encoder_sha256: its SHA-256.
        frames: env steps the policy trained for (the checkpoint's counter).
        game: the ALE game it trained on, e.g. ``"SpaceInvaders"``.
        action_names: that game's minimal action set, which the head's outputs index.
        frame_stack: grey frames per encoder input (its ``in_channels``).
        embedding_stack: embeddings concatenated into the head's input.
        encoder: the frozen encoder, (N, frame_stack, 84, 84) float in [0, 1] -> (N, D).
        actor: the policy as ``make_heads`` builds it, reading ``embedding``
            (N, embedding_stack * D); frozen.
    """

    run_dir: Path
    checkpoint: Path
    checkpoint_sha256: str
    encoder_path: Path
    encoder_sha256: str
    frames: int
    game: str
    action_names: list[str]
    frame_stack: int
    embedding_stack: int
    encoder: nn.Module
    actor: ProbabilisticActor


def _run_paths(run: Path) -> tuple[Path, Path]:
    """(run directory, checkpoint) for a run directory or a checkpoint file inside one."""
    if run.is_file():  # <run>/checkpoints/<name>.pt
        return run.parent.parent, run
    if not run.is_dir():
        raise FileNotFoundError(f"policy: no navlab-rl run directory or checkpoint at {run}")
    checkpoint = run / LAST_CHECKPOINT
    if not checkpoint.is_file():
        raise FileNotFoundError(
            f"policy: {run} has no checkpoint {LAST_CHECKPOINT} (not a navlab-rl run directory, "
            "or the run has not saved one yet)"
        )
    return run, checkpoint


def _load_state(checkpoint: Path) -> dict:
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or "policy" not in state:
        raise ValueError(f"{checkpoint}: no 'policy' entry (not a navlab-rl checkpoint)")
    return state


def load_actor(run: str | os.PathLike, env: EnvBase) -> ProbabilisticActor:
    """Loads the policy of a ``navlab-rl`` run for ``env``, frozen, on the CPU.

    Under ``ExplorationType.DETERMINISTIC`` (``torchrl.envs.utils.set_exploration_type``) it
    acts deterministically: the most likely action, or for a continuous policy the tanh of
    its Gaussian mean scaled into the bounds; otherwise it samples.

    Args:
        run: the run directory, or a checkpoint in its ``checkpoints/`` folder.
        env: an env like the run's (its specs size the heads): with the ``FrozenEncoder``
            transform for a frozen-encoder run, the raw observations for an end-to-end one.

    Raises:
        FileNotFoundError: no checkpoint where expected.
        ValueError: not a navlab-rl checkpoint, another action space than ``env``'s, or
            weights that do not fit the heads ``env`` sizes.
    """
    _, checkpoint = _run_paths(Path(run).resolve())
    state = _load_state(checkpoint)
    try:
        actor = rebuild_actor(state, env, source=str(checkpoint))
    except RuntimeError as exc:
        reason = " ".join(str(exc).split())
        raise ValueError(
            f"{checkpoint}: the policy does not fit the env's specs: {reason}"
        ) from None
    return actor.requires_grad_(False).eval()


def load_policy(run: str | os.PathLike) -> RunPolicy:
    """Loads a ``navlab-rl`` run with a frozen encoder as a play policy, on the CPU.

    Args:
        run: the run directory, or a checkpoint in its ``checkpoints/`` folder.

    Returns:
        The run's frozen encoder and policy head with their provenance.

    Raises:
        FileNotFoundError: no checkpoint, ``config.yaml`` or encoder artifact where expected.
        ValueError: the run has no frozen encoder (an end-to-end run), its config lacks a key,
            the artifact changed since the run trained on it, the encoder does not take the
            run's frames, or the checkpoint's head does not fit the run's game and encoder.
    """
    run_dir, checkpoint = _run_paths(Path(run).resolve())
    config = run_dir / RUN_CONFIG
    if not config.is_file():
        raise FileNotFoundError(f"policy: {run_dir} has no {RUN_CONFIG} (not a navlab-rl run)")
    cfg = OmegaConf.load(config)
    keys = ("env.game", "env.frame_stack", "env.embedding_stack")
    values = [OmegaConf.select(cfg, key) for key in keys]
    if None in values:
        raise ValueError(f"{config}: expected {list(keys)}, missing {keys[values.index(None)]}")
    game, frame_stack, embedding_stack = values
    artifact = OmegaConf.select(cfg, "encoder.artifact")
    if artifact is None:
        raise ValueError(
            f"policy: run {run_dir} has no encoder.artifact (an end-to-end run?); the policy "
            "agent plays navlab-rl runs with a frozen encoder artifact only"
        )
    artifact = Path(artifact)
    if not artifact.is_file():
        raise FileNotFoundError(f"{config}: encoder.artifact {artifact} is not a file")
    encoder_sha256 = sha256_file(artifact)
    manifest = run_dir / RUN_MANIFEST
    trained_on = (
        json.loads(manifest.read_text()).get("inputs", {}).get("encoder")
        if manifest.is_file()
        else None
    )
    if trained_on not in (None, encoder_sha256):
        raise ValueError(
            f"policy: encoder artifact {artifact} changed since run {run_dir} trained on it "
            f"(sha256 {trained_on} in {RUN_MANIFEST}, {encoder_sha256} now)"
        )
    state = _load_state(checkpoint)
    encoder = load_encoder(artifact)
    # The run's own env gives the specs (action count, embedding width) the head was built
    # with, and FrozenEncoder checks that the encoder takes its frames.
    base = make_env(game, num_envs=1, frame_stack=frame_stack)
    try:
        if not isinstance(base, BatchedAtariEnv):
            raise ValueError(f"{config}: env.game {game!r} is not an ALE game")
        env = TransformedEnv(base, FrozenEncoder(encoder, num_stack=embedding_stack))
        width = env.observation_spec["embedding"].shape[-1]
        game, action_names = base.game, list(base.action_names)
        try:
            actor = rebuild_actor(state, env, source=str(checkpoint))
        except RuntimeError as exc:
            reason = " ".join(str(exc).split())
            raise ValueError(
                f"{checkpoint}: the policy head does not fit {game}'s {len(action_names)} "
                f"actions over {width} embedding features ({embedding_stack} x "
                f"{width // embedding_stack}) that {config} describes: {reason}"
            ) from None
    finally:
        base.close()
    return RunPolicy(
        run_dir=run_dir,
        checkpoint=checkpoint,
        checkpoint_sha256=sha256_file(checkpoint),
        encoder_path=artifact.resolve(),
        encoder_sha256=encoder_sha256,
        frames=int(state.get("frames", 0)),
        game=game,
        action_names=action_names,
        frame_stack=frame_stack,
        embedding_stack=embedding_stack,
        encoder=encoder,
        actor=actor.requires_grad_(False).eval(),
    )


class PolicyAgent:
    """Plays a trained policy: samples its categorical distribution, with epsilon-random actions.

    Sampling rather than taking the most likely action keeps play data varied and sub-optimal
    (upstream recorded its play data with a trained PPO agent). On top of that, with
    probability ``epsilon`` an action is uniform: it keeps a policy that has become nearly
    deterministic from replaying the same trajectories, and makes a game advance even if the
    policy never learned to press FIRE at the start (its training env pressed it at reset). The
    default 0.05 is the epsilon of the Nature-DQN evaluation protocol (Mnih et al. 2015), small
    enough to keep the policy's skill.

    Args:
        action_names: the recorded game's minimal action set; it must have as many actions as
            the policy's game.
        num_envs: environments acted for at once.
        rng: seeds the torch generator behind every choice.
        policy: a ``load_policy`` result, or a run directory / checkpoint to load.
        epsilon: probability, per env and step, of a uniform action instead of the policy's.

    Raises:
        ValueError: ``epsilon`` is outside [0, 1] or the action counts differ.
    """

    def __init__(
        self,
        action_names: Sequence[str],
        num_envs: int,
        rng: np.random.Generator,
        *,
        policy: RunPolicy | str | os.PathLike,
        epsilon: float = 0.05,
    ) -> None:
        if not isinstance(policy, RunPolicy):
            policy = load_policy(policy)
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"policy epsilon: expected a probability in [0, 1], got {epsilon}")
        if len(action_names) != len(policy.action_names):
            raise ValueError(
                f"policy: run {policy.run_dir} trained on {policy.game} with "
                f"{len(policy.action_names)} actions {policy.action_names}; this game has "
                f"{len(action_names)} {list(action_names)}"
            )
        self.policy, self.num_envs, self.epsilon = policy, num_envs, epsilon
        self.num_actions = len(action_names)
        self.generator = torch.Generator().manual_seed(int(rng.integers(2**63)))
        # The training env's own transform keeps the rolling embedding stack.
        self.stack = FrozenEncoder(policy.encoder, num_stack=policy.embedding_stack)
        self.frames = torch.zeros((num_envs, policy.frame_stack, *FRAME_SHAPE), dtype=torch.uint8)

    def log_probs(self, obs: np.ndarray, new_episode: np.ndarray) -> torch.Tensor:
        """Advances the stacks by one step; returns the policy's (num_envs, A) log-probabilities.

        Args:
            obs: (num_envs, 84, 84) uint8, each env's current frame.
            new_episode: (num_envs,) bool, the frame starts an episode: that env's frame stack
                becomes zeros then the frame (ale-py's convention, which training saw) and its
                embedding stack ``embedding_stack`` copies of the new embedding.
        """
        frame = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.uint8))[:, None]
        new = torch.from_numpy(np.asarray(new_episode, dtype=bool))
        kept = torch.where(new[:, None, None, None], 0, self.frames[:, 1:])
        self.frames = torch.cat([kept, frame], dim=1)  # (N, frame_stack, 84, 84)
        out = self.stack.advance(self.frames, new)
        with torch.no_grad():
            # torch's Categorical stores its logits normalised: they are log-probabilities.
            return self.policy.actor.get_dist(out).logits

    def act(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
        """Returns (num_envs,) int64 actions for ``obs`` (num_envs, 84, 84) uint8 frames.

        ``new_episode`` (num_envs,) bool marks frames that start an episode (see ``log_probs``).
        """
        probs = self.log_probs(obs, new_episode).exp()
        sampled = torch.multinomial(probs, 1, generator=self.generator)[:, 0]
        explore = torch.rand(self.num_envs, generator=self.generator) < self.epsilon
        uniform = torch.randint(self.num_actions, (self.num_envs,), generator=self.generator)
        return torch.where(explore, uniform, sampled).numpy()
