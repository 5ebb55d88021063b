"""Camera synchronisation: motion onset by Shi-Tomasi + Lucas-Kanade, offsets, sync.json."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from navlab.campus.sync import (
    apply_offset,
    camera_offsets,
    estimate_offsets,
    load_offsets,
    motion_start,
)

H, W = 96, 128
FPS = 15
PERIOD_NS = 1_000_000_000 // FPS
EPOCH_NS = 1_700_000_000_000_000_000  # ROS-like absolute stamps


def _texture(seed: int, size: tuple[int, int] = (400, 500)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, size).astype(np.float32), (0, 0), 2.0)
    return cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)


def _view(tex: np.ndarray, motion: str, amount: float) -> np.ndarray:
    """The centre H x W window of ``tex`` after ``amount`` px of motion (zoom: px at radius 40)."""
    cy, cx = tex.shape[0] / 2, tex.shape[1] / 2
    if motion == "x":
        m = [[1, 0, amount], [0, 1, 0]]
    elif motion == "y":
        m = [[1, 0, 0], [0, 1, amount]]
    else:
        z = 1 + amount / 40
        m = [[z, 0, (1 - z) * cx], [0, z, (1 - z) * cy]]
    warped = cv2.warpAffine(tex, np.float32(m), (tex.shape[1], tex.shape[0]))
    y0, x0 = int(cy) - H // 2, int(cx) - W // 2
    return warped[y0 : y0 + H, x0 : x0 + W]


def _camera_frames(
    *, seed, motion, offset_s, first_s, n, start_s=2.0, speed=45.0, noise=0.0, phase_ns=0
):
    """Frames of one camera whose clock reads LiDAR time minus ``offset_s``.

    The robot starts moving at LiDAR time ``start_s`` at ``speed`` px/s (3 px per frame at 15 FPS);
    the camera records from LiDAR time ``first_s`` on.
    """
    tex, rng = _texture(seed), np.random.default_rng(seed + 1000)
    frames = []
    for i in range(n):
        cam_ns = EPOCH_NS + round((first_s - offset_s) * 1e9) + phase_ns + i * PERIOD_NS
        lidar_s = (cam_ns - EPOCH_NS) / 1e9 + offset_s
        img = _view(tex, motion, speed * max(0.0, lidar_s - start_s))
        if noise:
            img = img + rng.normal(0, noise, img.shape)
        frames.append((cam_ns, np.clip(img, 0, 255).astype(np.uint8)))
    return frames


def _stepped(motion: str, still: int, n: int, *, step=3.0, noise=0.0, seed=0):
    """Frame-aligned sequence: still for ``still`` frames, then ``step`` px more every frame."""
    tex, rng = _texture(seed), np.random.default_rng(seed + 1)
    out = []
    for i in range(n):
        img = _view(tex, motion, step * max(0, i - still + 1))
        if noise:
            img = img + rng.normal(0, noise, img.shape)
        out.append((EPOCH_NS + i * PERIOD_NS, np.clip(img, 0, 255).astype(np.uint8)))
    return out


@pytest.mark.parametrize("motion", ["x", "y", "zoom"])
def test_motion_start_is_the_first_moved_frame(motion):
    frames = _stepped(motion, still=25, n=32)
    # Frame 25 is the first 3 px away from frame 0; at threshold 5 px it is frame 26 (6 px).
    assert motion_start(frames) == frames[25][0]
    assert motion_start(frames, threshold_px=5.0) == frames[26][0]


def test_motion_start_ignores_sensor_noise():
    # 150 noisy still frames: tracks must not drift past the threshold before the real start.
    frames = _stepped("x", still=150, n=156, noise=8.0)
    assert motion_start(frames) == frames[150][0]


def test_offsets_recovered_within_one_frame():
    true = {1: 0.0, 2: 0.4123, 3: -1.2371}
    cams = {
        1: _camera_frames(seed=1, motion="x", offset_s=true[1], first_s=0.0, n=45),
        2: _camera_frames(
            seed=2,
            motion="zoom",
            offset_s=true[2],
            first_s=0.31,
            n=42,
            phase_ns=17_000_000,
            noise=3.0,
        ),
        3: _camera_frames(
            seed=3, motion="y", offset_s=true[3], first_s=0.87, n=35, phase_ns=41_000_000
        ),
    }
    starts = {cam: motion_start(frames, camera=cam) for cam, frames in cams.items()}
    est = camera_offsets(starts)
    assert est[1] == 0.0
    for cam in (2, 3):
        assert abs(est[cam] - true[cam]) < 1 / FPS, (cam, est[cam], true[cam])
    # Each start lies just after the true onset (LiDAR time 2.0 s): the frame that first shows
    # more than 1 px of motion, at most two frame periods late.
    for cam, start in starts.items():
        lag = (apply_offset(start, true[cam]) - EPOCH_NS) / 1e9 - 2.0
        assert 0 < lag <= 2 / FPS, (cam, lag)


def test_a_passer_by_in_the_still_phase_is_not_a_start():
    # A textured object 50 px wide (40% of the view) crosses the still scene at 4 px/frame; the
    # scene itself starts moving at frame 50.
    bg, obj = _texture(1), _texture(9, (H, 50))
    frames = []
    for i in range(56):
        img = _view(bg, "x", 3 * max(0, i - 49)).copy()
        x0 = 4 * i - 50
        a, b = max(0, x0), min(W, x0 + 50)
        if b > a:
            img[:, a:b] = obj[:, a - x0 : b - x0]
        frames.append((EPOCH_NS + i * PERIOD_NS, img.astype(np.uint8)))
    assert motion_start(frames) == frames[50][0]
    # Corners the object covers must drop out: trusting every flow result starts far too early.
    assert motion_start(frames, fb_max_px=np.inf) < frames[40][0]


def test_redetects_when_tracks_are_lost():
    # Frames 0-9 show object A; from frame 10 A is gone and object B (elsewhere) is there; B starts
    # moving at frame 30. No first-frame corner is visible after frame 9, so only re-detection
    # finds B.
    a, b = _texture(5, (40, 40)), _texture(6, (50, 60))
    frames = []
    for i in range(36):
        img = np.full((H, W), 128.0, np.float32)
        if i < 10:
            img[5:45, 5:45] = a
        else:
            x0 = 60 + 3 * max(0, i - 29)
            img[40:90, x0 : x0 + 60] = b[:, : min(60, W - x0)]
        frames.append((EPOCH_NS + i * PERIOD_NS, img.astype(np.uint8)))
    assert motion_start(frames) == frames[30][0]
    with pytest.raises(ValueError, match="no motion"):
        motion_start(frames, min_tracked=0)  # no re-detection: nothing left to track


def test_never_moving_camera_names_the_camera():
    frames = _stepped("x", still=100, n=20)
    with pytest.raises(ValueError, match=r"camera 4: no motion above 1.0 px in 20 frames"):
        motion_start(frames, camera=4)


def test_bad_input_errors():
    frames = _stepped("x", still=5, n=8)
    with pytest.raises(ValueError, match="camera 2: stamps must increase"):
        motion_start([frames[1], frames[0]], camera=2)
    with pytest.raises(ValueError, match="camera 2: frame .* is \\(48, 64\\)"):
        motion_start([frames[0], (frames[1][0], frames[1][1][:48, :64])], camera=2)
    with pytest.raises(ValueError, match="camera 2: only 0 Shi-Tomasi corners"):
        motion_start([(0, np.full((H, W), 90, np.uint8)), frames[1]], camera=2)
    with pytest.raises(ValueError, match="uint8"):
        motion_start([(0, frames[0][1].astype(np.float32))])
    with pytest.raises(ValueError, match="camera 2: no frames"):
        motion_start([], camera=2)


def test_camera_offsets_and_apply_offset_by_hand():
    starts = {3: 10_250_000_000, 1: 10_000_000_000, 2: 9_500_000_000}
    off = camera_offsets(starts)
    assert off == {1: 0.0, 2: 0.5, 3: -0.25}
    assert list(off) == [1, 2, 3]
    assert apply_offset(9_500_000_000, 0.5) == 10_000_000_000
    arr = apply_offset(np.array([EPOCH_NS, EPOCH_NS + 1]), -0.25)
    assert arr.dtype == np.int64
    # int64 ns arithmetic: no float rounding at epoch magnitudes.
    np.testing.assert_array_equal(arr, [EPOCH_NS - 250_000_000, EPOCH_NS - 249_999_999])
    with pytest.raises(ValueError, match="reference camera 1 has no start"):
        camera_offsets({2: 0, 3: 1})


def test_estimate_offsets_on_a_session_of_jpgs(tmp_path):
    true = {1: 0.0, 2: -0.7311, 3: 0.2549}
    images = tmp_path / "images"
    images.mkdir()
    specs = {1: ("x", 0.0, 0), 2: ("y", 0.42, 23_000_000), 3: ("zoom", 0.15, 5_000_000)}
    for cam, (motion, first_s, phase) in specs.items():
        for stamp, img in _camera_frames(
            seed=10 + cam, motion=motion, offset_s=true[cam], first_s=first_s, n=40, phase_ns=phase
        ):
            assert cv2.imwrite(str(images / f"cam{cam}-{stamp}.jpg"), img)
    (images / ".cam1-1.jpg.0123.tmp").write_bytes(b"partial")  # a writer's leftover is skipped

    est = estimate_offsets(tmp_path)
    assert set(est) == {1, 2, 3}
    for cam in (2, 3):
        assert abs(est[cam] - true[cam]) < 1 / FPS, (cam, est[cam])
    raw = json.loads((tmp_path / "sync.json").read_text())
    assert raw == {str(k): v for k, v in est.items()}
    assert raw["1"] == 0.0
    assert load_offsets(tmp_path) == est

    # A subset always includes the reference camera; an unknown camera is named.
    assert set(estimate_offsets(tmp_path, cameras=[3])) == {1, 3}
    assert set(load_offsets(tmp_path)) == {1, 3}
    with pytest.raises(ValueError, match=r"no images for camera\(s\) \[5\]; found \[1, 2, 3\]"):
        estimate_offsets(tmp_path, cameras=[5])


def test_estimate_offsets_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no images directory"):
        estimate_offsets(tmp_path)
    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "cam1-5.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(ValueError, match=r"cam1-5.jpg: cannot decode"):
        estimate_offsets(tmp_path)
    with pytest.raises(FileNotFoundError, match="sync.json: missing"):
        load_offsets(tmp_path)
    (tmp_path / "sync.json").write_text('["oops"]')
    with pytest.raises(ValueError, match="sync.json: expected"):
        load_offsets(tmp_path)
