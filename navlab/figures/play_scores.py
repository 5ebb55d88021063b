"""Play-data scores: how well the agent that recorded each play dataset played.

Pretraining on play data of a trained agent rather than of random play is a condition of the
thesis's comparison (upstream recorded with a PPO agent; Fig. 3.8 asks whether play-data
quality matters), so each condition's report says how good its player was: per dataset (one
game of one recording) the raw return of every episode that ended in it (its last row is
terminal or truncated; an episode cut by the end of the recording is left out), their mean with
a Student-t interval over episodes, and the range.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from navlab.figures.aggregate import _fmt, _number, confidence_interval
from navlab.storage import FrameDataset
from navlab.storage.atomic import atomic_write_bytes


def episode_returns(dataset: FrameDataset) -> np.ndarray:
    """(E,) raw returns of the dataset's episodes that ended (terminal or truncated)."""
    starts, ends = dataset.episodes()
    reward = dataset.column("reward").astype(np.float64)
    ended = dataset.column("terminal") | dataset.column("truncated")
    totals = np.add.reduceat(reward, starts) if len(starts) else np.empty(0)
    return totals[ended[ends - 1]]


def _rows(root: Path, sources: Sequence[str], confidence: float) -> tuple[list[dict], list[str]]:
    """The rows of every dataset found, and one line per source without any."""
    rows, missing = [], []
    for source in sources:
        folder = root / source
        games = sorted(p.parent for p in folder.glob("*/manifest.json"))
        if not games:
            missing.append(f"{folder}: no play dataset (*/manifest.json) there (not recorded yet?)")
        for path in games:
            dataset = FrameDataset(path)
            returns = episode_returns(dataset)
            mean, half = confidence_interval(returns, confidence)
            meta = dataset.manifest.get("meta", {})
            policy = (meta.get("policy_run") or {}).get("run_dir")
            rows.append(
                {
                    "source": source,
                    "game": path.name,
                    "agent": meta.get("agent", "?") + (f" ({policy})" if policy else ""),
                    "frames": len(dataset),
                    "episodes": len(returns),
                    "mean": mean,
                    "half": half,
                    "min": float(returns.min()) if len(returns) else float("nan"),
                    "max": float(returns.max()) if len(returns) else float("nan"),
                }
            )
    if not rows:
        raise FileNotFoundError(f"figure.sources: {'; '.join(missing)}")
    return rows, missing


def write_play_scores_report(
    runs: str | Path,
    *,
    out: str | Path | None = None,
    name: str = "play_scores",
    sources: Sequence[str] = (),
    confidence: float = 0.95,
    digits: int = 1,
) -> Path:
    """Writes ``<name>.md`` and ``<name>.csv``: a row per play dataset under each source.

    Args:
        runs: the directory the sources are relative to (a sweep's ``out``).
        out: where to write; None: ``runs``.
        name: the files' stem.
        sources: folders holding one play dataset per game, e.g. ``data/atari_play``.
        confidence: the interval's coverage.
        digits: decimals in the Markdown table.

    Returns:
        The path of ``<name>.md``.

    Raises:
        ValueError: no source given.
        FileNotFoundError: no source holds a play dataset (one that holds none is listed).
    """
    if not sources:
        raise ValueError("figure.sources: expected at least one folder of play datasets")
    root = Path(runs)
    out = root if out is None else Path(out)
    rows, missing = _rows(root, sources, confidence)
    conf = round(100 * confidence)
    keys = ["source", "game", "agent", "frames", "episodes", "mean", "half", "min", "max"]
    table = io.StringIO()
    writer = csv.writer(table)
    writer.writerow([*keys[:6], "ci_half_width", "min", "max"])
    for r in rows:
        writer.writerow([r[k] if isinstance(r[k], str | int) else _number(r[k]) for k in keys])
    lines = [
        "# Play data: how well each recording's agent played",
        "",
        f"| source | game | agent | frames | ended episodes | mean return ± {conf}% CI | "
        "min | max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        mean = f"{_fmt(r['mean'], digits)} ± {_fmt(r['half'], digits)}"
        cells = [r["source"], r["game"], r["agent"], str(r["frames"]), str(r["episodes"]), mean]
        lines.append(
            "| " + " | ".join([*cells, _fmt(r["min"], digits), _fmt(r["max"], digits)]) + " |"
        )
    lines += [
        "",
        f"Raw episode returns of the episodes that ended in the recording; interval: the {conf}% "
        "Student-t interval over those episodes. CSV: "
        f"[{name}.csv]({name}.csv).",
    ]
    if missing:
        lines += ["", "## Missing play data", "", *(f"- {m}" for m in missing)]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / f"{name}.csv", table.getvalue().encode())
    report = out / f"{name}.md"
    atomic_write_bytes(report, ("\n".join(lines) + "\n").encode())
    return report
