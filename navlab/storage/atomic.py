"""Atomic file writes: write under a temporary name in the same directory, then rename.

A reader (or a crash) therefore sees either the old file or the whole new one, never a half.
Temporary names start with a dot and end in ``.tmp`` so that :func:`remove_stale_tmp` can clear
the leftovers of a crash.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

TMP_SUFFIX = ".tmp"


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}{TMP_SUFFIX}")


def _fsync_dir(directory: Path) -> None:
    # The rename is durable only once the directory entry itself reaches the disk.
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Opens a temporary file that replaces ``path`` when the ``with`` block ends cleanly.

    On an exception the temporary file is removed and ``path`` is left as it was.

    Args:
        path: the final file path.
        mode: a write mode for :func:`open` (``"wb"`` or ``"w"``).

    Yields:
        The open temporary file.
    """
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        with open(tmp, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """Writes ``obj`` as indented JSON to ``path`` atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def remove_stale_tmp(directory: str | Path) -> list[Path]:
    """Deletes the temporary files a crashed :func:`atomic_open` left in ``directory``.

    Only call this while no other process writes into ``directory``.

    Returns:
        The removed paths.
    """
    stale = sorted(Path(directory).glob(f".*{TMP_SUFFIX}"))
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def sha256_file(path: str | Path, chunk_size: int = 1 << 20) -> str:
    """Returns the hex SHA-256 of a file's bytes, read in chunks of ``chunk_size``."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk_size):
            h.update(block)
    return h.hexdigest()
