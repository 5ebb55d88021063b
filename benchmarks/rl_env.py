"""RL env throughput: SpaceInvaders, 8 envs, random actions, TorchRL's step_and_maybe_reset."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

NUM_ENVS = 8
ITERS = 300  # batched steps per timed call


def _torchrl_rate(env, iters: int) -> float:
    """Env steps per second (num_envs per batched step) of the fastest of three runs."""
    from benchmarks.run import _best_rate

    td = env.reset()
    actions = env.action_spec.rand((iters,))  # (iters, num_envs)

    def run() -> int:
        nonlocal td
        for action in actions:
            td.set("action", action)
            _, td = env.step_and_maybe_reset(td)
        return iters * env.batch_size[0]

    run()  # warm-up: thread start, first allocations
    return _best_rate(run, repeats=3)


def rl_env(tmp: Path) -> dict:
    """Steps/s of ale-py's vector env alone, of navlab's TorchRL env over it, and of that env
    with a FrozenEncoder (Nature-CNN on 1-channel frames, 4 stacked embeddings)."""
    from ale_py.vector_env import AtariVectorEnv

    from benchmarks.run import _best_rate
    from navlab.encoders import NatureCNN
    from navlab.rl import BatchedAtariEnv
    from navlab.rl.frozen_encoder import FrozenEncoder

    env = BatchedAtariEnv("SpaceInvaders", num_envs=NUM_ENVS, seed=0)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, env.action_spec.n, (ITERS, NUM_ENVS))
    threads = min(NUM_ENVS, os.cpu_count() or 1)  # as BatchedAtariEnv picks
    vec = AtariVectorEnv(
        "space_invaders",
        NUM_ENVS,
        num_threads=threads,
        autoreset_mode="SameStep",
        **env.preprocessing,
    )
    vec.reset(seed=0)

    def bare() -> int:
        for action in actions:
            vec.step(action)
        return ITERS * NUM_ENVS

    bare()
    ale_rate = _best_rate(bare, repeats=3)
    vec.close()
    env_rate = _torchrl_rate(env, ITERS)
    encoded = env.append_transform(FrozenEncoder(NatureCNN(in_channels=1), num_stack=4))
    encoded_rate = _torchrl_rate(encoded, ITERS)
    env.close()
    return {
        "game": "SpaceInvaders",
        "num_envs": NUM_ENVS,
        "torch_threads": torch.get_num_threads(),
        "ale_vector_env_steps_per_s": ale_rate,
        "torchrl_env_steps_per_s": env_rate,
        "torchrl_env_frozen_nature_cnn_k4_steps_per_s": encoded_rate,
        "torchrl_overhead_us_per_batched_step": 1e6 * NUM_ENVS * (1 / env_rate - 1 / ale_rate),
    }
