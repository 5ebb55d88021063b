"""navlab/Catch-v0: Gymnasium's checks, and its dynamics worked out by hand."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import navlab.envs  # noqa: F401 - registers navlab/Catch-v0
from navlab.envs.catch import CatchEnv

LEFT, STAY, RIGHT = 0, 1, 2


def _grid(obs: np.ndarray) -> np.ndarray:
    """The 7 x 7 cell grid of a frame, checking the frame is exactly 12 x 12-pixel cells."""
    grid = obs[::12, ::12]
    assert np.array_equal(obs, np.kron(grid, np.ones((12, 12), np.uint8)))
    return grid


def _ball_and_paddle(obs: np.ndarray) -> tuple[tuple[int, int], int]:
    grid = _grid(obs)
    ball = np.argwhere(grid == 255)
    paddle = np.flatnonzero(grid[-1] == 128)
    assert len(ball) == 1 and len(paddle) <= 1
    ((row, column),) = ball
    return (int(row), int(column)), int(paddle[0]) if len(paddle) else int(column)


@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_gymnasium_env_checker_passes(render_mode):
    env = gymnasium.make("navlab/Catch-v0", render_mode=render_mode, disable_env_checker=True)
    check_env(env.unwrapped)
    env.close()


def test_reset_shows_the_ball_on_top_and_the_paddle_in_the_middle():
    env = CatchEnv(render_mode="rgb_array")
    obs, info = env.reset(seed=0)
    assert obs.shape == (84, 84) and obs.dtype == np.uint8 and info == {}
    (row, column), paddle = _ball_and_paddle(obs)
    assert (row, column) == env.ball and row == 0 and paddle == env.paddle == 3
    assert np.count_nonzero(_grid(obs)) == 2  # everything else is black
    assert np.array_equal(env.render(), np.repeat(obs[..., None], 3, axis=-1))
    # The ball's column is drawn from np_random: reproducible, and every column occurs.
    columns = {CatchEnv().reset(seed=s)[0][0, ::12].argmax() for s in range(60)}
    assert columns == set(range(7))
    assert _ball_and_paddle(CatchEnv().reset(seed=0)[0]) == ((0, column), 3)


def _play(env: CatchEnv, actions: list[int]) -> list[tuple]:
    return [env.step(a) for a in actions]


@pytest.mark.parametrize(("seed", "column"), [(11, 0), (1, 3), (7, 6)])
def test_catch_pays_plus_one_after_six_steps(seed, column):
    env = CatchEnv()
    obs, _ = env.reset(seed=seed)
    assert _ball_and_paddle(obs) == ((0, column), 3)
    step = 1 if column > 3 else -1
    moves = [RIGHT if step > 0 else LEFT] * abs(column - 3)
    steps = _play(env, moves + [STAY] * (6 - len(moves)))
    for t, (obs, reward, terminated, truncated, _) in enumerate(steps[:-1]):
        assert (reward, terminated, truncated) == (0.0, False, False)
        # The paddle moves first, then the ball falls one row.
        paddle = 3 + step * min(t + 1, len(moves))
        assert _ball_and_paddle(obs) == ((t + 1, column), paddle)
    obs, reward, terminated, truncated, _ = steps[-1]
    assert (reward, terminated, truncated) == (1.0, True, False)
    grid = _grid(obs)
    assert grid[6, column] == 255 and np.count_nonzero(grid) == 1  # the ball covers the paddle


def test_miss_pays_minus_one_and_walls_stop_the_paddle():
    env = CatchEnv()
    env.reset(seed=0)
    env.ball = (0, 6)  # hand-placed: the far right column
    steps = _play(env, [LEFT] * 6)
    # Three moves reach column 0; the wall keeps it there.
    assert [_ball_and_paddle(s[0])[1] for s in steps[:-1]] == [2, 1, 0, 0, 0]
    obs, reward, terminated, _, _ = steps[-1]
    assert (reward, terminated) == (-1.0, True)
    assert _grid(obs)[6, 6] == 255 and _grid(obs)[6, 0] == 128


def test_several_balls_keep_the_paddle_and_end_after_the_last():
    env = CatchEnv(num_balls=2)
    env.reset(seed=0)
    env.ball = (0, 5)
    steps = _play(env, [RIGHT] * 6)  # paddle 3 -> 6: passes column 5, misses
    obs, reward, terminated, _, _ = steps[-1]
    assert (reward, terminated) == (-1.0, False)
    (row, _), paddle = _ball_and_paddle(obs)
    assert row == 0 and paddle == 6  # a new ball on top; the paddle stays where it was
    env.ball = (0, 6)
    steps = _play(env, [STAY] * 6)
    assert [s[1] for s in steps] == [0.0] * 5 + [1.0]
    assert [s[2] for s in steps] == [False] * 5 + [True]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"num_balls": 0}, "num_balls must be >= 1"),
        ({"render_mode": "human"}, "render_mode must be None or one of"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        CatchEnv(**kwargs)


def test_bad_action():
    env = CatchEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be 0, 1 or 2, got 3"):
        env.step(3)
