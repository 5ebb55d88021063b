"""Pose interpolation (linear translation + SLERP) and camera poses through extrinsics."""

from __future__ import annotations

import numpy as np
import pytest

from navlab.campus.poses import camera_poses, check_rigid, interpolate_poses

S = 1_000_000_000
EPOCH_NS = 1_700_000_000_000_000_000


def _rz(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def _rx(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


def _pose(R: np.ndarray, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _yaw(T: np.ndarray) -> np.ndarray:
    return np.arctan2(T[..., 1, 0], T[..., 0, 0])


def test_constant_rate_yaw_is_linear_in_time():
    # 20 deg/s yaw and (1, -2, 0.5) m/s translation, sampled at 10 Hz.
    t = EPOCH_NS + np.arange(11) * (S // 10)
    secs = (t - EPOCH_NS) / S
    T = np.stack([_pose(_rz(20 * s), [s, -2 * s, 0.5 * s]) for s in secs])
    q = EPOCH_NS + np.array([0, 37_000_000, 123_456_789, 500_000_000, 999_999_999, S])
    qs = (q - EPOCH_NS) / S
    out = interpolate_poses(q, t, T)
    assert out.shape == (6, 4, 4)
    np.testing.assert_allclose(_yaw(out), np.radians(20 * qs), atol=1e-12)
    np.testing.assert_allclose(out[:, :3, 3], np.stack([qs, -2 * qs, 0.5 * qs], 1), atol=1e-12)
    np.testing.assert_allclose(out[:, 3], np.tile([0, 0, 0, 1], (6, 1)))
    np.testing.assert_allclose(out[[0, -1]], T[[0, -1]], atol=1e-12)  # knots come back exactly


def test_slerp_midpoint_of_90_degrees_is_45():
    t = np.array([0, 2 * S])
    T = np.stack([_pose(np.eye(3), [0, 0, 0]), _pose(_rz(90), [2, 4, -6])])
    out = interpolate_poses(np.array([S, S // 2]), t, T)
    c = np.sqrt(0.5)
    np.testing.assert_allclose(out[0, :3, :3], [[c, -c, 0], [c, c, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(out[0, :3, 3], [1, 2, -3], atol=1e-12)
    np.testing.assert_allclose(out[1], _pose(_rz(22.5), [0.5, 1, -1.5]), atol=1e-12)


def test_slerp_is_relative_to_the_first_pose_and_takes_the_short_way():
    # From Rx(30) turning 90 deg about the body z axis: the midpoint is Rx(30) Rz(45).
    T = np.stack([_pose(_rx(30), [0, 0, 0]), _pose(_rx(30) @ _rz(90), [0, 0, 0])])
    out = interpolate_poses(np.array([S // 2]), np.array([0, S]), T)
    np.testing.assert_allclose(out[0, :3, :3], _rx(30) @ _rz(45), atol=1e-12)
    # 170 deg -> -170 deg is 20 deg through 180, not 340 deg back through 0.
    T = np.stack([_pose(_rz(170), [0, 0, 0]), _pose(_rz(-170), [0, 0, 0])])
    out = interpolate_poses(np.array([S // 4, S // 2]), np.array([0, S]), T)
    np.testing.assert_allclose(out[:, :3, :3], [_rz(175), _rz(180)], atol=1e-12)


def test_epoch_stamps_keep_nanosecond_resolution():
    # 100 m in 0.1 s: 1 ns is 1 um. Converting absolute epoch ns to float64 would lose ~256 ns.
    t = EPOCH_NS + np.array([0, S // 10])
    T = np.stack([_pose(np.eye(3), [0, 0, 0]), _pose(np.eye(3), [100, 0, 0])])
    out = interpolate_poses(t[:1] + np.array([1, 7]), t, T)
    np.testing.assert_allclose(out[:, 0, 3], [1e-6, 7e-6], rtol=1e-9, atol=0)


def test_camera_poses_compose_offset_and_extrinsics():
    # Robot yaws 90 deg/s about z and drives x = t metres; LiDAR poses at 10 Hz.
    t = np.arange(31) * (S // 10)
    T = np.stack([_pose(_rz(90 * s), [s, 0, 0]) for s in t / S])
    # A forward-looking OpenCV camera (z forward, x right, y down) 0.2 m ahead, 0.1 m left,
    # 0.3 m above the LiDAR.
    R_lc = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    T_lc = _pose(R_lc, [0.2, 0.1, 0.3])
    # Camera stamp 0.5 s with offset +0.5 s is LiDAR time 1.0 s: robot at (1, 0, 0) facing +y.
    out = camera_poses(np.array([S // 2]), 0.5, t, T, T_lc)
    p_cam = np.array([0.0, 0.0, 5.0, 1.0])  # 5 m straight ahead of the camera
    # By hand: in the LiDAR frame (5.2, 0.1, 0.3); yawed 90 deg -> (-0.1, 5.2, 0.3); + (1, 0, 0).
    np.testing.assert_allclose(out[0] @ p_cam, [0.9, 5.2, 0.3, 1.0], atol=1e-12)
    # The other way round: the world point goes back to the camera point.
    np.testing.assert_allclose(np.linalg.solve(out[0], [0.9, 5.2, 0.3, 1.0]), p_cam, atol=1e-12)
    # Same as interpolating the LiDAR pose at the shifted stamp and composing by hand.
    lidar = interpolate_poses(np.array([S]), t, T)[0]
    np.testing.assert_allclose(out[0] @ p_cam, lidar @ (T_lc @ p_cam), atol=1e-12)
    # Without the offset the camera sits at LiDAR time 0.5 s: 45 deg yaw, x = 0.5 m.
    no_offset = camera_poses(np.array([S // 2]), 0.0, t, T, T_lc)[0]
    np.testing.assert_allclose(no_offset, _pose(_rz(45), [0.5, 0, 0]) @ T_lc, atol=1e-12)


def test_out_of_range_queries_error_or_clamp():
    t = np.array([10 * S, 11 * S, 12 * S])
    T = np.stack([_pose(_rz(d), [d, 0, 0]) for d in (0, 10, 20)])
    with pytest.raises(ValueError, match=r"query stamp 9999999999 ns is outside .*1 of 3 queries"):
        interpolate_poses(np.array([10 * S, 10 * S - 1, 12 * S]), t, T)
    with pytest.raises(ValueError, match="clamp=True"):
        interpolate_poses(np.array([12 * S + 1]), t, T)
    out = interpolate_poses(np.array([0, 13 * S, 11 * S]), t, T, clamp=True)
    np.testing.assert_allclose(out, T[[0, 2, 1]], atol=1e-12)


def test_bad_times_and_matrices():
    T = np.stack([np.eye(4)] * 3)
    with pytest.raises(ValueError, match=r"strictly increasing: t_ns\[2\]=5 after t_ns\[1\]=5"):
        interpolate_poses(np.array([1]), np.array([0, 5, 5]), T)
    with pytest.raises(ValueError, match=r"strictly increasing: t_ns\[1\]=3 after t_ns\[0\]=4"):
        interpolate_poses(np.array([1]), np.array([4, 3, 9]), T)
    with pytest.raises(ValueError, match="at least 2 poses"):
        interpolate_poses(np.array([0]), np.array([0]), T[:1])
    with pytest.raises(ValueError, match=r"T: expected shape \(2, 4, 4\)"):
        interpolate_poses(np.array([0]), np.array([0, 1]), T)
    with pytest.raises(ValueError, match="must be 1-D"):
        interpolate_poses(np.array(0), np.array([0, 1, 2]), T)

    scaled, mirrored, bottom = T.copy(), T.copy(), T.copy()
    scaled[1, :3, :3] *= 1.1
    mirrored[2, 0, 0] = -1.0  # det -1: a reflection
    bottom[0, 3, 0] = 0.5
    for bad, idx in ((scaled, 1), (mirrored, 2), (bottom, 0)):
        with pytest.raises(ValueError, match=rf"T\[{idx}\]: not a rigid transform"):
            interpolate_poses(np.array([1]), np.array([0, 5, 9]), bad)
    with pytest.raises(ValueError, match="T_lidar_cam: not a rigid transform"):
        camera_poses(np.array([1]), 0.0, np.array([0, 5, 9]), T, np.diag([1.0, 1, -1, 1]))
    with pytest.raises(ValueError, match=r"T_lidar_cam: expected one \(4, 4\)"):
        camera_poses(np.array([1]), 0.0, np.array([0, 5, 9]), T, T)
    # A float32 round trip of a rotation is still rigid within tolerance.
    check_rigid(_pose(_rz(33), [1, 2, 3]).astype(np.float32), "T")
