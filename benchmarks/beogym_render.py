"""BeoGym splat rendering on one CPU core (GitHub issue 8): frames/s of the numba backend at
84 x 84 for 10k, 100k and 1M Gaussian street scenes, beside the thesis's GPU figure.

A synthetic sector stands in for a trained 3DGS one: Gaussians over a 100 m x 100 m campus of
street blocks (flat ground splats, building facades, tree crowns), SH degree 3, scales shrinking
with the count as a trained scene's do. The camera stands 1.5 m up in a street and looks along it
with a 90 degree FOV, so facades and the ground hide most of the sector. Each figure is the best
(and the median) of :data:`REPEATS` sweeps over :data:`VIEWS` poses along the street, after a
warm-up, with one torch thread and numba's kernels on the calling thread. The JSON also gives
the first-call JIT compile time (a fresh process with an empty numba cache, then one that loads
the cache), the share of Gaussians the spatial grid culls before projection, PSNR against the
reference rasteriser, the pure-torch backend (``render_torch``) on the same views when it
imports, and, on a machine with CUDA and gsplat, the ``gsplat`` backend (the scene uploaded once,
each frame synchronised) with its PSNR against the reference.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from navlab.envs.beogym import Gaussians, render_reference
from navlab.envs.beogym.render_cpu import prepare, render_cpu, render_cpu_stats

SIZES = (10_000, 100_000, 1_000_000)
TORCH_SIZES = (10_000, 100_000)  # the naive torch compositor would take minutes a frame at 1M
WIDTH = HEIGHT = 84
FOV_DEG = 90.0
SH_DEGREE = 3
VIEWS = 8
REPEATS = 20  # sweeps; the machine's noise makes a shorter best-of unsteady
TORCH_REPEATS = 1  # 1.6 s a frame at 10k, 14 s at 100k (2026-12-15); no JIT to warm up
EXTENT_M = 100.0
BLOCK_M = 25.0  # street grid pitch
STREET_M = 10.0  # street width, kerb to kerb
THESIS_GPU_FPS = 392.0  # 3DGS at 7000 iterations, 84 x 84, GPU (thesis ch. 5)

_CHILD = """
import time, numpy as np
t = time.perf_counter()
from navlab.envs.beogym import Gaussians
from navlab.envs.beogym.render_cpu import render_cpu
n = 64
rng = np.random.default_rng(0)
g = Gaussians(means=rng.normal(size=(n, 3)) + [0, 0, 5], quats=np.tile([1.0, 0, 0, 0], (n, 1)),
              scales=np.full((n, 3), 0.1), opacities=np.full(n, 0.5), sh=np.zeros((n, 16, 3)),
              sh_degree=3)
render_cpu(g, np.eye(4), np.array([[40.0, 0, 42], [0, 40, 42], [0, 0, 1]]), 84, 84)
print(time.perf_counter() - t)
"""


def street_scene(n: int, seed: int = 0) -> Gaussians:
    """A campus-like sector of ``n`` Gaussians: 45% ground, 40% facades, 15% tree crowns.

    World frame: x east, y north, z up, metres, the sector spanning [0, 100]^2. Streets run along
    x and y every :data:`BLOCK_M`; buildings fill each block up to the sidewalk, 6-20 m high.
    """
    rng = np.random.default_rng(seed)
    n_ground, n_facade = int(0.45 * n), int(0.40 * n)
    n_tree = n - n_ground - n_facade
    ground = rng.uniform(0, EXTENT_M, (n_ground, 2))
    # Two thirds of the ground splats on the streets, where the capture path ran.
    on_street = rng.random(n_ground) < 2 / 3
    axis = rng.integers(0, 2, n_ground)
    lane = np.round(ground[np.arange(n_ground), axis] / BLOCK_M) * BLOCK_M + rng.uniform(
        -STREET_M / 2, STREET_M / 2, n_ground
    )
    ground[on_street, axis[on_street]] = lane[on_street] % EXTENT_M
    means = [np.c_[ground, rng.normal(0, 0.02, n_ground)]]
    # Flat splats, thin across their plane, in-plane half their spacing or so.
    street_area = 2 * EXTENT_M * STREET_M * EXTENT_M / BLOCK_M
    spacing = np.where(
        on_street,
        math.sqrt(street_area / max(on_street.sum(), 1)),
        math.sqrt(EXTENT_M**2 / max((~on_street).sum(), 1)),
    )
    in_plane = rng.uniform(0.6, 1.2, (n_ground, 2)) * spacing[:, None]
    scales = [np.c_[in_plane, np.full(n_ground, 0.02)]]
    normals = [np.tile([0.0, 0.0, 1.0], (n_ground, 1))]

    lo = np.arange(0, EXTENT_M, BLOCK_M) + STREET_M / 2  # block walls along each axis
    hi = lo + BLOCK_M - STREET_M
    heights = rng.uniform(6, 20, (len(lo), len(lo)))
    side = rng.integers(0, 4, n_facade)  # 0/1: walls at x = lo/hi, 2/3: walls at y = lo/hi
    bx, by = rng.integers(0, len(lo), (2, n_facade))
    along = rng.uniform(0, 1, n_facade)
    wall_x = np.where(side == 0, lo[bx], hi[bx])
    wall_y = np.where(side == 2, lo[by], hi[by])
    x = np.where(side < 2, wall_x, lo[bx] + along * (hi[bx] - lo[bx]))
    y = np.where(side < 2, lo[by] + along * (hi[by] - lo[by]), wall_y)
    z = rng.uniform(0, 1, n_facade) * heights[bx, by]
    means.append(np.c_[x, y, z])
    area = 4 * len(lo) ** 2 * (BLOCK_M - STREET_M) * heights.mean()
    spacing = math.sqrt(area / max(n_facade, 1))
    scales.append(np.c_[rng.uniform(0.6, 1.2, (n_facade, 2)) * spacing, np.full(n_facade, 0.02)])
    normals.append(np.where((side < 2)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))

    # Street trees on the kerb lines, crowns 6 m up.
    trees = np.c_[rng.uniform(0, EXTENT_M, 80), rng.integers(0, 4, 80) * BLOCK_M]
    trees[:, 1] += rng.choice([-0.4, 0.4], 80) * STREET_M
    trees[::2] = trees[::2, ::-1]  # half of them along the other axis
    pick = rng.integers(0, len(trees), n_tree)
    crown = rng.normal(0, 1.0, (n_tree, 3)) + [0, 0, 6]
    means.append(np.c_[trees[pick], np.zeros(n_tree)] + crown)
    scales.append(rng.uniform(0.2, 0.6, (n_tree, 3)) * (len(trees) * 40 / n_tree) ** (1 / 3))
    normals.append(rng.normal(size=(n_tree, 3)))

    means, scales, normals = np.concatenate(means), np.concatenate(scales), np.concatenate(normals)
    perm = rng.permutation(n)  # a trained scene's order is no spatial order
    sh = rng.normal(0, 0.05, (n, (SH_DEGREE + 1) ** 2, 3))
    base = np.where(means[:, 2:3] < 0.1, [0.45, 0.45, 0.45], [0.7, 0.55, 0.45])
    base = np.where((np.arange(n) >= n_ground + n_facade)[:, None], [0.2, 0.5, 0.2], base)
    sh[:, 0] = (base + rng.normal(0, 0.08, (n, 3)) - 0.5) / 0.28209479177387814
    return Gaussians(
        means=means[perm],
        quats=_quats_to_normal(normals)[perm],
        scales=scales[perm],
        opacities=rng.uniform(0.5, 1.0, n),
        sh=sh[perm],
        sh_degree=SH_DEGREE,
    )


def _quats_to_normal(normals: np.ndarray) -> np.ndarray:
    """Unit wxyz quaternions turning local z onto each (unnormalised) normal."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    # Half-way rotation from z: q = (1 + n_z, -n_y, n_x, 0), normalised; n = -z turns about x.
    q = np.c_[1.0 + n[:, 2], -n[:, 1], n[:, 0], np.zeros(len(n))]
    q[n[:, 2] < -0.999999] = [0.0, 1.0, 0.0, 0.0]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def street_views(count: int = VIEWS) -> tuple[list[np.ndarray], np.ndarray]:
    """World-to-camera matrices (OpenCV) 1.5 m up along the street y = 50, looking east (with a
    little yaw), and the 90 degree FOV intrinsics."""
    f = 0.5 * WIDTH / math.tan(math.radians(FOV_DEG) / 2)
    K = np.array([[f, 0.0, WIDTH / 2], [0.0, f, HEIGHT / 2], [0.0, 0.0, 1.0]])
    views = []
    for k in range(count):
        yaw = 0.15 * math.sin(k)
        forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        down = np.array([0.0, 0.0, -1.0])
        right = np.cross(down, forward)
        campos = np.array([7.0 + 10.0 * k, 50.0 + 1.5 * math.cos(k), 1.5])
        view = np.eye(4)
        view[:3, :3] = np.stack([right, down, forward])
        view[:3, 3] = -view[:3, :3] @ campos
        views.append(view)
    return views, K


def _sweep_s(render: Callable[[np.ndarray], object], views: list, repeats: int) -> np.ndarray:
    """Seconds a frame of each of ``repeats`` sweeps over ``views``."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for view in views:
            render(view)
        times.append((time.perf_counter() - t) / len(views))
    return np.array(times)


def _fps(render: Callable[[np.ndarray], object], views: list, repeats: int) -> float:
    """Frames per second of the fastest of ``repeats`` sweeps over ``views``."""
    return 1.0 / float(_sweep_s(render, views, repeats).min())


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b) ** 2))
    return math.inf if mse == 0 else 10 * math.log10(1.0 / mse)


def _compile_s(tmp: Path) -> dict:
    """Import + first render in fresh processes: an empty numba cache, then the filled one."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp / "numba_cache"), "NUMBA_NUM_THREADS": "1"}
    runs = [
        float(subprocess.check_output([sys.executable, "-c", _CHILD], env=env, text=True))
        for _ in range(2)
    ]
    return {"first_call_cold_cache_s": runs[0], "first_call_warm_cache_s": runs[1]}


def _torch_renderer() -> Callable | None:
    try:
        from navlab.envs.beogym.render_torch import render_torch
    except ImportError:
        return None
    return render_torch


def _gsplat_renderer(g: Gaussians, K: np.ndarray, bg: tuple) -> Callable | str:
    """view -> image on gsplat with ``g`` uploaded to the GPU once, or why it cannot run."""
    if not torch.cuda.is_available():
        return "not run: no CUDA device"
    try:
        import gsplat  # noqa: F401
    except ImportError:
        return "not run: gsplat is not installed (pip install -e .[gsplat])"
    from navlab.envs.beogym.render_gsplat import render_gsplat_params
    from navlab.envs.beogym.render_torch import gaussians_to_torch

    params = gaussians_to_torch(g, "cuda")
    K32 = K.astype(np.float32)

    def draw(view: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            image = render_gsplat_params(
                **params, sh_degree=g.sh_degree, viewmat=view.astype(np.float32), K=K32,
                width=WIDTH, height=HEIGHT, background=bg,
            )
        return image.cpu().numpy()  # waits for the frame

    return draw


def beogym_render(tmp: Path) -> dict:
    torch.set_num_threads(1)
    views, K = street_views()
    bg = (0.6, 0.7, 0.9)
    render_torch = _torch_renderer()
    out: dict = {
        "width": WIDTH,
        "height": HEIGHT,
        "fov_deg": FOV_DEG,
        "sh_degree": SH_DEGREE,
        "views": VIEWS,
        "threads": 1,
        "thesis_gpu_fps": THESIS_GPU_FPS,
        **_compile_s(tmp),
        "sizes": {},
    }
    for n in SIZES:
        g = street_scene(n)
        t = time.perf_counter()
        scene = prepare(g)
        row: dict = {"prepare_s": time.perf_counter() - t, "cells": len(scene.cell_lo)}
        stats = [render_cpu_stats(scene, v, K, WIDTH, HEIGHT, background=bg)[1] for v in views]
        row["grid_culled_fraction"] = 1 - float(np.mean([s["in_cells"] / n for s in stats]))
        row["occlusion_skipped_fraction"] = float(
            np.mean([(s["in_cells"] - s["scanned"]) / n for s in stats])
        )
        row["projected_fraction"] = float(np.mean([s["projected"] / n for s in stats]))
        row["spans"] = float(np.mean([s["spans"] for s in stats]))
        seconds = _sweep_s(
            lambda v, scene=scene: render_cpu(scene, v, K, WIDTH, HEIGHT, background=bg),
            views,
            REPEATS,
        )
        row["cpu_fps"] = 1.0 / float(seconds.min())
        row["cpu_ms"] = 1000 * float(seconds.min())
        row["cpu_ms_median"] = 1000 * float(np.median(seconds))
        row["cpu_vs_thesis_gpu"] = row["cpu_fps"] / THESIS_GPU_FPS
        gsplat = _gsplat_renderer(g, K, bg)
        if callable(gsplat):
            _sweep_s(gsplat, views, 1)  # warm-up: CUDA context and kernels
            row["gsplat_fps"] = _fps(gsplat, views, REPEATS)
        else:
            out["gsplat"] = gsplat
        if n == SIZES[0]:
            ref = render_reference(g, views[0], K, WIDTH, HEIGHT, background=bg)
            row["psnr_vs_reference_db"] = _psnr(
                render_cpu(scene, views[0], K, WIDTH, HEIGHT, background=bg), ref
            )
            if callable(gsplat):
                row["gsplat_psnr_vs_reference_db"] = _psnr(gsplat(views[0]), ref)
        if render_torch is not None and n in TORCH_SIZES:

            def draw(v, g=g):
                return render_torch(g, v, K, WIDTH, HEIGHT, background=bg)
            row["torch_fps"] = _fps(draw, views[:1], TORCH_REPEATS)
            row["cpu_over_torch"] = row["cpu_fps"] / row["torch_fps"]
        out["sizes"][str(n)] = row
    out["torch_baseline"] = (
        f"render_torch on one view at {list(TORCH_SIZES)} Gaussians only (1M: minutes a frame)"
        if render_torch is not None
        else "navlab.envs.beogym.render_torch does not import: no torch baseline"
    )
    return out
