"""Reads a sharded frame dataset: frames by positioned reads, columns whole."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from navlab.storage.manifest import (
    EPISODE,
    FRAME_DTYPE,
    FRAMES,
    DatasetError,
    check_shard_files,
    load_manifest,
)

# Frames are read with os.pread, not through memory maps: on this kernel a fault on a mapped,
# cached file maps whole large folios around the page, so random frame reads through maps grew
# the resident set to the dataset's size (measured: 5.5-7.2 GB PSS after 1000 VEP steps over a
# 1M-frame, 7 GB dataset, even when the maps were dropped every 4096 frames). Positioned reads
# leave the data in the page cache, which the kernel reclaims, and out of the process.
MAX_OPEN_SHARDS = 256


class FrameDataset:
    """Random access to the frames and per-frame columns of a dataset written by ShardWriter.

    Frames stay on disk: a gather reads just the requested frames (runs of consecutive frames in
    one read) from each shard's ``.npy`` file, so memory stays bounded whatever the dataset's
    size. Columns are small and are read whole. Pickling drops the open files (each DataLoader
    worker opens its own).

    Args:
        root: the dataset directory.
        verify: also re-hash every file against the manifest (reads the whole dataset once).

    Raises:
        FileNotFoundError: ``root`` holds no manifest.
        DatasetError: the manifest is invalid, or a shard file is missing, has the wrong size
            or (with ``verify``) the wrong hash; the message names the file.
    """

    def __init__(self, root: str | Path, *, verify: bool = False) -> None:
        self._files: dict[int, tuple[int, int]] = {}  # shard -> (fd, byte offset of frame 0)
        self.root = Path(root)
        self.manifest = load_manifest(self.root)
        shards = self.manifest["shards"]
        for shard in shards:
            check_shard_files(self.root, shard, verify=verify)
        # offsets[i] is the global index of shard i's first frame; offsets[-1] the total.
        sizes = [s["num_frames"] for s in shards]
        self._offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self._columns: dict[str, np.ndarray] = {}
        self._first: np.ndarray | None = None

    def __len__(self) -> int:
        return self.num_frames

    @property
    def num_frames(self) -> int:
        return int(self._offsets[-1])

    @property
    def frame_shape(self) -> tuple[int, ...]:
        return self.manifest["frame_shape"]

    @property
    def content_hash(self) -> str:
        """SHA-256 over the shard files' hashes: equal hashes mean equal data."""
        return self.manifest["content_hash"]

    @property
    def column_names(self) -> list[str]:
        return list(self.manifest["columns"])

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_files": {}, "_columns": {}, "_first": None}

    def close(self) -> None:
        """Closes the open shard files (a later gather reopens them)."""
        while self._files:
            os.close(self._files.popitem()[1][0])

    def __del__(self) -> None:
        self.close()

    def _frame_file(self, shard: int) -> tuple[int, int]:
        """Returns (fd, offset of the first frame) of a shard's frame file, opened on first use."""
        if shard not in self._files:
            entry = self.manifest["shards"][shard]
            path = self.root / entry["files"][FRAMES]["path"]
            with open(path, "rb") as f:
                fmt = np.lib.format
                read_header = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}
                version = fmt.read_magic(f)
                if version not in read_header:
                    raise DatasetError(f"{path}: .npy format {version} is not supported")
                shape, fortran, dtype = read_header[version](f)
                offset = f.tell()
            expected = (entry["num_frames"], *self.frame_shape)
            if shape != expected or dtype != FRAME_DTYPE or fortran:
                raise DatasetError(
                    f"{path}: holds {dtype} {shape}, the manifest expects uint8 {expected}"
                )
            if len(self._files) >= MAX_OPEN_SHARDS:
                os.close(self._files.pop(next(iter(self._files)))[0])
            self._files[shard] = (os.open(path, os.O_RDONLY), offset)
        return self._files[shard]

    def _read_frames(self, shard: int, local: np.ndarray) -> np.ndarray:
        """Reads frames ``local`` (N,) of one shard; consecutive frames come in one read."""
        fd, offset = self._frame_file(shard)
        size = int(np.prod(self.frame_shape))
        wanted, inverse = np.unique(local, return_inverse=True)
        cuts = np.flatnonzero(np.diff(wanted) != 1) + 1
        block = np.empty((len(wanted), *self.frame_shape), dtype=FRAME_DTYPE)
        for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(wanted)], strict=True):
            data = os.pread(fd, (b - a) * size, offset + int(wanted[a]) * size)
            if len(data) != (b - a) * size:
                path = self.manifest["shards"][shard]["files"][FRAMES]["path"]
                raise DatasetError(f"{self.root / path}: ended before frame {wanted[b - 1]}")
            block[a:b] = np.frombuffer(data, FRAME_DTYPE).reshape(b - a, *self.frame_shape)
        return block[inverse]

    def column(self, name: str) -> np.ndarray:
        """Returns the whole column ``name``, (num_frames, *column_shape), read-only."""
        if name not in self.manifest["columns"]:
            raise KeyError(f"{self.root}: no column {name!r}, it has {self.column_names}")
        if name not in self._columns:
            spec = self.manifest["columns"][name]
            parts = [np.load(self.root / s["files"][name]["path"]) for s in self.manifest["shards"]]
            arr = (
                np.concatenate(parts)
                if parts
                else np.empty((0, *spec["shape"]), dtype=spec["dtype"])
            )
            arr.setflags(write=False)
            self._columns[name] = arr
        return self._columns[name]

    def _check_indices(self, indices: ArrayLike) -> np.ndarray:
        idx = np.asarray(indices)
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"indices: expected integers, got {idx.dtype}")
        idx = idx.astype(np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= self.num_frames):
            raise IndexError(
                f"{self.root}: frame indices must lie in [0, {self.num_frames}), "
                f"got {idx.min()}..{idx.max()}"
            )
        return idx

    def frames(self, indices: ArrayLike) -> np.ndarray:
        """Gathers frames by global index, reading only those frames from disk.

        Args:
            indices: integer array of any shape S, each in [0, num_frames).

        Returns:
            (*S, *frame_shape) uint8.
        """
        idx = self._check_indices(indices)
        flat = idx.reshape(-1)
        out = np.empty((flat.size, *self.frame_shape), dtype=FRAME_DTYPE)
        shard = np.searchsorted(self._offsets, flat, side="right") - 1
        # Sorting groups each shard's requests and reads them in file order.
        order = np.argsort(flat, kind="stable")
        present, begin = np.unique(shard[order], return_index=True)
        bounds = np.append(begin, flat.size)
        for s, a, b in zip(present, bounds[:-1], bounds[1:], strict=True):
            sel = order[a:b]
            out[sel] = self._read_frames(s, flat[sel] - self._offsets[s])
        return out.reshape(*idx.shape, *self.frame_shape)

    def _episode_first(self) -> np.ndarray:
        """(num_frames,) global index of the first frame of each frame's episode."""
        if self._first is None:
            episode = self.column(EPISODE)
            n = len(episode)
            is_start = np.ones(n, dtype=bool)
            is_start[1:] = episode[1:] != episode[:-1]
            self._first = np.maximum.accumulate(np.where(is_start, np.arange(n), 0))
        return self._first

    def stacked(self, indices: ArrayLike, k: int = 4) -> np.ndarray:
        """Returns the frame stack of the ``k`` frames ending at each index, oldest first.

        Where the stack would reach back past the start of the index's episode, the episode's
        first frame is repeated instead (the usual frame-stack reset behaviour).

        Args:
            indices: integer array of shape S, each in [0, num_frames).
            k: frames per stack.

        Returns:
            (*S, k, *frame_shape) uint8.
        """
        if k < 1:
            raise ValueError(f"k: expected >= 1, got {k}")
        idx = self._check_indices(indices)
        first = self._episode_first()[idx]
        back = np.arange(k - 1, -1, -1)
        return self.frames(np.maximum(idx[..., None] - back, first[..., None]))

    def episodes(self) -> tuple[np.ndarray, np.ndarray]:
        """Returns (starts, ends) of every episode as (E,) int64 arrays, ends exclusive.

        Raises:
            DatasetError: the episode column does not hold each episode in one contiguous run.
        """
        episode = self.column(EPISODE)
        if np.any(episode[1:] < episode[:-1]):
            raise DatasetError(f"{self.root}: episode ids decrease, so episodes are not contiguous")
        starts = np.flatnonzero(self._episode_first() == np.arange(len(episode)))
        ends = np.append(starts[1:], len(episode))
        return starts.astype(np.int64), ends.astype(np.int64)
