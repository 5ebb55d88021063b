"""Non-player traffic: lanes, determinism, its views (FPV parity, BEV cells) and its recordings."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from navlab.envs.pointnav import (
    DiffDrive,
    Town,
    camera_due,
    make_town,
    render_bev,
    render_fpv,
    render_fpv_reference,
    replay,
)
from navlab.envs.pointnav.dataset import TRAFFIC_STREAM, drive_traffic, record_fpv_bev
from navlab.envs.pointnav.render import _trace_reference
from navlab.envs.pointnav.robot import disc_overlaps
from navlab.envs.pointnav.town import MARKING, ROAD
from navlab.envs.pointnav.traffic import VEHICLE_SIZE_M, Traffic
from navlab.storage import FrameDataset

LENGTH, WIDTH, HEIGHT = VEHICLE_SIZE_M
TOWN = make_town(2, size=(4, 4))  # 7 m roads: vehicles 1.75 m right of the centre line


def centres(boxes: np.ndarray) -> np.ndarray:
    return (boxes[..., :2] + boxes[..., 2:4]) / 2


def straight_street(tiles: int = 5) -> Town:
    """A dead-end street of 20 m tiles along y = 10, no obstacles."""
    openings = [0b0001] + [0b0101] * (tiles - 2) + [0b0100]
    return Town(
        openings=np.array([openings]),
        tile_m=20.0,
        road_width_m=7.0,
        sidewalk_m=2.0,
        boxes=np.zeros((0, 5)),
        box_rgb=np.zeros((0, 3)),
        weather=TOWN.weather,
    )


def test_vehicles_stay_on_the_road_and_right_of_the_centre_line():
    traffic = Traffic(TOWN, 12, seed=0)
    t = np.arange(0.0, 80.0, 0.1)
    boxes = traffic.boxes_at(t)  # (T, N, 5)
    assert boxes.shape == (len(t), 12, 5)
    np.testing.assert_allclose(boxes[..., 4], HEIGHT)
    extent = np.sort(boxes[..., 2:4] - boxes[..., :2], axis=-1)
    np.testing.assert_allclose(extent, np.broadcast_to([WIDTH, LENGTH], extent.shape))
    # a 5 x 5 grid over every footprint (edges 1 mm inside) is road or centre-line paint
    s = np.linspace(0.001, 0.999, 5)
    gx = boxes[..., 0, None] + (boxes[..., 2] - boxes[..., 0])[..., None] * s
    gy = boxes[..., 1, None] + (boxes[..., 3] - boxes[..., 1])[..., None] * s
    grid = np.stack(np.broadcast_arrays(gx[..., :, None], gy[..., None, :]), axis=-1)
    assert np.isin(TOWN.ground_class(grid), [ROAD, MARKING]).all()
    # on an arm (the box clear of the tile's centre square), heading along it: the whole box
    # lies right of the centre line, 0.85 m from it (the middle of a 3.5 m lane)
    c = centres(boxes)
    step = centres(traffic.boxes_at(t + 0.05)) - c
    tile = np.floor(c / TOWN.tile_m)
    rel = c - (tile + 0.5) * TOWN.tile_m  # from the tile centre
    half_road = TOWN.road_width_m / 2
    checked = 0
    for along in (0, 1):
        across = 1 - along
        on_arm = (np.abs(rel[..., along]) > half_road + LENGTH / 2) & (
            np.abs(step[..., across]) < 1e-9
        )
        heading = np.sign(step[..., along])[on_arm]
        # right of travel: -y for +x, +x for +y
        right = -heading if along == 0 else heading
        lo = boxes[..., across][on_arm] - ((tile + 0.5) * TOWN.tile_m)[..., across][on_arm]
        hi = boxes[..., across + 2][on_arm] - ((tile + 0.5) * TOWN.tile_m)[..., across][on_arm]
        inner = np.where(right > 0, lo, -hi)
        np.testing.assert_allclose(inner, 1.75 - WIDTH / 2)
        checked += on_arm.sum()
    assert checked > 0.3 * boxes[..., 0].size


def test_vehicles_drive_at_the_speed_along_the_lane():
    traffic = Traffic(TOWN, 6, seed=1, speed_mps=5.0)
    t = np.arange(0.0, 40.0, 0.02)
    moved = np.linalg.norm(np.diff(centres(traffic.boxes_at(t)), axis=0), axis=-1)
    # never faster than 5 m/s; exactly 0.1 m a step except across a corner point
    assert (moved <= 0.1 + 1e-9).all()
    assert np.isclose(moved, 0.1).mean() > 0.95


def test_traffic_is_a_function_of_town_seed_and_time():
    t = np.array([0.0, 3.3, 17.0, 120.0])
    a = Traffic(TOWN, 8, seed=(4, 2))
    late_first = Traffic(TOWN, 8, seed=(4, 2))
    late = late_first.boxes_at(120.0)  # asking for a late time first extends the routes first
    np.testing.assert_array_equal(late, a.boxes_at(t)[-1])
    np.testing.assert_array_equal(late_first.boxes_at(t), a.boxes_at(t))
    np.testing.assert_array_equal(late_first.rgb, a.rgb)
    assert not np.array_equal(Traffic(TOWN, 8, seed=(4, 3)).boxes_at(t), a.boxes_at(t))
    # vehicle k draws from its own stream: a larger fleet starts with the smaller one
    np.testing.assert_array_equal(Traffic(TOWN, 12, seed=(4, 2)).boxes_at(t)[:, :8], a.boxes_at(t))
    assert Traffic(TOWN, 0, seed=0).boxes_at(t).shape == (4, 0, 5)


def test_vehicles_start_apart_and_clear_of_the_robot():
    x, y = (1.5 * TOWN.tile_m, 1.5 * TOWN.tile_m)  # a tile centre, on the centre line
    for seed in range(5):
        boxes = Traffic(TOWN, 15, seed, clear_of=(x, y, 0.3)).boxes_at(0.0)
        assert not disc_overlaps(np.array([x, y]), 1.3, boxes)
        lo, hi = boxes[:, None, :2], boxes[None, :, 2:4]
        gap = np.maximum(lo - hi, np.swapaxes(lo - hi, 0, 1)).max(axis=-1)  # (N, N)
        assert (gap[~np.eye(len(boxes), dtype=bool)] >= 1.0 - 1e-9).all()


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Traffic(TOWN, -1, 0), "num_vehicles must be an int >= 0"),
        (lambda: Traffic(TOWN, 2, 0, speed_mps=0.0), "speed_mps must be a finite number > 0"),
        (lambda: Traffic(TOWN, 2, 0, size_m=(4.0, 0.0, 1.0)), r"size_m must be \(length"),
        (
            lambda: Traffic(make_town(0, size=(3, 3), road_width_m=5.0), 1, 0),
            r"needs road_width_m >= 5.3 .* got 5.0",
        ),
        (lambda: Traffic(straight_street(2), 30, 0), "no room for vehicle"),
        (lambda: Traffic(TOWN, 2, 0).boxes_at(-1.0), "t must be finite seconds >= 0"),
        (lambda: Traffic(TOWN, 2, 0).boxes_of(np.zeros(3)), r"shape \(\.\.\., 2\), got"),
    ],
)
def test_bad_traffic_raises(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def behind_a_vehicle(town: Town, traffic: Traffic, dist: float) -> tuple[float, tuple, int]:
    """(t, pose, k): a pose ``dist`` m behind vehicle k, in its lane facing it, at time t."""
    for t in np.arange(0.0, 30.0, 0.5):
        boxes = traffic.boxes_at(t)
        heading = centres(traffic.boxes_at(t + 0.1)) - centres(boxes)
        for k in range(len(traffic)):
            h = heading[k] / np.linalg.norm(heading[k])
            long_axis = int(np.argmax(boxes[k, 2:4] - boxes[k, :2]))
            if not np.isclose(abs(h[long_axis]), 1.0):
                continue  # not driving straight along its axis
            x, y = centres(boxes[k]) - dist * h
            if town.ground_class(np.array([x, y])) == ROAD and not disc_overlaps(
                np.array([x, y]), 0.3, boxes
            ):
                return float(t), (float(x), float(y), math.atan2(h[1], h[0])), k
    raise AssertionError("no vehicle with free road behind it")


def test_a_vehicle_ahead_shows_in_the_fpv_centre_and_the_bev_cells_ahead():
    town = straight_street()
    traffic = Traffic(town, 1, seed=3)
    t, pose, _ = behind_a_vehicle(town, traffic, 10.1)
    boxes = traffic.boxes_at(t)
    assert np.isclose(abs(math.cos(pose[2])), 1.0)  # the street runs east-west
    empty = render_bev(town, pose, size=64, metres=32.0)
    bev = render_bev(town, pose, size=64, metres=32.0, extra_boxes=boxes)
    # 0.5 m cells, forward (31.5 - i) / 2 and right (j - 31.5) / 2: the car's 3.5 m from
    # 8.35 m ahead covers rows 8-14, its 1.8 m width columns 30-33
    rows, cols = np.nonzero(bev != empty)
    assert set(rows) == set(range(8, 15)) and set(cols) == set(range(30, 34))
    assert len(rows) == 7 * 4 and (bev[rows, cols] == 1).all()

    kw = dict(width=32, height=24)
    fpv = render_fpv(town, pose, **kw, extra_boxes=boxes, extra_rgb=traffic.rgb).astype(int)
    changed = np.abs(fpv - render_fpv(town, pose, **kw)).max(axis=(0, 2)) > 0  # per column
    # 0.9 m either side at 8.35 m, focal 16 px: +-1.72 px about the centre, columns 14-17
    np.testing.assert_array_equal(np.flatnonzero(changed), [14, 15, 16, 17])
    _, labels = _trace_reference(town, pose, 32, 24, 90.0, 1.0, 100.0, boxes, traffic.rgb)
    assert labels[12, 16] == 8 * 0 + 0  # vehicle 0's face across x, at the horizon


def parity_views() -> dict[str, tuple[Town, np.ndarray, np.ndarray, tuple, dict]]:
    views = {}
    for seed, dist, kw in ((0, 6.0, {}), (3, 7.0, {}), (5, 8.0, dict(camera_height_m=3.0))):
        town = make_town(seed, size=(4, 4))
        traffic = Traffic(town, 10, seed)
        t, pose, _ = behind_a_vehicle(town, traffic, dist)
        views[f"town{seed}-{dist}m"] = (town, traffic.boxes_at(t), traffic.rgb, pose, kw)
    return views


VIEWS = parity_views()


@pytest.mark.parametrize("name", sorted(VIEWS))
def test_fast_path_matches_reference_with_traffic(name):
    town, boxes, rgb, pose, kw = VIEWS[name]
    kw = {"width": 24, "height": 16, **kw}
    extra = dict(extra_boxes=boxes, extra_rgb=rgb)
    ref = render_fpv_reference(town, pose, **kw, **extra)
    everything = len(town.boxes) + len(boxes)
    fast = render_fpv(town, pose, **kw, **extra, max_boxes_per_column=everything)
    _, labels = _trace_reference(
        town, pose, 24, 16, 90.0, kw.get("camera_height_m", 1.0), 100.0, boxes, rgb
    )
    assert (labels >= 8 * len(town.boxes)).mean() > 0.02  # vehicles are in view
    diff = np.abs(ref.astype(int) - fast).max(axis=-1)
    # as the static parity test: float32 rounding, and rays within float32 error of an edge
    assert (diff > 1).mean() <= 0.01, diff
    assert (diff == 0).mean() >= 0.99, diff


def test_renderers_refuse_bad_extra_boxes():
    pose = (30.0, 28.75, 0.0)
    with pytest.raises(ValueError, match=r"extra_boxes must be \(K, 5\)"):
        render_bev(TOWN, pose, extra_boxes=np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"extra_rgb must be \(2, 3\), got None"):
        render_fpv(TOWN, pose, extra_boxes=np.zeros((2, 5)))
    with pytest.raises(ValueError, match="extra_rgb given without extra_boxes"):
        render_fpv_reference(TOWN, pose, extra_rgb=np.zeros((1, 3)))


def lane_ahead_of_a_vehicle(dist: float) -> tuple[Town, Traffic, np.ndarray, float]:
    """A street, one vehicle and the point ``dist`` m ahead of it in its lane, clear of it at
    t = 0; the vehicle drives straight on to it (a middle tile, short of the dead ends)."""
    town, robot = straight_street(), DiffDrive()
    for seed in range(50):
        c0, c1 = centres(Traffic(town, 1, seed).boxes_at(np.array([0.0, 0.1]))[:, 0])
        h = (c1 - c0) / 0.5
        x, y = c0 + dist * h
        if np.isclose(abs(h[0]), 1.0) and 20.0 < x < 80.0:
            traffic = Traffic(town, 1, seed, clear_of=(x, y, robot.radius_m))
            # the same placement: it was clear of the disc already
            np.testing.assert_array_equal(traffic.boxes_at(0.0)[0, :2], c0 - [LENGTH / 2, 0.9])
            return town, traffic, np.array([x, y]), float(h[0])
    raise AssertionError("no vehicle heading along the street")


def test_vehicles_hold_behind_a_robot_in_their_lane():
    town, traffic, xy, east = lane_ahead_of_a_vehicle(15.0)
    robot = DiffDrive()
    pose = np.array([*xy, 0.0])
    steps = list(replay(town, robot, pose, np.zeros((400, 2))))  # the robot stands still
    kept, boxes = drive_traffic(steps, traffic, robot)
    assert kept == steps and boxes.shape == (400, 1, 5)
    front = np.where(east > 0, boxes[:, 0, 2], -boxes[:, 0, 0])  # along the heading
    gap = east * xy[0] - front
    # the front starts 13.25 m off and closes 0.1 m a step while it stays 2 m + 0.3 m clear
    # of the robot after the step: 109 steps, then it holds 2.35 m away
    np.testing.assert_allclose(gap[:110], 13.25 - 0.1 * np.arange(110), atol=1e-9)
    np.testing.assert_allclose(gap[110:], 2.35, atol=1e-9)
    # driving freely, it would have gone on through the robot
    free = traffic.boxes_at(np.arange(400) * robot.dt)
    assert disc_overlaps(xy, robot.radius_m, free).any()
    # advance's boxes are those of its arc lengths
    s, box = traffic.start, traffic.boxes_of(traffic.start)
    for k in range(1, 400):
        s, box = traffic.advance(s, box, robot.dt, xy, robot.radius_m)
        np.testing.assert_array_equal(box, boxes[k])
        np.testing.assert_array_equal(box, traffic.boxes_of(s))


def test_a_robot_driving_into_a_held_vehicle_collides():
    town, traffic, xy, east = lane_ahead_of_a_vehicle(15.0)
    robot = DiffDrive()
    pose = np.array([*xy, 0.0 if east < 0 else math.pi])  # towards the vehicle, 1 m/s
    steps = list(replay(town, robot, pose, np.tile([1.0, 0.0], (600, 1))))
    kept, boxes = drive_traffic(steps, traffic, robot)
    # scalar gaps: the vehicle moves 0.1 m a step while it keeps 2.3 m from the robot's next
    # position, the robot 0.02 m a step until within 0.3 m of the vehicle's front
    gap, k = 15.0 - LENGTH / 2, 0
    while True:
        gap -= 0.02
        if gap - 0.1 >= 2.3:
            gap -= 0.1
        if gap < 0.3:
            break
        k += 1
    assert len(kept) == k + 1 and kept[-1].collided and not any(s.collided for s in kept[:-1])
    assert kept[:-1] == steps[:k] and len(boxes) == k + 1
    np.testing.assert_array_equal(boxes[-1], boxes[-50])  # it had stopped for the robot
    assert disc_overlaps(kept[-1].next_pose[:2], robot.radius_m, boxes[-1])


SMALL = {"size": (3, 3), "tile_m": 12.0, "road_width_m": 7.0, "sidewalk_m": 2.0}
ARGS = {
    "town_seeds": (3,),
    "seed": 0,
    "expert_fraction": 0.5,
    "fpv_size": 24,
    "bev_size": 16,
    "bev_metres": 12.0,
    "town_kwargs": SMALL,
    "shard_size": 128,
    "progress": False,
}
VEHICLES = 6


@pytest.fixture(scope="module")
def traffic_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("tr") / "d"
    return FrameDataset(record_fpv_bev(root, num_frames=800, traffic_vehicles=VEHICLES, **ARGS))


def test_recording_shows_the_moving_vehicles_at_each_frames_time(traffic_ds):
    ds, town = traffic_ds, make_town(3, **SMALL)
    assert ds.manifest["meta"]["episodes"]["traffic"] == {
        "vehicles": VEHICLES,
        "speed_mps": 5.0,
        "size_m": list(VEHICLE_SIZE_M),
        "yield_gap_m": 2.0,
    }
    due = [i for i in range(5000) if camera_due(i)]  # row k is control step due[k]
    pose, step, episode = ds.column("pose"), ds.column("step"), ds.column("episode")
    bev = ds.column("bev")
    starts, _ = ds.episodes()
    robot = DiffDrive()
    fleets, yielded, free_rows = {}, set(), 0
    shown = []
    for i in range(len(ds)):
        e = int(episode[i])
        p = pose[i].astype(np.float64)
        if e not in fleets:
            x, y = pose[starts[e]][:2].astype(np.float64)
            fleets[e] = Traffic(town, VEHICLES, (0, e, TRAFFIC_STREAM), clear_of=(x, y, 0.3))
        traffic = fleets[e]
        static = render_fpv(town, p, width=24, height=24).transpose(2, 0, 1)
        shown.append(ds.frames([i])[0] != static)
        t = due[int(step[i])] * robot.dt
        boxes = traffic.boxes_at(t)
        # until a vehicle comes near enough to yield to the robot (its box stretched 2 m ahead
        # within 0.3 m), the traffic drives freely; margins for the motion between frames
        ahead = np.sign(centres(traffic.boxes_at(t + 0.01)) - centres(boxes)) * 2.5
        reach = np.concatenate([boxes[:, :2] + np.minimum(ahead, 0), boxes[:, 2:4]], axis=1)
        reach[:, 2:] += np.maximum(ahead, 0)
        if e in yielded or disc_overlaps(p[:2], 0.4, reach):
            yielded.add(e)
            continue
        free_rows += 1
        fpv = render_fpv(town, p, width=24, height=24, extra_boxes=boxes, extra_rgb=traffic.rgb)
        np.testing.assert_array_equal(ds.frames([i])[0], fpv.transpose(2, 0, 1))
        np.testing.assert_array_equal(
            bev[i], render_bev(town, p, size=16, metres=12.0, extra_boxes=boxes)
        )
    assert free_rows >= 150, free_rows
    assert sum(mask.any() for mask in shown) >= 20  # vehicles are in many views
    # and they move: consecutive rows of one episode that both show a vehicle differ there
    moving = [
        shown[i].any() and shown[i + 1].any() and (shown[i] != shown[i + 1]).any()
        for i in range(len(ds) - 1)
        if episode[i + 1] == episode[i]
    ]
    assert sum(moving) >= 10
    # and the BEV marks them: cells the town leaves free are occupied
    extra = [
        (bev[i] > render_bev(town, pose[i].astype(np.float64), size=16, metres=12.0)).any()
        for i in range(len(ds))
    ]
    assert sum(extra) >= 20


def test_resume_refuses_other_traffic(tmp_path):
    root = tmp_path / "m"
    record_fpv_bev(root, num_frames=20, traffic_vehicles=VEHICLES, **ARGS)
    for change in ({"traffic_vehicles": 2}, {"traffic_speed_mps": 3.0}, {"traffic_vehicles": 0}):
        with pytest.raises(ValueError, match="cannot resume.*episodes="):
            record_fpv_bev(root, num_frames=40, **{"traffic_vehicles": VEHICLES, **ARGS, **change})


def test_no_traffic_records_as_before(tmp_path):
    plain = FrameDataset(record_fpv_bev(tmp_path / "a", num_frames=60, **ARGS))
    # a speed without vehicles changes nothing, not even the manifest
    idle = FrameDataset(
        record_fpv_bev(tmp_path / "b", num_frames=60, traffic_speed_mps=9.0, **ARGS)
    )
    assert idle.content_hash == plain.content_hash
    assert json.dumps(idle.manifest["meta"]) == json.dumps(plain.manifest["meta"])
    assert "traffic" not in plain.manifest["meta"]["episodes"]
    busy = FrameDataset(record_fpv_bev(tmp_path / "c", num_frames=60, traffic_vehicles=4, **ARGS))
    assert busy.content_hash != plain.content_hash
    assert busy.column_names == plain.column_names


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"traffic_vehicles": -1}, "traffic_vehicles: expected an int >= 0"),
        ({"traffic_vehicles": 2, "traffic_speed_mps": 0.0}, "traffic_speed_mps: expected > 0"),
        (
            {"traffic_vehicles": 2, "town_kwargs": {**SMALL, "road_width_m": 5.0}},
            "Traffic: a 3.5 x 1.8 m vehicle needs road_width_m",
        ),
    ],
)
def test_bad_traffic_args(tmp_path, change, match):
    with pytest.raises(ValueError, match=match):
        record_fpv_bev(tmp_path / "x", num_frames=10, **{**ARGS, **change})
    assert not (tmp_path / "x").exists()
