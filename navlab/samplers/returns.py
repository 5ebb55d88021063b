"""Monte Carlo value estimates of play data (thesis eq. 3.3) and their clean-up (Algorithm 1).

Every function is vectorised over the whole frame array: returns come from a reversed linear
recurrence solved by recursive doubling, so a million frames cost a few dozen array passes.
"""

from __future__ import annotations

import numpy as np

from navlab.samplers.index import PlayIndex


def episode_frames(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Returns the global frame indices of every listed episode, episode after episode.

    Args:
        starts: (E,) first frame of each episode.
        ends: (E,) one past the last frame of each episode.

    Returns:
        (sum(ends - starts),) int64 frame indices.
    """
    starts, ends = np.asarray(starts, np.int64), np.asarray(ends, np.int64)
    lengths = ends - starts
    first = np.cumsum(lengths) - lengths
    return np.arange(lengths.sum(), dtype=np.int64) + np.repeat(starts - first, lengths)


def _reverse_affine_scan(b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Solves ``x_t = b_t + a_t * x_{t+1}`` backwards from ``x_N = 0``, for (N,) arrays.

    Recursive doubling: after the pass with span s, ``x_t`` sums the terms t .. t+s-1 and ``a_t``
    is the product of the factors over that span. Once every product is 0 (each span reached
    the end of its sub-episode) the sums are final, so episodes of length L take log2(L) passes.
    Products of discounts only shrink, so nothing overflows.
    """
    x, a = b.astype(np.float64), a.astype(np.float64)
    span = 1
    while span < len(x) and a.any():
        x[:-span] += a[:-span] * x[span:]
        a[:-span] = a[:-span] * a[span:]
        a[-span:] = 0.0
        span *= 2
    return x


def _isolated(nonzero: np.ndarray, gap: int) -> np.ndarray:
    """(N,) mask of the nonzero frames with no other nonzero frame in the next ``gap`` frames."""
    n = len(nonzero)
    own = np.where(nonzero, np.arange(n), n + gap + 1)
    # The first nonzero frame at or after each t, then strictly after it.
    at_or_after = np.minimum.accumulate(own[::-1])[::-1]
    after = np.append(at_or_after[1:], n + gap + 1)
    return nonzero & (after - np.arange(n) > gap)


def discounted_returns(
    rewards: np.ndarray,
    terminals: np.ndarray,
    gamma: float = 0.95,
    *,
    clip_negative: bool = True,
    binarize: bool = True,
    truncate: bool = False,
    truncate_gap: int = 10,
) -> np.ndarray:
    """Monte Carlo discounted return ``G_t = sum_k gamma^(k-t) r_k`` (eq. 3.3) of every frame.

    The sum runs to the end of the frame's sub-episode. A sub-episode ends after a frame whose
    terminal flag is set, after the array's last frame and, with ``truncate``, after every
    nonzero reward that no other nonzero reward follows within ``truncate_gap`` frames (the
    upstream "truncated" returns). ``truncate_gap=0`` ends one after every reward, which is the
    thesis text's "T being the closest frame that obtains a reward": ``G_t = gamma^(T-t) r_T``.
    Rewards closer than ``truncate_gap`` accumulate, so truncated returns may exceed 1.

    Args:
        rewards: (N,) raw per-frame rewards.
        terminals: (N,) True where an episode ends after the frame.
        gamma: discount in [0, 1].
        clip_negative: replace negative rewards by 0 (upstream).
        binarize: replace each reward by its sign, i.e. 1 for every positive one (upstream).
        truncate: also end sub-episodes at isolated rewards (see above).
        truncate_gap: frames after a reward within which another reward keeps it open, >= 0.

    Returns:
        (N,) float64 returns.
    """
    r = np.asarray(rewards, np.float64)
    terminal = np.asarray(terminals, bool)
    if r.ndim != 1 or terminal.shape != r.shape:
        raise ValueError(
            f"discounted_returns: rewards and terminals must be (N,) arrays of one length, got "
            f"{r.shape} and {terminal.shape}"
        )
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"discounted_returns: gamma must lie in [0, 1], got {gamma}")
    if truncate_gap < 0:
        raise ValueError(f"discounted_returns: truncate_gap must be >= 0, got {truncate_gap}")
    if clip_negative:
        r = np.maximum(r, 0.0)
    if binarize:
        r = np.sign(r)
    ends = terminal.copy()
    if len(ends):
        ends[-1] = True
    if truncate:
        ends |= _isolated(r != 0, truncate_gap)
    return _reverse_affine_scan(r, np.where(ends, 0.0, gamma))


def normalize_returns(
    values: np.ndarray, starts: np.ndarray, ends: np.ndarray, *, by: np.ndarray | None = None
) -> np.ndarray:
    """Divides each episode's values by the largest value of its scope, so they peak at 1.

    The thesis draws ``g`` from (0, 1], so values beyond 1 (untruncated returns of clustered
    rewards) would never be anchors without this. Scopes whose largest value is <= 0 are left
    as they are; frames outside the episodes too.

    Args:
        values: (N,) per-frame values.
        starts: (E,) first frame of each episode.
        ends: (E,) one past the last frame of each episode.
        by: (E,) scope label per episode (e.g. its task): episodes sharing a label share one
            scale. None: every episode is its own scope.

    Returns:
        (N,) float64 normalised values.
    """
    out = np.array(values, np.float64)
    if len(starts) == 0:
        return out
    lengths = np.asarray(ends, np.int64) - np.asarray(starts, np.int64)
    frames = episode_frames(starts, ends)
    peak = np.maximum.reduceat(out[frames], np.cumsum(lengths) - lengths)
    if by is not None:
        labels = np.unique(np.asarray(by), return_inverse=True)[1].ravel()
        scope_peak = np.full(labels.max() + 1, -np.inf)
        np.maximum.at(scope_peak, labels, peak)
        peak = scope_peak[labels]
    out[frames] /= np.repeat(np.where(peak > 0, peak, 1.0), lengths)
    return out


def trim_zero_tails(values: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """One past each episode's last frame with a positive value (Algorithm 1, line 3).

    With clipped rewards the frames after an episode's last reward are exactly its zero-value
    frames; an episode without any positive value trims to nothing.

    Args:
        values: (N,) per-frame values.
        starts: (E,) first frame of each episode.
        ends: (E,) one past the last frame of each episode.

    Returns:
        (E,) int64 new ends; ``start`` for an episode with no positive value.
    """
    starts = np.asarray(starts, np.int64)
    if len(starts) == 0:
        return starts.copy()
    frames = episode_frames(starts, ends)
    lengths = np.asarray(ends, np.int64) - starts
    last = np.maximum.reduceat(
        np.where(values[frames] > 0, frames, -1), np.cumsum(lengths) - lengths
    )
    return np.where(last >= 0, last + 1, starts)


NORMALIZE = ("task", "episode", "none")


def index_returns(
    index: PlayIndex,
    *,
    gamma: float = 0.95,
    clip_negative: bool = True,
    binarize: bool = True,
    truncate: bool = True,
    truncate_gap: int = 0,
    normalize: str = "task",
) -> np.ndarray:
    """Returns of the frames of an index's episodes (0 on every other frame).

    Each listed episode ends its returns at its last frame, whether or not the recording flagged
    it (a truncated recording, a trimmed split).

    Args:
        index: the episodes.
        gamma, clip_negative, binarize, truncate, truncate_gap: see :func:`discounted_returns`.
        normalize: ``task`` or ``episode`` scales each task's (episode's) returns to peak at 1
            (:func:`normalize_returns`); ``none`` keeps them.

    Returns:
        (N,) float64 returns over the index's whole frame range.
    """
    if normalize not in NORMALIZE:
        raise ValueError(f"normalize: expected one of {NORMALIZE}, got {normalize!r}")
    starts, ends = index.starts, index.ends
    frames = episode_frames(starts, ends)
    terminal = index.terminal[frames]
    terminal[np.cumsum(ends - starts) - 1] = True
    returns = np.zeros(len(index.reward))
    returns[frames] = discounted_returns(
        index.reward[frames],
        terminal,
        gamma,
        clip_negative=clip_negative,
        binarize=binarize,
        truncate=truncate,
        truncate_gap=truncate_gap,
    )
    if normalize == "none":
        return returns
    return normalize_returns(returns, starts, ends, by=index.task if normalize == "task" else None)
