"""ROS bags (ROS1 ``.bag``, ROS2 sqlite3 or MCAP) to a campus session directory.

:func:`ingest` streams the bags with ``rosbags`` (no ROS install), one message at a time, and
writes the session layout of the campus contract::

    <session>/manifest.json          complete: true only once everything else is written
    <session>/images/cam<id>-<stamp_ns>.jpg
    <session>/scans/<stamp_ns>.npy   (N, 4) float32 x y z intensity, LiDAR frame
    <session>/poses.npz              t_ns (M,) int64, T (M, 4, 4) float64, sorted by time
    <session>/camera_info.json       {id: {"K", "width", "height", "frame_id"}}
    <session>/extrinsics.json        {id: T_lidar_cam as a 4x4 list}

Stamps are the messages' header stamps. ``poses.npz`` holds the odometry (or pose topic) poses
as the topic reports them: ``T_world_<child frame>``, the frame named in the manifest's
``pose_frame`` (the synthetic bags' odometry is the LiDAR's, as LiDAR odometry reports it).

Per-message files (images, scans) are written in place, without a per-file fsync (which would
cost about as much as the JPEG encode); the manifest guards them instead: it says
``complete: false`` from the first file on, the data is flushed to disk before it says
``complete: true``, and a re-run over an incomplete session starts it over. The JSON files and
``poses.npz`` are written atomically, ``poses.npz`` with fixed zip timestamps so that the same
bags give the same bytes.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import shutil
import zipfile
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from rosbags.highlevel import AnyReader
from tqdm import tqdm

from navlab.storage.atomic import atomic_open, atomic_write_json

FORMAT = "navlab.campus/1"
MANIFEST = "manifest.json"
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
POSE_TYPES = (
    "nav_msgs/msg/Odometry",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)
INFO_TYPE = "sensor_msgs/msg/CameraInfo"
# raw encodings: channels, and the conversion to what cv2.imencode takes (None: as is)
_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "mono8": (1, None),
    "bgr8": (3, None),
    "rgb8": (3, cv2.COLOR_RGB2BGR),
    "bgra8": (4, cv2.COLOR_BGRA2BGR),
    "rgba8": (4, cv2.COLOR_RGBA2BGR),
}
# sensor_msgs/PointField datatypes
_FIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_JPEG_MAGIC = b"\xff\xd8\xff"


class IngestError(ValueError):
    """Bad input to :func:`ingest`; the message names the bag and topic."""


def stamp_ns(msg: Any) -> int:
    """The header stamp of a message in nanoseconds."""
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def image_payload(msg: Any) -> bytes | RawPixels:
    """What a sensor_msgs Image or CompressedImage becomes before the JPEG encode: a
    CompressedImage's bytes, or a raw Image's :class:`RawPixels` (a view into the message,
    whose buffer nothing reuses, so the encode may run later on another thread).

    Raises:
        ValueError: an unknown raw encoding or too few bytes.
    """
    if hasattr(msg, "format"):  # CompressedImage
        return msg.data.tobytes() if isinstance(msg.data, np.ndarray) else bytes(msg.data)
    return raw_pixels(msg)


def encode_jpeg(payload: bytes | RawPixels, quality: int = 95) -> bytes:
    """JPEG bytes of an :func:`image_payload`.

    Compressed bytes that already hold a JPEG are kept byte for byte; other compressed bytes
    (PNG, ...) are decoded (alpha dropped) and re-encoded, as are raw pixels (made BGR).

    Raises:
        ValueError: the compressed bytes cannot be decoded.
    """
    if isinstance(payload, RawPixels):
        image = payload.bgr()
    elif payload[:3] == _JPEG_MAGIC:
        return payload
    else:
        image = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ValueError("cannot decode the CompressedImage (neither JPEG nor an image)")
        if image.ndim == 3 and image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("cv2.imencode failed")
    return buf.tobytes()


def image_to_jpeg(msg: Any, quality: int = 95) -> bytes:
    """JPEG bytes of a sensor_msgs Image or CompressedImage (:func:`image_payload`, then
    :func:`encode_jpeg`)."""
    return encode_jpeg(image_payload(msg), quality)


class _Writers:
    """Runs file writes (JPEG encodes, scan conversions) on worker threads (cv2 and file I/O
    release the GIL), so they overlap the bag read; at most ``2 * workers`` wait, which bounds
    memory. A worker's error is raised by :meth:`submit` or :meth:`close` as an
    :class:`IngestError` naming its bag and topic.
    """

    def __init__(self, workers: int) -> None:
        self.limit = 2 * workers
        self.pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="ingest-write")
        self.pending: deque[tuple[Future, str]] = deque()

    def _wait_oldest(self) -> None:
        future, where = self.pending.popleft()
        err = future.exception()
        if err is not None:
            raise IngestError(f"{where}: {type(err).__name__}: {err}") from err

    def submit(self, where: str, write: Callable[..., None], *args: Any) -> None:
        """Queues ``write(*args)``; ``where`` (bag and topic) names it in errors."""
        while len(self.pending) >= self.limit:
            self._wait_oldest()
        self.pending.append((self.pool.submit(write, *args), where))

    def close(self) -> None:
        """Waits for every queued write; raises the first error."""
        try:
            while self.pending:
                self._wait_oldest()
        finally:
            self.pool.shutdown(wait=True, cancel_futures=True)


def _write_jpeg(path: Path, payload: bytes | RawPixels, quality: int) -> None:
    path.write_bytes(encode_jpeg(payload, quality))


def _write_scan(path: Path, msg: Any) -> None:
    points = cloud_to_array(msg)
    with open(path, "wb") as f:
        np.save(f, points)


class RawPixels(NamedTuple):
    """A raw Image's pixels as they lie in the message (a view), and the cv2.cvtColor code that
    makes them BGR (None: they are BGR or grey already)."""

    pixels: np.ndarray
    conversion: int | None

    def bgr(self) -> np.ndarray:
        """(H, W) grey or (H, W, 3) BGR uint8, ready for cv2.imencode."""
        if self.conversion is not None:
            return cv2.cvtColor(self.pixels, self.conversion)
        return self.pixels[..., 0] if self.pixels.shape[2] == 1 else self.pixels


def raw_pixels(msg: Any) -> RawPixels:
    """The pixels of a sensor_msgs Image (honouring the row ``step``) without copying them.

    Raises:
        ValueError: an unknown encoding, or a step or size that does not fit the image.
    """
    if msg.encoding not in _ENCODINGS:
        raise ValueError(
            f"unknown image encoding {msg.encoding!r}; expected one of {sorted(_ENCODINGS)}"
        )
    channels, conversion = _ENCODINGS[msg.encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * channels or data.size < h * step:
        raise ValueError(
            f"image of {w}x{h} {msg.encoding} needs step >= {w * channels} and {h * step} bytes, "
            f"got step {step} and {data.size} bytes"
        )
    image = data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    return RawPixels(image, conversion)


def raw_image(msg: Any) -> np.ndarray:
    """A sensor_msgs Image as (H, W) grey or (H, W, 3) BGR uint8, ready for cv2.imencode."""
    return raw_pixels(msg).bgr()


def cloud_to_array(msg: Any) -> np.ndarray:
    """A sensor_msgs PointCloud2 as (N, 4) float32 x, y, z, intensity.

    Field offsets, datatypes, ``point_step``, ``row_step`` (organised clouds) and
    ``is_bigendian`` are honoured; a cloud without an ``intensity`` field gets zeros, and points
    with a non-finite coordinate (no return) are dropped.

    Args:
        msg: the deserialised message.

    Returns:
        (N, 4) float32.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in "xyz" if n not in fields]
    if missing:
        raise ValueError(f"PointCloud2 lacks fields {missing}; it has {sorted(fields)}")
    names = [n for n in ("x", "y", "z", "intensity") if n in fields]
    step = int(msg.point_step)
    formats = []
    for n in names:
        f = fields[n]
        if f.datatype not in _FIELD_DTYPES:
            raise ValueError(f"PointCloud2 field {n!r} has unknown datatype {f.datatype}")
        dtype = np.dtype(_FIELD_DTYPES[f.datatype]).newbyteorder(">" if msg.is_bigendian else "<")
        if f.offset + dtype.itemsize > step:
            raise ValueError(
                f"PointCloud2 field {n!r} at offset {f.offset} overruns point_step {step}"
            )
        formats.append(dtype)
    record = np.dtype(
        {
            "names": names,
            "formats": formats,
            "offsets": [fields[n].offset for n in names],
            "itemsize": step,
        }
    )
    h, w, row = int(msg.height), int(msg.width), int(msg.row_step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if row < w * step or data.size < h * row:
        raise ValueError(
            f"PointCloud2 of {w}x{h} points of {step} bytes needs row_step >= {w * step} and "
            f"{h * row} bytes, got row_step {row} and {data.size} bytes"
        )
    rows = data[: h * row].reshape(h, row)[:, : w * step]
    points = np.ascontiguousarray(rows).view(record).reshape(-1)
    out = np.zeros((len(points), 4), dtype=np.float32)
    for i, n in enumerate(names):
        out[:, i] = points[n]
    return out[np.isfinite(out[:, :3]).all(axis=1)]


def pose_matrix(msg: Any) -> np.ndarray:
    """(4, 4) T of an Odometry, PoseStamped or PoseWithCovarianceStamped message."""
    pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
    q = [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
    # math, not numpy: a BLAS call per message costs ~0.2 ms while the encoder threads run
    norm = math.hypot(*q)
    if not norm > 0 or not math.isfinite(norm):
        raise ValueError(f"pose has an invalid orientation quaternion {q}")
    x, y, z, w = (float(v) / norm for v in q)
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = pose.position.x, pose.position.y, pose.position.z
    return T


def _camera_info(msg: Any) -> dict[str, Any]:
    K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=np.float64).reshape(3, 3)
    return {
        "K": K.tolist(),
        "width": int(msg.width),
        "height": int(msg.height),
        "frame_id": str(msg.header.frame_id),
    }


def _check_extrinsics(extrinsics: Mapping[int, Any], cameras: Mapping[int, str]) -> dict:
    """``extrinsics.json``'s content: each camera's T_lidar_cam, checked to be rigid."""
    out = {}
    for key, T in extrinsics.items():
        cam, T = int(key), np.asarray(T, dtype=np.float64)
        if cam not in cameras:
            raise IngestError(
                f"extrinsics: camera {cam} is not one of the cameras {sorted(cameras)}"
            )
        R = T[:3, :3] if T.shape == (4, 4) else None
        if (
            R is None
            or not np.isfinite(T).all()
            or not np.allclose(T[3], [0, 0, 0, 1])
            or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
            or not np.linalg.det(R) > 0
        ):
            raise IngestError(
                f"extrinsics[{cam}]: expected a 4x4 rigid transform T_lidar_cam (rotation, "
                f"translation, last row 0 0 0 1), got {T.tolist()}"
            )
        out[str(cam)] = T.tolist()
    return out


def _write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """An uncompressed ``.npz`` (np.load reads it) with fixed zip timestamps, atomically."""
    with atomic_open(path, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_STORED) as z:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            z.writestr(
                zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0)), buf.getvalue()
            )


def _open_reader(bag: Path) -> AnyReader:
    try:
        reader = AnyReader([bag])
        reader.open()
    except Exception as err:  # rosbags raises several types for unreadable bags
        raise IngestError(f"{bag}: cannot open the bag ({type(err).__name__}: {err})") from err
    return reader


def _topics(readers: Mapping[Path, AnyReader]) -> dict[Path, dict[str, tuple[str, int]]]:
    """{bag: {topic: (msgtype, count)}}, from the bags' indexes."""
    return {
        bag: {t: (i.msgtype or "?", i.msgcount) for t, i in reader.topics.items()}
        for bag, reader in readers.items()
    }


def _check_topics(
    found: dict[Path, dict[str, tuple[str, int]]], wanted: dict[str, tuple[str, tuple[str, ...]]]
) -> None:
    """Each wanted topic (role, allowed types) must be in some bag with an allowed type."""
    names = ", ".join(str(b) for b in found)
    for topic, (role, types) in wanted.items():
        where = [(bag, topics[topic][0]) for bag, topics in found.items() if topic in topics]
        if not where:
            have = sorted({t for topics in found.values() for t in topics})
            raise IngestError(
                f"{names}: no topic {topic!r} ({role}); the bag(s) contain {', '.join(have)}"
            )
        for bag, msgtype in where:
            if msgtype not in types:
                raise IngestError(
                    f"{bag}: topic {topic!r} ({role}) has type {msgtype}; expected one of {types}"
                )


def _prepare(out: Path, source: dict[str, Any], overwrite: bool) -> bool:
    """Empties ``out`` for a new session; False when it already holds this complete session."""
    if out.exists():
        manifest_path = out / MANIFEST
        manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else None
        if manifest is None or manifest.get("format") != FORMAT:
            if any(out.iterdir()):
                raise IngestError(
                    f"{out}: not empty and not a campus session ({MANIFEST} with format "
                    f"{FORMAT!r} missing); choose another directory"
                )
        elif manifest.get("complete") and not overwrite:
            if manifest.get("source") == source:
                return False
            raise IngestError(
                f"{out}: holds a complete session of other bags or settings; pass "
                f"overwrite=True or choose another directory"
            )
        shutil.rmtree(out)  # an incomplete (or overwritten) session starts over
    (out / "images").mkdir(parents=True)
    (out / "scans").mkdir()
    return True


def ingest(
    bags: Sequence[str | Path],
    out: str | Path,
    *,
    cameras: Mapping[int, str],
    lidar: str,
    odometry: str,
    camera_info: Mapping[int, str] | None = None,
    extrinsics: Mapping[int, Any] | None = None,
    jpeg_quality: int = 95,
    workers: int = 2,
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Streams ROS bags into a campus session directory (layout: module docstring).

    The bags may be ROS1 ``.bag`` files, ROS2 bag directories, or ``.db3``/``.mcap`` files,
    mixed; each is read in turn, one message at a time, so memory does not grow with the bags
    (only the poses are kept until the end). Every configured topic must occur in some bag.

    Args:
        bags: the bags of one session.
        out: the session directory. An incomplete session there is started over; a complete one
            from the same bags and settings is returned as it is.
        cameras: camera id (1 = the camera on the LiDAR's clock) -> Image or CompressedImage
            topic.
        lidar: PointCloud2 topic.
        odometry: Odometry, PoseStamped or PoseWithCovarianceStamped topic.
        camera_info: camera id -> CameraInfo topic (the first message of each is kept).
        extrinsics: camera id -> T_lidar_cam (4x4), copied to ``extrinsics.json``.
        jpeg_quality: quality of the JPEGs encoded from raw images.
        workers: threads encoding and writing images while the bags are read (the output does
            not depend on it).
        progress: show a progress bar over the messages.
        overwrite: replace a complete session made from other bags or settings.

    Returns:
        The session directory.

    Raises:
        IngestError: a bag is unreadable or truncated, a topic is missing or of the wrong type,
            or a message cannot be converted (unknown image encoding, bad point cloud); the
            message names the bag and topic.
    """
    cams = {int(k): str(v) for k, v in cameras.items()}
    infos = {int(k): str(v) for k, v in (camera_info or {}).items()}
    if not cams or min(cams) < 1:
        raise IngestError(f"cameras: expected {{id >= 1: topic}}, got {dict(cameras)}")
    if set(infos) - set(cams):
        raise IngestError(
            f"camera_info: cameras {sorted(set(infos) - set(cams))} are not in cameras"
        )
    if not 1 <= jpeg_quality <= 100:
        raise IngestError(f"jpeg_quality: expected 1..100, got {jpeg_quality}")
    if workers < 1:
        raise IngestError(f"workers: expected >= 1, got {workers}")
    ext_json = _check_extrinsics(extrinsics or {}, cams)
    wanted = {t: (f"cameras[{k}]", IMAGE_TYPES) for k, t in cams.items()}
    wanted |= {t: (f"camera_info[{k}]", (INFO_TYPE,)) for k, t in infos.items()}
    wanted[lidar] = ("lidar", (CLOUD_TYPE,))
    wanted[odometry] = ("odometry", POSE_TYPES)
    if len(wanted) != len(cams) + len(infos) + 2:
        raise IngestError("topics: every camera, camera_info, lidar and odometry topic must differ")
    paths = [Path(b) for b in bags]
    if not paths:
        raise IngestError("bags: expected at least one bag")
    # Each bag is opened once (rosbags parses its message definitions then) and read in turn.
    with contextlib.ExitStack() as stack:
        readers: dict[Path, AnyReader] = {}
        for bag in paths:
            readers[bag] = _open_reader(bag)
            stack.callback(readers[bag].close)
        found = _topics(readers)
        _check_topics(found, wanted)

        out = Path(out)
        source = {
            "bags": [str(p) for p in paths],
            "cameras": {str(k): v for k, v in cams.items()},
            "camera_info": {str(k): v for k, v in infos.items()},
            "lidar": lidar,
            "odometry": odometry,
            "extrinsics": ext_json,
            "jpeg_quality": int(jpeg_quality),
        }
        if not _prepare(out, source, overwrite):
            return out
        manifest: dict[str, Any] = {
            "format": FORMAT,
            "complete": False,
            "bags": [p.name for p in paths],
            "cameras": source["cameras"],
            "source": source,
        }
        atomic_write_json(out / MANIFEST, manifest)

        counts = {"images": dict.fromkeys(cams, 0), "scans": 0}
        pose_t: list[int] = []
        pose_T: list[np.ndarray] = []
        pose_frame: list[str] = []
        info_json: dict[str, dict[str, Any]] = {}
        images_dir, scans_dir = out / "images", out / "scans"

        writer = _Writers(workers)
        reading: list[Path] = []  # the bag being read, for the writer's errors

        def on_image(cam: int) -> Callable[[Any], None]:
            def handle(msg: Any) -> None:
                path = images_dir / f"cam{cam}-{stamp_ns(msg)}.jpg"
                where = f"{reading[-1]}: topic {cams[cam]!r}"
                writer.submit(where, _write_jpeg, path, image_payload(msg), jpeg_quality)
                counts["images"][cam] += 1

            return handle

        def on_info(cam: int) -> Callable[[Any], None]:
            def handle(msg: Any) -> None:
                info_json.setdefault(str(cam), _camera_info(msg))

            return handle

        def on_scan(msg: Any) -> None:
            path = scans_dir / f"{stamp_ns(msg)}.npy"
            writer.submit(f"{reading[-1]}: topic {lidar!r}", _write_scan, path, msg)
            counts["scans"] += 1

        def on_pose(msg: Any) -> None:
            pose_t.append(stamp_ns(msg))
            pose_T.append(pose_matrix(msg))
            if not pose_frame:
                pose_frame.append(getattr(msg, "child_frame_id", "") or "")

        handlers: dict[str, Callable[[Any], None]] = {t: on_image(k) for k, t in cams.items()}
        handlers |= {t: on_info(k) for k, t in infos.items()}
        handlers[lidar] = on_scan
        handlers[odometry] = on_pose
        total = sum(n for topics in found.values() for t, (_, n) in topics.items() if t in handlers)
        try:
            with tqdm(total=total, unit="msg", desc="ingest", disable=not progress) as bar:
                for bag in paths:
                    reading.append(bag)
                    _stream(bag, readers[bag], handlers, bar)
        finally:
            writer.close()

        missing = sorted(k for k in infos if str(k) not in info_json)
        if missing:
            raise IngestError(
                f"{', '.join(str(p) for p in paths)}: no CameraInfo message for cameras {missing} "
                f"(topics {[infos[k] for k in missing]})"
            )
        order = np.argsort(np.array(pose_t, dtype=np.int64), kind="stable")
        _write_npz(
            out / "poses.npz",
            {
                "t_ns": np.array(pose_t, dtype=np.int64)[order],
                "T": np.array(pose_T, dtype=np.float64).reshape(-1, 4, 4)[order],
            },
        )
        atomic_write_json(out / "camera_info.json", dict(sorted(info_json.items())))
        atomic_write_json(out / "extrinsics.json", ext_json)
        os.sync()  # the unsynced images and scans reach the disk before the session says complete
        manifest["counts"] = {
            "images": {str(k): v for k, v in counts["images"].items()},
            "scans": counts["scans"],
            "poses": len(pose_t),
        }
        manifest["pose_frame"] = pose_frame[0] if pose_frame else ""
        manifest["complete"] = True
        atomic_write_json(out / MANIFEST, manifest)
        return out


def _stream(
    bag: Path, reader: AnyReader, handlers: Mapping[str, Callable[[Any], None]], bar: tqdm
) -> None:
    """Feeds one bag's messages on the handled topics to their handlers."""
    try:
        conns = [c for c in reader.connections if c.topic in handlers]
        for conn, _, raw in reader.messages(connections=conns):
            try:
                handlers[conn.topic](reader.deserialize(raw, conn.msgtype))
            except IngestError:
                raise
            except Exception as err:
                raise IngestError(
                    f"{bag}: topic {conn.topic!r}: {type(err).__name__}: {err}"
                ) from err
            bar.update()
    except IngestError:
        raise
    except Exception as err:  # the reader failed: a truncated or corrupt bag
        raise IngestError(f"{bag}: cannot read the bag ({type(err).__name__}: {err})") from err
