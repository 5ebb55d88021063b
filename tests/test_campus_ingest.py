"""ROS bag ingest: session layout, message conversion, ROS1 = ROS2, and bad input."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag1 import Writer as Writer1

from navlab.campus import ingest as ingest_mod
from navlab.campus.ingest import (
    IngestError,
    cloud_to_array,
    image_to_jpeg,
    ingest,
    pose_matrix,
    raw_image,
)
from navlab.campus.synthetic import _Messages, lidar_scan, write_synthetic_session


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    out = tmp_path_factory.mktemp("bags")
    return write_synthetic_session(
        out,
        seed=2,
        cameras=3,
        seconds=2.5,
        still_s=1.0,
        width=64,
        height=48,
        formats=("ros1", "ros2", "mcap"),
    )


@pytest.fixture(scope="module")
def sessions(bags, tmp_path_factory):
    """{format: session directory} ingested from each bag of the same synthetic session."""
    root = tmp_path_factory.mktemp("sessions")
    return {
        fmt: ingest([bag], root / fmt, **bags.topics, extrinsics=bags.T_lidar_cam, progress=False)
        for fmt, bag in bags.bags.items()
    }


def digests(session: Path) -> dict[str, str]:
    return {
        str(p.relative_to(session)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(session.rglob("*"))
        if p.is_file()
    }


def test_session_layout_matches_the_truth(bags, sessions):
    session = sessions["ros1"]
    manifest = json.loads((session / "manifest.json").read_text())
    assert manifest["format"] == "navlab.campus/1" and manifest["complete"] is True
    assert manifest["bags"] == ["session.bag"]
    assert manifest["cameras"] == {str(k): t for k, t in bags.topics["cameras"].items()}
    assert manifest["pose_frame"] == "velodyne"
    counts = {str(k): len(v) for k, v in bags.image_stamps_ns.items()}
    assert manifest["counts"] == {"images": counts, "scans": 26, "poses": 126}

    names = sorted(p.name for p in (session / "images").iterdir())
    expected = sorted(f"cam{k}-{s}.jpg" for k, st in bags.image_stamps_ns.items() for s in st)
    assert names == expected
    # the JPEG holds the rendered image (RGB in the bag, BGR on disk)
    k, i = 2, 10
    jpg = cv2.imread(str(session / "images" / f"cam{k}-{bags.image_stamps_ns[k][i]}.jpg"))
    rgb, _ = bags.render_image(k, i)
    assert np.abs(jpg[..., ::-1].astype(int) - rgb).mean() < 3

    scans = sorted((session / "scans").iterdir())
    assert [p.name for p in scans] == [f"{t}.npy" for t in bags.scan_t_ns]
    scan = np.load(scans[12])
    assert scan.dtype == np.float32 and scan.shape[1] == 4
    np.testing.assert_array_equal(scan, lidar_scan(bags.town(), bags.scan_T[12], bags.lidar)[0])

    with np.load(session / "poses.npz") as poses:
        np.testing.assert_array_equal(poses["t_ns"], bags.odom_t_ns)
        np.testing.assert_allclose(poses["T"], bags.odom_T, atol=1e-12)

    info = json.loads((session / "camera_info.json").read_text())
    assert sorted(info) == ["1", "2", "3"]
    assert info["3"]["width"] == 64 and info["3"]["height"] == 48
    assert info["3"]["frame_id"] == "cam3_color_optical_frame"
    np.testing.assert_array_equal(info["3"]["K"], bags.K)
    ext = json.loads((session / "extrinsics.json").read_text())
    np.testing.assert_array_equal(ext["2"], bags.T_lidar_cam[2])


def test_ros1_ros2_and_mcap_give_the_same_session(sessions):
    ref = digests(sessions["ros1"])
    manifests = {}
    for fmt, session in sessions.items():
        got = digests(session)
        assert sorted(got) == sorted(ref)
        assert {k: v for k, v in got.items() if k != "manifest.json"} == {
            k: v for k, v in ref.items() if k != "manifest.json"
        }
        m = json.loads((session / "manifest.json").read_text())
        manifests[fmt] = {k: v for k, v in m.items() if k not in ("bags", "source")}
    assert manifests["ros1"] == manifests["ros2"] == manifests["mcap"]


def test_compressed_jpegs_are_kept_byte_for_byte(tmp_path):
    truth = write_synthetic_session(
        tmp_path / "bags",
        cameras=2,
        seconds=1.0,
        still_s=0.5,
        width=32,
        height=24,
        image_format="compressed",
        formats=("ros1",),
    )
    session = ingest([truth.bags["ros1"]], tmp_path / "s", **truth.topics, progress=False)
    with AnyReader([Path(truth.bags["ros1"])]) as reader:
        conns = [c for c in reader.connections if c.topic == "/cam2/color/image_raw/compressed"]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            assert (session / "images" / f"cam2-{stamp}.jpg").read_bytes() == msg.data.tobytes()
    assert json.loads((session / "extrinsics.json").read_text()) == {}


def test_bags_split_by_sensor_give_the_same_session(bags, sessions, tmp_path):
    """The thesis's robot records cameras on other computers: one session from several bags."""
    parts = [tmp_path / "cameras.bag", tmp_path / "lidar.bag"]
    with AnyReader([Path(bags.bags["ros1"])]) as reader:
        writers = [Writer1(p) for p in parts]
        for w in writers:
            w.open()
        conns = {}
        for c in reader.connections:
            w = writers[0] if c.topic.startswith("/cam") else writers[1]
            conns[c.id] = (
                w,
                w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest),
            )
        for c, t, raw in reader.messages():
            w, conn = conns[c.id]
            w.write(conn, t, raw)
        for w in writers:
            w.close()
    session = ingest(
        parts, tmp_path / "s", **bags.topics, extrinsics=bags.T_lidar_cam, progress=False
    )
    got, ref = digests(session), digests(sessions["ros1"])
    assert {k: v for k, v in got.items() if k != "manifest.json"} == {
        k: v for k, v in ref.items() if k != "manifest.json"
    }


def test_cloud_fields_offsets_endianness_and_rows():
    # two rows of two points, 32-byte points padded to 80-byte rows, big-endian:
    # x, y, z float64 at 0, 8, 16; intensity uint16 at 28; one point without a return (NaN)
    pts = [
        (1.0, 2.0, 3.0, 10),
        (np.nan, 0.0, 0.0, 0),
        (-4.0, 5.5, 6.0, 300),
        (7.0, 8.0, 9.0, 65535),
    ]
    row_step, point_step = 80, 32
    data = bytearray(2 * row_step)
    rec = np.dtype(
        {
            "names": ["x", "y", "z", "i"],
            "formats": [">f8", ">f8", ">f8", ">u2"],
            "offsets": [0, 8, 16, 28],
            "itemsize": point_step,
        }
    )
    for i, p in enumerate(pts):
        at = (i // 2) * row_step + (i % 2) * point_step
        data[at : at + point_step] = np.array([p], dtype=rec).tobytes()
    fields = [
        SimpleNamespace(name="x", offset=0, datatype=8, count=1),
        SimpleNamespace(name="y", offset=8, datatype=8, count=1),
        SimpleNamespace(name="z", offset=16, datatype=8, count=1),
        SimpleNamespace(name="ring", offset=24, datatype=4, count=1),
        SimpleNamespace(name="intensity", offset=28, datatype=4, count=1),
    ]
    msg = SimpleNamespace(
        fields=fields,
        height=2,
        width=2,
        point_step=point_step,
        row_step=row_step,
        is_bigendian=True,
        data=np.frombuffer(bytes(data), np.uint8),
    )
    out = cloud_to_array(msg)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [[1, 2, 3, 10], [-4, 5.5, 6, 300], [7, 8, 9, 65535]])
    no_intensity = SimpleNamespace(**{**vars(msg), "fields": fields[:3]})
    np.testing.assert_array_equal(cloud_to_array(no_intensity)[:, 3], 0)
    with pytest.raises(ValueError, match=r"lacks fields \['z'\]"):
        cloud_to_array(SimpleNamespace(**{**vars(msg), "fields": fields[:2]}))
    with pytest.raises(ValueError, match="row_step"):
        cloud_to_array(SimpleNamespace(**{**vars(msg), "data": msg.data[:100]}))


def test_raw_image_encodings_and_row_padding():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)

    def msg(encoding, pixels, step):
        h, w = pixels.shape[:2]
        rows = pixels.reshape(h, -1)
        padded = np.zeros((h, step), np.uint8)
        padded[:, : rows.shape[1]] = rows
        return SimpleNamespace(encoding=encoding, height=h, width=w, step=step, data=padded.ravel())

    bgr = rgb[..., ::-1]
    np.testing.assert_array_equal(raw_image(msg("rgb8", rgb, 12)), bgr)
    np.testing.assert_array_equal(raw_image(msg("bgr8", bgr, 9)), bgr)
    alpha = np.full((2, 3, 1), 255, np.uint8)
    np.testing.assert_array_equal(raw_image(msg("rgba8", np.concatenate([rgb, alpha], 2), 16)), bgr)
    np.testing.assert_array_equal(raw_image(msg("bgra8", np.concatenate([bgr, alpha], 2), 12)), bgr)
    np.testing.assert_array_equal(raw_image(msg("mono8", rgb[..., 0], 4)), rgb[..., 0])
    with pytest.raises(ValueError, match="unknown image encoding 'yuv422'"):
        raw_image(msg("yuv422", rgb[..., :2], 6))
    with pytest.raises(ValueError, match="step"):
        raw_image(SimpleNamespace(encoding="rgb8", height=2, width=3, step=6, data=np.zeros(12)))
    png = SimpleNamespace(format="png", data=np.frombuffer(cv2.imencode(".png", bgr)[1], np.uint8))
    assert cv2.imdecode(np.frombuffer(image_to_jpeg(png), np.uint8), cv2.IMREAD_COLOR).shape == (
        2,
        3,
        3,
    )
    with pytest.raises(ValueError, match="cannot decode the CompressedImage"):
        image_to_jpeg(SimpleNamespace(format="jpeg", data=np.zeros(10, np.uint8)))


def test_pose_matrix_from_a_quaternion():
    # 90 degrees about z, normalised from a scaled quaternion
    s = np.sqrt(0.5)
    pose = SimpleNamespace(
        position=SimpleNamespace(x=1.0, y=2.0, z=3.0),
        orientation=SimpleNamespace(x=0.0, y=0.0, z=2 * s, w=2 * s),
    )
    T = pose_matrix(SimpleNamespace(pose=SimpleNamespace(pose=pose)))  # Odometry-like
    np.testing.assert_allclose(
        T, [[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], atol=1e-12
    )
    np.testing.assert_allclose(pose_matrix(SimpleNamespace(pose=pose)), T)  # PoseStamped-like


def test_missing_topic_lists_the_topics_the_bag_has(bags, tmp_path):
    topics = {**bags.topics, "cameras": {**bags.topics["cameras"], 4: "/cam4/color/image_raw"}}
    with pytest.raises(IngestError) as err:
        ingest([bags.bags["ros1"]], tmp_path / "s", **topics, progress=False)
    text = str(err.value)
    assert "session.bag" in text and "'/cam4/color/image_raw' (cameras[4])" in text
    assert "/velodyne_points" in text and "/cam3/color/camera_info" in text
    assert "\n" not in text
    assert not (tmp_path / "s").exists()
    with pytest.raises(
        IngestError, match=r"topic '/odom' \(lidar\) has type nav_msgs/msg/Odometry"
    ):
        ingest(
            [bags.bags["ros2"]],
            tmp_path / "s",
            **{**bags.topics, "lidar": "/odom", "odometry": "/x"},
        )


def tiny_bag(path: Path, encoding: str | None = None, jpeg: bytes | None = None) -> Path:
    """A ROS1 bag with one camera image (raw of ``encoding``, or a CompressedImage holding
    ``jpeg``), one empty scan and one pose."""
    msgs = _Messages(ros1=True)
    image_type = "sensor_msgs/msg/Image" if jpeg is None else "sensor_msgs/msg/CompressedImage"
    types = {
        "/cam1/image": image_type,
        "/scan": "sensor_msgs/msg/PointCloud2",
        "/odom": "nav_msgs/msg/Odometry",
    }
    writer = Writer1(path)
    writer.open()
    conns = {t: writer.add_connection(t, m, typestore=msgs.ts) for t, m in types.items()}
    image = (
        msgs.image("/cam1/image", 30, "cam", np.zeros((2, 2, 2), np.uint8), encoding)
        if jpeg is None
        else msgs.compressed("/cam1/image", 30, "cam", jpeg)
    )
    built = {
        "/odom": msgs.odometry("/odom", 10, np.zeros(4), np.zeros(2)),
        "/scan": msgs.cloud("/scan", 20, np.zeros((0, 4), np.float32)),
        "/cam1/image": image,
    }
    for t, (topic, msg) in enumerate(built.items()):
        writer.write(conns[topic], t + 1, msgs.serialize(msg, types[topic]))
    writer.close()
    return path


def _ingest_tiny(bag: Path, out: Path) -> str:
    """The IngestError of ingesting a :func:`tiny_bag`; the session must stay incomplete."""
    with pytest.raises(IngestError) as err:
        ingest(
            [bag], out, cameras={1: "/cam1/image"}, lidar="/scan", odometry="/odom", progress=False
        )
    assert json.loads((out / "manifest.json").read_text())["complete"] is False
    return str(err.value)


def test_unknown_encoding_names_bag_and_topic_and_leaves_the_session_incomplete(tmp_path):
    text = _ingest_tiny(tiny_bag(tmp_path / "yuv.bag", "yuv422"), tmp_path / "s")
    assert "yuv.bag" in text and "'/cam1/image'" in text and "yuv422" in text


def test_an_undecodable_compressed_image_names_bag_and_topic(tmp_path):
    # The decode runs on an encoder thread; its error still names the message's bag and topic.
    text = _ingest_tiny(tiny_bag(tmp_path / "bad.bag", jpeg=b"not an image"), tmp_path / "s")
    assert "bad.bag" in text and "'/cam1/image'" in text and "cannot decode" in text


def test_the_session_does_not_depend_on_the_encoder_threads(bags, sessions, tmp_path):
    one = ingest(
        [bags.bags["ros1"]],
        tmp_path / "one",
        **bags.topics,
        extrinsics=bags.T_lidar_cam,
        workers=1,
        progress=False,
    )
    assert digests(one) == digests(sessions["ros1"])


@pytest.mark.parametrize("fmt", ["ros1", "ros2", "mcap"])
def test_truncated_bag_is_a_clear_error(bags, tmp_path, fmt):
    src = Path(bags.bags[fmt])
    if src.is_dir():
        bag = tmp_path / src.name
        shutil.copytree(src, bag)
        storage = next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    else:
        bag = storage = tmp_path / src.name
        shutil.copy(src, bag)
    with open(storage, "r+b") as f:
        f.truncate(storage.stat().st_size // 2)
    with pytest.raises(IngestError, match=re.escape(f"{bag}: cannot open the bag")):
        ingest([bag], tmp_path / "s", **bags.topics, progress=False)


def test_a_failed_ingest_is_never_complete_and_a_rerun_starts_over(
    bags, sessions, tmp_path, monkeypatch
):
    out = tmp_path / "s"
    calls = []

    def failing(msg):
        calls.append(1)
        if len(calls) == 5:
            raise OSError("disk full")
        return cloud_to_array(msg)

    monkeypatch.setattr(ingest_mod, "cloud_to_array", failing)
    kwargs = {**bags.topics, "extrinsics": bags.T_lidar_cam, "progress": False}
    with pytest.raises(
        IngestError, match=r"session\.bag: topic '/velodyne_points': OSError: disk full"
    ):
        ingest([bags.bags["ros1"]], out, **kwargs)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] is False
    assert len(list((out / "scans").iterdir())) == 4 and not (out / "poses.npz").exists()
    (out / "sync.json").write_text("{}")  # a stale later-stage file must go too
    monkeypatch.undo()
    ingest([bags.bags["ros1"]], out, **kwargs)
    assert digests(out) == digests(sessions["ros1"])


def test_a_complete_session_is_kept_or_refused(bags, sessions, tmp_path):
    session = sessions["ros2"]
    before = (session / "manifest.json").stat().st_mtime_ns
    kwargs = {**bags.topics, "extrinsics": bags.T_lidar_cam, "progress": False}
    assert ingest([bags.bags["ros2"]], session, **kwargs) == session
    assert (session / "manifest.json").stat().st_mtime_ns == before
    with pytest.raises(IngestError, match="complete session of other bags"):
        ingest([bags.bags["ros2"]], session, **{**kwargs, "jpeg_quality": 80})
    stranger = tmp_path / "mine"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("keep")
    with pytest.raises(IngestError, match="not empty and not a campus session"):
        ingest([bags.bags["ros2"]], stranger, **kwargs)
    assert (stranger / "notes.txt").read_text() == "keep"


def test_bad_configuration(bags, tmp_path):
    bag = [bags.bags["ros1"]]
    skew = np.eye(4)
    skew[0, 1] = 0.5
    with pytest.raises(IngestError, match=r"extrinsics\[2\]: expected a 4x4 rigid transform"):
        ingest(bag, tmp_path / "s", **bags.topics, extrinsics={2: skew})
    with pytest.raises(IngestError, match="extrinsics: camera 7"):
        ingest(bag, tmp_path / "s", **bags.topics, extrinsics={7: np.eye(4)})
    with pytest.raises(IngestError, match="camera_info: cameras"):
        ingest(bag, tmp_path / "s", **{**bags.topics, "camera_info": {9: "/x"}})
    with pytest.raises(IngestError, match="must differ"):
        ingest(bag, tmp_path / "s", **{**bags.topics, "lidar": "/odom"})
