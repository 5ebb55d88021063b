"""`make bench`: measures the foundation's hot paths and writes JSON under benchmarks/results/.

Run one with ``python -m benchmarks.run NAME``; no name runs them all; ``--out DIR`` writes the
JSON there instead.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from navlab.storage import ShardWriter, atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results"
BENCHMARKS: dict[str, Callable[[Path], dict]] = {}


def benchmark(fn: Callable[[Path], dict]) -> Callable[[Path], dict]:
    BENCHMARKS[fn.__name__] = fn
    return fn


def _best_rate(fn: Callable[[], int], repeats: int = 5) -> float:
    """Items per second of the fastest of ``repeats`` calls (fn returns its item count)."""
    best = 0.0
    for _ in range(repeats):
        t = time.perf_counter()
        n = fn()
        best = max(best, n / (time.perf_counter() - t))
    return best


def _synthetic_play(
    root: Path, frames: int, episode_length: int = 1000, reward_rate: float = 0.0
) -> Path:
    columns = {"reward": np.float32, "terminal": bool, "truncated": bool, "episode": np.int64}
    rng = np.random.default_rng(0)
    chunk = rng.integers(0, 256, (episode_length, 84, 84), dtype=np.uint8)
    with ShardWriter(root, frame_shape=(84, 84), columns=columns, shard_size=10_000) as w:
        for ep in range(frames // episode_length):
            terminal = np.zeros(episode_length, bool)
            terminal[-1] = True
            w.extend(
                chunk,
                reward=(rng.random(episode_length) < reward_rate).astype(np.float32),
                terminal=terminal,
                truncated=np.zeros(episode_length, bool),
                episode=np.full(episode_length, ep),
            )
    return root


@benchmark
def tcn_sampler(tmp: Path) -> dict:
    """Triplet index draws per second on a 1M-frame index (1000 episodes of 1000 frames)."""
    from navlab.samplers import PlayIndex, TCNSampler

    starts = np.arange(0, 1_000_000, 1000)
    sampler = TCNSampler(PlayIndex.from_episodes(starts, starts + 1000))
    rng = np.random.default_rng(0)
    rate = _best_rate(lambda: len(sampler.sample(rng, 4096)["anchor"]))
    return {"triplets_per_s": rate, "batch": 4096, "index_frames": 1_000_000}


class _NaiveVEP:
    """Upstream-style VEP draws: a sorted value -> frame table per task, per-item Python scans."""

    def __init__(self, values, task, episode_end, v_thresh=0.05, d_thresh=4):
        self.tables = {}
        for t in np.unique(task[task >= 0]):
            frames = np.flatnonzero(task == t)
            order = frames[np.argsort(values[frames], kind="stable")]
            self.tables[t] = ([float(values[f]) for f in order], [int(f) for f in order])
        self.episode_end, self.v_thresh, self.d_thresh = episode_end, v_thresh, d_thresh

    def draw(self, n, rng):
        import bisect

        out = []
        while len(out) < n:
            g = 1.0 - rng.random()
            for keys, frames in self.tables.values():
                i = min(bisect.bisect_left(keys, g - self.v_thresh), len(keys) - 1)
                anchor = frames[i]
                end = int(self.episode_end[anchor])
                positive = min(anchor + 1 + int(rng.integers(self.d_thresh)), end - 2)
                out.append((anchor, positive, int(rng.integers(positive + 1, end))))
        return len(out)


@benchmark
def vep_sampler(tmp: Path) -> dict:
    """VEP triplet draws per second on a 1M-frame index (2 tasks, sparse rewards), against an
    upstream-style per-item Python scan."""
    from navlab.samplers import PlayIndex, VEPSampler

    starts = np.arange(0, 1_000_000, 1000)
    rng = np.random.default_rng(0)
    reward = (rng.random(1_000_000) < 0.01).astype(np.float32)
    index = PlayIndex.from_episodes(
        starts, starts + 1000, task=np.arange(len(starts)) % 2, reward=reward
    )
    t = time.perf_counter()
    sampler = VEPSampler(index)
    build_s = time.perf_counter() - t
    rate = _best_rate(lambda: len(sampler.sample(rng, 4096)["anchor"]))
    keep = sampler.returns > 0
    task = np.where(keep, np.arange(10**6) // 1000 % 2, -1)
    naive = _NaiveVEP(sampler.returns, task, np.repeat(starts + 1000, 1000))
    naive_rate = _best_rate(lambda: naive.draw(4096, rng), repeats=3)
    return {
        "index_frames": 1_000_000,
        "valued_frames": int(keep.sum()),
        "build_s": build_s,
        "triplets_per_s": rate,
        "naive_python_triplets_per_s": naive_rate,
        "batch": 4096,
    }


@benchmark
def frame_gather(tmp: Path) -> dict:
    """Random gathers of single frames and 4-stacks from a memory-mapped 50k-frame dataset."""
    from navlab.storage import FrameDataset

    t = time.perf_counter()
    ds = FrameDataset(_synthetic_play(tmp / "play", 50_000))
    write_s = time.perf_counter() - t
    rng = np.random.default_rng(0)
    single = _best_rate(lambda: len(ds.frames(rng.integers(0, len(ds), 3 * 256))))
    stacked = _best_rate(lambda: len(ds.stacked(rng.integers(0, len(ds), 3 * 256), k=4)))
    return {
        "frames": 50_000,
        "write_frames_per_s": 50_000 / write_s,
        "gather_frames_per_s": single,
        "gather_stacks4_per_s": stacked,
    }


@benchmark
def pretrain_step(tmp: Path) -> dict:
    """TCN step of a Nature-CNN (batch 32 triplets): the share of time the data path costs."""
    from datamodules.atari_play import PlayFrames, SampledBatches
    from navlab.encoders import NatureCNN
    from navlab.pretrain import EncoderPretrainModule, TripletCriterion
    from navlab.samplers import TCNSampler
    from navlab.storage import FrameDataset

    frames = PlayFrames([FrameDataset(_synthetic_play(tmp / "play", 20_000))])
    batches = SampledBatches(
        frames, TCNSampler(frames.index()), batch_size=32, frame_stack=1, seed=0
    )
    module = EncoderPretrainModule(
        NatureCNN(in_channels=1),
        TripletCriterion(),
        lambda p: torch.optim.Adam(p, lr=1e-4),
    )
    opt = torch.optim.Adam(module.encoder.parameters(), lr=1e-4)

    def step(batch):
        opt.zero_grad()
        module.criterion(module.encoder, batch)["loss"].backward()
        opt.step()

    fixed = batches[0]
    n = 30
    for i in range(3):
        step(batches[i])
    t = time.perf_counter()
    for _ in range(n):
        step(fixed)
    compute = (time.perf_counter() - t) / n
    t = time.perf_counter()
    for i in range(n):
        batches[i]
    data = (time.perf_counter() - t) / n
    return {
        "threads": torch.get_num_threads(),
        "step_s_preloaded": compute,
        "batch_load_s": data,
        "data_share_single_process": data / (data + compute),
    }


def _tree_pss_mb(pid: int) -> float:
    """Proportional set size of a process and its descendants (shared pages split fairly), MB."""
    total, todo = 0, [pid]
    while todo:
        p = todo.pop()
        try:
            rollup = Path(f"/proc/{p}/smaps_rollup").read_text()
            total += next(
                int(line.split()[1]) for line in rollup.splitlines() if line.startswith("Pss:")
            )
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except (FileNotFoundError, ProcessLookupError, StopIteration):
            continue
    return total / 1024


@benchmark
def pretrain_memory(tmp: Path) -> dict:
    """Peak memory (PSS of the process tree) of navlab-pretrain, VEP, over a 1M-frame dataset."""
    import subprocess
    import sys

    frames = int(os.environ.get("NAVLAB_BENCH_FRAMES", 1_000_000))
    steps = int(os.environ.get("NAVLAB_BENCH_STEPS", 1000))
    workers = int(os.environ.get("NAVLAB_BENCH_WORKERS", 0))
    root = _synthetic_play(tmp / "data" / "atari_play" / "SpaceInvaders", frames, reward_rate=0.01)
    disk_gb = sum(f.stat().st_size for f in root.iterdir()) / 1e9
    cmd = [
        str(Path(sys.executable).parent / "navlab-pretrain"),
        "objective=vep",
        f"paths.data_dir={tmp / 'data'}",
        "data.games=[SpaceInvaders]",
        f"hydra.run.dir={tmp / 'run'}",
        f"trainer.max_steps={steps}",
        "trainer.enable_progress_bar=false",
        "probe.enabled=false",
        "trainer.val_check_interval=500",
        f"data.datamodule.num_workers={workers}",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    peak, t = 0.0, time.perf_counter()
    while proc.poll() is None:
        peak = max(peak, _tree_pss_mb(proc.pid))
        time.sleep(0.5)
    if proc.returncode:
        raise RuntimeError(proc.stderr.read()[-2000:])
    return {
        "frames": frames,
        "disk_gb": disk_gb,
        "steps": steps,
        "workers": workers,
        "peak_pss_mb": peak,
        "wall_s": time.perf_counter() - t,
    }


@benchmark
def rl_env(tmp: Path) -> dict:
    """Steps/s of the TorchRL Atari env, raw and with a FrozenEncoder (benchmarks/rl_env.py)."""
    from benchmarks.rl_env import rl_env as measure

    return measure(tmp)


@benchmark
def rl_ppo(tmp: Path) -> dict:
    """PPO steps/s on a frozen Nature-CNN: navlab, Stable-Baselines3 and the limit
    (benchmarks/rl_ppo.py)."""
    from benchmarks.rl_ppo import rl_ppo as measure

    return measure(tmp)


@benchmark
def rl_collectors(tmp: Path) -> dict:
    """PPO training steps/s with collector=single, multi_sync and ray, 2 workers
    (benchmarks/rl_collectors.py)."""
    from benchmarks.rl_collectors import rl_collectors as measure

    return measure(tmp)


@benchmark
def streetlearn_render(tmp: Path) -> dict:
    """StreetLearn views/s rendered and navlab/StreetLearn-v0 steps/s (warm and cold panorama
    cache, PNG and JPEG), one OpenCV thread, beside SEVN's figure (benchmarks/streetlearn.py)."""
    from benchmarks.streetlearn import streetlearn_render as measure

    return measure(tmp)


@benchmark
def pointnav_render(tmp: Path) -> dict:
    """PointNav FPV 84x84 and BEV 64x64 views/s, alone and together, and record_fpv_bev
    frames/s, one core, beside the >= 500 samples/s target and CARLA (benchmarks/pointnav.py)."""
    from benchmarks.pointnav import pointnav_render as measure

    return measure(tmp)


@benchmark
def bev_modules(tmp: Path) -> dict:
    """Per-module inference ms of the BEV navigation system (encoder, decoder, LSTM, ASC, TSC,
    policy, planner and both paths), batch 1 with 1 and all threads, batch 32 frames/s
    (benchmarks/bev_modules.py)."""
    from benchmarks.bev_modules import bev_modules as measure

    del tmp
    return measure()


@benchmark
def campus_ingest(tmp: Path) -> dict:
    """Campus ingest MB/s of bag (read + decode + JPEG write) on raw and compressed 640x480
    3-camera bags beside cv2.imdecode + cv2.imwrite alone, and peak memory for two bag lengths
    (benchmarks/campus.py)."""
    from benchmarks.campus import campus_ingest as measure

    return measure(tmp)


@benchmark
def beogym_render(tmp: Path) -> dict:
    """BeoGym splat frames/s at 84x84 on one core for 10k, 100k and 1M Gaussian street scenes
    (numba CPU backend), JIT compile time, grid culling, PSNR vs the reference, beside the torch
    backend and the thesis's 392 GPU FPS (benchmarks/beogym_render.py)."""
    from benchmarks.beogym_render import beogym_render as measure

    return measure(tmp)


@benchmark
def beogym_env(tmp: Path) -> dict:
    """BeoGym step latency on the synthetic campus (ordinary steps and the worst at a sector
    switch) and the 1280 x 720 Fig. 5.1 frame rate (benchmarks/beogym_env.py)."""
    from benchmarks.beogym_env import beogym_env as measure

    return measure(tmp)

def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("names", nargs="*", choices=[[], *BENCHMARKS], default=[])
    parser.add_argument(
        "--out", type=Path, default=RESULTS, help=f"folder for NAME.json (default {RESULTS})"
    )
    args = parser.parse_args()
    names = args.names or list(BENCHMARKS)
    args.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(os.cpu_count() or 1)
    machine = {
        "cpus": os.cpu_count(),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "date": time.strftime("%Y-%m-%d"),
    }
    for name in names:
        with tempfile.TemporaryDirectory() as tmp:
            result = {"benchmark": name, "machine": machine, **BENCHMARKS[name](Path(tmp))}
        atomic_write_json(args.out / f"{name}.json", result)
        print(name, {k: v for k, v in result.items() if k not in ("machine", "benchmark")})


if __name__ == "__main__":
    main()
