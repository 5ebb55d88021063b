"""Aligns a second pose source (COLMAP's reconstruction of a session's images) to LiDAR poses.

COLMAP's text model ``images.txt`` holds two lines per registered image: ``IMAGE_ID QW QX QY QZ
TX TY TZ CAMERA_ID NAME``, the world-to-camera rotation (unit quaternion, w first) and
translation, then the image's 2D points (possibly an empty line); ``#`` lines are comments. The
binary model ``images.bin`` (COLMAP's default output) holds the same fields. Run
on a session's ``images/`` folder, its image names are the session's ``cam<id>-<stamp>.jpg``, so
each COLMAP camera is paired by name with the LiDAR-derived pose of the same image:
``T_world_lidar(stamp + offset) @ T_lidar_cam`` (:func:`navlab.campus.poses.camera_poses`).
Kabsch / Umeyama on the camera centres then gives the similarity (structure from motion is up
to scale) taking the COLMAP frame into the LiDAR world, and its RMS error in metres.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from navlab.campus.kabsch import KabschFit, kabsch
from navlab.campus.poses import camera_poses
from navlab.campus.sync import apply_offset, load_offsets, session_images
from navlab.storage.atomic import atomic_write_json

ALIGNMENT = "alignment.json"
IMAGE_FIELDS = "IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME"
UNIT_QUATERNION_ATOL = 1e-3  # COLMAP writes normalised quaternions to ~1e-6
UNMATCHED_EXAMPLES = 5


def _camera_pose(q_wxyz: np.ndarray, t_cw: np.ndarray, where: str) -> np.ndarray:
    """T_world_cam from COLMAP's world-to-camera quaternion (w first) and translation."""
    if not (np.all(np.isfinite(q_wxyz)) and np.all(np.isfinite(t_cw))):
        raise ValueError(f"{where}: quaternion or translation is not finite")
    if abs(np.linalg.norm(q_wxyz) - 1.0) > UNIT_QUATERNION_ATOL:
        raise ValueError(f"{where}: quaternion norm {np.linalg.norm(q_wxyz):.6g}, expected 1")
    R_cw = Rotation.from_quat(np.r_[q_wxyz[1:], q_wxyz[0]]).as_matrix()  # scipy: x y z w
    T = np.eye(4)
    # Invert world-to-camera: R_wc = R_cw^T, camera centre = -R_cw^T t_cw.
    T[:3, :3], T[:3, 3] = R_cw.T, -R_cw.T @ t_cw
    return T


def _text_images(path: Path) -> Iterator[tuple[str, np.ndarray, np.ndarray, str]]:
    """(NAME, q_wxyz, t_cw, where) of each image of a text ``images.txt``."""
    lines = path.read_text().splitlines()
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        i += 1
        if not line or line.startswith("#"):
            continue
        where = f"{path}:{i}"
        fields = line.split(maxsplit=9)
        if len(fields) != 10:
            raise ValueError(f"{where}: expected '{IMAGE_FIELDS}', got {len(fields)} fields")
        try:
            q_wxyz = np.array(fields[1:5], dtype=np.float64)
            t_cw = np.array(fields[5:8], dtype=np.float64)
        except ValueError:
            raise ValueError(
                f"{where}: QW QX QY QZ TX TY TZ must be numbers, got {fields[1:8]}"
            ) from None
        yield fields[9].strip(), q_wxyz, t_cw, where
        i += 1  # the POINTS2D line, which may be empty, belongs to this image


def _binary_images(path: Path) -> Iterator[tuple[str, np.ndarray, np.ndarray, str]]:
    """(NAME, q_wxyz, t_cw, where) of each image of a binary ``images.bin`` (little-endian:
    uint64 count; per image int32 IMAGE_ID, 7 doubles QW..TZ, int32 CAMERA_ID, the NUL-terminated
    NAME, uint64 point count and 24 bytes per 2D point)."""
    data = path.read_bytes()
    end = len(data)

    def need(at: int, size: int, what: str) -> None:
        if at + size > end:
            raise ValueError(f"{path}: truncated at byte {at} ({what})")

    need(0, 8, "image count")
    (count,) = struct.unpack_from("<Q", data, 0)
    at = 8
    for k in range(count):
        where = f"{path}: image {k} (byte {at})"
        need(at, 64, "image header")
        _, qw, qx, qy, qz, tx, ty, tz, _ = struct.unpack_from("<i7di", data, at)
        at += 64
        nul = data.find(b"\x00", at)
        if nul < 0:
            raise ValueError(f"{where}: truncated image name")
        try:
            name = data[at:nul].decode()
        except UnicodeDecodeError:
            raise ValueError(f"{where}: image name is not UTF-8") from None
        at = nul + 1
        need(at, 8, "2D point count")
        (points,) = struct.unpack_from("<Q", data, at)
        at += 8
        need(at, 24 * points, f"{points} 2D points")
        at += 24 * points
        yield name, np.array([qw, qx, qy, qz]), np.array([tx, ty, tz]), where
    if at != end:
        raise ValueError(f"{path}: {end - at} bytes after the last of {count} images")


def read_colmap_images(path: str | Path) -> dict[str, np.ndarray]:
    """Reads a COLMAP model's images (``images.txt``, or ``images.bin`` by its suffix) as image
    name -> camera pose.

    Args:
        path: the ``images.txt`` or ``images.bin`` file.

    Returns:
        NAME (as written, possibly with folders) -> (4, 4) float64 T_world_cam (camera to the
        COLMAP world), the inverse of the file's world-to-camera pose.

    Raises:
        ValueError: naming the file and line (text) or image (binary) of a malformed image, a
            truncated binary file, or a repeated name.
    """
    path = Path(path)
    images = _binary_images(path) if path.suffix == ".bin" else _text_images(path)
    poses: dict[str, np.ndarray] = {}
    for name, q_wxyz, t_cw, where in images:
        T = _camera_pose(q_wxyz, t_cw, where)
        if name in poses:
            raise ValueError(f"{where}: image {name!r} appears twice")
        poses[name] = T
    return poses


@dataclass(frozen=True)
class SessionAlignment:
    """Result of :func:`align_session`: LiDAR world ~ ``fit.s * fit.R @ COLMAP world + fit.t``."""

    fit: KabschFit
    pairs: int  # COLMAP images paired with a LiDAR-derived camera pose
    unmatched: int  # COLMAP names that are no image of the session
    unmatched_examples: tuple[str, ...]  # the first few of them
    no_pose: int  # session images with no LiDAR pose within max_dt_s of their stamp
    rotation_rms_deg: float  # orientation residual of the aligned cameras
    path: Path  # the alignment.json written

    @property
    def rms(self) -> float:
        """RMS camera-centre error after alignment, metres."""
        return self.fit.rms

    def to_json(self) -> dict[str, Any]:
        """What ``alignment.json`` holds."""
        return {
            "R": self.fit.R.tolist(),
            "t": self.fit.t.tolist(),
            "s": self.fit.s,
            "rms": self.fit.rms,
            "rotation_rms_deg": self.rotation_rms_deg,
            "pairs": self.pairs,
            "unmatched": self.unmatched,
            "unmatched_examples": list(self.unmatched_examples),
            "no_pose": self.no_pose,
        }


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (run navlab-data data=campus_ingest first)")
    return json.loads(path.read_text())


def align_session(
    session: str | Path,
    colmap_images: str | Path,
    *,
    scale: bool = True,
    max_dt_s: float = 0.05,
) -> SessionAlignment:
    """Aligns COLMAP's cameras to the session's LiDAR-derived camera poses and writes the fit.

    A COLMAP image is paired with the session image of the same file name (folders in NAME
    ignored); its LiDAR-derived pose is interpolated at the image's stamp on the LiDAR clock
    (``sync.json`` applied), and kept only when a LiDAR pose lies within ``max_dt_s`` of that
    stamp, so no pair rests on interpolation across an odometry gap or past the trajectory.

    Args:
        session: an ingested session with ``sync.json``.
        colmap_images: COLMAP's ``images.txt`` or ``images.bin`` for the session's images.
        scale: estimate a uniform scale (monocular structure from motion is up to scale).
        max_dt_s: largest gap (seconds) from an image's stamp to the nearest LiDAR pose.

    Returns:
        The alignment, also written atomically to ``<session>/alignment.json``.

    Raises:
        ValueError: a malformed ``images.txt`` (file and line), a camera missing from
            ``extrinsics.json`` or ``sync.json``, or fewer than 3 pairs.
    """
    session = Path(session)
    colmap = read_colmap_images(colmap_images)
    files = {
        path.name: (cam, stamp) for cam, v in session_images(session).items() for stamp, path in v
    }
    offsets = load_offsets(session)
    extrinsics = _read_json(session / "extrinsics.json")
    poses = np.load(session / "poses.npz")
    pose_t = poses["t_ns"]

    per_camera: dict[int, list[tuple[int, np.ndarray]]] = {}
    unmatched = []
    for name, T in colmap.items():
        base = Path(name).name
        if base in files:
            cam, stamp = files[base]
            per_camera.setdefault(cam, []).append((stamp, T))
        else:
            unmatched.append(name)

    src, dst, no_pose = [], [], 0
    for cam, items in sorted(per_camera.items()):
        for key, present in (
            ("sync.json", cam in offsets),
            ("extrinsics.json", str(cam) in extrinsics),
        ):
            if not present:
                raise ValueError(f"{session / key}: no entry for camera {cam}")
        stamps = np.array([s for s, _ in items], np.int64)
        synced = apply_offset(stamps, offsets[cam])
        hi = np.clip(np.searchsorted(pose_t, synced), 1, len(pose_t) - 1)
        gap = np.minimum(np.abs(pose_t[hi - 1] - synced), np.abs(pose_t[hi] - synced))
        inside = (synced >= pose_t[0]) & (synced <= pose_t[-1])
        ok = inside & (gap <= round(max_dt_s * 1e9))
        no_pose += int((~ok).sum())
        if not ok.any():
            continue
        lidar = camera_poses(
            stamps[ok],
            offsets[cam],
            pose_t,
            poses["T"],
            np.asarray(extrinsics[str(cam)], np.float64),
        )
        src += [T for (_, T), keep in zip(items, ok, strict=True) if keep]
        dst += list(lidar)
    if len(src) < 3:
        raise ValueError(
            f"{colmap_images}: only {len(src)} images pair with a LiDAR pose within "
            f"max_dt_s={max_dt_s} s ({len(colmap)} images, {len(unmatched)} not in "
            f"{session / 'images'}, {no_pose} without a pose); need at least 3"
        )
    src_T, dst_T = np.stack(src), np.stack(dst)  # (P, 4, 4) each
    fit = kabsch(src_T[:, :3, 3], dst_T[:, :3, 3], scale=scale)
    # The aligned COLMAP orientation R @ R_colmap should equal the LiDAR-derived one.
    residual = Rotation.from_matrix(np.swapaxes(dst_T[:, :3, :3], 1, 2) @ fit.R @ src_T[:, :3, :3])
    rotation_rms_deg = float(np.degrees(np.sqrt(np.mean(residual.magnitude() ** 2))))
    result = SessionAlignment(
        fit=fit,
        pairs=len(src),
        unmatched=len(unmatched),
        unmatched_examples=tuple(unmatched[:UNMATCHED_EXAMPLES]),
        no_pose=no_pose,
        rotation_rms_deg=rotation_rms_deg,
        path=session / ALIGNMENT,
    )
    atomic_write_json(result.path, result.to_json())
    return result
