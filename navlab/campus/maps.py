"""Per-sector merged point clouds and the occupancy and elevation maps on a ground grid.

BeoGym (thesis 5.2, Fig. 5.4, Algorithm 2) samples start poses from a sector's occupancy map,
detects collisions with it, and sets the agent's height from its elevation map. Both come from
the sector's scans merged into the sector's reference frame (:func:`merge_scans`).

Grid: cell ``(i, j)`` covers ``x in [x0 + j r, x0 + (j + 1) r)`` and ``y in [y0 + i r, y0 +
(i + 1) r)`` with ``(x0, y0) = origin_xy`` and ``r = resolution_m``; rows run north (+y), columns
east (+x), in the sector frame (z up). The PNG preview is flipped so that north is up.

Rules of :func:`occupancy_and_elevation` (heights in metres, all in the sector frame):

1. A cell is *known* when at least ``min_points`` points fall in it; others are unknown (NaN
   elevation, occupancy 255).
2. Its *lowest height* is the ``ground_percentile`` percentile of its points' z (a low percentile
   rather than the minimum, so that a stray point below the ground does not pull it down).
3. Its *ground* is its lowest height, unless that stands more than ``ground_band_m[1]`` above the
   least lowest height of the known cells within ``ground_window_m`` (a square window): then the
   cell sees only the top of something (a box, a car roof) and takes that neighbourhood ground.
   So obstacles narrower than the window are found from their tops, and a slope steeper than
   ``ground_band_m[1] / (ground_window_m / 2)`` reads as an obstacle; a cell whose window holds
   nothing lower takes its own lowest points as ground.
4. The elevation map is the ground of every known cell.
5. A known cell is *occupied* (1) when at least ``min_points`` of its points lie in
   ``obstacle_band_m`` above its ground (lower bound included, upper excluded: overhangs above the
   band, such as tree canopies, do not block), else *free* (0) when at least ``min_points`` lie in
   ``ground_band_m`` around its ground (bounds included), else unknown (255).

Files (:func:`save_maps`), in a sector's folder (``navlab.campus.sectors.sector_dir``):
``maps.npz`` (``elevation`` (H, W) float32 with NaN where unknown, ``occupancy`` (H, W) uint8),
``maps.json`` (format ``navlab.campus_maps/1``: ``resolution_m``, ``origin_xy``, ``shape``
``[H, W]``, ``frame``, ``occupancy_values``, ``params``: the settings that made it) and
``maps.png`` (occupancy left: free white, occupied black, unknown grey; elevation right, viridis,
unknown grey). :func:`write_sector_maps` also writes ``cloud.npy``, the merged (N, 4) float32
x y z intensity cloud in the sector frame.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.ndimage import minimum_filter

from navlab.campus.sectors import Sector, check_pose, relative_transform, sector_dir
from navlab.storage.atomic import atomic_open, atomic_write_bytes, atomic_write_json

MAPS_FORMAT = "navlab.campus_maps/1"
FREE, OCCUPIED, UNKNOWN = 0, 1, 255
MAX_CELLS = 100_000_000  # ~0.5 GB of maps; anything larger is a wrong extent or resolution
_GREY = 128


@dataclass(frozen=True, eq=False)
class GridMaps:
    """A sector's ground maps.

    Attributes:
        origin_xy: (2,) float64, the outer corner of cell (0, 0) (least x and y).
        resolution_m: the side of a cell.
        elevation: (H, W) float32 ground height, NaN where unknown.
        occupancy: (H, W) uint8, FREE, OCCUPIED or UNKNOWN.
    """

    origin_xy: np.ndarray
    resolution_m: float
    elevation: np.ndarray
    occupancy: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W): rows along y, columns along x."""
        return self.occupancy.shape

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The cells that points fall in.

        Args:
            xy: (N, 2) x y in the maps' frame.

        Returns:
            rows (N,) int64, cols (N,) int64, inside (N,) bool; rows and cols are only meaningful
            where inside.
        """
        xy = np.asarray(xy, dtype=np.float64)
        return _cells(xy, self.origin_xy, self.resolution_m, self.shape)


def _cells(
    xy: np.ndarray, origin: np.ndarray, resolution_m: float, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and inside mask of (N, 2) points on a grid; see :meth:`GridMaps.cell_of`."""
    ij = np.floor((xy - origin) / resolution_m)
    cols, rows = ij[:, 0].astype(np.int64), ij[:, 1].astype(np.int64)
    h, w = shape
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    return rows, cols, inside


def merge_scans(
    scans: Iterable[tuple[np.ndarray, np.ndarray]], T_world_ref: np.ndarray
) -> np.ndarray:
    """Merges LiDAR scans into one cloud in a reference frame.

    Args:
        scans: pairs of (points (N, 4) x y z intensity in the LiDAR frame, T_world_lidar (4, 4)).
        T_world_ref: (4, 4) pose of the reference frame (a sector's first scan).

    Returns:
        (M, 4) float32 x y z intensity in the reference frame, scans in the given order.
    """
    ref = check_pose(T_world_ref, "T_world_ref")
    out = []
    for k, (points, T_world_lidar) in enumerate(scans):
        p = np.asarray(points)
        if p.ndim != 2 or p.shape[1] != 4:
            raise ValueError(f"scans[{k}]: expected (N, 4) points, got shape {p.shape}")
        T = relative_transform(ref, check_pose(T_world_lidar, f"scans[{k}] pose"))
        xyz = p[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        out.append(np.column_stack([xyz, p[:, 3]]).astype(np.float32))
    return np.concatenate(out) if out else np.zeros((0, 4), np.float32)


def _grid(
    xy: np.ndarray, resolution_m: float, extent: Sequence[float] | None
) -> tuple[np.ndarray, int, int]:
    """(origin_xy, H, W) of the grid covering ``extent`` or, when None, the points."""
    if extent is None:
        if len(xy) == 0:
            raise ValueError("points_xyz: no points to bound the grid (give extent)")
        origin = np.floor(xy.min(axis=0) / resolution_m) * resolution_m
        w, h = (np.floor((xy.max(axis=0) - origin) / resolution_m).astype(np.int64) + 1).tolist()
    else:
        x_min, y_min, x_max, y_max = (float(v) for v in extent)
        if not (x_max > x_min and y_max > y_min):
            raise ValueError(f"extent: expected (x_min, y_min, x_max, y_max), got {extent}")
        origin = np.array([x_min, y_min])
        # The tolerance keeps an extent that is a whole number of cells from gaining one.
        w = int(np.ceil((x_max - x_min) / resolution_m - 1e-9))
        h = int(np.ceil((y_max - y_min) / resolution_m - 1e-9))
    if h * w > MAX_CELLS:
        raise ValueError(
            f"extent/resolution_m: a {h} x {w} grid is over {MAX_CELLS} cells "
            "(give a smaller extent or a coarser resolution_m)"
        )
    return origin, h, w


def _band(band: Sequence[float], name: str) -> tuple[float, float]:
    lo, hi = (float(v) for v in band)
    if not lo < hi:
        raise ValueError(f"{name}: expected (low, high) with low < high, got {tuple(band)}")
    return lo, hi


def occupancy_and_elevation(
    points_xyz: np.ndarray,
    *,
    resolution_m: float = 0.2,
    extent: Sequence[float] | None = None,
    ground_band_m: Sequence[float] = (-0.3, 0.3),
    obstacle_band_m: Sequence[float] = (0.3, 2.0),
    min_points: int = 2,
    ground_percentile: float = 10.0,
    ground_window_m: float = 2.0,
) -> GridMaps:
    """Occupancy and elevation maps of a point cloud (rules in the module docstring).

    Args:
        points_xyz: (N, >=3) points in the sector frame; columns past z are ignored.
        resolution_m: the side of a cell.
        extent: (x_min, y_min, x_max, y_max) of the grid; None bounds the points.
        ground_band_m: heights around a cell's ground that count as ground.
        obstacle_band_m: heights above a cell's ground that block the robot.
        min_points: points a cell needs to be known, occupied or free.
        ground_percentile: the percentile of a cell's heights taken as its lowest height.
        ground_window_m: side of the window that supplies the ground under an obstacle's top.

    Returns:
        The maps.
    """
    pts = np.asarray(points_xyz, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points_xyz: expected (N, 3) points, got shape {pts.shape}")
    if resolution_m <= 0 or min_points < 1 or not 0 <= ground_percentile <= 100:
        raise ValueError(
            "resolution_m > 0, min_points >= 1 and 0 <= ground_percentile <= 100 expected, got "
            f"{resolution_m}, {min_points}, {ground_percentile}"
        )
    ground_lo, ground_hi = _band(ground_band_m, "ground_band_m")
    obstacle_lo, obstacle_hi = _band(obstacle_band_m, "obstacle_band_m")
    pts = pts[np.isfinite(pts[:, :3]).all(axis=1)]
    origin, h, w = _grid(pts[:, :2], resolution_m, extent)
    rows, cols, inside = _cells(pts[:, :2], origin, resolution_m, (h, w))
    flat, z = rows[inside] * w + cols[inside], pts[inside, 2]

    order = np.lexsort((z, flat))
    counts = np.bincount(flat, minlength=h * w)
    known = counts >= min_points
    starts = np.cumsum(counts) - counts
    pick = starts[known] + np.floor(ground_percentile / 100 * (counts[known] - 1)).astype(np.int64)
    lowest = np.full(h * w, np.inf)
    lowest[known] = z[order][pick]

    half = max(int(round(ground_window_m / 2 / resolution_m)), 0)
    near = minimum_filter(lowest.reshape(h, w), size=2 * half + 1, mode="constant", cval=np.inf)
    near = near.reshape(-1)
    ground = np.full(h * w, np.nan)
    ground[known] = np.where(lowest[known] - near[known] <= ground_hi, lowest[known], near[known])

    dz = z - ground[flat]  # NaN (never in a band) in unknown cells
    n_obstacle = np.bincount(flat[(dz >= obstacle_lo) & (dz < obstacle_hi)], minlength=h * w)
    n_ground = np.bincount(flat[(dz >= ground_lo) & (dz <= ground_hi)], minlength=h * w)
    occupancy = np.full(h * w, UNKNOWN, np.uint8)
    occupancy[n_ground >= min_points] = FREE
    occupancy[n_obstacle >= min_points] = OCCUPIED
    return GridMaps(
        origin_xy=origin,
        resolution_m=float(resolution_m),
        elevation=ground.reshape(h, w).astype(np.float32),
        occupancy=occupancy.reshape(h, w),
    )


def preview(maps: GridMaps) -> np.ndarray:
    """The PNG preview: occupancy and elevation side by side, north up.

    Returns:
        (H, 2 W + 2, 3) uint8 BGR.
    """
    occ = np.full(maps.shape, _GREY, np.uint8)
    occ[maps.occupancy == FREE] = 255
    occ[maps.occupancy == OCCUPIED] = 0
    elev = maps.elevation
    seen = np.isfinite(elev)
    scaled = np.zeros(maps.shape, np.uint8)
    if seen.any():
        lo, hi = float(elev[seen].min()), float(elev[seen].max())
        scaled[seen] = np.round((elev[seen] - lo) / max(hi - lo, 1e-6) * 255).astype(np.uint8)
    colour = cv2.applyColorMap(scaled, cv2.COLORMAP_VIRIDIS)
    colour[~seen] = _GREY
    gap = np.full((maps.shape[0], 2, 3), _GREY, np.uint8)
    return np.flipud(np.hstack([cv2.cvtColor(occ, cv2.COLOR_GRAY2BGR), gap, colour])).copy()


def save_maps(
    directory: str | Path, maps: GridMaps, *, params: Mapping[str, Any] | None = None
) -> dict[str, Path]:
    """Writes ``maps.npz``, ``maps.json`` and ``maps.png`` into ``directory``, each atomically.

    Args:
        directory: the sector's folder (created when missing).
        maps: the maps.
        params: the settings that made them, recorded in ``maps.json``.

    Returns:
        {"arrays", "meta", "preview"} -> the written paths.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = {"arrays": d / "maps.npz", "meta": d / "maps.json", "preview": d / "maps.png"}
    with atomic_open(paths["arrays"], "wb") as f:
        np.savez_compressed(f, elevation=maps.elevation, occupancy=maps.occupancy)
    ok, png = cv2.imencode(".png", preview(maps))
    if not ok:
        raise RuntimeError(f"{paths['preview']}: PNG encoding failed")
    atomic_write_bytes(paths["preview"], png.tobytes())
    # The JSON goes last: a folder with maps.json has the arrays it describes.
    atomic_write_json(
        paths["meta"],
        {
            "format": MAPS_FORMAT,
            "resolution_m": maps.resolution_m,
            "origin_xy": [float(v) for v in maps.origin_xy],
            "shape": list(maps.shape),
            "frame": "sector (T_world_sector of the sequence graph node); rows +y, columns +x",
            "occupancy_values": {"free": FREE, "occupied": OCCUPIED, "unknown": UNKNOWN},
            "arrays": paths["arrays"].name,
            "params": dict(params or {}),
        },
    )
    return paths


def load_maps(directory: str | Path) -> GridMaps:
    """Reads the maps :func:`save_maps` wrote into ``directory`` (or the ``maps.json`` path).

    Raises:
        ValueError: naming the file and field that is missing or does not match.
    """
    meta_path = Path(directory)
    if meta_path.is_dir():
        meta_path = meta_path / "maps.json"
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{meta_path}: cannot read maps metadata ({e})") from e
    if not isinstance(meta, dict) or meta.get("format") != MAPS_FORMAT:
        raise ValueError(f"{meta_path}: format: expected {MAPS_FORMAT!r}")
    try:
        resolution = float(meta["resolution_m"])
        origin = np.asarray(meta["origin_xy"], dtype=np.float64)
        shape = tuple(int(v) for v in meta["shape"])
        arrays_path = meta_path.parent / str(meta["arrays"])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{meta_path}: missing or mistyped field ({e!r})") from e
    if resolution <= 0 or origin.shape != (2,) or len(shape) != 2:
        raise ValueError(f"{meta_path}: expected resolution_m > 0, origin_xy [x, y], shape [H, W]")
    with np.load(arrays_path) as z:
        arrays = {k: z[k] for k in ("elevation", "occupancy") if k in z}
    for key, dtype in (("elevation", np.float32), ("occupancy", np.uint8)):
        a = arrays.get(key)
        if a is None or a.dtype != dtype or a.shape != shape:
            got = "missing" if a is None else f"{a.dtype} {a.shape}"
            raise ValueError(f"{arrays_path}: {key}: expected {np.dtype(dtype)} {shape}, got {got}")
    return GridMaps(origin, resolution, arrays["elevation"], arrays["occupancy"])


def sector_cloud(
    session: str | Path,
    sector: Sector,
    scan_stamps_ns: np.ndarray,
    scan_poses: np.ndarray,
) -> np.ndarray:
    """Reads a sector's scans (``<session>/scans/<stamp_ns>.npy``) merged in its frame.

    Args:
        session: the session directory.
        sector: the sector.
        scan_stamps_ns: (S,) int64 stamps of every scan of the session, ascending.
        scan_poses: (S, 4, 4) T_world_lidar of those scans.

    Returns:
        (N, 4) float32 x y z intensity in the sector frame.
    """
    stamps = np.asarray(scan_stamps_ns, dtype=np.int64)
    at = np.searchsorted(stamps, sector.scan_stamps_ns)
    found = (at < len(stamps)) & (stamps[np.minimum(at, len(stamps) - 1)] == sector.scan_stamps_ns)
    if not found.all():
        missing = sector.scan_stamps_ns[~found][0]
        raise ValueError(f"sector {sector.index}: scan {missing} has no pose in scan_stamps_ns")
    scan_dir = Path(session) / "scans"

    def scans() -> Iterable[tuple[np.ndarray, np.ndarray]]:
        for t, k in zip(sector.scan_stamps_ns, at, strict=True):
            path = scan_dir / f"{int(t)}.npy"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: scan of sector {sector.index} is missing")
            yield np.load(path), scan_poses[k]

    return merge_scans(scans(), sector.T_world_sector)


def write_sector_maps(
    session: str | Path,
    sector: Sector,
    scan_stamps_ns: np.ndarray,
    scan_poses: np.ndarray,
    **grid: Any,
) -> dict[str, str]:
    """Merges a sector's scans and writes ``cloud.npy`` and its maps into its folder.

    Args:
        session: the session directory.
        sector: the sector.
        scan_stamps_ns: (S,) int64 stamps of every scan of the session, ascending.
        scan_poses: (S, 4, 4) T_world_lidar of those scans.
        **grid: keyword arguments of :func:`occupancy_and_elevation`.

    Returns:
        The sector's ``files`` entries: {"cloud", "maps"} -> paths relative to ``session``.
    """
    session = Path(session)
    d = sector_dir(session, sector.index)
    d.mkdir(parents=True, exist_ok=True)
    cloud = sector_cloud(session, sector, scan_stamps_ns, scan_poses)
    with atomic_open(d / "cloud.npy", "wb") as f:
        np.save(f, cloud)
    maps = occupancy_and_elevation(cloud, **grid)
    paths = save_maps(d, maps, params=grid)
    return {
        "cloud": (d / "cloud.npy").relative_to(session).as_posix(),
        "maps": paths["meta"].relative_to(session).as_posix(),
    }
