import numpy as np
import pytest

from navlab.samplers import discounted_returns, episode_frames, normalize_returns, trim_zero_tails


def naive_returns(rewards, terminals, gamma, *, clip_negative, binarize, truncate, gap):
    """One frame at a time, as the upstream loop: the reference for the vectorised scan."""
    r = [float(x) for x in rewards]
    if clip_negative:
        r = [max(x, 0.0) for x in r]
    if binarize:
        r = [float(np.sign(x)) for x in r]
    n = len(r)
    out = [0.0] * n
    g = 0.0
    for t in reversed(range(n)):
        ends = terminals[t] or t == n - 1
        if truncate and r[t] != 0:
            ends = ends or not any(r[k] != 0 for k in range(t + 1, min(n, t + gap + 1)))
        g = r[t] + (0.0 if ends else gamma * g)
        out[t] = g
    return np.array(out)


def test_hand_computed_sequence_with_zero_tail():
    g = discounted_returns([0, 0, 1, 0, 1, 0, 0], [0, 0, 0, 0, 0, 0, 1], 0.5)
    np.testing.assert_allclose(g, [0.3125, 0.625, 1.25, 0.5, 1.0, 0.0, 0.0])


def test_terminal_stops_the_return_and_the_array_end_ends_an_episode():
    # Episode 1 is frames 0..2 (terminal at 2); episode 2 runs to the array's end unflagged.
    g = discounted_returns([0, 1, 0, 0, 1], [0, 0, 1, 0, 0], 0.5)
    np.testing.assert_allclose(g, [0.5, 1.0, 0.0, 0.5, 1.0])


def test_clipping_and_binarisation():
    r, term = [-1, 0, 2], [0, 0, 0]
    np.testing.assert_allclose(discounted_returns(r, term, 0.5), [0.25, 0.5, 1.0])
    np.testing.assert_allclose(
        discounted_returns(r, term, 0.5, clip_negative=False), [-0.75, 0.5, 1.0]
    )
    np.testing.assert_allclose(
        discounted_returns(r, term, 0.5, clip_negative=False, binarize=False), [-0.5, 1.0, 2.0]
    )
    np.testing.assert_allclose(discounted_returns(r, term, 0.5, binarize=False), [0.5, 1.0, 2.0])


def test_truncation_keeps_close_rewards_together_and_restarts_after_isolated_ones():
    r = np.zeros(25)
    r[[2, 5, 20]] = 1
    term = np.zeros(25, bool)
    half = 0.5 ** np.arange(25.0)
    # gap 3: the reward at 2 has the one at 5 within 3 frames, so it stays open; 5 is isolated.
    g = discounted_returns(r, term, 0.5, truncate=True, truncate_gap=3)
    np.testing.assert_allclose(g[:6], [1.125 / 4, 1.125 / 2, 1.125, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(g[6:21], half[14::-1])
    np.testing.assert_allclose(g[21:], 0.0)
    # gap 2: the reward at 2 is isolated as well, so its frames see only it.
    g = discounted_returns(r, term, 0.5, truncate=True, truncate_gap=2)
    np.testing.assert_allclose(g[:6], [0.25, 0.5, 1.0, 0.25, 0.5, 1.0])
    # gap 0: every frame's return is gamma^(distance to the closest reward ahead).
    g0 = discounted_returns([1, 1, 0, 1], [0, 0, 0, 0], 0.5, truncate=True, truncate_gap=0)
    np.testing.assert_allclose(g0, [1.0, 1.0, 0.5, 1.0])
    np.testing.assert_allclose(
        discounted_returns([1, 1, 0, 1], [0, 0, 0, 0], 0.5), [1.625, 1.25, 0.5, 1.0]
    )


@pytest.mark.parametrize(
    ("clip_negative", "binarize", "truncate", "gap"),
    [
        (True, True, False, 10),
        (False, False, False, 10),
        (True, True, True, 0),
        (False, True, True, 4),
        (False, False, True, 10),
    ],
)
def test_matches_a_frame_by_frame_loop_on_random_data(clip_negative, binarize, truncate, gap):
    rng = np.random.default_rng(0)
    n = 3000
    rewards = rng.choice([-1.0, 0.0, 0.5, 2.0], size=n, p=[0.03, 0.9, 0.04, 0.03])
    terminals = rng.random(n) < 0.005
    options = dict(clip_negative=clip_negative, binarize=binarize, truncate=truncate)
    got = discounted_returns(rewards, terminals, 0.9, truncate_gap=gap, **options)
    want = naive_returns(rewards, terminals, 0.9, gap=gap, **options)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def test_long_episode_is_exact_in_float64():
    n = 100_000
    rewards = np.zeros(n)
    rewards[-1] = 1
    g = discounted_returns(rewards, np.zeros(n, bool), 0.95)
    want = 0.95 ** np.arange(n - 1, -1, -1.0)
    ok = want > 1e-300
    np.testing.assert_allclose(g[ok], want[ok], rtol=1e-12)
    assert np.all(g >= 0)


def test_gamma_edges():
    np.testing.assert_allclose(discounted_returns([1, 0, 1], [0, 0, 0], 0.0), [1, 0, 1])
    np.testing.assert_allclose(discounted_returns([1, 0, 1], [0, 0, 0], 1.0), [2, 1, 1])
    assert discounted_returns([], [], 0.9).shape == (0,)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rewards": [0, 1], "terminals": [0]}, "one length"),
        ({"rewards": [0, 1], "terminals": [0, 0], "gamma": 1.5}, "gamma"),
        ({"rewards": [0, 1], "terminals": [0, 0], "truncate_gap": -1}, "truncate_gap"),
    ],
)
def test_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        discounted_returns(**kwargs)


def test_episode_frames():
    np.testing.assert_array_equal(episode_frames([5, 0], [7, 3]), [5, 6, 0, 1, 2])
    assert episode_frames([], []).shape == (0,)


def test_normalize_per_episode_and_per_task():
    values = np.array([0.5, 2.0, 9.0, 1.0, 4.0, 0.0, 0.0, 3.0])
    starts, ends = np.array([0, 3, 5]), np.array([2, 5, 7])  # frames 2 and 7 lie outside
    per_ep = normalize_returns(values, starts, ends)
    np.testing.assert_allclose(per_ep, [0.25, 1.0, 9.0, 0.25, 1.0, 0.0, 0.0, 3.0])
    per_task = normalize_returns(values, starts, ends, by=np.array([7, 7, 3]))
    np.testing.assert_allclose(per_task, [0.125, 0.5, 9.0, 0.25, 1.0, 0.0, 0.0, 3.0])
    np.testing.assert_array_equal(values[:2], [0.5, 2.0])  # the input is left alone


def test_trim_zero_tails():
    values = np.array([0.5, 1.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.0, 0.3])
    ends = trim_zero_tails(values, np.array([0, 3, 5]), np.array([3, 5, 9]))
    np.testing.assert_array_equal(ends, [2, 3, 9])
