"""The procedural town (layout, classes, occupancy) and its BEV and FPV renderers."""

from __future__ import annotations

import dataclasses
import math
from collections import deque

import numpy as np
import pytest

from navlab.envs.pointnav import (
    Town,
    Weather,
    check_unseen_towns,
    layout_class,
    make_town,
    render_bev,
    render_fpv,
)
from navlab.envs.pointnav.town import (
    DEAD_END,
    INTERSECTION,
    LEFT_TURN,
    MARKING,
    RIGHT_TURN,
    ROAD,
    SIDEWALK,
    STRAIGHT,
    T_JUNCTION,
    VERGE,
)

RED = (1.0, 0.0, 0.0)
# flat light, no fog: a face's pixel is exactly its colour (colours clear of x.5 / 255)
PLAIN = Weather(
    sun_azimuth=0.0,
    sun_elevation=math.radians(45),
    brightness=1.0,
    ambient=1.0,
    fog_density=0.0,
    fog_rgb=np.array([0.8, 0.8, 0.8]),
    sky_rgb=np.array([0.2, 0.4, 1.0]),
    ground_rgb=np.array([[0.31, 0.31, 0.31], [0.91, 0.91, 0.2], [0.6, 0.6, 0.6], [0.2, 0.52, 0.2]]),
)


def street(boxes=(), rgb=()) -> Town:
    """Three 20 m tiles in a row joined by one east-west road along y = 10."""
    return Town(
        openings=np.array([[0b0001, 0b0101, 0b0100]]),
        tile_m=20.0,
        road_width_m=7.0,
        sidewalk_m=2.0,
        boxes=np.array(boxes, dtype=float).reshape(-1, 5),
        box_rgb=np.array(rgb, dtype=float).reshape(-1, 3),
        weather=PLAIN,
    )


def colour(i: int) -> np.ndarray:
    return np.floor(PLAIN.ground_rgb[i] * 255 + 0.5).astype(np.uint8)


def test_obstacle_ahead_appears_ahead_in_both_views():
    town = street([(35.0, 9.0, 37.0, 11.0, 3.0)], [RED])
    pose = (30.0, 10.0, 0.0)  # facing east, the box 5-7 m ahead
    bev = render_bev(town, pose)
    # BEV cell (i, j) is (31.5 - i) * 0.5 m ahead and (j - 31.5) * 0.5 m right
    assert bev[18:22, 30:34].all()
    assert not bev[22:32, 30:34].any()
    assert not bev[17, 30:34].any()
    fpv = render_fpv(town, pose)
    np.testing.assert_array_equal(fpv[40:44, 41:43], np.broadcast_to([255, 0, 0], (4, 2, 3)))
    assert (fpv[40:44, 10] != [255, 0, 0]).any(axis=-1).all()  # 45 degrees left: not the box

    behind = (30.0, 10.0, math.pi)  # facing west: the box is behind
    np.testing.assert_array_equal(render_fpv(town, behind), render_fpv(street(), behind))
    bev = render_bev(town, behind)
    assert bev[42:46, 30:34].all() and not bev[:32, 30:34].any()


def test_obstacle_to_the_left_appears_left():
    town = street([(35.0, 11.0, 36.0, 13.0, 3.0)], [RED])  # ahead, 1-3 m to the left
    pose = (30.0, 10.0, 0.0)
    red = (render_fpv(town, pose) == [255, 0, 0]).all(axis=-1)
    columns = np.flatnonzero(red.any(axis=0))
    assert columns.size and columns.max() < 42
    bev = render_bev(town, pose)
    # 5.25 and 5.75 m ahead, 1.25-2.75 m left; the right side is free up to the town's edge
    assert bev[20:22, 26:30].all() and not bev[20:22, 32:52].any()


def test_fpv_ground_is_hand_computed():
    town = street()
    fpv = render_fpv(town, (30.0, 11.5, 0.0), camera_height_m=1.0)
    # centre column looks along the road; rows 44-83 hit the ground 1-21 m ahead, in the lane
    np.testing.assert_array_equal(fpv[44:, 41], np.broadcast_to(colour(ROAD), (40, 3)))
    # row 50 of column 0 (45 degrees left): up = -8.5 / 42, ground 4.94 m ahead, y = 16.4: verge
    np.testing.assert_array_equal(fpv[50, 0], colour(VERGE))
    np.testing.assert_array_equal(fpv[83, 0], colour(ROAD))  # 1 m ahead, y = 12.5
    # the sky at the top row blends from fog to sky colour by up = 41.5 / 42
    sky = PLAIN.fog_rgb + (PLAIN.sky_rgb - PLAIN.fog_rgb) * (41.5 / 42)
    np.testing.assert_array_equal(fpv[0, 41], np.floor(sky * 255 + 0.5).astype(np.uint8))


def test_nearer_box_occludes_farther_one():
    blue = (0.0, 0.0, 1.0)
    # far tall box first, so the nearest wins by depth and not by order
    town = street([(45.0, 8.0, 47.0, 12.0, 10.0), (35.0, 9.0, 36.0, 11.0, 1.5)], [blue, RED])
    column = render_fpv(town, (30.0, 10.0, 0.0), camera_height_m=1.0)[:, 41]
    up = (42 - np.arange(84) - 0.5) / 42
    red = (column == [255, 0, 0]).all(axis=-1)
    is_blue = (column == [0, 0, 255]).all(axis=-1)
    # red spans up in [-1/5, 0.5/5]; blue shows above it up to 9/15
    np.testing.assert_array_equal(red, (up >= -0.2) & (up <= 0.1))
    np.testing.assert_array_equal(is_blue, (up > 0.1) & (up <= 0.6))


def test_camera_above_a_low_box_sees_its_top():
    town = street([(33.0, 9.0, 35.0, 11.0, 0.5)], [RED])
    fpv = render_fpv(town, (30.0, 10.0, 0.0), camera_height_m=1.0)
    red_rows = np.flatnonzero((fpv[:, 41] == [255, 0, 0]).all(axis=-1))
    # face from the ground (up = -1/3) to the top edge (up = -0.5/3), top back to up = -0.5/5
    up = (42 - red_rows - 0.5) / 42
    assert up.min() >= -1 / 3 and up.max() <= -0.1
    assert red_rows.size == np.sum(
        ((42 - np.arange(84) - 0.5) / 42 >= -1 / 3) & ((42 - np.arange(84) - 0.5) / 42 <= -0.1)
    )


@pytest.mark.parametrize("yaw", [0.0, 0.4, -2.0])
def test_turning_left_rotates_the_bev_clockwise(yaw):
    town = make_town(3)
    pose = (70.3, 50.7, yaw)
    bev = render_bev(town, pose)
    assert not np.array_equal(bev, np.rot90(bev))  # the view is not rotation-symmetric
    turned = render_bev(town, (pose[0], pose[1], yaw + math.pi / 2))
    np.testing.assert_array_equal(turned, np.rot90(bev, k=-1))


def test_bev_equals_exact_occupancy_at_cell_centres():
    town = make_town(1)
    x, y, yaw = 81.3, 77.9, 0.7
    k = np.arange(64) + 0.5
    fwd, right = np.meshgrid((32 - k) * 0.5, (k - 32) * 0.5, indexing="ij")
    pts = np.stack(
        [
            x + fwd * math.cos(yaw) + right * math.sin(yaw),
            y + fwd * math.sin(yaw) - right * math.cos(yaw),
        ],
        axis=-1,
    )
    bev = render_bev(town, (x, y, yaw))
    np.testing.assert_array_equal(bev, town.occupied(pts).astype(np.uint8))
    assert 0 < bev.mean() < 1


def test_outside_the_town_is_occupied():
    bev = render_bev(street(), (1.0, 10.0, math.pi), size=8, metres=8.0)
    assert bev[:3].all()  # 2.5-4 m ahead is x < 0
    assert street().occupied(np.array([[-0.1, 5.0], [59.9, 10.0], [60.0, 10.0]])).tolist() == [
        True,
        False,
        True,
    ]


def test_layout_class_by_hand():
    assert layout_class(0b0101, entry=0) == STRAIGHT
    assert layout_class(0b0001, entry=0) == DEAD_END
    assert layout_class(0b0111, entry=1) == T_JUNCTION
    assert layout_class(0b1111, entry=3) == INTERSECTION
    # E+N corner entered from the east: heading west, turning north is a right turn
    assert layout_class(0b0011, entry=0) == RIGHT_TURN
    assert layout_class(0b0011, entry=1) == LEFT_TURN  # heading south, turning east
    with pytest.raises(ValueError, match="no open side"):
        layout_class(0, entry=0)


def test_road_class_at_follows_entry_side_and_heading():
    # a 2 x 2 loop; BFS from (0, 0) enters it from E (lowest side), (1, 0) from W,
    # (0, 1) from S, then (1, 1) from S
    town = Town(
        openings=np.array([[0b0011, 0b0110], [0b1001, 0b1100]]),
        tile_m=20.0,
        road_width_m=7.0,
        sidewalk_m=2.0,
        boxes=np.zeros((0, 5)),
        box_rgb=np.zeros((0, 3)),
        weather=PLAIN,
    )
    np.testing.assert_array_equal(town.entry_sides, [[0, 2], [3, 3]])
    expected = [[RIGHT_TURN, LEFT_TURN], [RIGHT_TURN, LEFT_TURN]]
    np.testing.assert_array_equal(town.classes, expected)
    assert [town.road_class_at(10.0, 10.0, yaw) for yaw in (math.pi, -math.pi / 2)] == [
        RIGHT_TURN,
        LEFT_TURN,
    ]
    assert town.road_class_at(10.0, 10.0, math.pi / 2) == RIGHT_TURN  # leaving north
    assert town.road_class_at(10.0, 10.0, 0.0) == LEFT_TURN  # leaving east
    assert town.patterns(radius=0) == {bytes([m]) for m in (3, 6, 9, 12)}
    assert len(town.patterns(radius=1)) == 4
    with pytest.raises(ValueError, match="outside the town"):
        town.road_class_at(40.0, 5.0)


def test_road_class_at_matches_every_tile():
    town = make_town(2, size=(6, 5))
    for iy in range(5):
        for ix in range(6):
            x, y = (ix + 0.3) * town.tile_m, (iy + 0.8) * town.tile_m
            expected = layout_class(int(town.openings[iy, ix]), int(town.entry_sides[iy, ix]))
            assert town.road_class_at(x, y) == expected == town.classes[iy, ix]
    assert len(set(town.classes.ravel().tolist())) >= 4  # several of the six classes occur


@pytest.mark.parametrize(("seed", "size"), [(0, (8, 8)), (7, (5, 3)), (11, (1, 4))])
def test_roads_connect_across_every_tile_edge(seed, size):
    town = make_town(seed, size=size)
    o, t = town.openings, town.tile_m
    nx, ny = size
    assert (o > 0).all()
    assert not (o[:, -1] & 1).any() and not (o[-1] & 2).any()  # nothing leaves east / north
    assert not (o[:, 0] & 4).any() and not (o[0] & 8).any()
    for iy in range(ny):
        for ix in range(nx - 1):
            road = bool(o[iy, ix] & 1)
            assert road == bool(o[iy, ix + 1] & 4)
            # the ground itself: both sides of the edge's midpoint are road iff there is one
            side_pts = np.array(
                [
                    [(ix + 1) * t - 0.01, (iy + 0.5) * t + 1],
                    [(ix + 1) * t + 0.01, (iy + 0.5) * t + 1],
                ]
            )
            assert (town.ground_class(side_pts) == ROAD).tolist() == [road, road]
    for iy in range(ny - 1):
        for ix in range(nx):
            road = bool(o[iy, ix] & 2)
            assert road == bool(o[iy + 1, ix] & 8)
            side_pts = np.array(
                [
                    [(ix + 0.5) * t - 1, (iy + 1) * t - 0.01],
                    [(ix + 0.5) * t - 1, (iy + 1) * t + 0.01],
                ]
            )
            assert (town.ground_class(side_pts) == ROAD).tolist() == [road, road]
    # one connected network
    seen, queue = {(0, 0)}, deque([(0, 0)])
    while queue:
        ix, iy = queue.popleft()
        for bit, (dx, dy) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1))):
            if o[iy, ix] >> bit & 1 and (ix + dx, iy + dy) not in seen:
                seen.add((ix + dx, iy + dy))
                queue.append((ix + dx, iy + dy))
    assert len(seen) == nx * ny


def test_obstacles_stand_off_road_and_sidewalk():
    town = make_town(4)
    b = town.boxes
    assert len(b) > 64 and (b[:, 4] > 0).all()
    corners = np.stack(
        [
            b[:, [0, 1]],
            b[:, [2, 1]] - [1e-6, 0],
            b[:, [0, 3]] - [0, 1e-6],
            b[:, [2, 3]] - 1e-6,
            (b[:, :2] + b[:, 2:4]) / 2,
        ]
    )
    assert (town.ground_class(corners) == VERGE).all()
    assert town.occupied(corners).all()
    road = np.argwhere((town.ground == ROAD) | (town.ground == SIDEWALK))[::97]
    assert not town.occupied((road[:, ::-1] + 0.5) * 0.25).any()
    assert (town.ground == MARKING).any()


def test_seeds_are_deterministic_and_distinct():
    a, b, c = make_town(5), make_town(5), make_town(6)
    np.testing.assert_array_equal(a.openings, b.openings)
    np.testing.assert_array_equal(a.boxes, b.boxes)
    assert a.weather.sun_azimuth == b.weather.sun_azimuth
    pose = (90.0, 90.0, 1.0)
    np.testing.assert_array_equal(render_fpv(a, pose), render_fpv(b, pose))
    assert not np.array_equal(a.openings, c.openings)
    assert a.weather.sun_azimuth != c.weather.sun_azimuth
    assert a.patterns(radius=2) != c.patterns(radius=2)


def test_replacing_boxes_rebuilds_the_raster():
    town = street()
    boxed = dataclasses.replace(town, boxes=[(35.0, 9.0, 37.0, 11.0, 3.0)], box_rgb=[RED])
    assert not town.occupancy.any()
    assert boxed.occupancy.sum() == (2 / 0.25) ** 2


def test_bad_arguments_raise_one_line_errors():
    town = street()
    cases = [
        (lambda: render_bev(town, (1.0, 1.0, 0.0), size=0), "render_bev: size"),
        (lambda: render_bev(town, (1.0, 1.0, 0.0), metres=-1.0), "render_bev: metres"),
        (lambda: render_bev(town, (1.0, math.nan, 0.0)), "render_bev: pose"),
        (lambda: render_fpv(town, (1.0, 1.0, 0.0), fov_deg=5.0), "render_fpv: fov_deg"),
        (lambda: render_fpv(town, (1.0, 1.0, 0.0), fov_deg=179.0), "render_fpv: fov_deg"),
        (lambda: render_fpv(town, (1.0, 1.0, 0.0), width=0), "render_fpv: width"),
        (lambda: render_fpv(town, (1.0, 1.0, 0.0), camera_height_m=0.0), "camera_height_m"),
        (lambda: make_town(0, size=(1, 1)), "make_town: size"),
        (lambda: make_town(0, size=(0, 4)), "make_town: size"),
        (lambda: make_town(0, loop_prob=2.0), "make_town: loop_prob"),
        (lambda: dataclasses.replace(town, openings=np.array([[1, 0, 4]])), "does not enter"),
        (lambda: dataclasses.replace(town, tile_m=20.1), "tile_m"),
    ]
    for call, match in cases:
        with pytest.raises(ValueError, match=match) as info:
            call()
        assert "\n" not in str(info.value)


def test_heldout_towns_share_no_tile_neighbourhood_with_training_towns():
    train, heldout = range(8), [100, 101]  # conf/data/fpv_bev.yaml's towns
    check_unseen_towns(train, heldout)
    seen = set().union(*(make_town(s).patterns(1) for s in train))
    for seed in heldout:
        assert not make_town(seed).patterns(1) & seen
    # Tiny towns repeat their neighbourhoods: the check refuses them and counts the windows.
    small = {"size": (2, 2)}
    shared = len(
        make_town(100, **small).patterns(1)
        & set().union(*(make_town(s, **small).patterns(1) for s in range(20)))
    )
    assert shared > 0
    with pytest.raises(ValueError, match=f"seed 100: {shared} shared windows"):
        check_unseen_towns(range(20), [100], town_kwargs=small)
    with pytest.raises(ValueError, match=r"seeds \[2\] are in both"):
        check_unseen_towns([1, 2], [2])
