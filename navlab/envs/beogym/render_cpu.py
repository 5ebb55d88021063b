"""Fast CPU rasteriser: numba kernels over a scene prepared once into a coarse spatial grid.

It follows the rules of :func:`~navlab.envs.beogym.render.render_reference` (projection with the
frustum-clamped Jacobian, +0.3 blur, footprint square of half-width ceil(3 sqrt(lambda_max)),
alpha, skip and stop thresholds, background times the remaining transmittance). Depths and the
culling tests are float64; 2D covariances, footprints, SH and compositing are float32, and
alpha's exp is a polynomial within 4e-4 relative where alpha >= 1/255 (2e-5 absolute), so the
two agree to ~116 dB PSNR rather than bit for bit. Per view, on the calling thread:

1. cull whole grid cells whose box, grown by its Gaussians' 3-sigma extent, cannot put a footprint
   square on the image (a bound that never culls a Gaussian the reference would draw);
2. walk depth slabs (:data:`SLAB_EDGES`) front to back; a slab skips the cells whose pixel rect
   has stopped already (a summed-area table of the stopped pixels answers in O(1));
3. project the slab's Gaussians in chunks of :data:`_CHUNK`, with branch-free loops that
   vectorise (the prepared arrays are laid out one row per field for that): the depth and
   frustum tests, then the footprints; those whose rect meets live pixels are kept, and then
   get their SH colours, the coefficients of the Gaussians a few ahead being prefetched (a
   scene's coefficients do not stay in the cache between views);
4. sort them front to back: an LSD radix sort of 16-bit keys (their float32 depth bits less the
   slab's smallest, shifted to fit), then runs of equal keys by float64 depth and scene index,
   the order of the reference's stable argsort;
5. composite them in that order straight into the image, whose :data:`ROWS` rows of each row
   group are interleaved so that :data:`SPAN` columns of a group are one 16-lane vector: each
   Gaussian's rect is covered by such spans, pixels outside the rect or below the alpha
   threshold taking alpha 0. Every front-to-back order of the whole image is every pixel's
   order, so no tiles are needed; the stopped-pixel table is brought up to date every few
   thousand spans, and Gaussians, and row groups of them, that would only meet stopped pixels
   are skipped.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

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
ROWS = 4  # image rows interleaved in a row group
SPAN = 4  # columns of a row group composited as one vector
# _composite brings the stopped-pixel table up to date (O(pixels)) after image pixels / this many
# spans (each 16 pixels of work), so that Gaussians, and row groups of them, behind pixels
# stopped earlier in the same slab are skipped.
_REFRESH_PIXELS_PER_SPAN = 2
# Column and row offset of each pixel of a span within it (the rows interleaved).
_SPAN_COL = np.repeat(np.arange(SPAN, dtype=np.float32), ROWS)
_SPAN_ROW = np.tile(np.arange(ROWS, dtype=np.float32), SPAN)
# Pixels that bound ceil(3 sqrt(lambda + 0.3)) - 3 sqrt(lambda): 3 sqrt(0.3) + 1 for the ceil,
# plus slack for rounding.
_BLUR_MARGIN_PX = 3.0 * math.sqrt(COV2D_BLUR) + 1.05
_CHUNK = 64  # Gaussians projected at once
# Fields of a chunk being projected: camera x, y, z, then u, v, qa, qb, qc (in the order of
# params) and the rect.
_X, _Y, _Z, _U, _V, _QA, _QB, _QC, _I0, _I1, _J0, _J1 = range(12)
_N_FIELDS = 12
_KEY_BITS = 16  # of the depth keys that _depth_order sorts, in two passes of 8 bits
# Gaussians ahead whose SH coefficients _project asks the cache for.
_PREFETCH_AHEAD = 8

_F_HALF = np.float32(0.5)
_F_SH_C0, _F_SH_C1 = np.float32(SH_C0), np.float32(SH_C1)
_F_SH_C2 = tuple(np.float32(c) for c in SH_C2)
_F_SH_C3 = tuple(np.float32(c) for c in SH_C3)
_F_16TH = np.float32(1 / 16)
_F_ONE = np.float32(1.0)
_F_MAX_ALPHA = np.float32(MAX_ALPHA)
_F_MIN_T = np.float32(MIN_TRANSMITTANCE)
_F_LOG_MIN_ALPHA = np.float32(math.log(MIN_ALPHA))
_F_LOG_MIN_ALPHA_16 = np.float32(math.log(MIN_ALPHA) / 16)
# exp(z) on [log(1/255) / 16, 0], where even an opaque Gaussian's alpha counts: 1 + z q(z), q the
# quadratic through (exp(z) - 1) / z at three Chebyshev nodes; exact at 0 (the centre of an
# opacity-1 Gaussian keeps alpha 0.99) and within 4e-4 relative elsewhere after the four
# squarings of _exp16 (2e-5 absolute).
_EXP_NODES = math.log(MIN_ALPHA) / 32 * (1 - np.cos((2 * np.arange(3) + 1) * math.pi / 6))
_EXP_C3, _EXP_C2, _EXP_C1 = np.polyfit(_EXP_NODES, np.expm1(_EXP_NODES) / _EXP_NODES, 2).astype(
    np.float32
)
# Depth slabs (metres) composited in turn, so that Gaussians and whole cells behind pixels that
# have stopped are never projected.
SLAB_EDGES = (NEAR_PLANE, 3.0, 6.0, 12.0, 24.0, 48.0, 96.0, math.inf)


@dataclass(frozen=True, eq=False)
class PreparedScene:
    """A scene laid out for :func:`render_cpu`: Gaussians grouped by grid cell, with their world
    covariances and per-cell bounds, so that views only pay for what they may see.

    Attributes:
        sh_degree: SH degree of ``sh``.
        points: [4, N] float32 rows x, y, z and 3 sigma_max, the Gaussians in cell order.
        covs: [6, N] float32 world covariances, rows xx, xy, xz, yy, yz, zz.
        opacities: [N] float32.
        floors: [N] float32 power below which alpha < 1/255: log(1/255 / opacity), less 1e-4.
        sh: [N, 3, K] float32 SH coefficients, channel by channel.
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
    floors: np.ndarray
    sh: np.ndarray
    index: np.ndarray
    cell_lo: np.ndarray
    cell_hi: np.ndarray
    cell_ext: np.ndarray
    cell_start: np.ndarray

    def __len__(self) -> int:
        return self.points.shape[1]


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
    opacities = np.ascontiguousarray(g.opacities[order])

    def cells(reduce, values):
        return np.ascontiguousarray(reduce.reduceat(values, starts, axis=0)) if n else empty

    prepared = PreparedScene(
        sh_degree=g.sh_degree,
        points=np.ascontiguousarray(pts.T),
        covs=np.ascontiguousarray(cov[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]].T, np.float32),
        opacities=opacities,
        floors=(np.log(MIN_ALPHA) - np.log(np.maximum(opacities, 1e-30)) - 1e-4).astype(np.float32),
        sh=np.ascontiguousarray(g.sh[order].transpose(0, 2, 1)),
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
        ``spans`` (vectors of ROWS x SPAN pixels composited).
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
        scene.floors,
        scene.sh,
        scene.sh_degree,
        scene.cell_lo,
        scene.cell_hi,
        scene.cell_ext,
        scene.cell_start,
        scene.index,
        np.ascontiguousarray(viewmat),
        np.ascontiguousarray(K),
        int(width),
        int(height),
        bg,
    )
    names = ("in_cells", "scanned", "projected", "spans")
    return image, {"total": len(scene), **{k: int(c) for k, c in zip(names, counts, strict=True)}}


@intrinsic
def _prefetch(typingctx, array, index):
    """Asks the cache for the line that holds the ``index``-th element of C-contiguous
    ``array`` (``llvm.prefetch``: read, high locality, data); any index is safe to ask."""
    if not isinstance(array, types.Array) or not isinstance(index, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        address = builder.bitcast(builder.gep(data, [args[1]]), ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        prefetch = cgutils.get_or_insert_function(
            builder.module,
            ir.FunctionType(ir.VoidType(), [address.type, i32, i32, i32]),
            "llvm.prefetch.p0i8",
        )
        builder.call(prefetch, [address, i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(array, index), codegen


@njit(cache=True, nogil=True)
def _frustum(view, K, width, height):
    """Camera-space side planes (rows: left, right, top, bottom) ``n . p >= -gc * ext`` that every
    Gaussian the reference draws satisfies, ``gc``, which bounds the Jacobian's norm times z, and
    the clamp of x/z, y/z (-left, right, -top, bottom) of the reference's Jacobian.
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tan_x, tan_y = 0.5 * width / fx, 0.5 * height / fy
    lx, hx = cx / fx + 0.3 * tan_x, (width - cx) / fx + 0.3 * tan_x
    ly, hy = cy / fy + 0.3 * tan_y, (height - cy) / fy + 0.3 * tan_y
    mx, my = max(lx, hx), max(ly, hy)
    gc = math.sqrt(fx * fx * (1.0 + mx * mx) + fy * fy * (1.0 + my * my))
    m = _BLUR_MARGIN_PX
    planes = np.zeros((4, 3))
    planes[0, 0], planes[0, 2] = fx, cx - 0.5 + m
    planes[1, 0], planes[1, 2] = -fx, width - 0.5 + m - cx
    planes[2, 1], planes[2, 2] = fy, cy - 0.5 + m
    planes[3, 1], planes[3, 2] = -fy, height - 0.5 + m - cy
    clamp = np.array([lx, hx, ly, hy])
    return planes, gc, clamp


@njit(cache=True, nogil=True)
def _cells_in_view(cell_lo, cell_hi, cell_ext, view, K, width, height, planes, gc):
    """The cells that may hold a drawn Gaussian: some corner in front of the near plane and, for
    each side plane, some corner within the 3-sigma reach of it.

    Returns:
        ``(cells [C'] int64, z_range [C', 2] float64, rects [C', 4] int64)``: the camera-depth
        range of each cell's box and the pixel rect (i0, i1, j0, j1) that its Gaussians'
        footprint squares may cover (the whole image when the box crosses the near plane).
    """
    n_cells = cell_lo.shape[0]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # World-space planes (near, then the sides): camera-space n . (R x + t) = (R^T n) . x + n . t.
    nw = np.zeros((5, 4))
    for k in range(5):
        for a in range(4):
            for b in range(3):
                n_b = (1.0 if b == 2 else 0.0) if k == 0 else planes[k - 1, b]
                nw[k, a] += n_b * view[b, a]
    cells = np.empty(n_cells, dtype=np.int64)
    z_range = np.empty((n_cells, 2))
    rects = np.empty((n_cells, 4), dtype=np.int64)
    count = 0
    for c in range(n_cells):
        keep = True
        for k in range(5):
            best = nw[k, 3]
            for a in range(3):
                best += max(nw[k, a] * cell_lo[c, a], nw[k, a] * cell_hi[c, a])
            # Near plane: the reference drops z <= NEAR_PLANE; sides: the bound of _project.
            if (best <= NEAR_PLANE) if k == 0 else (best < -gc * cell_ext[c]):
                keep = False
                break
        if not keep:
            continue
        z_min, z_max = math.inf, -math.inf
        u_min, u_max, v_min, v_max = math.inf, -math.inf, math.inf, -math.inf
        for corner in range(8):
            p0 = cell_hi[c, 0] if corner & 1 else cell_lo[c, 0]
            p1 = cell_hi[c, 1] if corner & 2 else cell_lo[c, 1]
            p2 = cell_hi[c, 2] if corner & 4 else cell_lo[c, 2]
            x = view[0, 0] * p0 + view[0, 1] * p1 + view[0, 2] * p2 + view[0, 3]
            y = view[1, 0] * p0 + view[1, 1] * p1 + view[1, 2] * p2 + view[1, 3]
            z = view[2, 0] * p0 + view[2, 1] * p1 + view[2, 2] * p2 + view[2, 3]
            z_min, z_max = min(z_min, z), max(z_max, z)
            if z > 0:
                u, v = fx * x / z + cx, fy * y / z + cy
                u_min, u_max = min(u_min, u), max(u_max, u)
                v_min, v_max = min(v_min, v), max(v_max, v)
        cells[count] = c
        z_range[count, 0], z_range[count, 1] = z_min, z_max
        rect = (0, height - 1, 0, width - 1)
        if z_min > NEAR_PLANE:
            reach = gc * cell_ext[c] / z_min + _BLUR_MARGIN_PX
            rect = (
                max(math.ceil(v_min - reach - 0.5), 0),
                min(math.floor(v_max + reach - 0.5), height - 1),
                max(math.ceil(u_min - reach - 0.5), 0),
                min(math.floor(u_max + reach - 0.5), width - 1),
            )
        rects[count, 0], rects[count, 1], rects[count, 2], rects[count, 3] = rect
        count += 1
    return cells[:count], z_range[:count], rects[:count]


@njit(cache=True, nogil=True)
def _project(points, covs, opacities, floors, sh, degree, cell_start, cells, z_lo, z_hi, done,
             view, K, frustum):
    """Projects the Gaussians of ``cells`` with depth in [z_lo, z_hi); keeps those whose footprint
    square meets pixels not stopped yet (``done``: summed-area table of the stopped pixels).

    Returns:
        ``(depth [M] float64, source [M] int64 (column in the prepared scene), params [M, 9]
        float32, rects [M, 4] int32 (i0, i1, j0, j1))``. A row of params is u, v, the log
        alpha's coefficients over 16 (log(alpha) / 16 = qa dx^2 + qb dx dy + qc dy^2 + qo, the
        opacity folded in), qo and RGB. The rect is the footprint square cut to the box of the
        ellipse outside which alpha < 1/255.
    """
    planes, gc, clamp = frustum
    campos = np.zeros(3)
    for a in range(3):
        for b in range(3):
            campos[a] -= view[b, a] * view[b, 3]
    total = 0
    for c in cells:
        total += cell_start[c + 1] - cell_start[c]
    depth = np.empty(total)
    source = np.empty(total, dtype=np.int64)
    params = np.empty((total, 9), dtype=np.float32)
    rects = np.empty((total, 4), dtype=np.int32)
    lanes = np.empty(_N_FIELDS * _CHUNK, dtype=np.float32)
    z_lane, ok_lane = np.empty(_CHUNK), np.empty(_CHUNK, dtype=np.bool_)
    basis = np.empty(16, dtype=np.float32)
    m = 0
    for c in cells:
        for first in range(cell_start[c], cell_start[c + 1], _CHUNK):
            size = min(_CHUNK, cell_start[c + 1] - first)
            if not _cull_chunk(points, opacities, first, size, z_lo, z_hi, view, planes, gc,
                               lanes, z_lane, ok_lane):
                continue
            _footprints(covs, floors, first, size, view, K, clamp, done.shape[0] - 1,
                        done.shape[1] - 1, lanes, ok_lane)
            for i in range(size):
                if not ok_lane[i]:
                    continue
                i0, i1 = int(lanes[_I0 * _CHUNK + i]), int(lanes[_I1 * _CHUNK + i])
                j0, j1 = int(lanes[_J0 * _CHUNK + i]), int(lanes[_J1 * _CHUNK + i])
                if _all_done(done, i0, i1, j0, j1):
                    continue
                n = first + i
                depth[m], source[m] = z_lane[i], n
                params[m, 0], params[m, 1] = lanes[_U * _CHUNK + i], lanes[_V * _CHUNK + i]
                for f in range(3):  # over 16, as _exp16 wants the power
                    params[m, 2 + f] = lanes[(_QA + f) * _CHUNK + i] * _F_16TH
                params[m, 5] = (_F_LOG_MIN_ALPHA - floors[n] - np.float32(1e-4)) * _F_16TH  # log(o)
                rects[m, 0], rects[m, 1], rects[m, 2], rects[m, 3] = i0, i1, j0, j1
                m += 1
    row = sh.shape[1] * sh.shape[2]  # coefficients of a Gaussian
    for g in range(m):
        if g + _PREFETCH_AHEAD < m:
            for offset in range(0, row, 16):  # 16 float32 a cache line
                _prefetch(sh, source[g + _PREFETCH_AHEAD] * row + offset)
        n = source[g]
        d0, d1 = points[0, n] - campos[0], points[1, n] - campos[1]
        d2 = points[2, n] - campos[2]
        inv = np.float32(1.0 / max(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2), 1e-12))
        x, y, z = np.float32(d0) * inv, np.float32(d1) * inv, np.float32(d2) * inv
        _shade(params, g, sh, np.uint64(n), degree, x, y, z, basis)
    return depth[:m], source[:m], params[:m], rects[:m]


@njit(cache=True, nogil=True)
def _cull_chunk(points, opacities, first, size, z_lo, z_hi, view, planes, gc, lanes, z_lane,
                ok_lane):
    """Camera coordinates of Gaussians ``first .. first + size - 1`` (size <= _CHUNK) into
    ``lanes`` (fields _X, _Y, _Z; field f of the chunk's i-th Gaussian is lanes[f * _CHUNK + i])
    and their float64 depths into ``z_lane``; ``ok_lane``: which pass the depth and frustum
    tests. In float64, so that each Gaussian falls in exactly the slab of its depth, and branch
    free, so that it vectorises.

    Returns:
        Whether any passes.
    """
    # Scalars, so that the loop need not reload them.
    r00, r01, r02, t0 = view[0, 0], view[0, 1], view[0, 2], view[0, 3]
    r10, r11, r12, t1 = view[1, 0], view[1, 1], view[1, 2], view[1, 3]
    r20, r21, r22, t2 = view[2, 0], view[2, 1], view[2, 2], view[2, 3]
    left_x, left_z, right_x, right_z = planes[0, 0], planes[0, 2], planes[1, 0], planes[1, 2]
    top_y, top_z, bottom_y, bottom_z = planes[2, 1], planes[2, 2], planes[3, 1], planes[3, 2]
    for i in range(size):
        n = np.uint64(first + i)  # unsigned: no wraparound test
        px, py, pz = points[0, n], points[1, n], points[2, n]
        x = r00 * px + r01 * py + r02 * pz + t0
        y = r10 * px + r11 * py + r12 * pz + t1
        z = r20 * px + r21 * py + r22 * pz + t2
        reach = -gc * points[3, n]
        ok_lane[i] = (
            (opacities[n] >= MIN_ALPHA)  # alpha = o exp(power) <= o everywhere
            & (z > NEAR_PLANE)
            & (z >= z_lo)
            & (z < z_hi)
            & (left_x * x + left_z * z >= reach)
            & (right_x * x + right_z * z >= reach)
            & (top_y * y + top_z * z >= reach)
            & (bottom_y * y + bottom_z * z >= reach)
        )
        z_lane[i] = z
        lanes[_X * _CHUNK + i], lanes[_Y * _CHUNK + i], lanes[_Z * _CHUNK + i] = x, y, z
    n_ok = 0
    for i in range(size):
        n_ok += ok_lane[i]
    return n_ok > 0


@njit(cache=True, nogil=True, error_model="numpy")
def _footprints(covs, floors, first, size, view, K, clamp, height, width, lanes, ok_lane):
    """The screen footprints of a chunk that :func:`_cull_chunk` filled: fields _U, _V, the
    power's coefficients _QA, _QB, _QC and the rect _I0, _I1, _J0, _J1 of ``lanes``; clears
    ``ok_lane`` where the 2D covariance is degenerate or the rect empty. In float32 and branch
    free (lanes that failed the tests get garbage), so that it vectorises 8 wide."""
    f32 = np.float32
    fx, fy, cx, cy = f32(K[0, 0]), f32(K[1, 1]), f32(K[0, 2]), f32(K[1, 2])
    r00, r01, r02 = f32(view[0, 0]), f32(view[0, 1]), f32(view[0, 2])
    r10, r11, r12 = f32(view[1, 0]), f32(view[1, 1]), f32(view[1, 2])
    r20, r21, r22 = f32(view[2, 0]), f32(view[2, 1]), f32(view[2, 2])
    lo_x, hi_x, lo_y, hi_y = f32(-clamp[0]), f32(clamp[1]), f32(-clamp[2]), f32(clamp[3])
    last_j, last_i = f32(width - 1), f32(height - 1)
    blur, half, one, zero = f32(COV2D_BLUR), f32(0.5), f32(1.0), f32(0.0)
    for i in range(size):
        n = np.uint64(first + i)  # unsigned: no wraparound test
        x, y, z = lanes[_X * _CHUNK + i], lanes[_Y * _CHUNK + i], lanes[_Z * _CHUNK + i]
        inv_z = one / z
        tx = min(max(x * inv_z, lo_x), hi_x)
        ty = min(max(y * inv_z, lo_y), hi_y)
        j00, j02 = fx * inv_z, -fx * tx * inv_z
        j11, j12 = fy * inv_z, -fy * ty * inv_z
        # Rows of J R: the 2D covariance is (J R) Sigma (J R)^T.
        a0, a1, a2 = j00 * r00 + j02 * r20, j00 * r01 + j02 * r21, j00 * r02 + j02 * r22
        b0, b1, b2 = j11 * r10 + j12 * r20, j11 * r11 + j12 * r21, j11 * r12 + j12 * r22
        sxx, sxy, sxz = covs[0, n], covs[1, n], covs[2, n]
        syy, syz, szz = covs[3, n], covs[4, n], covs[5, n]
        s0 = sxx * a0 + sxy * a1 + sxz * a2
        s1 = sxy * a0 + syy * a1 + syz * a2
        s2 = sxz * a0 + syz * a1 + szz * a2
        ca = a0 * s0 + a1 * s1 + a2 * s2 + blur
        cb = b0 * s0 + b1 * s1 + b2 * s2
        cc = (
            b0 * (sxx * b0 + sxy * b1 + sxz * b2)
            + b1 * (sxy * b0 + syy * b1 + syz * b2)
            + b2 * (sxz * b0 + syz * b1 + szz * b2)
            + blur
        )
        det = ca * cc - cb * cb
        mid = half * (ca + cc)
        radius = np.ceil(f32(3.0) * math.sqrt(mid + math.sqrt(max(mid * mid - det, zero))))
        u, v = fx * x * inv_z + cx, fy * y * inv_z + cy
        # The square, and within it the box of the ellipse outside which alpha < 1/255.
        reach_x = min(radius, math.sqrt(f32(-2.0) * floors[n] * ca))
        reach_y = min(radius, math.sqrt(f32(-2.0) * floors[n] * cc))
        j0 = max(np.ceil(u - reach_x - half), zero)
        j1 = min(np.floor(u + reach_x - half), last_j)
        i0 = max(np.ceil(v - reach_y - half), zero)
        i1 = min(np.floor(v + reach_y - half), last_i)
        ok_lane[i] &= (det > zero) & (j0 <= j1) & (i0 <= i1)
        inv_det = one / det
        lanes[_U * _CHUNK + i], lanes[_V * _CHUNK + i] = u, v
        lanes[_QA * _CHUNK + i] = -half * cc * inv_det
        lanes[_QB * _CHUNK + i] = cb * inv_det
        lanes[_QC * _CHUNK + i] = -half * ca * inv_det
        lanes[_I0 * _CHUNK + i], lanes[_I1 * _CHUNK + i] = i0, i1
        lanes[_J0 * _CHUNK + i], lanes[_J1 * _CHUNK + i] = j0, j1


@njit(cache=True, nogil=True)
def _depth_order(depth, source, scene_index):
    """Front-to-back order of positive depths, ties by scene index (``scene_index[source]``,
    distinct): an LSD radix sort of :data:`_KEY_BITS`-bit keys, the float32 depths' bits less
    the smallest, shifted right until they fit (an order-preserving map), then each run of
    equal keys sorted by (float64 depth, scene index)."""
    m = depth.size
    order = np.empty(m, dtype=np.int32)
    if m == 0:
        return order
    depth32 = np.empty(m, dtype=np.float32)
    for k in range(m):
        depth32[k], order[k] = depth[k], k
    keys = depth32.view(np.uint32)
    lo, hi = keys[0], keys[0]
    for k in range(m):
        lo, hi = min(lo, keys[k]), max(hi, keys[k])
    shift = 0
    while (hi - lo) >> shift >= 1 << _KEY_BITS:
        shift += 1
    for k in range(m):
        keys[k] = (keys[k] - lo) >> shift
    keys_tmp = np.empty_like(keys)
    order_tmp = np.empty_like(order)
    counts = np.empty(256, dtype=np.int64)
    for digit in range(0, _KEY_BITS, 8):
        counts[:] = 0
        for k in range(m):
            counts[(keys[k] >> digit) & 255] += 1
        acc = 0
        for d in range(256):
            acc, counts[d] = acc + counts[d], acc
        for k in range(m):
            d = (keys[k] >> digit) & 255
            keys_tmp[counts[d]] = keys[k]
            order_tmp[counts[d]] = order[k]
            counts[d] += 1
        keys, keys_tmp = keys_tmp, keys
        order, order_tmp = order_tmp, order
    first = 0
    for k in range(1, m + 1):
        if k == m or keys[k] != keys[first]:
            if k - first > 1:
                _sort_run(order, first, k, depth, source, scene_index)
            first = k
    return order


@njit(cache=True, nogil=True)
def _sort_run(order, lo, hi, depth, source, scene_index):
    """Sorts ``order[lo:hi]`` in place by (depth, scene index): a Shell sort (the keys are
    distinct, so stability does not matter). Most runs are pairs; walls facing the camera
    squarely give runs of one float64 depth, hundreds long (~0.05 ms a 100k frame here)."""
    gap = hi - lo
    while gap > 1:
        gap = max(1, gap * 5 // 11)
        for a in range(lo + gap, hi):
            item, b = order[a], a
            tie = scene_index[source[item]]
            while b - gap >= lo and (
                depth[item] < depth[order[b - gap]]
                or (
                    depth[item] == depth[order[b - gap]]
                    and tie < scene_index[source[order[b - gap]]]
                )
            ):
                order[b] = order[b - gap]
                b -= gap
            order[b] = item


@njit(cache=True, nogil=True, inline="always")
def _all_done(done, i0, i1, j0, j1):
    """Whether every pixel of rows i0..i1, columns j0..j1 has stopped (an empty rect has)."""
    if i0 > i1 or j0 > j1:
        return True
    count = done[i1 + 1, j1 + 1] - done[i0, j1 + 1] - done[i1 + 1, j0] + done[i0, j0]
    return count == (i1 - i0 + 1) * (j1 - j0 + 1)


@njit(cache=True, nogil=True)
def _update_done(state, done):
    """Summed-area table of the stopped pixels (negative transmittance)."""
    for i in range(done.shape[0] - 1):
        acc = 0
        for j in range(done.shape[1] - 1):
            acc += state[i // ROWS, 0, ROWS * j + i % ROWS] <= 0
            done[i + 1, j + 1] = done[i, j + 1] + acc


@njit(cache=True, nogil=True, fastmath={"contract", "reassoc"})
def _shade(params, g, sh, n, degree, x, y, z, basis):
    """params[g, 6:9] = max(SH . basis(d) + 0.5, 0) for Gaussian ``n`` of the prepared scene
    (``sh`` [N, 3, K]), the basis of ``render.sh_basis`` at the unit direction d = (x, y, z);
    ``basis``: [16] scratch."""
    basis[0] = _F_SH_C0
    if degree >= 1:
        basis[1], basis[2], basis[3] = -_F_SH_C1 * y, _F_SH_C1 * z, -_F_SH_C1 * x
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        basis[4], basis[5] = _F_SH_C2[0] * x * y, _F_SH_C2[1] * y * z
        basis[6], basis[7] = _F_SH_C2[2] * (np.float32(2) * zz - xx - yy), _F_SH_C2[3] * x * z
        basis[8] = _F_SH_C2[4] * (xx - yy)
    if degree >= 3:
        basis[9], basis[10] = _F_SH_C3[0] * y * (np.float32(3) * xx - yy), _F_SH_C3[1] * x * y * z
        basis[11] = _F_SH_C3[2] * y * (np.float32(4) * zz - xx - yy)
        basis[12] = _F_SH_C3[3] * z * (np.float32(2) * zz - np.float32(3) * xx - np.float32(3) * yy)
        basis[13] = _F_SH_C3[4] * x * (np.float32(4) * zz - xx - yy)
        basis[14] = _F_SH_C3[5] * z * (xx - yy)
        basis[15] = _F_SH_C3[6] * x * (xx - np.float32(3) * yy)
    red = green = blue = np.float32(0.0)
    for k in range((degree + 1) ** 2):
        red += basis[k] * sh[n, 0, k]
        green += basis[k] * sh[n, 1, k]
        blue += basis[k] * sh[n, 2, k]
    params[g, 6] = max(red + np.float32(0.5), np.float32(0.0))
    params[g, 7] = max(green + np.float32(0.5), np.float32(0.0))
    params[g, 8] = max(blue + np.float32(0.5), np.float32(0.0))


@njit(cache=True, nogil=True, fastmath={"contract"}, inline="always")
def _exp16(z):
    """exp(16 z) for log(1/255) / 16 <= z <= 0 in plain arithmetic that vectorises: a cubic for
    exp(z), squared four times; below that range alpha is never drawn, whatever this gives."""
    p = _F_ONE + z * (_EXP_C1 + z * (_EXP_C2 + z * _EXP_C3))
    p *= p
    p *= p
    p *= p
    return p * p


@njit(cache=True, nogil=True, fastmath={"contract"})
def _composite(params, rects, order, state, done):
    """Front-to-back compositing of the Gaussians ``order`` into ``state``, continuing from it.

    Args:
        params, rects: the Gaussians, as :func:`_project` gives them.
        order: their front-to-back order.
        state: [ceil(H / ROWS), 4, ROWS * (W + SPAN)] float32: the transmittance, then red,
            green and blue, of row group p (image rows ROWS p .. ROWS p + ROWS - 1) with its rows
            interleaved, so that ``state[p, c, ROWS j + r]`` belongs to pixel (ROWS p + r, j). A
            stopped pixel keeps its transmittance negated; the padding starts stopped.
        done: the summed-area table of :func:`_update_done`, up to date with ``state``; kept
            so, roughly: it is refreshed after every ``pixels / _REFRESH_PIXELS_PER_SPAN``
            spans, and Gaussians or row groups whose pixels have all stopped are skipped.

    Returns:
        How many spans (SPAN columns of a row group) were evaluated.

    A span is one vector of ROWS * SPAN pixels: all are evaluated, and those outside the
    Gaussian's rect or below the alpha threshold take alpha 0. Each Gaussian's rect is covered by
    the spans starting at its first column, every SPAN columns, in each row group it meets.
    """
    n_spans = 0
    since = 0  # spans composited since ``done`` was last brought up to date
    refresh = (done.shape[0] - 1) * (done.shape[1] - 1) // _REFRESH_PIXELS_PER_SPAN
    for g in order:
        i0, i1, j0, j1 = rects[g, 0], rects[g, 1], rects[g, 2], rects[g, 3]
        if since > refresh:
            _update_done(state, done)
            since = 0
        if _all_done(done, i0, i1, j0, j1):
            continue
        u, v, qa, qb, qc, qo = (
            params[g, 0], params[g, 1], params[g, 2], params[g, 3], params[g, 4], params[g, 5]
        )
        red, green, blue = params[g, 6], params[g, 7], params[g, 8]
        for p in range(i0 // ROWS, i1 // ROWS + 1):
            if _all_done(done, max(ROWS * p, i0), min(ROWS * p + ROWS - 1, i1), j0, j1):
                continue
            # Offsets from the span's first pixel; lanes whose offsets leave the rect draw nothing.
            dy0 = np.float32(ROWS * p) + _F_HALF - v
            row_lo, row_hi = np.float32(i0 - ROWS * p), np.float32(i1 - ROWS * p)
            for c0 in range(j0, j1 + 1, SPAN):
                n_spans += 1
                since += 1
                dx0 = np.float32(c0) + _F_HALF - u
                col_hi = np.float32(j1 - c0)
                for k in range(ROWS * SPAN):
                    at = np.uint64(ROWS * c0 + k)  # unsigned: no wraparound test, so it vectorises
                    col, row = _SPAN_COL[k], _SPAN_ROW[k]
                    dx, dy = dx0 + col, dy0 + row
                    log16 = (qa * dx + qb * dy) * dx + (qc * dy * dy + qo)  # log(alpha) / 16
                    alpha = min(_F_MAX_ALPHA, _exp16(log16))
                    t = state[p, 0, at]
                    live = t > 0
                    inside = (col <= col_hi) & (row >= row_lo) & (row <= row_hi)
                    draw = inside & live & (log16 >= _F_LOG_MIN_ALPHA_16)
                    alpha = alpha if draw else np.float32(0.0)
                    next_t = t * (_F_ONE - alpha)
                    # As the reference: the Gaussian that would drop T below the threshold ends
                    # the pixel without being added.
                    stop = live & (next_t < _F_MIN_T)
                    state[p, 0, at] = -t if stop else next_t
                    w = np.float32(0.0) if stop else alpha * t
                    state[p, 1, at] += w * red
                    state[p, 2, at] += w * green
                    state[p, 3, at] += w * blue
    return n_spans


@njit(cache=True, nogil=True)
def _render(
    points,
    covs,
    opacities,
    floors,
    sh,
    degree,
    cell_lo,
    cell_hi,
    cell_ext,
    cell_start,
    scene_index,
    view,
    K,
    width,
    height,
    background,
):
    frustum = _frustum(view, K, width, height)
    planes, gc, _ = frustum
    cells, z_range, cell_rects = _cells_in_view(
        cell_lo, cell_hi, cell_ext, view, K, width, height, planes, gc
    )
    state = np.full(
        ((height + ROWS - 1) // ROWS, 4, ROWS * (width + SPAN)), -1.0, dtype=np.float32
    )
    state[:, 1:] = 0.0
    for i in range(height):
        for j in range(width):
            state[i // ROWS, 0, ROWS * j + i % ROWS] = 1.0
    done = np.zeros((height + 1, width + 1), dtype=np.int32)
    scanned = np.zeros(len(cells), dtype=np.bool_)
    active = np.empty(len(cells), dtype=np.int64)
    n_projected, n_spans = 0, 0
    for s in range(len(SLAB_EDGES) - 1):
        z_lo, z_hi = SLAB_EDGES[s], SLAB_EDGES[s + 1]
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
        depth, source, params, rects = _project(
            points, covs, opacities, floors, sh, degree, cell_start, active[:n_active], z_lo,
            z_hi, done, view, K, frustum,
        )
        order = _depth_order(depth, source, scene_index)
        n_spans += _composite(params, rects, order, state, done)
        _update_done(state, done)
        n_projected += len(order)
    image = np.empty((height, width, 3), dtype=np.float32)
    for i in range(height):
        for j in range(width):
            p, k = i // ROWS, ROWS * j + i % ROWS
            t = abs(state[p, 0, k])
            for ch in range(3):
                image[i, j, ch] = state[p, 1 + ch, k] + t * background[ch]
    in_cells, in_scanned = 0, 0
    for k in range(len(cells)):
        size = cell_start[cells[k] + 1] - cell_start[cells[k]]
        in_cells += size
        in_scanned += size * scanned[k]
    return image, np.array([in_cells, in_scanned, n_projected, n_spans], dtype=np.int64)
