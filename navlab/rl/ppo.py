"""PPO on a frozen encoder's embeddings, or end to end, built from TorchRL's pieces.

Frozen path: the env (a ``TransformedEnv`` ending in ``FrozenEncoder``) hands the collector
embeddings, not pixels, so the rollout stores (B, T, k * D) embeddings and the PPO epochs only
run the two linear heads: the CNN runs once per env step, during collection, and never in an
update. End-to-end path (``trunk``): the env hands pixel stacks and a trainable
``StackedEncoder`` in front of the heads learns with them (thesis Fig. 3.6's baseline).

Resuming (``resume=True``) continues from ``checkpoints/last.pt``: weights, optimiser, torch's
RNG, the frame and iteration counters, the wall clock and ``metrics.csv``. The games cannot
continue: ale-py 0.12's vector env (``ale_py._ale_py.ALEVectorInterface``) cannot save or
restore emulator state, so the resumed envs start new games, reseeded with
``derive_seed(seed, TRAIN_STREAM, iteration)``. With ``restart_games_at_checkpoint`` the
training protocol itself does the same right after every checkpoint, so a resumed run replays
exactly what the uninterrupted one does (only the clocks differ); without it the games run
across checkpoints and a resumed run is a pure function of its checkpoint and seed (two
resumes of one checkpoint agree) but not the uninterrupted run. Cutting the games between two
batches leaves the advantages right: each batch already had GAE, bootstrapped from the value
of its last next-observation.

Every evaluation reseeds the evaluation env from ``derive_seed(seed, EVAL_STREAM, iteration)``,
so it does not depend on the evaluations before it.
"""

from __future__ import annotations

import csv
import importlib.util
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import BaseCollector, Collector, MultiSyncCollector, WeightUpdaterBase
from torchrl.data import LazyTensorStorage, ReplayBuffer, SamplerWithoutReplacement
from torchrl.envs import EnvBase
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.weight_update import SharedMemWeightSyncScheme

from navlab.rl.evaluate import evaluate_policy
from navlab.rl.networks import (
    StackedEncoder,
    action_space,
    check_action_space,
    make_heads,
    value_network,
)
from navlab.storage.atomic import atomic_open

if TYPE_CHECKING:
    from lightning.pytorch.loggers import Logger
    from torchrl.collectors.distributed import RayCollector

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
    "eval/episode_reward",
    "eval/episodes",
)
# Seed streams of derive_seed: the training envs' games, the evaluation env.
TRAIN_STREAM, EVAL_STREAM = 0, 1
COLLECTORS = ("single", "multi_sync", "ray")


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
        learn: False: the floor of an RL table: the policy layer starts at zero (the uniform
            random policy) and no update is made, so the run plays uniformly random actions
            through the same env, collector and metrics (its loss columns stay empty).
        checkpoint_every: iterations between checkpoints (one is always written at the end).
        restart_games_at_checkpoint: after each checkpoint, start new games from
            ``derive_seed(seed, TRAIN_STREAM, iteration)`` as a resume must, so that a resumed
            run equals the uninterrupted one (module docstring). The cost: each env's game in
            flight at a checkpoint ends unfinished (its steps still train; it is not counted in
            ``train/episodes``), and a game longer than ``checkpoint_every * steps_per_env``
            steps never finishes.
        collector: ``"single"``: one process steps the batched env; ``"multi_sync"``:
            TorchRL's ``MultiSyncCollector``, ``collector_workers`` processes that each step
            their own ``num_envs / collector_workers`` envs, gathered into one batch;
            ``"ray"``: TorchRL's ``RayCollector``, the same split over ``collector_workers``
            Ray actors (one CPU each), on this machine or on the cluster at ``ray_address``
            (``pip install navlab[ray]``).
        collector_workers: processes (``multi_sync``) or Ray actors (``ray``).
        ray_address: the Ray cluster ``collector=ray`` joins (``"auto"``, ``"ray://host:10001"``);
            None starts a local Ray instance for the run.
        eval_every: env steps between deterministic evaluations (after the iteration whose
            frames reach the next multiple, and always after the last); 0: none.
        eval_episodes: games an evaluation finishes; their mean raw return is logged.
        eval_max_steps: batched env steps after which an evaluation stops and logs the games
            that ended so far (a deterministic policy may never end one).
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
    learn: bool = True
    checkpoint_every: int = 10
    restart_games_at_checkpoint: bool = True
    collector: str = "single"
    collector_workers: int = 2
    ray_address: str | None = None
    eval_every: int = 0
    eval_episodes: int = 8
    eval_max_steps: int = 27_000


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
    workers: int
    envs_per_worker: int
    minibatch_size: int
    minibatches_per_epoch: int
    epochs: int
    iterations: int
    total_frames: int
    gradient_steps: int
    evaluations: int


def derive_sizes(cfg: PPOConfig, num_envs: int) -> PPOSizes:
    """Checks the batch arithmetic and derives the run's sizes.

    Args:
        cfg: the hyperparameters.
        num_envs: envs stepped together.

    Returns:
        The sizes; ``total_frames`` is ``cfg.total_frames`` rounded up to whole batches.

    Raises:
        ValueError: a size is not positive or does not divide the one above it, or an unknown
            collector.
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
    if cfg.eval_every < 0 or min(cfg.eval_episodes, cfg.eval_max_steps) < 1:
        raise ValueError(
            "ppo: eval_every must be >= 0 (0: no evaluation) and eval_episodes, eval_max_steps "
            f">= 1, got {cfg.eval_every}, {cfg.eval_episodes}, {cfg.eval_max_steps}"
        )
    if cfg.collector not in COLLECTORS:
        raise ValueError(f"ppo.collector: expected one of {COLLECTORS}, got {cfg.collector!r}")
    workers = 1 if cfg.collector == "single" else cfg.collector_workers
    if workers < 1 or num_envs % workers:
        raise ValueError(
            f"ppo.collector_workers ({workers}) must be >= 1 and divide env.num_envs ({num_envs})"
        )
    iterations = math.ceil(cfg.total_frames / fpb)
    return PPOSizes(
        num_envs=num_envs,
        frames_per_batch=fpb,
        steps_per_env=fpb // num_envs,
        workers=workers,
        envs_per_worker=num_envs // workers,
        minibatch_size=mb,
        minibatches_per_epoch=fpb // mb,
        epochs=cfg.epochs,
        iterations=iterations,
        total_frames=iterations * fpb,
        gradient_steps=iterations * cfg.epochs * (fpb // mb) if cfg.learn else 0,
        evaluations=sum(_evaluates(i, cfg, iterations) for i in range(1, iterations + 1)),
    )


def _evaluates(iteration: int, cfg: PPOConfig, iterations: int) -> bool:
    """Whether an evaluation follows ``iteration``: its frames passed a multiple of
    ``eval_every``, or it is the last."""
    if not cfg.eval_every:
        return False
    frames = iteration * cfg.frames_per_batch
    crossed = frames // cfg.eval_every > (frames - cfg.frames_per_batch) // cfg.eval_every
    return crossed or iteration == iterations


def derive_seed(seed: int, *key: int) -> int:
    """A seed in [0, 2**31) that depends on (seed, *key) only; numpy's ``SeedSequence`` makes
    the streams of different keys (and of ``seed + 1``) independent."""
    return int(np.random.SeedSequence([seed, *key]).generate_state(1)[0] >> 1)


class _MetricsCSV:
    """Appends one row of ``COLUMNS`` per iteration, flushed so a killed run keeps its rows.

    Args:
        path: the CSV file.
        keep_through: None starts a new file; an iteration (a resumed run) keeps the rows up
            to it, drops the later ones a killed run wrote (the file is rewritten atomically),
            and appends after them.
    """

    def __init__(self, path: Path, *, keep_through: int | None = None) -> None:
        self.path = path
        if keep_through is not None:
            rows = []
            if path.exists():
                with open(path, newline="") as f:
                    rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= keep_through]
            with atomic_open(path, "w") as f:
                writer = csv.DictWriter(f, fieldnames=COLUMNS, restval="")
                writer.writeheader()
                writer.writerows(rows)
        self._file: IO[str] = open(  # noqa: SIM115 - closed by close()
            path, "w" if keep_through is None else "a", newline=""
        )
        self._writer = csv.DictWriter(self._file, fieldnames=COLUMNS, restval="")
        if keep_through is None:
            self._writer.writeheader()

    def write(self, row: dict[str, float | int | str]) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def log_row(logger: Logger, row: Mapping[str, float | int | str]) -> None:
    """Sends a metrics.csv row to a Lightning logger at step ``row["frames"]``.

    Args:
        logger: e.g. a TensorBoard or W&B logger.
        row: a row of ``COLUMNS``; its empty cells (no evaluation, no finished game) are left
            out, and ``frames`` is the step, not a metric.
    """
    values = {k: float(v) for k, v in row.items() if v != "" and k != "frames"}
    logger.log_metrics(values, step=int(row["frames"]))


# What a checkpoint holds beyond the weights and the optimiser, so a run can continue from it.
COUNTERS = ("frames", "iteration", "wall_s", "train_s")


def save_checkpoint(
    path: Path,
    actor: nn.Module,
    value: nn.Module,
    optim: torch.optim.Optimizer,
    frames: int,
    iteration: int,
    *,
    wall_s: float = 0.0,
    train_s: float = 0.0,
    trunk: StackedEncoder | None = None,
    head_hidden: int = 0,
    in_key: str = "embedding",
) -> None:
    """Writes a checkpoint atomically; ``torch.load(path, weights_only=True)`` reads it.

    Besides the weights it records how to rebuild the policy
    (``navlab.rl.networks.rebuild_actor``): the trunk's config, the heads' hidden units and
    input, and the action space (``action_space``: a continuous policy's bounds are not among
    its weights).

    Args:
        path: the file.
        actor: the policy as ``make_heads`` builds it (its state dict is ``"policy"``, its
            action spec ``"action_space"``).
        value: the value head (``"value"``).
        optim: the optimiser (``"optimizer"``).
        frames: env steps trained on so far.
        iteration: iterations done so far.
        wall_s: seconds since the run started (all its processes), evaluations included.
        train_s: the part of ``wall_s`` spent collecting and updating.
        trunk: the end-to-end trunk inside ``actor``, whose config (``"e2e"``) rebuilds it;
            None for the frozen path.
        head_hidden: the heads' hidden units (``make_heads``'s ``hidden``), to rebuild them.
        in_key: the embedding the heads read (``make_heads``'s ``in_key``).
    """
    state = {
        "policy": actor.state_dict(),
        "value": value.state_dict(),
        "optimizer": optim.state_dict(),
        "frames": frames,
        "iteration": iteration,
        "wall_s": wall_s,
        "train_s": train_s,
        "torch_rng": torch.get_rng_state(),
        "e2e": None if trunk is None else trunk.config,
        "head_hidden": head_hidden,
        "in_key": in_key,
        "action_space": action_space(actor.spec["action"]),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        torch.save(state, f)


def load_checkpoint(
    path: Path, actor: nn.Module, value: nn.Module, optim: torch.optim.Optimizer
) -> dict[str, Any]:
    """Restores the weights, the optimiser and torch's RNG from ``save_checkpoint``'s file.

    Returns:
        The ``COUNTERS`` it holds.

    Raises:
        ValueError: the file lacks what a resumed run needs, or its policy was trained for
            another action space than ``actor``'s.
    """
    state = torch.load(path, weights_only=True)
    needed = ("policy", "value", "optimizer", "torch_rng", *COUNTERS)
    missing = [k for k in needed if k not in state]
    if missing:
        raise ValueError(f"{path}: checkpoint has no {missing}, so the run cannot continue from it")
    check_action_space(state, actor.spec["action"], str(path))
    actor.load_state_dict(state["policy"])
    value.load_state_dict(state["value"])
    optim.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    return {k: state[k] for k in COUNTERS}


def _finished_episodes(batch: TensorDictBase) -> torch.Tensor:
    """Raw returns of the games that ended in ``batch`` (B, T): a 1-d tensor."""
    nxt = batch.get("next")
    if "episode_done" not in nxt:
        return torch.empty(0)
    return nxt.get("episode_reward")[nxt.get("episode_done")]


def _add_state_values(value_net: TensorDictModule, batch: TensorDictBase, chunk: int) -> None:
    """Writes ``state_value`` (B, T, 1) for ``batch`` (B, T) and for its ``next`` observations.

    ``chunk`` rows go through ``value_net`` at a time: an end-to-end trunk on a whole
    thesis-sized batch of pixel stacks at once would need gigabytes of activations.
    """
    with torch.no_grad():
        for td in (batch, batch.get("next")):
            flat = td.select(*value_net.in_keys).reshape(-1)
            values = [
                value_net(flat[i : i + chunk]).get("state_value")
                for i in range(0, flat.numel(), chunk)
            ]
            td.set("state_value", torch.cat(values).reshape(*td.batch_size, 1))


def _evaluate(
    env: EnvBase, actor: nn.Module, cfg: PPOConfig, iteration: int, seed: int
) -> dict[str, float | int | str]:
    """The ``eval/`` columns of the evaluation after ``iteration``, on games seeded from
    (``seed``, ``iteration``); one that runs out of steps is logged, not fatal."""
    env.set_seed(derive_seed(seed, EVAL_STREAM, iteration))
    returns = evaluate_policy(
        env,
        actor,
        episodes=cfg.eval_episodes,
        max_steps=cfg.eval_max_steps,
        allow_partial=True,
    )
    if len(returns) < cfg.eval_episodes:
        log.warning(
            "iteration %d: evaluation stopped after %d steps with %d of %d games ended; "
            "eval/episode_reward is the mean of those",
            iteration,
            cfg.eval_max_steps,
            len(returns),
            cfg.eval_episodes,
        )
    return {
        "eval/episode_reward": float(np.mean(returns)) if returns else "",
        "eval/episodes": len(returns),
    }


class _RayWorkerCollector(Collector):
    """One Ray actor's collector: ``set_seed`` also seeds the actor's torch and numpy RNGs (its
    action samples) and starts new games, as a ``MultiSyncCollector`` worker does, so that
    restarts and resumes replay the same run."""

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        new_seed = super().set_seed(seed, static_seed)
        torch.manual_seed(seed)
        np.random.seed(seed)  # noqa: NPY002 - what MultiSyncCollector's workers seed
        self.reset()
        return new_seed

    def __repr__(self) -> str:  # Ray prefixes the actor's log lines with it
        return type(self).__name__


class _ObjectStoreWeights(WeightUpdaterBase):
    """``RayCollector``'s weight updates through Ray's object store: one ``ray.put`` of the
    driver's weights, loaded by every actor before ``update_policy_weights_`` returns.
    (RayCollector's default opens a gloo process group whose 60 s rendezvous fails when
    busy cores starve the actors, which Ray runs at nice 15.) Made before the collector's
    actors exist, so it reads them, and the weights, from the collector it is registered in.
    """

    def all_worker_ids(self) -> list[int]:
        return list(range(len(self.collector.remote_collectors)))

    def _get_server_weights(self) -> Any:
        import ray

        return ray.put(self.collector.policy_weights.data)

    def _maybe_map_weights(self, server_weights: Any) -> Any:
        return server_weights

    def _sync_weights_with_worker(self, *, worker_id: int, server_weights: Any) -> None:
        import ray

        actor = self.collector.remote_collectors[worker_id]
        ray.get(actor.update_policy_weights_.remote(server_weights))


def _make_collector(
    env: EnvBase,
    worker_env: Callable[[], EnvBase] | None,
    actor: nn.Module,
    cfg: PPOConfig,
    sizes: PPOSizes,
    frames_left: int,
) -> Collector | MultiSyncCollector | RayCollector:
    """The ``cfg.collector`` that collects the run's remaining ``frames_left`` steps."""
    common = {"frames_per_batch": sizes.frames_per_batch, "total_frames": frames_left}
    if cfg.collector == "single":
        # The policy keeps no recurrent state or init flags to track.
        return Collector(env, actor, **common, auto_register_policy_transforms=False)
    if worker_env is None:
        raise ValueError(
            f"ppo.collector={cfg.collector}: train_ppo needs worker_env, an env factory"
        )
    if cfg.collector == "ray":
        return _ray_collector(worker_env, actor, cfg, sizes, common)
    return MultiSyncCollector(
        [worker_env] * sizes.workers,
        actor,
        **common,
        cat_results=0,  # workers' (E, T) batches -> (W * E, T), the single collector's layout
        use_buffers=True,
        # Otherwise it lowers this process's torch threads by the worker count.
        num_threads=torch.get_num_threads(),
        # Workers act on a private copy of the weights, replaced only between batches
        # (update_policy_weights_), never by an optimiser step in the middle of a rollout.
        weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
    )


def _ray_collector(
    worker_env: Callable[[], EnvBase],
    actor: nn.Module,
    cfg: PPOConfig,
    sizes: PPOSizes,
    common: dict[str, int],
) -> RayCollector:
    """``collector_workers`` Ray actors of one CPU, each stepping ``worker_env()``."""
    if importlib.util.find_spec("ray") is None:
        raise ValueError("ppo.collector=ray: Ray is not installed (pip install 'navlab[ray]')")
    from torchrl.collectors.distributed import RayCollector

    collector = RayCollector(
        [worker_env] * sizes.workers,
        actor,
        collector_class=_RayWorkerCollector,
        collector_kwargs={"auto_register_policy_transforms": False},
        **common,
        sync=True,  # one batch from every actor per iteration, like multi_sync
        weight_updater=_ObjectStoreWeights(),
        ray_init_config={
            "address": cfg.ray_address,
            "include_dashboard": False,
            "logging_level": "warning",
        },
        remote_configs={
            "num_cpus": 1,
            "num_gpus": 0,
            # torchrl's info lines (env spec checks) stay quiet, as in navlab-rl's own process.
            "runtime_env": {"env_vars": {"RL_LOGGING_LEVEL": "WARNING"}},
        },
    )
    collector.update_policy_weights_()  # the actors act on the weights of this process's actor
    return collector


def _restart_games(collector: BaseCollector, seed: int, iteration: int) -> int:
    """Starts new games in every env, seeded from (``seed``, ``iteration``); returns the seed.

    ``MultiSyncCollector.set_seed`` and ``RayCollector``'s (``_RayWorkerCollector``) also
    reseed each worker's torch RNG (its action samples) and reset the workers;
    ``Collector.set_seed`` only seeds the env, and the actions come from this process's RNG,
    which the checkpoint holds.
    """
    reseed = derive_seed(seed, TRAIN_STREAM, iteration)
    collector.set_seed(reseed)
    if isinstance(collector, Collector):
        collector.reset()
    return reseed


def _clocks(done: dict[str, Any], elapsed: float, eval_s: float) -> dict[str, float]:
    """The run's ``wall_s`` and ``train_s`` (``save_checkpoint``), carried over a resume."""
    return {"wall_s": done["wall_s"] + elapsed, "train_s": done["train_s"] + elapsed - eval_s}


def _check_resumable(done: dict[str, Any], sizes: PPOSizes, checkpoint: Path) -> None:
    it, frames = done["iteration"], done["frames"]
    if frames != it * sizes.frames_per_batch:
        raise ValueError(
            f"{checkpoint}: {frames} frames after {it} iterations do not fit "
            f"ppo.frames_per_batch={sizes.frames_per_batch}"
        )
    if it >= sizes.iterations:
        raise ValueError(
            f"{checkpoint}: the run already finished ({it} of {sizes.iterations} iterations); "
            "nothing to resume"
        )


def train_ppo(
    env: EnvBase,
    cfg: PPOConfig,
    run_dir: str | Path,
    *,
    in_key: str = "embedding",
    trunk: StackedEncoder | None = None,
    head_hidden: int = 0,
    eval_env: EnvBase | None = None,
    worker_env: Callable[[], EnvBase] | None = None,
    seed: int = 0,
    resume: bool = False,
    loggers: Sequence[Logger] = (),
) -> dict[str, object]:
    """Trains linear policy and value heads (and ``trunk``, if given) with clipped PPO.

    Each iteration collects ``frames_per_batch`` steps, computes GAE once over the batch
    (B, T), then runs ``epochs`` passes of minibatches drawn without replacement from the
    flattened batch. Writes ``run_dir/metrics.csv`` (a row per iteration: ``COLUMNS``, the
    ``eval/`` ones empty without an evaluation; ``train/fps`` leaves evaluation time out) and
    ``run_dir/checkpoints/last.pt``.

    Args:
        env: a batched env (batch size ``[num_envs]``) with a ``Categorical`` or bounded
            continuous action (``make_heads``) and an ``in_key`` observation (or, with a
            trunk, the ``pixels`` stack it reads). The single collector steps it; with
            ``collector=multi_sync`` or ``ray`` only its specs and its env count are read. Its
            games are seeded here, from ``seed``; torch is seeded by the caller.
        cfg: the hyperparameters.
        run_dir: where the metrics and checkpoint go.
        in_key: the embedding the heads read.
        trunk: None for the frozen path; otherwise the encoder trained end to end in front of
            both heads (``navlab.rl.networks.make_heads``).
        head_hidden: units of each head's hidden layer (``make_heads``'s ``hidden``).
        eval_env: an env like ``env`` for the evaluations; needed when ``cfg.eval_every`` is
            set. Each evaluation reseeds and resets it.
        worker_env: for ``collector=multi_sync`` or ``ray``: a picklable factory of one
            worker's env, like ``env`` with ``num_envs / collector_workers`` envs; each worker
            process (Ray actor) calls it.
        seed: the run's seed: the games of the iterations after iteration i (0 at the start,
            then each checkpoint or resume) start from ``derive_seed(seed, TRAIN_STREAM, i)``.
        resume: continue from ``run_dir/checkpoints/last.pt`` instead of starting anew.
        loggers: Lightning loggers (TensorBoard, W&B) that get each metrics.csv row too
            (:func:`log_row`, at step ``frames``); the caller logs the hyperparameters and
            finalizes them.

    Returns:
        A summary: the derived sizes, frames trained on, wall-clock and training seconds, mean
        steps/s of training, the last evaluation's mean return, the iteration resumed from,
        and the metrics and checkpoint paths.

    Raises:
        ValueError: ``eval_every`` without an ``eval_env``, ``multi_sync`` or ``ray`` without
            a ``worker_env``, Ray not installed, or a checkpoint that does not fit (``resume``).
    """
    run_dir = Path(run_dir)
    sizes = derive_sizes(cfg, env.batch_size[0])
    if cfg.eval_every and eval_env is None:
        raise ValueError("ppo.eval_every: evaluation needs an eval_env")
    if cfg.eval_every and not cfg.learn:
        raise ValueError(
            "ppo.eval_every: the uniform random policy (ppo.learn=false) has no deterministic "
            "action to evaluate; set ppo.eval_every=0"
        )
    log.info("derived sizes: %s", asdict(sizes))
    actor, value = make_heads(
        env, in_key, trunk=trunk, hidden=head_hidden, uniform=not cfg.learn
    )
    state_value = value_network(value, trunk, in_key)
    # Values come from state_value in chunks (_add_state_values), not from GAE's own calls.
    advantage = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=None)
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
    # The trunk sits in the actor only (the value head reads the embedding the actor wrote),
    # so each parameter reaches the optimiser once.
    optim = torch.optim.Adam(loss_module.parameters(), lr=cfg.lr)
    checkpoint = run_dir / LAST_CHECKPOINT

    def _save(frames: int, iteration: int, clocks: dict[str, float]) -> None:
        save_checkpoint(
            checkpoint,
            actor,
            value,
            optim,
            frames,
            iteration,
            **clocks,
            trunk=trunk,
            head_hidden=head_hidden,
            in_key=in_key,
        )

    done: dict[str, Any] = {"frames": 0, "iteration": 0, "wall_s": 0.0, "train_s": 0.0}
    if resume:
        done = load_checkpoint(checkpoint, actor, value, optim)
        _check_resumable(done, sizes, checkpoint)
    buffer = ReplayBuffer(
        storage=LazyTensorStorage(sizes.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=sizes.minibatch_size,
    )
    # The loss needs no next observations; an end-to-end actor recomputes the embedding.
    unused = ["next", *([in_key] if trunk is not None else [])]
    # gradient steps per iteration (none for the uniform random policy)
    updates = sizes.epochs * sizes.minibatches_per_epoch if cfg.learn else 0
    frames, iteration = done["frames"], done["iteration"]
    last_eval: float | str = ""
    run_dir.mkdir(parents=True, exist_ok=True)
    metrics = _MetricsCSV(run_dir / METRICS_FILE, keep_through=iteration if resume else None)
    collector = None
    start = time.perf_counter()
    eval_s = 0.0  # this process's time in evaluations
    try:
        collector = _make_collector(env, worker_env, actor, cfg, sizes, sizes.total_frames - frames)
        reseed = _restart_games(collector, seed, iteration)
        if resume:
            log.info(
                "resuming from %s at iteration %d (%d frames); ale-py cannot restore emulator "
                "state, so the %d envs start new games (seed %d)",
                checkpoint,
                iteration,
                frames,
                sizes.num_envs,
                reseed,
            )
        for collected in collector:  # (B, T); Ray: (W, E, T)
            batch = collected.flatten(0, 1) if cfg.collector == "ray" else collected
            iteration += 1
            frames += batch.numel()
            returns = _finished_episodes(batch)
            if updates:
                _add_state_values(state_value, batch, sizes.minibatch_size)
                with torch.no_grad():
                    advantage(batch)
                buffer.empty()
                buffer.extend(batch.exclude(*unused).reshape(-1))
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
            if cfg.collector != "single":
                collector.update_policy_weights_()
            row: dict[str, float | int | str] = {
                "iteration": iteration,
                "frames": frames,
                "train/episode_reward": returns.mean().item() if returns.numel() else "",
                "train/episodes": returns.numel(),
                **{f"train/{k}": totals[k] / updates if updates else "" for k in LOSS_KEYS},
            }
            if _evaluates(iteration, cfg, sizes.iterations):
                began = time.perf_counter()
                row.update(_evaluate(eval_env, actor, cfg, iteration, seed))
                eval_s += time.perf_counter() - began
                last_eval = row["eval/episode_reward"]
            clocks = _clocks(done, time.perf_counter() - start, eval_s)
            row["wall_s"] = round(clocks["wall_s"], 3)
            row["train/fps"] = round(frames / clocks["train_s"], 1)
            metrics.write(row)
            for logger in loggers:
                log_row(logger, row)
            evaluated = ""
            if "eval/episodes" in row:
                mean = f"{last_eval:g}" if row["eval/episodes"] else "-"
                evaluated = f", eval {mean} ({row['eval/episodes']} games)"
            log.info(
                "iteration %d/%d: %d frames, %.0f steps/s, episode reward %s%s",
                iteration,
                sizes.iterations,
                frames,
                row["train/fps"],
                f"{returns.mean().item():g}" if returns.numel() else "-",
                evaluated,
            )
            if iteration % cfg.checkpoint_every == 0 and iteration < sizes.iterations:
                _save(frames, iteration, clocks)
                if cfg.restart_games_at_checkpoint:
                    # What a resume from this checkpoint does, so that it replays this run.
                    _restart_games(collector, seed, iteration)
    finally:
        metrics.close()
        if collector is not None:
            collector.shutdown()
    clocks = _clocks(done, time.perf_counter() - start, eval_s)
    _save(frames, iteration, clocks)
    return {
        **asdict(sizes),
        "frames": frames,
        **clocks,
        "steps_per_s": frames / clocks["train_s"],
        "eval/episode_reward": last_eval,
        "resumed_from_iteration": done["iteration"] if resume else None,
        "metrics": str(metrics.path),
        "checkpoint": str(checkpoint),
    }
