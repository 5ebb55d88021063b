"""Value-Implicit Pretraining sub-trajectories (Ma et al. 2023; facebookresearch/vip)."""

from __future__ import annotations

import numpy as np

from navlab.samplers.index import PlayIndex


class VIPSampler:
    """Draws (start, t, t1, goal) frames of one sub-trajectory per sample, as VIP does.

    Per sample: an episode uniformly (VIP draws a video uniformly, whatever its length); a start
    o_0 uniform over its frames but the last; a goal g uniform over the frames after the start;
    a transition (o_t, o_t+1) with t uniform in start .. g-1, so ``start <= t < t1 = t + 1 <=
    goal``. The reward is VIP's ``r = 1[o_t == g] - 1``: the transition cost -1 everywhere,
    since o_t always precedes the goal (the value of the goal itself is 0).

    Args:
        index: the episodes to draw from.
    """

    frame_keys = ("start", "t", "t1", "goal")

    def __init__(self, index: PlayIndex) -> None:
        keep = index.ends - index.starts >= 2
        if not keep.any():
            raise ValueError("VIP sampler: no episode has the 2 frames a sub-trajectory needs")
        self._starts = index.starts[keep].astype(np.int64)
        self._ends = index.ends[keep].astype(np.int64)

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Draws ``n`` sub-trajectories.

        Args:
            rng: the generator that fixes every choice.
            n: number of samples.

        Returns:
            (n,) int64 ``start``, ``t``, ``t1``, ``goal`` frame indices and (n,) float32
            ``reward``.
        """
        ep = rng.integers(0, len(self._starts), size=n)
        first, end = self._starts[ep], self._ends[ep]
        start = rng.integers(first, end - 1)
        goal = rng.integers(start + 1, end)
        t = rng.integers(start, goal)
        reward = (t == goal).astype(np.float32) - 1.0
        return {"start": start, "t": t, "t1": t + 1, "goal": goal, "reward": reward}
