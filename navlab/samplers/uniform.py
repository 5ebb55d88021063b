"""Single frames drawn uniformly, for objectives that need no pairs (VAE, classifier, decoder)."""

from __future__ import annotations

import numpy as np

from navlab.samplers.index import PlayIndex
from navlab.samplers.returns import episode_frames


class UniformSampler:
    """Draws frames uniformly (with replacement) from the frames of the index's episodes.

    Args:
        index: the episodes to draw from.
        key: the batch key of the frames (``frame_keys`` is ``(key,)``).

    Raises:
        ValueError: the index holds no frame.
    """

    def __init__(self, index: PlayIndex, *, key: str = "anchor") -> None:
        self.frames = episode_frames(index.starts, index.ends)
        if len(self.frames) == 0:
            raise ValueError("UniformSampler: the split holds no frames")
        self.frame_keys = (key,)

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Draws ``n`` global frame indices under the sampler's key.

        Args:
            rng: the generator that fixes every choice.
            n: number of frames.

        Returns:
            ``{key: (n,) int64}``.
        """
        return {self.frame_keys[0]: self.frames[rng.integers(0, len(self.frames), size=n)]}
