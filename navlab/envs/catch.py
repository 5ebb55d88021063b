"""Catch: a ball falls, a paddle catches it; a pixel task small enough for PPO to learn in minutes.

A sanity check for pixel policies (``encoder=e2e`` or a frozen encoder): unlike an Atari game,
a working learner reaches a near-perfect return in a few ten thousand steps on a laptop CPU,
and a random policy's return is far below it.
"""

from __future__ import annotations

import numpy as np
from gymnasium import Env, spaces

GRID = 7  # cells per side
CELL = 12  # pixels per cell side: 7 * 12 = 84, the Atari frame size
BALL, PADDLE = 255, 128  # grey levels


class CatchEnv(Env[np.ndarray, np.int64]):
    """Catch a ball falling down a 7 x 7 grid with a one-cell paddle on the bottom row.

    Each ball appears on the top row in a random column and falls one row per step; the
    paddle starts in the middle column. After the paddle's move the ball falls, and when it
    reaches the bottom row it has landed: caught if the paddle is in its column. The paddle
    can reach any column in the 6 steps a ball takes, so a perfect policy catches every ball.
    The next ball (if any) then appears on the top row and the paddle stays where it is.

    ## Action Space
    ``Discrete(3)``: 0 moves the paddle one column left, 1 keeps it, 2 moves it right; a move
    into a wall keeps it.

    ## Observation Space
    ``Box(0, 255, (84, 84), uint8)``: a grey frame of 12 x 12-pixel cells, black except the
    ball's cell (255) and the paddle's (128; a caught ball is drawn over it).

    ## Rewards
    +1 when a ball lands in the paddle's column, -1 when it lands elsewhere, 0 on the other
    steps. A random policy averages about -0.7 per ball.

    ## Starting State
    The paddle in column 3, the first ball on row 0 in a uniformly random column.

    ## Episode End
    Terminates when the ``num_balls``-th ball lands (after ``6 * num_balls`` steps); never
    truncated.

    Args:
        render_mode: None or ``"rgb_array"`` (the frame as (84, 84, 3) uint8).
        num_balls: balls per episode.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, num_balls: int = 1) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"CatchEnv: render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        if num_balls < 1:
            raise ValueError(f"CatchEnv: num_balls must be >= 1, got {num_balls}")
        self.render_mode = render_mode
        self.num_balls = num_balls
        self.action_space = spaces.Discrete(3)
        side = GRID * CELL
        self.observation_space = spaces.Box(0, 255, (side, side), np.uint8)
        # (row, column) of the ball, the paddle's column, balls landed so far.
        self.ball = (0, 0)
        self.paddle = GRID // 2
        self.landed = 0

    def _drop_ball(self) -> None:
        self.ball = (0, int(self.np_random.integers(GRID)))

    def _frame(self) -> np.ndarray:
        grid = np.zeros((GRID, GRID), np.uint8)
        grid[-1, self.paddle] = PADDLE
        grid[self.ball] = BALL
        return np.kron(grid, np.ones((CELL, CELL), np.uint8))  # (84, 84)

    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.paddle = GRID // 2
        self.landed = 0
        self._drop_ball()
        return self._frame(), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict]:
        if not self.action_space.contains(action):
            raise ValueError(f"CatchEnv: action must be 0, 1 or 2, got {action!r}")
        self.paddle = int(np.clip(self.paddle + int(action) - 1, 0, GRID - 1))
        row, column = self.ball
        self.ball = (row + 1, column)
        reward, terminated = 0.0, False
        if row + 1 == GRID - 1:
            reward = 1.0 if column == self.paddle else -1.0
            self.landed += 1
            terminated = self.landed == self.num_balls
        if reward and not terminated:
            self._drop_ball()
        return self._frame(), reward, terminated, False, {}

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        return np.repeat(self._frame()[..., None], 3, axis=-1)
