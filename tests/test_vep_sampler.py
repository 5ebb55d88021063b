import numpy as np
import pytest

from navlab.samplers import PlayIndex, TCNPlusSampler, VEPSampler


def play_index(lengths, reward_at, task):
    """Episodes of ``lengths`` frames back to back; ``reward_at[e]``: rewarded offsets in e."""
    ends = np.cumsum(lengths)
    starts = ends - np.asarray(lengths)
    reward = np.zeros(ends[-1], np.float32)
    for s, offsets in zip(starts, reward_at, strict=True):
        reward[s + np.asarray(offsets, np.int64)] = 1.0
    return PlayIndex.from_episodes(starts, ends, task=task, reward=reward)


# Two tasks, three rewarded episodes each (rewards every 80 frames, so returns gamma^k reach
# below 0.05 and every g has a frame within 0.05), one episode with a 50-frame zero tail, one
# without reward, one too short.
REWARDED = [79, 159, 239, 319, 399]
LENGTHS = [400] * 6 + [100, 300, 40]
REWARDS = [REWARDED] * 6 + [[9, 49], [], [1]]
TASKS = [0, 1, 0, 1, 0, 1, 1, 0, 0]


@pytest.fixture(scope="module")
def index():
    return play_index(LENGTHS, REWARDS, TASKS)


def episode_of(index, frames):
    ep = np.searchsorted(index.starts, frames, side="right") - 1
    assert np.all(frames < index.ends[ep])
    return ep


def test_triplet_invariants(index):
    s = VEPSampler(index, b_t=2, v_thresh=0.05, d_thresh=4)
    b = s.sample(np.random.default_rng(0), 4000)
    a, p, n = b["anchor"], b["positive"], b["negative"]
    G = s.returns
    assert np.all(np.abs(G[a] - b["value"]) <= 0.05 + 1e-6)
    assert np.all((b["value"] > 0) & (b["value"] <= 1))
    ep = episode_of(index, a)
    np.testing.assert_array_equal(episode_of(index, p), ep)
    np.testing.assert_array_equal(episode_of(index, n), ep)
    np.testing.assert_array_equal(index.task[ep], b["task"])
    assert np.all((p - a >= 1) & (p - a <= 4))
    assert np.all(n > p)
    # Nothing is drawn from a zero-value tail: every frame has a positive return.
    assert np.all(G[np.concatenate([a, p, n])] > 0)
    assert set(np.unique(p - a)) == {1, 2, 3, 4}
    # The negative reaches the episode's last kept frame (its last reward).
    assert np.isin(n - index.starts[ep], [399, 49]).any()


def test_groups_are_value_matched_across_tasks(index):
    s = VEPSampler(index, b_t=2)
    b = s.sample(np.random.default_rng(1), 600)
    np.testing.assert_array_equal(b["group"], np.repeat(np.arange(300), 2))
    group_value = b["value"].reshape(300, 2)
    np.testing.assert_array_equal(group_value[:, 0], group_value[:, 1])
    # Each group pairs the two tasks, and its anchors' values match within 2 * v_thresh.
    np.testing.assert_array_equal(np.sort(b["task"].reshape(300, 2), axis=1), [[0, 1]] * 300)
    g_anchor = s.returns[b["anchor"]].reshape(300, 2)
    assert np.all(np.abs(g_anchor[:, 0] - g_anchor[:, 1]) <= 0.1 + 1e-6)


def test_groups_cycle_tasks_when_b_t_exceeds_them(index):
    b = VEPSampler(index, b_t=5).sample(np.random.default_rng(2), 50)
    counts = np.stack([np.bincount(t, minlength=2) for t in b["task"].reshape(10, 5)])
    assert np.all(np.sort(counts, axis=1) == [2, 3])


def test_skipped_episodes_and_value_index(index):
    s = VEPSampler(index)
    assert s.skipped_episodes == 2  # the one without reward and the 40-frame one (reward at 1)
    # Anchors stop two frames before each episode's last reward.
    tail = index.starts[6] + np.arange(48, 100)
    assert not np.isin(tail, s.values.frames).any()
    assert np.isin(index.starts[6] + 47, s.values.frames)


def test_normalisation_makes_clustered_returns_peak_at_one():
    idx = play_index([50, 50], [[20, 21, 22, 40], [45]], [0, 1])
    raw = VEPSampler(idx, truncate=False, normalize="none")
    assert raw.returns.max() > 1
    per_task = VEPSampler(idx, truncate=False, normalize="task")
    for t in (0, 1):
        frames = np.arange(idx.starts[t], idx.ends[t])
        assert per_task.returns[frames].max() == pytest.approx(1.0)
    np.testing.assert_allclose(per_task.returns[:50], raw.returns[:50] / raw.returns[:50].max())


def test_falls_back_to_the_nearest_value_when_none_is_within_v_thresh(index):
    s = VEPSampler(index, v_thresh=0.0)
    b = s.sample(np.random.default_rng(3), 200)
    for t, g, a in zip(b["task"], b["value"].astype(np.float64), b["anchor"], strict=True):
        mine = s.values.values[slice(*s.values.span(int(t)))]
        assert abs(s.returns[a] - g) == pytest.approx(np.abs(mine - g).min())


def test_value_window_ends_before_the_first_frame_above_the_anchor_value():
    # gamma 0.5 returns double every frame towards a reward: 0.25, 0.5, 1 at frames 23..25, then
    # 0.125 .. 1 at frames 26..29.
    idx = play_index([30, 30], [[25, 29], [25, 29]], [0, 1])
    kw = dict(gamma=0.5, v_thresh=0.2, d_thresh=4)
    by_value = VEPSampler(idx, positive_window="value", **kw)
    b = by_value.sample(np.random.default_rng(4), 2000)
    G = by_value.returns
    a, d = b["anchor"], b["positive"] - b["anchor"]
    for step in range(1, 4):
        inside = d > step
        assert np.all(G[a[inside] + step] <= G[a[inside]] + 0.2)
    # Anchors at 0.25 and 0.5 see their next frame jump by more than 0.2; the one at the reward
    # sees the values drop after it, so its window stays 3 frames (4 would pass the end).
    jump = (G[a] >= 0.25) & (G[a] < 1)
    assert jump.any() and np.all(d[jump] == 1)
    assert set(np.unique(d[G[a] == 1])) == {1, 2, 3}
    by_distance = VEPSampler(idx, positive_window="distance", **kw).sample(
        np.random.default_rng(4), 2000
    )
    jump = (G[by_distance["anchor"]] >= 0.25) & (G[by_distance["anchor"]] < 1)
    assert (by_distance["positive"] - by_distance["anchor"])[jump].max() > 1


def test_episode_order_does_not_matter():
    idx = play_index(LENGTHS, REWARDS, TASKS)
    perm = np.random.default_rng(0).permutation(len(LENGTHS))
    shuffled = PlayIndex(
        starts=idx.starts[perm],
        ends=idx.ends[perm],
        task=idx.task[perm],
        reward=idx.reward,
        terminal=idx.terminal,
    )
    b = VEPSampler(shuffled).sample(np.random.default_rng(5), 1000)
    ep = episode_of(idx, b["anchor"])
    np.testing.assert_array_equal(episode_of(idx, b["negative"]), ep)
    np.testing.assert_array_equal(idx.task[ep], b["task"])


def test_deterministic_per_seed(index):
    s = VEPSampler(index)
    x, y = s.sample(np.random.default_rng(7), 64), s.sample(np.random.default_rng(7), 64)
    z = s.sample(np.random.default_rng(8), 64)
    for k in x:
        np.testing.assert_array_equal(x[k], y[k])
    assert not np.array_equal(x["anchor"], z["anchor"])
    assert all(x[k].dtype == np.int64 for k in (*s.frame_keys, "group", "task"))
    assert x["value"].dtype == np.float32


def test_batch_size_must_fit_the_groups(index):
    with pytest.raises(ValueError, match="objective.sampler.b_t"):
        VEPSampler(index, b_t=4).sample(np.random.default_rng(0), 10)
    with pytest.raises(ValueError, match="objective.sampler.b_g"):
        VEPSampler(index, b_t=2, b_g=3).sample(np.random.default_rng(0), 8)
    assert len(VEPSampler(index, b_t=2, b_g=3).sample(np.random.default_rng(0), 6)["group"]) == 6


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"gamma": 1.5}, "gamma"),
        ({"b_t": 0}, "b_t"),
        ({"b_g": 0}, "b_g"),
        ({"v_thresh": -0.1}, "v_thresh"),
        ({"d_thresh": 0}, "d_thresh"),
        ({"truncate_gap": -1}, "truncate_gap"),
        ({"positive_window": "frames"}, "positive_window"),
        ({"normalize": "global"}, "normalize"),
    ],
)
def test_hyperparameter_errors(index, kwargs, name):
    with pytest.raises(ValueError, match=f"objective.sampler.{name}"):
        VEPSampler(index, **kwargs)


def test_no_usable_frames():
    with pytest.raises(ValueError, match="no usable frames"):
        VEPSampler(play_index([50, 5], [[], [1]], [0, 1]))


def test_tcn_plus_mixes_tasks_and_keeps_tcn_triplets():
    # Task 2 has only a 2-frame episode: it cannot give a TCN triplet and is left out.
    idx = play_index([60, 80, 70, 50, 2], [[]] * 5, [0, 1, 0, 1, 2])
    s = TCNPlusSampler(idx, pos_distance=5, b_t=2)
    np.testing.assert_array_equal(s.tasks, [0, 1])
    b = s.sample(np.random.default_rng(0), 1000)
    a, p, n = b["anchor"], b["positive"], b["negative"]
    ep = episode_of(idx, a)
    np.testing.assert_array_equal(idx.task[ep], b["task"])
    np.testing.assert_array_equal(episode_of(idx, n), ep)
    np.testing.assert_array_equal(np.sort(b["task"].reshape(500, 2), axis=1), [[0, 1]] * 500)
    d_pos, d_neg = p - a, n - a
    assert np.all((np.abs(d_pos) >= 1) & (np.abs(d_pos) <= 5))
    assert np.all((np.sign(d_pos) == np.sign(d_neg)) & (np.abs(d_neg) > np.abs(d_pos)))
    again = s.sample(np.random.default_rng(0), 1000)
    np.testing.assert_array_equal(again["negative"], n)


def test_tcn_plus_errors():
    idx = play_index([60, 80], [[], []], [0, 1])
    with pytest.raises(ValueError, match="objective.sampler.pos_distance"):
        TCNPlusSampler(idx, pos_distance=0)
    with pytest.raises(ValueError, match="objective.sampler.b_t"):
        TCNPlusSampler(idx, b_t=0)
    with pytest.raises(ValueError, match="objective.sampler.b_t"):
        TCNPlusSampler(idx, b_t=3).sample(np.random.default_rng(0), 10)
    with pytest.raises(ValueError, match="3 frames"):
        TCNPlusSampler(play_index([2, 2], [[], []], [0, 1]))
