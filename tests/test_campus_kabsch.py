"""Kabsch / Umeyama alignment and nearest-timestamp pose pairing."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from navlab.campus.kabsch import align_by_time, kabsch

EPOCH_NS = 1_700_000_000_000_000_000
MS = 1_000_000


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    return Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()


@pytest.mark.parametrize("seed", range(5))
def test_recovers_a_rigid_transform_exactly(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(20, 3)) * [10, 5, 2]
    R, t = _random_rotation(rng), rng.normal(size=3) * 50
    R_est, t_est, s_est, rms = kabsch(x, x @ R.T + t)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-9)
    assert s_est == 1.0 and rms < 1e-9
    assert np.isclose(np.linalg.det(R_est), 1.0)


def test_recovers_a_similarity_transform_exactly():
    rng = np.random.default_rng(7)
    x = rng.normal(size=(30, 3))
    R, t, s = _random_rotation(rng), np.array([3.0, -1.0, 0.5]), 2.5
    y = s * x @ R.T + t
    fit = kabsch(x, y, scale=True)
    np.testing.assert_allclose(fit.R, R, atol=1e-10)
    np.testing.assert_allclose(fit.t, t, atol=1e-10)
    assert fit.s == pytest.approx(s, abs=1e-12) and fit.rms < 1e-10
    np.testing.assert_allclose(
        np.c_[x, np.ones(30)] @ fit.matrix().T, np.c_[y, np.ones(30)], atol=1e-10
    )
    # A rigid fit to scaled data keeps s = 1 and is left with a residual.
    assert kabsch(x, y).s == 1.0 and kabsch(x, y).rms > 0.5


def test_noisy_points_within_noise_and_match_scipy():
    rng = np.random.default_rng(3)
    n, sigma = 400, 0.01
    x = rng.uniform(-5, 5, size=(n, 3))
    R, t = _random_rotation(rng), np.array([1.0, 2.0, 3.0])
    y = x @ R.T + t + rng.normal(0, sigma, size=(n, 3))
    fit = kabsch(x, y)
    angle = Rotation.from_matrix(fit.R @ R.T).magnitude()
    assert angle < 5 * sigma / (5 * np.sqrt(n))  # radians: noise over lever arm over sqrt(N)
    np.testing.assert_allclose(fit.t, t, atol=5 * sigma)
    # The residual is the noise less the 6 fitted degrees of freedom.
    assert fit.rms == pytest.approx(sigma * np.sqrt(3 * (n - 2) / n), rel=0.1)
    # Independent reference: scipy's rotation between the centred point sets.
    ref, _ = Rotation.align_vectors(y - y.mean(0), x - x.mean(0))
    np.testing.assert_allclose(fit.R, ref.as_matrix(), atol=1e-9)


def test_mirrored_target_gives_the_best_rotation_not_a_reflection():
    rng = np.random.default_rng(11)
    x = rng.normal(size=(50, 3)) * [3, 2, 1]
    y = x * [1, 1, -1]  # a mirror image: no rotation maps x onto it
    fit = kabsch(x, y)
    assert np.linalg.det(fit.R) == pytest.approx(1.0)
    ref, _ = Rotation.align_vectors(y - y.mean(0), x - x.mean(0))
    np.testing.assert_allclose(fit.R, ref.as_matrix(), atol=1e-9)
    assert fit.rms > 0.1
    # Without the fix the unconstrained optimum, the mirror itself, would fit exactly.
    U, _, Vt = np.linalg.svd((y - y.mean(0)).T @ (x - x.mean(0)))
    assert np.linalg.det(U @ Vt) == pytest.approx(-1.0)


def test_coplanar_points_flipped_plane():
    # A flat trajectory (z = 0) turned upside down: the cross-covariance has rank 2 and only the
    # determinant fix picks the rotation over the reflection that fits equally well.
    rng = np.random.default_rng(5)
    x = np.c_[rng.uniform(-20, 20, size=(40, 2)), np.zeros(40)]
    R = Rotation.from_euler("xz", [180, 30], degrees=True).as_matrix()
    fit = kabsch(x, x @ R.T + [0, 0, 1.5])
    np.testing.assert_allclose(fit.R, R, atol=1e-10)
    np.testing.assert_allclose(fit.t, [0, 0, 1.5], atol=1e-10)


def test_degenerate_and_bad_input():
    good = np.random.default_rng(0).normal(size=(5, 3))
    with pytest.raises(ValueError, match="at least 3 point pairs, got 2"):
        kabsch(good[:2], good[:2])
    line = np.outer(np.arange(6.0), [1, 2, 3]) + [4, 5, 6]
    with pytest.raises(ValueError, match="source: the 6 points are collinear"):
        kabsch(line, good[:1].repeat(6, 0) + np.eye(3).repeat(2, 0))
    with pytest.raises(ValueError, match="target: the 5 points are collinear or coincident"):
        kabsch(good, np.ones((5, 3)))
    with pytest.raises(ValueError, match=r"source: expected \(N, 3\) points, got shape \(5, 2\)"):
        kabsch(good[:, :2], good[:, :2])
    with pytest.raises(ValueError, match="must match"):
        kabsch(good, good[:4])
    bad = good.copy()
    bad[1, 1] = np.nan
    with pytest.raises(ValueError, match="target: contains NaN"):
        kabsch(good, bad)


def _trajectory(n: int) -> np.ndarray:
    """(n, 4, 4) LiDAR poses along a curve with a gentle hill, 10 Hz."""
    s = np.linspace(0, 1, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.c_[30 * np.cos(2 * s), 20 * np.sin(3 * s), 2 * s**2]
    return T


def test_align_by_time_pairs_nearest_stamps_and_recovers_the_transform():
    rng = np.random.default_rng(2)
    n = 30
    dst_t = EPOCH_NS + np.arange(n) * 100 * MS
    dst_T = _trajectory(n)
    # The source (think COLMAP) lives in a rotated, shifted, scaled frame: dst = s R src + t.
    R, t, s = _random_rotation(rng), np.array([5.0, -3.0, 1.0]), 4.0
    src_pos = (dst_T[:, :3, 3] - t) @ R / s
    jitter = rng.integers(-10 * MS, 10 * MS + 1, size=n)
    perm = rng.permutation(n)  # any order
    src_t = list(dst_t[perm] + jitter[perm])
    src_p = list(src_pos[perm])
    # Decoys that must not be paired: a second, later claimant of dst 5; a stamp halfway between
    # dst 10 and 11; one before the trajectory. Their positions would wreck the fit.
    for stamp in (dst_t[5] + 15 * MS, dst_t[10] + 50 * MS, dst_t[0] - 1_000 * MS):
        src_t.append(stamp)
        src_p.append(np.array([1e3, 1e3, 1e3]))
    src_T = np.tile(np.eye(4), (len(src_t), 1, 1))
    src_T[:, :3, 3] = src_p

    res = align_by_time(np.array(src_t), src_T, dst_t, dst_T, max_dt_s=0.03, scale=True)
    assert res.pairs == n
    np.testing.assert_array_equal(res.src_index, np.arange(n))
    np.testing.assert_array_equal(res.dst_index, perm)
    np.testing.assert_array_equal(res.dt_s, -jitter[perm] / 1e9)
    np.testing.assert_allclose(res.fit.R, R, atol=1e-9)
    np.testing.assert_allclose(res.fit.t, t, atol=1e-8)
    assert res.fit.s == pytest.approx(s, rel=1e-10)
    assert res.rms < 1e-8

    # A tighter window drops the pairs jittered by more than 5 ms, exactly those.
    tight = align_by_time(np.array(src_t), src_T, dst_t, dst_T, max_dt_s=0.005, scale=True)
    assert tight.pairs == int((np.abs(jitter) <= 5 * MS).sum())
    assert np.all(np.abs(tight.dt_s) <= 0.005)


def test_align_by_time_errors():
    dst_t = np.arange(5) * 100 * MS
    dst_T = _trajectory(5)
    with pytest.raises(ValueError, match=r"only 2 pose pairs within max_dt_s=0.01 s .*need at"):
        align_by_time(dst_t[:2] + 2 * MS, dst_T[:2], dst_t, dst_T, max_dt_s=0.01)
    with pytest.raises(ValueError, match=r"src: expected \(N,\) stamps and \(N, 4, 4\) poses"):
        align_by_time(dst_t, dst_T[:3], dst_t, dst_T)
    with pytest.raises(ValueError, match="dst: no poses"):
        align_by_time(dst_t, dst_T, dst_t[:0], dst_T[:0])
