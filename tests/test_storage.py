"""Sharded frame datasets: round trips, gathers, frame stacks, resume and corruption errors."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from navlab.storage import (
    DatasetError,
    FrameDataset,
    ShardWriter,
    atomic_open,
    atomic_write_json,
    sha256_file,
)

SHAPE = (3, 4)
COLUMNS = {
    "reward": "float32",
    "terminal": "bool",
    "episode": "int64",
    "odometry": ("float32", (2,)),
}


def make_data(episode_lengths: list[int], seed: int = 0) -> tuple[np.ndarray, dict]:
    """Frames whose every pixel differs between frames, with random column values."""
    rng = np.random.default_rng(seed)
    n = sum(episode_lengths)
    frames = rng.integers(0, 256, size=(n, *SHAPE), dtype=np.uint8)
    episode = np.repeat(np.arange(len(episode_lengths)), episode_lengths)
    terminal = np.zeros(n, dtype=bool)
    terminal[np.cumsum(episode_lengths) - 1] = True
    cols = {
        "reward": rng.normal(size=n).astype(np.float32),
        "terminal": terminal,
        "episode": episode,
        "odometry": rng.normal(size=(n, 2)).astype(np.float32),
    }
    return frames, cols


def write(root: Path, frames: np.ndarray, cols: dict, *, shard_size: int, chunk: int = 4) -> None:
    with ShardWriter(root, frame_shape=SHAPE, columns=COLUMNS, shard_size=shard_size) as w:
        for a in range(0, len(frames), chunk):
            w.extend(frames[a : a + chunk], **{k: v[a : a + chunk] for k, v in cols.items()})


@pytest.fixture
def data() -> tuple[np.ndarray, dict]:
    return make_data([5, 1, 9, 7, 8])  # 30 frames


def test_round_trip_across_shards(tmp_path: Path, data) -> None:
    frames, cols = data
    # Chunks of 4 against shards of 7: chunks straddle shard boundaries; one frame via append.
    with ShardWriter(
        tmp_path, frame_shape=SHAPE, columns=COLUMNS, shard_size=7, meta={"a": 1}
    ) as w:
        w.append(frames[0], **{k: v[0] for k, v in cols.items()})
        for a in range(1, 30, 4):
            w.extend(frames[a : a + 4], **{k: v[a : a + 4] for k, v in cols.items()})
        assert w.num_frames == 30
    ds = FrameDataset(tmp_path)
    m = ds.manifest
    assert [s["num_frames"] for s in m["shards"]] == [7, 7, 7, 7, 2]
    assert (m["num_frames"], m["num_episodes"], m["meta"]) == (30, 5, {"a": 1})
    assert len(ds) == 30 and ds.frame_shape == SHAPE
    np.testing.assert_array_equal(ds.frames(np.arange(30)), frames)
    for name, values in cols.items():
        got = ds.column(name)
        assert got.dtype == values.dtype and got.shape == values.shape
        np.testing.assert_array_equal(got, values)
    # The manifest's hashes are those of the files on disk.
    entry = m["shards"][3]["files"]["frames"]
    assert entry["sha256"] == sha256_file(tmp_path / "frames-00003.npy")
    assert not list(tmp_path.glob(".*"))


def test_gather_random_indices_across_shards(tmp_path: Path, data) -> None:
    frames, cols = data
    write(tmp_path, frames, cols, shard_size=7)
    ds = FrameDataset(tmp_path)
    idx = np.random.default_rng(1).integers(0, 30, size=(5, 8))  # repeats and any order
    idx[0, :4] = [6, 7, 13, 14]  # both sides of two shard boundaries
    got = ds.frames(idx)
    assert got.shape == (5, 8, *SHAPE) and got.dtype == np.uint8
    np.testing.assert_array_equal(got, frames[idx])
    assert ds.frames(np.array([], dtype=np.int64)).shape == (0, *SHAPE)
    with pytest.raises(IndexError, match=r"\[0, 30\)"):
        ds.frames([0, 30])


def test_stacked_repeats_the_episode_start(tmp_path: Path) -> None:
    frames, cols = make_data([3, 1, 4])  # episodes: 0 0 0 | 1 | 2 2 2 2
    write(tmp_path, frames, cols, shard_size=3)  # the last episode spans two shards
    ds = FrameDataset(tmp_path)
    query = np.array([0, 2, 3, 4, 6, 7])
    expected = np.array([[0, 0, 0], [0, 1, 2], [3, 3, 3], [4, 4, 4], [4, 5, 6], [5, 6, 7]])
    got = ds.stacked(query, k=3)
    assert got.shape == (6, 3, *SHAPE)
    np.testing.assert_array_equal(got, frames[expected])
    np.testing.assert_array_equal(ds.stacked([7], k=1), frames[[[7]]])
    starts, ends = ds.episodes()
    np.testing.assert_array_equal(starts, [0, 3, 4])
    np.testing.assert_array_equal(ends, [3, 4, 8])
    assert ds.manifest["num_episodes"] == 3


def test_episodes_reject_non_contiguous_ids(tmp_path: Path) -> None:
    frames, cols = make_data([2, 2])
    cols["episode"] = np.array([0, 1, 0, 1])
    write(tmp_path, frames, cols, shard_size=3)
    with pytest.raises(DatasetError, match="not contiguous"):
        FrameDataset(tmp_path).episodes()


def test_resume_after_exception_matches_uninterrupted_write(tmp_path: Path, data) -> None:
    frames, cols = data
    write(tmp_path / "whole", frames, cols, shard_size=5)
    root = tmp_path / "resumed"

    class Crash(Exception):
        pass

    with (
        pytest.raises(Crash),
        ShardWriter(root, frame_shape=SHAPE, columns=COLUMNS, shard_size=5) as w,
    ):
        for i in range(23):
            w.append(frames[i], **{k: v[i] for k, v in cols.items()})
        raise Crash
    # The 3 frames of the unfinished shard are gone; what remains is a valid dataset.
    ds = FrameDataset(root, verify=True)
    assert len(ds) == 20 and len(ds.manifest["shards"]) == 4
    np.testing.assert_array_equal(ds.frames(np.arange(20)), frames[:20])
    # A leftover temporary file of a crash is removed when a writer opens the directory.
    (root / ".frames-00004.npy.0123abcd.tmp").write_bytes(b"half")
    with ShardWriter(root, frame_shape=SHAPE, columns=COLUMNS, shard_size=5) as w:
        assert w.num_frames == 20
        assert not list(root.glob(".*.tmp"))
        w.extend(frames[20:], **{k: v[20:] for k, v in cols.items()})
    assert FrameDataset(root).content_hash == FrameDataset(tmp_path / "whole").content_hash


def test_resume_continues_a_partial_last_shard(tmp_path: Path, data) -> None:
    frames, cols = data
    write(tmp_path / "whole", frames, cols, shard_size=7)
    root = tmp_path / "resumed"
    write(root, frames[:12], {k: v[:12] for k, v in cols.items()}, shard_size=7)
    assert [s["num_frames"] for s in FrameDataset(root).manifest["shards"]] == [7, 5]
    write(root, frames[12:], {k: v[12:] for k, v in cols.items()}, shard_size=7)
    ds = FrameDataset(root, verify=True)
    assert [s["num_frames"] for s in ds.manifest["shards"]] == [7, 7, 7, 7, 2]
    assert ds.manifest["num_episodes"] == 5
    assert ds.content_hash == FrameDataset(tmp_path / "whole").content_hash


def test_resume_rejects_a_different_layout(tmp_path: Path, data) -> None:
    frames, cols = data
    write(tmp_path, frames, cols, shard_size=7)
    with pytest.raises(ValueError, match="frame_shape"):
        ShardWriter(tmp_path, frame_shape=(4, 3), columns=COLUMNS, shard_size=7)
    with pytest.raises(ValueError, match="columns"):
        ShardWriter(tmp_path, frame_shape=SHAPE, columns={**COLUMNS, "x": "int8"}, shard_size=7)
    with pytest.raises(ValueError, match="shard_size"):
        ShardWriter(tmp_path, frame_shape=SHAPE, columns=COLUMNS, shard_size=8)


def test_amend_last_after_resume(tmp_path: Path, data) -> None:
    frames, cols = data
    write(tmp_path, frames[:14], {k: v[:14] for k, v in cols.items()}, shard_size=7)
    with ShardWriter(tmp_path, frame_shape=SHAPE, columns=COLUMNS, shard_size=7) as w:
        # The last frame ends a complete shard, yet is back in memory after resuming.
        w.amend_last(terminal=True, reward=-2.0)
    ds = FrameDataset(tmp_path, verify=True)
    assert ds.column("terminal")[13] and ds.column("reward")[13] == -2.0
    np.testing.assert_array_equal(ds.column("reward")[:13], cols["reward"][:13])


def test_writer_rejects_bad_input(tmp_path: Path, data) -> None:
    frames, cols = data
    one = {k: v[:1] for k, v in cols.items()}
    with ShardWriter(tmp_path, frame_shape=SHAPE, columns=COLUMNS, shard_size=7) as w:
        with pytest.raises(ValueError, match="uint8"):
            w.extend(frames[:1].astype(np.float32), **one)
        with pytest.raises(ValueError, match="uint8"):
            w.extend(frames[:1, :2], **one)
        with pytest.raises(ValueError, match="missing \\['reward'\\]"):
            w.extend(frames[:1], **{k: v for k, v in one.items() if k != "reward"})
        with pytest.raises(TypeError, match="'episode'"):
            w.extend(frames[:1], **{**one, "episode": np.array([0.5])})
        with pytest.raises(ValueError, match="'odometry'"):
            w.extend(frames[:2], **{**{k: v[:2] for k, v in cols.items()}, "odometry": [1, 2, 3]})
        with pytest.raises(RuntimeError, match="amend_last"):
            w.amend_last(terminal=True)  # nothing written yet
        assert w.num_frames == 0
    with pytest.raises(ValueError, match="column 'frames'"):
        ShardWriter(tmp_path / "b", frame_shape=SHAPE, columns={"frames": "int8"})


def test_empty_dataset_is_valid(tmp_path: Path) -> None:
    with ShardWriter(tmp_path, frame_shape=SHAPE, columns=COLUMNS, shard_size=7):
        pass
    ds = FrameDataset(tmp_path)
    assert len(ds) == 0 and ds.manifest["num_episodes"] == 0
    assert ds.column("odometry").shape == (0, 2)
    assert ds.frames([]).shape == (0, *SHAPE)


@pytest.fixture
def written(tmp_path: Path, data) -> Path:
    frames, cols = data
    write(tmp_path, frames, cols, shard_size=7)
    return tmp_path


def test_truncated_shard_names_the_file(written: Path) -> None:
    path = written / "reward-00001.npy"
    size = path.stat().st_size
    with open(path, "r+b") as f:
        f.truncate(size - 3)
    with pytest.raises(DatasetError, match=rf"reward-00001\.npy: {size - 3} bytes.*expects {size}"):
        FrameDataset(written)


def test_missing_shard_names_the_file(written: Path) -> None:
    (written / "frames-00002.npy").unlink()
    with pytest.raises(DatasetError, match=r"frames-00002\.npy: missing"):
        FrameDataset(written)


def test_missing_or_invalid_manifest_names_the_file(written: Path) -> None:
    manifest = written / "manifest.json"
    text = manifest.read_text()
    manifest.write_text(text[: len(text) // 2])
    with pytest.raises(DatasetError, match=r"manifest\.json: not valid JSON"):
        FrameDataset(written)
    manifest.write_text(json.dumps({**json.loads(text), "format": "other"}))
    with pytest.raises(DatasetError, match=r"manifest\.json: expected format 'navlab.frames'"):
        FrameDataset(written)
    bad = json.loads(text)
    del bad["shards"][1]["files"]["terminal"]
    manifest.write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match=r"shards\[1\] files: missing key 'terminal'"):
        FrameDataset(written)
    manifest.unlink()
    with pytest.raises(FileNotFoundError, match=r"manifest\.json does not exist"):
        FrameDataset(written)


def test_verify_detects_a_flipped_byte(written: Path) -> None:
    path = written / "frames-00001.npy"
    raw = bytearray(path.read_bytes())
    raw[-5] ^= 0x01
    path.write_bytes(bytes(raw))
    FrameDataset(written)  # same size: only the hash can tell
    with pytest.raises(DatasetError, match=r"frames-00001\.npy: SHA-256 differs"):
        FrameDataset(written, verify=True)


def test_pickled_dataset_reopens_its_files(written: Path, data) -> None:
    frames, _ = data
    ds = FrameDataset(written)
    fresh = len(pickle.dumps(ds))
    ds.frames(np.arange(30))  # opens every shard's file
    ds.column("reward")
    blob = pickle.dumps(ds)
    # Neither the open files nor the cached columns travel: the pickle did not grow.
    assert len(blob) == fresh
    copy = pickle.loads(blob)
    np.testing.assert_array_equal(copy.frames([29, 0, 8]), frames[[29, 0, 8]])
    assert copy.content_hash == ds.content_hash


def test_atomic_open_leaves_the_old_file_on_error(tmp_path: Path) -> None:
    path = tmp_path / "x.json"
    atomic_write_json(path, {"v": 1})
    with pytest.raises(RuntimeError), atomic_open(path, "w") as f:
        f.write("{partial")
        raise RuntimeError
    assert json.loads(path.read_text()) == {"v": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]


def test_gathers_read_frames_without_mapping_the_files(written: Path, data) -> None:
    frames = data[0]
    ds = FrameDataset(written)
    rng = np.random.default_rng(0)
    for _ in range(20):
        idx = rng.integers(0, len(ds), (3, 5))
        np.testing.assert_array_equal(ds.frames(idx), frames[idx])
    # Repeated and consecutive indices, across shard boundaries, in any order.
    idx = np.array([13, 6, 7, 8, 8, 29, 0, 0, 14])
    np.testing.assert_array_equal(ds.frames(idx), frames[idx])
    # Nothing of the dataset is mapped into the process (page cache stays outside its memory).
    assert str(written) not in Path("/proc/self/maps").read_text()
    ds.close()
    np.testing.assert_array_equal(ds.frames([5]), frames[[5]])
