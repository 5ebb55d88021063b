"""Where a play dataset that is being written (recorded or imported) stands, to resume it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from navlab.storage import MANIFEST_NAME, FrameDataset


class ResumePoint(NamedTuple):
    """The state of an existing play dataset (all zero/empty for a new one)."""

    meta: dict[str, Any]  # the stored manifest meta
    num_frames: int
    next_episode: int
    unflagged: bool  # the last row lacks an end flag (a crash ended a shard mid-episode)


def resume_point(
    root: Path, meta: Mapping[str, Any], keys: Sequence[str], made: str
) -> ResumePoint:
    """Reads the dataset at ``root`` and checks it was ``made`` (e.g. "recorded") like ``meta``.

    Raises:
        ValueError: a value under one of ``keys`` differs, naming the manifest and the key.
    """
    if not (root / MANIFEST_NAME).exists():
        return ResumePoint({}, 0, 0, False)
    ds = FrameDataset(root)
    old = ds.manifest["meta"]
    for key in keys:
        if old.get(key) != meta[key]:
            raise ValueError(
                f"{root / MANIFEST_NAME}: cannot resume, it was {made} with "
                f"{key}={old.get(key)!r}, not {meta[key]!r}"
            )
    if len(ds) == 0:
        return ResumePoint(old, 0, 0, False)
    # A crash keeps only complete shards, which can end inside an episode with no end flag.
    unflagged = not (ds.column("terminal")[-1] or ds.column("truncated")[-1])
    return ResumePoint(old, len(ds), int(ds.column("episode")[-1]) + 1, bool(unflagged))
