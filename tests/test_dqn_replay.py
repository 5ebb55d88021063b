"""DQN-Replay importer: fake replay logs written the way Dopamine's logged buffer writes them."""

from __future__ import annotations

import gzip
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from navlab.envs.atari import dqn_replay, import_dqn_replay, record_play
from navlab.storage import FrameDataset, ShardWriter

CAPACITY = 300
STACK = 4


def save_gz(path: Path, array: np.ndarray) -> None:
    with gzip.open(path, "wb") as f:
        np.save(f, array, allow_pickle=False)


class LoggedBuffer:
    """A stand-in for Dopamine's logged circular buffer, written from its documented behaviour.

    Every episode start gets STACK - 1 zero transitions; the buffer is logged to disk whenever
    an add leaves add_count % capacity == capacity - 1. Unwritten slots hold 77 so that reading
    them shows up. ``expected[k]`` lists the real transition ids of checkpoint ``k``: those
    added in the last ``capacity`` slots before the log, oldest first.
    """

    def __init__(self, logs: Path, capacity: int = CAPACITY) -> None:
        self.logs, self.capacity = logs, capacity
        self.observation = np.full((capacity, 84, 84), 77, np.uint8)
        self.action = np.full(capacity, 77, np.int32)
        self.reward = np.full(capacity, 77, np.float32)
        self.terminal = np.zeros(capacity, np.uint8)
        self.add_count = 0
        self.added_at: list[int] = []  # add counter of each real transition
        self.expected: list[list[int]] = []

    def _add(self, obs, action, reward, terminal) -> None:
        c = self.add_count % self.capacity
        self.observation[c], self.action[c] = obs, action
        self.reward[c], self.terminal[c] = reward, terminal
        self.add_count += 1

    def add(self, obs, action, reward, terminal) -> None:
        if self.add_count == 0 or self.terminal[(self.add_count - 1) % self.capacity]:
            for _ in range(STACK - 1):
                self._add(0, 0, 0.0, 0)
        self.added_at.append(self.add_count)
        self._add(obs, action, reward, terminal)
        if self.add_count % self.capacity == self.capacity - 1:
            self._log()

    def _log(self) -> None:
        k = len(self.expected)
        for name in dqn_replay.ARRAYS:
            save_gz(self.logs / f"$store$_{name}_ckpt.{k}.gz", getattr(self, name))
        save_gz(self.logs / f"add_count_ckpt.{k}.gz", np.array(self.add_count))
        low = self.add_count - min(self.add_count, self.capacity)
        self.expected.append([i for i, at in enumerate(self.added_at) if at >= low])


def fake_frame(i: int) -> np.ndarray:
    """A distinct, never all-zero frame for real transition ``i``."""
    frame = np.random.default_rng(i).integers(0, 256, (84, 84), dtype=np.uint8)
    frame[0, 0] = 1 + i % 255
    return frame


@pytest.fixture(scope="module")
def replay(tmp_path_factory) -> tuple[Path, dict[str, np.ndarray], list[list[int]]]:
    """Pong/1/replay_logs with two logged checkpoints; returns (logs, transitions, expected)."""
    logs = tmp_path_factory.mktemp("dqn") / "Pong" / "1" / "replay_logs"
    logs.mkdir(parents=True)
    buf = LoggedBuffer(logs)
    rng = np.random.default_rng(0)
    n = 640
    # Episodes of 20..120 steps; a few terminals per checkpoint.
    ends = np.cumsum(rng.integers(20, 120, 20))
    terminal = np.isin(np.arange(n), ends - 1)
    action = rng.integers(0, 6, n).astype(np.int32)
    reward = rng.choice(np.float32([-1, 0, 0, 1]), n)
    for i in range(n):
        buf.add(fake_frame(i), action[i], reward[i], int(terminal[i]))
    assert len(buf.expected) == 2
    data = {"action": action, "reward": reward, "terminal": terminal}
    return logs, data, buf.expected


def expected_columns(ids: list[int], terminal: np.ndarray, first_episode: int) -> dict:
    """Episodes and steps of one checkpoint's transitions, by a plain loop."""
    episode, step, trunc = [], [], []
    ep, s = first_episode, 0
    for j, i in enumerate(ids):
        episode.append(ep)
        step.append(s)
        trunc.append(j == len(ids) - 1 and not terminal[i])
        ep, s = (ep + 1, 0) if terminal[i] else (ep, s + 1)
    return {"episode": episode, "step": step, "truncated": trunc}


def import_(source: Path, root: Path, **kwargs) -> FrameDataset:
    import_dqn_replay(source, root, shard_size=64, progress=False, **kwargs)
    return FrameDataset(root, verify=True)


def test_round_trip(replay, tmp_path) -> None:
    logs, data, expected = replay
    ds = import_(logs, tmp_path / "ds")
    ids = [i for ckpt in expected for i in ckpt]
    assert len(ds) == len(ids) == len(set(ids))
    np.testing.assert_array_equal(ds.frames(np.arange(len(ds))), [fake_frame(i) for i in ids])
    np.testing.assert_array_equal(ds.column("action"), data["action"][ids])
    np.testing.assert_array_equal(ds.column("reward"), data["reward"][ids])
    np.testing.assert_array_equal(ds.column("terminal"), data["terminal"][ids])
    want = expected_columns(expected[0], data["terminal"], 0)
    later = expected_columns(expected[1], data["terminal"], want["episode"][-1] + 1)
    for name in ("episode", "step", "truncated"):
        np.testing.assert_array_equal(ds.column(name), want[name] + later[name], err_msg=name)
    assert ds.column_names == list(dqn_replay.COLUMNS)
    assert ds.manifest["num_episodes"] == later["episode"][-1] + 1
    meta = ds.manifest["meta"]
    assert meta["game"] == "Pong" and meta["source_format"] == "dqn_replay"
    assert meta["checkpoints"] == [0, 1] and meta["partial"] is None
    assert meta["source"] == str(logs.resolve())


def test_parent_directory_and_order(replay, tmp_path) -> None:
    logs, _, expected = replay
    ds = import_(logs.parent, tmp_path / "ds", checkpoints=[1, 0], game="PongX")
    assert ds.manifest["meta"]["game"] == "PongX"
    ids = expected[1] + expected[0]
    np.testing.assert_array_equal(
        ds.frames([0, len(ds) - 1]), [fake_frame(ids[0]), fake_frame(ids[-1])]
    )


def test_resume_skips_imported_checkpoints(replay, tmp_path, monkeypatch) -> None:
    logs, _, _ = replay
    whole = import_(logs, tmp_path / "whole")
    part = import_(logs, tmp_path / "part", checkpoints=[0])
    assert part.manifest["meta"]["checkpoints"] == [0]
    assert part.column("truncated")[-1]
    resumed = import_(logs, tmp_path / "part")
    assert resumed.content_hash == whole.content_hash
    assert resumed.manifest["meta"] == whole.manifest["meta"]

    def unexpected(files):
        raise AssertionError(f"re-read {files['observation']}")

    monkeypatch.setattr(dqn_replay, "_load_checkpoint", unexpected)
    again = import_(logs, tmp_path / "part")
    assert again.content_hash == whole.content_hash


class Crash(Exception):
    pass


def crash_after(monkeypatch, calls: int) -> None:
    """Makes the importer's ShardWriter.extend raise on its ``calls``-th call."""
    seen = []
    original = ShardWriter.extend

    def extend(self, frames, **columns):
        seen.append(1)
        if len(seen) == calls:
            raise Crash
        original(self, frames, **columns)

    monkeypatch.setattr(ShardWriter, "extend", extend)


def test_crash_mid_checkpoint_resumes_exactly(replay, tmp_path, monkeypatch) -> None:
    logs, _, expected = replay
    whole = import_(logs, tmp_path / "whole")
    monkeypatch.setattr(dqn_replay, "CHUNK", 50)
    with monkeypatch.context() as m:
        # Checkpoint 0 takes 6 chunks of 50; crash in checkpoint 1's third.
        crash_after(m, 6 + 3)
        with pytest.raises(Crash):
            import_(logs, tmp_path / "ds")
    cut = FrameDataset(tmp_path / "ds", verify=True)
    meta = cut.manifest["meta"]
    assert meta["checkpoints"] == [0]
    assert meta["partial"] == {
        "checkpoint": 1,
        "start_frame": len(expected[0]),
        "start_episode": int(cut.column("episode")[len(expected[0]) - 1]) + 1,
    }
    # Only complete shards survive: a multiple of 64 frames, part of checkpoint 1.
    assert len(cut) % 64 == 0 and len(expected[0]) < len(cut) < len(whole)
    resumed = import_(logs, tmp_path / "ds")
    assert resumed.content_hash == whole.content_hash
    assert resumed.manifest["meta"] == whole.manifest["meta"]


def test_abandoned_partial_checkpoint_is_flagged_truncated(replay, tmp_path, monkeypatch) -> None:
    logs, _, expected = replay
    monkeypatch.setattr(dqn_replay, "CHUNK", 50)
    with monkeypatch.context() as m:
        crash_after(m, 6 + 3)
        with pytest.raises(Crash):
            import_(logs, tmp_path / "ds")
    before = FrameDataset(tmp_path / "ds")
    n = len(before)
    assert not (before.column("terminal")[-1] or before.column("truncated")[-1])
    ds = import_(logs, tmp_path / "ds", checkpoints=[0])
    assert len(ds) == n and ds.column("truncated")[-1]
    np.testing.assert_array_equal(ds.column("truncated")[:-1], before.column("truncated")[:-1])
    assert ds.manifest["meta"]["checkpoints"] == [0] and ds.manifest["meta"]["partial"] is None


def test_padding_dropped_but_black_frames_kept(tmp_path) -> None:
    """d4rl-atari cache layout, file order (no add_count), hand-made rows."""
    black = np.zeros((84, 84), np.uint8)
    f = [fake_frame(i) for i in range(4)]
    # pad pad pad f0 f1(T) pad pad pad black(a=0,r=0) f2 black f3 — and no trailing terminal.
    obs = np.stack([black] * 3 + [f[0], f[1]] + [black] * 4 + [f[2], black, f[3]])
    action = np.int32([0, 0, 0, 1, 2, 0, 0, 0, 0, 3, 0, 4])
    reward = np.float32([0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, -1])
    terminal = np.uint8([0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0])
    epoch = tmp_path / "breakout" / "1" / "7"
    epoch.mkdir(parents=True)
    for name, arr in zip(dqn_replay.ARRAYS, (obs, action, reward, terminal), strict=True):
        save_gz(epoch / f"{name}.gz", arr)
    ds = import_(epoch.parent, tmp_path / "ds")
    kept = [3, 4, 8, 9, 10, 11]
    np.testing.assert_array_equal(ds.frames(np.arange(len(ds))), obs[kept])
    np.testing.assert_array_equal(ds.column("action"), action[kept])
    np.testing.assert_array_equal(ds.column("episode"), [0, 0, 1, 1, 1, 1])
    np.testing.assert_array_equal(ds.column("step"), [0, 1, 0, 1, 2, 3])
    np.testing.assert_array_equal(ds.column("terminal"), [0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(ds.column("truncated"), [0, 0, 0, 0, 0, 1])
    meta = ds.manifest["meta"]
    assert meta["game"] == "breakout" and meta["layout"] == "d4rl" and meta["checkpoints"] == [7]


@pytest.fixture
def copy(replay, tmp_path) -> Path:
    """A writable copy of the fake replay logs."""
    return Path(shutil.copytree(replay[0], tmp_path / "Pong" / "1" / "replay_logs"))


def test_missing_array_names_the_file(copy, tmp_path) -> None:
    (copy / "$store$_reward_ckpt.1.gz").unlink()
    with pytest.raises(FileNotFoundError, match=r"\$store\$_reward_ckpt\.1\.gz: missing"):
        import_dqn_replay(copy, tmp_path / "ds", progress=False)
    # Checkpoint 0 was complete and stays imported.
    assert FrameDataset(tmp_path / "ds").manifest["meta"]["checkpoints"] == [0]


def test_mismatched_length_names_the_file(copy, tmp_path) -> None:
    save_gz(copy / "$store$_terminal_ckpt.0.gz", np.zeros(CAPACITY - 1, np.uint8))
    with pytest.raises(ValueError, match=r"terminal_ckpt\.0\.gz: holds 299 rows.* 300 frames"):
        import_dqn_replay(copy, tmp_path / "ds", progress=False)


def test_wrong_frame_shape_names_the_file(copy, tmp_path) -> None:
    save_gz(copy / "$store$_observation_ckpt.0.gz", np.zeros((CAPACITY, 84, 80), np.uint8))
    with pytest.raises(ValueError, match=r"observation_ckpt\.0\.gz: expected uint8 .*84, 80"):
        import_dqn_replay(copy, tmp_path / "ds", progress=False)


def test_not_gzip_names_the_file(copy, tmp_path) -> None:
    (copy / "$store$_action_ckpt.0.gz").write_bytes(b"not gzip")
    with pytest.raises(ValueError, match=r"action_ckpt\.0\.gz: not a gzipped \.npy array"):
        import_dqn_replay(copy, tmp_path / "ds", progress=False)


def test_unknown_checkpoint_and_empty_source(copy, tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match=r"observation_ckpt\.5\.gz: missing.*\[0, 1\]"):
        import_dqn_replay(copy, tmp_path / "ds", checkpoints=[5], progress=False)
    with pytest.raises(ValueError, match="distinct"):
        import_dqn_replay(copy, tmp_path / "ds", checkpoints=[0, 0], progress=False)
    with pytest.raises(FileNotFoundError, match="no DQN-Replay checkpoints"):
        import_dqn_replay(tmp_path, tmp_path / "ds", progress=False)


def test_resume_refuses_another_game_or_a_recording(replay, tmp_path) -> None:
    logs, _, _ = replay
    import_(logs, tmp_path / "ds", checkpoints=[0])
    with pytest.raises(ValueError, match="cannot resume.*game='Pong', not 'Breakout'"):
        import_dqn_replay(logs, tmp_path / "ds", game="Breakout", progress=False)
    record_play("SpaceInvaders", tmp_path / "rec", num_frames=40, num_envs=1, progress=False)
    with pytest.raises(ValueError, match="cannot resume.*source_format=None"):
        import_dqn_replay(logs, tmp_path / "rec", progress=False)


def test_navlab_data_imports_through_the_hydra_app(replay, tmp_path) -> None:
    logs, _, _ = replay
    cmd = [
        "navlab-data",
        "data=dqn_replay",
        f"data.source={logs.parent}",
        f"paths.data_dir={tmp_path}",
        f"hydra.run.dir={tmp_path}/log",
    ]
    out = run_cli(*cmd, "data.games=[Pong]")
    assert out.returncode == 0, out.stderr[-2000:]
    via_cli = FrameDataset(tmp_path / "atari_play" / "Pong")
    direct = import_(logs, tmp_path / "direct")
    assert len(via_cli) == len(direct) > 0
    assert (via_cli.frames(range(len(direct))) == direct.frames(range(len(direct)))).all()
    for name in ("reward", "terminal", "truncated", "episode", "action", "step"):
        assert (via_cli.column(name) == direct.column(name)).all(), name
    out = run_cli(*cmd, "data.games=[Pong,Qbert]")
    assert out.returncode == 2 and "exactly one game" in out.stderr
