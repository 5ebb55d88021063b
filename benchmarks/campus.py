"""Campus ingest throughput (GitHub issue 7): MB of bag per second through ``ingest`` (bag read,
message decode, JPEG and scan writes), beside OpenCV alone on the same images, and peak memory for
two bag lengths.

Synthetic ROS1 bags of :data:`CAMERAS` cameras at :data:`WIDTH` x :data:`HEIGHT`, 15 Hz, with the
LiDAR and odometry topics, are written once with raw (``sensor_msgs/Image`` rgb8) images, of two
lengths, and with compressed (JPEG ``CompressedImage``) ones. The OpenCV reference does only the
image work a converter cannot avoid, on the images of the same bag, in memory beforehand: for raw
images ``cv2.imwrite`` (JPEG encode + write) of each BGR array, for compressed ones
``cv2.imdecode`` + ``cv2.imwrite``. Ingest keeps a CompressedImage's JPEG bytes as they are, so
on compressed bags it has no decode/encode to do and may beat the reference. The issue asks
ingest to stay within 2x of the reference. Each bag also costs ingest a fixed start-up (rosbags
opening it and generating its deserialisers, ~50 ms here, once per bag), which the two raw
lengths separate from the per-message cost. Ingest encodes on :data:`WORKERS` threads while it
reads the bag (its default); the single-threaded ingest is timed too. OpenCV's own JPEG encode is
one thread.

Peak memory is the resident set high-water mark (``VmHWM``) of a fresh process that ingests
one bag, for the raw bag of :data:`SECONDS` and of :data:`LONG` times as many seconds, beside
that of a process that only imports the modules; bounded memory shows as the same peak for both
lengths.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
from rosbags.highlevel import AnyReader

from navlab.campus.ingest import ingest, raw_image
from navlab.campus.synthetic import SyntheticTruth, write_synthetic_session

CAMERAS = 3
WIDTH, HEIGHT = 640, 480
SECONDS = 2.0  # 90 images: ~14 s to render per bag, ~0.2 s to ingest
LONG = 4  # the long raw bag: 8 s, 360 images, 340 MB
STILL_S = 1.0
REPEATS = 5
JPEG_QUALITY = 95  # ingest's default
TARGET_RATIO = 2.0
WORKERS = 2  # ingest's default encoder threads

# A fresh interpreter's VmHWM is this ingest's peak alone (ru_maxrss is not: Linux keeps the
# forking parent's high-water mark across exec).
_CHILD = """
import re, sys
from navlab.campus.ingest import ingest
from navlab.campus.synthetic import SyntheticTruth
if sys.argv[1] != "imports":
    truth = SyntheticTruth.load(sys.argv[1])
    ingest([truth.bags["ros1"]], sys.argv[2], extrinsics=truth.T_lidar_cam, progress=False,
           **truth.topics)
print(re.search(r"VmHWM:\\s+(\\d+) kB", open("/proc/self/status").read()).group(1))
"""


def _bag(root: Path, name: str, seconds: float, image_format: str) -> SyntheticTruth:
    return write_synthetic_session(
        root / name,
        cameras=CAMERAS,
        seconds=seconds,
        still_s=STILL_S,
        width=WIDTH,
        height=HEIGHT,
        image_format=image_format,
        formats=("ros1",),
    )


def _images(truth: SyntheticTruth) -> list[Any]:
    """The bag's images as the reference starts from: BGR arrays (raw) or JPEG bytes."""
    topics = set(truth.topics["cameras"].values())
    out = []
    with AnyReader([Path(truth.bags["ros1"])]) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        for conn, _, data in reader.messages(connections=conns):
            msg = reader.deserialize(data, conn.msgtype)
            out.append(raw_image(msg) if truth.image_format == "raw" else msg.data.copy())
    return out


def _reference_s(images: list[Any], out: Path) -> float:
    """Seconds of the fastest of :data:`REPEATS` passes of OpenCV alone over the images."""
    out.mkdir()
    params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
    best = float("inf")
    for _ in range(REPEATS):
        t = time.perf_counter()
        for i, image in enumerate(images):
            if image.ndim == 1:  # JPEG bytes
                image = cv2.imdecode(image, cv2.IMREAD_COLOR)
            cv2.imwrite(str(out / f"{i}.jpg"), image, params)
        best = min(best, time.perf_counter() - t)
    return best


def _ingest_s(truth: SyntheticTruth, out: Path, workers: int) -> float:
    """Seconds of the fastest of :data:`REPEATS` ingests of the bag into a fresh session."""
    best = float("inf")
    for i in range(REPEATS):
        t = time.perf_counter()
        ingest(
            [truth.bags["ros1"]],
            out / f"session{i}",
            extrinsics=truth.T_lidar_cam,
            workers=workers,
            progress=False,
            **truth.topics,
        )
        best = min(best, time.perf_counter() - t)
    return best


def _peak_rss_mb(truth: SyntheticTruth | None, out: Path) -> float:
    """Peak resident set (VmHWM, MiB) of a fresh process ingesting the bag into ``out``; of one
    that only imports the modules when ``truth`` is None."""
    npz = "imports" if truth is None else str(Path(truth.bags["ros1"]).parent / "truth.npz")
    args = [sys.executable, "-c", _CHILD, npz, str(out)]
    done = subprocess.run(args, check=True, capture_output=True, text=True, env=os.environ)
    return int(done.stdout.split()[-1]) / 1024


def markdown_table(rows: dict[str, dict[str, Any]]) -> str:
    """Throughput rows as a Markdown table."""
    lines = [
        "| bag | MB | images | ingest MB/s | OpenCV alone MB/s | ingest / OpenCV time "
        "| one encoder thread / OpenCV time |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        lines.append(
            f"| {name} | {r['bag_mb']:.1f} | {r['images']} | {r['ingest_mb_per_s']:.1f} "
            f"| {r['opencv_mb_per_s']:.1f} | {r['time_ratio']:.2f} "
            f"| {r['one_worker_time_ratio']:.2f} |"
        )
    return "\n".join(lines)


def campus_ingest(tmp: Path) -> dict[str, Any]:
    """Measures ingest and the OpenCV reference on raw bags of two lengths and a compressed
    bag, and the peak memory of ingesting each raw bag."""
    bags = {  # name -> (seconds, image format)
        "raw": (SECONDS, "raw"),
        "raw_long": (LONG * SECONDS, "raw"),
        "compressed": (SECONDS, "compressed"),
    }
    throughput, memory = {}, {"imports_only_mb": _peak_rss_mb(None, tmp / "imports")}
    for name, (seconds, image_format) in bags.items():
        truth = _bag(tmp, name, seconds, image_format)
        bag_mb = Path(truth.bags["ros1"]).stat().st_size / 1e6
        images = _images(truth)
        ingest_s = _ingest_s(truth, tmp / f"{name}_sessions", WORKERS)
        serial_s = _ingest_s(truth, tmp / f"{name}_serial", 1)
        reference_s = _reference_s(images, tmp / f"{name}_opencv")
        throughput[name] = {
            "seconds": seconds,
            "bag_mb": bag_mb,
            "images": len(images),
            "ingest_s": ingest_s,
            "ingest_one_worker_s": serial_s,
            "opencv_s": reference_s,
            "ingest_mb_per_s": bag_mb / ingest_s,
            "opencv_mb_per_s": bag_mb / reference_s,
            "time_ratio": ingest_s / reference_s,
            "one_worker_time_ratio": serial_s / reference_s,
        }
        del images
        if image_format == "raw":
            memory[name] = {
                "seconds": seconds,
                "bag_mb": bag_mb,
                "peak_rss_mb": _peak_rss_mb(truth, tmp / f"{name}_memory"),
            }
    print(markdown_table(throughput))
    print(
        "peak RSS MB: imports only {:.0f}, {:.0f} MB bag {:.0f}, {:.0f} MB bag {:.0f}".format(
            memory["imports_only_mb"],
            memory["raw"]["bag_mb"],
            memory["raw"]["peak_rss_mb"],
            memory["raw_long"]["bag_mb"],
            memory["raw_long"]["peak_rss_mb"],
        )
    )
    return {
        "cameras": CAMERAS,
        "image_size": [WIDTH, HEIGHT],
        "repeats": REPEATS,
        "jpeg_quality": JPEG_QUALITY,
        "workers": WORKERS,
        "cpus": os.cpu_count(),
        "opencv_threads": cv2.getNumThreads(),
        "throughput": throughput,
        "target_time_ratio": TARGET_RATIO,
        "within_target": all(r["time_ratio"] <= TARGET_RATIO for r in throughput.values()),
        "memory": memory,
        "note": "MB/s counts the whole bag (images, scans, odometry, camera info); the OpenCV "
        "reference is timed on the images alone",
    }
