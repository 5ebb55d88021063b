"""The claims table: each thesis claim in its own words, what was measured, and a verdict.

A claim compares one method with baselines on one metric, per panel (a game or city), over seeds
paired by seed number (the same seed of every method shares the data, split and environment
seeds). Its metric is one of:

- ``auc``: the area under the learning curve, as the mean train episode reward over the whole
  run (``y`` weighted by ``weights``, the episodes that ended in each logged row);
- ``final``: the last point of the run's smoothed curve (as in ``figure=curves``'s table);
- a dotted path into a JSON file of each run (``figure=tables``'s rules), ``{panel}`` replaced
  by each panel: ``outputs.probe.{panel}.r2`` in a pretraining's ``manifest.json`` is the value
  probe's held-out R^2 on that game.

The rules (also written into the report):

- ``kind: beats`` ("VEP beats TCN"): per baseline and panel the paired difference method -
  baseline over the seeds both have, mean +- t_{(1+c)/2, n-1} s_d / sqrt(n) (Student t on the
  per-seed differences). A row is *reproduced* when the whole interval is above 0, *contradicted*
  when it is below 0, else (or with fewer than 2 paired seeds) *inconclusive*. The claim is
  reproduced when every row is, contradicted when any row is, else inconclusive.
- ``kind: ratio`` ("VEP's rewards are up to 2x those of the best baseline", ``ratio: 2``): per
  panel the ratio of the method's mean to the mean of the baseline with the highest mean, with a
  95% percentile bootstrap interval (seeds resampled with replacement, each method on its own,
  10,000 draws, a fixed generator). A row is *reproduced* when its interval is above 1 and
  reaches ``ratio``, *contradicted* when its upper end is below ``ratio``, else inconclusive.
  The claim ("up to") is reproduced when some row is, contradicted when every row is, else
  inconclusive.
- ``kind: apart`` (a check that the scale can decide, e.g. the ceiling against the floor,
  ``factor: 3``): per panel the gap between the means, method - baseline, against each one's
  Student-t half-width over seeds. A row is *reproduced* (apart) when the gap exceeds ``factor``
  times the larger half-width, *contradicted* when it does not, inconclusive with fewer than 2
  seeds a side. The check is reproduced when at least ``min_panels`` rows are (default: all),
  contradicted when that many can no longer be.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navlab.figures.aggregate import (
    GROUP_BY,
    METRICS_FILES,
    _fmt,
    _number,
    aggregate_runs,
    confidence_interval,
)
from navlab.figures.metrics import episode_weighted_mean, read_metrics
from navlab.figures.tables import aggregate_tables
from navlab.storage.atomic import atomic_write_bytes

REPRODUCED, CONTRADICTED, INCONCLUSIVE = "reproduced", "contradicted", "inconclusive"
KINDS = ("beats", "ratio", "apart")
BOOTSTRAP_DRAWS = 10_000
CLAIM_KEYS = {"claim", "source", "metric", "file", "panel_by", "method", "baselines", "panels"}
CLAIM_KEYS |= {"kind", "ratio", "factor", "min_panels", "y", "weights"}

Values = dict[tuple[str, str], dict[str, float]]  # (panel, method) -> seed -> value


@dataclass
class Row:
    """One comparison of a claim: the method against one baseline (or the best) in one panel.

    Args:
        panel: the panel ("" for one).
        baseline: the baseline's name.
        n: the seeds the comparison used (paired seeds for ``beats``).
        method_mean: the method's mean over its seeds.
        baseline_mean: the baseline's mean over its seeds.
        estimate: the paired mean difference (``beats``) or the ratio of means (``ratio``).
        low: the interval's lower end (NaN: none); ``apart``: the method's half-width.
        high: the interval's upper end (NaN: none); ``apart``: the baseline's half-width.
        verdict: reproduced, contradicted or inconclusive.
    """

    panel: str
    baseline: str
    n: int
    method_mean: float
    baseline_mean: float
    estimate: float
    low: float
    high: float
    verdict: str


def paired_difference(
    method: Mapping[str, float], baseline: Mapping[str, float], confidence: float = 0.95
) -> tuple[float, float, float, int]:
    """The mean of method - baseline over the seeds both have, and its Student-t interval.

    Returns:
        (mean, low, high, n); the interval is NaN for fewer than 2 paired seeds.
    """
    seeds = sorted(set(method) & set(baseline))
    diffs = [method[s] - baseline[s] for s in seeds]
    mean, half = confidence_interval(diffs, confidence)
    return mean, mean - half, mean + half, len(seeds)


def ratio_interval(
    method: Sequence[float], baseline: Sequence[float], confidence: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """The ratio of means and its percentile bootstrap interval (each side resampled alone).

    Returns:
        (ratio, low, high); NaN where a mean is 0 or a side has fewer than 2 values.
    """
    a, b = np.asarray(method, np.float64), np.asarray(baseline, np.float64)
    if len(a) == 0 or len(b) == 0 or b.mean() == 0:
        return math.nan, math.nan, math.nan
    ratio = float(a.mean() / b.mean())
    if len(a) < 2 or len(b) < 2:
        return ratio, math.nan, math.nan
    rng = np.random.default_rng(seed)
    ma = a[rng.integers(0, len(a), (BOOTSTRAP_DRAWS, len(a)))].mean(axis=1)
    mb = b[rng.integers(0, len(b), (BOOTSTRAP_DRAWS, len(b)))].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        draws = ma / mb
    tail = 50.0 * (1.0 - confidence)
    low, high = np.nanpercentile(draws, [tail, 100.0 - tail])
    return ratio, float(low), float(high)


def beats_verdict(low: float, high: float) -> str:
    if math.isnan(low) or math.isnan(high):
        return INCONCLUSIVE
    return REPRODUCED if low > 0 else CONTRADICTED if high < 0 else INCONCLUSIVE


def ratio_verdict(low: float, high: float, ratio: float) -> str:
    if math.isnan(low) or math.isnan(high):
        return INCONCLUSIVE
    if high < ratio:
        return CONTRADICTED
    return REPRODUCED if low > 1.0 else INCONCLUSIVE


def apart_verdict(gap: float, half_widths: Sequence[float], factor: float) -> str:
    if math.isnan(gap) or any(math.isnan(h) for h in half_widths):
        return INCONCLUSIVE
    return REPRODUCED if gap > factor * max(half_widths) else CONTRADICTED


def claim_verdict(kind: str, rows: Sequence[Row], min_panels: int | None = None) -> str:
    """A claim's verdict from its rows (see the module docstring)."""
    verdicts = [r.verdict for r in rows]
    if not verdicts:
        return INCONCLUSIVE
    if kind == "apart":
        need = len(verdicts) if min_panels is None else min_panels
        if verdicts.count(REPRODUCED) >= need:
            return REPRODUCED
        return CONTRADICTED if len(verdicts) - verdicts.count(CONTRADICTED) < need else INCONCLUSIVE
    if kind == "ratio":
        if REPRODUCED in verdicts:
            return REPRODUCED
        return CONTRADICTED if all(v == CONTRADICTED for v in verdicts) else INCONCLUSIVE
    if CONTRADICTED in verdicts:
        return CONTRADICTED
    return REPRODUCED if all(v == REPRODUCED for v in verdicts) else INCONCLUSIVE


def _check(claim: Mapping[str, Any], number: int) -> None:
    where = f"figure.claims.{number}"
    unknown = set(claim) - CLAIM_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown keys {sorted(unknown)}; known: {sorted(CLAIM_KEYS)}")
    for key in ("claim", "source", "metric", "method", "baselines"):
        if not claim.get(key):
            raise ValueError(f"{where}.{key}: required")
    if claim.get("kind", "beats") not in KINDS:
        raise ValueError(f"{where}.kind: expected one of {list(KINDS)}, got {claim['kind']!r}")
    if claim.get("kind") == "ratio" and not claim.get("ratio"):
        raise ValueError(f"{where}.ratio: required with kind ratio, e.g. 2.0")
    if claim["metric"] not in ("auc", "final") and not claim.get("file"):
        raise ValueError(f"{where}.file: required for the JSON value {claim['metric']!r}")


def _auc(run_dir: Path, y: str, weights: str) -> float:
    path = next(run_dir / f for f in METRICS_FILES if (run_dir / f).is_file())
    metrics = read_metrics(path, required=(y, weights))
    return episode_weighted_mean(metrics[y], metrics[weights])


def claim_values(root: Path, claim: Mapping[str, Any], group_by: Sequence[str]) -> Values:
    """Every (panel, method)'s value per seed for one claim's metric, from the runs under
    ``root / claim["source"]`` (or under each of a list of sources, e.g. the pretrainings on two
    kinds of play data); runs that cannot count (``figure=curves``'s and ``figure=tables``'s
    rules) are left out."""
    sources = claim["source"]
    if not isinstance(sources, str):
        merged: Values = {}
        for source in sources:
            merged.update(claim_values(root, {**claim, "source": source}, group_by))
        return merged
    source = root / sources
    methods = [claim["method"], *claim["baselines"]]
    panels = claim.get("panels")
    metric = claim["metric"]
    values: Values = {}
    if metric in ("auc", "final"):
        y, weights = claim.get("y", "train/episode_reward"), claim.get("weights", "train/episodes")
        agg = aggregate_runs(
            source,
            group_by=group_by,
            y=y,
            weights=weights,
            panel_by=claim.get("panel_by") or (),
            methods=methods,
            panels=panels,
        )
        for g in agg.groups:
            by_seed = values.setdefault((g.panel, g.name), {})
            for r in g.runs:
                by_seed[str(r.seed)] = r.final if metric == "final" else _auc(r.path, y, weights)
        return values
    paths = {p: metric.format(panel=p) for p in panels or [""]}
    tables = aggregate_tables(
        source, file=claim["file"], values=list(paths.values()), group_by=group_by, methods=methods
    )
    for panel, path in paths.items():
        for cell in tables.cells[path]:
            by_seed = dict(zip((str(s) for s in cell.seeds), cell.values, strict=True))
            values[panel, cell.group] = by_seed
    return values


def _mean(values: Mapping[str, float]) -> float:
    return float(np.mean(list(values.values()))) if values else math.nan


def evaluate_claim(claim: Mapping[str, Any], values: Values, confidence: float = 0.95) -> list[Row]:
    """The claim's rows: per panel, one per baseline (``beats``) or one against the best
    baseline by mean (``ratio``)."""
    kind = claim.get("kind", "beats")
    method = claim["method"]
    panels = claim.get("panels") or sorted({p for p, _ in values})
    rows: list[Row] = []
    if not values:  # no runs at all: no rows (the table says so)
        return rows
    for panel in panels:
        mine = values.get((panel, method), {})
        if kind == "ratio":
            means = {b: _mean(values.get((panel, b), {})) for b in claim["baselines"]}
            means = {b: m for b, m in means.items() if not math.isnan(m)}
            if not means:
                continue
            best = max(means, key=means.get)
            theirs = values[panel, best]
            est, low, high = ratio_interval(list(mine.values()), list(theirs.values()), confidence)
            verdict = ratio_verdict(low, high, float(claim["ratio"]))
            n = min(len(mine), len(theirs))
            rows.append(Row(panel, best, n, _mean(mine), means[best], est, low, high, verdict))
            continue
        for baseline in claim["baselines"]:
            theirs = values.get((panel, baseline), {})
            if kind == "apart":
                (m_mean, m_half), (b_mean, b_half) = (
                    confidence_interval(list(v.values()), confidence) for v in (mine, theirs)
                )
                est = m_mean - b_mean
                low, high, n = m_half, b_half, min(len(mine), len(theirs))
                verdict = apart_verdict(est, (m_half, b_half), float(claim.get("factor", 3.0)))
                rows.append(Row(panel, baseline, n, m_mean, b_mean, est, low, high, verdict))
                continue
            est, low, high, n = paired_difference(mine, theirs, confidence)
            verdict = beats_verdict(low, high)
            rows.append(
                Row(panel, baseline, n, _mean(mine), _mean(theirs), est, low, high, verdict)
            )
    return rows


def _claims_csv(results: list[tuple[Mapping[str, Any], list[Row], str]]) -> bytes:
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(
        [
            "claim",
            "kind",
            "metric",
            "method",
            "panel",
            "baseline",
            "n",
            "method_mean",
            "baseline_mean",
            "estimate",
            "low",
            "high",
            "verdict",
            "claim_verdict",
        ]
    )
    for claim, rows, verdict in results:
        for r in rows:
            writer.writerow(
                [
                    claim["claim"],
                    claim.get("kind", "beats"),
                    claim["metric"],
                    claim["method"],
                    r.panel,
                    r.baseline,
                    r.n,
                    _number(r.method_mean),
                    _number(r.baseline_mean),
                    _number(r.estimate),
                    _number(r.low),
                    _number(r.high),
                    r.verdict,
                    verdict,
                ]
            )
    return out.getvalue().encode()


def _measured(claim: Mapping[str, Any], r: Row, digits: int) -> str:
    where = f" on {r.panel}" if r.panel else ""
    if claim.get("kind") == "ratio":
        return (
            f"{claim['method']} / best baseline ({r.baseline}){where}: "
            f"{_fmt(r.method_mean, digits)} / {_fmt(r.baseline_mean, digits)}"
        )
    return (
        f"{claim['method']} - {r.baseline}{where}: "
        f"{_fmt(r.method_mean, digits)} - {_fmt(r.baseline_mean, digits)}"
    )


def claims_markdown(
    results: list[tuple[Mapping[str, Any], list[Row], str]], conf: int, digits: int = 3
) -> str:
    """The claims table: claim | metric | what was measured | n | estimate | interval | verdict;
    a claim's first row carries its verdict in bold."""
    lines = [
        f"| claim (thesis) | metric | measured | seeds | estimate | {conf}% interval | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for claim, rows, verdict in results:
        if not rows:
            lines.append(
                f"| {claim['claim']} | {claim['metric']} | no runs: "
                f"{claim.get('missing', 'none for these methods and panels')} | 0 | - | - | "
                f"**{verdict}** |"
            )
        for i, r in enumerate(rows):
            head, metric = (claim["claim"], claim["metric"]) if i == 0 else ("", "")
            if claim.get("kind") == "apart":
                interval = f"half-widths {_fmt(r.low, digits)}, {_fmt(r.high, digits)}"
            elif math.isnan(r.low):
                interval = "-"
            else:
                interval = f"[{_fmt(r.low, digits)}, {_fmt(r.high, digits)}]"
            shown = f"**{verdict}** ({r.verdict})" if i == 0 else r.verdict
            lines.append(
                f"| {head} | {metric} | {_measured(claim, r, digits)} | {r.n} | "
                f"{_fmt(r.estimate, digits)} | {interval} | {shown} |"
            )
    return "\n".join(lines) + "\n"


def write_claims_report(
    runs: str | Path,
    *,
    out: str | Path | None = None,
    name: str = "claims",
    claims: Sequence[Mapping[str, Any]] = (),
    group_by: Sequence[str] = GROUP_BY,
    confidence: float = 0.95,
    title: str | None = None,
    digits: int = 3,
) -> Path:
    """Writes ``<name>.md`` (the claims table and its rules) and ``<name>.csv`` (every row).

    Args:
        runs: the directory whose subdirectories (each claim's ``source``) hold the runs.
        out: where to write; None: ``runs``.
        name: the files' stem.
        claims: the claims: ``claim`` (the thesis's words), ``source`` (a subdirectory of
            ``runs``, or a list of them), ``metric``, ``method``,
            ``baselines``, and optionally ``panels``, ``panel_by`` (e.g. ``[tags.task]``),
            ``file`` (for a JSON value), ``kind`` (beats | ratio), ``ratio``, ``y``,
            ``weights``; see the module docstring.
        group_by: the keys naming a run's method (as ``figure=curves``).
        confidence: the intervals' coverage.
        title: the report's title; None: "Claims".
        digits: decimals in the table.

    Returns:
        The path of ``<name>.md``.
    """
    if not claims:
        raise ValueError("figure.claims: expected at least one claim, got none")
    for number, claim in enumerate(claims):
        _check(claim, number)
    root = Path(runs)
    out = root if out is None else Path(out)
    results = []
    for claim in claims:
        try:
            values = claim_values(root, claim, group_by)
        except (ValueError, FileNotFoundError) as err:  # no runs there (yet): no verdict
            values = {}
            claim = {**claim, "missing": " ".join(str(err).split())}
        rows = evaluate_claim(claim, values, confidence)
        verdict = claim_verdict(claim.get("kind", "beats"), rows, claim.get("min_panels"))
        results.append((claim, rows, verdict))
    conf = round(100 * confidence)
    text = [
        f"# {title or 'Claims'}",
        "",
        claims_markdown(results, conf, digits),
        f"Runs below `{root}`. Rules: a `beats` row is the paired difference method - baseline "
        f"over the seeds both have, with its {conf}% Student-t interval over the per-seed "
        "differences; reproduced when the interval is above 0, contradicted when below, "
        "inconclusive otherwise (or with fewer than 2 seeds); a `beats` claim is reproduced "
        "when every row is, contradicted when any row is. A `ratio` row is the method's mean "
        "over the best baseline's (by mean), with a percentile bootstrap interval over seeds "
        f"({BOOTSTRAP_DRAWS} draws); reproduced when it is above 1 and reaches the claimed ratio, "
        'contradicted when its upper end is below it; a `ratio` ("up to") claim is reproduced '
        "when some row is, contradicted when every row is. An `apart` row (a check that the "
        "scale can decide) compares the gap of the means with the larger Student-t half-width: "
        "apart when the gap exceeds the factor times it; the check holds when `min_panels` rows "
        "(default: all) are apart. `auc`: the mean train episode reward "
        "over the whole run; `final`: the last point of the smoothed curve.",
        "",
        f"Every row as CSV: [{name}.csv]({name}.csv).",
    ]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / f"{name}.csv", _claims_csv(results))
    report = out / f"{name}.md"
    atomic_write_bytes(report, ("\n".join(text) + "\n").encode())
    return report
