"""Reading a run's ``metrics.csv`` into columns, and the reward summaries figures share."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np


def read_metrics(path: str | Path, required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Reads a metrics CSV (a header row, one row per logged step) as float columns.

    Empty cells (a metric not logged in that row) become NaN.

    Args:
        path: the CSV file, e.g. a navlab-rl run's ``metrics.csv``.
        required: columns that must be present.

    Returns:
        Column name -> (rows,) float64 array.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file has no header, lacks a required column, or holds a value that is
            not a number (the message names the file, the row and the column).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics file")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if not reader.fieldnames:
            raise ValueError(f"{path}: empty file, expected a header row of metric names")
        missing = [c for c in required if c not in reader.fieldnames]
        if missing:
            raise ValueError(f"{path}: missing columns {missing}; it has {reader.fieldnames}")
        columns: dict[str, list[float]] = {name: [] for name in reader.fieldnames}
        for row_number, row in enumerate(reader, start=2):
            for name, cell in row.items():
                try:
                    columns[name].append(float(cell) if cell not in ("", None) else np.nan)
                except ValueError:
                    raise ValueError(
                        f"{path}: row {row_number}, column {name!r}: "
                        f"expected a number, got {cell!r}"
                    ) from None
    return {name: np.asarray(values, dtype=np.float64) for name, values in columns.items()}


def episode_weighted_mean(rewards: np.ndarray, episodes: np.ndarray) -> float:
    """Mean return over every episode behind per-row means.

    Args:
        rewards: (rows,) mean return of the episodes that ended in each row (NaN: none did).
        episodes: (rows,) how many episodes ended in each row.

    Returns:
        The mean over all those episodes; NaN when none ended.
    """
    ended = np.nan_to_num(episodes) > 0
    if not ended.any():
        return float("nan")
    return float(np.average(rewards[ended], weights=episodes[ended]))


def smooth_rewards(rewards: np.ndarray, episodes: np.ndarray, window: int) -> np.ndarray:
    """Episode-weighted moving mean of per-row returns over the last ``window`` rows.

    Rows where no episode ended in the window are NaN, so a curve shows gaps, not zeros.

    Args:
        rewards: (rows,) mean return of the episodes that ended in each row (NaN: none did).
        episodes: (rows,) how many episodes ended in each row.
        window: rows per mean, >= 1.

    Returns:
        (rows,) the smoothed curve.
    """
    if window < 1:
        raise ValueError(f"window: expected >= 1, got {window}")
    counts = np.nan_to_num(episodes)
    totals = np.where(counts > 0, np.nan_to_num(rewards) * counts, 0.0)
    kernel = np.ones(window)
    summed = np.convolve(totals, kernel)[: len(totals)]
    weights = np.convolve(counts, kernel)[: len(counts)]
    out = np.full(len(totals), np.nan)
    np.divide(summed, weights, out=out, where=weights > 0)
    return out
