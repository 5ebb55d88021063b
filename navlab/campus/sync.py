"""Camera synchronisation by motion onset (thesis section 4.2.3).

Each camera runs on its own clock; camera 1 shares the LiDAR's. Every session starts with the robot
standing still, so the moment each camera's image starts to move marks one common instant on all
clocks. Shi-Tomasi corners found in the first frame are followed through the consecutive frames
with pyramidal Lucas-Kanade flow; the first frame whose median feature displacement from the first
frame exceeds a threshold is that camera's start. Aligning every start to camera 1's gives
per-camera offsets (seconds) with ``camera clock + offset = LiDAR clock``, written to
``<session>/sync.json``.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from navlab.storage.atomic import atomic_write_json

IMAGE_NAME = re.compile(r"^cam(\d+)-(\d+)\.jpg$")
REFERENCE_CAMERA = 1


def _gray(image: np.ndarray, stamp_ns: int, camera: object) -> np.ndarray:
    if image is None or image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(
            f"camera {camera}: frame {stamp_ns} must be a uint8 (H, W) or (H, W, C) image, got "
            f"{None if image is None else (image.dtype, image.shape)}"
        )
    if image.ndim == 2:
        return image
    if image.shape[2] == 1:
        return image[:, :, 0]
    return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY)


def motion_start(
    frames: Iterable[tuple[int, np.ndarray]],
    *,
    camera: object = "?",
    max_corners: int = 200,
    quality: float = 0.01,
    min_distance: int = 7,
    threshold_px: float = 1.0,
    min_tracked: int = 10,
    win_size: int = 21,
    max_level: int = 3,
    fb_max_px: float = 1.0,
    percentile: float = 50.0,
) -> int:
    """Returns the stamp of the first frame in which the camera's image has moved.

    Each frame's flow is computed from the anchor frame (the first one) to the current frame,
    starting from every corner's last good position, rather than chained frame to frame: chained
    tracks drift with sensor noise, and a passer-by sweeping across a still view drags or kills
    every track it covers, which reads as motion. Anchored, a covered corner merely fails for the
    frames it is hidden (Lucas-Kanade must agree both ways, within ``fb_max_px``) and counts again
    once visible. The displacement of a frame is a percentile (by default the median) over the
    corners found in it, so objects moving over less of the view than that do not trigger a
    start. When fewer than
    ``min_tracked`` corners are found, the current frame becomes the anchor with freshly detected
    corners, offset by the median displacement so far so that "moved since the first frame"
    keeps its meaning.

    Args:
        frames: (stamp_ns, image) in increasing stamp order; images uint8 grey or BGR(A), all the
            same size. Consumed lazily and only up to the start frame.
        camera: the camera's name or id, for error messages.
        max_corners: most Shi-Tomasi corners to detect (cv2.goodFeaturesToTrack).
        quality: corner quality level relative to the best corner.
        min_distance: minimum distance between corners, pixels.
        threshold_px: displacement (pixels, at ``percentile``) above which the camera is moving.
        min_tracked: re-detect corners when fewer tracks than this survive.
        win_size: Lucas-Kanade window side, pixels.
        max_level: Lucas-Kanade pyramid levels above the full image.
        fb_max_px: largest forward-backward disagreement (pixels) for a track to survive.
        percentile: the percentile of the corners' displacements compared with
            ``threshold_px``; 50, the median, ignores anything moving over less than half the
            corners (passers-by). A camera looking along the motion sees little flow on most of
            its corners, so with the median its start lags a sideways camera's: on the synthetic
            5-camera rig (160x120, 1 m/s from rest) the median at 1 px put the forward camera
            0.2-0.5 s late.

    Returns:
        The stamp (ns) of the first frame whose displacement exceeds ``threshold_px``.

    Raises:
        ValueError: on unordered stamps, bad or mismatched images, a first frame without corners,
            or when the image never moves.
    """
    lk = {
        "winSize": (win_size, win_size),
        "maxLevel": max_level,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
        "flags": cv2.OPTFLOW_USE_INITIAL_FLOW,
    }

    def detect(gray: np.ndarray) -> np.ndarray:
        found = cv2.goodFeaturesToTrack(gray, max_corners, quality, min_distance)
        return np.empty((0, 1, 2), np.float32) if found is None else found.astype(np.float32)

    it = iter(frames)
    try:
        prev_stamp, first = next(it)
    except StopIteration:
        raise ValueError(f"camera {camera}: no frames") from None
    anchor = _gray(first, prev_stamp, camera)
    ref = detect(anchor)  # (P, 1, 2) positions in the anchor frame
    if len(ref) < min_tracked:
        raise ValueError(
            f"camera {camera}: only {len(ref)} Shi-Tomasi corners in the first frame "
            f"{prev_stamp} (need {min_tracked}); is the image textureless?"
        )
    cur = ref.copy()  # (P, 1, 2) last good position of each corner
    base = np.zeros(2, np.float32)  # displacement of the anchor frame from the first frame
    n_frames = 1
    for stamp, image in it:
        stamp = int(stamp)
        if stamp <= prev_stamp:
            raise ValueError(
                f"camera {camera}: stamps must increase, got {stamp} after {prev_stamp}"
            )
        gray = _gray(image, stamp, camera)
        if gray.shape != anchor.shape:
            raise ValueError(
                f"camera {camera}: frame {stamp} is {gray.shape}, the first frame {anchor.shape}"
            )
        n_frames += 1
        disp = np.empty((0, 2), np.float32)
        if len(ref):  # OpenCV rejects an empty point set
            nxt, ok, _ = cv2.calcOpticalFlowPyrLK(anchor, gray, ref, cur.copy(), **lk)
            back, ok_back, _ = cv2.calcOpticalFlowPyrLK(gray, anchor, nxt, ref.copy(), **lk)
            fb = np.linalg.norm((back - ref).reshape(-1, 2), axis=1)
            valid = (ok.ravel() == 1) & (ok_back.ravel() == 1) & (fb <= fb_max_px)
            cur[valid] = nxt[valid]
            disp = (nxt[valid] - ref[valid]).reshape(-1, 2) + base
        if len(disp) and np.percentile(np.linalg.norm(disp, axis=1), percentile) > threshold_px:
            return stamp
        if len(disp) < min_tracked:
            # Too little of the anchor frame is still visible: anchor on this frame instead.
            if len(disp):
                base = np.median(disp, axis=0).astype(np.float32)
            anchor, ref = gray, detect(gray)
            cur = ref.copy()
        prev_stamp = stamp
    raise ValueError(
        f"camera {camera}: no motion above {threshold_px} px in {n_frames} frames; "
        "the robot never started moving, or the camera saw no texture"
    )


def camera_offsets(
    starts: Mapping[int, int], reference: int = REFERENCE_CAMERA
) -> dict[int, float]:
    """Offsets (seconds) that align every camera's motion start to the reference camera's.

    Args:
        starts: camera id -> motion start stamp (ns) on that camera's clock.
        reference: the camera whose clock is the LiDAR's.

    Returns:
        camera id -> ``start_reference - start_camera`` in seconds (0.0 for the reference), so
        that ``camera stamp + offset`` is on the reference clock.
    """
    if reference not in starts:
        raise ValueError(f"reference camera {reference} has no start; got cameras {sorted(starts)}")
    ref = int(starts[reference])
    return {int(k): (ref - int(v)) / 1e9 for k, v in sorted(starts.items())}


def apply_offset(stamp_ns: int | np.ndarray, offset_s: float) -> int | np.ndarray:
    """Moves camera-clock stamps (ns) onto the LiDAR clock: ``stamp + offset``, kept int64 ns."""
    shift = round(offset_s * 1e9)
    if np.ndim(stamp_ns) == 0:
        return int(stamp_ns) + shift
    return np.asarray(stamp_ns, dtype=np.int64) + np.int64(shift)


def session_images(session_dir: str | Path) -> dict[int, list[tuple[int, Path]]]:
    """Lists ``<session>/images/cam<id>-<stamp_ns>.jpg`` per camera id, in stamp order.

    Names that do not follow the pattern (such as a writer's temporary files) are skipped.
    """
    images = Path(session_dir) / "images"
    if not images.is_dir():
        raise FileNotFoundError(f"{images}: no images directory in the session")
    found: dict[int, list[tuple[int, Path]]] = {}
    for path in images.iterdir():
        m = IMAGE_NAME.match(path.name)
        if m:
            found.setdefault(int(m.group(1)), []).append((int(m.group(2)), path))
    return {cam: sorted(v) for cam, v in sorted(found.items())}


def _read_frames(files: list[tuple[int, Path]]) -> Iterator[tuple[int, np.ndarray]]:
    for stamp, path in files:
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise ValueError(f"{path}: cannot decode the image")
        yield stamp, image


def estimate_offsets(
    session_dir: str | Path,
    *,
    cameras: Iterable[int] | None = None,
    reference: int = REFERENCE_CAMERA,
    **motion_kwargs: Any,
) -> dict[int, float]:
    """Estimates every camera's clock offset in a session and writes ``<session>/sync.json``.

    Images are decoded one at a time and only until each camera's motion start.

    Args:
        session_dir: the session directory (``images/cam<id>-<stamp_ns>.jpg``).
        cameras: camera ids to synchronise; all cameras with images when None. The reference
            camera is always included.
        reference: the camera that shares the LiDAR's clock.
        **motion_kwargs: passed to :func:`motion_start` (threshold_px, max_corners, ...).

    Returns:
        camera id -> offset in seconds (camera stamp + offset = LiDAR clock), as written.
    """
    session_dir = Path(session_dir)
    images = session_images(session_dir)
    wanted = sorted(set(images) if cameras is None else {int(c) for c in cameras} | {reference})
    missing = [c for c in wanted if c not in images]
    if missing:
        raise ValueError(
            f"{session_dir / 'images'}: no images for camera(s) {missing}; found {sorted(images)}"
        )
    starts = {
        cam: motion_start(_read_frames(images[cam]), camera=cam, **motion_kwargs) for cam in wanted
    }
    offsets = camera_offsets(starts, reference)
    atomic_write_json(session_dir / "sync.json", {str(k): v for k, v in offsets.items()})
    return offsets


def load_offsets(session_dir: str | Path) -> dict[int, float]:
    """Reads ``<session>/sync.json`` as camera id -> offset in seconds."""
    path = Path(session_dir) / "sync.json"
    try:
        raw = json.loads(path.read_text())
        return {int(k): float(v) for k, v in raw.items()}
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing; run camera synchronisation first") from None
    except (ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"{path}: expected {{camera id: offset seconds}}, {e}") from None
