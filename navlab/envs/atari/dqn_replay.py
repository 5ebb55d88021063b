"""Imports the DQN-Replay dataset (Agarwal et al. 2020) into a play dataset (``navlab.storage``).

DQN-Replay is the logged replay buffer of Dopamine's DQN agents: per checkpoint ``i``, the
directory ``<Game>/<run>/replay_logs/`` holds gzipped ``.npy`` arrays
``$store$_observation_ckpt.<i>.gz`` ((N, 84, 84) uint8), ``$store$_action_ckpt.<i>.gz``
(int32), ``$store$_reward_ckpt.<i>.gz`` (float32) and ``$store$_terminal_ckpt.<i>.gz`` (uint8),
plus ``add_count_ckpt.<i>.gz`` (a scalar). d4rl-atari downloads the same arrays and caches them
as ``<game>/<run>/<i>/observation.gz`` (and action, reward, terminal; no add_count); both layouts
are read.

What the arrays hold, and what the importer makes of it:

- A row is (o_t, a_t, r_t, whether the episode ended after a_t): the recorder's convention
  (``navlab.envs.atari.record``), so the columns are the same. The rewards are stored as they
  are in the file, and Dopamine's runner clipped them to [-1, 1] before storing. Episodes cut
  by Dopamine's step cap are stored as terminal (the files cannot tell them apart).
- Each checkpoint is a circular buffer: with ``add_count >= N`` the oldest row sits at
  ``add_count % N``, and with ``add_count < N`` only the first ``add_count`` rows were ever
  written. Rows are imported in the order they were added. Without add_count, in file order.
- Dopamine pads the start of every episode with ``stack_size - 1 = 3`` all-zero transitions
  (zero frame, action 0, reward 0, not terminal), so that frame stacks never reach into the
  previous episode. These are not observations and are dropped: up to 3 such rows at the start
  of a checkpoint and right after each terminal.
- Checkpoints are imported one by one. An episode cut by a checkpoint's end is flagged
  ``truncated``; the rows at the start of a checkpoint that continue an episode of the previous
  checkpoint become an episode of their own (their ``step`` counts from that first row).
"""

from __future__ import annotations

import gzip
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import navlab
from navlab.envs.atari.record import COLUMNS, FRAME_SHAPE
from navlab.envs.atari.resume import resume_point
from navlab.storage import MANIFEST_NAME, ShardWriter

ARRAYS = ("observation", "action", "reward", "terminal")
ADD_COUNT = "add_count"
# Dopamine's Atari agents stack 4 frames, so the buffer pads each episode start with 3 rows.
PADDING = 3
# Frames gathered per write: bounds the copy made next to the checkpoint's own array.
CHUNK = 4096
SOURCE_FORMAT = "dqn_replay"
# What must agree for an import to be resumed.
RESUME_KEYS = ("source_format", "source", "game")

_DOPAMINE = re.compile(r"\$store\$_(?:observation|action|reward|terminal)_ckpt\.(\d+)\.gz")


def _dopamine_files(logs: Path, checkpoint: int) -> dict[str, Path]:
    files = {name: logs / f"$store$_{name}_ckpt.{checkpoint}.gz" for name in ARRAYS}
    return {**files, ADD_COUNT: logs / f"{ADD_COUNT}_ckpt.{checkpoint}.gz"}


def _d4rl_files(logs: Path, checkpoint: int) -> dict[str, Path]:
    return {name: logs / str(checkpoint) / f"{name}.gz" for name in ARRAYS}


def _find_checkpoints(source: Path) -> tuple[Path, str, list[int]]:
    """Locates the checkpoints under ``source``.

    Returns:
        (the directory holding them, "dopamine" or "d4rl", the checkpoint numbers found).
    """
    for logs in (source, source / "replay_logs"):
        found = {int(m[1]) for p in logs.glob("$store$_*") if (m := _DOPAMINE.fullmatch(p.name))}
        if found:
            return logs, "dopamine", sorted(found)
    if source.is_dir():
        found = {
            int(p.name)
            for p in source.iterdir()
            if p.name.isdigit() and any((p / f"{name}.gz").is_file() for name in ARRAYS)
        }
        if found:
            return source, "d4rl", sorted(found)
    raise FileNotFoundError(
        f"{source}: no DQN-Replay checkpoints, expected $store$_observation_ckpt.<i>.gz in it or "
        "in its replay_logs/, or d4rl-atari's <i>/observation.gz"
    )


def _load_array(path: Path) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path}: missing (each checkpoint needs {', '.join(ARRAYS)})")
    try:
        # np.load reads a non-seekable stream in small blocks into one array: no second copy.
        with gzip.open(path, "rb") as f:
            return np.load(f, allow_pickle=False)
    except (OSError, EOFError, ValueError) as e:
        raise ValueError(f"{path}: not a gzipped .npy array ({e})") from None


def _load_checkpoint(files: dict[str, Path]) -> tuple[dict[str, np.ndarray], int | None]:
    """Reads and checks one checkpoint's arrays.

    Returns:
        ({name: array} for ``ARRAYS``, the buffer's add_count or None where no file holds it).

    Raises:
        FileNotFoundError: an array file is missing.
        ValueError: an array has the wrong shape, length or dtype (naming its file).
    """
    arrays: dict[str, np.ndarray] = {}
    # The small arrays first, so that a broken checkpoint fails before the large read.
    for name in ("action", "reward", "terminal", "observation"):
        arrays[name] = arr = _load_array(files[name])
        if name == "observation":
            if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[1:] != FRAME_SHAPE:
                raise ValueError(
                    f"{files[name]}: expected uint8 frames of shape (N, 84, 84), "
                    f"got {arr.dtype} {arr.shape}"
                )
        elif arr.ndim != 1 or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
            raise ValueError(
                f"{files[name]}: expected a 1-D numeric array, got {arr.dtype} {arr.shape}"
            )
    n = len(arrays["observation"])
    for name in ("action", "reward", "terminal"):
        if len(arrays[name]) != n:
            raise ValueError(
                f"{files[name]}: holds {len(arrays[name])} rows, "
                f"{files['observation'].name} holds {n} frames"
            )
    if not np.issubdtype(arrays["action"].dtype, np.integer):
        raise ValueError(
            f"{files['action']}: expected integer actions, got {arrays['action'].dtype}"
        )
    add_count = None
    if ADD_COUNT in files and files[ADD_COUNT].is_file():
        count = _load_array(files[ADD_COUNT])
        if count.shape != () or not np.issubdtype(count.dtype, np.integer) or count < 0:
            raise ValueError(
                f"{files[ADD_COUNT]}: expected a non-negative integer scalar, "
                f"got {count.dtype} {count.shape}"
            )
        add_count = int(count)
    return arrays, add_count


def _chronological(n: int, add_count: int | None) -> np.ndarray:
    """Returns the buffer rows in the order they were added, (M,) int64."""
    if add_count is None:
        return np.arange(n)
    if add_count < n:
        return np.arange(add_count)
    cursor = add_count % n
    return np.concatenate([np.arange(cursor, n), np.arange(cursor)])


def _drop_padding(rows: np.ndarray, arrays: dict[str, np.ndarray]) -> np.ndarray:
    """Removes Dopamine's episode-start padding from ``rows`` (M,), buffer row indices."""
    obs, action, reward = arrays["observation"], arrays["action"], arrays["reward"]
    terminal = arrays["terminal"] != 0
    starts = np.concatenate([[0], np.flatnonzero(terminal[rows]) + 1])
    keep = np.ones(len(rows), dtype=bool)
    for start in starts:
        for pos in range(start, min(start + PADDING, len(rows))):
            r = rows[pos]
            if action[r] != 0 or reward[r] != 0 or terminal[r] or obs[r].any():
                break
            keep[pos] = False
    return rows[keep]


def _episode_columns(terminal: np.ndarray, first_episode: int) -> dict[str, np.ndarray]:
    """Splits rows into episodes at terminals.

    Args:
        terminal: (M,) bool, whether each row ended its episode.
        first_episode: global id of the first row's episode.

    Returns:
        The ``terminal``, ``truncated``, ``episode`` and ``step`` columns, each (M,).
    """
    m = len(terminal)
    new = np.ones(m, dtype=bool)
    new[1:] = terminal[:-1]
    local = np.cumsum(new) - 1
    step = np.arange(m) - np.flatnonzero(new)[local]
    truncated = np.zeros(m, dtype=bool)
    if m:
        truncated[-1] = not terminal[-1]
    return {
        "terminal": terminal,
        "truncated": truncated,
        "episode": first_episode + local,
        "step": step.astype(np.int32),
    }


def _write_rows(
    writer: ShardWriter,
    arrays: dict[str, np.ndarray],
    rows: np.ndarray,
    columns: dict[str, np.ndarray],
    skip: int,
    bar: tqdm,
) -> None:
    """Appends ``rows[skip:]`` of a checkpoint in chunks of ``CHUNK`` frames.

    Args:
        writer: the open dataset writer.
        arrays: the checkpoint's arrays.
        rows: (M,) buffer row index of each output row.
        columns: the episode columns of the output rows, each (M,).
        skip: output rows already in the dataset.
        bar: progress bar advanced by the rows written.
    """
    for begin in range(skip, len(rows), CHUNK):
        chunk = slice(begin, begin + CHUNK)
        idx = rows[chunk]
        writer.extend(
            arrays["observation"][idx],
            reward=arrays["reward"][idx].astype(np.float32),
            action=arrays["action"][idx],
            **{name: col[chunk] for name, col in columns.items()},
        )
        bar.update(len(idx))


def import_dqn_replay(
    source: str | Path,
    root: str | Path,
    *,
    game: str | None = None,
    checkpoints: Iterable[int] | None = None,
    shard_size: int = 10_000,
    progress: bool = True,
) -> Path:
    """Imports DQN-Replay checkpoints into the play dataset at ``root``, one at a time.

    Only one checkpoint's arrays are in memory at once (a real one is 1M frames, 7 GB).
    Calling again on the same ``root`` resumes: checkpoints listed in the manifest's
    ``meta["checkpoints"]`` are skipped, and one cut short by a crash or Ctrl-C (only its
    complete shards were kept) continues where it stopped, giving the same dataset as an
    uninterrupted import. If that checkpoint is no longer asked for, its last kept row is
    flagged truncated instead.

    Args:
        source: a ``replay_logs`` directory, its parent ``<Game>/<run>``, or a d4rl-atari
            ``<game>/<run>`` cache directory.
        root: the dataset directory.
        game: the game's name; by default the directory name above the run, e.g. ``Pong``
            for ``Pong/1/replay_logs``.
        checkpoints: checkpoint numbers to import, in this order; all found by default.
        shard_size: frames per shard.
        progress: show a progress bar per checkpoint.

    Returns:
        ``root`` as a Path.

    Raises:
        FileNotFoundError: no checkpoints under ``source``, or an asked-for one or one of its
            arrays is missing (naming the file).
        ValueError: an array has the wrong shape, length or dtype (naming the file), or
            ``root`` holds a dataset imported from another source or game.
    """
    source, root = Path(source), Path(root)
    logs, layout, found = _find_checkpoints(source)
    files_of = _dopamine_files if layout == "dopamine" else _d4rl_files
    wanted = found if checkpoints is None else [int(c) for c in checkpoints]
    if not wanted or len(set(wanted)) != len(wanted):
        raise ValueError(f"checkpoints: expected distinct checkpoint numbers, got {wanted}")
    for c in wanted:
        if c not in found:
            raise FileNotFoundError(
                f"{files_of(logs, c)['observation']}: missing, {logs} has checkpoints {found}"
            )
    run_dir = logs.parent if layout == "dopamine" and logs.name == "replay_logs" else logs
    game = game or run_dir.resolve().parent.name
    if not game:
        raise ValueError(f"{logs}: cannot tell the game from the path, pass game=")
    meta: dict[str, Any] = {
        "source": str(logs.resolve()),
        "source_format": SOURCE_FORMAT,
        "layout": layout,
        "game": game,
        "rows": "o_t, a_t, r_t (clipped to [-1, 1] by Dopamine), "
        "terminal/truncated: the episode ended after a_t",
        "padding_dropped": PADDING,
        "versions": {"navlab": navlab.__version__},
    }
    old, num_frames, next_episode, unflagged = resume_point(root, meta, RESUME_KEYS, "imported")
    done: list[int] = list(old.get("checkpoints", []))
    partial: dict[str, int] | None = old.get("partial")
    todo = [c for c in wanted if c not in done]
    if partial is not None and partial["checkpoint"] in todo:
        todo.remove(partial["checkpoint"])
        todo.insert(0, partial["checkpoint"])

    def writer(partial: dict[str, int] | None) -> ShardWriter:
        return ShardWriter(
            root,
            frame_shape=FRAME_SHAPE,
            columns=COLUMNS,
            shard_size=shard_size,
            meta={**meta, "checkpoints": list(done), "partial": partial},
        )

    def commit(flag_last: bool) -> None:
        # Rewrites the manifest without a partial checkpoint; rereads only the last shard.
        with writer(None) as w:
            if flag_last:
                w.amend_last(truncated=True)

    if partial is not None and partial["checkpoint"] not in todo:
        commit(unflagged)
        partial = None
    for c in todo:
        if partial is None:  # else: resuming this checkpoint
            partial = {"checkpoint": c, "start_frame": num_frames, "start_episode": next_episode}
        arrays, add_count = _load_checkpoint(files_of(logs, c))
        rows = _drop_padding(_chronological(len(arrays["observation"]), add_count), arrays)
        columns = _episode_columns(arrays["terminal"][rows] != 0, partial["start_episode"])
        skip = num_frames - partial["start_frame"]
        if skip > len(rows):
            raise ValueError(
                f"{root / MANIFEST_NAME}: holds {skip} rows of checkpoint {c}, "
                f"but {logs} has only {len(rows)}; the source changed"
            )
        with (
            writer(partial) as w,
            tqdm(
                total=len(rows),
                initial=skip,
                unit="frame",
                unit_scale=True,
                desc=f"{game} checkpoint {c}",
                disable=not progress,
            ) as bar,
        ):
            _write_rows(w, arrays, rows, columns, skip, bar)
            num_frames = w.num_frames
        if len(rows):
            next_episode = int(columns["episode"][-1]) + 1
        del arrays
        done.append(c)
        commit(False)
        partial = None
    return root
