"""The BeoGym motion model P (thesis 5.2, Algorithm 2 lines 7-13): a differential-drive robot
that follows the terrain of a sector's elevation map and is stopped by its occupancy map.

One control step (:meth:`TerrainMotion.step`):

1. The planar pose ``(x, y, yaw)`` moves by :meth:`navlab.envs.pointnav.robot.DiffDrive.step`.
2. If the new position is not *known* in the current sector (outside its grid, or on an
   UNKNOWN cell: "outside E_V"), the agent is handed over to the first adjacent sector in
   which it is known and FREE (else known at all), through the sequence graph's transform; the
   position and the direction of travel, on the plane of the last ground, are carried into that
   sector's frame (:func:`carry`). No such sector: the current one judges the move.
3. The move is refused (the agent stays, a collision is flagged) when the centre's cell is not
   FREE, when the footprint disc (``DiffDrive.radius_m``) overlaps an OCCUPIED cell of that
   sector's grid, or when the ground height there is unknown.
4. Otherwise ``z`` is the ground height at the new position (bilinear in the cell centres,
   over the known cells only) and roll and pitch make the body's z axis the normal of the plane
   fitted to the known cells within ``slope_window_m``; the forward axis is the heading laid on
   that plane.

Frames: a sector's frame is its maps' frame (z up, :mod:`navlab.campus.maps`); the body frame is
x forward, y left, z up; ``R = Rz(yaw) Ry(pitch) Rx(roll)``, so pitch < 0 is nose up. The
camera sits ``camera_height_m`` along the body's z axis above the ground point and looks along
its x axis; its view matrix is the OpenCV world-to-camera matrix of
:func:`navlab.envs.beogym.render.render` (x right, y down, z forward).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from navlab.campus.maps import FREE, OCCUPIED, UNKNOWN, GridMaps
from navlab.envs.pointnav.robot import DiffDrive, disc_overlaps

# Body (x forward, y left, z up) to OpenCV camera (x right, y down, z forward): columns are the
# camera axes in body coordinates.
R_BODY_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


class Sectors(Protocol):
    """What the motion model needs of a scene (:class:`navlab.envs.beogym.scene.Scene`)."""

    def maps(self, index: int) -> GridMaps: ...

    def neighbours(self, index: int) -> tuple[int, ...]: ...

    def transform(self, a: int, b: int) -> np.ndarray: ...


@dataclass(frozen=True, eq=False)
class BodyPose:
    """The agent's 6D pose in a sector's frame.

    Attributes:
        sector: the sector whose frame the pose is in.
        xyz: (3,) position of the body origin, on the ground.
        rpy: (3,) roll, pitch, yaw in radians (``R = Rz(yaw) Ry(pitch) Rx(roll)``).
    """

    sector: int
    xyz: np.ndarray
    rpy: np.ndarray

    @property
    def planar(self) -> np.ndarray:
        """(3,) ``(x, y, yaw)``, the pose DiffDrive moves."""
        return np.array([self.xyz[0], self.xyz[1], self.rpy[2]])

    def matrix(self) -> np.ndarray:
        """(4, 4) T_sector_body."""
        T = np.eye(4)
        T[:3, :3] = rotation(*self.rpy)
        T[:3, 3] = self.xyz
        return T


def rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def is_known(maps: GridMaps, xy: np.ndarray) -> bool:
    """Whether ``xy`` lies on a FREE or OCCUPIED cell of ``maps`` (inside "E_V")."""
    return cell_value(maps, xy) != UNKNOWN


def cell_value(maps: GridMaps, xy: np.ndarray) -> int:
    """The occupancy of the cell under ``xy``; UNKNOWN outside the grid."""
    rows, cols, inside = maps.cell_of(np.asarray(xy, dtype=np.float64)[None, :2])
    return int(maps.occupancy[rows[0], cols[0]]) if inside[0] else UNKNOWN


def ground_height(maps: GridMaps, xy: np.ndarray) -> float:
    """The ground height at ``xy``: bilinear in the four nearest cell centres, known ones only.

    Unknown (NaN) or off-grid corners drop out and the others' weights are renormalised; the
    cell under ``xy`` always weighs at least 1/4, so the height is known wherever that cell is.

    Args:
        maps: the sector's maps.
        xy: (2,) position in the maps' frame.

    Returns:
        The height in metres, NaN where no corner is known.
    """
    u = (np.asarray(xy[:2], dtype=np.float64) - maps.origin_xy) / maps.resolution_m - 0.5
    c0, r0 = (int(math.floor(v)) for v in u)
    fc, fr = u[0] - c0, u[1] - r0
    h, w = maps.shape
    total, weight = 0.0, 0.0
    corners = ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)))
    for dr, dc, wt in (*corners, (1, 1, fr * fc)):
        r, c = r0 + dr, c0 + dc
        if wt > 0 and 0 <= r < h and 0 <= c < w and np.isfinite(maps.elevation[r, c]):
            total += wt * float(maps.elevation[r, c])
            weight += wt
    return total / weight if weight > 0 else math.nan


def _window(maps: GridMaps, xy: np.ndarray, half_m: float) -> tuple[slice, slice]:
    """Rows and columns of the cells whose centres may lie within ``half_m`` of ``xy``."""
    r = maps.resolution_m
    (c0, r0), (c1, r1) = (
        np.floor((np.asarray(xy[:2]) + s * half_m - maps.origin_xy) / r).astype(int)
        for s in (-1, 1)
    )
    h, w = maps.shape
    return slice(max(r0, 0), min(r1 + 1, h)), slice(max(c0, 0), min(c1 + 1, w))


def ground_normal(maps: GridMaps, xy: np.ndarray, window_m: float) -> np.ndarray:
    """The unit normal (z > 0) of the plane fitted to the known cells around ``xy``.

    Args:
        maps: the sector's maps.
        xy: (2,) position in the maps' frame.
        window_m: side of the square of cells fitted (at least the 3 x 3 cells around ``xy``).

    Returns:
        (3,) unit normal; ``(0, 0, 1)`` when fewer than three known cells span a plane.
    """
    rows, cols = _window(maps, xy, max(window_m / 2, maps.resolution_m))
    z = maps.elevation[rows, cols].astype(np.float64)
    ii, jj = np.mgrid[rows, cols]
    known = np.isfinite(z)
    if known.sum() < 3:
        return np.array([0.0, 0.0, 1.0])
    # Cell indices as coordinates: the plane's slope per cell, divided by the resolution below.
    design = np.column_stack([jj[known], ii[known], np.ones(int(known.sum()))]).astype(np.float64)
    coef, _, rank, _ = np.linalg.lstsq(design, z[known], rcond=None)
    if rank < 3:
        return np.array([0.0, 0.0, 1.0])
    n = np.array([-coef[0] / maps.resolution_m, -coef[1] / maps.resolution_m, 1.0])
    return n / np.linalg.norm(n)


def tilt(normal: np.ndarray, yaw: float) -> tuple[float, float]:
    """(roll, pitch) that turn the body's z axis to ``normal`` at heading ``yaw``.

    With ``n' = Rz(-yaw) n`` = ``(sin p cos r, -sin r, cos p cos r)``.
    """
    c, s = math.cos(yaw), math.sin(yaw)
    nx, ny, nz = c * normal[0] + s * normal[1], -s * normal[0] + c * normal[1], normal[2]
    return -math.asin(max(-1.0, min(1.0, ny))), math.atan2(nx, nz)


def footprint_hits(maps: GridMaps, xy: np.ndarray, radius_m: float) -> bool:
    """Whether a disc at ``xy`` overlaps an OCCUPIED cell of ``maps`` (off-grid cells do not)."""
    rows, cols = _window(maps, xy, radius_m)
    ii, jj = np.nonzero(maps.occupancy[rows, cols] == OCCUPIED)
    if len(ii) == 0:
        return False
    r = maps.resolution_m
    lo = maps.origin_xy + np.column_stack([jj + cols.start, ii + rows.start]) * r
    boxes = np.column_stack([lo, lo + r, np.zeros(len(lo))])  # disc_overlaps' box rows
    return bool(disc_overlaps(np.asarray(xy[:2], dtype=np.float64), radius_m, boxes))


def carry(T_b_a: np.ndarray, pose: BodyPose, planar: np.ndarray) -> tuple[np.ndarray, float]:
    """A move that left frame a, seen in frame b: its end point and heading there.

    The end point lies on the plane of the last pose's ground, and the heading is the direction
    of travel on that plane, so the robot goes on along the same line over the ground when the
    two sector frames are tilted against each other (a sector's frame is a scan's pose).

    Args:
        T_b_a: (4, 4) maps frame-a coordinates to frame b.
        pose: the last pose, in frame a.
        planar: (3,) ``(x, y, yaw)`` the move ends at, in frame a.

    Returns:
        ((3,) the end point in frame b, yaw in frame b: the azimuth of the direction of travel).
    """
    p, d = on_ground(pose, planar)
    return T_b_a[:3, :3] @ p + T_b_a[:3, 3], math.atan2(*(T_b_a[:3, :3] @ d)[1::-1])


def on_ground(pose: BodyPose, planar: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The planar pose ``planar`` laid on the plane of ``pose``'s ground (its body z axis).

    Returns:
        ((3,) the point above or below ``planar[:2]`` on that plane, (3,) the unit direction on
        that plane whose azimuth is ``planar[2]``).
    """
    n = pose.matrix()[:3, 2]
    dx, dy = planar[0] - pose.xyz[0], planar[1] - pose.xyz[1]
    z = pose.xyz[2] - (n[0] * dx + n[1] * dy) / n[2]
    roll, pitch = tilt(n, float(planar[2]))
    return np.array([planar[0], planar[1], z]), rotation(roll, pitch, float(planar[2]))[:, 0]


def handover(scene: Sectors, sector: int, point: np.ndarray) -> tuple[int, np.ndarray] | None:
    """The adjacent sector that takes over an agent at ``point``, if any.

    Args:
        scene: the sectors.
        sector: the current sector.
        point: (3,) position in the current sector's frame.

    Returns:
        (sector id, (4, 4) T_new_current) of the first neighbour in which ``point`` lies on a
        FREE cell, else of the first in which it is known; None when no neighbour knows it.
    """
    known = None
    for b in scene.neighbours(sector):
        T = scene.transform(b, sector)
        p = T[:3, :3] @ point + T[:3, 3]
        value = cell_value(scene.maps(b), p)
        if value == FREE:
            return b, T
        if value != UNKNOWN and known is None:
            known = (b, T)
    return known


@dataclass(frozen=True)
class TerrainMotion:
    """The terrain-following, collision-checked differential-drive motion model.

    Attributes:
        robot: planar kinematics, speed limits, control period and footprint radius.
        slope_window_m: side of the square of cells whose fitted plane gives roll and pitch.
        camera_height_m: the camera's height above the ground point, along the body z axis.
    """

    robot: DiffDrive = field(default_factory=DiffDrive)
    slope_window_m: float = 1.0
    camera_height_m: float = 1.0

    def __post_init__(self) -> None:
        for name in ("slope_window_m", "camera_height_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"TerrainMotion.{name}: expected > 0, got {getattr(self, name)}")

    def place(self, maps: GridMaps, sector: int, x: float, y: float, yaw: float) -> BodyPose | None:
        """The body pose on the terrain at a planar position, None where it may not stand.

        Args:
            maps: the maps of ``sector``.
            sector: the sector id the pose is in.
            x: position in the sector's frame.
            y: position in the sector's frame.
            yaw: heading in the sector's frame.

        Returns:
            The pose, or None when the cell is not FREE, the footprint overlaps an OCCUPIED
            cell, or the ground height is unknown.
        """
        xy = np.array([x, y], dtype=np.float64)
        if cell_value(maps, xy) != FREE or footprint_hits(maps, xy, self.robot.radius_m):
            return None
        z = ground_height(maps, xy)
        if not math.isfinite(z):
            return None
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        roll, pitch = tilt(ground_normal(maps, xy, self.slope_window_m), yaw)
        return BodyPose(sector, np.array([x, y, z]), np.array([roll, pitch, yaw]))

    def step(
        self, scene: Sectors, pose: BodyPose, v: float, omega: float, dt: float | None = None
    ) -> tuple[BodyPose, bool]:
        """One control step (module docstring).

        Args:
            scene: the sectors, for maps, neighbours and transforms.
            pose: the current pose.
            v: linear speed (m/s), clipped to the robot's limit.
            omega: angular speed (rad/s), clipped to the robot's limit.
            dt: seconds; the robot's control period by default.

        Returns:
            (new pose, collided); on a collision the pose is ``pose`` itself.
        """
        planar = self.robot.step(pose.planar, v, omega, dt)
        sector, maps = pose.sector, scene.maps(pose.sector)
        x, y, yaw = planar
        if not is_known(maps, planar[:2]):
            found = handover(scene, sector, on_ground(pose, planar)[0])
            if found is not None:
                sector, T = found
                p, yaw = carry(T, pose, planar)
                x, y, maps = p[0], p[1], scene.maps(sector)
        new = self.place(maps, sector, x, y, yaw)
        return (pose, True) if new is None else (new, False)

    def viewmat(self, pose: BodyPose) -> np.ndarray:
        """(4, 4) the camera's world(sector)-to-camera matrix, OpenCV convention."""
        T = pose.matrix()
        R_cam = T[:3, :3] @ R_BODY_CAMERA
        centre = T[:3, 3] + self.camera_height_m * T[:3, 2]
        view = np.eye(4)
        view[:3, :3] = R_cam.T
        view[:3, 3] = -R_cam.T @ centre
        return view


def intrinsics(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """(3, 3) pinhole intrinsics with square pixels, ``hfov_deg`` across the width, centred."""
    if not 0 < hfov_deg < 180:
        raise ValueError(f"intrinsics: hfov_deg must be in (0, 180), got {hfov_deg}")
    f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
