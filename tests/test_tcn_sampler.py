import numpy as np
import pytest

from navlab.samplers import PlayIndex, TCNSampler

STARTS = np.array([0, 3, 50, 64])
ENDS = np.array([3, 50, 51, 200])  # lengths 3, 47, 1 (unusable), 136


def _episode_of(idx):
    return np.searchsorted(STARTS, idx, side="right") - 1


def test_triplets_stay_in_one_episode_and_order_by_distance():
    s = TCNSampler(PlayIndex.from_episodes(STARTS, ENDS), pos_distance=5)
    t = s.sample(np.random.default_rng(0), 20_000)
    a, p, n = t["anchor"], t["positive"], t["negative"]
    ep = _episode_of(a)
    assert (ep == _episode_of(p)).all() and (ep == _episode_of(n)).all()
    assert (a >= STARTS[ep]).all() and (n < ENDS[ep]).all() and (n >= STARTS[ep]).all()
    d_pos, d_neg = p - a, n - a
    assert ((np.abs(d_pos) >= 1) & (np.abs(d_pos) <= 5)).all()
    # Same side, and farther than the positive.
    assert (np.sign(d_pos) == np.sign(d_neg)).all()
    assert (np.abs(d_neg) > np.abs(d_pos)).all()
    # The 1-frame episode never appears; both directions do.
    assert not ((a >= 50) & (a < 51)).any()
    assert (d_pos > 0).any() and (d_pos < 0).any()


def test_three_frame_episode_gives_the_only_possible_triplet():
    s = TCNSampler(PlayIndex.from_episodes(np.array([10]), np.array([13])), pos_distance=12)
    t = s.sample(np.random.default_rng(1), 500)
    triplets = set(zip(t["anchor"], t["positive"], t["negative"], strict=True))
    assert triplets == {(10, 11, 12), (12, 11, 10)}


def test_negatives_reach_the_episode_end():
    s = TCNSampler(PlayIndex.from_episodes(np.array([0]), np.array([100])), pos_distance=2)
    t = s.sample(np.random.default_rng(2), 50_000)
    assert t["negative"].max() == 99 and t["negative"].min() == 0


def test_same_seed_same_triplets_other_seed_others():
    s = TCNSampler(PlayIndex.from_episodes(STARTS, ENDS))
    a = s.sample(np.random.default_rng(7), 64)
    b = s.sample(np.random.default_rng(7), 64)
    c = s.sample(np.random.default_rng(8), 64)
    assert all((a[k] == b[k]).all() for k in a)
    assert any((a[k] != c[k]).any() for k in a)


def test_rejects_data_without_usable_episode():
    with pytest.raises(ValueError, match="3 frames"):
        TCNSampler(PlayIndex.from_episodes(np.array([0, 2]), np.array([2, 4])))
    with pytest.raises(ValueError, match="pos_distance"):
        TCNSampler(PlayIndex.from_episodes(STARTS, ENDS), pos_distance=0)
