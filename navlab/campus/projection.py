"""2D label masks to 3D point labels (thesis 4.3.4, eq. 4.1) and the per-scan ``labels.json``.

Eq. 4.1: a world point X projects to pixel coordinates ``(u, v)`` with
``[u v 1]^T ~ K [R | t] [X 1]^T``, where ``[R | t] = inv(T_world_cam)[:3]`` maps world
coordinates into the OpenCV camera frame (x right, y down, z forward) and the depth is the camera
z. Pixels follow OpenCV's (and ROS ``camera_info``'s) convention: pixel ``(row i, column j)`` has
its centre at ``(u, v) = (j, i)``, so a point falls in pixel ``(round(v), round(u))`` and is
visible when its depth is positive and ``-0.5 <= u < width - 0.5``, ``-0.5 <= v < height - 0.5``.

Labelling (:func:`assign_labels`): every image that sees a point votes for the mask label at its
pixel (an unlabelled pixel, -1, abstains); the label with the most votes wins, ties going to the
lower vocabulary index. The optional occlusion test is a z-buffer over blocks of
``occlusion_block_px`` pixels (LiDAR points are sparse in an image, so single pixels would let a
far point peek between near ones): in each block the nearest projected point sets the depth, and
only points within ``occlusion_tolerance_m`` of it vote. The block must span the gaps between
an occluder's projected points (LiDAR rings lie several pixels apart), and the test then also
silences the far part of a surface seen at a grazing angle (distant ground), whose depths spread
over more than the tolerance within a block; so it is off by default, and the DBSCAN clean-up is
the thesis's remedy for stray labels.

Clean-up (:func:`clean_labels`, thesis 4.3.4): moving objects and calibration errors smear a label
over unrelated points, so each label's points are clustered with DBSCAN and only its largest
cluster keeps the label; smaller clusters and DBSCAN noise become unlabelled.

``labels.json`` (one per scan, ``<session>/labels/<stamp_ns>.json``, :func:`write_labels_json`;
format ``navlab.campus_labels/1``)::

    {"format": "navlab.campus_labels/1",
     "num_points": 3,                      # rows of the scan's .npy, in the same order
     "vocabulary": ["sky", "grass", ...],  # label names
     "categories": ["Nature", "Nature", ...],  # thesis table 4.3 category of each name
     "labels": [1, -1, 0]}                 # per point: vocabulary index, -1 = unlabelled

so point ``i`` has label ``vocabulary[labels[i]]`` and category ``categories[labels[i]]``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from sklearn.cluster import DBSCAN

from navlab.campus.sectors import check_pose
from navlab.storage.atomic import atomic_write_bytes

LABELS_FORMAT = "navlab.campus_labels/1"


def labels_path(session: str | Path, stamp_ns: int) -> Path:
    """Where a scan's ``labels.json`` lives: ``<session>/labels/<stamp_ns>.json``."""
    return Path(session) / "labels" / f"{int(stamp_ns)}.json"


def project(
    points_world: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
    width: int,
    height: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projects world points into a pinhole camera (eq. 4.1).

    Args:
        points_world: (N, 3) world coordinates.
        K: (3, 3) intrinsics.
        T_world_cam: (4, 4) camera pose (OpenCV camera frame to world).
        width: image width in pixels.
        height: image height in pixels.

    Returns:
        uv (N, 2) float64 image coordinates (NaN for points at or behind the camera), depth (N,)
        float64 camera z, visible (N,) bool: in front of the camera and inside the image.
    """
    X = np.asarray(points_world, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"points_world: expected (N, 3), got shape {X.shape}")
    if K.shape != (3, 3):
        raise ValueError(f"K: expected (3, 3), got shape {K.shape}")
    T = check_pose(T_world_cam, "T_world_cam")
    R, t = T[:3, :3], T[:3, 3]
    cam = (X - t) @ R  # inv(T) applied to row vectors: R^T (X - t)
    depth = cam[:, 2]
    front = depth > 0
    pix = cam @ K.T
    uv = np.full((len(X), 2), np.nan)
    uv[front] = pix[front, :2] / depth[front, None]
    col, row = pixel_of(uv).T
    visible = front & (col >= 0) & (col < width) & (row >= 0) & (row < height)
    return uv, depth, visible


def pixel_of(uv: np.ndarray) -> np.ndarray:
    """(N, 2) int64 column and row of the pixels that image coordinates fall in.

    Args:
        uv: (N, 2) image coordinates; NaN or infinite ones give -1 (outside every image).
    """
    finite = np.nan_to_num(uv, nan=-1.0, posinf=-1.0, neginf=-1.0)
    # floor(x + 0.5) rounds halves up, so a pixel spans [j - 0.5, j + 0.5) without gaps; the
    # clip keeps points grazing the image plane inside int64.
    return np.floor(np.clip(finite, -1.0, 2.0**40) + 0.5).astype(np.int64)


def _in_front(
    rows: np.ndarray,
    cols: np.ndarray,
    depth: np.ndarray,
    width: int,
    block_px: int,
    tolerance_m: float,
) -> np.ndarray:
    """(M,) bool: points within ``tolerance_m`` of the nearest point in their pixel block."""
    per_row = -(-width // block_px)
    block = (rows // block_px) * per_row + cols // block_px
    nearest = np.full(int(block.max()) + 1 if len(block) else 0, np.inf)
    np.minimum.at(nearest, block, depth)
    return depth <= nearest[block] + tolerance_m


def assign_labels(
    points: np.ndarray,
    images: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]],
    *,
    vocabulary: Sequence[str],
    occlusion_tolerance_m: float | None = None,
    occlusion_block_px: int = 4,
) -> np.ndarray:
    """Labels points by a majority vote of the label masks that see them.

    Args:
        points: (N, 3) world coordinates.
        images: (mask (H, W) int32 indexing ``vocabulary``, -1 unlabelled; K (3, 3);
            T_world_cam (4, 4)) per image.
        vocabulary: the label names the masks index.
        occlusion_tolerance_m: None votes with every image that sees a point; a number runs the
            z-buffer test (module docstring) with this depth tolerance.
        occlusion_block_px: side of the z-buffer's pixel blocks.

    Returns:
        (N,) int32 vocabulary index per point, -1 where no image voted.
    """
    pts = np.asarray(points, dtype=np.float64)
    n_labels = len(vocabulary)
    if occlusion_block_px < 1:
        raise ValueError(f"occlusion_block_px: expected >= 1, got {occlusion_block_px}")
    voters, votes = [], []
    for k, (mask, K, T_world_cam) in enumerate(images):
        mask = np.asarray(mask)
        if mask.ndim != 2 or not np.issubdtype(mask.dtype, np.integer):
            raise ValueError(f"images[{k}]: expected an (H, W) integer mask, got {mask.dtype}")
        if mask.size and (mask.min() < -1 or mask.max() >= n_labels):
            raise ValueError(
                f"images[{k}]: mask values must lie in [-1, {n_labels}) (the vocabulary), "
                f"got [{mask.min()}, {mask.max()}]"
            )
        height, width = mask.shape
        uv, depth, visible = project(pts, K, T_world_cam, width, height)
        seen = np.flatnonzero(visible)
        cols, rows = pixel_of(uv[seen]).T
        if occlusion_tolerance_m is not None:
            front = _in_front(
                rows, cols, depth[seen], width, occlusion_block_px, occlusion_tolerance_m
            )
            seen, rows, cols = seen[front], rows[front], cols[front]
        label = mask[rows, cols].astype(np.int64)
        voters.append(seen[label >= 0])
        votes.append(label[label >= 0])
    out = np.full(len(pts), -1, np.int32)
    if not voters:
        return out
    keys, counts = np.unique(
        np.concatenate(voters) * n_labels + np.concatenate(votes), return_counts=True
    )
    point, label = keys // n_labels, keys % n_labels
    # Per point: most votes first, then the lower label index.
    order = np.lexsort((label, -counts, point))
    first = order[np.r_[True, point[order][1:] != point[order][:-1]]] if len(order) else order
    out[point[first]] = label[first]
    return out


def clean_labels(
    points: np.ndarray, labels: np.ndarray, *, eps_m: float = 0.5, min_samples: int = 5
) -> np.ndarray:
    """Keeps each label only on its largest DBSCAN cluster (thesis 4.3.4).

    Args:
        points: (N, 3) coordinates (any rigid frame: DBSCAN sees only distances).
        labels: (N,) int vocabulary index per point, -1 unlabelled.
        eps_m: DBSCAN neighbourhood radius.
        min_samples: DBSCAN core-point count (the point itself included); a label with fewer
            points than this has no cluster and is dropped.

    Returns:
        (N,) int32 labels, -1 on points outside their label's largest cluster (the first one
        DBSCAN numbers among equals).
    """
    pts = np.asarray(points, dtype=np.float64)
    labels = np.asarray(labels)
    if labels.shape != (len(pts),):
        raise ValueError(f"labels: expected shape ({len(pts)},), got {labels.shape}")
    out = labels.astype(np.int32)
    for value in np.unique(labels[labels >= 0]):
        idx = np.flatnonzero(labels == value)
        cluster = DBSCAN(eps=eps_m, min_samples=min_samples).fit_predict(pts[idx, :3])
        members = cluster[cluster >= 0]
        if len(members) == 0:  # all noise: no cluster to keep
            out[idx] = -1
            continue
        out[idx[cluster != np.argmax(np.bincount(members))]] = -1
    return out


def write_labels_json(
    path: str | Path,
    labels: np.ndarray,
    vocabulary: Sequence[str],
    categories: Mapping[str, str],
) -> Path:
    """Writes a scan's ``labels.json`` (format in the module docstring) atomically.

    Args:
        path: the file, usually :func:`labels_path`; its folder is created.
        labels: (N,) int vocabulary index per point of the scan, -1 unlabelled.
        vocabulary: the label names.
        categories: label name -> category (``navlab.campus.labeller.load_categories``); every
            vocabulary name needs one.

    Returns:
        ``path``.
    """
    labels = np.asarray(labels)
    if labels.ndim != 1 or not np.issubdtype(labels.dtype, np.integer):
        raise ValueError(f"labels: expected a 1-D integer array, got {labels.dtype} {labels.shape}")
    if labels.size and (labels.min() < -1 or labels.max() >= len(vocabulary)):
        raise ValueError(f"labels: values must lie in [-1, {len(vocabulary)}) (the vocabulary)")
    missing = [name for name in vocabulary if name not in categories]
    if missing:
        raise ValueError(f"categories: no category for vocabulary labels {missing}")
    doc = {
        "format": LABELS_FORMAT,
        "num_points": int(labels.size),
        "vocabulary": list(vocabulary),
        "categories": [categories[name] for name in vocabulary],
        "labels": labels.astype(int).tolist(),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Compact: a scan has tens of thousands of points.
    atomic_write_bytes(path, json.dumps(doc, separators=(",", ":")).encode())
    return path


def read_labels_json(path: str | Path) -> tuple[np.ndarray, list[str], list[str]]:
    """Reads a ``labels.json``.

    Returns:
        labels (N,) int32, vocabulary, categories (one per vocabulary name).

    Raises:
        ValueError: naming the file and the field that is wrong.
    """
    path = Path(path)
    doc = json.loads(path.read_text())
    if not isinstance(doc, dict) or doc.get("format") != LABELS_FORMAT:
        raise ValueError(f"{path}: format: expected {LABELS_FORMAT!r}")
    vocabulary, categories = doc.get("vocabulary"), doc.get("categories")
    if not isinstance(vocabulary, list) or not isinstance(categories, list):
        raise ValueError(f"{path}: vocabulary, categories: expected lists")
    if len(categories) != len(vocabulary):
        raise ValueError(f"{path}: categories: {len(categories)} for {len(vocabulary)} labels")
    labels = np.asarray(doc.get("labels", []), dtype=np.int32)
    if labels.shape != (doc.get("num_points"),):
        raise ValueError(
            f"{path}: labels: {labels.shape[0]} but num_points {doc.get('num_points')}"
        )
    if labels.size and (labels.min() < -1 or labels.max() >= len(vocabulary)):
        raise ValueError(f"{path}: labels: values must lie in [-1, {len(vocabulary)})")
    return labels, vocabulary, categories
