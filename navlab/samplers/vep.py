"""Value-Explicit Pretraining triplets (thesis Algorithm 1) and TCN+ (TCN in VEP's batches).

A batch of ``n`` triplets holds ``n // b_t`` value groups (the thesis's bG) of ``b_t`` triplets
each (its bT), one triplet per task drawn for the group: the tasks of a group are a random order
of the available tasks, repeated when ``b_t`` exceeds their number, so a group spans
``min(b_t, num_tasks)`` distinct tasks (eq. 3.4 pairs Ti with a different Tj).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from navlab.samplers.index import PlayIndex
from navlab.samplers.returns import (
    NORMALIZE,
    episode_frames,
    index_returns,
    trim_zero_tails,
)
from navlab.samplers.tcn import TCNSampler
from navlab.samplers.value_index import ValueIndex

POSITIVE_WINDOWS = ("distance", "value")


def _check(ok: bool, name: str, expected: str, got: object) -> None:
    if not ok:
        raise ValueError(f"objective.sampler.{name}: expected {expected}, got {got!r}")


def _check_batching(b_t: int, b_g: int | None) -> None:
    _check(b_t >= 1, "b_t", ">= 1", b_t)
    _check(b_g is None or b_g >= 1, "b_g", "None or >= 1", b_g)


def group_count(n: int, b_t: int, b_g: int | None) -> int:
    """Number of value groups in a batch of ``n``: ``n // b_t``, which must equal ``b_g`` if set.

    Raises:
        ValueError: if ``n`` is not a multiple of ``b_t``, or not ``b_g * b_t``.
    """
    if n % b_t:
        raise ValueError(
            f"objective.sampler.b_t: the batch size ({n}) must be a multiple of b_t={b_t}"
        )
    if b_g is not None and n != b_g * b_t:
        raise ValueError(
            f"objective.sampler.b_g: the batch size ({n}) must equal b_g * b_t = {b_g * b_t}"
        )
    return n // b_t


def task_slots(rng: np.random.Generator, tasks: np.ndarray, groups: int, b_t: int) -> np.ndarray:
    """The task of each of ``groups * b_t`` triplets, group after group (see the module doc).

    Args:
        rng: the generator that fixes every choice.
        tasks: (T,) the tasks to draw from.
        groups: number of groups.
        b_t: triplets per group.

    Returns:
        (groups * b_t,) int64 task ids.
    """
    order = np.argsort(rng.random((groups, len(tasks))), axis=1)
    return tasks[order[:, np.arange(b_t) % len(tasks)]].ravel()


class VEPSampler:
    """Draws value-grouped (anchor, positive, negative) triplets (thesis Algorithm 1).

    Set-up: returns (eq. 3.3) of every frame, normalised to peak at 1 per task or episode;
    frames after each episode's last positive value are dropped (line 3); the rest form one
    :class:`ValueIndex` per task (line 4). Per group: ``g ~ U(0, 1]`` (line 6); per triplet, an
    anchor drawn uniformly among its task's frames with ``|G - g| <= v_thresh`` (line 8) or, when
    the task has none, among its frames of the value nearest ``g``; a positive 1..``d_thresh``
    frames after the anchor (line 9) and a negative farther than the positive, up to the
    episode's last kept frame (line 10). Anchors are the frames with two kept frames after them.

    Eq. 3.4's cross-task terms (anchor of Ti against positive of Tj) need no extra frames: the
    triplets of a group are value-matched through their common ``g``, and ``group`` labels them
    so a label-based loss treats the group's anchors and positives as one class.

    Args:
        index: the episodes to draw from.
        gamma: return discount.
        b_t: triplets (tasks) per value group, the thesis's bT.
        b_g: groups per batch, the thesis's bG; None takes ``n // b_t``, a number demands
            ``n == b_g * b_t``.
        v_thresh: anchor value tolerance; 0.05 spans the gap between the returns of
            consecutive frames, ``gamma^k (1 - gamma)`` <= 0.05 at gamma 0.95.
        d_thresh: largest anchor-positive distance in frames (upstream 2..4).
        positive_window: ``distance`` (thesis): 1..d_thresh frames; ``value`` (upstream): also
            end the window before the first frame whose value exceeds ``G(anchor) + v_thresh``
            (never shorter than one frame).
        truncate: truncated returns (see :func:`discounted_returns`); with ``truncate_gap=0``
            the thesis's "T the closest frame that obtains a reward" (the default).
        truncate_gap: see :func:`discounted_returns` (upstream 10).
        clip_negative: clip negative rewards to 0 (upstream).
        binarize: binarise rewards (upstream).
        normalize: ``task``, ``episode`` or ``none``: the scope whose largest return becomes 1.

    Attributes:
        returns: (N,) float64 normalised return of every frame (0 outside the episodes).
        values: the per-task :class:`ValueIndex` of anchor candidates.
        skipped_episodes: episodes that give no anchor: no positive reward, or fewer than three
            frames up to their last one.
    """

    frame_keys = ("anchor", "positive", "negative")

    def __init__(
        self,
        index: PlayIndex,
        *,
        gamma: float = 0.95,
        b_t: int = 2,
        b_g: int | None = None,
        v_thresh: float = 0.05,
        d_thresh: int = 4,
        positive_window: str = "distance",
        truncate: bool = True,
        truncate_gap: int = 0,
        clip_negative: bool = True,
        binarize: bool = True,
        normalize: str = "task",
    ) -> None:
        _check(0.0 <= gamma <= 1.0, "gamma", "a value in [0, 1]", gamma)
        _check_batching(b_t, b_g)
        _check(v_thresh >= 0, "v_thresh", ">= 0", v_thresh)
        _check(d_thresh >= 1, "d_thresh", ">= 1", d_thresh)
        _check(truncate_gap >= 0, "truncate_gap", ">= 0", truncate_gap)
        _check(
            positive_window in POSITIVE_WINDOWS,
            "positive_window",
            POSITIVE_WINDOWS,
            positive_window,
        )
        _check(normalize in NORMALIZE, "normalize", NORMALIZE, normalize)
        self.b_t, self.b_g, self.v_thresh, self.d_thresh = b_t, b_g, v_thresh, d_thresh
        self.positive_window = positive_window
        starts, ends, task = index.starts, index.ends, index.task

        returns = index_returns(
            index,
            gamma=gamma,
            clip_negative=clip_negative,
            binarize=binarize,
            truncate=truncate,
            truncate_gap=truncate_gap,
            normalize=normalize,
        )
        self.returns = returns

        kept_end = trim_zero_tails(returns, starts, ends)
        usable = kept_end - starts >= 3
        self.skipped_episodes = int((~usable).sum())
        first, last = starts[usable], kept_end[usable] - 2
        candidates = episode_frames(first, last)
        candidate_task = np.repeat(task[usable], last - first)
        positive = returns[candidates] > 0
        if not positive.any():
            raise ValueError(
                "VEP sampler: no usable frames: every episode lacks a positive reward or has "
                "fewer than 3 frames up to its last one"
            )
        self.values = ValueIndex(
            returns[candidates][positive], candidates[positive], candidate_task[positive]
        )
        order = np.argsort(first)
        self._episode_start, self._kept_end = first[order], kept_end[usable][order]

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Draws ``n`` triplets in ``n // b_t`` value groups.

        Args:
            rng: the generator that fixes every choice.
            n: number of triplets, a multiple of ``b_t``.

        Returns:
            (n,) int64 ``anchor``, ``positive``, ``negative`` frame indices; (n,) int64
            ``group`` (value group) and ``task``; (n,) float32 ``value`` (the group's g).
        """
        groups = group_count(n, self.b_t, self.b_g)
        g = np.repeat(1.0 - rng.random(groups), self.b_t)
        task = task_slots(rng, self.values.tasks, groups, self.b_t)
        lo, hi = self.values.within(task, g, self.v_thresh)
        empty = hi <= lo
        if empty.any():
            near = self.values.values[self.values.nearest(task[empty], g[empty])]
            lo[empty], hi[empty] = self.values.within(task[empty], near, 0.0)
        anchor = self.values.frames[lo + (rng.random(n) * (hi - lo)).astype(np.int64)]
        episode = np.searchsorted(self._episode_start, anchor, side="right") - 1
        room = self._kept_end[episode] - 1 - anchor
        window = np.minimum(self.d_thresh, room - 1)
        if self.positive_window == "value":
            window = self._value_window(anchor, window)
        d_pos = 1 + (rng.random(n) * window).astype(np.int64)
        d_neg = d_pos + 1 + (rng.random(n) * (room - d_pos)).astype(np.int64)
        return {
            "anchor": anchor,
            "positive": anchor + d_pos,
            "negative": anchor + d_neg,
            "group": np.repeat(np.arange(groups, dtype=np.int64), self.b_t),
            "task": task,
            "value": g.astype(np.float32),
        }

    def _value_window(self, anchor: np.ndarray, window: np.ndarray) -> np.ndarray:
        """Shortens (n,) windows to end before the first frame above ``G(anchor) + v_thresh``."""
        steps = np.arange(1, self.d_thresh + 1)
        ahead = self.returns[np.minimum(anchor[:, None] + steps, len(self.returns) - 1)]
        over = ahead > (self.returns[anchor] + self.v_thresh)[:, None]
        first_over = np.where(over.any(axis=1), over.argmax(axis=1) + 1, self.d_thresh + 1)
        return np.clip(first_over - 1, 1, window)


class TCNPlusSampler:
    """TCN triplets in VEP's batch structure (thesis Fig. 3.7b): ``n // b_t`` groups of ``b_t``
    triplets, each triplet from the group's task slot, drawn by a :class:`TCNSampler` over that
    task's episodes. Tasks with no episode long enough for a triplet are left out.

    Args:
        index: the episodes to draw from.
        pos_distance: largest anchor-positive distance in frames.
        b_t: triplets (tasks) per group.
        b_g: groups per batch; None takes ``n // b_t``, a number demands ``n == b_g * b_t``.
    """

    frame_keys = TCNSampler.frame_keys

    def __init__(
        self, index: PlayIndex, *, pos_distance: int = 12, b_t: int = 2, b_g: int | None = None
    ) -> None:
        _check_batching(b_t, b_g)
        # Checks pos_distance and that some episode can give a triplet, with TCN's errors.
        TCNSampler(index, pos_distance=pos_distance)
        self.b_t, self.b_g = b_t, b_g
        self._per_task: dict[int, TCNSampler] = {}
        for t in np.unique(index.task):
            mine = index.task == t
            own = replace(
                index, starts=index.starts[mine], ends=index.ends[mine], task=index.task[mine]
            )
            try:
                self._per_task[int(t)] = TCNSampler(own, pos_distance=pos_distance)
            except ValueError:
                continue  # every episode of this task is too short
        self.tasks = np.array(sorted(self._per_task), dtype=np.int64)

    def sample(self, rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
        """Draws ``n`` triplets.

        Args:
            rng: the generator that fixes every choice.
            n: number of triplets, a multiple of ``b_t``.

        Returns:
            (n,) int64 ``anchor``, ``positive``, ``negative`` frame indices and ``task``.
        """
        task = task_slots(rng, self.tasks, group_count(n, self.b_t, self.b_g), self.b_t)
        out = {k: np.empty(n, np.int64) for k in self.frame_keys}
        for t, sampler in self._per_task.items():
            mine = task == t
            drawn = sampler.sample(rng, int(mine.sum()))
            for k in self.frame_keys:
                out[k][mine] = drawn[k]
        out["task"] = task
        return out
