"""BeoGym episode steps (GitHub issue 8): step latency of ``navlab/BeoGym-v0`` on the synthetic
campus, worst case at a sector switch beside ordinary steps, and the Fig. 5.1 frame rate.

The scene is what a user builds offline: ``data=campus_synthetic`` bags -> ``campus_ingest`` ->
``campus_sectors`` -> ``beogym_sectors`` (no refinement), called as functions. A pure-pursuit
driver follows the recording's own LiDAR trajectory (the road it drove), carried into the
current sector's frame, so the robot crosses every sector boundary; each ``env.step`` is timed
(one torch thread, numba on the calling thread, the next sector prefetched on a background
thread as the env does by default). A collision or the end of the trajectory starts the drive
again from the next sector. The Fig. 5.1 figure is ``render_cpu`` frames/s of each sector at
1280 x 720 (the thesis's 3DGS: 392 FPS at 84 x 84 on a GPU; no 1280 x 720 figure there).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from navlab.campus.ingest import ingest
from navlab.campus.maps import FREE
from navlab.campus.sectors import SEQUENCE_GRAPH, read_sequence_graph
from navlab.campus.session import build_sectors
from navlab.campus.sync import estimate_offsets
from navlab.campus.synthetic import write_synthetic_session
from navlab.envs.beogym.build import build_splat_sectors
from navlab.envs.beogym.env import BENCHMARK_SIZE, BeoGymEnv
from navlab.envs.beogym.motion import intrinsics
from navlab.envs.beogym.render_cpu import render_cpu

SECONDS = 24.0  # of recording: ~21 m of road at 1 m/s after the still start
IMAGES_PER_SECTOR = 300  # five cameras at 15 Hz: a sector per 4 s, ~4 m of road
LOOKAHEAD_M = 2.0
SYNC = {"percentile": 100.0, "threshold_px": 0.2}  # conf/data/campus_ingest.yaml
FIG_5_1_REPEATS = 3


def campus_scene(root: Path) -> Path:
    """A synthetic campus session with maps, sequence graph and splat sectors."""
    truth = write_synthetic_session(root / "bags", seed=0, seconds=SECONDS, formats=("ros1",))
    session = ingest(
        [truth.bags["ros1"]],
        root / "session",
        extrinsics=truth.T_lidar_cam,
        progress=False,
        **truth.topics,
    )
    estimate_offsets(session, **SYNC)
    build_sectors(session, images_per_sector=IMAGES_PER_SECTOR)
    build_splat_sectors(session, max_gaussians=200_000)
    return session


def _track(session: Path) -> tuple[np.ndarray, dict[int, np.ndarray], dict[int, int]]:
    """The recorded trajectory's (M, 3) world positions, each sector's T_sector_world, and the
    index of each sector's first scan on the trajectory."""
    poses = np.load(session / "poses.npz")
    graph = read_sequence_graph(session / SEQUENCE_GRAPH)
    frames = {n.index: np.linalg.inv(n.T_world_sector) for n in graph.nodes}
    first = {
        n.index: int(np.searchsorted(poses["t_ns"], n.scan_stamps_ns[0])) for n in graph.nodes
    }
    return poses["T"][:, :3, 3], frames, first


def _pursuit(env: BeoGymEnv, track_world: np.ndarray, frames: dict[int, np.ndarray], k: int):
    """(throttle, steer, next k): steer towards the first track point LOOKAHEAD_M ahead."""
    pose = env.pose
    track = _in(frames[pose.sector], track_world)
    dist = np.linalg.norm(track[:, :2] - pose.xyz[:2], axis=1)
    k = int(k + np.argmin(dist[k : k + 400]))
    ahead = np.flatnonzero(dist[k:] >= LOOKAHEAD_M)
    if len(ahead) == 0:
        return None
    target = track[k + ahead[0], :2] - pose.xyz[:2]
    error = math.atan2(target[1], target[0]) - pose.rpy[2]
    error = (error + math.pi) % (2 * math.pi) - math.pi
    return 0.0, float(np.clip(2.0 * error, -1.0, 1.0)), k


def _in(T_sector_world: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T_sector_world[:3, :3].T + T_sector_world[:3, 3]


def _goal(env: BeoGymEnv, track_world: np.ndarray, frames: dict[int, np.ndarray]) -> list:
    """[sector, x, y]: the last recorded position on a FREE cell of the last sector."""
    last = max(frames)
    maps = env.scene.maps(last)
    track = _in(frames[last], track_world)
    rows, cols, inside = maps.cell_of(track[:, :2])
    free = inside & (maps.occupancy[np.where(inside, rows, 0), np.where(inside, cols, 0)] == FREE)
    k = int(np.flatnonzero(free)[-1])
    return [last, float(track[k, 0]), float(track[k, 1])]


def _start(
    env: BeoGymEnv, track_world: np.ndarray, frames: dict[int, np.ndarray], sector: int, first: int
) -> int | None:
    """Resets the env at the first recorded position from index ``first`` on that it may stand
    on in ``sector`` (the LiDAR sees no ground right under itself, so the very first may be
    unknown), with the goal at the end of the road; returns the position's index."""
    goal = _goal(env, track_world, frames)
    track = _in(frames[sector], track_world)
    for k in range(first, len(track) - 1, 5):
        heading = track[min(k + 50, len(track) - 1), :2] - track[k, :2]
        yaw = math.atan2(heading[1], heading[0])
        start = [sector, float(track[k, 0]), float(track[k, 1]), yaw]
        try:
            env.reset(seed=0, options={"start": start, "goal": goal})
        except ValueError:
            continue
        return k
    return None


def drive(session: Path) -> dict[str, Any]:
    """Times every step of pursuit drives along the recorded road, one from each sector but the
    last to the end of the road."""
    track_world, frames, firsts = _track(session)
    env = BeoGymEnv(scene=session, actions="continuous", max_steps=10_000, backend="cpu")
    env.reset(seed=0)  # compiles and warms the renderer
    normal, switch, collisions, successes, drives = [], [], 0, 0, 0
    for sector in sorted(frames)[:-1]:
        k = _start(env, track_world, frames, sector, firsts[sector])
        if k is None:
            continue
        drives += 1
        while (command := _pursuit(env, track_world, frames, k)) is not None:
            throttle, steer, k = command
            t = time.perf_counter()
            _, _, terminated, _, info = env.step(np.array([throttle, steer], np.float32))
            dt = (time.perf_counter() - t) * 1e3
            (switch if info["switched"] else normal).append(dt)
            collisions += info["collided"]
            successes += info["success"]
            if terminated:
                break
    env.close()
    return {
        "drives": drives,
        "steps": len(normal) + len(switch),
        "switches": len(switch),
        "successes": successes,
        "collisions": collisions,
        "normal_step_ms": {
            "median": float(np.median(normal)),
            "p99": float(np.percentile(normal, 99)),
            "max": float(np.max(normal)),
        },
        "switch_step_ms": {"max": float(np.max(switch)) if switch else None, "all": switch},
    }


def fig_5_1(session: Path) -> dict[str, float]:
    """render_cpu frames/s of each sector at 1280 x 720 from its first recorded pose."""
    env = BeoGymEnv(scene=session, fpv_size=list(BENCHMARK_SIZE), backend="cpu", prefetch=False)
    width, height = BENCHMARK_SIZE
    K = intrinsics(width, height, 90.0)
    out = {}
    for sector in env.scene.ids:
        env.reset(seed=sector)
        g = env.scene.gaussians(env.pose.sector)
        view = env.motion.viewmat(env.pose)
        render_cpu(g, view, K, width, height)
        best = math.inf
        for _ in range(FIG_5_1_REPEATS):
            t = time.perf_counter()
            render_cpu(g, view, K, width, height)
            best = min(best, time.perf_counter() - t)
        out[str(sector)] = 1.0 / best
    env.close()
    return out


def beogym_env(tmp: Path) -> dict[str, Any]:
    """Builds the scene, drives it, and measures the 1280 x 720 frame rate."""
    torch.set_num_threads(1)
    t = time.perf_counter()
    session = campus_scene(tmp)
    build_s = time.perf_counter() - t
    graph = read_sequence_graph(session / SEQUENCE_GRAPH)
    result = drive(session)
    fps = fig_5_1(session)
    print(
        f"{len(graph.nodes)} sectors; {result['steps']} steps, {result['switches']} switches: "
        f"normal median {result['normal_step_ms']['median']:.1f} ms, "
        f"p99 {result['normal_step_ms']['p99']:.1f} ms; worst switch "
        f"{result['switch_step_ms']['max']} ms; 1280x720 FPS {fps}"
    )
    return {
        "scene": {
            "seconds": SECONDS,
            "images_per_sector": IMAGES_PER_SECTOR,
            "sectors": len(graph.nodes),
            "build_s": build_s,
        },
        "fpv": [84, 84],
        "threads": 1,
        **result,
        "fig_5_1_fps_1280x720": fps,
    }
