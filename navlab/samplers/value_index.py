"""Frames of each task sorted by value, for binary-search look-ups (thesis section 3.3.1)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np


class ValueIndex:
    """Sorted (task, value) keys over candidate frames; look-ups return positions in that order.

    A position ``p`` names the frame ``frames[p]`` with value ``values[p]``; each task's
    positions form one contiguous block sorted by value (equal values by frame index).

    Args:
        values: (M,) value of each candidate frame.
        frames: (M,) global index of each candidate frame.
        task: (M,) task of each candidate frame.

    Attributes:
        values: (M,) float64 values in sorted order.
        frames: (M,) int64 frame indices in sorted order.
        tasks: the distinct tasks, ascending.
    """

    def __init__(self, values: np.ndarray, frames: np.ndarray, task: np.ndarray) -> None:
        values, frames = np.asarray(values, np.float64), np.asarray(frames, np.int64)
        task = np.asarray(task, np.int64)
        if not values.shape == frames.shape == task.shape or values.ndim != 1:
            raise ValueError(
                "ValueIndex: values, frames and task must be (M,) arrays of one length"
            )
        if np.isnan(values).any():
            raise ValueError("ValueIndex: values must not be NaN")
        order = np.lexsort((frames, values, task))
        self.values, self.frames, sorted_task = values[order], frames[order], task[order]
        self.tasks = np.unique(sorted_task)
        self._lo = np.searchsorted(sorted_task, self.tasks, side="left")
        self._hi = np.searchsorted(sorted_task, self.tasks, side="right")

    def __len__(self) -> int:
        return len(self.values)

    def span(self, task: int) -> tuple[int, int]:
        """Returns the [lo, hi) positions of ``task``'s block."""
        k = np.searchsorted(self.tasks, task)
        if k == len(self.tasks) or self.tasks[k] != task:
            raise ValueError(f"ValueIndex: no frame of task {task} (tasks: {self.tasks.tolist()})")
        return int(self._lo[k]), int(self._hi[k])

    def _blocks(
        self, task: np.ndarray | int, values: np.ndarray
    ) -> Iterator[tuple[np.ndarray, int, np.ndarray]]:
        """Yields (mask of the queries of one task, its block start, its sorted values)."""
        task = np.broadcast_to(np.asarray(task, np.int64), values.shape)
        for t in np.unique(task):
            lo, hi = self.span(int(t))
            yield task == t, lo, self.values[lo:hi]

    def nearest(self, task: np.ndarray | int, values: np.ndarray) -> np.ndarray:
        """Positions of the frames whose values are nearest to ``values`` within each task.

        Below a task's smallest value this is its smallest, above its largest its largest.
        Between two values equally near, the smaller wins; of several frames with the nearest
        value, the first in sorted order.

        Args:
            task: (n,) task of each query, or one task for all.
            values: (n,) queried values.

        Returns:
            (n,) int64 positions.
        """
        values = np.asarray(values, np.float64)
        out = np.empty(values.shape, np.int64)
        for sel, lo, block in self._blocks(task, values):
            v = values[sel]
            above = np.minimum(np.searchsorted(block, v, side="left"), len(block) - 1)
            below = np.maximum(above - 1, 0)
            # `above` is the first value >= v, clipped to the last (the guard upstream lacked),
            # and `below` the one before it.
            pick = np.where(v - block[below] <= block[above] - v, below, above)
            # `below` is the last of a run of equal values: move to the run's first.
            out[sel] = lo + np.searchsorted(block, block[pick], side="left")
        return out

    def within(
        self, task: np.ndarray | int, values: np.ndarray, vthresh: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """[lo, hi) positions of each task's frames with ``|value - query| <= vthresh``.

        Args:
            task: (n,) task of each query, or one task for all.
            values: (n,) queried values.
            vthresh: half-width of the value window, >= 0.

        Returns:
            (n,) int64 ``lo`` and (n,) int64 ``hi``; ``lo == hi`` where no frame qualifies.
        """
        if vthresh < 0:
            raise ValueError(f"ValueIndex.within: vthresh must be >= 0, got {vthresh}")
        values = np.asarray(values, np.float64)
        lo_out = np.empty(values.shape, np.int64)
        hi_out = np.empty(values.shape, np.int64)
        for sel, lo, block in self._blocks(task, values):
            v = values[sel]
            lo_out[sel] = lo + np.searchsorted(block, v - vthresh, side="left")
            hi_out[sel] = lo + np.searchsorted(block, v + vthresh, side="right")
        return lo_out, hi_out
