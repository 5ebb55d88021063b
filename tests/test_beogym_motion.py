"""BeoGym's motion model: terrain following (height, roll, pitch), refused moves onto occupied,
unknown or off-map cells, the hand-over to an adjacent sector's frame, and the camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from navlab.campus.maps import FREE, OCCUPIED, UNKNOWN, GridMaps
from navlab.campus.sectors import relative_transform
from navlab.envs.beogym.motion import (
    TerrainMotion,
    ground_height,
    ground_normal,
    intrinsics,
    rotation,
    tilt,
)
from navlab.envs.pointnav.robot import DiffDrive

A, B, C = 0.2, -0.1, 1.0  # the ground plane z = A x + B y + C
RES = 0.25


def _plane_maps(origin=(-5.0, -5.0), shape=(40, 80)) -> GridMaps:
    h, w = shape
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    x, y = origin[0] + (jj + 0.5) * RES, origin[1] + (ii + 0.5) * RES
    elevation = (A * x + B * y + C).astype(np.float32)
    return GridMaps(np.array(origin), RES, elevation, np.full(shape, FREE, np.uint8))


class _Sectors:
    """The scene interface the motion model uses, over maps and transforms given by hand."""

    def __init__(self, maps: dict[int, GridMaps], T_0_1: np.ndarray | None = None) -> None:
        self._maps = maps
        self._T = (
            {} if T_0_1 is None else {(0, 1): T_0_1, (1, 0): relative_transform(T_0_1, np.eye(4))}
        )

    def maps(self, index: int) -> GridMaps:
        return self._maps[index]

    def neighbours(self, index: int) -> tuple[int, ...]:
        return tuple(b for a, b in self._T if a == index)

    def transform(self, a: int, b: int) -> np.ndarray:
        return self._T[(a, b)]


def _plane(xy: np.ndarray) -> float:
    return A * xy[0] + B * xy[1] + C


def test_ground_height_is_bilinear_and_skips_unknown_cells():
    maps = _plane_maps()
    rng = np.random.default_rng(0)
    for xy in rng.uniform([-4.0, -4.0], [14.0, 4.0], (50, 2)):
        assert ground_height(maps, xy) == pytest.approx(_plane(xy), abs=1e-5)
    elevation = maps.elevation.copy()
    elevation[10, 21] = np.nan  # a corner of the cells around (0.3, -2.4)
    holey = GridMaps(maps.origin_xy, RES, elevation, maps.occupancy)
    xy = np.array([0.3, -2.4])
    z = ground_height(holey, xy)
    corners = maps.elevation[9:11, 20:22].ravel()
    corners = corners[np.isfinite(holey.elevation[9:11, 20:22].ravel())]
    assert math.isfinite(z) and corners.min() <= z <= corners.max()
    assert z != pytest.approx(_plane(xy), abs=1e-4)  # the missing corner changed the blend
    elevation[9:11, 20:22] = np.nan
    assert math.isnan(ground_height(holey, xy))
    assert math.isnan(ground_height(maps, np.array([-30.0, 0.0])))  # off the grid


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_tilt_puts_the_body_up_axis_on_the_normal_and_keeps_the_heading(yaw):
    normal = np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([-0.3, 0.2, 1.0])
    roll, pitch = tilt(normal, yaw)
    R = rotation(roll, pitch, yaw)
    assert np.allclose(R[:, 2], normal, atol=1e-12)
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(yaw)
    assert np.allclose(R.T @ R, np.eye(3))


def test_the_body_follows_a_sloped_elevation_map():
    maps = _plane_maps()
    normal = np.array([-A, -B, 1.0]) / math.hypot(A, B, 1.0)
    assert np.allclose(ground_normal(maps, np.array([2.0, 0.0]), 1.0), normal, atol=1e-5)
    motion = TerrainMotion(DiffDrive(), camera_height_m=1.2)
    pose = motion.place(maps, 0, -3.0, 0.5, 0.3)
    scene = _Sectors({0: maps})
    for _ in range(120):  # 2.4 s of an arc at 1.5 m/s, 0.4 rad/s
        planar = motion.robot.step(pose.planar, 1.5, 0.4)
        pose, hit = motion.step(scene, pose, 1.5, 0.4)
        assert not hit and pose.sector == 0
        assert np.allclose(pose.planar, planar, atol=1e-12)  # DiffDrive's planar motion
        assert pose.xyz[2] == pytest.approx(_plane(pose.xyz), abs=1e-5)
        R = pose.matrix()[:3, :3]
        assert np.allclose(R[:, 2], normal, atol=1e-5)  # up is the ground's normal
        assert abs(R[:, 0] @ normal) < 1e-6  # forward lies on the ground
        # pitch: minus the slope's angle along the heading (nose up while climbing)
        yaw = pose.rpy[2]
        along = A * math.cos(yaw) + B * math.sin(yaw)
        assert pose.rpy[1] == pytest.approx(-math.atan(along), abs=1e-5)


def test_an_occupied_cell_stops_the_footprint_before_it():
    maps = _plane_maps()
    occupancy = maps.occupancy.copy()
    occupancy[:, 40] = OCCUPIED  # cells x in [5.0, 5.25)
    maps = GridMaps(maps.origin_xy, RES, maps.elevation, occupancy)
    motion = TerrainMotion(DiffDrive())
    scene = _Sectors({0: maps})
    pose = motion.place(maps, 0, 2.0, 0.0, 0.0)
    for _ in range(200):
        nxt, hit = motion.step(scene, pose, 2.0, 0.0)
        if hit:
            assert nxt is pose  # the agent stays
            break
        pose = nxt
    assert hit
    radius = motion.robot.radius_m
    assert 5.0 - radius - 2.0 * motion.robot.dt <= pose.xyz[0] <= 5.0 - radius
    assert motion.place(maps, 0, 5.1, 0.0, 0.0) is None  # on the cell
    assert motion.place(maps, 0, 5.0 - radius - 0.01, 0.0, 0.0) is not None


def test_unknown_and_off_map_cells_refuse_the_move():
    maps = _plane_maps()
    occupancy = maps.occupancy.copy()
    occupancy[:, 30] = UNKNOWN  # cells x in [2.5, 2.75)
    maps = GridMaps(maps.origin_xy, RES, maps.elevation, occupancy)
    motion = TerrainMotion(DiffDrive())
    scene = _Sectors({0: maps})
    pose = motion.place(maps, 0, 2.3, 0.0, 0.0)
    assert motion.step(scene, pose, 2.0, 0.0)[1] is False
    far = motion.place(maps, 0, 2.48, 0.0, 0.0)  # the next step ends at 2.52
    new, hit = motion.step(scene, far, 2.0, 0.0)
    assert hit and new is far
    edge = motion.place(maps, 0, 14.98, 0.0, 0.0)  # the grid ends at x = 15
    new, hit = motion.step(scene, edge, 2.0, 0.0)
    assert hit and new is edge


def test_leaving_a_sector_hands_the_pose_to_the_adjacent_one():
    # Sector 1's frame: 9 m east of sector 0's, turned 90 degrees and 0.5 m higher, so sector 0's
    # east edge (x = 15) lies inside sector 1's grid, whose ground is the same world plane.
    T_0_1 = np.eye(4)
    T_0_1[:3, :3] = rotation(0.0, 0.0, math.pi / 2)
    T_0_1[:3, 3] = [9.0, 0.0, 0.5]
    maps0 = _plane_maps()
    h, w = 80, 40
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    origin1 = np.array([-5.0, -10.0])
    x1, y1 = origin1[0] + (jj + 0.5) * RES, origin1[1] + (ii + 0.5) * RES
    x0, y0 = 9.0 - y1, x1  # sector 1 coordinates in sector 0's frame
    elevation1 = (A * x0 + B * y0 + C - 0.5).astype(np.float32)
    maps1 = GridMaps(origin1, RES, elevation1, np.full((h, w), FREE, np.uint8))
    scene = _Sectors({0: maps0, 1: maps1}, T_0_1)
    motion = TerrainMotion(DiffDrive())
    pose = motion.place(maps0, 0, 13.0, 0.5, 0.0)
    track = []
    for _ in range(60):
        pose, hit = motion.step(scene, pose, 2.0, 0.0)
        assert not hit
        T = T_0_1 if pose.sector == 1 else np.eye(4)
        track.append((pose.sector, T[:3, :3] @ pose.xyz + T[:3, 3], pose.rpy[2]))
    sectors = [s for s, _, _ in track]
    first = sectors.index(1)
    assert first > 0 and set(sectors[first:]) == {1}  # switched once, at x = 15 in sector 0
    assert track[first - 1][1][0] < 15.0 <= track[first][1][0]
    xs = np.array([p for _, p, _ in track])
    assert np.allclose(np.diff(xs[:, 0]), 2.0 * motion.robot.dt, atol=1e-9)  # no jump
    assert np.allclose(xs[:, 1], 0.5)
    # On the ground plane; within half a cell of sector 0's edge the bilinear blend loses its
    # off-grid corners, which flattens it there by at most the slope over half a cell.
    err = np.abs(xs[:, 2] - (A * xs[:, 0] + B * 0.5 + C))
    inner = (xs[:, 0] < 15.0 - RES / 2) | (np.array(sectors) == 1)
    assert err[inner].max() < 1e-5 and err.max() <= A * RES / 2 + 1e-6
    assert track[first][2] == pytest.approx(-math.pi / 2)  # east, seen from sector 1


def test_the_camera_looks_along_the_body_from_its_height():
    maps = _plane_maps()
    motion = TerrainMotion(DiffDrive(), camera_height_m=1.5)
    pose = motion.place(maps, 0, 1.0, 0.0, 0.4)
    R, p = pose.matrix()[:3, :3], pose.xyz
    view = motion.viewmat(pose)
    centre = p + 1.5 * R[:, 2]

    def cam(x: np.ndarray) -> np.ndarray:
        return view[:3, :3] @ x + view[:3, 3]

    assert np.allclose(cam(centre), 0.0, atol=1e-12)
    assert np.allclose(cam(centre + 4.0 * R[:, 0]), [0.0, 0.0, 4.0])  # ahead: +z
    assert np.allclose(cam(centre + R[:, 1]), [-1.0, 0.0, 0.0])  # left: -x
    assert np.allclose(cam(centre + R[:, 2]), [0.0, -1.0, 0.0])  # up: -y
    K = intrinsics(84, 84, 90.0)
    assert K[0, 0] == pytest.approx(42.0) and K[0, 2] == 42.0
    K = intrinsics(1280, 720, 90.0)
    assert K[1, 1] == K[0, 0] == pytest.approx(640.0) and K[1, 2] == 360.0
    with pytest.raises(ValueError, match="hfov_deg"):
        intrinsics(84, 84, 180.0)
    with pytest.raises(ValueError, match="camera_height_m"):
        TerrainMotion(camera_height_m=0.0)
