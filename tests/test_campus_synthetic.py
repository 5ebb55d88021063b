"""Synthetic campus sessions: scene truth, sensor conventions, clocks and the bags written."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from navlab.campus import synthetic
from navlab.campus.synthetic import (
    EPOCH_NS,
    LABELS,
    SyntheticTruth,
    base_pose,
    box_labels,
    camera_rig,
    lidar_scan,
    render_camera,
    write_synthetic_session,
)
from navlab.envs.pointnav import GROUND_CLASSES, make_town
from navlab.envs.pointnav.render import _trace_reference

# the vocabulary each town ground class is labelled with
GROUND_TO_LABEL = {"road": "road", "marking": "road", "sidewalk": "sidewalk", "verge": "grass"}
OFFSETS = {1: 0.0, 2: 0.25, 3: -0.4}


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    out = tmp_path_factory.mktemp("synthetic")
    truth = write_synthetic_session(
        out,
        seed=1,
        cameras=3,
        seconds=3.0,
        still_s=1.0,
        width=64,
        height=48,
        offsets_s=OFFSETS,
        formats=("ros1", "ros2", "mcap"),
    )
    return out, truth


def level_camera(x: float, y: float, yaw: float, z: float) -> np.ndarray:
    """T_world_cam of a level OpenCV camera at (x, y, z) looking along yaw."""
    T = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    T[:3, :3] = np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])
    T[:3, 3] = x, y, z
    return T


def read_bag(path: str) -> dict[str, list]:
    """{topic: [deserialised messages]} of a bag."""
    out: dict[str, list] = {}
    with AnyReader([Path(path)]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def stamp(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_box_labels_split_buildings_from_props():
    town = make_town(0, size=(3, 3))
    labels = box_labels(town)
    side = np.maximum(town.boxes[:, 2] - town.boxes[:, 0], town.boxes[:, 3] - town.boxes[:, 1])
    assert (labels == LABELS.index("building")).any() and (labels == LABELS.index("pole")).any()
    # make_town's props are at most 1 m across and its buildings at least 2.5 m
    assert (side[labels == LABELS.index("pole")] <= 1.0).all()
    assert (side[labels == LABELS.index("building")] >= 2.5).all()


def test_camera_labels_match_the_per_pixel_reference():
    """render_camera's rays are render_fpv_reference's: the same labels, pixel for pixel."""
    town = make_town(0, size=(3, 3))
    x, y, yaw, h = 30.0, 28.5, 0.7, 1.0
    w, hh = 24, 16
    K, _, _ = camera_rig(1, w, hh, fov_deg=90.0)
    _, labels = render_camera(town, K, w, hh, level_camera(x, y, yaw, h))
    _, ref = _trace_reference(town, (x, y, yaw), w, hh, 90.0, h, 100.0)
    expected = np.full(ref.shape, -1)
    ground = ref <= -2
    expected[ground] = [LABELS.index(GROUND_TO_LABEL[GROUND_CLASSES[-2 - c]]) for c in ref[ground]]
    boxes = ref >= 0
    expected[boxes] = box_labels(town)[ref[boxes] // 8]
    assert (labels == expected).mean() >= 0.995
    assert (expected >= 0).any() and (expected == -1).any()


def test_a_known_box_gets_its_label_in_the_image():
    base = make_town(0, size=(3, 3))
    # a wall ahead and a post in front of it, nothing else
    boxes = np.array([[40.0, 20.0, 45.0, 40.0, 5.0], [35.0, 29.5, 35.5, 30.0, 2.0]])
    town = dataclasses.replace(base, boxes=boxes, box_rgb=np.full((2, 3), 0.5))
    assert list(box_labels(town)) == [LABELS.index("building"), LABELS.index("pole")]
    w, h = 64, 48
    K, _, _ = camera_rig(1, w, h)
    T = level_camera(30.0, 27.0, 0.0, 1.0)
    _, labels = render_camera(town, K, w, h, T)

    def pixel(p_world):
        p = np.linalg.inv(T) @ np.append(p_world, 1.0)
        u, v, z = K @ p[:3]
        row, col = round(v / z), round(u / z)
        assert 0 <= row < h and 0 <= col < w
        return row, col

    assert labels[pixel([40.0, 24.0, 3.0])] == LABELS.index("building")
    assert labels[pixel([35.0, 29.75, 1.0])] == LABELS.index("pole")
    assert labels[pixel([40.0, 24.0, 7.0])] == -1  # above the wall: sky
    cls = base.ground_class(np.array([[33.0, 27.0]]))[0]
    assert labels[pixel([33.0, 27.0, 0.0])] == LABELS.index(GROUND_TO_LABEL[GROUND_CLASSES[cls]])


def _slab_enter(o, d, box):
    """First ray parameter (o + t d, t > 0) inside an (xmin, ymin, xmax, ymax, top) box, or inf."""
    lo, hi = np.array([box[0], box[1], 0.0]), np.array([box[2], box[3], box[4]])
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - o) / d, (hi - o) / d
    t_near = np.nanmax(np.minimum(t0, t1))
    t_far = np.nanmin(np.maximum(t0, t1))
    return t_near if t_near < t_far and t_near > 0 else math.inf


def test_lidar_points_lie_on_the_first_surface_of_their_label():
    town = make_town(0, size=(3, 3))
    T = base_pose(30.0, 28.5, 0.4)
    T[2, 3] = 1.2
    points, labels = lidar_scan(town, T)
    assert points.dtype == np.float32 and points.shape == (len(labels), 4)
    assert 1000 < len(points) <= 16 * 360
    world = points[:, :3].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    assert (np.linalg.norm(points[:, :3], axis=1) <= 50.0 + 1e-3).all()
    blabels = box_labels(town)
    rs = np.random.default_rng(0)
    for i in rs.choice(len(points), 300, replace=False):
        p, lab = world[i], labels[i]
        d = p - T[:3, 3]
        first = min((_slab_enter(T[:3, 3], d, b), m) for m, b in enumerate(town.boxes))
        if LABELS[lab] in ("building", "pole"):
            # the point is where the ray enters its box, and that box is the first one hit
            assert first[0] == pytest.approx(1.0, abs=1e-4)
            assert blabels[first[1]] == lab
        else:
            assert p[2] == pytest.approx(0.0, abs=1e-4)
            assert first[0] > 1.0 - 1e-4  # no box in front of the ground point
            cls = GROUND_CLASSES[town.ground_class(p[None, :2])[0]]
            assert LABELS[lab] == GROUND_TO_LABEL[cls]
    # intensity: reflectivity times the incidence cosine, within Velodyne's 0-255
    assert (points[:, 3] >= 0).all() and (points[:, 3] <= 255).all()


def test_scan_points_project_onto_pixels_of_their_label(session):
    """K, T_lidar_cam and both sensors agree: eq. 4.1 puts scan points on same-label pixels."""
    _, truth = session
    town = truth.town()
    agree = total = 0
    for cam in truth.T_lidar_cam:
        i = len(truth.image_stamps_ns[cam]) - 1  # moving by then
        true_ns = truth.image_stamps_ns[cam][i] + round(truth.offsets_s[cam] * 1e9)
        s = int(np.argmin(np.abs(truth.scan_t_ns - true_ns)))
        # render the camera where it was at the scan, so the only differences are viewpoint ones
        T_world_cam = truth.scan_T[s] @ truth.T_lidar_cam[cam]
        _, mask = render_camera(town, truth.K, truth.width, truth.height, T_world_cam)
        points, labels = lidar_scan(town, truth.scan_T[s], truth.lidar)
        cam_pts = (
            np.linalg.inv(truth.T_lidar_cam[cam]) @ np.c_[points[:, :3], np.ones(len(points))].T
        )[:3]
        front = cam_pts[2] > 0.5
        uvw = truth.K @ cam_pts[:, front]
        u, v = np.rint(uvw[0] / uvw[2]).astype(int), np.rint(uvw[1] / uvw[2]).astype(int)
        inside = (u >= 0) & (u < truth.width) & (v >= 0) & (v < truth.height)
        agree += int((mask[v[inside], u[inside]] == labels[front][inside]).sum())
        total += int(inside.sum())
    assert total > 300
    assert agree / total >= 0.95


def test_stamps_carry_the_configured_offsets_and_motion_starts_after_still(session):
    _, truth = session
    period = 1e9 / 15
    assert truth.offsets_s == OFFSETS
    bag = read_bag(truth.bags["ros1"])
    for cam, offset in OFFSETS.items():
        stamps = np.array([stamp(m) for m in bag[f"/cam{cam}/color/image_raw"]])
        np.testing.assert_array_equal(stamps, truth.image_stamps_ns[cam])
        true = stamps + round(offset * 1e9) - EPOCH_NS  # LiDAR time since the start
        assert 0 <= true[0] < period and true[-1] <= 3e9
        np.testing.assert_allclose(np.diff(true), period, atol=1)
        # the camera stands still until the motion starts, then moves
        moved = (
            np.linalg.norm(
                truth.image_T_world_cam[cam][:, :3, 3] - truth.image_T_world_cam[cam][0, :3, 3],
                axis=1,
            )
            > 1e-9
        )
        first = int(np.argmax(moved))
        assert not moved[:first].any() and moved[first:].all()
        assert truth.motion_start_ns < true[first] + EPOCH_NS <= truth.motion_start_ns + period
        # and so do its images: identical while still, different once moving
        images = bag[f"/cam{cam}/color/image_raw"]
        assert images[first - 1].data.tobytes() == images[0].data.tobytes()
        assert images[first].data.tobytes() != images[first - 1].data.tobytes()
    lidar_stamps = np.array([stamp(m) for m in bag["/velodyne_points"]])
    np.testing.assert_array_equal(lidar_stamps, truth.scan_t_ns)
    np.testing.assert_array_equal(lidar_stamps - EPOCH_NS, np.arange(31) * 100_000_000)


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_bags_round_trip_the_truth(session, fmt):
    _, truth = session
    bag = read_bag(truth.bags[fmt])
    assert sorted(bag) == sorted(
        [f"/cam{k}/color/{t}" for k in (1, 2, 3) for t in ("image_raw", "camera_info")]
        + ["/odom", "/velodyne_points"]
    )
    image = bag["/cam2/color/image_raw"][7]
    assert (image.encoding, image.height, image.width, image.step) == ("rgb8", 48, 64, 192)
    rgb, _ = truth.render_image(2, 7)
    np.testing.assert_array_equal(image.data.reshape(48, 64, 3), rgb)
    info = bag["/cam3/color/camera_info"][0]
    K = np.asarray(info.K if fmt == "ros1" else info.k).reshape(3, 3)
    np.testing.assert_array_equal(K, truth.K)
    assert K[0, 0] == pytest.approx(32.0) and K[0, 2] == pytest.approx(31.5)  # 90 deg, 64 px
    cloud = bag["/velodyne_points"][20]
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "intensity"]
    points = np.frombuffer(cloud.data.tobytes(), "<f4").reshape(-1, 4)
    expected, labels = lidar_scan(truth.town(), truth.scan_T[20], truth.lidar)
    np.testing.assert_array_equal(points, expected)
    np.testing.assert_array_equal(labels, truth.scan_labels[20])
    odom = bag["/odom"]
    assert len(odom) == len(truth.odom_t_ns) == 151 and odom[0].child_frame_id == "velodyne"
    for i in (0, 75, 150):
        p, q = odom[i].pose.pose.position, odom[i].pose.pose.orientation
        np.testing.assert_allclose([p.x, p.y, p.z], truth.odom_T[i][:3, 3])
        yaw = math.atan2(truth.odom_T[i][1, 0], truth.odom_T[i][0, 0])
        np.testing.assert_allclose([q.z, q.w], [math.sin(yaw / 2), math.cos(yaw / 2)], atol=1e-12)
    # the robot drove: the last odometry pose is metres from the first, at the LiDAR's height
    assert np.linalg.norm(truth.odom_T[-1][:2, 3] - truth.odom_T[0][:2, 3]) > 1.0
    assert (truth.odom_T[:, 2, 3] == 1.2).all()


def test_compressed_and_mono_images(tmp_path):
    truth = write_synthetic_session(
        tmp_path / "c",
        cameras=1,
        seconds=1.0,
        still_s=0.5,
        width=32,
        height=24,
        image_format="compressed",
        formats=("ros2",),
    )
    msgs = read_bag(truth.bags["ros2"])["/cam1/color/image_raw/compressed"]
    assert len(msgs) == len(truth.image_stamps_ns[1])
    decoded = cv2.imdecode(msgs[3].data, cv2.IMREAD_COLOR)[..., ::-1]
    rgb, _ = truth.render_image(1, 3)
    assert np.abs(decoded.astype(int) - rgb).mean() < 4
    mono = write_synthetic_session(
        tmp_path / "m",
        cameras=1,
        seconds=1.0,
        still_s=0.5,
        width=32,
        height=24,
        encoding="mono8",
        formats=("ros1",),
    )
    image = read_bag(mono.bags["ros1"])["/cam1/color/image_raw"][0]
    assert (image.encoding, image.step) == ("mono8", 32)
    grey = cv2.cvtColor(mono.render_image(1, 0)[0], cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(image.data.reshape(24, 32), grey)


def test_truth_saves_and_loads(session):
    out, truth = session
    loaded = SyntheticTruth.load(out / "truth.npz")
    for f in dataclasses.fields(SyntheticTruth):
        a, b = getattr(truth, f.name), getattr(loaded, f.name)
        if isinstance(a, dict):
            assert sorted(a) == sorted(b)
            for k in a:
                np.testing.assert_array_equal(a[k], b[k])
        elif isinstance(a, list):
            assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
        else:
            np.testing.assert_array_equal(a, b)


def test_bad_arguments(tmp_path, session):
    with pytest.raises(ValueError, match="camera 1 at 0"):
        write_synthetic_session(tmp_path, cameras=2, offsets_s={1: 0.1, 2: 0.0})
    with pytest.raises(ValueError, match="encoding"):
        write_synthetic_session(tmp_path, encoding="yuv422")
    with pytest.raises(ValueError, match="formats"):
        write_synthetic_session(tmp_path, formats=("ros3",))
    out, _ = session
    with pytest.raises(FileExistsError, match="session.bag"):
        write_synthetic_session(out, cameras=1, seconds=1.0, still_s=0.5, formats=("ros1",))
    with pytest.raises(ValueError, match="level"):
        render_camera(make_town(0, size=(3, 3)), np.eye(3), 4, 4, np.eye(4))


def test_a_failed_write_leaves_no_bags(tmp_path, monkeypatch):
    calls = []

    def failing(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("render failed")
        return render_camera(*args, **kwargs)

    monkeypatch.setattr(synthetic, "render_camera", failing)
    with pytest.raises(RuntimeError, match="render failed"):
        write_synthetic_session(
            tmp_path,
            cameras=1,
            seconds=1.0,
            still_s=0.5,
            width=16,
            height=12,
            formats=("ros1", "ros2", "mcap"),
        )
    assert not any(tmp_path.iterdir())
