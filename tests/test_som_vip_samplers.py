import numpy as np
import pytest

from navlab.samplers import PlayIndex, SOMSampler, VIPSampler

STARTS, ENDS = np.array([0, 1000, 2000, 2500]), np.array([1000, 2000, 2500, 2510])
INDEX = PlayIndex.from_episodes(STARTS, ENDS, task=np.array([0, 0, 1, 1]))


def episode_of(frames):
    ep = np.searchsorted(STARTS, frames, side="right") - 1
    assert np.all(frames < ENDS[ep])
    return ep


@pytest.mark.parametrize("gamma_som", [0.1, 0.9])
def test_som_positive_is_geometric_away_from_the_episode_end(gamma_som):
    b = SOMSampler(INDEX, gamma_som=gamma_som).sample(np.random.default_rng(0), 40_000)
    a, dt = b["anchor"], b["positive"] - b["anchor"]
    ep = episode_of(a)
    np.testing.assert_array_equal(episode_of(b["positive"]), ep)
    assert dt.min() >= 1
    far = ENDS[ep] - 1 - a >= 200  # the truncation is invisible this far from the end
    mean, sd = 1 / (1 - gamma_som), np.sqrt(gamma_som) / (1 - gamma_som)
    assert abs(dt[far].mean() - mean) < 4 * sd / np.sqrt(far.sum())
    # P(dt = 1) = 1 - gamma_som
    assert abs((dt[far] == 1).mean() - (1 - gamma_som)) < 0.01


def test_som_truncation_redistributes_mass_over_the_episode():
    # One 3-frame episode: anchors at 0 (room 2) and 1 (room 1); plus another for negatives.
    idx = PlayIndex.from_episodes(np.array([0, 3]), np.array([3, 4]))
    b = SOMSampler(idx, gamma_som=0.5).sample(np.random.default_rng(1), 30_000)
    a, dt = b["anchor"], b["positive"] - b["anchor"]
    assert set(np.unique(a)) == {0, 1}
    np.testing.assert_array_equal(dt[a == 1], 1)
    # room 2: P(1) = 1 / (1 + 0.5) = 2/3, P(2) = 1/3
    assert abs((dt[a == 0] == 2).mean() - 1 / 3) < 0.015
    assert np.all(b["negative"] == 3)


def test_som_gamma_zero_takes_the_next_frame():
    b = SOMSampler(INDEX, gamma_som=0.0).sample(np.random.default_rng(2), 1000)
    np.testing.assert_array_equal(b["positive"] - b["anchor"], 1)


def test_som_negatives_are_uniform_over_the_other_episodes():
    b = SOMSampler(INDEX).sample(np.random.default_rng(3), 40_000)
    ep_a, ep_n = episode_of(b["anchor"]), episode_of(b["negative"])
    assert np.all(ep_a != ep_n)
    # From episode 0, the others' frames are 1000 + 500 + 10: shares by length.
    from0 = np.bincount(ep_n[ep_a == 0], minlength=4) / (ep_a == 0).sum()
    np.testing.assert_allclose(from0, [0, 1000 / 1510, 500 / 1510, 10 / 1510], atol=0.015)
    # Both the same task (episode 1) and the other task (episodes 2, 3) serve.
    assert from0[1] > 0 and from0[2] > 0


def test_som_deterministic_and_errors():
    s = SOMSampler(INDEX)
    x, y = s.sample(np.random.default_rng(4), 50), s.sample(np.random.default_rng(4), 50)
    for k in s.frame_keys:
        np.testing.assert_array_equal(x[k], y[k])
        assert x[k].dtype == np.int64
    with pytest.raises(ValueError, match="objective.sampler.gamma_som"):
        SOMSampler(INDEX, gamma_som=1.0)
    with pytest.raises(ValueError, match="two episodes"):
        SOMSampler(PlayIndex.from_episodes(np.array([0]), np.array([100])))
    with pytest.raises(ValueError, match="2 frames"):
        SOMSampler(PlayIndex.from_episodes(np.array([0, 1]), np.array([1, 2])))


def test_vip_sub_trajectories_are_ordered_inside_one_episode():
    b = VIPSampler(INDEX).sample(np.random.default_rng(5), 20_000)
    start, t, t1, goal = b["start"], b["t"], b["t1"], b["goal"]
    ep = episode_of(start)
    np.testing.assert_array_equal(episode_of(goal), ep)
    assert np.all((start <= t) & (t < t1) & (t1 == t + 1) & (t1 <= goal))
    np.testing.assert_array_equal(b["reward"], -1.0)
    assert b["reward"].dtype == np.float32
    # The extremes occur: t at the start, t1 at the goal, a goal at an episode's last frame.
    assert (t == start).any() and (t1 == goal).any() and (goal == ENDS[ep] - 1).any()
    # Episodes are drawn uniformly whatever their length, as VIP draws videos.
    np.testing.assert_allclose(np.bincount(ep) / len(ep), 0.25, atol=0.015)


def test_vip_two_frame_episode_and_errors():
    idx = PlayIndex.from_episodes(np.array([0, 2]), np.array([2, 3]))
    b = VIPSampler(idx).sample(np.random.default_rng(6), 100)
    np.testing.assert_array_equal(b["start"], 0)
    np.testing.assert_array_equal(b["goal"], 1)
    x = VIPSampler(INDEX).sample(np.random.default_rng(7), 30)
    y = VIPSampler(INDEX).sample(np.random.default_rng(7), 30)
    for k in VIPSampler.frame_keys:
        np.testing.assert_array_equal(x[k], y[k])
    with pytest.raises(ValueError, match="2 frames"):
        VIPSampler(PlayIndex.from_episodes(np.array([0, 1]), np.array([1, 2])))
