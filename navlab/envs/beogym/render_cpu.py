"""Fast CPU rasteriser: numba kernels over a scene prepared once into a coarse spatial grid.

It follows the rules of :func:`~navlab.envs.beogym.render.render_reference` (projection with the
frustum-clamped Jacobian, +0.3 blur, footprint square of half-width ceil(3 sqrt(lambda_max)),
alpha, skip and stop thresholds, background times the remaining transmittance), projecting in
float64 and compositing in float32, so the two agree up to float32 rounding. Per view, on the
calling thread:

1. cull whole grid cells whose box, grown by its Gaussians' 3-sigma extent, cannot put a footprint
   square on the image (a bound that never culls a Gaussian the reference would draw);
2. project the Gaussians of the remaining cells, dropping those whose square misses the image;
3. sort them front to back: an LSD radix sort of the float32 depth bits, then runs of equal keys
   by float64 depth and scene index, the order of the reference's stable argsort;
4. bin them into 16 x 16 pixel tiles in that order, so every tile's list is sorted already;
5. composite each tile front to back, a Gaussian only over the pixels of its square, and leave the
   tile once all its pixels have stopped.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from navlab.envs.beogym.gaussians import Gaussians
from navlab.envs.beogym.render import (
    COV2D_BLUR,
    MAX_ALPHA,
    MIN_ALPHA,
    MIN_TRANSMITTANCE,
    NEAR_PLANE,
    SH_C0,
    SH_C1,
    SH_C2,
    SH_C3,
    _check_camera,
    _rotations,
)

CELL_SIZE = 4.0  # metres: a 100 m street scene is ~2500 cells, a few hundred Gaussians each
TILE = 16
# Pixels that bound ceil(3 sqrt(lambda + 0.3)) - 3 sqrt(lambda): 3 sqrt(0.3) + 1 for the ceil,
# plus slack for rounding.
_BLUR_MARGIN_PX = 3.0 * math.sqrt(COV2D_BLUR) + 1.05
_RADIX_BITS = 11
_RADIX_MASK = (1 << _RADIX_BITS) - 1

_F_HALF = np.float32(0.5)
_F_ONE = np.float32(1.0)
_F_MAX_ALPHA = np.float32(MAX_ALPHA)
_F_MIN_ALPHA = np.float32(MIN_ALPHA)
_F_MIN_T = np.float32(MIN_TRANSMITTANCE)
_F_SPAN_SLACK = np.float32(0.01)  # pixels: float32 rounding of a row's span
# Depth slabs (metres) composited in turn, so that Gaussians and whole cells behind pixels that
# have stopped are never projected.
SLAB_EDGES = (NEAR_PLANE, 3.0, 6.0, 12.0, 24.0, 48.0, 96.0, math.inf)


@dataclass(frozen=True, eq=False)
class PreparedScene:
    """A scene laid out for :func:`render_cpu`: Gaussians grouped by grid cell, with their world
    covariances and per-cell bounds, so that views only pay for what they may see.

    Attributes:
        sh_degree: SH degree of ``sh``.
        points: [N, 4] float32 (x, y, z, 3 sigma_max) in cell order.
        covs: [N, 6] float32 world covariances (xx, xy, xz, yy, yz, zz).
        opacities: [N] float32.
        sh: [N, K, 3] float32 SH coefficients.
        index: [N] int64 index of each point in the Gaussians it was prepared from.
        cell_lo: [C, 3] float32 lower corner of each cell's means.
        cell_hi: [C, 3] float32 upper corner of each cell's means.
        cell_ext: [C] float32 largest 3 sigma_max of each cell.
        cell_start: [C + 1] int64 first point of each cell (points of cell c are
            ``cell_start[c]:cell_start[c + 1]``).
    """

    sh_degree: int
    points: np.ndarray
    covs: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    index: np.ndarray
    cell_lo: np.ndarray
    cell_hi: np.ndarray
    cell_ext: np.ndarray
    cell_start: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def prepare(gaussians: Gaussians, cell_size: float = CELL_SIZE) -> PreparedScene:
    """Lays ``gaussians`` out for :func:`render_cpu` and caches the result for that object.

    :func:`render_cpu` prepares a scene on its first render and reuses it while the object and
    its arrays are the same ones; call this again after editing the arrays in place.

    Args:
        gaussians: the scene.
        cell_size: edge of the cubic grid cells, in scene units (metres).

    Returns:
        The prepared scene.

    Raises:
        ValueError: a non-positive ``cell_size``.
    """
    if not cell_size > 0:
        raise ValueError(f"prepare: cell_size must be > 0, got {cell_size}")
    g = gaussians
    n = len(g)
    means = g.means.astype(np.float64)
    if n:
        cell = np.floor((means - means.min(axis=0)) / cell_size).astype(np.int64)
        dims = cell.max(axis=0) + 1
        key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
    else:
        key = np.zeros(0, dtype=np.int64)
    order = np.argsort(key, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(key[order]) != 0]) if n else np.zeros(0, int)
    m = _rotations(g.quats[order].astype(np.float64)) * g.scales[order, None, :]
    cov = m @ m.transpose(0, 2, 1)
    ext = 3.0 * g.scales[order].max(axis=1, initial=0.0)
    pts = np.concatenate([means[order], ext[:, None]], axis=1).astype(np.float32)
    empty = np.zeros((0, 3), np.float32)

    def cells(reduce, values):
        return np.ascontiguousarray(reduce.reduceat(values, starts, axis=0)) if n else empty

    prepared = PreparedScene(
        sh_degree=g.sh_degree,
        points=np.ascontiguousarray(pts),
        covs=np.ascontiguousarray(cov[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], np.float32),
        opacities=np.ascontiguousarray(g.opacities[order]),
        sh=np.ascontiguousarray(g.sh[order]),
        index=order.astype(np.int64),
        cell_lo=cells(np.minimum, pts[:, :3]),
        cell_hi=cells(np.maximum, pts[:, :3]),
        cell_ext=cells(np.maximum, pts[:, 3]) if n else np.zeros(0, np.float32),
        cell_start=np.r_[starts, n].astype(np.int64),
    )
    _CACHE[id(g)] = (weakref.ref(g, _forget(id(g))), _arrays(g), prepared)
    return prepared


# id(Gaussians) -> (weak reference, the arrays it was prepared from, the prepared scene). The
# arrays are held so that their ids cannot be reused by new arrays while the entry lives.
_CACHE: dict[int, tuple[weakref.ref, tuple[np.ndarray, ...], PreparedScene]] = {}


def _forget(key: int):
    return lambda _ref: _CACHE.pop(key, None)


def _arrays(g: Gaussians) -> tuple[np.ndarray, ...]:
    return (g.means, g.quats, g.scales, g.opacities, g.sh)


def prepared(gaussians: Gaussians | PreparedScene) -> PreparedScene:
    """The cached :class:`PreparedScene` of ``gaussians``, prepared now if it has none yet or if
    any of its arrays has been replaced since."""
    if isinstance(gaussians, PreparedScene):
        return gaussians
    entry = _CACHE.get(id(gaussians))
    if (
        entry is not None
        and entry[0]() is gaussians
        and all(a is b for a, b in zip(entry[1], _arrays(gaussians), strict=True))
    ):
        return entry[2]
    return prepare(gaussians)


def render_cpu(
    gaussians: Gaussians | PreparedScene,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Renders on one CPU thread with the rules of ``render_reference``.

    Args:
        gaussians: the scene, or a scene from :func:`prepare`.
        viewmat: [4, 4] world-to-camera matrix, OpenCV convention.
        K: [3, 3] pinhole intrinsics.
        width: image width in pixels.
        height: image height in pixels.
        background: RGB added with weight of the remaining transmittance.

    Returns:
        [height, width, 3] float32 image.

    Raises:
        ValueError: a malformed camera.
    """
    return render_cpu_stats(gaussians, viewmat, K, width, height, background=background)[0]


def render_cpu_stats(
    gaussians: Gaussians | PreparedScene,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] = (0.0, 0.0, 0.0),
) -> tuple[np.ndarray, dict[str, int]]:
    """:func:`render_cpu` and how many Gaussians each stage kept.

    Returns:
        The image and counts: ``total`` Gaussians, ``in_cells`` (in grid cells inside the view
        frustum), ``scanned`` (in those cells that some depth slab did not find hidden behind
        stopped pixels), ``projected`` (whose footprint square meets pixels not yet stopped) and
        ``tile_pairs`` (Gaussian-tile pairs binned).
    """
    viewmat = np.asarray(viewmat, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    _check_camera(viewmat, K, width, height)
    scene = prepared(gaussians)
    bg = np.asarray(background, dtype=np.float32).reshape(3)
    image, counts = _render(
        scene.points,
        scene.covs,
        scene.opacities,
        scene.sh,
        scene.sh_degree,
        scene.index,
        scene.cell_lo,
        scene.cell_hi,
        scene.cell_ext,
        scene.cell_start,
        np.ascontiguousarray(viewmat),
        np.ascontiguousarray(K),
        int(width),
        int(height),
        bg,
    )
    names = ("in_cells", "scanned", "projected", "tile_pairs")
    return image, {"total": len(scene), **{k: int(c) for k, c in zip(names, counts, strict=True)}}


@njit(cache=True, nogil=True)
def _frustum(viewmat, K, width, height):
    """Camera-space side planes (rows: left, right, top, bottom) ``n . p >= -gc * ext`` that every
    Gaussian the reference draws satisfies, and ``gc``, which bounds the Jacobian's norm times z.
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    lx, hx = cx / fx + 0.3 * tan_x, (width - cx) / fx + 0.3 * tan_x
    ly, hy = cy / fy + 0.3 * tan_y, (height - cy) / fy + 0.3 * tan_y
    mx, my = max(lx, hx), max(ly, hy)
    gc = math.sqrt(fx * fx * (1.0 + mx * mx) + fy * fy * (1.0 + my * my))
    m = _BLUR_MARGIN_PX
    planes = np.array(
        [
            [fx, 0.0, cx - 0.5 + m],
            [-fx, 0.0, width - 0.5 + m - cx],
            [0.0, fy, cy - 0.5 + m],
            [0.0, -fy, height - 0.5 + m - cy],
        ]
    )
    clamp = np.array([lx, hx, ly, hy])
    return planes, gc, clamp


@njit(cache=True, nogil=True)
def _visible_cells(cell_lo, cell_hi, cell_ext, R, t, planes, gc):
    """Cells that may hold a drawn Gaussian: some corner in front of the near plane and, for each
    side plane, some corner within the 3-sigma reach of it."""
    n_cells = cell_lo.shape[0]
    out = np.empty(n_cells, dtype=np.int64)
    # World-space planes: camera-space value n . (R x + t) = (R^T n) . x + n . t.
    nw = np.empty((5, 4))
    for k in range(5):
        n = np.zeros(3)
        if k == 0:
            n[2] = 1.0
        else:
            n[:] = planes[k - 1]
        for a in range(3):
            nw[k, a] = n[0] * R[0, a] + n[1] * R[1, a] + n[2] * R[2, a]
        nw[k, 3] = n[0] * t[0] + n[1] * t[1] + n[2] * t[2]
    count = 0
    for c in range(n_cells):
        keep = True
        for k in range(5):
            best = nw[k, 3]
            for a in range(3):
                lo, hi = cell_lo[c, a], cell_hi[c, a]
                best += max(nw[k, a] * lo, nw[k, a] * hi)
            # Near plane: the reference drops z <= NEAR_PLANE; sides: the bound of _project.
            if (best <= NEAR_PLANE) if k == 0 else (best < -gc * cell_ext[c]):
                keep = False
                break
        if keep:
            out[count] = c
            count += 1
    return out[:count]


@njit(cache=True, nogil=True)
def _sh_colour(sh, d0, d1, d2, degree, basis, out):
    """out[:] = max(SH . basis(d) + 0.5, 0), the basis of ``render.sh_basis``; ``basis`` is a
    [16] buffer."""
    basis[0] = SH_C0
    if degree >= 1:
        basis[1], basis[2], basis[3] = -SH_C1 * d1, SH_C1 * d2, -SH_C1 * d0
    if degree >= 2:
        xx, yy, zz = d0 * d0, d1 * d1, d2 * d2
        basis[4] = SH_C2[0] * d0 * d1
        basis[5] = SH_C2[1] * d1 * d2
        basis[6] = SH_C2[2] * (2 * zz - xx - yy)
        basis[7] = SH_C2[3] * d0 * d2
        basis[8] = SH_C2[4] * (xx - yy)
        if degree >= 3:
            basis[9] = SH_C3[0] * d1 * (3 * xx - yy)
            basis[10] = SH_C3[1] * d0 * d1 * d2
            basis[11] = SH_C3[2] * d1 * (4 * zz - xx - yy)
            basis[12] = SH_C3[3] * d2 * (2 * zz - 3 * xx - 3 * yy)
            basis[13] = SH_C3[4] * d0 * (4 * zz - xx - yy)
            basis[14] = SH_C3[5] * d2 * (xx - yy)
            basis[15] = SH_C3[6] * d0 * (xx - 3 * yy)
    for ch in range(3):
        acc = 0.0
        for k in range((degree + 1) ** 2):
            acc += basis[k] * sh[k, ch]
        out[ch] = max(acc + 0.5, 0.0)


@njit(cache=True, nogil=True)
def _project(
    points,
    covs,
    opacities,
    sh,
    degree,
    scene_index,
    cell_start,
    cells,
    z_lo,
    z_hi,
    done,
    view,
    K,
    frustum,
):
    """Projects the Gaussians of ``cells`` with depth in [z_lo, z_hi); keeps those whose footprint
    square meets pixels not stopped yet (``done``: summed-area table of the stopped pixels).

    Returns:
        ``(depth [M] float64, scene index [M] int64, params [M, 10] float32 (u, v, the conic's
        three power coefficients, opacity, power floor, RGB), rects [M, 4] int32
        (i0, i1, j0, j1))``: the
        rect is the footprint square cut to the box of the ellipse outside which the power is
        below the floor, so alpha < 1/255.
    """
    R, t = view[:3, :3], view[:3, 3]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    planes, gc, clamp = frustum
    height, width = done.shape[0] - 1, done.shape[1] - 1
    campos = np.empty(3)
    for a in range(3):
        campos[a] = -(R[0, a] * t[0] + R[1, a] * t[1] + R[2, a] * t[2])
    total = 0
    for c in cells:
        total += cell_start[c + 1] - cell_start[c]
    depth = np.empty(total)
    index = np.empty(total, dtype=np.int64)
    params = np.empty((total, 10), dtype=np.float32)
    rects = np.empty((total, 4), dtype=np.int32)
    colour, basis = np.empty(3), np.empty(16)
    m = 0
    for c in cells:
        for n in range(cell_start[c], cell_start[c + 1]):
            opac = opacities[n]
            if opac < MIN_ALPHA:  # alpha = o exp(power) <= o everywhere
                continue
            px, py, pz = points[n, 0], points[n, 1], points[n, 2]
            x = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
            y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
            z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
            if z <= NEAR_PLANE or z < z_lo or z >= z_hi:
                continue
            reach = -gc * points[n, 3]
            if (
                planes[0, 0] * x + planes[0, 2] * z < reach
                or planes[1, 0] * x + planes[1, 2] * z < reach
                or planes[2, 1] * y + planes[2, 2] * z < reach
                or planes[3, 1] * y + planes[3, 2] * z < reach
            ):
                continue
            tx = z * min(max(x / z, -clamp[0]), clamp[1])
            ty = z * min(max(y / z, -clamp[2]), clamp[3])
            j00, j02 = fx / z, -fx * tx / (z * z)
            j11, j12 = fy / z, -fy * ty / (z * z)
            # Rows of J R: the 2D covariance is (J R) Sigma (J R)^T.
            a0, a1 = j00 * R[0, 0] + j02 * R[2, 0], j00 * R[0, 1] + j02 * R[2, 1]
            a2 = j00 * R[0, 2] + j02 * R[2, 2]
            b0, b1 = j11 * R[1, 0] + j12 * R[2, 0], j11 * R[1, 1] + j12 * R[2, 1]
            b2 = j11 * R[1, 2] + j12 * R[2, 2]
            sxx, sxy, sxz = covs[n, 0], covs[n, 1], covs[n, 2]
            syy, syz, szz = covs[n, 3], covs[n, 4], covs[n, 5]
            s0 = sxx * a0 + sxy * a1 + sxz * a2
            s1 = sxy * a0 + syy * a1 + syz * a2
            s2 = sxz * a0 + syz * a1 + szz * a2
            ca = a0 * s0 + a1 * s1 + a2 * s2 + COV2D_BLUR
            cb = b0 * s0 + b1 * s1 + b2 * s2
            cc = (
                b0 * (sxx * b0 + sxy * b1 + sxz * b2)
                + b1 * (sxy * b0 + syy * b1 + syz * b2)
                + b2 * (sxz * b0 + syz * b1 + szz * b2)
                + COV2D_BLUR
            )
            det = ca * cc - cb * cb
            if det <= 0.0:
                continue
            mid = 0.5 * (ca + cc)
            radius = math.ceil(3.0 * math.sqrt(mid + math.sqrt(max(mid * mid - det, 0.0))))
            u, v = fx * x / z + cx, fy * y / z + cy
            # The square, and within it the box of the ellipse outside which alpha < 1/255.
            floor = math.log(MIN_ALPHA / opac) - 1e-4
            reach_x = min(radius, math.sqrt(-2.0 * floor * ca))
            reach_y = min(radius, math.sqrt(-2.0 * floor * cc))
            j0 = max(math.ceil(u - radius - 0.5), math.ceil(u - reach_x - 0.5), 0)
            j1 = min(math.floor(u + radius - 0.5), math.floor(u + reach_x - 0.5), width - 1)
            i0 = max(math.ceil(v - radius - 0.5), math.ceil(v - reach_y - 0.5), 0)
            i1 = min(math.floor(v + radius - 0.5), math.floor(v + reach_y - 0.5), height - 1)
            if _all_done(done, i0, i1, j0, j1):
                continue
            d0, d1, d2 = px - campos[0], py - campos[1], pz - campos[2]
            norm = max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-12)
            _sh_colour(sh[n], d0 / norm, d1 / norm, d2 / norm, degree, basis, colour)
            depth[m], index[m] = z, scene_index[n]
            row = params[m]
            row[0], row[1] = u, v
            # power = -0.5 (cc dx^2 - 2 cb dx dy + ca dy^2) / det
            row[2], row[3], row[4] = -0.5 * cc / det, cb / det, -0.5 * ca / det
            row[5] = opac
            row[6] = floor  # power below it: alpha < 1/255 for sure
            row[7], row[8], row[9] = colour[0], colour[1], colour[2]
            rects[m, 0], rects[m, 1], rects[m, 2], rects[m, 3] = i0, i1, j0, j1
            m += 1
    return depth[:m], index[:m], params[:m], rects[:m]


@njit(cache=True, nogil=True)
def _depth_order(depth, index):
    """Front-to-back order of positive depths, ties by ``index``: an LSD radix sort of the float32
    depths' bits, then each run of equal keys sorted by (float64 depth, index)."""
    m = depth.size
    keys = depth.astype(np.float32).view(np.uint32)
    order = np.arange(m).astype(np.int32)
    keys_tmp = np.empty_like(keys)
    order_tmp = np.empty_like(order)
    counts = np.empty(1 << _RADIX_BITS, dtype=np.int64)
    for shift in range(0, 32, _RADIX_BITS):
        counts[:] = 0
        for k in range(m):
            counts[(keys[k] >> shift) & _RADIX_MASK] += 1
        if m == 0 or counts.max() == m:  # every key has this digit: the pass would not move any
            continue
        acc = 0
        for d in range(counts.size):
            acc, counts[d] = acc + counts[d], acc
        for k in range(m):
            d = (keys[k] >> shift) & _RADIX_MASK
            keys_tmp[counts[d]] = keys[k]
            order_tmp[counts[d]] = order[k]
            counts[d] += 1
        keys, keys_tmp = keys_tmp, keys
        order, order_tmp = order_tmp, order
    first = 0
    for k in range(1, m + 1):
        if k == m or keys[k] != keys[first]:
            if k - first > 1:
                _order_run(order[first:k], depth, index)
            first = k
    return order


@njit(cache=True, nogil=True)
def _order_run(run, depth, index):
    """Sorts ``run`` (indices into depth/index) in place by (depth, index)."""
    tie = np.empty(len(run))
    for r in range(len(run)):
        tie[r] = index[run[r]]
    by_index = run[np.argsort(tie)]  # scene indices are distinct
    exact = np.empty(len(run))
    for r in range(len(run)):
        exact[r] = depth[by_index[r]]
    run[:] = by_index[np.argsort(exact, kind="mergesort")]


@njit(cache=True, nogil=True)
def _bin_tiles(rects, n_tx, n_ty):
    """Tile lists in the order of ``rects``: list of tile k is ``items[start[k]:start[k + 1]]``."""
    start = np.zeros(n_tx * n_ty + 1, dtype=np.int64)
    for g in range(rects.shape[0]):
        for ty in range(rects[g, 0] // TILE, rects[g, 1] // TILE + 1):
            for tx in range(rects[g, 2] // TILE, rects[g, 3] // TILE + 1):
                start[ty * n_tx + tx + 1] += 1
    for k in range(n_tx * n_ty):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    items = np.empty(start[-1], dtype=np.int32)
    for g in range(rects.shape[0]):
        for ty in range(rects[g, 0] // TILE, rects[g, 1] // TILE + 1):
            for tx in range(rects[g, 2] // TILE, rects[g, 3] // TILE + 1):
                k = ty * n_tx + tx
                items[fill[k]] = g
                fill[k] += 1
    return start, items


@njit(cache=True, nogil=True)
def _all_done(done, i0, i1, j0, j1):
    """Whether every pixel of rows i0..i1, columns j0..j1 has stopped (an empty rect has)."""
    if i0 > i1 or j0 > j1:
        return True
    count = done[i1 + 1, j1 + 1] - done[i0, j1 + 1] - done[i1 + 1, j0] + done[i0, j0]
    return count == (i1 - i0 + 1) * (j1 - j0 + 1)


@njit(cache=True, nogil=True)
def _update_done(trans, done):
    """Summed-area table of the stopped pixels (negative transmittance)."""
    for i in range(trans.shape[0]):
        acc = 0
        for j in range(trans.shape[1]):
            acc += trans[i, j] <= 0
            done[i + 1, j + 1] = done[i, j + 1] + acc


@njit(cache=True, nogil=True)
def _cell_bounds(cells, cell_lo, cell_hi, cell_ext, view, K, width, height, gc):
    """Per cell: the camera-depth range of its box and the pixel rect (i0, i1, j0, j1) that its
    Gaussians' footprint squares may cover (the whole image when the box crosses the near
    plane)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    z_range = np.empty((len(cells), 2))
    rects = np.empty((len(cells), 4), dtype=np.int64)
    for k in range(len(cells)):
        c = cells[k]
        z_min, z_max = math.inf, -math.inf
        u_min, u_max, v_min, v_max = math.inf, -math.inf, math.inf, -math.inf
        for corner in range(8):
            p = np.empty(3)
            for a in range(3):
                p[a] = cell_hi[c, a] if (corner >> a) & 1 else cell_lo[c, a]
            x = view[0, 0] * p[0] + view[0, 1] * p[1] + view[0, 2] * p[2] + view[0, 3]
            y = view[1, 0] * p[0] + view[1, 1] * p[1] + view[1, 2] * p[2] + view[1, 3]
            z = view[2, 0] * p[0] + view[2, 1] * p[1] + view[2, 2] * p[2] + view[2, 3]
            z_min, z_max = min(z_min, z), max(z_max, z)
            if z > 0:
                u, v = fx * x / z + cx, fy * y / z + cy
                u_min, u_max = min(u_min, u), max(u_max, u)
                v_min, v_max = min(v_min, v), max(v_max, v)
        z_range[k, 0], z_range[k, 1] = z_min, z_max
        rects[k, 0], rects[k, 1], rects[k, 2], rects[k, 3] = 0, height - 1, 0, width - 1
        if z_min > NEAR_PLANE:
            reach = gc * cell_ext[c] / z_min + _BLUR_MARGIN_PX
            rects[k, 0] = max(math.ceil(v_min - reach - 0.5), 0)
            rects[k, 1] = min(math.floor(v_max + reach - 0.5), height - 1)
            rects[k, 2] = max(math.ceil(u_min - reach - 0.5), 0)
            rects[k, 3] = min(math.floor(u_max + reach - 0.5), width - 1)
    return z_range, rects


@njit(cache=True, nogil=True)
def _composite(params, rects, start, items, n_tx, trans, rgb, row_left, tile_left):
    """Front-to-back compositing of each tile's list into ``trans`` [H, W] and ``rgb``
    [H, W, 3], continuing from their state; a stopped pixel keeps its transmittance negated.
    ``row_left`` [H, n_tx] and ``tile_left`` [n_tiles] count each tile row's and tile's pixels
    not stopped yet."""
    height, width = trans.shape
    for k in range(len(tile_left)):
        if tile_left[k] == 0:
            continue
        y0, x0 = (k // n_tx) * TILE, (k % n_tx) * TILE
        y1, x1 = min(y0 + TILE, height) - 1, min(x0 + TILE, width) - 1
        tx = k % n_tx
        for g in items[start[k] : start[k + 1]]:
            ia, ib = max(rects[g, 0], y0), min(rects[g, 1], y1)
            ja, jb = max(rects[g, 2], x0), min(rects[g, 3], x1)
            p = params[g]
            u, v, qa, qb, qc, opac, floor = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
            for i in range(ia, ib + 1):
                if row_left[i, tx] == 0:
                    continue
                dy = np.float32(i) + _F_HALF - v
                # This row's pixels with power >= floor: qa dx^2 + lin dx + c >= 0, qa < 0.
                lin, c = qb * dy, qc * dy * dy - floor
                disc = lin * lin - np.float32(4.0) * qa * c
                if disc < 0:
                    continue
                root = math.sqrt(disc)
                span_lo = u - _F_HALF + (root - lin) / (np.float32(2.0) * qa) - _F_SPAN_SLACK
                span_hi = u - _F_HALF - (root + lin) / (np.float32(2.0) * qa) + _F_SPAN_SLACK
                j_first = max(ja, int(math.ceil(span_lo)))
                for j in range(j_first, min(jb, int(math.floor(span_hi))) + 1):
                    t = trans[i, j]
                    if t <= 0:
                        continue
                    dx = np.float32(j) + _F_HALF - u
                    power = (qa * dx + lin) * dx + qc * dy * dy
                    if power < floor:
                        continue
                    alpha = min(_F_MAX_ALPHA, opac * math.exp(power))
                    if alpha < _F_MIN_ALPHA:
                        continue
                    next_t = t * (_F_ONE - alpha)
                    if next_t < _F_MIN_T:
                        trans[i, j] = -t
                        row_left[i, tx] -= 1
                        tile_left[k] -= 1
                        continue
                    w = alpha * t
                    rgb[0, i, j] += w * p[7]
                    rgb[1, i, j] += w * p[8]
                    rgb[2, i, j] += w * p[9]
                    trans[i, j] = next_t
            if tile_left[k] == 0:
                break


@njit(cache=True, nogil=True)
def _render(
    points,
    covs,
    opacities,
    sh,
    degree,
    scene_index,
    cell_lo,
    cell_hi,
    cell_ext,
    cell_start,
    view,
    K,
    width,
    height,
    background,
):
    frustum = _frustum(view, K, width, height)
    planes, gc, _ = frustum
    cells = _visible_cells(cell_lo, cell_hi, cell_ext, view[:3, :3], view[:3, 3], planes, gc)
    z_range, cell_rects = _cell_bounds(
        cells, cell_lo, cell_hi, cell_ext, view, K, width, height, gc
    )
    n_tx, n_ty = (width + TILE - 1) // TILE, (height + TILE - 1) // TILE
    trans = np.ones((height, width), dtype=np.float32)
    rgb = np.zeros((3, height, width), dtype=np.float32)
    row_left = np.empty((height, n_tx), dtype=np.int64)
    for tx in range(n_tx):
        row_left[:, tx] = min(TILE, width - tx * TILE)
    tile_left = np.empty(n_tx * n_ty, dtype=np.int64)
    for k in range(n_tx * n_ty):
        tile_left[k] = row_left[(k // n_tx) * TILE, k % n_tx] * min(
            TILE, height - (k // n_tx) * TILE
        )
    done = np.zeros((height + 1, width + 1), dtype=np.int64)
    scanned = np.zeros(len(cells), dtype=np.bool_)
    n_projected, n_pairs = 0, 0
    for s in range(len(SLAB_EDGES) - 1):
        z_lo, z_hi = SLAB_EDGES[s], SLAB_EDGES[s + 1]
        active = np.empty(len(cells), dtype=np.int64)
        n_active = 0
        for k in range(len(cells)):
            r = cell_rects[k]
            if (
                z_range[k, 0] < z_hi
                and z_range[k, 1] >= z_lo
                and not _all_done(done, r[0], r[1], r[2], r[3])
            ):
                active[n_active] = cells[k]
                scanned[k] = True
                n_active += 1
        if n_active == 0:
            continue
        depth, index, params, rects = _project(
            points,
            covs,
            opacities,
            sh,
            degree,
            scene_index,
            cell_start,
            active[:n_active],
            z_lo,
            z_hi,
            done,
            view,
            K,
            frustum,
        )
        order = _depth_order(depth, index)
        params, rects = params[order], rects[order]
        start, items = _bin_tiles(rects, n_tx, n_ty)
        _composite(params, rects, start, items, n_tx, trans, rgb, row_left, tile_left)
        _update_done(trans, done)
        n_projected += len(order)
        n_pairs += len(items)
    image = np.empty((height, width, 3), dtype=np.float32)
    for i in range(height):
        for j in range(width):
            t = abs(trans[i, j])
            for ch in range(3):
                image[i, j, ch] = rgb[ch, i, j] + t * background[ch]
    in_cells, in_scanned = 0, 0
    for k in range(len(cells)):
        size = cell_start[cells[k] + 1] - cell_start[cells[k]]
        in_cells += size
        in_scanned += size * scanned[k]
    return image, np.array([in_cells, in_scanned, n_projected, n_pairs], dtype=np.int64)
