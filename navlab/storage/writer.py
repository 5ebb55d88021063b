"""Writes a sharded frame dataset, one complete shard at a time, resumably."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from navlab.storage.atomic import atomic_open, atomic_write_json, remove_stale_tmp, sha256_file
from navlab.storage.manifest import (
    EPISODE,
    FORMAT,
    FRAME_DTYPE,
    FRAMES,
    MANIFEST_NAME,
    VERSION,
    ColumnSpec,
    check_shard_files,
    content_hash,
    load_manifest,
    normalize_columns,
    shard_file_name,
)


def _episode_runs(episode: np.ndarray) -> tuple[int, int, int]:
    """Returns (first id, last id, number of runs of equal ids) of a shard's episode column."""
    runs = 1 + int(np.count_nonzero(episode[1:] != episode[:-1]))
    return int(episode[0]), int(episode[-1]), runs


class ShardWriter:
    """Appends frames and per-frame columns to a dataset directory in shards of ``shard_size``.

    Each full shard is written file by file (temporary name, then rename) and then the manifest is
    rewritten, so the manifest only ever lists complete shards. ``close()`` (or leaving the
    ``with`` block) writes the partial last shard; an exception inside the ``with`` block discards
    it, leaving the dataset as of the last complete shard.

    Opening a directory that already holds a manifest resumes it: ``frame_shape``, ``columns`` and
    ``shard_size`` must match, and the last shard is read back into memory so that appending
    continues it (the result is the same as one uninterrupted write) and :meth:`amend_last` can
    still change its final frame. Leftover temporary files of a crash are deleted. One writer
    per directory at a time.

    Args:
        root: the dataset directory (created if missing).
        frame_shape: shape of one frame, e.g. ``(84, 84)``; frames are uint8.
        columns: per-frame columns, ``{name: dtype}`` or ``{name: (dtype, shape)}``.
        shard_size: frames per shard.
        meta: free description of what made the data (merged into the stored one on resume).
    """

    def __init__(
        self,
        root: str | Path,
        *,
        frame_shape: tuple[int, ...],
        columns: Mapping[str, ColumnSpec],
        shard_size: int = 10_000,
        meta: Mapping[str, Any] | None = None,
    ) -> None:
        if shard_size < 1:
            raise ValueError(f"shard_size: expected >= 1, got {shard_size}")
        self.root = Path(root)
        self.frame_shape = tuple(int(s) for s in frame_shape)
        self.shard_size = shard_size
        self._columns = normalize_columns(columns)
        self._specs = {
            name: (np.dtype(c["dtype"]), tuple(c["shape"])) for name, c in self._columns.items()
        }
        self._frames = np.empty((shard_size, *self.frame_shape), dtype=FRAME_DTYPE)
        self._buffers = {
            name: np.empty((shard_size, *shape), dtype=dtype)
            for name, (dtype, shape) in self._specs.items()
        }
        self._fill = 0
        self._shards: list[dict[str, Any]] = []
        self._episode_stats: list[tuple[int, int, int]] = []
        # The resumed last shard: still listed in the manifest and held in the buffers.
        self._tail: dict[str, Any] | None = None
        self._dirty = False
        self._closed = False
        self._meta = dict(meta or {})
        self.root.mkdir(parents=True, exist_ok=True)
        remove_stale_tmp(self.root)
        if (self.root / MANIFEST_NAME).exists():
            self._resume()
        else:
            self._write_manifest()

    def _resume(self) -> None:
        m = load_manifest(self.root)
        path = self.root / MANIFEST_NAME
        for key, mine in (
            ("frame_shape", self.frame_shape),
            ("columns", self._columns),
            ("shard_size", self.shard_size),
        ):
            if m[key] != mine:
                raise ValueError(
                    f"{path}: cannot resume, its {key} is {m[key]} but this writer has {mine}"
                )
        self._meta = {**m["meta"], **self._meta}
        shards = m["shards"]
        for shard in shards:
            check_shard_files(self.root, shard)
        if not shards:
            return
        self._shards, self._tail = shards[:-1], shards[-1]
        if EPISODE in self._columns:
            self._episode_stats = [
                _episode_runs(np.load(self.root / s["files"][EPISODE]["path"]))
                for s in self._shards
            ]
        n = self._tail["num_frames"]
        for name, buf in ((FRAMES, self._frames), *self._buffers.items()):
            buf[:n] = np.load(self.root / self._tail["files"][name]["path"])
        self._fill = n

    @property
    def num_frames(self) -> int:
        """Frames written so far, including those not yet in a complete shard."""
        return sum(s["num_frames"] for s in self._shards) + self._fill

    def _column(self, name: str, value: Any, n: int) -> np.ndarray:
        dtype, shape = self._specs[name]
        arr = np.asarray(value)
        if not np.can_cast(arr.dtype, dtype, casting="same_kind"):
            raise TypeError(f"column {name!r}: expected {dtype} values, got {arr.dtype}")
        try:
            return np.broadcast_to(arr.astype(dtype, copy=False), (n, *shape))
        except ValueError:
            raise ValueError(
                f"column {name!r}: expected shape ({n}, {', '.join(map(str, shape))}) "
                f"or broadcastable to it, got {arr.shape}"
            ) from None

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"ShardWriter({self.root}): already closed")

    def _checked_columns(self, n: int, columns: Mapping[str, Any]) -> dict[str, np.ndarray]:
        self._check_open()
        missing = sorted(set(self._specs) - set(columns))
        extra = sorted(set(columns) - set(self._specs))
        if missing or extra:
            raise ValueError(
                f"columns: expected exactly {sorted(self._specs)}, missing {missing}, "
                f"unknown {extra}"
            )
        return {name: self._column(name, v, n) for name, v in columns.items()}

    def extend(self, frames: np.ndarray, **columns: Any) -> None:
        """Appends a batch of frames with their column values.

        Args:
            frames: (n, *frame_shape) uint8.
            **columns: one value per declared column, shape (n, *column_shape) or broadcastable.
        """
        frames = np.asarray(frames)
        if frames.dtype != FRAME_DTYPE or frames.shape[1:] != self.frame_shape:
            raise ValueError(
                f"frames: expected uint8 of shape (n, {', '.join(map(str, self.frame_shape))}), "
                f"got {frames.dtype} {frames.shape}"
            )
        n = len(frames)
        cols = self._checked_columns(n, columns)
        pos = 0
        while pos < n:
            if self._fill == self.shard_size:
                self._flush()
            take = min(n - pos, self.shard_size - self._fill)
            end = self._fill + take
            self._frames[self._fill : end] = frames[pos : pos + take]
            for name, buf in self._buffers.items():
                buf[self._fill : end] = cols[name][pos : pos + take]
            self._fill, pos, self._dirty = end, pos + take, True
            if self._fill == self.shard_size:
                self._flush()

    def append(self, frame: np.ndarray, **columns: Any) -> None:
        """Appends one frame ``(*frame_shape)`` uint8 with one value per declared column."""
        self.extend(np.asarray(frame)[None], **{k: np.asarray(v)[None] for k, v in columns.items()})

    def amend_last(self, **columns: Any) -> None:
        """Overwrites column values of the most recent frame, e.g. to flag a cut episode.

        The frame must still be in memory: true right after resuming a non-empty dataset and
        whenever the frames written so far do not end exactly on a shard boundary.
        """
        self._check_open()
        unknown = sorted(set(columns) - set(self._specs))
        if unknown:
            raise ValueError(f"columns: unknown {unknown}, expected some of {sorted(self._specs)}")
        if self._fill == 0:
            raise RuntimeError(
                f"ShardWriter({self.root}): amend_last needs the last frame in memory, "
                "but it is already in a written shard"
            )
        for name, value in columns.items():
            self._buffers[name][self._fill - 1] = self._column(name, value, 1)[0]
        self._dirty = True

    def _flush(self) -> None:
        n, index = self._fill, len(self._shards)
        if self._tail is not None and not self._dirty:
            self._shards.append(self._tail)
        else:
            if self._tail is not None:
                # Unlist the old tail before replacing its files, so no manifest ever describes
                # a half-replaced shard.
                self._tail = None
                self._write_manifest()
            files = {}
            for name, buf in ((FRAMES, self._frames), *self._buffers.items()):
                path = self.root / shard_file_name(name, index)
                with atomic_open(path) as f:
                    np.save(f, buf[:n])
                files[name] = {
                    "path": path.name,
                    "bytes": path.stat().st_size,
                    "sha256": sha256_file(path),
                }
            self._shards.append({"index": index, "num_frames": n, "files": files})
        if EPISODE in self._buffers:
            self._episode_stats.append(_episode_runs(self._buffers[EPISODE][:n]))
        self._tail, self._fill, self._dirty = None, 0, False
        self._write_manifest()

    def _num_episodes(self) -> int | None:
        if EPISODE not in self._columns:
            return None
        total, last = 0, None
        for first, final, runs in self._episode_stats:
            total += runs - (first == last)
            last = final
        return total

    def _write_manifest(self) -> None:
        shards = self._shards if self._tail is None else [*self._shards, self._tail]
        atomic_write_json(
            self.root / MANIFEST_NAME,
            {
                "format": FORMAT,
                "version": VERSION,
                "frame_shape": list(self.frame_shape),
                "frame_dtype": FRAME_DTYPE.name,
                "columns": self._columns,
                "shard_size": self.shard_size,
                "shards": shards,
                "num_frames": sum(s["num_frames"] for s in shards),
                "num_episodes": self._num_episodes(),
                "content_hash": content_hash(shards),
                "meta": self._meta,
            },
        )

    def close(self) -> None:
        """Writes the partial last shard and the manifest; further appends raise."""
        if self._closed:
            return
        if self._fill:
            self._flush()
        self._closed = True

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            # Keep only complete shards: the buffered frames may be half of something.
            self._fill, self._closed = 0, True
