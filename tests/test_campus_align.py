"""COLMAP images.txt reading and alignment of COLMAP cameras to a session's LiDAR poses."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from navlab.campus.align import ALIGNMENT, align_session, read_colmap_images
from navlab.campus.ingest import ingest
from navlab.campus.synthetic import write_synthetic_session
from navlab.storage.atomic import atomic_write_json

# COLMAP world -> LiDAR world: lidar = S * R @ colmap + T
R_TRUE = Rotation.from_euler("zyx", [40.0, -15.0, 70.0], degrees=True).as_matrix()
T_TRUE = np.array([3.0, -2.0, 0.5])
S_TRUE = 2.5
HEADER = (
    "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ\n"
)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    root = tmp_path_factory.mktemp("align")
    # Three cameras: two cameras facing opposite ways on a ring sit on one line with the
    # straight drive, and collinear centres leave the rotation about that line undetermined.
    truth = write_synthetic_session(
        root / "bags", cameras=3, seconds=3, width=64, height=48, formats=("ros1",)
    )
    session = ingest(
        [truth.bags["ros1"]],
        root / "session",
        extrinsics=truth.T_lidar_cam,
        progress=False,
        **truth.topics,
    )
    # The true offsets, so that the LiDAR-derived poses are the true ones and only the
    # alignment is under test (sync's own accuracy is tested in test_campus_sync.py).
    atomic_write_json(session / "sync.json", {str(k): v for k, v in truth.offsets_s.items()})
    return truth, session


def _colmap_line(image_id: int, name: str, T_colmap_cam: np.ndarray) -> str:
    R_cw = T_colmap_cam[:3, :3].T
    t_cw = -R_cw @ T_colmap_cam[:3, 3]
    x, y, z, w = Rotation.from_matrix(R_cw).as_quat()
    numbers = " ".join(f"{v:.17g}" for v in (w, x, y, z, *t_cw))
    return f"{image_id} {numbers} 1 {name}\n"


def _write_images_txt(path: Path, truth, extra: tuple[str, ...] = ()) -> int:
    """images.txt of every synthetic image, in the COLMAP frame of the known similarity."""
    M_inv = np.eye(4)
    M_inv[:3, :3] = R_TRUE.T / S_TRUE
    M_inv[:3, 3] = -R_TRUE.T @ T_TRUE / S_TRUE
    text, n = HEADER, 0
    names = [
        (f"cam{cam}-{stamp}.jpg", T)
        for cam in truth.image_stamps_ns
        for stamp, T in zip(truth.image_stamps_ns[cam], truth.image_T_world_cam[cam], strict=True)
    ]
    names += [(name, np.eye(4)) for name in extra]
    for n, (name, T_world_cam) in enumerate(names, start=1):
        T = M_inv @ T_world_cam
        T[:3, :3] *= S_TRUE  # rotation stays a rotation; only the centre is scaled
        text += _colmap_line(n, name, T) + "100.5 20.25 -1 7.0 8.0 12\n"
    path.write_text(text)
    return n


def test_reads_the_inverse_of_the_world_to_camera_pose(tmp_path):
    # 90 deg about z and t = (1, 0, 0): centre = -R^T t = (0, 1, 0); the second image has an
    # empty POINTS2D line, which must not swallow the next image.
    c = np.sqrt(0.5)
    path = tmp_path / "images.txt"
    path.write_text(
        f"{HEADER}1 {c} 0 0 {c} 1 0 0 1 a.jpg\n1 2 -1\n2 1 0 0 0 0 0 0 1 dir/b c.jpg\n\n"
        "3 1 0 0 0 0 0 -2 1 c.jpg\n"
    )
    poses = read_colmap_images(path)
    assert list(poses) == ["a.jpg", "dir/b c.jpg", "c.jpg"]
    expected = np.eye(4)
    expected[:3, :3] = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]  # R_cw^T
    expected[:3, 3] = [0, 1, 0]
    np.testing.assert_allclose(poses["a.jpg"], expected, atol=1e-12)
    np.testing.assert_allclose(poses["dir/b c.jpg"], np.eye(4))
    np.testing.assert_allclose(poses["c.jpg"][:3, 3], [0, 0, 2])


def _images_bin(path, images):
    """COLMAP's binary images.bin of (name, q_wxyz, t_cw, points2d) tuples."""
    out = struct.pack("<Q", len(images))
    for k, (name, q, t, points) in enumerate(images, start=1):
        out += struct.pack("<i7di", k, *q, *t, 1) + name.encode() + b"\x00"
        out += struct.pack("<Q", len(points))
        out += b"".join(struct.pack("<ddq", x, y, pid) for x, y, pid in points)
    path.write_bytes(out)
    return path


def test_binary_model_reads_as_the_text_model(tmp_path):
    c = np.sqrt(0.5)
    images = [
        ("a.jpg", (c, 0, 0, c), (1, 0, 0), [(1.5, 2.0, -1), (3.0, 4.0, 7)]),
        ("dir/b c.jpg", (1, 0, 0, 0), (0, 0, 0), []),
        ("c.jpg", (1, 0, 0, 0), (0, 0, -2), [(0.5, 0.5, 2)]),
    ]
    text = tmp_path / "images.txt"
    text.write_text(
        HEADER
        + "".join(
            f"{k} {' '.join(map(str, q))} {' '.join(map(str, t))} 1 {n}\n\n"
            for k, (n, q, t, _) in enumerate(images, start=1)
        )
    )
    binary = _images_bin(tmp_path / "images.bin", images)
    want, got = read_colmap_images(text), read_colmap_images(binary)
    assert list(got) == list(want)
    for name in want:
        np.testing.assert_allclose(got[name], want[name], atol=1e-12)
    data = binary.read_bytes()
    (tmp_path / "cut.bin").write_bytes(data[:-10])
    with pytest.raises(ValueError, match=r"cut\.bin: truncated at byte \d+ \(1 2D points\)"):
        read_colmap_images(tmp_path / "cut.bin")
    (tmp_path / "long.bin").write_bytes(data + b"xx")
    with pytest.raises(ValueError, match=r"long\.bin: 2 bytes after the last of 3 images"):
        read_colmap_images(tmp_path / "long.bin")
    twice = _images_bin(tmp_path / "twice.bin", [images[0], images[0]])
    with pytest.raises(ValueError, match=r"twice\.bin: image 1 .*'a\.jpg' appears twice"):
        read_colmap_images(twice)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("2 1 0 0 0 0 0 0 1", "got 9 fields"),
        ("2 1 0 zero 0 0 0 0 1 b.jpg", "must be numbers"),
        ("2 2 0 0 0 0 0 0 1 b.jpg", "quaternion norm 2"),
        ("2 1 0 0 0 0 0 nan 1 b.jpg", "not finite"),
        ("2 1 0 0 0 0 0 0 1 a.jpg", "'a.jpg' appears twice"),
    ],
)
def test_malformed_images_txt_names_file_and_line(tmp_path, line, message):
    path = tmp_path / "images.txt"
    path.write_text(f"{HEADER}1 1 0 0 0 0 0 0 1 a.jpg\n\n{line}\n")
    with pytest.raises(ValueError, match=rf"images\.txt:5: .*{message}"):
        read_colmap_images(path)


def test_recovers_a_known_similarity(synthetic, tmp_path):
    truth, session = synthetic
    images_txt = tmp_path / "images.txt"
    n = _write_images_txt(images_txt, truth)
    result = align_session(session, images_txt)
    np.testing.assert_allclose(result.fit.R, R_TRUE, atol=1e-4)
    np.testing.assert_allclose(result.fit.t, T_TRUE, atol=1e-3)
    assert result.fit.s == pytest.approx(S_TRUE, rel=1e-4)
    assert result.rms < 1e-3 and result.rotation_rms_deg < 0.05
    # Every image stamp lies within the odometry's range and 50 Hz spacing.
    assert result.pairs == n and result.unmatched == 0 and result.no_pose == 0
    written = json.loads((session / ALIGNMENT).read_text())
    assert written["pairs"] == n and written["s"] == pytest.approx(result.fit.s)
    np.testing.assert_allclose(written["R"], result.fit.R)


def test_rigid_fit_of_a_scaled_reconstruction_reports_its_error(synthetic, tmp_path):
    truth, session = synthetic
    images_txt = tmp_path / "images.txt"
    _write_images_txt(images_txt, truth)
    rigid = align_session(session, images_txt, scale=False)
    assert rigid.fit.s == 1.0 and rigid.rms > 0.1


def test_unmatched_names_are_counted_not_fatal(synthetic, tmp_path):
    truth, session = synthetic
    images_txt = tmp_path / "images.txt"
    extra = ("holiday.jpg", "cam9-123.jpg", "images/cam1-1.jpg")
    n = _write_images_txt(images_txt, truth, extra=extra)
    result = align_session(session, images_txt)
    assert result.unmatched == 3 and result.unmatched_examples == extra
    assert result.pairs == n - 3 and result.rms < 1e-3


def test_folders_in_names_are_ignored_and_too_few_pairs_fail(synthetic, tmp_path):
    truth, session = synthetic
    stamps = truth.image_stamps_ns[1]
    images_txt = tmp_path / "images.txt"
    images_txt.write_text(
        HEADER
        + "".join(
            _colmap_line(i, f"images/cam1-{stamps[i]}.jpg", truth.image_T_world_cam[1][i]) + "\n"
            for i in range(2)
        )
        + _colmap_line(3, "other.jpg", np.eye(4))
    )
    with pytest.raises(ValueError, match=r"only 2 images pair .* 1 not in .*need at least 3"):
        align_session(session, images_txt)


def test_images_without_a_nearby_pose_are_skipped(synthetic, tmp_path):
    truth, session = synthetic
    images_txt = tmp_path / "images.txt"
    n = _write_images_txt(images_txt, truth)
    # Camera 3's clock pushed 100 s past the trajectory: none of its images has a pose.
    offsets = {str(k): v for k, v in truth.offsets_s.items()}
    offsets["3"] += 100.0
    atomic_write_json(session / "sync.json", offsets)
    try:
        result = align_session(session, images_txt)
    finally:
        atomic_write_json(session / "sync.json", {str(k): v for k, v in truth.offsets_s.items()})
    cam3 = len(truth.image_stamps_ns[3])
    assert result.no_pose == cam3 and result.pairs == n - cam3 and result.rms < 1e-3
