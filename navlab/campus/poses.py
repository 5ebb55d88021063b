"""LiDAR poses interpolated to image timestamps (thesis section 4.3.4).

Each LiDAR scan has a pose ``T_world_lidar``; a camera image taken between two scans gets the pose
interpolated at its (synchronised) stamp, composed with the camera's extrinsics:
``T_world_cam = T_world_lidar(t + offset) @ T_lidar_cam``. Translation is interpolated linearly and
rotation by SLERP (constant angular velocity along the shortest arc between neighbouring poses).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from navlab.campus.sync import apply_offset

RIGID_ATOL = 1e-5


def check_rigid(T: np.ndarray, name: str) -> np.ndarray:
    """Returns ``T`` as float64 (..., 4, 4) after checking every matrix is a rigid transform.

    Raises:
        ValueError: naming ``name`` and the first offending index when a matrix is not
            [[R, t], [0, 0, 0, 1]] with R orthonormal and det(R) = +1.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name}: expected (..., 4, 4) matrices, got shape {T.shape}")
    R = T[..., :3, :3]
    bad = ~np.all(np.isfinite(T), axis=(-2, -1))
    bad |= ~np.all(np.isclose(T[..., 3, :], [0, 0, 0, 1], atol=RIGID_ATOL), axis=-1)
    gram = np.swapaxes(R, -1, -2) @ R
    bad |= ~np.all(np.isclose(gram, np.eye(3), atol=RIGID_ATOL), axis=(-2, -1))
    bad |= ~np.isclose(np.linalg.det(R), 1.0, atol=RIGID_ATOL)
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"{name}{list(idx) if idx else ''}: not a rigid transform "
            "(expected [[R, t], [0, 0, 0, 1]] with R orthonormal, det +1)"
        )
    return T


def interpolate_poses(
    t_query_ns: np.ndarray, t_ns: np.ndarray, T: np.ndarray, *, clamp: bool = False
) -> np.ndarray:
    """Poses at query stamps: linear in translation, SLERP in rotation between neighbours.

    A query outside ``[t_ns[0], t_ns[-1]]`` is an error by default, because extrapolating a pose
    past the trajectory is a guess that silently misplaces every point projected with it. With
    ``clamp=True`` such queries take the first or last pose instead (no extrapolation).

    Args:
        t_query_ns: (Q,) int64 query stamps (ns).
        t_ns: (M,) int64 pose stamps (ns), strictly increasing, M >= 2.
        T: (M, 4, 4) rigid poses T_world_sensor at ``t_ns``.
        clamp: hold the end poses for queries outside the pose time range.

    Returns:
        (Q, 4, 4) float64 interpolated poses.
    """
    t_query_ns = np.asarray(t_query_ns, dtype=np.int64)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    if t_query_ns.ndim != 1 or t_ns.ndim != 1:
        raise ValueError(
            f"t_query_ns and t_ns must be 1-D, got shapes {t_query_ns.shape} and {t_ns.shape}"
        )
    if len(t_ns) < 2:
        raise ValueError(f"t_ns: need at least 2 poses to interpolate, got {len(t_ns)}")
    T = check_rigid(T, "T")
    if T.shape != (len(t_ns), 4, 4):
        raise ValueError(f"T: expected shape ({len(t_ns)}, 4, 4) to match t_ns, got {T.shape}")
    steps = np.diff(t_ns)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise ValueError(
            f"t_ns must be strictly increasing: t_ns[{i}]={t_ns[i]} "
            f"after t_ns[{i - 1}]={t_ns[i - 1]}"
        )
    outside = (t_query_ns < t_ns[0]) | (t_query_ns > t_ns[-1])
    if np.any(outside) and not clamp:
        q = int(t_query_ns[np.argmax(outside)])
        raise ValueError(
            f"query stamp {q} ns is outside the poses' range [{t_ns[0]}, {t_ns[-1]}] ns "
            f"({int(outside.sum())} of {len(t_query_ns)} queries); pass clamp=True to hold the "
            "end poses"
        )
    tq = np.clip(t_query_ns, t_ns[0], t_ns[-1])
    i = np.clip(np.searchsorted(t_ns, tq, side="right") - 1, 0, len(t_ns) - 2)
    # Integer differences first: float64 of absolute epoch ns would lose ~100 ns of resolution.
    frac = (tq - t_ns[i]).astype(np.float64) / (t_ns[i + 1] - t_ns[i]).astype(np.float64)

    r0 = Rotation.from_matrix(T[i, :3, :3])
    r1 = Rotation.from_matrix(T[i + 1, :3, :3])
    # SLERP: r0 * exp(frac * log(r0^-1 r1)); as_rotvec takes the shortest arc (angle <= pi).
    rot = r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * frac[:, None])
    out = np.zeros((len(tq), 4, 4))
    out[:, :3, :3] = rot.as_matrix()
    out[:, :3, 3] = (1 - frac)[:, None] * T[i, :3, 3] + frac[:, None] * T[i + 1, :3, 3]
    out[:, 3, 3] = 1.0
    return out


def camera_poses(
    image_stamps_ns: np.ndarray,
    offset_s: float,
    poses_t_ns: np.ndarray,
    poses_T: np.ndarray,
    T_lidar_cam: np.ndarray,
    *,
    clamp: bool = False,
) -> np.ndarray:
    """World poses of one camera's images: ``T_world_lidar(stamp + offset) @ T_lidar_cam``.

    Args:
        image_stamps_ns: (Q,) int64 image stamps on the camera's clock (ns).
        offset_s: the camera's clock offset from ``sync.json`` (camera + offset = LiDAR clock).
        poses_t_ns: (M,) int64 LiDAR pose stamps (ns), strictly increasing.
        poses_T: (M, 4, 4) LiDAR poses T_world_lidar.
        T_lidar_cam: (4, 4) camera extrinsics (camera coords -> LiDAR coords).
        clamp: see :func:`interpolate_poses`.

    Returns:
        (Q, 4, 4) float64 T_world_cam.
    """
    T_lidar_cam = check_rigid(T_lidar_cam, "T_lidar_cam")
    if T_lidar_cam.shape != (4, 4):
        raise ValueError(f"T_lidar_cam: expected one (4, 4) matrix, got {T_lidar_cam.shape}")
    stamps = apply_offset(np.asarray(image_stamps_ns, dtype=np.int64), offset_s)
    return interpolate_poses(stamps, poses_t_ns, poses_T, clamp=clamp) @ T_lidar_cam
