"""Robot-centred renderers of a :class:`~navlab.envs.pointnav.town.Town`: binary BEV and FPV RGB.

Pose: ``(x, y, yaw)`` in the town's world frame, metres and radians, yaw 0 facing +x and
counter-clockwise positive (see :mod:`.town`).

BEV (:func:`render_bev`): a ``size x size`` occupancy image covering ``metres x metres`` around
the robot, the robot at the image centre facing up: row 0 is the farthest ahead, column 0 the
farthest to the robot's left. Cell ``(i, j)`` samples the world at its centre, forward
``(size / 2 - i - 0.5) * cell`` and right ``(j + 0.5 - size / 2) * cell``; 1 is an obstacle or
outside the town. It reads the town's occupancy raster, whose box edges are on its grid, so it
equals ``town.occupied`` at the cell centres.

FPV (:func:`render_fpv`): a level pinhole camera (no pitch or roll) ``camera_height_m`` above
the robot, square pixels, ``fov_deg`` horizontal. It ray-casts the 3D scene: every obstacle is
a box standing on the ground, so the rays of one image column share one ground-plane line and
meet the same boxes at the same ray parameters; each box covers a contiguous run of the
column's rows (its front face, plus its top when the camera is above it), and the nearest
covering box wins (boxes are disjoint, so the nearest entry is the first hit). Rows below the
horizon that no box covers see the ground at ``camera_height_m / -ray_z``, coloured by the
town's ground raster; the rest see the sky. Faces are lit by the town's sun (Lambert plus
ambient) and fogged by distance. Only the ``max_boxes_per_column`` boxes nearest along each
column are considered, and only boxes whose ground track enters within ``max_dist_m``. So that
nothing pops in, over the last fifth of ``max_dist_m`` surfaces fade further and their fog
colour shifts to the sky's in the pixel's direction (the fog colour at and below the horizon),
which they reach at ``max_dist_m``: a box pixel is at least as far along its 3D ray as the box's
ground-track entry, so a box crossing the cull distance leaves the pixel unchanged.
:func:`render_fpv_reference` renders the same image one 3D ray per pixel, the slow reference
of its parity test.

Moving obstacles (:class:`~navlab.envs.pointnav.traffic.Traffic`): every renderer takes
``extra_boxes`` (K, 5), drawn with the town's own boxes (``extra_rgb`` (K, 3) their colours in
the FPV) without rebuilding the town's rasters. The BEV tests its cell centres against them
exactly. The FPV's nearest-entry rule needs them disjoint from the town's boxes; among
themselves they may overlap where the camera is below their tops (then each box shows only its
front face, and the nearest front face is the first hit).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from navlab.envs.pointnav.town import RASTER_M, VERGE, Town

_NEAR = 0.05  # ray parameter below which a box is treated as touching the camera


def _check_pose(pose: tuple[float, float, float], caller: str) -> tuple[float, float, float]:
    if len(pose) != 3 or not all(math.isfinite(float(v)) for v in pose):
        raise ValueError(f"{caller}: pose must be three finite floats (x, y, yaw), got {pose}")
    return float(pose[0]), float(pose[1]), float(pose[2])


@lru_cache(maxsize=16)
def _bev_offsets(size: int, metres: float) -> tuple[np.ndarray, np.ndarray]:
    """(size, size) forward and right offsets of the BEV cell centres, in metres."""
    cell = metres / size
    k = np.arange(size) + 0.5
    forward = (size / 2 - k) * cell
    right = (k - size / 2) * cell
    return np.repeat(forward[:, None], size, axis=1), np.repeat(right[None, :], size, axis=0)


def _check_extra(
    extra_boxes: np.ndarray | None, extra_rgb: np.ndarray | None, caller: str, rgb: bool
) -> tuple[np.ndarray, np.ndarray]:
    """(K, 5) float64 boxes and (K, 3) float32 colours (zeros when ``rgb`` is not needed)."""
    if extra_boxes is None:
        if extra_rgb is not None:
            raise ValueError(f"{caller}: extra_rgb given without extra_boxes")
        return np.zeros((0, 5)), np.zeros((0, 3), np.float32)
    boxes = np.asarray(extra_boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 5:
        raise ValueError(f"{caller}: extra_boxes must be (K, 5), got shape {boxes.shape}")
    if not rgb:
        return boxes, np.zeros((len(boxes), 3), np.float32)
    colours = None if extra_rgb is None else np.asarray(extra_rgb, dtype=np.float32)
    if colours is None or colours.shape != (len(boxes), 3):
        got = None if colours is None else colours.shape
        raise ValueError(f"{caller}: extra_rgb must be ({len(boxes)}, 3), got {got}")
    return boxes, colours


def render_bev(
    town: Town,
    pose: tuple[float, float, float],
    *,
    size: int = 64,
    metres: float = 32.0,
    extra_boxes: np.ndarray | None = None,
) -> np.ndarray:
    """Robot-centred binary occupancy, forward up.

    Args:
        town: the town.
        pose: (x, y, yaw) of the robot.
        size: image side in cells, >= 1.
        metres: side of the covered square in metres, > 0.
        extra_boxes: (K, 5) more obstacles (e.g. vehicles), occupied where a cell centre is
            inside one (half-open like the town's boxes).

    Returns:
        (size, size) uint8, 1 where occupied or outside the town.
    """
    if not isinstance(size, int | np.integer) or size < 1:
        raise ValueError(f"render_bev: size must be an int >= 1, got {size!r}")
    if not metres > 0:
        raise ValueError(f"render_bev: metres must be > 0, got {metres}")
    x, y, yaw = _check_pose(pose, "render_bev")
    extra, _ = _check_extra(extra_boxes, None, "render_bev", rgb=False)
    forward, right = _bev_offsets(int(size), float(metres))
    c, s = math.cos(yaw), math.sin(yaw)
    wx, wy = x + forward * c + right * s, y + forward * s - right * c
    ix = np.floor(wx / RASTER_M).astype(np.int64)
    iy = np.floor(wy / RASTER_M).astype(np.int64)
    occ = town.occupancy
    inside = (ix >= 0) & (ix < occ.shape[1]) & (iy >= 0) & (iy < occ.shape[0])
    hit = occ[iy.clip(0, occ.shape[0] - 1), ix.clip(0, occ.shape[1] - 1)]
    # only the extra boxes that reach the BEV's circumcircle are tested cell by cell
    reach = metres / math.sqrt(2)
    gap_x = np.maximum(np.maximum(extra[:, 0] - x, x - extra[:, 2]), 0.0)
    gap_y = np.maximum(np.maximum(extra[:, 1] - y, y - extra[:, 3]), 0.0)
    for x0, y0, x1, y1, _ in extra[np.hypot(gap_x, gap_y) < reach]:
        hit |= (x0 <= wx) & (wx < x1) & (y0 <= wy) & (wy < y1)
    return (hit | ~inside).astype(np.uint8)


@lru_cache(maxsize=16)
def _camera_rays(width: int, height: int, fov_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-column right offset and per-row up offset of the pixel rays, forward = 1."""
    focal = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    across = (np.arange(width) + 0.5 - width / 2) / focal
    up = (height / 2 - np.arange(height) - 0.5) / focal
    return across, up.astype(np.float32)  # per-pixel work runs in float32 for speed


def render_fpv(
    town: Town,
    pose: tuple[float, float, float],
    *,
    width: int = 84,
    height: int = 84,
    fov_deg: float = 90.0,
    camera_height_m: float = 1.0,
    max_dist_m: float = 100.0,
    max_boxes_per_column: int = 16,
    extra_boxes: np.ndarray | None = None,
    extra_rgb: np.ndarray | None = None,
) -> np.ndarray:
    """First-person RGB view by ray casting the town's ground and boxes.

    Args:
        town: the town.
        pose: (x, y, yaw) of the robot.
        width: image width in pixels, >= 1.
        height: image height in pixels, >= 1.
        fov_deg: horizontal field of view in degrees, in [10, 170].
        camera_height_m: camera height above the ground, > 0.
        max_dist_m: far plane in metres (everything fades into the sky there), > 0.
        max_boxes_per_column: the nearest boxes per image column that are drawn, >= 1.
        extra_boxes: (K, 5) more boxes (e.g. vehicles), disjoint from the town's.
        extra_rgb: (K, 3) their colours in [0, 1]; required with extra_boxes.

    Returns:
        (height, width, 3) uint8 RGB, row 0 at the top.
    """
    for name, v in (
        ("width", width),
        ("height", height),
        ("max_boxes_per_column", max_boxes_per_column),
    ):
        if not isinstance(v, int | np.integer) or v < 1:
            raise ValueError(f"render_fpv: {name} must be an int >= 1, got {v!r}")
    if not 10.0 <= fov_deg <= 170.0:
        raise ValueError(f"render_fpv: fov_deg must be in [10, 170], got {fov_deg}")
    if not camera_height_m > 0 or not max_dist_m > 0:
        raise ValueError(
            f"render_fpv: camera_height_m and max_dist_m must be > 0, got {camera_height_m}, "
            f"{max_dist_m}"
        )
    x, y, yaw = _check_pose(pose, "render_fpv")
    boxes, box_rgb = _scene(town, extra_boxes, extra_rgb, "render_fpv")
    across, up = _camera_rays(int(width), int(height), float(fov_deg))
    c, s = math.cos(yaw), math.sin(yaw)
    dx = c + across * s  # (W,) ground-plane ray direction per column, forward component 1
    dy = s - across * c
    h = camera_height_m
    weather = town.weather
    sun = weather.sun_dir
    amb = weather.ambient
    top_shade = amb + (1 - amb) * max(sun[2], 0.0)

    t_in, t_out, top, side_shade, rgb = _column_boxes(
        boxes, box_rgb, x, y, c, s, dx, dy, max_dist_m, int(max_boxes_per_column), sun, amb
    )
    # (W, K) run of rows each box covers, in units of ray z per unit forward
    with np.errstate(divide="ignore", invalid="ignore"):
        low = np.where(np.isfinite(t_in), -h / t_in, np.inf)
        high = np.where(top >= h, (top - h) / t_in, (top - h) / t_out)
    upc = up[:, None, None]
    covered = (upc >= low[None]) & (upc <= high[None])  # (H, W, K)
    depth = np.where(covered, t_in[None], np.inf)
    k = depth.argmin(axis=2)  # (H, W)
    cols = np.arange(width)[None, :]
    hit = np.isfinite(np.take_along_axis(depth, k[..., None], axis=2)[..., 0])

    t_hit = t_in[cols, k]
    z_top = top[cols, k]
    on_top = (z_top < h) & (up[:, None] > (z_top - h) / t_hit)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hit = np.where(on_top, (z_top - h) / up[:, None], t_hit)
        t_ground = np.where(up < 0, -h / up, np.inf)  # (H,)
    box_rgb = rgb[cols, k] * np.where(on_top, top_shade, side_shade[cols, k])[..., None]

    dx, dy = dx.astype(np.float32), dy.astype(np.float32)
    gx = x + t_ground[:, None] * dx[None, :]
    gy = y + t_ground[:, None] * dy[None, :]
    ground_rgb = weather.ground_rgb.astype(np.float32)[_ground_lookup(town, gx, gy)] * top_shade

    norm = np.sqrt((dx**2 + dy**2)[None, :] + up[:, None] ** 2)  # (H, W) ray length per unit t
    solid = hit | (up[:, None] < 0)
    dist = np.where(solid, np.where(hit, t_hit, t_ground[:, None]) * norm, 0.0)  # 0: sky
    surface = np.where(hit[..., None], box_rgb, ground_rgb) * weather.brightness
    fade = np.clip((max_dist_m - dist) / (0.2 * max_dist_m), 0.0, 1.0)[..., None]  # (H, W, 1)
    keep = np.exp(-weather.fog_density * dist)[..., None] * fade
    fog = (weather.fog_rgb * weather.brightness).astype(np.float32)
    sky_mix = np.clip(up, 0.0, 1.0)[:, None, None]
    sky = fog + ((weather.sky_rgb * weather.brightness).astype(np.float32) - fog) * sky_mix
    # towards the far plane the fog turns into the sky behind, so a culled box leaves no step
    haze = sky + (fog - sky) * fade
    out = np.where(solid[..., None], surface * keep + haze * (1 - keep), sky)
    return (np.clip(out, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)


def _scene(
    town: Town, extra_boxes: np.ndarray | None, extra_rgb: np.ndarray | None, caller: str
) -> tuple[np.ndarray, np.ndarray]:
    """The town's boxes (M, 5) and colours (M, 3), followed by the extra ones."""
    if extra_boxes is None and extra_rgb is None:
        return town.boxes, town.box_rgb
    extra, rgb = _check_extra(extra_boxes, extra_rgb, caller, rgb=True)
    return np.concatenate([town.boxes, extra]), np.concatenate([town.box_rgb, rgb])


def _column_boxes(
    boxes: np.ndarray,
    box_rgb: np.ndarray,
    x: float,
    y: float,
    c: float,
    s: float,
    dx: np.ndarray,
    dy: np.ndarray,
    max_dist_m: float,
    k: int,
    sun: np.ndarray,
    ambient: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The k nearest boxes each column's ground-plane ray crosses (slab test).

    Args:
        boxes: (M, 5) boxes; box_rgb: (M, 3) their colours.
        dx, dy: (W,) column ray directions.

    Returns:
        (W, k) entry and exit ray parameters (inf entry where there is no box), box heights,
        side-face shading, and (W, k, 3) colours.
    """
    b = boxes
    rx0, ry0, rx1, ry1 = b[:, 0] - x, b[:, 1] - y, b[:, 2] - x, b[:, 3] - y
    nearest = np.hypot(np.clip(0.0, rx0, rx1), np.clip(0.0, ry0, ry1))
    ahead = np.maximum(rx0 * c, rx1 * c) + np.maximum(ry0 * s, ry1 * s) > 0
    keep = np.flatnonzero((nearest < max_dist_m) & ahead)
    width = len(dx)
    if len(keep) == 0:  # one dummy box that no ray reaches keeps the shapes uniform
        inf = np.full((width, 1), np.inf)
        return inf, inf, np.zeros((width, 1)), np.ones((width, 1)), np.zeros((width, 1, 3))
    rx0, ry0, rx1, ry1 = rx0[keep], ry0[keep], rx1[keep], ry1[keep]
    safe_dx = np.where(np.abs(dx) < 1e-12, 1e-12, dx)[:, None]
    safe_dy = np.where(np.abs(dy) < 1e-12, 1e-12, dy)[:, None]
    tx0, tx1 = rx0 / safe_dx, rx1 / safe_dx  # (W, M)
    ty0, ty1 = ry0 / safe_dy, ry1 / safe_dy
    txn, tyn = np.minimum(tx0, tx1), np.minimum(ty0, ty1)
    t_in = np.maximum(txn, tyn)
    t_out = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
    x_face = txn > tyn
    reach = max_dist_m / np.hypot(dx, dy)[:, None]
    t_in_c = np.maximum(t_in, _NEAR)
    t_in = np.where((t_out > t_in_c) & (t_in < reach), t_in_c, np.inf)
    if t_in.shape[1] > k:
        sel = np.argpartition(t_in, k - 1, axis=1)[:, :k]
        t_in = np.take_along_axis(t_in, sel, axis=1)
        t_out = np.take_along_axis(t_out, sel, axis=1)
        x_face = np.take_along_axis(x_face, sel, axis=1)
        idx = keep[sel]
    else:
        idx = np.broadcast_to(keep, t_in.shape)
    # the face met first faces against the ray: -sign(d) along the slab's axis
    facing = np.where(x_face, -np.sign(dx)[:, None] * sun[0], -np.sign(dy)[:, None] * sun[1])
    shade = ambient + (1 - ambient) * np.maximum(facing, 0.0)
    f32 = np.float32
    return (
        t_in.astype(f32),
        t_out.astype(f32),
        b[idx, 4].astype(f32),
        shade.astype(f32),
        box_rgb[idx],
    )


def _ground_lookup(town: Town, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Ground classes from the town's raster at world points; verge outside and at infinity."""
    g = town.ground
    ix, iy = (
        np.floor(np.nan_to_num(v / RASTER_M, nan=-1, posinf=-1, neginf=-1)).astype(np.int64)
        for v in (gx, gy)
    )
    inside = (ix >= 0) & (ix < g.shape[1]) & (iy >= 0) & (iy < g.shape[0])
    return np.where(inside, g[iy.clip(0, g.shape[0] - 1), ix.clip(0, g.shape[1] - 1)], VERGE)


def render_fpv_reference(
    town: Town,
    pose: tuple[float, float, float],
    *,
    width: int = 84,
    height: int = 84,
    fov_deg: float = 90.0,
    camera_height_m: float = 1.0,
    max_dist_m: float = 100.0,
    extra_boxes: np.ndarray | None = None,
    extra_rgb: np.ndarray | None = None,
) -> np.ndarray:
    """Slow, obviously-correct :func:`render_fpv`: one full 3D ray per pixel, every box tested.

    The same camera, scene and shading as :func:`render_fpv` (all boxes considered, i.e. an
    unlimited ``max_boxes_per_column``), written pixel by pixel in plain Python for its parity
    test. The camera must be outside every box.

    Args:
        town: the town.
        pose: (x, y, yaw) of the robot.
        width: image width in pixels, >= 1.
        height: image height in pixels, >= 1.
        fov_deg: horizontal field of view in degrees.
        camera_height_m: camera height above the ground, > 0.
        max_dist_m: far plane in metres, > 0.
        extra_boxes: (K, 5) more boxes, as for :func:`render_fpv`.
        extra_rgb: (K, 3) their colours.

    Returns:
        (height, width, 3) uint8 RGB, row 0 at the top.
    """
    rgb, _ = _trace_reference(
        town, pose, width, height, fov_deg, camera_height_m, max_dist_m, extra_boxes, extra_rgb
    )
    return (np.clip(rgb, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)


_SKY_LABEL = -1  # _trace_reference labels: sky, -2 - ground class, or 8 * box + face


def _trace_reference(
    town: Town,
    pose: tuple[float, float, float],
    width: int,
    height: int,
    fov_deg: float,
    camera_height_m: float,
    max_dist_m: float,
    extra_boxes: np.ndarray | None = None,
    extra_rgb: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel colours and what each pixel sees, for :func:`render_fpv_reference`.

    Returns:
        (height, width, 3) float colours before quantisation, and (height, width) int64 labels:
        ``-1`` sky, ``-2 - c`` ground of class c, ``8 * m + f`` face f of box m (f: 0 the
        x-facing side, 1 the y-facing side, 2 the top; the extra boxes follow the town's).
    """
    x, y, yaw = _check_pose(pose, "render_fpv_reference")
    boxes, box_rgb = _scene(town, extra_boxes, extra_rgb, "render_fpv_reference")
    origin = (x, y, float(camera_height_m))
    focal = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    forward = (math.cos(yaw), math.sin(yaw))
    right = (forward[1], -forward[0])  # yaw - pi / 2
    rgb = np.zeros((height, width, 3))
    labels = np.zeros((height, width), dtype=np.int64)
    for i in range(height):
        for j in range(width):
            a = (j + 0.5 - width / 2) / focal
            u = (height / 2 - i - 0.5) / focal
            # unnormalised, forward component 1 (the pinhole's image plane at unit distance)
            d = (forward[0] + a * right[0], forward[1] + a * right[1], u)
            rgb[i, j], labels[i, j] = _shade_ray(town, boxes, box_rgb, origin, d, max_dist_m)
    return rgb, labels


def _shade_ray(
    town: Town,
    boxes: np.ndarray,
    box_rgb: np.ndarray,
    origin: tuple[float, float, float],
    d: tuple[float, float, float],
    max_dist_m: float,
) -> tuple[np.ndarray, int]:
    """Colour and label of the nearest surface along ``origin + t * d``, t > 0."""
    w = town.weather
    fog = w.fog_rgb * w.brightness
    best_t, label, base, normal = math.inf, _SKY_LABEL, None, None
    if d[2] < 0:
        best_t = -origin[2] / d[2]
        cls = _ground_at(town, origin[0] + best_t * d[0], origin[1] + best_t * d[1])
        label, base, normal = -2 - cls, w.ground_rgb[cls], (0.0, 0.0, 1.0)
    horizontal = math.hypot(d[0], d[1])
    for m, (x0, y0, x1, y1, top) in enumerate(boxes):
        spans = [
            _slab(origin[0], d[0], x0, x1),
            _slab(origin[1], d[1], y0, y1),
            _slab(origin[2], d[2], 0.0, top),
        ]
        if None in spans:
            continue
        t_near = max(lo for lo, _ in spans)
        t_far = min(hi for _, hi in spans)
        if t_near >= t_far or t_far <= 0:
            continue
        if t_near <= 0:
            raise ValueError(f"render_fpv_reference: the camera {origin} is inside box {m}")
        # render_fpv draws a box only where the ray's ground track enters its footprint
        # within the far plane
        if max(spans[0][0], spans[1][0]) * horizontal >= max_dist_m or t_near >= best_t:
            continue
        axis = max(range(3), key=lambda k: spans[k][0])
        n = [0.0, 0.0, 0.0]
        n[axis] = -math.copysign(1.0, d[axis])  # the entered face faces against the ray
        best_t, label, base, normal = t_near, 8 * m + axis, box_rgb[m], tuple(n)
    # the sky in this direction: fog colour at the horizon to sky_rgb where the ray climbs 1 per
    # unit forward (and the fog colour below the horizon)
    sky = fog + (w.sky_rgb * w.brightness - fog) * min(max(d[2], 0.0), 1.0)
    if base is None:
        return sky, label
    lambert = max(sum(n_k * s_k for n_k, s_k in zip(normal, w.sun_dir, strict=True)), 0.0)
    surface = base * (w.ambient + (1 - w.ambient) * lambert) * w.brightness
    dist = best_t * math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
    fade = min(max((max_dist_m - dist) / (0.2 * max_dist_m), 0.0), 1.0)
    keep = math.exp(-w.fog_density * dist) * fade
    # the fog colour reaches the sky behind at the far plane, where boxes are culled
    haze = sky + (fog - sky) * fade
    return surface * keep + haze * (1 - keep), label


def _slab(o: float, d: float, lo: float, hi: float) -> tuple[float, float] | None:
    """Ray parameters between which ``o + t * d`` lies in ``[lo, hi]``; None if never."""
    if d == 0:
        return (-math.inf, math.inf) if lo <= o <= hi else None
    t0, t1 = (lo - o) / d, (hi - o) / d
    return min(t0, t1), max(t0, t1)


def _ground_at(town: Town, gx: float, gy: float) -> int:
    """Ground class of the raster cell holding a world point; verge outside the town."""
    ix, iy = math.floor(gx / RASTER_M), math.floor(gy / RASTER_M)
    rows, cols = town.ground.shape
    return int(town.ground[iy, ix]) if 0 <= ix < cols and 0 <= iy < rows else VERGE
