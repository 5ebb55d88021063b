"""A campus session's images as a play frame dataset, and multi-view sampling over it.

:func:`write_campus_frames` turns a session (``images/cam<id>-<stamp_ns>.jpg`` with ``sync.json``
and, after :func:`navlab.campus.session.build_sectors`, ``sequence_graph.json``) into a
:class:`~navlab.storage.FrameDataset` of (3, size, size) RGB frames with the play layout, so every
play sampler (TCN, VEP, uniform, ...) reads it. One episode per (sector, camera), or per camera
without a sequence graph; rows in time order on the LiDAR clock. Columns:

    camera (int64)     camera id
    stamp_ns (int64)   the image's stamp on the LiDAR clock (sync.json applied)
    sector (int64)     sector id, -1 without a sequence graph
    episode (int64)    0, 1, ... in (sector, camera) order
    reward (float32)   0
    terminal (bool)    False: a recording ends nowhere in particular
    truncated (bool)   True on each episode's last row

Multi-view batches need each frame's camera and stamp, which :class:`PlayIndex` does not carry:
:class:`CampusIndex` adds them, and ``datamodules.campus.CampusDataModule`` hands one to every
sampler factory, so :class:`MultiViewSampler` is configured like any other sampler
(``_target_: navlab.campus.frames.MultiViewSampler``, ``_partial_: true``).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from navlab.campus.sectors import SEQUENCE_GRAPH, read_sequence_graph
from navlab.campus.session import image_stamps
from navlab.campus.sync import session_images
from navlab.samplers.index import PlayIndex
from navlab.storage import MANIFEST_NAME, FrameDataset, ShardWriter, sha256_file

SOURCE = "navlab.campus.frames/1"
COLUMNS = {
    "camera": np.int64,
    "stamp_ns": np.int64,
    "sector": np.int64,
    "episode": np.int64,
    "reward": np.float32,
    "terminal": np.bool_,
    "truncated": np.bool_,
}
# Files whose content decides the dataset: a re-synced or re-sectored session is rebuilt.
_INPUTS = ("manifest.json", "sync.json", SEQUENCE_GRAPH)


def load_frame(path: Path, size: int) -> np.ndarray:
    """Reads a JPEG as a (3, size, size) uint8 RGB frame (cv2.INTER_AREA)."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise ValueError(f"{path}: cannot decode the image")
    image = cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB).transpose(2, 0, 1))


def _source(session: Path, size: int) -> dict[str, Any]:
    """What the dataset is made of; a complete session only."""
    path = session / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (run navlab-data data=campus_ingest first)")
    manifest = json.loads(path.read_text())
    if not manifest.get("complete"):
        raise ValueError(f"{path}: the session is incomplete (its ingest did not finish)")
    return {
        "source": SOURCE,
        "session": str(session.resolve()),
        "session_complete": True,
        "size": size,
        "sha256": {n: sha256_file(session / n) for n in _INPUTS if (session / n).is_file()},
    }


def _episodes(session: Path) -> list[tuple[int, int, list[tuple[int, Path]]]]:
    """(sector, camera, [(synced stamp, file), ...] in time order) per episode, in order."""
    files = session_images(session)
    synced = image_stamps(session)
    graph_path = session / SEQUENCE_GRAPH
    if not graph_path.is_file():
        return [
            (-1, cam, list(zip(synced[cam].tolist(), (p for _, p in files[cam]), strict=True)))
            for cam in files
        ]
    nodes = sorted(read_sequence_graph(graph_path).nodes, key=lambda s: s.image_first_ns)
    firsts = np.array([s.image_first_ns for s in nodes], np.int64)
    lasts = np.array([s.image_last_ns for s in nodes], np.int64)
    episodes = []
    for k, sector in enumerate(nodes):
        for cam in files:
            t = synced[cam]
            mine = np.flatnonzero((t >= firsts[k]) & (t <= lasts[k]))
            if len(mine):
                episodes.append((sector.index, cam, [(int(t[i]), files[cam][i][1]) for i in mine]))
    covered = sum(len(e[2]) for e in episodes)
    total = sum(len(v) for v in files.values())
    if covered != total:
        raise ValueError(
            f"{graph_path}: its sectors hold {covered} of the session's {total} images; "
            "rebuild it (navlab-data data=campus_sectors)"
        )
    return episodes


def write_campus_frames(
    session: str | Path,
    out: str | Path,
    *,
    size: int = 84,
    shard_size: int = 10_000,
    overwrite: bool = False,
    progress: bool = True,
) -> Path:
    """Writes a session's images as a play frame dataset (layout in the module docstring).

    Frames stream through a :class:`ShardWriter` into ``.<out>.partial`` beside ``out``, renamed
    to ``out`` once complete, so ``out`` only ever holds a whole dataset.

    Args:
        session: an ingested session with ``sync.json`` (and optionally ``sequence_graph.json``).
        out: the dataset directory.
        size: frames are (3, size, size).
        shard_size: frames per shard (memory: about shard_size * 3 * size^2 bytes).
        overwrite: replace an ``out`` made from other session files or settings.
        progress: show a progress bar.

    Returns:
        ``out``.

    Raises:
        ValueError: the session is incomplete, its sequence graph misses images, or ``out``
            holds another dataset and ``overwrite`` is false.
    """
    session, out = Path(session), Path(out)
    if size < 1:
        raise ValueError(f"size: expected >= 1, got {size}")
    meta = _source(session, size)
    if (out / MANIFEST_NAME).is_file():
        if FrameDataset(out).manifest["meta"] == meta:
            return out
        if not overwrite:
            raise ValueError(
                f"{out}: holds frames of another session or settings; pass overwrite=True "
                "(data.overwrite=true) to replace them"
            )
    episodes = _episodes(session)
    tmp = out.with_name(f".{out.name}.partial")
    shutil.rmtree(tmp, ignore_errors=True)  # a crashed earlier run's leftovers
    bar = tqdm(
        total=sum(len(e[2]) for e in episodes), desc="frames", unit="img", disable=not progress
    )
    with ShardWriter(
        tmp, frame_shape=(3, size, size), columns=COLUMNS, shard_size=shard_size, meta=meta
    ) as writer:
        for episode, (sector, cam, rows) in enumerate(episodes):
            for i, (stamp, path) in enumerate(rows):
                writer.append(
                    load_frame(path, size),
                    camera=cam,
                    stamp_ns=stamp,
                    sector=sector,
                    episode=episode,
                    reward=np.float32(0),
                    terminal=False,
                    truncated=i == len(rows) - 1,
                )
                bar.update()
    bar.close()
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return out


@dataclasses.dataclass(frozen=True)
class CampusIndex(PlayIndex):
    """A :class:`PlayIndex` that also knows each frame's camera and stamp.

    Attributes:
        camera: (N,) int64 camera id of every frame.
        stamp_ns: (N,) int64 stamp of every frame on its session's LiDAR clock.
    """

    camera: np.ndarray
    stamp_ns: np.ndarray

    def __post_init__(self) -> None:
        super().__post_init__()
        n = len(self.reward)
        if len(self.camera) != n or len(self.stamp_ns) != n:
            raise ValueError("CampusIndex: camera and stamp_ns need one entry per frame")

    @classmethod
    def of(cls, index: PlayIndex, camera: np.ndarray, stamp_ns: np.ndarray) -> CampusIndex:
        """``index`` with the per-frame ``camera`` (N,) and ``stamp_ns`` (N,) added."""
        fields = {f.name: getattr(index, f.name) for f in dataclasses.fields(PlayIndex)}
        return cls(
            **fields,
            camera=np.asarray(camera, np.int64),
            stamp_ns=np.asarray(stamp_ns, np.int64),
        )


class MultiViewSampler:
    """Draws a moment and returns every camera's frame nearest it (multi-view batches).

    A moment is a frame drawn uniformly from the split's frames that every camera sees: each
    camera has a frame of the same session (task) within ``max_dt_s`` of it in the split. For
    each camera the frame nearest that moment is returned under ``view_<i>`` (i = 1.. in the
    order of ``cameras``), so with ``max_dt_s`` half a frame period the views lie within one
    frame period of each other.

    Args:
        index: the split; a :class:`CampusIndex` (``CampusDataModule`` gives one).
        cameras: camera ids, one view each; default: every camera in the index.
        max_dt_s: how far a view may lie from the moment; default: half the median time between
            consecutive frames of a camera.

    Raises:
        TypeError: ``index`` lacks the camera and stamp columns.
        ValueError: a camera is missing, or no moment is seen by every camera.
    """

    def __init__(
        self,
        index: PlayIndex,
        *,
        cameras: Sequence[int] | None = None,
        max_dt_s: float | None = None,
    ) -> None:
        if not isinstance(index, CampusIndex):
            raise TypeError(
                "MultiViewSampler needs each frame's camera and stamp: use it with "
                "datamodules.campus.CampusDataModule (data=campus_frames)"
            )
        frames = np.concatenate(
            [np.arange(a, b) for a, b in zip(index.starts, index.ends, strict=True)]
            or [np.zeros(0, np.int64)]
        )
        # The session (task) of every split frame, from its episode.
        task = np.repeat(index.task, index.ends - index.starts)
        cam, t = index.camera[frames], index.stamp_ns[frames]
        present = sorted(int(c) for c in np.unique(cam))
        self.cameras = present if cameras is None else [int(c) for c in cameras]
        missing = sorted(set(self.cameras) - set(present))
        if missing or not self.cameras:
            raise ValueError(
                f"objective.sampler.cameras: no frames of camera(s) {missing or '(none)'} in the "
                f"split; it has {present}"
            )
        self.frame_keys = tuple(f"view_{i}" for i in range(1, len(self.cameras) + 1))
        groups = {}  # (task, camera) -> split frames in time order
        for key in {(int(a), int(b)) for a, b in zip(task, cam, strict=True)}:
            sel = np.flatnonzero((task == key[0]) & (cam == key[1]))
            groups[key] = sel[np.argsort(t[sel], kind="stable")]
        if max_dt_s is None:
            gaps = np.concatenate([np.diff(t[g]) for g in groups.values()])
            max_dt_ns = float(np.median(gaps)) / 2 if len(gaps) else 0.0
        else:
            max_dt_ns = max_dt_s * 1e9
        views = np.empty((len(frames), len(self.cameras)), np.int64)
        ok = np.ones(len(frames), bool)
        for j, c in enumerate(self.cameras):
            for k in np.unique(task):
                moment = np.flatnonzero(task == k)
                g = groups.get((int(k), c))
                if g is None:
                    ok[moment] = False
                    continue
                near = _nearest(t[g], t[moment])
                views[moment, j] = g[near]
                ok[moment] &= np.abs(t[g][near] - t[moment]) <= max_dt_ns
        if not ok.any():
            raise ValueError(
                f"MultiViewSampler: no moment of the split has a frame of every camera "
                f"{self.cameras} within {max_dt_ns / 1e9:.4f} s"
            )
        self._views = frames[views[ok]]

    @property
    def num_moments(self) -> int:
        """How many moments (split frames seen by every camera) the sampler draws from."""
        return len(self._views)

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Draws ``n`` moments.

        Args:
            rng: the generator that fixes every choice.
            n: number of moments.

        Returns:
            ``{view_i: (n,) int64}`` global frame indices, one key per camera.
        """
        drawn = self._views[rng.integers(0, len(self._views), size=n)]
        return {key: drawn[:, j] for j, key in enumerate(self.frame_keys)}


def _nearest(sorted_t: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Index into ``sorted_t`` (ascending, non-empty) of the value nearest each ``query``."""
    if len(sorted_t) == 1:
        return np.zeros(len(query), np.int64)
    right = np.clip(np.searchsorted(sorted_t, query), 1, len(sorted_t) - 1)
    left = right - 1
    return np.where(query - sorted_t[left] <= sorted_t[right] - query, left, right)
