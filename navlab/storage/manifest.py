"""The ``manifest.json`` of a frame dataset: schema, validation and the content hash.

A dataset directory holds, per shard ``i``, ``frames-%05d.npy`` (``(n_i, *frame_shape)`` uint8)
and one ``<column>-%05d.npy`` per declared column (``(n_i, *column_shape)``), plus::

    {
      "format": "navlab.frames", "version": 1,
      "frame_shape": [84, 84], "frame_dtype": "uint8",
      "columns": {"reward": {"dtype": "float32", "shape": []}, ...},
      "shard_size": 10000,
      "shards": [{"index": 0, "num_frames": 10000,
                  "files": {"frames": {"path": "frames-00000.npy", "bytes": ..., "sha256": ...},
                            "reward": {...}, ...}}, ...],
      "num_frames": ..., "num_episodes": ... (null without an ``episode`` column),
      "content_hash": sha256 over the shards' file hashes in order,
      "meta": {... who made it ...}
    }

The manifest lists only complete, renamed shard files, so it always describes a readable dataset.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import DTypeLike

from navlab.storage.atomic import sha256_file

FORMAT = "navlab.frames"
VERSION = 1
MANIFEST_NAME = "manifest.json"
FRAMES = "frames"
# The column that makes episodes: equal ids in one contiguous run, non-decreasing.
EPISODE = "episode"
FRAME_DTYPE = np.dtype(np.uint8)

ColumnSpec = DTypeLike | tuple[DTypeLike, tuple[int, ...]]

_NAME = re.compile(r"[a-z_][a-z0-9_]*")


class DatasetError(ValueError):
    """A dataset directory that is not a readable frame dataset (the message names the file)."""


def shard_file_name(name: str, index: int) -> str:
    """Returns the file name of column ``name`` (or ``"frames"``) in shard ``index``."""
    return f"{name}-{index:05d}.npy"


def normalize_columns(columns: Mapping[str, ColumnSpec]) -> dict[str, dict[str, Any]]:
    """Turns ``{name: dtype | (dtype, shape)}`` into the manifest's ``{name: {dtype, shape}}``.

    Args:
        columns: per-frame columns; a bare dtype is a scalar per frame, ``(dtype, shape)`` a
            fixed-shape array per frame (e.g. ``("float32", (2,))`` for odometry).

    Returns:
        The normalised column table.
    """
    out = {}
    for name, spec in columns.items():
        if not _NAME.fullmatch(name) or name == FRAMES:
            raise ValueError(
                f"column {name!r}: expected a lower-case identifier other than {FRAMES!r}"
            )
        dtype, shape = spec if isinstance(spec, tuple) else (spec, ())
        # The dtype's name is also what the writer converts to, so files are always native-endian.
        out[name] = {"dtype": np.dtype(dtype).name, "shape": [int(s) for s in shape]}
    return out


def content_hash(shards: list[dict[str, Any]]) -> str:
    """Returns the SHA-256 over every shard's file names and hashes, shard by shard."""
    h = hashlib.sha256()
    for shard in shards:
        for name in sorted(shard["files"]):
            h.update(f"{shard['index']}/{name}:{shard['files'][name]['sha256']}\n".encode())
    return h.hexdigest()


def _require(obj: Mapping[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if not isinstance(obj, Mapping) or key not in obj:
        raise DatasetError(f"{where}: missing key {key!r}")
    if not isinstance(obj[key], kind):
        raise DatasetError(f"{where}: key {key!r} has type {type(obj[key]).__name__}")
    return obj[key]


def load_manifest(root: str | Path) -> dict[str, Any]:
    """Reads and validates ``root/manifest.json``.

    Args:
        root: the dataset directory.

    Returns:
        The manifest, with ``frame_shape`` as a tuple.

    Raises:
        FileNotFoundError: no manifest in ``root``.
        DatasetError: the manifest is not valid JSON or not a frame-dataset manifest.
    """
    path = Path(root) / MANIFEST_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no frame dataset at {root}: {path} does not exist")
    try:
        m = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from e
    where = str(path)
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        got = m.get("format") if isinstance(m, dict) else type(m).__name__
        raise DatasetError(f"{path}: expected format {FORMAT!r}, got {got!r}")
    if _require(m, "version", int, where) != VERSION:
        raise DatasetError(f"{path}: expected version {VERSION}, got {m['version']}")
    m["frame_shape"] = tuple(_require(m, "frame_shape", list, where))
    if np.dtype(_require(m, "frame_dtype", str, where)) != FRAME_DTYPE:
        raise DatasetError(f"{path}: expected frame_dtype uint8, got {m['frame_dtype']}")
    columns = _require(m, "columns", dict, where)
    for name, spec in columns.items():
        _require(spec, "dtype", str, f"{where} columns.{name}")
        _require(spec, "shape", list, f"{where} columns.{name}")
    _require(m, "shard_size", int, where)
    _require(m, "meta", dict, where)
    total = 0
    for i, shard in enumerate(_require(m, "shards", list, where)):
        at = f"{where} shards[{i}]"
        if _require(shard, "index", int, at) != i:
            raise DatasetError(f"{at}: expected index {i}, got {shard['index']}")
        total += _require(shard, "num_frames", int, at)
        files = _require(shard, "files", dict, at)
        for name in (FRAMES, *columns):
            entry = _require(files, name, dict, f"{at} files")
            for key, kind in (("path", str), ("bytes", int), ("sha256", str)):
                _require(entry, key, kind, f"{at} files.{name}")
            # Fixed names keep every path inside the dataset directory.
            if entry["path"] != shard_file_name(name, i):
                raise DatasetError(f"{at} files.{name}: expected path {shard_file_name(name, i)}")
    if _require(m, "num_frames", int, where) != total:
        raise DatasetError(f"{path}: num_frames is {m['num_frames']} but the shards hold {total}")
    if _require(m, "content_hash", str, where) != content_hash(m["shards"]):
        raise DatasetError(f"{path}: content_hash does not match the shard hashes")
    return m


def check_shard_files(root: str | Path, shard: Mapping[str, Any], *, verify: bool = False) -> None:
    """Checks that every file of ``shard`` exists with the size (and, if ``verify``, the hash)
    the manifest records.

    Raises:
        DatasetError: naming the first file that is missing, has the wrong size or hash.
    """
    for entry in shard["files"].values():
        path = Path(root) / entry["path"]
        expected = entry["bytes"]
        if not path.is_file():
            raise DatasetError(f"{path}: missing (the manifest expects {expected} bytes)")
        size = path.stat().st_size
        if size != expected:
            raise DatasetError(
                f"{path}: {size} bytes, the manifest expects {expected} (truncated or replaced)"
            )
        if verify and sha256_file(path) != entry["sha256"]:
            raise DatasetError(f"{path}: SHA-256 differs from the manifest (corrupted)")
