"""Kabsch / Umeyama alignment of one pose source to another (e.g. COLMAP to LiDAR poses).

``kabsch`` finds the rotation R, translation t and (optionally) scale s minimising
``sum ||s R x_i + t - y_i||^2`` in closed form (Umeyama 1991): the SVD of the cross-covariance
gives R, with the sign of the last singular direction flipped when needed so that R is a rotation
and never a reflection. ``align_by_time`` pairs two pose streams by nearest timestamps and aligns
their positions, which is how a structure-from-motion reconstruction (arbitrary frame, arbitrary
scale) is brought into the LiDAR world frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

# Relative singular-value floor below which the points do not span a plane.
DEGENERATE_RTOL = 1e-9


class KabschFit(NamedTuple):
    """``target ~ s * R @ source + t`` and the RMS residual (target units)."""

    R: np.ndarray  # (3, 3) rotation, det +1
    t: np.ndarray  # (3,)
    s: float
    rms: float

    def matrix(self) -> np.ndarray:
        """(4, 4) ``[[s R, t], [0, 0, 0, 1]]`` mapping source coordinates to target coordinates."""
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = self.s * self.R, self.t
        return M


def _points(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name}: expected (N, 3) points, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: contains NaN or inf")
    return x


def kabsch(source: np.ndarray, target: np.ndarray, *, scale: bool = False) -> KabschFit:
    """Least-squares rigid (or similarity, ``scale=True``) transform taking source onto target.

    Args:
        source: (N, 3) points.
        target: (N, 3) corresponding points.
        scale: also estimate a uniform scale (Umeyama); otherwise s = 1.

    Returns:
        KabschFit(R, t, s, rms) with ``target ~ s * source @ R.T + t``.

    Raises:
        ValueError: on mismatched shapes, fewer than 3 points, or points (source or target) that
            are all collinear, for which the rotation about their line is undetermined.
    """
    x, y = _points(source, "source"), _points(target, "target")
    if x.shape != y.shape:
        raise ValueError(f"source and target must match, got {x.shape} and {y.shape}")
    if len(x) < 3:
        raise ValueError(f"kabsch needs at least 3 point pairs, got {len(x)}")
    mx, my = x.mean(0), y.mean(0)
    xc, yc = x - mx, y - my
    for name, pts in (("source", xc), ("target", yc)):
        sv = np.linalg.svd(pts, compute_uv=False)
        # Coplanar points (a flat campus trajectory) are fine; collinear ones are not.
        if sv[1] <= DEGENERATE_RTOL * max(sv[0], np.finfo(float).tiny):
            raise ValueError(f"{name}: the {len(x)} points are collinear or coincident")
    U, S, Vt = np.linalg.svd(yc.T @ xc / len(x))  # cross-covariance (3, 3)
    d = np.ones(3)
    d[2] = np.sign(np.linalg.det(U @ Vt))  # reflection fix: U, Vt orthogonal, so det is +-1
    R = (U * d) @ Vt
    s = float((S * d).sum() / (xc**2).sum(1).mean()) if scale else 1.0
    t = my - s * R @ mx
    rms = float(np.sqrt(((s * x @ R.T + t - y) ** 2).sum(1).mean()))
    return KabschFit(R, t, s, rms)


@dataclass(frozen=True)
class TimeAlignment:
    """Result of :func:`align_by_time`."""

    fit: KabschFit  # dst position ~ fit.s * fit.R @ src position + fit.t
    pairs: int  # number of (src, dst) pose pairs used
    src_index: np.ndarray  # (pairs,) indices into the source poses
    dst_index: np.ndarray  # (pairs,) indices into the destination poses
    dt_s: np.ndarray  # (pairs,) dst stamp - src stamp, seconds

    @property
    def rms(self) -> float:
        """RMS position error after alignment, destination units (metres for LiDAR poses)."""
        return self.fit.rms


def align_by_time(
    src_t_ns: np.ndarray,
    src_T: np.ndarray,
    dst_t_ns: np.ndarray,
    dst_T: np.ndarray,
    *,
    max_dt_s: float = 0.05,
    scale: bool = False,
) -> TimeAlignment:
    """Aligns source pose positions to destination pose positions paired by nearest timestamp.

    Each source pose is paired with the destination pose nearest in time if that is within
    ``max_dt_s``; when several source poses pick the same destination pose only the nearest in
    time is kept, so pairs are one-to-one and a fast source stream does not weight the fit
    towards a few destination poses. Only positions (``T[:, :3, 3]``) are aligned: to compare
    camera poses with LiDAR poses, pass ``dst_T @ T_lidar_cam`` (camera poses on the LiDAR
    trajectory) so that both describe the same optical centre.

    Args:
        src_t_ns: (N,) int64 source stamps (ns), any order.
        src_T: (N, 4, 4) source poses T_world_sensor (e.g. COLMAP camera-to-world).
        dst_t_ns: (M,) int64 destination stamps (ns), any order.
        dst_T: (M, 4, 4) destination poses (e.g. LiDAR poses).
        max_dt_s: largest stamp difference (seconds) for a pair.
        scale: estimate a uniform scale too (needed for monocular structure from motion).

    Returns:
        TimeAlignment with the fit, its RMS error and the pairs used.
    """
    src_t, dst_t = np.asarray(src_t_ns, np.int64), np.asarray(dst_t_ns, np.int64)
    src_T, dst_T = np.asarray(src_T, np.float64), np.asarray(dst_T, np.float64)
    for name, t, T in (("src", src_t, src_T), ("dst", dst_t, dst_T)):
        if t.ndim != 1 or T.shape != (len(t), 4, 4):
            raise ValueError(
                f"{name}: expected (N,) stamps and (N, 4, 4) poses, got {t.shape} and {T.shape}"
            )
    if len(dst_t) == 0:
        raise ValueError("dst: no poses to align to")
    order = np.argsort(dst_t, kind="stable")
    sorted_t = dst_t[order]
    # Nearest destination for each source stamp: the neighbour below or above in sorted order.
    hi = np.minimum(np.searchsorted(sorted_t, src_t), len(sorted_t) - 1)
    lo = np.maximum(hi - 1, 0)
    pick = np.where(np.abs(sorted_t[lo] - src_t) <= np.abs(sorted_t[hi] - src_t), lo, hi)
    dst_i = order[pick]
    gap = np.abs(dst_t[dst_i] - src_t)
    ok = np.flatnonzero(gap <= round(max_dt_s * 1e9))
    # One-to-one: for each destination keep the source with the smallest gap.
    ok = ok[np.lexsort((gap[ok], dst_i[ok]))]
    ok = ok[np.r_[True, dst_i[ok][1:] != dst_i[ok][:-1]]] if len(ok) else ok
    ok = np.sort(ok)
    if len(ok) < 3:
        raise ValueError(
            f"only {len(ok)} pose pairs within max_dt_s={max_dt_s} s of each other "
            f"({len(src_t)} src, {len(dst_t)} dst poses); need at least 3"
        )
    src_i, dst_i = ok, dst_i[ok]
    fit = kabsch(src_T[src_i, :3, 3], dst_T[dst_i, :3, 3], scale=scale)
    dt = (dst_t[dst_i] - src_t[src_i]) / 1e9
    return TimeAlignment(fit, len(ok), src_i, dst_i, dt)
