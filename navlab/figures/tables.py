"""Tables of one number per run over a sweep: per group (method) and panel, the mean over seeds.

The thesis's Figs. 2.5, 2.6 and 2.8 (planning) are tables, not curves: each run writes one JSON
(navlab-eval: ``classes_<split>.json``, ``sequences_<split>.json``; navlab-plan:
``metrics.json``), and each table cell averages one of its numbers over seeds. Runs are found,
grouped (``group_by``), put in panels (``panel_by``) and checked against the expected methods,
seeds and panels as :mod:`navlab.figures.aggregate` does for curves.

The rules (also written into report.md):

- A value is a dotted path into the run's JSON: ``success_rate``, ``anchor_accuracy.mean``,
  ``reconstruction.per_class.straight.iou``; an integer indexes a list (``rows.0.mean.acc``) and
  ``key:value`` over a list is the mean of the rest of the path over the elements whose ``key``
  is ``value`` (``rows.mode:tsc.mean.acc``: TSC's ACC averaged over the test sequences);
  ``{panel}`` stands for the run's panel (``outputs.probe.{panel}.r2`` with ``panel_by:
  [tags.task]``: each run's value probe on its own game).
- A cell is mean +- t_{(1+c)/2, n-1} * s / sqrt(n) over the n seeds of the group in that panel
  that have the value (:func:`~navlab.figures.aggregate.confidence_interval`); one seed: no
  interval.
- Runs that cannot count are listed in report.md with the reason, never dropped unsaid: no
  ``manifest.json``, no group, no panel, no JSON file or one that does not parse, a second run of
  the same group and seed; a run without one value (a key the JSON lacks) is listed for that
  value; and every expected (panel, method, seed) without a run at all.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navlab.figures.aggregate import (
    GROUP_BY,
    HYDRA_CONFIG,
    Run,
    _flag_short_and_repeated,
    _fmt,
    _number,
    _order,
    _seed_key,
    confidence_interval,
    find_run_dirs,
    missing_runs,
    run_identity,
)
from navlab.figures.canvas import new_figure, save_figure
from navlab.storage.atomic import atomic_write_bytes


def json_value(data: Any, path: str) -> float:
    """The number at a dotted ``path`` into parsed JSON (see the module docstring).

    Args:
        data: the parsed JSON.
        path: e.g. ``anchor_accuracy.mean``, ``rows.0.mean.acc``, ``rows.mode:tsc.mean.acc``.

    Returns:
        The number.

    Raises:
        ValueError: a key, index or selected element is missing, or the value is not a number.
    """
    parts = path.split(".")
    node = data
    for i, part in enumerate(parts):
        where = ".".join(parts[: i + 1])
        if isinstance(node, list) and ":" in part:
            key, want = part.split(":", 1)
            chosen = [e for e in node if isinstance(e, dict) and str(e.get(key)) == want]
            if not chosen:
                raise ValueError(f"{where}: no element with {key} = {want}")
            rest = ".".join(parts[i + 1 :])
            return float(np.mean([json_value(e, rest) for e in chosen]))
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            raise ValueError(f"{where}: no such key")
    if isinstance(node, bool) or not isinstance(node, int | float):
        raise ValueError(f"{path}: expected a number, got {type(node).__name__}")
    return float(node)


@dataclass
class Cell:
    """One table cell: a group's value in one panel over its seeds.

    Args:
        group: the group (method).
        panel: the panel ("" for one panel).
        seeds: the seeds that have the value.
        values: (n,) their values, in the order of ``seeds``.
        mean: the mean over seeds (NaN: none).
        half_width: the confidence half-width (NaN: fewer than two seeds).
    """

    group: str
    panel: str
    seeds: list[Any]
    values: list[float]
    mean: float
    half_width: float


@dataclass
class Tables:
    """What :func:`aggregate_tables` found.

    Args:
        runs: every run found, counted or not.
        groups: the groups of the counted runs, in table order.
        panels: the panels of the counted runs, in column order.
        cells: value path -> its cells, by group then panel.
        lacking: one line per (counted run, value) without the value.
        missing: one line per expected (panel, method, seed) without a run.
    """

    runs: list[Run]
    groups: list[str]
    panels: list[str]
    cells: dict[str, list[Cell]]
    lacking: list[str]
    missing: list[str]

    @property
    def counted(self) -> list[Run]:
        return [r for r in self.runs if r.problem is None]


def _read_json(run: Run, file: str) -> Any:
    """The run's JSON matching the pattern ``file``, or None with ``run.problem`` set."""
    found = sorted(run.path.glob(file))
    if len(found) != 1:
        run.problem = f"{'no' if not found else 'several'} files matching {file}"
        return None
    try:
        return json.loads(found[0].read_text())
    except json.JSONDecodeError as err:
        run.problem = f"{found[0].name}: not JSON ({err})"
        return None


def aggregate_tables(
    root: str | Path,
    *,
    file: str = "metrics.json",
    values: Sequence[str] = ("success_rate",),
    group_by: Sequence[str] = GROUP_BY,
    panel_by: Sequence[str] = (),
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    panels: Sequence[str] | None = None,
    confidence: float = 0.95,
) -> Tables:
    """Finds every run below ``root`` and averages each value of its JSON over seeds.

    Args:
        root: a multirun directory, or any directory holding run directories.
        file: the run's JSON, relative to its directory; a glob pattern (``classes_*.json``)
            must match one file.
        values: dotted paths into the JSON (see :func:`json_value`), one table each.
        group_by, panel_by: as :func:`~navlab.figures.aggregate.read_run`.
        methods, seeds, panels: as :func:`~navlab.figures.aggregate.aggregate_runs`.
        confidence: the interval's coverage.

    Returns:
        The runs, the cells of every value, and what is lacking or missing.

    Raises:
        ValueError: no value given, or no run below ``root`` can count.
    """
    if not values:
        raise ValueError("values: expected at least one dotted path into the JSON, got none")
    dirs = find_run_dirs(root)
    if not dirs:
        raise ValueError(f"runs: no run directory (with {HYDRA_CONFIG}) below {root}")
    runs = [run_identity(d, group_by=group_by, panel_by=panel_by) for d in dirs]
    data = {r.path: _read_json(r, file) for r in runs if r.problem is None}
    _flag_short_and_repeated(runs)  # no rows here: it flags the repeats only
    counted = [r for r in runs if r.problem is None]
    if not counted:
        raise ValueError(f"runs: no run below {root} can count: {runs[0].path}: {runs[0].problem}")
    groups = _order({r.group for r in counted}, methods)
    panel_names = _order({r.panel for r in counted}, panels)
    found: dict[str, dict[Path, float]] = {v: {} for v in values}
    lacking = []
    for r in counted:
        for v in values:
            try:
                found[v][r.path] = json_value(data[r.path], v.replace("{panel}", r.panel))
            except ValueError as err:
                lacking.append(f"`{r.path.relative_to(root)}`: {file}: {err}")
    cells = {
        v: [_cell(counted, found[v], g, p, confidence) for g in groups for p in panel_names]
        for v in values
    }
    missing = missing_runs(runs, root, methods, seeds, panels)
    return Tables(runs, groups, panel_names, cells, lacking, missing)


def _cell(
    runs: list[Run], found: dict[Path, float], group: str, panel: str, confidence: float
) -> Cell:
    here = sorted(
        (r for r in runs if r.group == group and r.panel == panel and r.path in found),
        key=lambda r: _seed_key(str(r.seed)),
    )
    numbers = [found[r.path] for r in here]
    mean, half = confidence_interval(numbers, confidence)
    return Cell(group, panel, [r.seed for r in here], numbers, mean, half)


def _slug(value: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", value)


def _cell_text(cell: Cell, digits: int) -> str:
    if not cell.values:
        return "-"
    interval = "" if math.isnan(cell.half_width) else f" ± {_fmt(cell.half_width, digits)}"
    return f"{_fmt(cell.mean, digits)}{interval} (n={len(cell.values)})"


def table_markdown(tables: Tables, value: str, digits: int = 3) -> str:
    """One value's table: a row per group, a column per panel, cells mean ± half-width (n)."""
    by = {(c.group, c.panel): c for c in tables.cells[value]}
    header = ["group", *(p or value for p in tables.panels)]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for g in tables.groups:
        cells = [_cell_text(by[g, p], digits) for p in tables.panels]
        lines.append("| " + " | ".join([g, *cells]) + " |")
    return "\n".join(lines) + "\n"


def table_csv(tables: Tables, value: str) -> bytes:
    """One value's table: a row per group; per panel its mean, CI half-width and seeds."""
    by = {(c.group, c.panel): c for c in tables.cells[value]}
    out = io.StringIO()
    writer = csv.writer(out)
    names = ("mean", "ci_half_width", "n_seeds")
    writer.writerow(["group", *(f"{p}/{n}" if p else n for p in tables.panels for n in names)])
    for g in tables.groups:
        row = [g]
        for p in tables.panels:
            c = by[g, p]
            row += [_number(c.mean), _number(c.half_width), len(c.values)]
        writer.writerow(row)
    return out.getvalue().encode()


def _bars(tables: Tables, value: str, title: str, conf: int):
    """Grouped bars: one cluster per panel, a bar per group with its CI as the error bar."""
    by = {(c.group, c.panel): c for c in tables.cells[value]}
    fig = new_figure(max(6.0, 1.2 + 0.5 * len(tables.groups) * len(tables.panels)), 4.0)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / len(tables.groups)
    for i, g in enumerate(tables.groups):
        cells = [by[g, p] for p in tables.panels]
        xs = np.arange(len(tables.panels)) + (i - (len(tables.groups) - 1) / 2) * width
        errors = [0.0 if math.isnan(c.half_width) else c.half_width for c in cells]
        ax.bar(xs, [c.mean for c in cells], width, yerr=errors, capsize=3, label=g, color=f"C{i}")
    ax.set_xticks(np.arange(len(tables.panels)), [p or value for p in tables.panels])
    ax.set_ylabel(value)
    ax.set_title(f"{value} (mean, {conf}% CI over seeds)", fontsize=10)
    fig.suptitle(title, fontsize=10, wrap=True)
    ax.grid(alpha=0.3, axis="y")
    ax.legend()
    return fig


def _report(tables: Tables, root: Path, name: str, spec: dict[str, Any], texts: dict) -> str:
    panels = f", one column per {spec['panel_by']}" if spec["panel_by"] else ""
    lines = [
        f"# {spec['title']}",
        "",
        f"Runs below `{root}`, grouped by the first of {spec['group_by']} that each sets"
        f"{panels}. Each cell: the value read from each run's `{spec['file']}` (a dotted path "
        f"into the JSON), mean +- t(n-1) s / sqrt(n), the {spec['conf']}% Student-t interval "
        "over the n seeds that have it; one seed: no interval.",
        "",
    ]
    for value, table in texts.items():
        stem = f"{name}_{_slug(value)}"
        lines += [f"## {value}", "", table]
        if spec["plot"]:
            lines += [f"![{value}]({stem}.png) ([PDF]({stem}.pdf))", ""]
        lines += [f"Tables: [{stem}.csv]({stem}.csv), [{stem}.md]({stem}.md).", ""]
    lines += ["## Runs", ""]
    for r in tables.counted:
        overrides = " ".join(r.overrides) or "(defaults)"
        where = f"{r.group} {r.panel}".strip()
        lines.append(f"- {where} seed {r.seed}: `{r.path.relative_to(root)}`: `{overrides}`")
    lines += ["", "## Missing or failed runs (not in the tables)", ""]
    problems = [f"- `{r.path.relative_to(root)}`: {r.problem}" for r in tables.runs if r.problem]
    problems += [f"- {m}" for m in tables.lacking + tables.missing]
    lines += problems or ["None."]
    return "\n".join(lines) + "\n"


def write_tables_report(
    runs: str | Path,
    *,
    out: str | Path | None = None,
    name: str = "tables",
    file: str = "metrics.json",
    values: Sequence[str] = ("success_rate",),
    group_by: Sequence[str] = GROUP_BY,
    panel_by: Sequence[str] = (),
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    panels: Sequence[str] | None = None,
    confidence: float = 0.95,
    plot: bool = True,
    title: str | None = None,
    digits: int = 3,
) -> Path:
    """Writes per value ``<name>_<value>.csv`` and ``.md`` (and with ``plot`` a bar chart,
    ``.png`` and ``.pdf``), and ``report.md`` holding the tables and every missing run.

    Args:
        runs: the directory holding the runs.
        out: where to write; None: ``runs``.
        name: the files' stem.
        file, values, group_by, panel_by, methods, seeds, panels, confidence: as
            :func:`aggregate_tables`.
        plot: also draw each value's bar chart.
        title: the report's title; None: ``<file>: <values>``.
        digits: decimals in the Markdown tables.

    Returns:
        The path of ``report.md``.
    """
    root = Path(runs)
    out = root if out is None else Path(out)
    tables = aggregate_tables(
        root,
        file=file,
        values=values,
        group_by=group_by,
        panel_by=panel_by,
        methods=methods,
        seeds=seeds,
        panels=panels,
        confidence=confidence,
    )
    conf = round(100 * confidence)
    title = title or f"{file}: {', '.join(values)}"
    texts = {v: table_markdown(tables, v, digits) for v in values}
    out.mkdir(parents=True, exist_ok=True)
    for v, text in texts.items():
        stem = f"{name}_{_slug(v)}"
        atomic_write_bytes(out / f"{stem}.csv", table_csv(tables, v))
        atomic_write_bytes(out / f"{stem}.md", text.encode())
        if plot:
            fig = _bars(tables, v, title, conf)
            for suffix in (".png", ".pdf"):
                save_figure(fig, out / f"{stem}{suffix}")
    spec = {"title": title, "group_by": list(group_by), "panel_by": list(panel_by)}
    spec.update(file=file, conf=conf, plot=plot)
    report = out / "report.md"
    atomic_write_bytes(report, _report(tables, root, name, spec, texts).encode())
    return report
