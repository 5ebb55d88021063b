"""Curves of one logged metric over a sweep: the mean over seeds with a confidence band.

Every run directory below a root is found by the ``.hydra/config.yaml`` Hydra writes into it
(``outputs/<task>/multirun/<time>/<num>_<overrides>/`` for a sweep's jobs, or any tree of them).
Each run's group (the method compared) is the first of ``group_by`` that it sets: a config key
(``tags.method``) or a config-group choice from ``.hydra/hydra.yaml`` (``objective``,
``encoder``); with ``panel_by`` (``tags.task``: the game or city) each panel of the figure
holds one value of it, found the same way. Its seed is the config's ``seed``.

The rules (also written into report.md):

- A run's curve is its metric ``y`` smoothed as the quickstart does (:func:`smooth_rewards`:
  a trailing mean over ``window`` rows, weighted by ``weights``, e.g. the episodes that ended in
  each row; without ``weights`` every logged row weighs one), against ``x``.
- A group's curve is the mean over its runs, each interpolated linearly onto the union of their
  ``x`` values inside the range that every run of the group covers (nothing is extrapolated),
  and a Student-t band: mean +- t_{(1+c)/2, n-1} * s / sqrt(n), with s the sample standard
  deviation over the n seeds. One seed: no band.
- A run's final value is the last point of its smoothed curve; the table gives each group's
  mean, the band's half-width and every seed's value.
- Runs that cannot count are listed in report.md with the reason, never dropped unsaid: no
  ``manifest.json`` (failed or unfinished), no metrics file or no values of ``y``, no group,
  no panel, fewer rows than the longest run of its group, a second run of the same group and
  seed; and every expected (panel, method, seed) that has no run at all.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from navlab.figures.canvas import new_figure, save_figure
from navlab.figures.metrics import read_metrics, smooth_rewards
from navlab.storage.atomic import atomic_write_bytes

HYDRA_CONFIG = Path(".hydra") / "config.yaml"
METRICS_FILES = ("metrics.csv", "csv/metrics.csv")  # navlab-rl's, navlab-pretrain's CSVLogger
GROUP_BY = ("tags.method", "objective", "encoder")  # conf/figure/curves.yaml's default
SKIPPED_TASKS = ("figure",)  # navlab-figure's own run directories hold no metrics


@dataclass
class Run:
    """One run directory and what it logged.

    Args:
        path: the run directory.
        group: the value of the first ``group_by`` key it sets, or None.
        panel: the value of the first ``panel_by`` key it sets; "" without ``panel_by``.
        seed: its ``seed``.
        overrides: its command-line overrides (``.hydra/overrides.yaml``).
        rows: rows of its metrics file (0: none read).
        x: (points,) increasing x of its smoothed curve.
        y: (points,) the smoothed metric at ``x``.
        problem: why it does not count, or None.
    """

    path: Path
    group: str | None
    panel: str | None
    seed: int | None
    overrides: list[str]
    rows: int = 0
    x: np.ndarray = field(default_factory=lambda: np.empty(0))
    y: np.ndarray = field(default_factory=lambda: np.empty(0))
    problem: str | None = None

    @property
    def final(self) -> float:
        """The last point of the smoothed curve."""
        return float(self.y[-1]) if len(self.y) else math.nan


@dataclass
class Group:
    """The runs of one group that count, and their mean curve.

    Args:
        name: the group's value (e.g. the method).
        panel: the panel it is drawn in (e.g. the game); "" for one panel.
        runs: its runs, by seed.
        x: (points,) the common grid.
        mean: (points,) mean over the runs.
        half_width: (points,) the confidence band's half-width (NaN for one run).
    """

    name: str
    panel: str
    runs: list[Run]
    x: np.ndarray
    mean: np.ndarray
    half_width: np.ndarray

    @property
    def finals(self) -> np.ndarray:
        return np.array([r.final for r in self.runs])


def confidence_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    """Mean and Student-t confidence half-width of independent samples (seeds).

    Args:
        values: (n,) one value per seed.
        confidence: the interval's coverage, in (0, 1).

    Returns:
        (mean, half-width); the half-width is NaN for fewer than two values.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence: expected a value in (0, 1), got {confidence}")
    v = np.asarray(values, dtype=np.float64)
    if len(v) == 0:
        return math.nan, math.nan
    if len(v) < 2:
        return float(v[0]), math.nan
    from scipy import stats  # here: it takes most of a second to import

    t = stats.t.ppf(0.5 + confidence / 2.0, len(v) - 1)
    return float(v.mean()), float(t * v.std(ddof=1) / math.sqrt(len(v)))


def find_run_dirs(root: str | Path) -> list[Path]:
    """Every run directory below ``root`` (``root`` included), sorted by path.

    Raises:
        FileNotFoundError: ``root`` is not a directory.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"runs: no directory {root}")
    found = [p.parent.parent for p in root.rglob(str(HYDRA_CONFIG))]
    return sorted(p for p in found if _config(p).get("task_name") not in SKIPPED_TASKS)


def _config(run_dir: Path) -> Any:
    return OmegaConf.load(run_dir / HYDRA_CONFIG)


def _choices(run_dir: Path) -> dict:
    """The run's config-group choices (``objective: vep``), defaults included."""
    path = run_dir / ".hydra" / "hydra.yaml"
    if not path.is_file():
        return {}
    choices = OmegaConf.select(OmegaConf.load(path), "hydra.runtime.choices")
    return {} if choices is None else OmegaConf.to_container(choices)


def _overrides(run_dir: Path) -> list[str]:
    path = run_dir / ".hydra" / "overrides.yaml"
    return [str(o) for o in OmegaConf.load(path)] if path.is_file() else []


def _group(config: Any, choices: dict, keys: Sequence[str]) -> str | None:
    """The first key's value that the run sets: a config scalar, else a group choice."""
    for key in keys:
        # Interpolations into Hydra's runtime (paths.output_dir) do not resolve here: None.
        value = OmegaConf.select(config, key, throw_on_resolution_failure=False)
        if OmegaConf.is_config(value) or value is None:
            value = choices.get(key)
        if value is not None:
            return str(value)
    return None


def _curve(
    metrics: dict[str, np.ndarray], x: str, y: str, weights: str | None, window: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """The smoothed curve's finite points, sorted by x (a repeated x keeps its last row)."""
    values = metrics[y]
    counts = metrics[weights] if weights else (~np.isnan(values)).astype(np.float64)
    smoothed = smooth_rewards(values, counts, window or max(1, len(values) // 10))
    xs = metrics[x]
    keep = np.isfinite(xs) & np.isfinite(smoothed)
    xs, smoothed = xs[keep], smoothed[keep]
    order = np.argsort(xs, kind="stable")[::-1]  # equal x: the last row first
    _, last = np.unique(xs[order], return_index=True)  # by increasing x
    return xs[order[last]], smoothed[order[last]]


def run_identity(
    run_dir: str | Path, *, group_by: Sequence[str], panel_by: Sequence[str] = ()
) -> Run:
    """A run's group, panel, seed and overrides, read from its Hydra files, nothing logged.

    Args:
        run_dir: a directory holding ``.hydra/config.yaml``.
        group_by: keys tried in order for the run's group.
        panel_by: keys tried in order for the run's panel; empty: one panel.

    Returns:
        The run; ``problem`` says why it cannot count (no manifest.json, no group, no panel).
    """
    run_dir = Path(run_dir)
    config = _config(run_dir)
    seed = OmegaConf.select(config, "seed", throw_on_resolution_failure=False)
    choices = _choices(run_dir)
    group = _group(config, choices, group_by)
    panel = _group(config, choices, panel_by) if panel_by else ""
    run = Run(run_dir, group, panel, seed, _overrides(run_dir))
    if not (run_dir / "manifest.json").is_file():
        run.problem = "no manifest.json: the run failed or did not finish"
    elif run.group is None:
        run.problem = f"no group: it sets none of {list(group_by)}"
    elif run.panel is None:
        run.problem = f"no panel: it sets none of {list(panel_by)}"
    return run


def read_run(
    run_dir: str | Path,
    *,
    group_by: Sequence[str],
    x: str,
    y: str,
    weights: str | None = None,
    window: int | None = None,
    metrics_files: Sequence[str] = METRICS_FILES,
    panel_by: Sequence[str] = (),
) -> Run:
    """Reads one run: its group, seed and smoothed curve, or the reason it cannot count.

    Args:
        run_dir: a directory holding ``.hydra/config.yaml``.
        group_by: keys tried in order for the run's group.
        x: the x column, e.g. ``frames`` or ``step``.
        y: the metric column, e.g. ``train/episode_reward``.
        weights: the column weighing each row in the smoothing (``train/episodes``); None: one.
        window: rows per smoothing mean; None: a tenth of the run's rows.
        metrics_files: candidate metrics CSVs relative to the run directory, the first found.
        panel_by: keys tried in order for the run's panel; empty: one panel.

    Returns:
        The run; ``problem`` says why it cannot count, if so.
    """
    run_dir = Path(run_dir)
    run = run_identity(run_dir, group_by=group_by, panel_by=panel_by)
    path = next((run_dir / f for f in metrics_files if (run_dir / f).is_file()), None)
    if run.problem is None and path is None:
        run.problem = f"no metrics file (looked for {', '.join(metrics_files)})"
    if run.problem is not None:
        return run
    try:
        metrics = read_metrics(path, required=(x, y, *([weights] if weights else [])))
    except ValueError as err:
        run.problem = str(err)
        return run
    run.rows = len(metrics[x])
    run.x, run.y = _curve(metrics, x, y, weights, window)
    if len(run.y) == 0:
        run.problem = f"{path.name}: no values of {y} ({run.rows} rows)"
    return run


def _flag_short_and_repeated(runs: list[Run]) -> None:
    """Marks runs shorter than the longest of their group, and repeats of a (group, seed)."""
    counted = [r for r in runs if r.problem is None]
    longest: dict[tuple[str, str], int] = {}
    for r in counted:
        longest[r.panel, r.group] = max(longest.get((r.panel, r.group), 0), r.rows)
    first: dict[tuple[str, str, Any], Run] = {}
    for r in counted:
        name = f"{r.group} {r.panel}".strip()
        if r.rows < longest[r.panel, r.group]:
            most = longest[r.panel, r.group]
            r.problem = f"unfinished: {r.rows} rows, the longest run of {name} has {most}"
        elif (r.panel, r.group, r.seed) in first:
            counted_dir = first[r.panel, r.group, r.seed].path.name
            r.problem = f"a second run of {name} seed {r.seed} (counted: {counted_dir})"
        else:
            first[r.panel, r.group, r.seed] = r


def mean_curve(runs: Sequence[Run], confidence: float = 0.95) -> tuple[np.ndarray, ...]:
    """The runs' mean curve and band on their common grid (see the module docstring).

    Returns:
        (x, mean, half-width), each (points,); empty when the runs' x ranges do not overlap.
    """
    lo = max(r.x[0] for r in runs)
    hi = min(r.x[-1] for r in runs)
    grid = np.unique(np.concatenate([r.x[(r.x >= lo) & (r.x <= hi)] for r in runs]))
    curves = np.stack([np.interp(grid, r.x, r.y) for r in runs])  # (runs, points)
    band = [confidence_interval(column, confidence) for column in curves.T]
    mean = np.array([m for m, _ in band])
    half = np.array([h for _, h in band])
    return grid, mean, half


@dataclass
class Aggregate:
    """What :func:`aggregate_runs` found.

    Args:
        groups: the groups with runs that count, in report order (by panel, then group).
        runs: every run found, counted or not.
        missing: one line per expected (panel, method, seed) without a run.
    """

    groups: list[Group]
    runs: list[Run]
    missing: list[str]

    @property
    def panels(self) -> list[str]:
        return list(dict.fromkeys(g.panel for g in self.groups))

    @property
    def excluded(self) -> list[Run]:
        return [r for r in self.runs if r.problem is not None]


def _order(names: set[str], expected: Sequence[str] | None) -> list[str]:
    head = [str(m) for m in expected or () if str(m) in names]
    return head + sorted(names - set(head))


def aggregate_runs(
    root: str | Path,
    *,
    group_by: Sequence[str] = GROUP_BY,
    x: str = "frames",
    y: str = "train/episode_reward",
    weights: str | None = "train/episodes",
    window: int | None = None,
    metrics_files: Sequence[str] = METRICS_FILES,
    panel_by: Sequence[str] = (),
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    panels: Sequence[str] | None = None,
    confidence: float = 0.95,
) -> Aggregate:
    """Finds every run below ``root``, groups them and averages each group's curve over seeds.

    Args:
        root: a multirun directory, or any directory holding run directories.
        group_by, x, y, weights, window, metrics_files, panel_by: as :func:`read_run`.
        methods: the groups the figure expects (report order); None: whatever is found.
        seeds: the seeds each expected group should have; None: whatever is found.
        panels: the panels the figure expects (order); None: whatever is found.
        confidence: the band's coverage.

    Returns:
        The groups, every run, and the expected (panel, method, seed) that have no run.

    Raises:
        ValueError: no run below ``root`` can count (the message gives the first reason).
    """
    dirs = find_run_dirs(root)
    if not dirs:
        raise ValueError(f"runs: no run directory (with {HYDRA_CONFIG}) below {root}")
    spec = {"group_by": group_by, "x": x, "y": y, "weights": weights, "window": window}
    spec.update(metrics_files=metrics_files, panel_by=panel_by)
    runs = [read_run(d, **spec) for d in dirs]
    _flag_short_and_repeated(runs)
    counted = [r for r in runs if r.problem is None]
    if not counted:
        raise ValueError(f"runs: no run below {root} can count: {runs[0].path}: {runs[0].problem}")
    groups = []
    for panel in _order({r.panel for r in counted}, panels):
        here = [r for r in counted if r.panel == panel]
        for name in _order({r.group for r in here}, methods):
            members = sorted((r for r in here if r.group == name), key=lambda r: str(r.seed))
            groups.append(Group(name, panel, members, *mean_curve(members, confidence)))
    return Aggregate(groups, runs, missing_runs(runs, root, methods, seeds, panels))


def missing_runs(
    runs: Sequence[Run],
    root: str | Path,
    methods: Sequence[str] | None,
    seeds: Sequence[int] | None,
    panels: Sequence[str] | None,
) -> list[str]:
    """One line per expected (panel, method, seed) that no run (counted or not) has.

    Args:
        runs: every run found.
        root: the directory searched, for the message.
        methods, seeds, panels: as :func:`aggregate_runs` (panels None: the panels found).
    """
    have = {(r.panel, r.group, str(r.seed)) for r in runs}
    return [
        f"{f'{p} ' if p else ''}{m} seed {s}: no run below {root}"
        for p in (panels or _order({r.panel for r in runs if r.panel is not None}, None))
        for m in methods or ()
        for s in seeds or ()
        if (str(p), str(m), str(s)) not in have
    ]


def _number(value: float) -> str:
    return "" if math.isnan(value) else repr(float(value))


def _fmt(value: float, digits: int) -> str:
    return "-" if math.isnan(value) else f"{value:.{digits}f}"


def _seeds(agg: Aggregate) -> list[str]:
    return sorted({str(r.seed) for g in agg.groups for r in g.runs}, key=_seed_key)


def _seed_key(seed: str) -> tuple[int, str]:
    return (int(seed), "") if seed.lstrip("-").isdigit() else (math.inf, seed)


def _final_rows(agg: Aggregate, confidence: float) -> list[dict[str, Any]]:
    """One row per group: n, mean, half-width, and each seed's final value."""
    rows = []
    for g in agg.groups:
        mean, half = confidence_interval(g.finals, confidence)
        by_seed = {str(r.seed): r.final for r in g.runs}
        row = {"panel": g.panel, "group": g.name, "n": len(g.runs), "mean": mean, "half": half}
        rows.append({**row, **by_seed})
    return rows


def _table_csv(rows: list[dict[str, Any]], seeds: list[str]) -> bytes:
    out = io.StringIO()
    writer = csv.writer(out)
    header = ["panel", "group", "n_seeds", "mean", "ci_half_width"]
    writer.writerow(header + [f"seed_{s}" for s in seeds])
    for r in rows:
        cells = [r["panel"], r["group"], r["n"], _number(r["mean"]), _number(r["half"])]
        writer.writerow(cells + [_number(r.get(s, math.nan)) for s in seeds])
    return out.getvalue().encode()


def _table_md(rows: list[dict[str, Any]], seeds: list[str], conf: int, digits: int) -> str:
    panel = ["panel"] if any(r["panel"] for r in rows) else []
    header = [*panel, "group", "seeds", "mean", f"{conf}% CI +-", *(f"seed {s}" for s in seeds)]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for r in rows:
        cells = [r["panel"]] if panel else []
        cells += [str(r["group"]), str(r["n"]), _fmt(r["mean"], digits), _fmt(r["half"], digits)]
        cells += [_fmt(r.get(s, math.nan), digits) for s in seeds]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _band_csv(agg: Aggregate) -> bytes:
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(["panel", "group", "x", "mean", "ci_half_width", "n_seeds"])
    for g in agg.groups:
        for x, m, h in zip(g.x, g.mean, g.half_width, strict=True):
            writer.writerow([g.panel, g.name, _number(x), _number(m), _number(h), len(g.runs)])
    return out.getvalue().encode()


def _runs_csv(agg: Aggregate, root: Path) -> bytes:
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(["run", "panel", "group", "seed", "rows", "final", "counted", "problem"])
    for r in agg.runs:
        final = _number(r.final) if r.problem is None else ""
        row = [r.path.relative_to(root), r.panel or "", r.group or "", r.seed, r.rows, final]
        writer.writerow(row + [r.problem is None, r.problem or ""])
    return out.getvalue().encode()


def _plot(agg: Aggregate, title: str, x_label: str, y_label: str, conf: int):
    """One axes per panel (at most 3 a row); a group keeps its colour across panels."""
    panels = agg.panels
    cols = min(3, len(panels))
    rows = math.ceil(len(panels) / cols)
    fig = new_figure(6.0 if cols == 1 else 4.5 * cols, 4.0 if rows == 1 else 3.5 * rows)
    colours = {name: f"C{i}" for i, name in enumerate(dict.fromkeys(g.name for g in agg.groups))}
    for i, panel in enumerate(panels):
        ax = fig.add_subplot(rows, cols, i + 1)
        for g in (g for g in agg.groups if g.panel == panel):
            colour = colours[g.name]
            ax.plot(g.x, g.mean, color=colour, label=f"{g.name} (n={len(g.runs)})")
            if len(g.runs) > 1:
                lo, hi = g.mean - g.half_width, g.mean + g.half_width
                ax.fill_between(g.x, lo, hi, color=colour, alpha=0.2, linewidth=0)
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_title(panel or f"{title} (mean, {conf}% CI over seeds)")
        ax.grid(alpha=0.3)
        ax.legend()
    if len(panels) > 1 or panels[0]:
        fig.suptitle(f"{title} (mean, {conf}% CI over seeds)", wrap=True)
    return fig


def _report(agg: Aggregate, root: Path, name: str, spec: dict[str, Any], table: str) -> str:
    conf = spec["conf"]
    window = f"{spec['window']} rows" if spec["window"] else "a tenth of each run's rows"
    weighted = f", weighted by `{spec['weights']}`" if spec["weights"] else ""
    single = [f"{g.name} {g.panel}".strip() for g in agg.groups if len(g.runs) == 1]
    disjoint = [f"{g.name} {g.panel}".strip() for g in agg.groups if len(g.x) == 0]
    panels = f", one panel per {spec['panel_by']}" if spec["panel_by"] else ""
    lines = [
        f"# {spec['title']}",
        "",
        f"Runs below `{root}`, grouped by the first of {spec['group_by']} that each sets"
        f"{panels}. "
        f"Curve: each run's `{spec['y']}` against `{spec['x']}`, a trailing mean over {window}"
        f"{weighted}, interpolated onto the x values inside the range every run of the group "
        f"covers, then averaged over seeds; band and table: mean +- t(n-1) s / sqrt(n), the "
        f"{conf}% Student-t interval over seeds. Final value: each run's last smoothed point.",
        "",
        f"![{spec['title']}]({name}.png) ([PDF]({name}.pdf))",
        "",
        table,
    ]
    if single:
        lines += [f"One seed only (no band, no interval): {', '.join(single)}.", ""]
    if disjoint:
        lines += [f"No curve (the runs' x ranges do not overlap): {', '.join(disjoint)}.", ""]
    lines += [
        f"Tables: [{name}.csv]({name}.csv), [{name}.md]({name}.md); the mean curves and bands: "
        f"[{name}_band.csv]({name}_band.csv); every run: [{name}_runs.csv]({name}_runs.csv).",
        "",
        "## Runs",
        "",
    ]
    for g in agg.groups:
        for r in g.runs:
            overrides = " ".join(r.overrides) or "(defaults)"
            where = f"{g.name} {g.panel}".strip()
            lines.append(f"- {where} seed {r.seed}: `{r.path.relative_to(root)}`: `{overrides}`")
    lines += ["", "## Missing or failed runs (not in the figure or the table)", ""]
    problems = [f"- `{r.path.relative_to(root)}`: {r.problem}" for r in agg.excluded]
    problems += [f"- {m}" for m in agg.missing]
    lines += problems or ["None."]
    return "\n".join(lines) + "\n"


def write_curves_report(
    runs: str | Path,
    *,
    out: str | Path | None = None,
    name: str = "curves",
    group_by: Sequence[str] = GROUP_BY,
    x: str = "frames",
    y: str = "train/episode_reward",
    weights: str | None = "train/episodes",
    window: int | None = None,
    metrics_files: Sequence[str] = METRICS_FILES,
    panel_by: Sequence[str] = (),
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    panels: Sequence[str] | None = None,
    confidence: float = 0.95,
    title: str | None = None,
    x_label: str | None = None,
    y_label: str | None = None,
    digits: int = 3,
) -> Path:
    """Writes the figure (``<name>.png``, ``<name>.pdf``), the final-value table (``<name>.csv``,
    ``<name>.md``), the band (``<name>_band.csv``) and runs (``<name>_runs.csv``) CSVs, and
    ``report.md`` linking them.

    Args:
        runs: the directory holding the runs.
        out: where to write; None: ``runs``.
        name: the figure's and tables' file stem.
        group_by, x, y, weights, window, metrics_files, panel_by, methods, seeds, panels,
            confidence: as :func:`aggregate_runs`.
        title: the figure's and report's title; None: ``<y> vs <x>``.
        x_label: the x axis label; None: ``x``.
        y_label: the y axis label; None: ``y``.
        digits: decimals in the Markdown table.

    Returns:
        The path of ``report.md``.
    """
    root = Path(runs)
    out = root if out is None else Path(out)
    agg = aggregate_runs(
        root,
        group_by=group_by,
        x=x,
        y=y,
        weights=weights,
        window=window,
        metrics_files=metrics_files,
        panel_by=panel_by,
        methods=methods,
        seeds=seeds,
        panels=panels,
        confidence=confidence,
    )
    conf = round(100 * confidence)
    title = title or f"{y} vs {x}"
    fig = _plot(agg, title, x_label or x, y_label or y, conf)
    for suffix in (".png", ".pdf"):
        save_figure(fig, out / f"{name}{suffix}")
    rows, seed_names = _final_rows(agg, confidence), _seeds(agg)
    table = _table_md(rows, seed_names, conf, digits)
    atomic_write_bytes(out / f"{name}.csv", _table_csv(rows, seed_names))
    atomic_write_bytes(out / f"{name}.md", table.encode())
    atomic_write_bytes(out / f"{name}_band.csv", _band_csv(agg))
    atomic_write_bytes(out / f"{name}_runs.csv", _runs_csv(agg, root))
    spec = {"title": title, "group_by": list(group_by), "x": x, "y": y, "weights": weights}
    spec.update(window=window, conf=conf, panel_by=list(panel_by))
    report = out / "report.md"
    atomic_write_bytes(report, _report(agg, root, name, spec, table).encode())
    return report
