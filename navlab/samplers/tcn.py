"""Time-contrastive triplets (Sermanet et al. 2018; thesis eq. 2.3)."""

from __future__ import annotations

from typing import TypedDict

import numpy as np

from navlab.samplers.index import PlayIndex


class TripletIndices(TypedDict):
    """Global frame indices of one batch of triplets, each of shape (n,)."""

    anchor: np.ndarray
    positive: np.ndarray
    negative: np.ndarray


class TCNSampler:
    """Draws (anchor, positive, negative) frame indices from temporal distance alone.

    The positive lies ``1..pos_distance`` frames from the anchor, on a side drawn at random; the
    negative lies farther than the positive on the same side, up to the end (or start) of the
    episode. Anchors are drawn uniformly over the frames that leave room for such a triplet.

    Args:
        index: the episodes to draw from.
        pos_distance: largest anchor-positive distance in frames (upstream used up to 12).
    """

    frame_keys = ("anchor", "positive", "negative")

    def __init__(self, index: PlayIndex, *, pos_distance: int = 12) -> None:
        if pos_distance < 1:
            raise ValueError(f"objective.sampler.pos_distance: expected >= 1, got {pos_distance}")
        starts, ends = index.starts, index.ends
        # A triplet needs the anchor plus two frames on one side: episodes of length >= 3.
        keep = ends - starts >= 3
        if not keep.any():
            raise ValueError("TCN sampler: no episode has the 3 frames a triplet needs")
        self.pos_distance = pos_distance
        self._starts, self._ends = starts[keep], ends[keep]
        lengths = self._ends - self._starts
        self._cum = np.concatenate([[0], np.cumsum(lengths)])
        self.num_anchors = int(self._cum[-1])

    def sample(self, rng: np.random.Generator, n: int) -> TripletIndices:
        """Draws ``n`` triplets.

        Args:
            rng: the generator that fixes every choice.
            n: number of triplets.

        Returns:
            The triplets' global frame indices.
        """
        flat = rng.integers(0, self.num_anchors, size=n)
        ep = np.searchsorted(self._cum, flat, side="right") - 1
        start, end = self._starts[ep], self._ends[ep]
        anchor = start + flat - self._cum[ep]
        room_after = end - 1 - anchor
        room_before = anchor - start
        # Go forward where only the future has room for two frames, backward where only the past
        # has, and flip a coin where both have.
        forward = np.where(
            room_after < 2, False, np.where(room_before < 2, True, rng.random(n) < 0.5)
        )
        room = np.where(forward, room_after, room_before)
        # Only the middle frame of a 3-frame episode has room on neither side: anchor it at the
        # episode's first frame instead.
        short = room < 2
        anchor[short] = start[short]
        forward[short] = True
        room[short] = (end - 1 - anchor)[short]
        pos_max = np.minimum(self.pos_distance, room - 1)
        d_pos = 1 + (rng.random(n) * pos_max).astype(np.int64)
        d_neg = d_pos + 1 + (rng.random(n) * (room - d_pos)).astype(np.int64)
        sign = np.where(forward, 1, -1)
        return TripletIndices(
            anchor=anchor, positive=anchor + sign * d_pos, negative=anchor + sign * d_neg
        )
