"""PPO throughput on a frozen encoder: navlab against Stable-Baselines3 and against the limit.

Every side plays SpaceInvaders through one frozen, randomly initialised 512-d Nature-CNN (one
frame in; seeded, so every side has the same weights) and its policy reads the embeddings of
the last 4 frames (2048 features) with linear policy and value heads, at the ``ppo=cpu``
preset's sizes: 1024 steps per batch, minibatches of 256, 4 epochs, lr 2.5e-4.

- navlab: ``train_ppo`` on ``make_env`` + ``FrozenEncoder(num_stack=4)``, 8 envs, one torch
  thread (navlab-rl's ``threads`` default). The encoder runs once per env step, in collection;
  the updates read stored embeddings. Collection-only: the same env and actor in a TorchRL
  ``Collector``, no updates.
- SB3: ``PPO("CnnPolicy")``, 2 envs, its default heads made linear (``net_arch=[]``), at one
  torch thread and at torch's default (one per core); the ratio takes the faster. Its env is
  ale-py's C++ vector env behind a small ``VecEnv`` adapter: navlab's own emulation and
  preprocessing (30 no-ops, frame skip 4 with max-pool, FIRE reset, 84x84 grey, 4 frames
  stacked in C++, zeros in front after a reset), so the comparison isolates the PPO stacks.
  (SB3's usual ``make_atari_env`` needs OpenCV, which this venv lacks, and steps its
  envs one after the other in Python.) Its features extractor runs the frozen CNN on each of
  the 4 stacked frames and concatenates the embeddings, oldest first: navlab's input, except
  that a new game's stack holds zero frames where ``FrozenEncoder`` repeats the first
  embedding. SB3 stores observations, not features, so the CNN embeds 4 frames per sample in
  collection and again in every minibatch of every epoch (``encoder_images_per_trained_step``
  counts it: 1 + 4 epochs, times 4 frames).
- limit: ale-py's vector env alone (8 envs, random actions; ``benchmarks/rl_env.py``) and the
  CNN alone at batch 8 (uint8 to float included). One process that steps the env and then
  embeds cannot beat ``1 / (1 / env + 1 / cnn)`` (the issue's "combined limit"); perfect
  overlap of the two would give ``min(env, cnn)``.

Steady rates leave out the first batch (collector start-up, first allocations).
"""

from __future__ import annotations

import copy
import csv
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from torch import nn

GAME = "SpaceInvaders"
EMBEDDING_DIM = 512
NUM_STACK = 4
NAVLAB_ENVS = 8
SB3_ENVS = 2
FRAMES_PER_BATCH = 1024
MINIBATCH = 256
EPOCHS = 4
LR = 2.5e-4
NAVLAB_BATCHES = 16  # training batches; the first is left out of the steady rate
COLLECT_BATCHES = 6
SB3_BATCHES = 3


@contextmanager
def _threads(n: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class _ImageCounter:
    """Counts the images a module embeds (a forward hook on its (N, C, H, W) input)."""

    def __init__(self, module: nn.Module) -> None:
        self.images = 0
        module.register_forward_hook(self._count)

    def _count(self, module: nn.Module, args: tuple, output: torch.Tensor) -> None:
        self.images += args[0].shape[0]


def _frozen_cnn() -> nn.Module:
    from navlab.encoders import NatureCNN

    torch.manual_seed(0)
    return NatureCNN(in_channels=1, embedding_dim=EMBEDDING_DIM).requires_grad_(False).eval()


def _navlab_env(cnn: nn.Module, seed: int):
    from torchrl.envs import TransformedEnv

    from navlab.rl import FrozenEncoder, make_env

    return TransformedEnv(
        make_env(GAME, num_envs=NAVLAB_ENVS, seed=seed),
        FrozenEncoder(cnn, num_stack=NUM_STACK),
    )


def ppo_config(batches: int, **overrides):
    """The ``PPOConfig`` of these runs: ``batches`` of ``FRAMES_PER_BATCH``, no evaluations."""
    from navlab.rl import PPOConfig

    return PPOConfig(
        total_frames=batches * FRAMES_PER_BATCH,
        frames_per_batch=FRAMES_PER_BATCH,
        minibatch_size=MINIBATCH,
        epochs=EPOCHS,
        lr=LR,
        checkpoint_every=10**6,
        eval_every=0,
        **overrides,
    )


def steady_span(metrics: str | Path) -> tuple[float, float]:
    """(steps/s, seconds) of a run's ``metrics.csv`` from its first row to its last: the run
    without its first batch."""
    with open(metrics) as f:
        rows = list(csv.DictReader(f))
    first, last = rows[0], rows[-1]
    seconds = float(last["wall_s"]) - float(first["wall_s"])
    return (int(last["frames"]) - int(first["frames"])) / seconds, seconds


def _navlab(cnn: nn.Module, tmp: Path) -> dict:
    """navlab's training and collection-only steps/s, one torch thread."""
    from torchrl.collectors import Collector

    from navlab.rl import make_heads, train_ppo

    cfg = ppo_config(NAVLAB_BATCHES)
    counter = _ImageCounter(cnn)
    with _threads(1):
        torch.manual_seed(0)
        summary = train_ppo(_navlab_env(cnn, seed=0), cfg, tmp / "navlab")
        images_per_step = counter.images / summary["frames"]
        train_rate, _ = steady_span(summary["metrics"])

        env = _navlab_env(cnn, seed=1)
        actor, _ = make_heads(env)
        collector = Collector(
            env,
            actor,
            frames_per_batch=FRAMES_PER_BATCH,
            total_frames=COLLECT_BATCHES * FRAMES_PER_BATCH,
            auto_register_policy_transforms=False,
        )
        stamps = []
        for _ in collector:
            stamps.append(time.perf_counter())
        collector.shutdown()
    collect_rate = (len(stamps) - 1) * FRAMES_PER_BATCH / (stamps[-1] - stamps[0])
    return {
        "train_steps_per_s": train_rate,
        "train_steps_per_s_whole_run": summary["steps_per_s"],
        "collect_steps_per_s": collect_rate,
        "encoder_images_per_trained_step": images_per_step,
        "frames": summary["frames"],
        "torch_threads": 1,
    }


def _sb3_extractor(encoder: nn.Module):
    """An SB3 features extractor class that embeds each stacked frame with ``encoder``."""
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    class FrozenFrameEmbeddings(BaseFeaturesExtractor):
        def __init__(self, observation_space) -> None:
            super().__init__(observation_space, features_dim=NUM_STACK * EMBEDDING_DIM)
            self.encoder = encoder

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            """(N, k, 84, 84) float in [0, 1] (SB3 scales uint8 images) -> (N, k * D)."""
            n, k, h, w = obs.shape
            with torch.no_grad():
                return self.encoder(obs.reshape(n * k, 1, h, w)).reshape(n, -1)

    return FrozenFrameEmbeddings


def _sb3_ale_vec_env(num_envs: int):
    """ale-py's C++ vector env (navlab's preprocessing, 4 stacked frames) as an SB3 VecEnv."""
    import numpy as np
    from ale_py.vector_env import AtariVectorEnv
    from stable_baselines3.common.vec_env import VecEnv

    from navlab.envs.atari import PREPROCESSING, rom_id

    class AleVecEnv(VecEnv):
        def __init__(self) -> None:
            # BatchedAtariEnv's settings at frame_stack=4, the reward clipped in C++.
            self.vec = AtariVectorEnv(
                rom_id(GAME),
                num_envs,
                num_threads=min(num_envs, os.cpu_count() or 1),
                autoreset_mode="SameStep",  # SB3's contract: a done step returns the next reset
                **{
                    **PREPROCESSING,
                    "stack_num": NUM_STACK,
                    "use_fire_reset": True,
                    "episodic_life": False,
                    "reward_clipping": True,
                    "repeat_action_probability": 0.0,
                },
            )
            self.render_mode = None
            super().__init__(
                num_envs, self.vec.single_observation_space, self.vec.single_action_space
            )

        def reset(self) -> np.ndarray:
            seeds = None if None in self._seeds else np.asarray(self._seeds, np.int64)
            obs, _ = self.vec.reset(seed=seeds)
            self._seeds = [None] * num_envs
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = actions.astype(np.int64)

        def step_wait(self) -> tuple:
            obs, reward, terminated, truncated, info = self.vec.step(self._actions)
            done = terminated | truncated
            infos: list[dict] = [{} for _ in range(num_envs)]
            for i in np.flatnonzero(done):
                infos[i]["terminal_observation"] = info["final_obs"][i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            return obs, reward.astype(np.float32), done, infos

        def close(self) -> None:
            self.vec.close()

        def get_attr(self, attr_name: str, indices=None) -> list:
            return [getattr(self, attr_name)] * len(self._get_indices(indices))

        def set_attr(self, attr_name: str, value, indices=None) -> None:
            raise NotImplementedError("AleVecEnv.set_attr")

        def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list:
            raise NotImplementedError("AleVecEnv.env_method")

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            return [False] * len(self._get_indices(indices))

    return AleVecEnv()


def _sb3(cnn: nn.Module, threads: int) -> dict:
    """SB3 PPO's training and collection steps/s with its own copy of the frozen CNN."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor

    class Clock(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.starts: list[float] = []
            self.ends: list[float] = []

        def _on_rollout_start(self) -> None:
            self.starts.append(time.perf_counter())

        def _on_rollout_end(self) -> None:
            self.ends.append(time.perf_counter())

        def _on_training_end(self) -> None:
            self.starts.append(time.perf_counter())  # closes the last update

        def _on_step(self) -> bool:
            return True

    encoder = copy.deepcopy(cnn)
    counter = _ImageCounter(encoder)
    venv = VecMonitor(_sb3_ale_vec_env(SB3_ENVS))
    with _threads(threads):
        model = PPO(
            "CnnPolicy",
            venv,
            n_steps=FRAMES_PER_BATCH // SB3_ENVS,
            batch_size=MINIBATCH,
            n_epochs=EPOCHS,
            learning_rate=LR,
            gamma=0.99,
            gae_lambda=0.95,
            clip_range=0.1,
            ent_coef=0.01,
            vf_coef=0.5,
            max_grad_norm=0.5,
            # Orthogonal init would overwrite the frozen CNN; the heads keep torch's default
            # init, as navlab's do. No hidden layers: linear heads on the 2048 features.
            policy_kwargs={
                "features_extractor_class": _sb3_extractor(encoder),
                "net_arch": [],
                "ortho_init": False,
            },
            seed=0,
            device="cpu",
        )
        used = model.policy.features_extractor.encoder.parameters()
        if not all(torch.equal(a, b) for a, b in zip(used, cnn.parameters(), strict=True)):
            raise RuntimeError("rl_ppo: SB3 changed the frozen CNN's weights")
        clock = Clock()
        model.learn(total_timesteps=SB3_BATCHES * FRAMES_PER_BATCH, callback=clock)
    venv.close()
    steady = range(1, SB3_BATCHES)
    train_s = clock.starts[-1] - clock.starts[1]
    collect_s = sum(clock.ends[i] - clock.starts[i] for i in steady)
    return {
        "train_steps_per_s": len(steady) * FRAMES_PER_BATCH / train_s,
        "collect_steps_per_s": len(steady) * FRAMES_PER_BATCH / collect_s,
        "encoder_images_per_trained_step": counter.images / model.num_timesteps,
        "torch_threads": threads,
    }


def _cnn_images_per_s(cnn: nn.Module, batch: int) -> float:
    """Frozen-encoder inference at ``batch`` frames, uint8 to float included, as in collection."""
    from benchmarks.run import _best_rate
    from navlab.encoders import to_float_image

    frames = torch.randint(0, 256, (batch, 1, 84, 84), dtype=torch.uint8)
    calls = 200

    def run() -> int:
        with torch.inference_mode():
            for _ in range(calls):
                cnn(to_float_image(frames))
        return calls * batch

    run()
    return _best_rate(run, repeats=3)


def rl_ppo(tmp: Path) -> dict:
    """The figures of the module docstring, measured in this one process."""
    from benchmarks.rl_env import rl_env

    load = os.getloadavg()[0]  # other processes on these cores slow every figure
    cnn = _frozen_cnn()
    cpus = os.cpu_count() or 1
    with _threads(1):
        env_rates = rl_env(tmp)
    cnn_rates = {}
    for threads in sorted({1, cpus}):
        with _threads(threads):
            cnn_rates[threads] = _cnn_images_per_s(cnn, NAVLAB_ENVS)
    ale = env_rates["ale_vector_env_steps_per_s"]
    best_cnn = max(cnn_rates.values())
    serial, overlapped = 1 / (1 / ale + 1 / best_cnn), min(ale, best_cnn)
    navlab = {
        **_navlab(cnn, tmp),
        # The stages below collection, random actions, no policy (benchmarks/rl_env.py).
        "torchrl_env_steps_per_s": env_rates["torchrl_env_steps_per_s"],
        "torchrl_env_frozen_cnn_steps_per_s": env_rates[
            "torchrl_env_frozen_nature_cnn_k4_steps_per_s"
        ],
    }
    result: dict = {
        "game": GAME,
        "settings": {
            "encoder": f"NatureCNN(1 frame in, {EMBEDDING_DIM}-d), frozen, seed 0",
            "embedding_stack": NUM_STACK,
            "navlab_envs": NAVLAB_ENVS,
            "sb3_envs": SB3_ENVS,
            "frames_per_batch": FRAMES_PER_BATCH,
            "minibatch_size": MINIBATCH,
            "epochs": EPOCHS,
            "lr": LR,
            "navlab_batches": NAVLAB_BATCHES,
            "sb3_batches": SB3_BATCHES,
        },
        "navlab": navlab,
        "limit": {
            "ale_vector_env_steps_per_s": ale,
            **{f"cnn_batch{NAVLAB_ENVS}_images_per_s_{t}_threads": r for t, r in cnn_rates.items()},
            "serial_steps_per_s": serial,
            "overlapped_steps_per_s": overlapped,
        },
        "navlab_over_serial_limit": navlab["train_steps_per_s"] / serial,
        "navlab_over_overlapped_limit": navlab["train_steps_per_s"] / overlapped,
    }
    try:
        import stable_baselines3
    except ImportError as exc:
        result["sb3"] = f"not measured: stable_baselines3 is not importable ({exc})"
    else:
        runs = [_sb3(cnn, t) for t in sorted({1, cpus})]
        best = max(run["train_steps_per_s"] for run in runs)
        result["sb3"] = {"version": stable_baselines3.__version__, "runs": runs}
        result["navlab_over_sb3"] = navlab["train_steps_per_s"] / best
    result["load_avg_1min"] = {"start": load, "end": os.getloadavg()[0]}
    return result
