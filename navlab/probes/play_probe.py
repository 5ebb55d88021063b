"""The value probe over play data: does a frozen encoder's embedding hold the return?"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from torch import nn

from navlab.probes.embedding_plot import plot_embedding_pca
from navlab.probes.value_probe import embed_frames, value_probe
from navlab.samplers import PlayIndex, episode_frames
from navlab.samplers.returns import index_returns


class FrameSource(Protocol):
    def stacked(self, indices: np.ndarray, k: int) -> np.ndarray: ...


def _valued_frames(index: PlayIndex, returns: np.ndarray, task: int) -> np.ndarray:
    """Frames of ``task``'s episodes in ``index`` with a non-zero return (Algorithm 1, line 3)."""
    mine = index.task == task
    frames = episode_frames(index.starts[mine], index.ends[mine])
    return frames[returns[frames] > 0]


RIDGES = (1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0, 1000.0)
BOOTSTRAP_DRAWS = 1000


def episode_bootstrap_r2(
    y: np.ndarray,
    prediction: np.ndarray,
    episode: np.ndarray,
    *,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """A percentile bootstrap interval of R^2 = 1 - SSE/SST over whole held-out episodes.

    Episodes are resampled with replacement (frames of one episode are far from independent),
    :data:`BOOTSTRAP_DRAWS` times; a draw whose targets are all equal is left out.

    Args:
        y: (N,) held-out targets.
        prediction: (N,) the probe's predictions.
        episode: (N,) each frame's episode id.
        confidence: the interval's coverage.
        seed: fixes the draws.

    Returns:
        (low, high); NaN for fewer than 2 episodes.
    """
    ids, inverse = np.unique(episode, return_inverse=True)
    if len(ids) < 2:
        return float("nan"), float("nan")
    # per episode: frame count, sum of y, sum of y^2, sum of squared errors
    n = np.bincount(inverse, minlength=len(ids)).astype(np.float64)
    sy = np.bincount(inverse, weights=y, minlength=len(ids))
    syy = np.bincount(inverse, weights=y * y, minlength=len(ids))
    sse = np.bincount(inverse, weights=(y - prediction) ** 2, minlength=len(ids))
    rng = np.random.default_rng([seed, 0xB007])
    counts = np.stack(
        [
            np.bincount(rng.integers(0, len(ids), len(ids)), minlength=len(ids))
            for _ in range(BOOTSTRAP_DRAWS)
        ]
    ).astype(np.float64)  # (draws, episodes)
    total = counts @ n
    sst = counts @ syy - (counts @ sy) ** 2 / total
    ok = sst > 1e-12 * np.maximum(counts @ syy, 1.0)
    r2 = 1.0 - (counts @ sse)[ok] / sst[ok]
    tail = 50.0 * (1.0 - confidence)
    low, high = np.percentile(r2, [tail, 100.0 - tail])
    return float(low), float(high)


def _choose_ridge(
    x: np.ndarray, y: np.ndarray, episode: np.ndarray, ridges: Sequence[float], folds: int = 5
) -> float:
    """The ridge penalty with the best mean R^2 over folds of whole episodes of the fit frames.

    Whole episodes per fold, so that neighbouring (nearly equal) frames never sit on both
    sides of a split; with fewer than two episodes the largest penalty is taken.
    """
    groups = np.array_split(np.unique(episode), min(folds, len(np.unique(episode))))
    scores = np.zeros(len(ridges))
    used = 0
    for group in groups:
        held = np.isin(episode, group)
        if held.all() or np.ptp(y[held]) == 0:
            continue
        used += 1
        for i, r in enumerate(ridges):
            scores[i] += value_probe(x[~held], y[~held], x[held], y[held], ridge=r)["r2"]
    return float(ridges[int(np.argmax(scores))]) if used else float(max(ridges))


def probe_play(
    encoder: nn.Module,
    frames: FrameSource,
    train: PlayIndex,
    held_out: PlayIndex,
    *,
    task_names: Sequence[str],
    frame_stack: int = 1,
    max_frames: int = 10_000,
    seed: int = 0,
    plot_dir: str | Path | None = None,
    ridges: Sequence[float] = RIDGES,
    **returns: Any,
) -> dict[str, dict[str, float]]:
    """Fits a linear value probe per task on ``train`` episodes, scores it on ``held_out`` ones.

    Targets are the Monte Carlo returns of :func:`navlab.samplers.returns.index_returns`;
    frames whose return is 0 are left out, as VEP leaves them out of training.

    Args:
        encoder: the frozen encoder.
        frames: the frame source the indices point into.
        train: episodes to fit the probe on.
        held_out: episodes to score it on.
        task_names: a name per task id (the games).
        frame_stack: frames per observation.
        max_frames: frames drawn per task and side (bounds time and memory).
        seed: fixes the draws.
        plot_dir: where to write ``value_pca_<task>.png`` of the held-out embeddings.
        ridges: ridge penalties to choose from, by 5-fold cross-validation over whole fit
            episodes.
        **returns: options of ``index_returns`` (gamma, truncate, ...).

    Returns:
        Per task name: ``r2``, its 95% bootstrap interval over the held-out episodes
        (``r2_low``, ``r2_high``: :func:`episode_bootstrap_r2`), ``mse``, the chosen ``ridge``
        and the frame and episode counts; tasks that lack rewarded frames on a side are left
        out.
    """
    rng = np.random.default_rng([seed, 0x9_0BE])
    results: dict[str, dict[str, float]] = {}
    for task, name in enumerate(task_names):
        sides = []
        for index in (train, held_out):
            values = index_returns(index, **returns)
            chosen = _valued_frames(index, values, task)
            if len(chosen) > max_frames:
                chosen = np.sort(rng.choice(chosen, size=max_frames, replace=False))
            sides.append((chosen, values[chosen]))
        (fit_idx, fit_y), (test_idx, test_y) = sides
        if len(fit_idx) < 2 or len(test_idx) < 2 or np.ptp(test_y) == 0:
            continue
        fit_x = embed_frames(encoder, frames.stacked(fit_idx, frame_stack))
        test_x = embed_frames(encoder, frames.stacked(test_idx, frame_stack))
        episode = np.searchsorted(np.sort(train.starts), fit_idx, side="right")
        ridge = _choose_ridge(fit_x, fit_y, episode, ridges)
        probe = value_probe(fit_x, fit_y, test_x, test_y, ridge=ridge)
        test_episode = np.searchsorted(np.sort(held_out.starts), test_idx, side="right")
        prediction = test_x.astype(np.float64) @ probe["weights"] + probe["bias"]
        low, high = episode_bootstrap_r2(test_y, prediction, test_episode, seed=seed)
        results[name] = {
            "r2": float(probe["r2"]),
            "r2_low": low,
            "r2_high": high,
            "test_episodes": len(np.unique(test_episode)),
            "mse": float(probe["mse"]),
            "ridge": ridge,
            "fit_frames": len(fit_idx),
            "test_frames": len(test_idx),
        }
        if plot_dir is not None and test_x.shape[1] >= 2:  # a 2-D picture needs 2 dimensions
            plot_embedding_pca(
                test_x,
                test_y,
                Path(plot_dir) / f"value_pca_{name}.png",
                title=f"{name}: held-out embeddings by return (probe R^2 {probe['r2']:.3f})",
            )
    return results


class PlayData(Protocol):
    """A play datamodule as the probe reads it (``datamodules.atari_play.AtariPlayDataModule``)."""

    games: list[str]
    frame_stack: int

    def prepare(self) -> Any: ...

    def split(self) -> tuple[PlayIndex, PlayIndex]: ...


def probe_games(
    encoder: nn.Module,
    sources: Sequence[PlayData],
    *,
    games: Sequence[str],
    pretrained: dict[str, str],
    **options: Any,
) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """:func:`probe_play` over each source's split, for ``games``, with their provenance.

    Each result names its game's dataset hash (``dataset``) and whether the encoder was
    pretrained on that game (``pretrained_on``). A game not pretrained on whose recording has
    the content hash of one the encoder was pretrained on is refused: a held-out game must be
    recorded apart.

    Args:
        encoder: the frozen encoder.
        sources: datamodules whose ``split()`` gives the fit and scored episodes.
        games: the games to report, in order (a source's other games are probed, not kept).
        pretrained: game -> dataset content hash of each game the encoder was pretrained on.
        **options: :func:`probe_play`'s options (max_frames, seed, plot_dir, gamma, ...).

    Returns:
        (game -> probe result, input hashes: ``probe:<game>`` -> the dataset hash of each game
        in ``games``, ``dataset:<game>`` -> that of each pretrained game).

    Raises:
        ValueError: a held-out game's recording is a pretraining one.
    """
    results: dict[str, dict[str, Any]] = {}
    hashes: dict[str, str] = {}
    for source in sources:
        frames = source.prepare()
        for game, dataset in zip(source.games, frames.datasets, strict=True):
            same = [g for g, h in pretrained.items() if h == dataset.content_hash]
            if game not in pretrained and same:
                raise ValueError(
                    f"probe.games: {game}'s play data ({dataset.root}) is the recording of "
                    f"{same[0]} that the encoder was pretrained on; record the held-out game "
                    f"on its own (navlab-data data.games=[{game}])"
                )
            hashes[f"probe:{game}"] = dataset.content_hash
        train, held_out = source.split()
        found = probe_play(
            encoder,
            frames,
            train,
            held_out,
            task_names=list(source.games),
            frame_stack=source.frame_stack,
            **options,
        )
        for game, r in found.items():
            results[game] = {
                **r,
                "dataset": hashes[f"probe:{game}"],
                "pretrained_on": game in pretrained,
            }
    kept = {g: results[g] for g in games if g in results}
    provenance = {f"probe:{g}": hashes[f"probe:{g}"] for g in games}
    provenance.update({f"dataset:{g}": h for g, h in pretrained.items()})
    return kept, provenance
