"""What a sampler sees of a play dataset: its episodes and per-frame signals, never its frames."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PlayIndex:
    """Episodes of one split of a play dataset, in global frame indices.

    The per-frame arrays cover the whole dataset (every split shares them); a sampler draws
    only from the frames of the listed episodes.

    Attributes:
        starts: (E,) first frame of each episode.
        ends: (E,) one past the last frame of each episode.
        task: (E,) task (game) id of each episode.
        reward: (N,) raw reward of every frame.
        terminal: (N,) whether the episode ended after every frame.
    """

    starts: np.ndarray
    ends: np.ndarray
    task: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray

    def __post_init__(self) -> None:
        e, n = len(self.starts), len(self.reward)
        if len(self.ends) != e or len(self.task) != e:
            raise ValueError("PlayIndex: starts, ends and task need one entry per episode")
        if len(self.terminal) != n:
            raise ValueError("PlayIndex: reward and terminal need one entry per frame")
        if e and (np.any(self.ends <= self.starts) or self.ends.max() > n or self.starts.min() < 0):
            raise ValueError("PlayIndex: every episode must be a non-empty range of frames")

    @classmethod
    def from_episodes(cls, starts, ends, *, task=None, reward=None) -> PlayIndex:
        """An index from episode bounds alone (zero rewards, one task): for tests and tools."""
        starts, ends = np.asarray(starts, np.int64), np.asarray(ends, np.int64)
        n = int(ends.max()) if len(ends) else 0
        terminal = np.zeros(n, bool)
        terminal[ends - 1] = True
        return cls(
            starts=starts,
            ends=ends,
            task=np.zeros(len(starts), np.int64) if task is None else np.asarray(task, np.int64),
            reward=np.zeros(n, np.float32) if reward is None else np.asarray(reward, np.float32),
            terminal=terminal,
        )

    @property
    def num_tasks(self) -> int:
        return int(self.task.max()) + 1 if len(self.task) else 0
