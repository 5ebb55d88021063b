"""State-occupancy triplets (Eysenbach et al. 2022, as the thesis's SOM baseline, section 3.1)."""

from __future__ import annotations

import numpy as np

from navlab.samplers.index import PlayIndex


def _episode_of(cum: np.ndarray, flat: np.ndarray) -> np.ndarray:
    """Episode of each (n,) flat position in the concatenation whose offsets are ``cum``."""
    return np.searchsorted(cum, flat, side="right") - 1


class SOMSampler:
    """Positive from the anchor's discounted state occupancy, negative from another episode.

    The positive lies ``dt`` frames after the anchor with ``P(dt = k)`` proportional to
    ``gamma_som^(k - 1)`` for ``k = 1 .. room`` (``room``: frames after the anchor in its
    episode): Geometric(1 - gamma_som), mean ``1 / (1 - gamma_som)``, with the mass past the
    episode's end redistributed over the episode (the thesis's truncated GeoH_t(1 - gamma)).
    The negative is a uniform frame of any other episode, of the same task or another.
    Anchors are uniform over the frames that have one after them.

    Args:
        index: the episodes to draw from.
        gamma_som: occupancy discount in [0, 1) (upstream 0.1).
    """

    frame_keys = ("anchor", "positive", "negative")

    def __init__(self, index: PlayIndex, *, gamma_som: float = 0.1) -> None:
        if not 0.0 <= gamma_som < 1.0:
            raise ValueError(f"objective.sampler.gamma_som: expected [0, 1), got {gamma_som}")
        starts, ends = index.starts.astype(np.int64), index.ends.astype(np.int64)
        if len(starts) < 2 or not np.any(ends - starts >= 2):
            raise ValueError(
                "SOM sampler: needs two episodes (negatives come from another) and one of "
                "at least 2 frames"
            )
        self.gamma_som = gamma_som
        self._starts, self._lengths = starts, ends - starts
        self._cum = np.concatenate([[0], np.cumsum(self._lengths)])
        # Anchors: every frame but each episode's last; counted in the same episode order.
        self._anchor_cum = np.concatenate([[0], np.cumsum(self._lengths - 1)])

    def _truncated_geometric(self, rng: np.random.Generator, room: np.ndarray) -> np.ndarray:
        """(n,) draws of k in 1..room with ``P(k)`` proportional to ``gamma_som^(k - 1)``."""
        if self.gamma_som == 0.0:
            return np.ones(len(room), np.int64)
        u = rng.random(len(room))
        # Inverse CDF: F(k) = (1 - q^k) / (1 - q^room); the clip absorbs rounding at k = room.
        k = np.ceil(
            np.log1p(-u * -np.expm1(room * np.log(self.gamma_som))) / np.log(self.gamma_som)
        )
        return np.clip(k.astype(np.int64), 1, room)

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Draws ``n`` triplets.

        Args:
            rng: the generator that fixes every choice.
            n: number of triplets.

        Returns:
            (n,) int64 ``anchor``, ``positive`` and ``negative`` frame indices.
        """
        flat = rng.integers(0, self._anchor_cum[-1], size=n)
        ep = _episode_of(self._anchor_cum, flat)
        anchor = self._starts[ep] + flat - self._anchor_cum[ep]
        room = self._starts[ep] + self._lengths[ep] - 1 - anchor
        positive = anchor + self._truncated_geometric(rng, room)
        # Uniform over every frame outside the anchor's episode: draw among the others' frames
        # and step over the anchor's episode.
        other = rng.integers(0, self._cum[-1] - self._lengths[ep])
        other += np.where(other >= self._cum[ep], self._lengths[ep], 0)
        neg_ep = _episode_of(self._cum, other)
        negative = self._starts[neg_ep] + other - self._cum[neg_ep]
        return {"anchor": anchor, "positive": positive, "negative": negative}
