"""ALE play-data recorder: real (tiny) SpaceInvaders recordings and the scripted agents."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from navlab.envs.atari import (
    ATARI_TEST_GAMES,
    ATARI_TRAIN_GAMES,
    RandomAgent,
    StickyFireAgent,
    record_play,
    rom_id,
)
from navlab.envs.atari import record as record_module
from navlab.storage import FrameDataset

NAMES = ["NOOP", "FIRE", "RIGHT", "LEFT", "RIGHTFIRE", "LEFTFIRE"]  # SpaceInvaders' minimal set
FRAMES = np.zeros((4, 84, 84), dtype=np.uint8)  # what scripted agents are shown (and ignore)


def record(root: Path, num_frames: int, **kwargs) -> FrameDataset:
    kwargs = {"num_envs": 2, "shard_size": 256, "progress": False, **kwargs}
    record_play("SpaceInvaders", root, num_frames=num_frames, **kwargs)
    return FrameDataset(root, verify=True)


def check_episodes(ds: FrameDataset) -> None:
    """Every episode is one run of consecutive ids, steps 0.., with an end flag on its last row."""
    episode, step = ds.column("episode"), ds.column("step")
    ended = ds.column("terminal") | ds.column("truncated")
    assert episode[0] == 0 and set(np.diff(episode)) <= {0, 1}
    starts, ends = ds.episodes()
    assert ds.manifest["num_episodes"] == len(starts)
    for s, e in zip(starts, ends, strict=True):
        np.testing.assert_array_equal(step[s:e], np.arange(e - s))
        assert ended[e - 1] and not ended[s : e - 1].any()


@pytest.fixture(scope="module")
def sticky(tmp_path_factory) -> FrameDataset:
    return record(tmp_path_factory.mktemp("sticky"), 2000, agent="sticky_fire")


def test_recording_layout(sticky: FrameDataset) -> None:
    ds = sticky
    assert len(ds) == 2000 and ds.frame_shape == (84, 84)
    assert [s["num_frames"] for s in ds.manifest["shards"]] == [256] * 7 + [208]
    frames = ds.frames(np.arange(0, 2000, 97))
    assert frames.dtype == np.uint8 and frames.std() > 0
    dtypes = {name: ds.column(name).dtype for name in ds.column_names}
    assert dtypes == {
        "reward": np.float32,
        "terminal": np.bool_,
        "truncated": np.bool_,
        "episode": np.int64,
        "action": np.int64,
        "step": np.int32,
    }
    check_episodes(ds)
    assert ds.manifest["num_episodes"] >= 3  # some episodes ended inside the recording
    assert ds.column("terminal").sum() >= 1
    # The recording stopped inside both environments' running episodes.
    assert ds.column("truncated")[-1] and not ds.column("terminal")[-1]
    assert set(np.unique(ds.column("action"))) <= set(range(len(NAMES)))
    meta = ds.manifest["meta"]
    assert (meta["game"], meta["agent"], meta["seed"]) == ("SpaceInvaders", "sticky_fire", 0)
    assert meta["action_names"] == NAMES
    assert meta["preprocessing"]["frameskip"] == 4 and meta["preprocessing"]["noop_max"] == 30


def test_sticky_fire_scores_raw_rewards(sticky: FrameDataset) -> None:
    reward = sticky.column("reward")
    assert reward.sum() > 0
    # SpaceInvaders pays 5..30 points per invader: unclipped rewards exceed 1.
    assert reward.max() > 1


def test_same_seed_same_content(tmp_path: Path) -> None:
    a = record(tmp_path / "a", 600, seed=3)
    b = record(tmp_path / "b", 600, seed=3)
    c = record(tmp_path / "c", 600, seed=4)
    assert a.content_hash == b.content_hash
    assert a.content_hash != c.content_hash


def test_resume_records_only_what_is_missing(tmp_path: Path) -> None:
    first = record(tmp_path, 300)
    np.testing.assert_array_equal(first.column("step"), np.r_[0:150, 0:150])
    before = first.frames(np.arange(300))
    ds = record(tmp_path, 600)
    assert len(ds) == 600
    np.testing.assert_array_equal(ds.frames(np.arange(300)), before)
    # The second call starts new episodes after the first call's cut ones.
    assert ds.column("truncated")[299] and ds.column("step")[300] == 0
    assert ds.column("episode")[300] == ds.column("episode")[299] + 1
    check_episodes(ds)
    # Asking for what is already there records nothing.
    assert record(tmp_path, 600).content_hash == ds.content_hash


def test_crash_keeps_complete_shards_and_resumes(tmp_path: Path, monkeypatch) -> None:
    class CtrlC(RandomAgent):
        calls = 0

        def act(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
            CtrlC.calls += 1
            if CtrlC.calls > 700:
                raise KeyboardInterrupt
            return super().act(obs, new_episode)

    monkeypatch.setitem(record_module.AGENTS, "random", CtrlC)
    with pytest.raises(KeyboardInterrupt):
        record(tmp_path, 2000, shard_size=128)
    monkeypatch.undo()
    crashed = FrameDataset(tmp_path, verify=True)
    assert len(crashed) > 0 and len(crashed) % 128 == 0
    # The last complete shard ends inside an episode that had not finished.
    assert not (crashed.column("terminal")[-1] or crashed.column("truncated")[-1])
    n = len(crashed)
    ds = record(tmp_path, 2000, shard_size=128)
    assert len(ds) == 2000
    assert ds.column("truncated")[n - 1]  # flagged on resume
    check_episodes(ds)


def test_agents_see_the_frame_they_act_on(tmp_path: Path, monkeypatch) -> None:
    seen: dict[tuple[bytes, int], set[bool]] = {}

    class Spy(RandomAgent):
        def act(self, obs: np.ndarray, new_episode: np.ndarray) -> np.ndarray:
            assert obs.shape == (2, 84, 84) and obs.dtype == np.uint8
            actions = super().act(obs, new_episode)
            for frame, action, new in zip(obs, actions, new_episode, strict=True):
                seen.setdefault((frame.tobytes(), int(action)), set()).add(bool(new))
            return actions

    monkeypatch.setitem(record_module.AGENTS, "random", Spy)
    # A 400-emulator-frame cap ends episodes every 100 steps, inside the recording.
    monkeypatch.setitem(record_module.PREPROCESSING, "max_num_frames_per_episode", 400)
    ds = record(tmp_path, 500)
    first = ds.column("step") == 0
    assert first.sum() >= 4
    frames, actions = ds.frames(np.arange(len(ds))), ds.column("action")
    for frame, action, start in zip(frames, actions, first, strict=True):
        # Each row's (o_t, a_t) was one act() call, flagged new_episode exactly at step 0.
        assert start in seen[(frame.tobytes(), int(action))]


def test_bad_arguments_are_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'Spaceinvaders'.*like 'SpaceInvaders'"):
        record_play("Spaceinvaders", tmp_path, num_frames=10)
    with pytest.raises(ValueError, match="agent: expected one of"):
        record_play("SpaceInvaders", tmp_path, num_frames=10, agent="ppo")
    with pytest.raises(
        ValueError, match="agent='policy' needs a navlab-rl run.*data.policy=<run dir>"
    ):
        record_play("SpaceInvaders", tmp_path, num_frames=10, agent="policy")
    with pytest.raises(ValueError, match="policy: 'runs/x' is set, but agent='random'"):
        record_play("SpaceInvaders", tmp_path, num_frames=10, policy="runs/x")
    record(tmp_path, 10)
    with pytest.raises(ValueError, match="agent='random', not 'sticky_fire'"):
        record(tmp_path, 20, agent="sticky_fire")


def test_game_lists_are_ale_games() -> None:
    roms = [rom_id(g) for g in ATARI_TRAIN_GAMES + ATARI_TEST_GAMES]
    assert roms == [
        "demon_attack",
        "space_invaders",
        "phoenix",
        "air_raid",
        "carnival",
        "beam_rider",
    ]


def test_random_agent_is_uniform() -> None:
    agent = RandomAgent(NAMES, 4, np.random.default_rng(0))
    actions = np.concatenate([agent.act(FRAMES[:4], np.zeros(4, dtype=bool)) for _ in range(6000)])
    np.testing.assert_allclose(np.bincount(actions, minlength=6) / actions.size, 1 / 6, atol=0.01)


def test_sticky_fire_agent_statistics() -> None:
    agent = StickyFireAgent(NAMES, 1, np.random.default_rng(0))
    held = np.zeros(1, dtype=bool)
    actions = np.concatenate([agent.act(FRAMES[:1], held) for _ in range(40_000)])
    # A fresh action is FIRE-containing with 0.5 + 0.5 * 3/6 = 0.75, i.e. 1/4 per FIRE action
    # and 1/12 per other; the previous action is one of them, so a fresh draw repeats it with
    # sum p^2 = 3/16 + 3/144, and a step repeats with 0.75 + 0.25 * that.
    fire = np.isin(actions, [1, 4, 5]).mean()
    repeats = (actions[1:] == actions[:-1]).mean()
    assert fire == pytest.approx(0.75, abs=0.02)
    assert repeats == pytest.approx(0.75 + 0.25 * (3 / 16 + 3 / 144), abs=0.02)
    # At an episode start the previous action is never held.
    starts = np.ones(1, dtype=bool)
    fresh = np.concatenate([agent.act(FRAMES[:1], starts) for _ in range(40_000)])
    assert (fresh[1:] == fresh[:-1]).mean() == pytest.approx(3 / 16 + 3 / 144, abs=0.02)


@pytest.mark.slow
@pytest.mark.parametrize("game", ATARI_TRAIN_GAMES + ATARI_TEST_GAMES)
def test_sticky_fire_scores_in_every_thesis_game(tmp_path: Path, game: str) -> None:
    record_play(game, tmp_path, num_frames=4000, agent="sticky_fire", num_envs=2, progress=False)
    ds = FrameDataset(tmp_path, verify=True)
    check_episodes(ds)
    assert ds.column("reward").sum() > 0
