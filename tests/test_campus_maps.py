"""Merged sector clouds, occupancy and elevation maps (navlab.campus.maps)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from conftest import yaw_pose as pose

from navlab.campus.maps import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    load_maps,
    merge_scans,
    occupancy_and_elevation,
    save_maps,
    write_sector_maps,
)
from navlab.campus.sectors import make_sectors, sector_dir

RES = 0.2


def ground(
    rng, x_range, y_range, height=lambda x, y: 0 * x, per_m2=600, noise_m=0.01
) -> np.ndarray:
    area = (x_range[1] - x_range[0]) * (y_range[1] - y_range[0])
    n = int(area * per_m2)
    x = rng.uniform(*x_range, n)
    y = rng.uniform(*y_range, n)
    return np.column_stack([x, y, height(x, y) + rng.normal(0, noise_m, n)])


def box_surface(rng, lo, hi, per_m2=400) -> np.ndarray:
    """Points on the four sides and the top of an axis-aligned box standing on z = lo[2]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    faces = []
    for axis in range(3):
        for side in (lo[axis], hi[axis]):
            if axis == 2 and side == lo[2]:
                continue  # the bottom lies on the ground
            other = [a for a in range(3) if a != axis]
            n = int(size[other[0]] * size[other[1]] * per_m2)
            p = np.empty((n, 3))
            p[:, axis] = side
            for a in other:
                p[:, a] = rng.uniform(lo[a], hi[a], n)
            faces.append(p)
    return np.concatenate(faces)


def cells_inside(maps, lo, hi, margin=1):
    """Rows and columns of cells lying wholly inside [lo, hi] in x y, ``margin`` cells in."""
    c0, r0 = np.floor((np.asarray(lo) - maps.origin_xy) / maps.resolution_m + 1e-9).astype(int)
    c1, r1 = np.ceil((np.asarray(hi) - maps.origin_xy) / maps.resolution_m - 1e-9).astype(int)
    return slice(r0 + margin, r1 - margin), slice(c0 + margin, c1 - margin)


@pytest.fixture
def scene():
    rng = np.random.default_rng(0)
    boxes = [((2.0, 2.0, 0.0), (3.0, 3.0, 1.0)), ((6.0, 1.0, 0.0), (8.0, 1.6, 0.5))]
    floor = ground(rng, (0, 10), (0, 5))
    for lo, hi in boxes:  # a LiDAR sees no ground under a box
        under = (floor[:, :2] > lo[:2]).all(axis=1) & (floor[:, :2] < hi[:2]).all(axis=1)
        floor = floor[~under]
    return np.concatenate([floor] + [box_surface(rng, lo, hi) for lo, hi in boxes]), boxes


def test_occupancy_marks_boxes_and_not_ground(scene):
    cloud, boxes = scene
    maps = occupancy_and_elevation(cloud, resolution_m=RES, extent=(0, 0, 10, 6))
    assert maps.shape == (30, 50)
    np.testing.assert_allclose(maps.origin_xy, [0, 0])
    for lo, hi in boxes:
        # Interior cells see only the box's top; the window's ground still finds it.
        rows, cols = cells_inside(maps, lo[:2], hi[:2], margin=0)
        assert (maps.occupancy[rows, cols] == OCCUPIED).all()
        # The ground under an obstacle's top is the neighbourhood's: 0, not the top.
        rows, cols = cells_inside(maps, lo[:2], hi[:2], margin=1)
        np.testing.assert_allclose(maps.elevation[rows, cols], 0.0, atol=0.05)
    occupied = maps.occupancy == OCCUPIED
    # Occupied cells lie on the boxes (their footprints padded by one cell for sampling at edges).
    on_box = np.zeros(maps.shape, bool)
    for lo, hi in boxes:
        rows, cols = cells_inside(maps, lo[:2], hi[:2], margin=-1)
        on_box[rows, cols] = True
    assert not (occupied & ~on_box).any()
    # The ground is free; y in [5, 6) holds no points and is unknown.
    assert (maps.occupancy[:25][~on_box[:25]] == FREE).all()
    assert (maps.occupancy[25:] == UNKNOWN).all()
    assert np.isnan(maps.elevation[25:]).all()


def test_overhang_above_obstacle_band_does_not_block():
    rng = np.random.default_rng(1)
    canopy = ground(rng, (1, 2), (1, 2), height=lambda x, y: 3.0 + 0 * x)
    maps = occupancy_and_elevation(
        np.concatenate([ground(rng, (0, 3), (0, 3)), canopy]), extent=(0, 0, 3, 3)
    )
    assert (maps.occupancy == FREE).all()
    # Without the ground under it, the canopy has no ground band: unknown, not free.
    maps = occupancy_and_elevation(
        np.concatenate([ground(rng, (0, 3), (0, 1)), canopy]), extent=(0, 0, 3, 3)
    )
    rows, cols = cells_inside(maps, (1, 1), (2, 2))
    assert (maps.occupancy[rows, cols] == UNKNOWN).all()


def test_sloped_ground_elevation_follows_the_slope():
    rng = np.random.default_rng(2)
    a, b, c = 0.1, -0.05, 0.3

    def height(x, y):
        return a * x + b * y + c

    cloud = ground(rng, (0, 8), (0, 6), height, noise_m=0.002)
    maps = occupancy_and_elevation(cloud, resolution_m=RES)
    rows, cols = np.nonzero(np.isfinite(maps.elevation))
    assert len(rows) > 0.95 * maps.elevation.size
    cx = maps.origin_xy[0] + (cols + 0.5) * RES
    cy = maps.origin_xy[1] + (rows + 0.5) * RES
    # Within half the height change across a cell of the slope at the cell's centre.
    tol = (abs(a) + abs(b)) * RES / 2 + 0.01
    np.testing.assert_allclose(maps.elevation[rows, cols], height(cx, cy), atol=tol)
    assert (maps.occupancy[rows, cols] == FREE).all()


def test_merging_with_known_poses_puts_a_point_seen_twice_in_one_cell():
    rng = np.random.default_rng(3)
    T1, T2 = pose(0.3, 5.0, -2.0, 0.1), pose(-1.2, 9.0, 3.0, -0.2)
    world = np.column_stack([rng.uniform(0, 10, (50, 2)), rng.uniform(0, 1, 50)])

    def seen_from(T):
        # p_lidar = inv(T) p_world, with the intensity column.
        lidar = (world - T[:3, 3]) @ T[:3, :3]
        return np.column_stack([lidar, np.arange(50.0)]).astype(np.float32)

    merged = merge_scans([(seen_from(T1), T1), (seen_from(T2), T2)], T1)
    assert merged.shape == (100, 4) and merged.dtype == np.float32
    first, second = merged[:50], merged[50:]
    np.testing.assert_allclose(first[:, :3], second[:, :3], atol=1e-4)
    np.testing.assert_array_equal(first[:, 3], np.arange(50))
    np.testing.assert_allclose(first[:, :3], seen_from(T1)[:, :3], atol=1e-4)
    maps = occupancy_and_elevation(merged, extent=(-20, -20, 20, 20), min_points=1)
    r1, c1, _ = maps.cell_of(first[:, :2])
    r2, c2, _ = maps.cell_of(second[:, :2])
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(c1, c2)


def test_min_points_leaves_sparse_cells_unknown():
    pts = np.array([[0.05, 0.05, 0.0], [0.1, 0.1, 0.0], [0.3, 0.05, 0.0]])
    maps = occupancy_and_elevation(pts, resolution_m=0.2, extent=(0, 0, 0.4, 0.2))
    assert maps.shape == (1, 2)
    assert maps.occupancy.tolist() == [[FREE, UNKNOWN]]
    assert np.isnan(maps.elevation[0, 1]) and maps.elevation[0, 0] == 0.0


def test_save_load_round_trip_and_preview(tmp_path, scene):
    cloud, _ = scene
    maps = occupancy_and_elevation(cloud, resolution_m=0.25)
    paths = save_maps(tmp_path / "s", maps, params={"resolution_m": 0.25})
    back = load_maps(tmp_path / "s")
    np.testing.assert_array_equal(back.occupancy, maps.occupancy)
    np.testing.assert_array_equal(back.elevation, maps.elevation)
    np.testing.assert_array_equal(back.origin_xy, maps.origin_xy)
    assert back.resolution_m == 0.25
    png = cv2.imread(str(paths["preview"]))
    h, w = maps.shape
    assert png.shape == (h, 2 * w + 2, 3)
    # North up: the preview's bottom row is grid row 0; an occupied cell is black.
    r, c = np.argwhere(maps.occupancy == OCCUPIED)[0]
    assert (png[h - 1 - r, c] == 0).all()
    meta = json.loads(paths["meta"].read_text())
    assert meta["params"] == {"resolution_m": 0.25} and meta["shape"] == [h, w]


def test_load_rejects_mismatched_arrays(tmp_path, scene):
    maps = occupancy_and_elevation(scene[0])
    paths = save_maps(tmp_path, maps)
    meta = json.loads(paths["meta"].read_text())
    meta["shape"] = [1, 1]
    paths["meta"].write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"maps\.npz: elevation: expected float32 \(1, 1\)"):
        load_maps(tmp_path)
    paths["meta"].write_text(json.dumps({"format": "other"}))
    with pytest.raises(ValueError, match="format"):
        load_maps(paths["meta"])


def test_bad_grid_arguments():
    pts = np.zeros((10, 3))
    with pytest.raises(ValueError, match="ground_band_m"):
        occupancy_and_elevation(pts, ground_band_m=(0.3, -0.3))
    with pytest.raises(ValueError, match="extent"):
        occupancy_and_elevation(pts, extent=(1, 0, 0, 1))
    with pytest.raises(ValueError, match="cells"):
        occupancy_and_elevation(pts, resolution_m=0.001, extent=(0, 0, 100, 100))
    with pytest.raises(ValueError, match="points_xyz"):
        occupancy_and_elevation(np.zeros((0, 3)))


def test_write_sector_maps_reads_the_session_layout(tmp_path, scene):
    cloud, boxes = scene
    stamps = np.array([0, 100_000_000], dtype=np.int64)
    poses = np.stack([pose(0.0, 0.0, 0.0), pose(np.pi / 2, 10.0, 0.0)])
    (tmp_path / "scans").mkdir()
    # Both scans see the same world cloud, each from its own pose.
    for t, T in zip(stamps, poses, strict=True):
        lidar = (cloud - T[:3, 3]) @ T[:3, :3]
        np.save(tmp_path / "scans" / f"{t}.npy", np.column_stack([lidar, np.ones(len(lidar))]))
    (sector,) = make_sectors([0, 50_000_000], stamps, poses, images_per_sector=2)
    files = write_sector_maps(tmp_path, sector, stamps, poses, resolution_m=RES, min_points=4)
    assert files == {"cloud": "sectors/0000/cloud.npy", "maps": "sectors/0000/maps.json"}
    merged = np.load(tmp_path / files["cloud"])
    np.testing.assert_allclose(merged[: len(cloud), :3], merged[len(cloud) :, :3], atol=1e-4)
    maps = load_maps(sector_dir(tmp_path, 0))
    rows, cols = cells_inside(maps, boxes[0][0][:2], boxes[0][1][:2], margin=0)
    assert (maps.occupancy[rows, cols] == OCCUPIED).all()
    np.save(tmp_path / "scans" / "100000000.npy", np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"scans\[1\]: expected \(N, 4\)"):
        write_sector_maps(tmp_path, sector, stamps, poses)
    with pytest.raises(ValueError, match="scan 100000000 has no pose"):
        write_sector_maps(tmp_path, sector, stamps[:1], poses[:1])
