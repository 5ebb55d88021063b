import numpy as np
import pytest

from navlab.samplers import ValueIndex

# Task 0: values 0.1, 0.5 (frames 30 and 10), 0.9; task 1: 0.2, 0.3.
VALUES = np.array([0.9, 0.5, 0.2, 0.1, 0.5, 0.3])
FRAMES = np.array([40, 30, 100, 20, 10, 110])
TASK = np.array([0, 0, 1, 0, 0, 1])


@pytest.fixture
def vi():
    return ValueIndex(VALUES, FRAMES, TASK)


def test_blocks_are_sorted_by_value_then_frame(vi):
    assert vi.span(0) == (0, 4) and vi.span(1) == (4, 6)
    np.testing.assert_array_equal(vi.values, [0.1, 0.5, 0.5, 0.9, 0.2, 0.3])
    np.testing.assert_array_equal(vi.frames, [20, 10, 30, 40, 100, 110])
    np.testing.assert_array_equal(vi.tasks, [0, 1])


def test_nearest_at_both_ends_exact_hits_and_ties(vi):
    queries = np.array([-5.0, 0.0, 0.1, 0.3, 0.31, 0.5, 0.7, 0.9, 0.95, 7.0])
    pos = vi.nearest(0, queries)
    # 0.3 lies midway between 0.1 and 0.5: the smaller wins; 0.5 has two frames: the first.
    # 0.7 lies midway between 0.5 and 0.9. Above the largest key: the largest (upstream's
    # bisect_left ran off the end here).
    np.testing.assert_array_equal(
        vi.values[pos], [0.1, 0.1, 0.1, 0.1, 0.5, 0.5, 0.5, 0.9, 0.9, 0.9]
    )
    np.testing.assert_array_equal(vi.frames[pos][[4, 5]], [10, 10])
    pos = vi.nearest(np.array([1, 1, 1, 0]), np.array([0.0, 0.26, 9.0, 0.49]))
    np.testing.assert_array_equal(vi.frames[pos], [100, 110, 110, 10])


def test_nearest_exact_tie_goes_to_the_smaller_value():
    vi = ValueIndex(np.array([0.75, 0.25]), np.array([1, 2]), np.array([0, 0]))
    np.testing.assert_array_equal(vi.frames[vi.nearest(0, np.array([0.5, 0.5001]))], [2, 1])


def test_nearest_matches_brute_force():
    rng = np.random.default_rng(1)
    values = np.round(rng.random(300), 2)  # rounding makes many equal values
    task = rng.integers(0, 3, 300)
    vi = ValueIndex(values, np.arange(300), task)
    q_task, q = rng.integers(0, 3, 500), rng.random(500) * 1.4 - 0.2
    got = vi.values[vi.nearest(q_task, q)]
    for t, v, g in zip(q_task, q, got, strict=True):
        mine = values[task == t]
        d = np.abs(mine - v)
        assert g == mine[d == d.min()].min()


def test_within_ranges(vi):
    lo, hi = vi.within(0, np.array([0.5, 0.3, 0.0, 2.0, 0.1]), 0.15)
    np.testing.assert_array_equal(hi - lo, [2, 0, 1, 0, 1])
    np.testing.assert_array_equal(vi.frames[lo[0] : hi[0]], [10, 30])
    # Inclusive at both edges, and a task's range never spills into the next block.
    lo, hi = vi.within(np.array([0, 1]), np.array([0.5, 0.25]), 0.4)
    assert (lo[0], hi[0]) == (0, 4)
    assert (lo[1], hi[1]) == (4, 6)
    lo, hi = vi.within(0, np.array([0.5]), 0.0)
    assert hi[0] - lo[0] == 2


def test_within_matches_brute_force():
    rng = np.random.default_rng(2)
    values, task = rng.random(400), rng.integers(0, 2, 400)
    vi = ValueIndex(values, np.arange(400), task)
    q_task, q = rng.integers(0, 2, 200), rng.random(200)
    lo, hi = vi.within(q_task, q, 0.03)
    for t, v, a, b in zip(q_task, q, lo, hi, strict=True):
        want = np.flatnonzero((task == t) & (np.abs(values - v) <= 0.03))
        np.testing.assert_array_equal(np.sort(vi.frames[a:b]), want)


def test_errors(vi):
    with pytest.raises(ValueError, match="no frame of task 2"):
        vi.nearest(2, np.array([0.5]))
    with pytest.raises(ValueError, match="vthresh"):
        vi.within(0, np.array([0.5]), -0.1)
    with pytest.raises(ValueError, match="one length"):
        ValueIndex(VALUES, FRAMES[:-1], TASK)
    with pytest.raises(ValueError, match="NaN"):
        ValueIndex(np.array([np.nan]), np.array([0]), np.array([0]))
