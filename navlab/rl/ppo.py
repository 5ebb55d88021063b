"""PPO on a frozen encoder's embeddings, built from TorchRL's pieces.

The env (a ``TransformedEnv`` ending in ``FrozenEncoder``) hands the collector embeddings, not
pixels, so the rollout stores (B, T, k * D) embeddings and the PPO epochs only run the two
linear heads: the CNN runs once per env step, during collection, and never in an update.
"""

from __future__ import annotations

import csv
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import IO

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from navlab.storage.atomic import atomic_open

log = logging.getLogger(__name__)

LAST_CHECKPOINT = Path("checkpoints") / "last.pt"
METRICS_FILE = "metrics.csv"
LOSS_KEYS = ("loss_objective", "loss_critic", "loss_entropy")
COLUMNS = (
    "iteration",
    "frames",
    "wall_s",
    "train/episode_reward",
    "train/episodes",
    "train/fps",
    *(f"train/{k}" for k in LOSS_KEYS),
)


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters (the ``ppo`` config node).

    Args:
        total_frames: env steps to collect, over all envs; rounded up to whole batches.
        frames_per_batch: env steps per collected batch (a multiple of the env count).
        minibatch_size: samples per gradient step; must divide ``frames_per_batch``.
        epochs: passes over each batch (RLlib's SGD iterations).
        lr: Adam learning rate.
        gamma: discount.
        gae_lambda: GAE's lambda.
        clip_epsilon: PPO's ratio clip.
        entropy_coeff: weight of the entropy bonus.
        critic_coeff: weight of the value loss.
        vf_clip: clip on the value change per update (RLlib's ``vf_clip_param``); None: off.
        max_grad_norm: gradient norm clip.
        normalize_advantage: standardise advantages per minibatch.
        checkpoint_every: iterations between checkpoints (one is always written at the end).
    """

    total_frames: int = 50_000
    frames_per_batch: int = 1024
    minibatch_size: int = 256
    epochs: int = 4
    lr: float = 2.5e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.1
    entropy_coeff: float = 0.01
    critic_coeff: float = 0.5
    vf_clip: float | None = None
    max_grad_norm: float = 0.5
    normalize_advantage: bool = True
    checkpoint_every: int = 10


def ppo_config(node: Mapping[str, object]) -> PPOConfig:
    """Builds a ``PPOConfig`` from a plain mapping (the resolved ``ppo`` node).

    Raises:
        ValueError: the mapping has a key that ``PPOConfig`` does not know.
    """
    known = {f.name for f in fields(PPOConfig)}
    unknown = sorted(set(node) - known)
    if unknown:
        raise ValueError(f"ppo: unknown keys {unknown}; expected some of {sorted(known)}")
    return PPOConfig(**node)


@dataclass(frozen=True)
class PPOSizes:
    """Sizes derived once from a ``PPOConfig`` and the env count (logged at the start)."""

    num_envs: int
    frames_per_batch: int
    steps_per_env: int
    minibatch_size: int
    minibatches_per_epoch: int
    epochs: int
    iterations: int
    total_frames: int
    gradient_steps: int


def derive_sizes(cfg: PPOConfig, num_envs: int) -> PPOSizes:
    """Checks the batch arithmetic and derives the run's sizes.

    Args:
        cfg: the hyperparameters.
        num_envs: envs stepped together.

    Returns:
        The sizes; ``total_frames`` is ``cfg.total_frames`` rounded up to whole batches.

    Raises:
        ValueError: a size is not positive or does not divide the one above it.
    """
    fpb, mb = cfg.frames_per_batch, cfg.minibatch_size
    if min(cfg.total_frames, fpb, mb, cfg.epochs, cfg.checkpoint_every, num_envs) < 1:
        raise ValueError(
            "ppo: total_frames, frames_per_batch, minibatch_size, epochs, checkpoint_every and "
            f"env.num_envs must be >= 1, got {asdict(cfg)} with {num_envs} envs"
        )
    if fpb % num_envs:
        raise ValueError(
            f"ppo.frames_per_batch ({fpb}) must be a multiple of env.num_envs ({num_envs})"
        )
    if fpb % mb:
        raise ValueError(f"ppo.minibatch_size ({mb}) must divide ppo.frames_per_batch ({fpb})")
    iterations = math.ceil(cfg.total_frames / fpb)
    return PPOSizes(
        num_envs=num_envs,
        frames_per_batch=fpb,
        steps_per_env=fpb // num_envs,
        minibatch_size=mb,
        minibatches_per_epoch=fpb // mb,
        epochs=cfg.epochs,
        iterations=iterations,
        total_frames=iterations * fpb,
        gradient_steps=iterations * cfg.epochs * (fpb // mb),
    )


def make_heads(env: EnvBase, in_key: str = "embedding") -> tuple[ProbabilisticActor, ValueOperator]:
    """One linear policy layer and one linear value layer over ``in_key``.

    Args:
        env: the env whose observation spec holds ``in_key`` (*batch, F) and whose action
            spec is ``Categorical``.
        in_key: the embedding observation.

    Returns:
        (actor writing ``action`` and its ``action_log_prob``, value writing ``state_value``).
    """
    features = env.observation_spec[in_key].shape[-1]
    num_actions = env.action_spec.space.n
    logits = TensorDictModule(
        nn.Linear(features, num_actions), in_keys=[in_key], out_keys=["logits"]
    )
    actor = ProbabilisticActor(
        logits,
        in_keys=["logits"],
        spec=env.full_action_spec["action"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )
    value = ValueOperator(nn.Linear(features, 1), in_keys=[in_key])
    return actor, value


class _MetricsCSV:
    """Appends one row of ``COLUMNS`` per iteration, flushed so a killed run keeps its rows."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[str] = open(path, "w", newline="")  # noqa: SIM115 - closed by close()
        self._writer = csv.DictWriter(self._file, fieldnames=COLUMNS)
        self._writer.writeheader()

    def write(self, row: dict[str, float | int | str]) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def save_checkpoint(
    path: Path,
    actor: nn.Module,
    value: nn.Module,
    optim: torch.optim.Optimizer,
    frames: int,
    iteration: int,
) -> None:
    """Writes the policy, value, optimiser and counters atomically (loadable weights-only)."""
    state = {
        "policy": actor.state_dict(),
        "value": value.state_dict(),
        "optimizer": optim.state_dict(),
        "frames": frames,
        "iteration": iteration,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        torch.save(state, f)


def _finished_episodes(batch: TensorDictBase) -> torch.Tensor:
    """Raw returns of the games that ended in ``batch`` (B, T): a 1-d tensor."""
    nxt = batch.get("next")
    if "episode_done" not in nxt:
        return torch.empty(0)
    return nxt.get("episode_reward")[nxt.get("episode_done")]


def train_ppo(
    env: EnvBase,
    cfg: PPOConfig,
    run_dir: str | Path,
    *,
    in_key: str = "embedding",
) -> dict[str, object]:
    """Trains a linear policy and value head on ``env``'s ``in_key`` with clipped PPO.

    Each iteration collects ``frames_per_batch`` steps, computes GAE once over the batch
    (B, T), then runs ``epochs`` passes of minibatches drawn without replacement from the
    flattened batch. Writes ``run_dir/metrics.csv`` (a row per iteration) and
    ``run_dir/checkpoints/last.pt``.

    Args:
        env: a batched env (batch size ``[num_envs]``) with an ``in_key`` observation and a
            ``Categorical`` action; seeded by the caller, as is torch.
        cfg: the hyperparameters.
        run_dir: where the metrics and checkpoint go.
        in_key: the observation the heads read.

    Returns:
        A summary: the derived sizes, frames collected, wall-clock seconds, mean steps/s,
        the metrics and checkpoint paths.
    """
    run_dir = Path(run_dir)
    sizes = derive_sizes(cfg, env.batch_size[0])
    log.info("derived sizes: %s", asdict(sizes))
    actor, value = make_heads(env, in_key)
    advantage = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=value)
    loss_module = ClipPPOLoss(
        actor,
        value,
        clip_epsilon=cfg.clip_epsilon,
        entropy_coeff=cfg.entropy_coeff,
        critic_coeff=cfg.critic_coeff,
        loss_critic_type="l2",
        clip_value=cfg.vf_clip,
        normalize_advantage=cfg.normalize_advantage,
    )
    optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.lr)
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(sizes.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=sizes.minibatch_size,
    )
    collector = Collector(
        env,
        actor,
        frames_per_batch=sizes.frames_per_batch,
        total_frames=sizes.total_frames,
        # The heads read embeddings only; no recurrent state or init flags to track.
        auto_register_policy_transforms=False,
    )
    metrics = _MetricsCSV(run_dir / METRICS_FILE)
    checkpoint = run_dir / LAST_CHECKPOINT
    updates = sizes.epochs * sizes.minibatches_per_epoch  # gradient steps per iteration
    frames, iteration = 0, 0
    start = time.perf_counter()
    try:
        for batch in collector:  # (B, T)
            iteration += 1
            frames += batch.numel()
            with torch.no_grad():
                advantage(batch)
            buffer.empty()
            buffer.extend(batch.reshape(-1))
            totals = dict.fromkeys(LOSS_KEYS, 0.0)
            for _ in range(updates):
                losses = loss_module(buffer.sample())
                loss = sum(losses[k] for k in LOSS_KEYS)
                optim.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(loss_module.parameters(), cfg.max_grad_norm)
                optim.step()
                for k in LOSS_KEYS:
                    totals[k] += losses[k].item()
            wall = time.perf_counter() - start
            returns = _finished_episodes(batch)
            row = {
                "iteration": iteration,
                "frames": frames,
                "wall_s": round(wall, 3),
                "train/episode_reward": returns.mean().item() if returns.numel() else "",
                "train/episodes": returns.numel(),
                "train/fps": round(frames / wall, 1),
                **{f"train/{k}": totals[k] / updates for k in LOSS_KEYS},
            }
            metrics.write(row)
            log.info(
                "iteration %d/%d: %d frames, %.0f steps/s, episode reward %s",
                iteration,
                sizes.iterations,
                frames,
                row["train/fps"],
                f"{returns.mean().item():g}" if returns.numel() else "-",
            )
            if iteration % cfg.checkpoint_every == 0 and iteration < sizes.iterations:
                save_checkpoint(checkpoint, actor, value, optim, frames, iteration)
    finally:
        metrics.close()
        collector.shutdown()
    save_checkpoint(checkpoint, actor, value, optim, frames, iteration)
    wall = time.perf_counter() - start
    return {
        **asdict(sizes),
        "frames": frames,
        "wall_s": wall,
        "steps_per_s": frames / wall,
        "metrics": str(metrics.path),
        "checkpoint": str(checkpoint),
    }
