"""Sectors of a session and the sequence graph that links them (thesis 4.3.5, 5.2.2, Fig. 5.3).

A session is cut into *sectors* of ``images_per_sector`` consecutive images (all cameras together,
1250 in the thesis: 250 per camera of five) with the LiDAR scans taken meanwhile (about 167 at
10 Hz). Each sector is one splat file, one merged point cloud and one pair of ground maps; its
*reference frame* is the pose of its first scan, ``T_world_sector``.

Cutting rules (:func:`make_sectors`):

* Images are counted in the order of their (synchronised) stamps. A cut never separates images
  with equal stamps: it moves forward to the next larger stamp, so a sector is exactly the images
  whose stamps lie in ``[image_first_ns, image_last_ns]``.
* A remainder of fewer than ``images_per_sector // 2`` images joins the last full sector; a longer
  one is a sector of its own.
* Time is partitioned at each sector's first image stamp: sector ``k`` owns the scans stamped in
  ``[image_first_ns[k], image_first_ns[k + 1])``, the first sector also those before its first
  image, the last also those after. A sector without a scan has no reference pose and is an error.

Sequence graph file (``<session>/sequence_graph.json``, format ``navlab.sequence_graph/1``), read
by BeoGym to find a node's files and to move an agent from one sector's frame to the next::

    {
      "format": "navlab.sequence_graph/1",
      "nodes": [
        {"id": 0,                                   # sector index, unique
         "images": {"count": 1250, "first_ns": 1700000000000000000, "last_ns": ...},
         "scans": {"count": 167, "stamps_ns": [...]},        # int64 ns, ascending
         "T_world_sector": [[...], [...], [...], [0, 0, 0, 1]],   # 4x4, rigid
         "files": {"cloud": "sectors/0000/cloud.npy", "maps": "sectors/0000/maps.json"}},
        ...
      ],
      "edges": [
        {"from": 0, "to": 1, "transform": [[...], ...]},     # 4x4 T_from_to, rigid
        ...
      ]
    }

``files`` paths are relative to the session directory (:func:`sector_dir` names the sector's
folder); later stages add their own entries (e.g. a splat file). An edge ``a -> b`` carries
``T_a_b = inv(T_world_a) @ T_world_b``, which maps coordinates in sector ``b``'s frame to sector
``a``'s; the way back is its inverse, so each pair of adjacent sectors is stored once.
World frame: x east, y north, z up; poses map sensor (or sector) coordinates to world.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navlab.campus.poses import check_rigid
from navlab.storage.atomic import atomic_write_json

GRAPH_FORMAT = "navlab.sequence_graph/1"
SEQUENCE_GRAPH = "sequence_graph.json"


@dataclass(frozen=True, eq=False)
class Sector:
    """One sector of a session.

    Attributes:
        index: the sector's id, its place in the session.
        image_first_ns: stamp of its first image.
        image_last_ns: stamp of its last image (inclusive).
        num_images: images in the sector, all cameras together.
        scan_stamps_ns: (S,) int64 stamps of its scans, ascending.
        T_world_sector: (4, 4) float64 reference pose: the pose of its first scan.
        files: name -> path relative to the session directory (maps, cloud, splat, ...).
    """

    index: int
    image_first_ns: int
    image_last_ns: int
    num_images: int
    scan_stamps_ns: np.ndarray
    T_world_sector: np.ndarray
    files: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Edge:
    """A link from sector ``source`` to sector ``target``.

    Attributes:
        source: id of the sector whose frame the transform maps into.
        target: id of the sector whose frame the transform maps from.
        T_source_target: (4, 4) float64, ``inv(T_world_source) @ T_world_target``.
    """

    source: int
    target: int
    T_source_target: np.ndarray


@dataclass(frozen=True, eq=False)
class SequenceGraph:
    """Sectors (nodes) and the transforms between adjacent ones (edges)."""

    nodes: list[Sector]
    edges: list[Edge]

    def node(self, index: int) -> Sector:
        """Returns the sector with id ``index``."""
        for s in self.nodes:
            if s.index == index:
                return s
        raise KeyError(f"sequence graph: no node {index}")


def sector_dir(session: str | Path, index: int) -> Path:
    """The folder of sector ``index``'s files: ``<session>/sectors/<index:04d>``."""
    return Path(session) / "sectors" / f"{index:04d}"


def check_pose(T: Any, name: str) -> np.ndarray:
    """Returns ``T`` as a (4, 4) float64 array after checking it is one rigid transform.

    Args:
        T: a 4x4 nested list or array.
        name: what to call it in the error (file and field).

    Raises:
        ValueError: ``T`` is not 4x4 or not rigid (:func:`navlab.campus.poses.check_rigid`).
    """
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4):
        raise ValueError(f"{name}: expected a 4x4 transform, got shape {a.shape}")
    return check_rigid(a, name)


def relative_transform(T_world_a: np.ndarray, T_world_b: np.ndarray) -> np.ndarray:
    """``T_a_b = inv(T_world_a) @ T_world_b``: maps frame-b coordinates to frame a.

    Args:
        T_world_a: (4, 4) rigid pose of frame a.
        T_world_b: (4, 4) rigid pose of frame b.

    Returns:
        (4, 4) float64.
    """
    R, t = T_world_a[:3, :3], T_world_a[:3, 3]
    inv_a = np.eye(4)
    inv_a[:3, :3] = R.T
    inv_a[:3, 3] = -R.T @ t
    return inv_a @ T_world_b


def _cut_points(stamps: np.ndarray, images_per_sector: int) -> list[int]:
    """Indices of each sector's first image."""
    cuts = [0]
    n = len(stamps)
    while cuts[-1] + images_per_sector < n:
        c = cuts[-1] + images_per_sector
        # Equal stamps stay together so that a sector is a closed stamp interval.
        c = int(np.searchsorted(stamps, stamps[c - 1], side="right"))
        if c >= n:
            break
        cuts.append(c)
    if len(cuts) > 1 and n - cuts[-1] < images_per_sector // 2:
        cuts.pop()
    return cuts


def make_sectors(
    image_stamps_ns: Sequence[int] | np.ndarray,
    scan_stamps_ns: Sequence[int] | np.ndarray,
    scan_poses: np.ndarray,
    *,
    images_per_sector: int = 1250,
) -> list[Sector]:
    """Cuts a session into sectors (rules in the module docstring).

    Args:
        image_stamps_ns: (I,) int64 stamps of every image of every camera, ascending.
        scan_stamps_ns: (S,) int64 scan stamps, strictly ascending.
        scan_poses: (S, 4, 4) float64 T_world_lidar of each scan.
        images_per_sector: images per sector, all cameras together.

    Returns:
        The sectors in time order, indexed from 0, with empty ``files``.
    """
    images = np.asarray(image_stamps_ns, dtype=np.int64)
    scans = np.asarray(scan_stamps_ns, dtype=np.int64)
    poses = np.asarray(scan_poses, dtype=np.float64)
    if images_per_sector < 1:
        raise ValueError(f"images_per_sector: expected >= 1, got {images_per_sector}")
    if images.ndim != 1 or len(images) == 0 or np.any(np.diff(images) < 0):
        raise ValueError("image_stamps_ns: expected a non-empty ascending 1-D array")
    if scans.ndim != 1 or np.any(np.diff(scans) <= 0):
        raise ValueError("scan_stamps_ns: expected a strictly ascending 1-D array")
    if poses.shape != (len(scans), 4, 4):
        raise ValueError(f"scan_poses: expected shape ({len(scans)}, 4, 4), got {poses.shape}")

    cuts = _cut_points(images, images_per_sector)
    ends = [*cuts[1:], len(images)]
    # Scan j belongs to the last sector whose first image is stamped at or before it.
    owner = np.searchsorted(images[cuts], scans, side="right") - 1
    owner = np.maximum(owner, 0)
    sectors = []
    for k, (a, b) in enumerate(zip(cuts, ends, strict=True)):
        mine = np.flatnonzero(owner == k)
        if len(mine) == 0:
            raise ValueError(
                f"sector {k}: no scan between image stamps {images[a]} and {images[b - 1]} "
                "(raise images_per_sector or check scan_stamps_ns)"
            )
        sectors.append(
            Sector(
                index=k,
                image_first_ns=int(images[a]),
                image_last_ns=int(images[b - 1]),
                num_images=b - a,
                scan_stamps_ns=scans[mine],
                T_world_sector=check_pose(poses[mine[0]], f"scan_poses[{mine[0]}]"),
            )
        )
    return sectors


def sequence_edges(sectors: Sequence[Sector]) -> list[Edge]:
    """Edges between consecutive sectors, each with ``T_a_b = inv(T_world_a) @ T_world_b``."""
    return [
        Edge(a.index, b.index, relative_transform(a.T_world_sector, b.T_world_sector))
        for a, b in zip(sectors[:-1], sectors[1:], strict=True)
    ]


def write_sequence_graph(path: str | Path, sectors: Sequence[Sector]) -> Path:
    """Writes the sequence graph of ``sectors`` (nodes and consecutive edges) atomically.

    Args:
        path: the JSON file, usually ``<session>/sequence_graph.json``.
        sectors: the session's sectors in time order.

    Returns:
        ``path``.
    """
    nodes = [
        {
            "id": s.index,
            "images": {
                "count": s.num_images,
                "first_ns": s.image_first_ns,
                "last_ns": s.image_last_ns,
            },
            "scans": {
                "count": len(s.scan_stamps_ns),
                "stamps_ns": [int(t) for t in s.scan_stamps_ns],
            },
            "T_world_sector": s.T_world_sector.tolist(),
            "files": dict(s.files),
        }
        for s in sectors
    ]
    edges = [
        {"from": e.source, "to": e.target, "transform": e.T_source_target.tolist()}
        for e in sequence_edges(sectors)
    ]
    atomic_write_json(path, {"format": GRAPH_FORMAT, "nodes": nodes, "edges": edges})
    return Path(path)


def _field(obj: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(obj, dict) or key not in obj:
        raise ValueError(f"{where}.{key}: missing")
    value = obj[key]
    # bool is an int to Python; a true/false id or count is a broken file.
    if not isinstance(value, kind) or isinstance(value, bool):
        raise ValueError(f"{where}.{key}: expected {kind}, got {type(value).__name__}")
    return value


def _read_node(node: Any, where: str) -> Sector:
    images = _field(node, "images", dict, where)
    scans = _field(node, "scans", dict, where)
    stamps = _field(scans, "stamps_ns", list, f"{where}.scans")
    if not stamps or not all(isinstance(t, int) for t in stamps):
        raise ValueError(f"{where}.scans.stamps_ns: expected a non-empty list of integers")
    if _field(scans, "count", int, f"{where}.scans") != len(stamps):
        raise ValueError(f"{where}.scans.count: {scans['count']} but {len(stamps)} stamps")
    files = node.get("files", {})
    if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
        raise ValueError(f"{where}.files: expected a mapping of names to relative paths")
    first, last = (_field(images, k, int, f"{where}.images") for k in ("first_ns", "last_ns"))
    if last < first:
        raise ValueError(f"{where}.images: last_ns {last} is before first_ns {first}")
    return Sector(
        index=_field(node, "id", int, where),
        image_first_ns=first,
        image_last_ns=last,
        num_images=_field(images, "count", int, f"{where}.images"),
        scan_stamps_ns=np.asarray(stamps, dtype=np.int64),
        T_world_sector=check_pose(
            _field(node, "T_world_sector", list, where), f"{where}.T_world_sector"
        ),
        files=files,
    )


def read_sequence_graph(path: str | Path) -> SequenceGraph:
    """Reads and validates a sequence graph file.

    Args:
        path: a file written by :func:`write_sequence_graph` (or by hand in that format).

    Returns:
        The graph.

    Raises:
        ValueError: naming the file and field: wrong format, a missing or mistyped field, a
            repeated node id, an edge to a missing node, a non-rigid transform.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(doc, dict) or doc.get("format") != GRAPH_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"{path}: format: expected {GRAPH_FORMAT!r}, got {got!r}")
    nodes = [
        _read_node(n, f"{path}: nodes[{i}]")
        for i, n in enumerate(_field(doc, "nodes", list, str(path)))
    ]
    ids = [s.index for s in nodes]
    if len(set(ids)) != len(ids):
        raise ValueError(f"{path}: nodes: repeated id in {ids}")
    edges = []
    for i, e in enumerate(_field(doc, "edges", list, str(path))):
        where = f"{path}: edges[{i}]"
        ends = [_field(e, key, int, where) for key in ("from", "to")]
        for key, end in zip(("from", "to"), ends, strict=True):
            if end not in ids:
                raise ValueError(f"{where}.{key}: no node with id {end}")
        T = check_pose(_field(e, "transform", list, where), f"{where}.transform")
        edges.append(Edge(ends[0], ends[1], T))
    return SequenceGraph(nodes=nodes, edges=edges)
