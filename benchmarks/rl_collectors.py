"""PPO training steps/s per ``ppo.collector``: one process, worker processes, Ray actors.

``benchmarks/rl_ppo.py``'s run (SpaceInvaders, 8 envs through one frozen, seeded 512-d
Nature-CNN, linear heads over 4 embeddings, 1024 steps per batch, minibatches of 256, 4 epochs,
one torch thread in the learner) with ``collector=single`` (the learner steps the 8 envs),
``multi_sync`` and ``ray`` (``WORKERS`` processes or local Ray actors of ``8 / WORKERS`` envs
each, one torch thread each, weights sent after every update). The steady rate leaves out the
first batch; ``other_s`` is the rest of the run's time: building the envs, starting workers or
Ray, the first batch, shutting down.
On a machine with as many cores as workers + 1 the workers overlap with the learner's update;
on fewer they take turns with it.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import time
from pathlib import Path

import torch

from benchmarks.rl_ppo import (
    GAME,
    NAVLAB_ENVS,
    NUM_STACK,
    _frozen_cnn,
    _threads,
    ppo_config,
    steady_span,
)

WORKERS = 2
BATCHES = 12  # the first is left out of the steady rate


def _env(num_envs: int, seed: int):
    """The frozen-CNN SpaceInvaders env; module-level, so that workers can build it."""
    from torchrl.envs import TransformedEnv

    from navlab.rl import FrozenEncoder, make_env

    torch.set_num_threads(1)
    return TransformedEnv(
        make_env(GAME, num_envs=num_envs, seed=seed),
        FrozenEncoder(_frozen_cnn(), num_stack=NUM_STACK),
    )


def _train(collector: str, tmp: Path) -> dict:
    from navlab.rl import train_ppo

    workers = 1 if collector == "single" else WORKERS
    cfg = ppo_config(BATCHES, collector=collector, collector_workers=workers)
    worker_env = (
        None if collector == "single" else functools.partial(_env, NAVLAB_ENVS // workers, 0)
    )
    with _threads(1):
        torch.manual_seed(0)
        start = time.perf_counter()
        summary = train_ppo(
            _env(NAVLAB_ENVS, 0),
            cfg,
            tmp / collector,
            worker_env=worker_env,
        )
        total_s = time.perf_counter() - start
    rate, steady_s = steady_span(summary["metrics"])
    return {
        "train_steps_per_s": rate,
        "other_s": total_s - steady_s,
        "workers": workers,
        "envs_per_worker": NAVLAB_ENVS // workers,
    }


def rl_collectors(tmp: Path) -> dict:
    """The figures of the module docstring, one collector after the other."""
    load = os.getloadavg()[0]
    collectors = ["single", "multi_sync"]
    result: dict = {"game": GAME, "envs": NAVLAB_ENVS, "batches": BATCHES}
    if importlib.util.find_spec("ray") is None:
        result["ray"] = "not measured: ray is not importable (pip install 'navlab[ray]')"
    else:
        collectors.append("ray")
    for collector in collectors:
        result[collector] = _train(collector, tmp)
    result["load_avg_1min"] = {"start": load, "end": os.getloadavg()[0]}
    return result
