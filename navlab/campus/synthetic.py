"""Synthetic campus sessions: a robot with a camera ring and a LiDAR in the procedural town,
written as ROS1 and ROS2 bags with known ground truth.

The scene is :func:`navlab.envs.pointnav.town.make_town`: ground (road, centre marking, sidewalk,
verge) and axis-aligned boxes standing on it (buildings, and props such as bins and posts). Every
surface carries a label of :data:`LABELS`: road and marking are ``road``, the verge is ``grass``,
boxes with a footprint side over :data:`PROP_MAX_M` are buildings, the rest ``pole``.

Sensors (frames as in the campus contract): the robot base sits on the ground at ``(x, y, yaw)``;
the LiDAR (x forward, y left, z up) is ``lidar_height_m`` above it; camera ``k`` (OpenCV frame,
level, no distortion) looks out at yaw ``360 (k - 1) / cameras`` degrees from the robot's
forward, ``ring_radius_m`` out from the LiDAR's axis at ``camera_height_m``. Pixel ``(row i,
column j)`` has its centre at image coordinates ``(u, v) = (j, i)``, so ``K`` projects a point
onto the pixel it is rendered in (``cx = (width - 1) / 2``). A LiDAR scan is taken at one instant
(no rolling sweep): one ray per beam elevation and azimuth step, returning the hits within range
as ``(N, 4)`` float32 x, y, z, intensity in the LiDAR frame, beam-major.

Clocks: the LiDAR's clock is the reference (camera 1 shares it); camera ``k`` stamps its images
with its own clock, which reads ``LiDAR time - offset_k``, so ``stamp + offset_k`` is the LiDAR
time (``sync.json``'s convention). The robot stands still for ``still_s`` seconds, then follows a
road route with pure pursuit (:func:`navlab.envs.pointnav.robot.drive`). Odometry at 50 Hz reports
the LiDAR's pose ``T_world_lidar`` (child frame ``velodyne``, as LiDAR odometry does); between
control steps the trajectory is linear in x, y and yaw, which SLERP on the odometry reproduces.
"""

from __future__ import annotations

import json
import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from navlab.envs.pointnav.robot import DiffDrive, drive, random_goal_route, start_pose, waypoints
from navlab.envs.pointnav.town import MARKING, ROAD, SIDEWALK, VERGE, Town, make_town
from navlab.storage.atomic import atomic_open

LABELS: tuple[str, ...] = ("road", "sidewalk", "grass", "building", "pole")
ROAD_LABEL, SIDEWALK_LABEL, GRASS_LABEL, BUILDING_LABEL, POLE_LABEL = range(5)
PROP_MAX_M = 1.5  # props are at most 1 m across, buildings at least 2.5 m (make_town)
CAMERA_HZ, LIDAR_HZ, ODOM_HZ = 15.0, 10.0, 50.0
EPOCH_NS = 1_700_000_000 * 10**9  # LiDAR-clock time of the session's start
BAG_NAMES = {"ros1": "session.bag", "ros2": "session_ros2", "mcap": "session_mcap"}
TRUTH_NAME = "truth.npz"

_GROUND_LABELS = np.zeros(4, dtype=np.int32)
_GROUND_LABELS[[ROAD, MARKING, SIDEWALK, VERGE]] = [
    ROAD_LABEL,
    ROAD_LABEL,
    SIDEWALK_LABEL,
    GRASS_LABEL,
]
# LiDAR reflectivity per label, scaled to Velodyne-like 0-255 intensities
_REFLECTIVITY = np.array([0.12, 0.35, 0.25, 0.55, 0.8], dtype=np.float32) * 255


def box_labels(town: Town) -> np.ndarray:
    """(M,) int32 label of each of the town's boxes: building or pole, by footprint size."""
    side = np.maximum(town.boxes[:, 2] - town.boxes[:, 0], town.boxes[:, 3] - town.boxes[:, 1])
    return np.where(side > PROP_MAX_M, BUILDING_LABEL, POLE_LABEL).astype(np.int32)


# --- ray casting ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Hits:
    """What a grid of rays ``origin + t * (dx_j, dy_j, slope_i)`` meets first.

    Attributes:
        t: (H, W) ray parameter of the hit, inf where nothing lies within range.
        surface: (H, W) int64: the box index (>= 0), ``-2 - c`` for ground of class c, -1 none.
        face: (H, W) int8: 0 a box's x-facing side, 1 its y-facing side, 2 a top or the ground.
        points: (H, W, 3) world points of the hits (undefined where t is inf).
    """

    t: np.ndarray
    surface: np.ndarray
    face: np.ndarray
    points: np.ndarray


def _cast(
    town: Town,
    origin: np.ndarray,
    dirs_xy: np.ndarray,
    slopes: np.ndarray,
    max_range_m: float,
    max_boxes: int = 32,
) -> _Hits:
    """Casts the rays of a level sensor: columns share a horizontal direction, rows a slope.

    A level camera's pixel rays and a spinning LiDAR's beams both have this shape, so the
    footprints are slab-tested per column (W x M) and only the heights per ray (H x W x K,
    the K nearest footprints of each column). Boxes are disjoint, so the nearest entry is the
    first hit.

    Args:
        town: the scene.
        origin: (3,) world position of the sensor, above the ground and outside every box.
        dirs_xy: (W, 2) horizontal direction per column (any length).
        slopes: (H,) z rise per unit ray parameter, per row.
        max_range_m: hits farther along the ray than this are dropped.
        max_boxes: footprints considered per column, nearest first.

    Returns:
        The hits.
    """
    ox, oy, h = (float(v) for v in origin)
    dx, dy = dirs_xy[:, 0], dirs_xy[:, 1]
    u = slopes[:, None]  # (H, 1)
    b = town.boxes
    rx0, ry0, rx1, ry1 = b[:, 0] - ox, b[:, 1] - oy, b[:, 2] - ox, b[:, 3] - oy
    # np.clip(0, lo, hi): the footprint's nearest coordinate to the sensor, per axis
    near = np.hypot(np.clip(0.0, rx0, rx1), np.clip(0.0, ry0, ry1))
    if ((near == 0) & (b[:, 4] >= h)).any():
        raise ValueError(f"synthetic: the sensor at {tuple(origin)} is inside a box")
    keep = np.flatnonzero(near < max_range_m)
    t_box = np.full(u.shape[:1] + dx.shape, np.inf)
    box = np.full(t_box.shape, -1, dtype=np.int64)
    top_face = np.zeros(t_box.shape, dtype=bool)
    x_face = np.zeros(t_box.shape, dtype=bool)
    if len(keep):
        inv_x = 1.0 / np.where(np.abs(dx) < 1e-12, 1e-12, dx)[:, None]
        inv_y = 1.0 / np.where(np.abs(dy) < 1e-12, 1e-12, dy)[:, None]
        tx0, tx1 = rx0[keep] * inv_x, rx1[keep] * inv_x  # (W, M)
        ty0, ty1 = ry0[keep] * inv_y, ry1[keep] * inv_y
        txn, tyn = np.minimum(tx0, tx1), np.minimum(ty0, ty1)
        t_in = np.maximum(txn, tyn)
        t_out = np.minimum(np.maximum(tx0, tx1), np.maximum(ty0, ty1))
        t_in = np.where((t_out > t_in) & (t_out > 0), t_in, np.inf)
        k = min(max_boxes, max(int(np.isfinite(t_in).sum(axis=1).max()), 1))
        sel = np.argsort(t_in, axis=1)[:, :k]  # (W, K)
        t_in = np.take_along_axis(t_in, sel, axis=1)[None]  # (1, W, K)
        t_out = np.take_along_axis(t_out, sel, axis=1)[None]
        xf = np.take_along_axis(txn > tyn, sel, axis=1)[None]
        idx = keep[sel]
        top = b[idx, 4][None]
        # the vertical slab 0 <= h + u t <= top; a near-zero slope sends both ends far away,
        # on opposite sides exactly when the sensor is between 0 and top
        safe_u = np.where(np.abs(u) < 1e-12, 1e-12, u)[..., None]  # (H, 1, 1)
        za, zb = -h / safe_u, (top - h) / safe_u
        zlo = np.minimum(za, zb)
        enter = np.maximum(t_in, zlo)
        leave = np.minimum(t_out, np.maximum(za, zb))
        t_all = np.where((enter < leave) & (enter > 0), enter, np.inf)  # (H, W, K)
        kk = t_all.argmin(axis=2)[..., None]
        t_box = np.take_along_axis(t_all, kk, axis=2)[..., 0]
        hit = np.isfinite(t_box)
        box = np.where(
            hit, np.take_along_axis(np.broadcast_to(idx, t_all.shape), kk, 2)[..., 0], -1
        )
        top_face = np.take_along_axis(np.broadcast_to(zlo > t_in, t_all.shape), kk, 2)[..., 0]
        x_face = np.take_along_axis(np.broadcast_to(xf, t_all.shape), kk, 2)[..., 0]
    with np.errstate(divide="ignore"):
        t_ground = np.broadcast_to(np.where(u < 0, -h / u, np.inf), t_box.shape)
    on_ground = t_ground < t_box
    t = np.where(on_ground, t_ground, t_box)
    length = np.sqrt((dx**2 + dy**2)[None, :] + u**2)  # (H, W) distance per unit t
    t = np.where(t * length <= max_range_m, t, np.inf)
    finite = np.isfinite(t)
    tt = np.where(finite, t, 0.0)
    points = np.stack(
        [ox + tt * dx[None, :], oy + tt * dy[None, :], np.broadcast_to(h + tt * u, tt.shape)], -1
    )
    ground_cls = town.ground_class(points[..., :2]).astype(np.int64)
    surface = np.where(on_ground, -2 - ground_cls, box)
    surface = np.where(finite, surface, -1)
    face = np.where(on_ground | top_face, 2, np.where(x_face, 0, 1)).astype(np.int8)
    return _Hits(t, surface, face, points)


def _surface_labels(town: Town, surface: np.ndarray) -> np.ndarray:
    """Labels (index into :data:`LABELS`, -1 nothing) of :class:`_Hits` surfaces."""
    labels = np.full(surface.shape, -1, dtype=np.int32)
    is_box = surface >= 0
    labels[is_box] = box_labels(town)[surface[is_box]]
    ground = surface <= -2
    labels[ground] = _GROUND_LABELS[-2 - surface[ground]]
    return labels


def _hash01(*keys: np.ndarray) -> np.ndarray:
    """Deterministic values in [0, 1) from integer keys."""
    acc = np.zeros(np.shape(keys[0]), dtype=np.uint64)
    for key, prime in zip(keys, (73856093, 19349663, 83492791), strict=False):
        acc ^= key.astype(np.int64).astype(np.uint64) * np.uint64(prime)
    acc ^= acc >> np.uint64(13)
    acc *= np.uint64(0x5BD1E995)
    acc ^= acc >> np.uint64(15)
    return (acc & np.uint64(0xFFFF)).astype(np.float32) / np.float32(65536)


def render_camera(
    town: Town,
    K: np.ndarray,
    width: int,
    height: int,
    T_world_cam: np.ndarray,
    *,
    max_range_m: float = 100.0,
) -> tuple[np.ndarray, np.ndarray]:
    """RGB image and label mask of a level pinhole camera (module docstring: conventions).

    Surfaces are lit by the town's sun (Lambert plus ambient), fogged by distance, and carry a
    seeded cell texture (0.5 m on the ground, 1 m on facades) so that corner detectors find
    features on every surface.

    Args:
        town: the scene.
        K: (3, 3) intrinsics, no skew.
        width: image width in pixels.
        height: image height in pixels.
        T_world_cam: (4, 4) camera pose (OpenCV frame), level: its y axis points down.
        max_range_m: far plane in metres.

    Returns:
        (height, width, 3) uint8 RGB and (height, width) int32 labels (-1 sky).
    """
    R, origin = T_world_cam[:3, :3], T_world_cam[:3, 3]
    if not np.allclose(R[:, 1], [0.0, 0.0, -1.0], atol=1e-9):
        raise ValueError("render_camera: T_world_cam must be level (camera y axis pointing down)")
    a = (np.arange(width) - K[0, 2]) / K[0, 0]
    v = (np.arange(height) - K[1, 2]) / K[1, 1]
    dirs_xy = R[:2, 2][None, :] + a[:, None] * R[:2, 0][None, :]  # (W, 2), depth 1 per unit t
    hits = _cast(town, origin, dirs_xy, -v, max_range_m)
    labels = _surface_labels(town, hits.surface)
    w = town.weather
    is_box = hits.surface >= 0
    base = np.where(
        is_box[..., None],
        town.box_rgb[np.maximum(hits.surface, 0)],
        w.ground_rgb[np.clip(-2 - hits.surface, 0, 3)],
    )
    sx = -np.sign(dirs_xy[:, 0])[None, :]  # the face met first faces against the ray
    sy = -np.sign(dirs_xy[:, 1])[None, :]
    sun = w.sun_dir
    facing = np.where(hits.face == 0, sx * sun[0], np.where(hits.face == 1, sy * sun[1], sun[2]))
    shade = w.ambient + (1 - w.ambient) * np.maximum(facing, 0.0)
    p = hits.points
    cell = np.where(hits.face[..., None] == 2, 0.5, 1.0)
    # the two in-plane coordinates of the face hit, in texture cells
    first = np.where(hits.face == 0, p[..., 1], p[..., 0]) / cell[..., 0]
    second = np.where(hits.face == 2, p[..., 1], p[..., 2]) / cell[..., 0]
    tex = 0.85 + 0.3 * _hash01(np.floor(first), np.floor(second), hits.surface)
    surface = base * (shade * tex * w.brightness)[..., None]
    dist = np.where(np.isfinite(hits.t), hits.t, 0.0) * np.sqrt(
        1 + a[None, :] ** 2 + v[:, None] ** 2
    )
    keep = np.exp(-w.fog_density * dist)[..., None]
    fog = w.fog_rgb * w.brightness
    sky_mix = np.clip(-v, 0.0, 1.0)[:, None, None]
    sky = np.broadcast_to(fog + (w.sky_rgb * w.brightness - fog) * sky_mix, surface.shape)
    out = np.where((labels >= 0)[..., None], surface * keep + fog * (1 - keep), sky)
    return (np.clip(out, 0.0, 1.0) * 255 + 0.5).astype(np.uint8), labels


@dataclass(frozen=True)
class LidarSpec:
    """A spinning LiDAR's beam pattern.

    Attributes:
        beams: number of beams, evenly spread over ``[min_elevation_deg, max_elevation_deg]``.
        min_elevation_deg: lowest beam.
        max_elevation_deg: highest beam.
        azimuth_step_deg: horizontal step between rays of a beam.
        max_range_m: returns beyond this are dropped.
    """

    beams: int = 16
    min_elevation_deg: float = -15.0
    max_elevation_deg: float = 15.0
    azimuth_step_deg: float = 1.0
    max_range_m: float = 50.0

    def __post_init__(self) -> None:
        if self.beams < 1 or not 0 < self.azimuth_step_deg <= 90 or not self.max_range_m > 0:
            raise ValueError(
                f"LidarSpec: need beams >= 1, azimuth_step_deg in (0, 90], max_range_m > 0, got "
                f"{self.beams}, {self.azimuth_step_deg}, {self.max_range_m}"
            )
        if not -89 < self.min_elevation_deg <= self.max_elevation_deg < 89:
            raise ValueError(
                f"LidarSpec: elevations must satisfy -89 < min <= max < 89, got "
                f"{self.min_elevation_deg}, {self.max_elevation_deg}"
            )


def lidar_scan(
    town: Town, T_world_lidar: np.ndarray, spec: LidarSpec = LidarSpec()
) -> tuple[np.ndarray, np.ndarray]:
    """One instantaneous LiDAR scan of the scene.

    Intensity is the surface label's reflectivity times the cosine of the incidence angle.

    Args:
        town: the scene.
        T_world_lidar: (4, 4) LiDAR pose, level (z up).
        spec: the beam pattern.

    Returns:
        (N, 4) float32 x, y, z, intensity in the LiDAR frame (beam-major, azimuth
        counter-clockwise from forward), and (N,) int32 labels of the surfaces hit.
    """
    R, origin = T_world_lidar[:3, :3], T_world_lidar[:3, 3]
    if not np.allclose(R[:, 2], [0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError("lidar_scan: T_world_lidar must be level (z up)")
    elev = np.radians(np.linspace(spec.min_elevation_deg, spec.max_elevation_deg, spec.beams))
    az = np.radians(np.arange(0.0, 360.0, spec.azimuth_step_deg))
    local = np.stack([np.cos(az), np.sin(az)], axis=1)  # (W, 2), unit
    hits = _cast(town, origin, local @ R[:2, :2].T, np.tan(elev), spec.max_range_m)
    ok = np.isfinite(hits.t)
    labels = _surface_labels(town, hits.surface)[ok]
    t = hits.t[ok]
    rows, cols = np.nonzero(ok)
    xyz = np.stack([t * local[cols, 0], t * local[cols, 1], t * np.tan(elev)[rows]], axis=1)
    dirs = xyz / np.linalg.norm(xyz, axis=1, keepdims=True)
    face = hits.face[ok]
    world_dirs = dirs @ R.T
    cos_inc = np.abs(
        np.where(
            face == 0, world_dirs[:, 0], np.where(face == 1, world_dirs[:, 1], world_dirs[:, 2])
        )
    )
    intensity = _REFLECTIVITY[labels] * cos_inc
    return np.column_stack([xyz, intensity]).astype(np.float32), labels


# --- robot, rig and clocks ------------------------------------------------------------------------


def camera_rig(
    cameras: int,
    width: int,
    height: int,
    *,
    fov_deg: float = 90.0,
    ring_radius_m: float = 0.1,
    camera_height_m: float = 1.0,
    lidar_height_m: float = 1.2,
) -> tuple[np.ndarray, dict[int, np.ndarray], np.ndarray]:
    """The sensor rig: shared intrinsics, per-camera extrinsics and the LiDAR's mount.

    Args:
        cameras: number of cameras, evenly spread in yaw (5: 0, 72, 144, -144, -72 degrees).
        width: image width in pixels.
        height: image height in pixels.
        fov_deg: horizontal field of view; pixels are square.
        ring_radius_m: camera centres' distance from the LiDAR's vertical axis.
        camera_height_m: camera height above the ground.
        lidar_height_m: LiDAR height above the ground.

    Returns:
        K (3, 3), ``{camera id: T_lidar_cam (4, 4)}`` (ids from 1) and T_base_lidar (4, 4).
    """
    if cameras < 1 or width < 2 or height < 2 or not 10 <= fov_deg <= 170:
        raise ValueError(
            f"camera_rig: need cameras >= 1, width and height >= 2, fov_deg in [10, 170], got "
            f"{cameras}, {width}, {height}, {fov_deg}"
        )
    f = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    K = np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])
    extrinsics = {}
    for k in range(1, cameras + 1):
        psi = 2 * math.pi * (k - 1) / cameras
        c, s = math.cos(psi), math.sin(psi)
        T = np.eye(4)
        # columns: the camera's x (right), y (down), z (forward) axes in the LiDAR frame
        T[:3, :3] = np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])
        T[:3, 3] = [ring_radius_m * c, ring_radius_m * s, camera_height_m - lidar_height_m]
        extrinsics[k] = T
    T_base_lidar = np.eye(4)
    T_base_lidar[2, 3] = lidar_height_m
    return K, extrinsics, T_base_lidar


def base_pose(x: float, y: float, yaw: float) -> np.ndarray:
    """(4, 4) T_world_base of a robot on the ground at ``(x, y, yaw)``."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = x, y
    return T


def _trajectory(
    town: Town, rng: np.random.Generator, seconds: float, still_s: float, speed: float
) -> np.ndarray:
    """(T, 3) robot poses at the 50 Hz control steps from time 0: still, then along a route."""
    robot = DiffDrive()
    steps = round(seconds * ODOM_HZ) + 1
    still = min(round(still_s * ODOM_HZ) + 1, steps)
    route = random_goal_route(town, rng, min_tiles=min(3, town.size[0] * town.size[1]))
    points = waypoints(town, route, spacing_m=1.0)
    pose = start_pose(points)
    poses = [pose] * still
    for step in drive(town, robot, pose, points, steps=steps - still, speed=speed):
        if step.collided:
            break
        poses.append(step.next_pose)
    poses += [poses[-1]] * (steps - len(poses))  # at the goal the robot waits
    return np.array(poses)


def _interp_poses(t_s: np.ndarray, traj: np.ndarray, query_s: np.ndarray) -> np.ndarray:
    """(Q, 3) poses at query times, linear in x, y and unwrapped yaw between control steps."""
    yaw = np.unwrap(traj[:, 2])
    return np.stack(
        [np.interp(query_s, t_s, traj[:, i]) for i in (0, 1)] + [np.interp(query_s, t_s, yaw)],
        axis=1,
    )


def default_topics(cameras: int, image_format: str = "raw") -> dict[str, Any]:
    """The synthetic bags' topics, keyed like :func:`navlab.campus.ingest.ingest`'s arguments."""
    suffix = "/compressed" if image_format == "compressed" else ""
    ids = range(1, cameras + 1)
    return {
        "cameras": {k: f"/cam{k}/color/image_raw{suffix}" for k in ids},
        "camera_info": {k: f"/cam{k}/color/camera_info" for k in ids},
        "lidar": "/velodyne_points",
        "odometry": "/odom",
    }


# --- ground truth ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticTruth:
    """What a synthetic session's bags record, exactly.

    Attributes:
        seed: the session seed (town, route, clock phases and offsets).
        town_size: (nx, ny) tiles of the town (:func:`make_town` with this seed and size).
        labels: the label vocabulary (:data:`LABELS`).
        boxes: (M, 5) obstacle boxes ``[xmin, ymin, xmax, ymax, height]``.
        box_labels: (M,) their labels.
        K: (3, 3) intrinsics of every camera; width, height: image size.
        T_lidar_cam: ``{camera id: (4, 4)}`` extrinsics.
        T_base_lidar: (4, 4) the LiDAR's mount on the robot base.
        offsets_s: ``{camera id: offset}`` with ``camera stamp + offset = LiDAR time``.
        still_s: seconds the robot stands still from the session's start.
        start_ns: LiDAR-clock time of the session's start (its first odometry message).
        odom_t_ns: (T,) int64 odometry stamps (LiDAR clock); odom_T: (T, 4, 4) T_world_lidar.
        image_stamps_ns: ``{camera id: (F,) int64}`` header stamps (the camera's clock).
        image_T_world_cam: ``{camera id: (F, 4, 4)}`` true camera poses of those images.
        scan_t_ns: (S,) int64 scan stamps; scan_T: (S, 4, 4) T_world_lidar at each scan.
        scan_labels: S arrays (N_i,) int32, the label of each point of scan i, in message order.
        lidar: the LiDAR's beam pattern.
        image_format: ``raw`` or ``compressed``; encoding: the raw images' encoding.
        topics: :func:`default_topics` of the bags.
        bags: ``{format: path}`` of the bags written.
    """

    seed: int
    town_size: tuple[int, int]
    labels: tuple[str, ...]
    boxes: np.ndarray
    box_labels: np.ndarray
    K: np.ndarray
    width: int
    height: int
    T_lidar_cam: dict[int, np.ndarray]
    T_base_lidar: np.ndarray
    offsets_s: dict[int, float]
    still_s: float
    start_ns: int
    odom_t_ns: np.ndarray
    odom_T: np.ndarray
    image_stamps_ns: dict[int, np.ndarray]
    image_T_world_cam: dict[int, np.ndarray]
    scan_t_ns: np.ndarray
    scan_T: np.ndarray
    scan_labels: list[np.ndarray]
    lidar: LidarSpec
    image_format: str
    encoding: str
    topics: dict[str, Any]
    bags: dict[str, str] = field(default_factory=dict)

    @property
    def motion_start_ns(self) -> int:
        """LiDAR-clock time at which the robot starts to move."""
        return self.start_ns + round(self.still_s * 1e9)

    def town(self) -> Town:
        """The scene (rebuilt from the seed)."""
        return make_town(self.seed, size=self.town_size)

    def render_image(self, camera: int, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) uint8 RGB and (H, W) int32 label mask of one recorded image."""
        T = self.image_T_world_cam[camera][index]
        return render_camera(self.town(), self.K, self.width, self.height, T)

    def save(self, path: str | Path) -> None:
        """Writes the truth to one ``.npz`` (arrays plus a JSON header), atomically."""
        ids = sorted(self.T_lidar_cam)
        meta = {
            "seed": self.seed,
            "town_size": list(self.town_size),
            "labels": list(self.labels),
            "width": self.width,
            "height": self.height,
            "cameras": ids,
            "offsets_s": {str(k): v for k, v in self.offsets_s.items()},
            "still_s": self.still_s,
            "start_ns": self.start_ns,
            "lidar": vars(self.lidar),
            "image_format": self.image_format,
            "encoding": self.encoding,
            "topics": {
                k: {str(i): t for i, t in v.items()} if isinstance(v, dict) else v
                for k, v in self.topics.items()
            },
            "bags": self.bags,
        }
        arrays = {
            "meta": np.array(json.dumps(meta)),
            "boxes": self.boxes,
            "box_labels": self.box_labels,
            "K": self.K,
            "T_base_lidar": self.T_base_lidar,
            "odom_t_ns": self.odom_t_ns,
            "odom_T": self.odom_T,
            "scan_t_ns": self.scan_t_ns,
            "scan_T": self.scan_T,
            "scan_counts": np.array([len(x) for x in self.scan_labels], dtype=np.int64),
            "scan_labels": np.concatenate(self.scan_labels or [np.zeros(0, np.int32)]),
        }
        for k in ids:
            arrays[f"T_lidar_cam_{k}"] = self.T_lidar_cam[k]
            arrays[f"image_stamps_ns_{k}"] = self.image_stamps_ns[k]
            arrays[f"image_T_world_cam_{k}"] = self.image_T_world_cam[k]
        with atomic_open(path, "wb") as f:
            np.savez_compressed(f, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> SyntheticTruth:
        """Reads what :meth:`save` wrote."""
        with np.load(path) as z:
            meta = json.loads(str(z["meta"]))
            ids = meta["cameras"]
            counts = z["scan_counts"]
            topics = {
                k: {int(i): t for i, t in v.items()} if isinstance(v, dict) else v
                for k, v in meta["topics"].items()
            }
            return cls(
                seed=meta["seed"],
                town_size=tuple(meta["town_size"]),
                labels=tuple(meta["labels"]),
                boxes=z["boxes"],
                box_labels=z["box_labels"],
                K=z["K"],
                width=meta["width"],
                height=meta["height"],
                T_lidar_cam={k: z[f"T_lidar_cam_{k}"] for k in ids},
                T_base_lidar=z["T_base_lidar"],
                offsets_s={int(k): v for k, v in meta["offsets_s"].items()},
                still_s=meta["still_s"],
                start_ns=meta["start_ns"],
                odom_t_ns=z["odom_t_ns"],
                odom_T=z["odom_T"],
                image_stamps_ns={k: z[f"image_stamps_ns_{k}"] for k in ids},
                image_T_world_cam={k: z[f"image_T_world_cam_{k}"] for k in ids},
                scan_t_ns=z["scan_t_ns"],
                scan_T=z["scan_T"],
                scan_labels=np.split(z["scan_labels"], np.cumsum(counts)[:-1]),
                lidar=LidarSpec(**meta["lidar"]),
                image_format=meta["image_format"],
                encoding=meta["encoding"],
                topics=topics,
                bags=meta["bags"],
            )


# --- bag writing ----------------------------------------------------------------------------------

_IMAGE, _INFO, _SCAN, _ODOM = range(4)  # event kinds, in write order at equal stamps
_MSGTYPES = {
    "raw": "sensor_msgs/msg/Image",
    "compressed": "sensor_msgs/msg/CompressedImage",
    "info": "sensor_msgs/msg/CameraInfo",
    "scan": "sensor_msgs/msg/PointCloud2",
    "odom": "nav_msgs/msg/Odometry",
}
_ENCODINGS = ("rgb8", "bgr8", "mono8")


def _encode(rgb: np.ndarray, encoding: str) -> np.ndarray:
    """(H, W, 3) RGB as the pixels of a raw image of ``encoding`` (rgb8, bgr8, mono8)."""
    if encoding == "bgr8":
        return rgb[..., ::-1]
    if encoding == "mono8":
        return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return rgb


class _Messages:
    """Builds and serialises messages for ROS1 (``ros1=True``) or ROS2 typestores."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        self.seq: dict[str, int] = {}

    def _t(self, name: str) -> Any:
        return self.ts.types[name]

    def _header(self, topic: str, stamp_ns: int, frame_id: str) -> Any:
        stamp = self._t("builtin_interfaces/msg/Time")(
            sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9
        )
        header = self._t("std_msgs/msg/Header")
        if not self.ros1:
            return header(stamp=stamp, frame_id=frame_id)
        seq = self.seq[topic] = self.seq.get(topic, -1) + 1
        return header(seq=seq, stamp=stamp, frame_id=frame_id)

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.ros1:
            return bytes(self.ts.serialize_ros1(msg, msgtype))
        return bytes(self.ts.serialize_cdr(msg, msgtype))

    def image(self, topic: str, stamp_ns: int, frame: str, data: np.ndarray, enc: str) -> Any:
        height, width = data.shape[:2]
        return self._t(_MSGTYPES["raw"])(
            header=self._header(topic, stamp_ns, frame),
            height=height,
            width=width,
            encoding=enc,
            is_bigendian=0,
            step=data.size // height,
            data=np.ascontiguousarray(data).reshape(-1),
        )

    def compressed(self, topic: str, stamp_ns: int, frame: str, jpeg: bytes) -> Any:
        return self._t(_MSGTYPES["compressed"])(
            header=self._header(topic, stamp_ns, frame),
            format="rgb8; jpeg compressed bgr8",
            data=np.frombuffer(jpeg, dtype=np.uint8),
        )

    def camera_info(
        self, topic: str, stamp_ns: int, frame: str, K: np.ndarray, width: int, height: int
    ) -> Any:
        P = np.zeros((3, 4))
        P[:, :3] = K
        fields = {"d": np.zeros(5), "k": K.reshape(-1), "r": np.eye(3).reshape(-1)}
        fields["p"] = P.reshape(-1)
        if self.ros1:
            fields = {k.upper(): v for k, v in fields.items()}
        roi = self._t("sensor_msgs/msg/RegionOfInterest")(
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        return self._t(_MSGTYPES["info"])(
            header=self._header(topic, stamp_ns, frame),
            height=height,
            width=width,
            distortion_model="plumb_bob",
            binning_x=0,
            binning_y=0,
            roi=roi,
            **fields,
        )

    def cloud(self, topic: str, stamp_ns: int, points: np.ndarray) -> Any:
        field_t = self._t("sensor_msgs/msg/PointField")
        fields = [field_t(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate("xyz")]
        fields.append(field_t(name="intensity", offset=12, datatype=7, count=1))
        return self._t(_MSGTYPES["scan"])(
            header=self._header(topic, stamp_ns, "velodyne"),
            height=1,
            width=len(points),
            fields=fields,
            is_bigendian=False,
            point_step=16,
            row_step=16 * len(points),
            data=np.frombuffer(points.astype("<f4").tobytes(), dtype=np.uint8),
            is_dense=True,
        )

    def odometry(self, topic: str, stamp_ns: int, pose: np.ndarray, twist: np.ndarray) -> Any:
        """Odometry of the LiDAR: pose (x, y, z, yaw), twist (v, omega) in its frame."""
        t = self._t
        vec, point, quat = (t(f"geometry_msgs/msg/{n}") for n in ("Vector3", "Point", "Quaternion"))
        x, y, z, yaw = (float(v) for v in pose)
        orientation = quat(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        return t(_MSGTYPES["odom"])(
            header=self._header(topic, stamp_ns, "odom"),
            child_frame_id="velodyne",
            pose=t("geometry_msgs/msg/PoseWithCovariance")(
                pose=t("geometry_msgs/msg/Pose")(
                    position=point(x=x, y=y, z=z), orientation=orientation
                ),
                covariance=np.zeros(36),
            ),
            twist=t("geometry_msgs/msg/TwistWithCovariance")(
                twist=t("geometry_msgs/msg/Twist")(
                    linear=vec(x=float(twist[0]), y=0.0, z=0.0),
                    angular=vec(x=0.0, y=0.0, z=float(twist[1])),
                ),
                covariance=np.zeros(36),
            ),
        )


class _Bags:
    """The open bag writers of one session, written together so every frame renders once."""

    def __init__(self, out_dir: Path, formats: Sequence[str], topics: dict[str, str]) -> None:
        self.paths = {f: out_dir / BAG_NAMES[f] for f in formats}
        for path in self.paths.values():
            if path.exists():
                raise FileExistsError(f"write_synthetic_session: {path} exists already")
        self.writers: list[tuple[Any, _Messages, dict[str, Any]]] = []
        for fmt, path in self.paths.items():
            if fmt == "ros1":
                writer: Any = Writer1(path)
            else:
                plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
                writer = Writer2(path, version=9, storage_plugin=plugin)
            writer.open()
            msgs = _Messages(ros1=fmt == "ros1")
            conns = {
                topic: writer.add_connection(topic, msgtype, typestore=msgs.ts)
                for topic, msgtype in topics.items()
            }
            self.writers.append((writer, msgs, conns))

    def write(self, topic: str, stamp_ns: int, build: str, *args: Any) -> None:
        for writer, msgs, conns in self.writers:
            msg = getattr(msgs, build)(topic, stamp_ns, *args)
            writer.write(conns[topic], stamp_ns, msgs.serialize(msg, msg.__msgtype__))

    def close(self) -> None:
        for writer, _, _ in self.writers:
            writer.close()

    def abort(self) -> None:
        """Drops the bags, so a failed run leaves no short bag that reads as whole."""
        for writer, _, _ in self.writers:
            writer.abort()
        for path in self.paths.values():
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)


def write_synthetic_session(
    out_dir: str | Path,
    *,
    seed: int = 0,
    cameras: int = 5,
    seconds: float = 6.0,
    still_s: float = 2.0,
    width: int = 160,
    height: int = 120,
    fov_deg: float = 90.0,
    image_format: str = "raw",
    encoding: str = "rgb8",
    formats: Sequence[str] = ("ros1", "ros2"),
    offsets_s: Mapping[int, float] | None = None,
    speed: float = 1.0,
    lidar: LidarSpec = LidarSpec(),
    town_size: tuple[int, int] = (3, 3),
    jpeg_quality: int = 95,
) -> SyntheticTruth:
    """Renders a synthetic session and writes it as bags plus ``truth.npz``.

    Every message's bag time is its header stamp (the camera's own clock for images, as when
    each camera records on its own computer). Cameras fire at 15 Hz from a seeded phase, the
    LiDAR at 10 Hz, odometry at 50 Hz, all from the session start on the LiDAR clock
    (:data:`EPOCH_NS`). ``formats``: ``ros1`` writes ``session.bag``, ``ros2`` a sqlite3
    ``session_ros2/``, ``mcap`` an MCAP ``session_mcap/``.

    Args:
        out_dir: directory for the bags and ``truth.npz`` (created; the bags must not exist).
        seed: seeds the town, route, clock phases and default offsets.
        cameras: number of cameras (ids 1..cameras).
        seconds: session length.
        still_s: seconds the robot stands still before driving off.
        width: image width in pixels.
        height: image height in pixels.
        fov_deg: horizontal field of view.
        image_format: ``raw`` (sensor_msgs/Image) or ``compressed`` (CompressedImage, JPEG).
        encoding: raw images' encoding: rgb8, bgr8 or mono8.
        formats: bag formats to write, from ``ros1``, ``ros2``, ``mcap``.
        offsets_s: ``{camera id: offset}`` (stamp + offset = LiDAR time); camera 1 must be 0.
            By default camera 1 is 0 and the others uniform in [-0.5, 0.5] s, to the ms.
        speed: driving speed in m/s.
        lidar: the LiDAR's beam pattern.
        town_size: (nx, ny) tiles of the town.
        jpeg_quality: compressed images' JPEG quality.

    Returns:
        The ground truth (also saved as ``out_dir/truth.npz``).
    """
    if image_format not in ("raw", "compressed") or encoding not in _ENCODINGS:
        raise ValueError(
            f"write_synthetic_session: image_format must be raw or compressed and encoding one "
            f"of {_ENCODINGS}, got {image_format!r}, {encoding!r}"
        )
    if not formats or set(formats) - set(BAG_NAMES):
        raise ValueError(
            f"write_synthetic_session: formats must be a non-empty subset of {sorted(BAG_NAMES)}, "
            f"got {formats}"
        )
    if not 0 <= still_s < seconds:
        raise ValueError(f"write_synthetic_session: need 0 <= still_s < seconds, got {still_s}")
    rng = np.random.default_rng(seed)
    town = make_town(seed, size=town_size)
    K, extrinsics, T_base_lidar = camera_rig(cameras, width, height, fov_deg=fov_deg)
    if offsets_s is None:
        offsets_s = {k: 0.0 if k == 1 else round(rng.uniform(-0.5, 0.5), 3) for k in extrinsics}
    offsets_s = {int(k): float(v) for k, v in offsets_s.items()}
    if sorted(offsets_s) != sorted(extrinsics) or offsets_s[1] != 0.0:
        raise ValueError(
            f"write_synthetic_session: offsets_s needs cameras 1..{cameras} with camera 1 at 0, "
            f"got {offsets_s}"
        )
    traj = _trajectory(town, rng, seconds, still_s, speed)
    t_ctrl = np.arange(len(traj)) / ODOM_HZ
    # (v, omega) per control step, by central differences
    twist = (
        np.stack(
            [np.hypot(*np.gradient(traj[:, :2], axis=0).T), np.gradient(np.unwrap(traj[:, 2]))], 1
        )
        * ODOM_HZ
    )
    end_ns = round(seconds * 1e9)

    def poses_at(rel_ns: np.ndarray, T_base_sensor: np.ndarray) -> np.ndarray:
        p = _interp_poses(t_ctrl, traj, rel_ns / 1e9)
        return np.array([base_pose(*q) @ T_base_sensor for q in p]).reshape(-1, 4, 4)

    odom_rel = np.arange(0, end_ns + 1, round(1e9 / ODOM_HZ), dtype=np.int64)
    scan_rel = np.arange(0, end_ns + 1, round(1e9 / LIDAR_HZ), dtype=np.int64)
    period = 1e9 / CAMERA_HZ
    cam_rel = {}
    for k in extrinsics:
        phase = int(rng.integers(0, int(period)))
        cam_rel[k] = phase + np.round(np.arange(0, (end_ns - phase) / period + 1e-9) * period)
        cam_rel[k] = cam_rel[k].astype(np.int64)
    offsets_ns = {k: round(v * 1e9) for k, v in offsets_s.items()}
    stamps = {k: EPOCH_NS + r - offsets_ns[k] for k, r in cam_rel.items()}
    cam_T = {k: poses_at(r, T_base_lidar @ extrinsics[k]) for k, r in cam_rel.items()}
    odom_T = poses_at(odom_rel, T_base_lidar)
    odom_twist = np.stack([np.interp(odom_rel / 1e9, t_ctrl, twist[:, j]) for j in (0, 1)], 1)
    scan_T = poses_at(scan_rel, T_base_lidar)

    topics = default_topics(cameras, image_format)
    msgtypes = {topics["lidar"]: _MSGTYPES["scan"], topics["odometry"]: _MSGTYPES["odom"]}
    for k in extrinsics:
        msgtypes[topics["cameras"][k]] = _MSGTYPES[image_format]
        msgtypes[topics["camera_info"][k]] = _MSGTYPES["info"]
    events = [(EPOCH_NS + int(r), _ODOM, 0, i) for i, r in enumerate(odom_rel)]
    events += [(EPOCH_NS + int(r), _SCAN, 0, i) for i, r in enumerate(scan_rel)]
    events += [(int(s), _IMAGE, k, i) for k, st in stamps.items() for i, s in enumerate(st)]
    events.sort()

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bags = _Bags(out_dir, formats, msgtypes)
    scan_labels = []
    try:
        for stamp, kind, k, i in events:
            if kind == _ODOM:
                T = odom_T[i]
                pose = np.append(T[:3, 3], math.atan2(T[1, 0], T[0, 0]))
                bags.write(topics["odometry"], stamp, "odometry", pose, odom_twist[i])
            elif kind == _SCAN:
                points, labels = lidar_scan(town, scan_T[i], lidar)
                scan_labels.append(labels)
                bags.write(topics["lidar"], stamp, "cloud", points)
            else:
                rgb, _ = render_camera(town, K, width, height, cam_T[k][i])
                frame = f"cam{k}_color_optical_frame"
                topic = topics["cameras"][k]
                if image_format == "compressed":
                    _, jpeg = cv2.imencode(
                        ".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]
                    )
                    bags.write(topic, stamp, "compressed", frame, jpeg.tobytes())
                else:
                    bags.write(topic, stamp, "image", frame, _encode(rgb, encoding), encoding)
                bags.write(topics["camera_info"][k], stamp, "camera_info", frame, K, width, height)
    except BaseException:
        bags.abort()
        raise
    bags.close()
    truth = SyntheticTruth(
        seed=seed,
        town_size=tuple(town_size),
        labels=LABELS,
        boxes=town.boxes,
        box_labels=box_labels(town),
        K=K,
        width=width,
        height=height,
        T_lidar_cam=extrinsics,
        T_base_lidar=T_base_lidar,
        offsets_s=offsets_s,
        still_s=float(still_s),
        start_ns=EPOCH_NS,
        odom_t_ns=EPOCH_NS + odom_rel,
        odom_T=odom_T,
        image_stamps_ns=stamps,
        image_T_world_cam=cam_T,
        scan_t_ns=EPOCH_NS + scan_rel,
        scan_T=scan_T,
        scan_labels=scan_labels,
        lidar=lidar,
        image_format=image_format,
        encoding=encoding,
        topics=topics,
        bags={f: str(p) for f, p in bags.paths.items()},
    )
    truth.save(out_dir / TRUTH_NAME)
    return truth
