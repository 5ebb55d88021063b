"""A tiny synthetic BeoGym scene: a sloped corridor cut into sectors with their own frames.

World (x east, y north, z up): the ground is the plane ``z = SLOPE * x`` along a corridor
``|y| < HALF_WIDTH`` from ``x = -1`` on; outside it nothing is known. A box obstacle stands at
``BOX`` (x0, y0, x1, y1). Sector k covers ``x in [k L - OVERLAP, (k + 1) L + OVERLAP]`` of the
corridor, and its frame is ``T_world_sector`` of :func:`sector_pose` (turned and tilted, as a
first scan's pose on a slope would be). Its maps (exact, from the plane) and its Gaussians
(ground dots coloured by world position, wall posts along both sides, the box) are written in
that frame, with the sequence graph, in the layout :class:`navlab.envs.beogym.scene.Scene` reads.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from navlab.campus.maps import FREE, OCCUPIED, UNKNOWN, GridMaps, save_maps
from navlab.campus.sectors import Sector, relative_transform, sector_dir, write_sequence_graph
from navlab.envs.beogym.gaussians import Gaussians, save_ply
from navlab.envs.beogym.motion import rotation
from navlab.envs.beogym.render import SH_C0

SLOPE = 0.1
HALF_WIDTH = 3.0
L = 8.0
OVERLAP = 1.5
BOX = (3.0, 1.0, 4.0, 2.5)
RESOLUTION = 0.25


def ground_z(x: np.ndarray) -> np.ndarray:
    """World ground height at world x."""
    return SLOPE * np.asarray(x)


def sector_pose(k: int) -> np.ndarray:
    """(4, 4) T_world_sector of sector k: on the ground at x = k L, turned and slightly tilted."""
    T = np.eye(4)
    T[:3, :3] = rotation(0.03 * k, -0.05 * k, math.radians(25.0 * k))
    T[:3, 3] = [k * L, 0.4 * k, float(ground_z(k * L))]
    return T


def _region(k: int) -> tuple[float, float]:
    return k * L - OVERLAP, (k + 1) * L + OVERLAP


def _world_maps(T_world_s: np.ndarray, k: int) -> GridMaps:
    """The exact maps of sector k in its frame (cells known where their ground is in region)."""
    lo, hi = _region(k)
    corners_w = np.array(
        [[x, y, float(ground_z(x))] for x in (lo, hi) for y in (-HALF_WIDTH, HALF_WIDTH)]
    )
    T_s_world = relative_transform(T_world_s, np.eye(4))
    corners = corners_w @ T_s_world[:3, :3].T + T_s_world[:3, 3]
    origin = np.floor(corners[:, :2].min(axis=0) / RESOLUTION) * RESOLUTION - RESOLUTION
    w, h = (np.ceil((corners[:, :2].max(axis=0) - origin) / RESOLUTION).astype(int) + 1).tolist()
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    xs, ys = origin[0] + (jj + 0.5) * RESOLUTION, origin[1] + (ii + 0.5) * RESOLUTION
    # Ground in the sector frame: the z where the world point meets z_w = SLOPE x_w (linear in z).
    R, t = T_world_s[:3, :3], T_world_s[:3, 3]
    a = R[2] - SLOPE * R[0]
    zs = -(a[0] * xs + a[1] * ys + t[2] - SLOPE * t[0]) / a[2]
    pts = np.stack([xs, ys, zs], axis=-1) @ R.T + t
    xw, yw = pts[..., 0], pts[..., 1]
    known = (xw >= lo) & (xw <= hi) & (xw >= -1.0) & (np.abs(yw) < HALF_WIDTH)
    box = (xw >= BOX[0]) & (xw <= BOX[2]) & (yw >= BOX[1]) & (yw <= BOX[3])
    occupancy = np.full((h, w), UNKNOWN, np.uint8)
    occupancy[known] = FREE
    occupancy[known & box] = OCCUPIED
    elevation = np.where(known, zs, np.nan).astype(np.float32)
    return GridMaps(origin, RESOLUTION, elevation, occupancy)


def _world_gaussians(k: int, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """World means (N, 3) and RGB colours (N, 3) of sector k's part of the world."""
    lo, hi = _region(k)
    lo = max(lo, -1.0)
    xs = np.arange(lo, hi + 1e-9, spacing)
    ys = np.arange(-HALF_WIDTH + spacing / 2, HALF_WIDTH, spacing)
    gx, gy = (a.reshape(-1) for a in np.meshgrid(xs, ys))
    means = [np.column_stack([gx, gy, ground_z(gx)])]
    colours = [
        np.column_stack([0.5 + 0.4 * np.sin(gx), 0.5 + 0.4 * np.cos(1.7 * gy), 0.3 + 0 * gx])
    ]
    for side in (-1.0, 1.0):
        for zoff in (0.4, 1.0, 1.6):
            means.append(np.column_stack([xs, side * HALF_WIDTH + 0 * xs, ground_z(xs) + zoff]))
            colours.append(
                np.column_stack([0.2 + 0 * xs, 0.5 + 0.4 * np.sin(0.9 * xs), 0.9 + 0 * xs])
            )
    bx = np.arange(BOX[0], BOX[2] + 1e-9, 0.5)
    by = np.arange(BOX[1], BOX[3] + 1e-9, 0.5)
    if k == 0:
        px, py = (a.reshape(-1) for a in np.meshgrid(bx, by))
        means.append(np.column_stack([px, py, ground_z(px) + 0.6]))
        colours.append(np.tile([0.95, 0.1, 0.1], (len(px), 1)))
    return np.concatenate(means), np.concatenate(colours)


def write_scene(root: str | Path, sectors: int = 3, *, spacing: float = 0.6) -> Path:
    """Writes the scene (module docstring) under ``root``; returns ``root``.

    Args:
        root: the session directory.
        sectors: sectors along the corridor, joined in a chain 0 - 1 - ...
        spacing: distance between neighbouring Gaussians (0.6 m: about 300 per sector).
    """
    root = Path(root)
    nodes = []
    for k in range(sectors):
        T = sector_pose(k)
        d = sector_dir(root, k)
        maps = save_maps(d, _world_maps(T, k))["meta"]
        means_w, rgb = _world_gaussians(k, spacing)
        T_s_world = relative_transform(T, np.eye(4))
        n = len(means_w)
        gaussians = Gaussians(
            means=means_w @ T_s_world[:3, :3].T + T_s_world[:3, 3],
            quats=np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
            scales=np.full((n, 3), 0.3 * spacing),
            opacities=np.full(n, 0.9),
            sh=((rgb - 0.5) / SH_C0)[:, None, :],
            sh_degree=0,
        )
        save_ply(d / "splat.ply", gaussians)
        stamp = 10**9 * (k + 1)
        files = {"maps": maps.relative_to(root).as_posix(), "splat": f"sectors/{k:04d}/splat.ply"}
        nodes.append(Sector(k, stamp, stamp + 1, 1, np.array([stamp]), T, files))
    write_sequence_graph(root / "sequence_graph.json", nodes)
    return root


def world_point(sector: int, point: np.ndarray) -> np.ndarray:
    """(3,) a sector-frame point in the world, from the node's T_world_sector (not the edges)."""
    T = sector_pose(sector)
    return T[:3, :3] @ np.asarray(point, dtype=np.float64) + T[:3, 3]
