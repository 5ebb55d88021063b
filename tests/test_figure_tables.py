"""navlab-figure figure=tables: one number per run (navlab-eval's, navlab-plan's JSON) averaged
over seeds into a table per value."""

import csv
import json
import math

import numpy as np
import pytest
import yaml
from conftest import run_cli

from navlab.figures import aggregate_tables, json_value, write_tables_report

T_975_1 = 12.706204736  # Student t, 97.5% quantile, one degree of freedom


def _job(root, name, *, method, seed, task, result=None, file="metrics.json"):
    """One navlab-plan / navlab-eval job's directory as Hydra and the command leave it."""
    job = root / name
    (job / ".hydra").mkdir(parents=True)
    config = {
        "task_name": "plan",
        "seed": seed,
        "tags": {"figure": "fig2_8", "method": method, "task": task},
        "paths": {"output_dir": "${hydra:runtime.output_dir}"},
    }
    (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    overrides = [f"+tags.method={method}", f"seed={seed}", f"+tags.task={task}"]
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    (job / "manifest.json").write_text(json.dumps({"task": "plan"}))
    if result is not None:
        (job / file).write_text(json.dumps(result))
    return job


def _sweep(root):
    """2 methods x 2 seeds x 2 towns of navlab-plan results, and one run without its JSON."""
    rng = np.random.default_rng(3)
    results = {}
    for method in ("bev_cr", "vae"):
        for seed in (0, 1):
            for town in ("100", "101"):
                result = {
                    "success_rate": round(float(rng.uniform()), 3),
                    "collision_rate": round(float(rng.uniform()), 3),
                    "episodes": [{"seed": seed, "success": 1}],
                }
                if method == "vae":
                    result["per_class"] = {"straight": float(rng.uniform())}
                results[method, seed, town] = result
                _job(root, f"{method}-t{town}-s{seed}", method=method, seed=seed, task=town,
                     result=result)
    _job(root, "tcn-t100-s0", method="tcn", seed=0, task="100")  # failed: no metrics.json
    return results


def test_json_value_follows_dotted_paths_indices_and_selectors():
    data = {
        "anchor_accuracy": {"mean": 0.5, "per_class": {"straight": 0.25}},
        "rows": [
            {"mode": "tsc", "mean": {"acc": 0.2}},
            {"mode": "asc", "mean": {"acc": 0.9}},
            {"mode": "tsc", "mean": {"acc": 0.6}},
        ],
    }
    assert json_value(data, "anchor_accuracy.per_class.straight") == 0.25
    assert json_value(data, "rows.1.mean.acc") == 0.9
    assert json_value(data, "rows.mode:tsc.mean.acc") == pytest.approx(0.4)
    with pytest.raises(ValueError, match="anchor_accuracy.per_class.left: no such key"):
        json_value(data, "anchor_accuracy.per_class.left")
    with pytest.raises(ValueError, match="rows.mode:ppo: no element with mode = ppo"):
        json_value(data, "rows.mode:ppo.mean.acc")
    with pytest.raises(ValueError, match="anchor_accuracy: expected a number, got dict"):
        json_value(data, "anchor_accuracy")


def test_cells_are_the_mean_and_interval_over_seeds_and_gaps_are_listed(tmp_path):
    results = _sweep(tmp_path)
    tables = aggregate_tables(
        tmp_path,
        values=["success_rate", "per_class.straight"],
        panel_by=["tags.task"],
        methods=["vae", "bev_cr", "tcn"],
        seeds=[0, 1],
    )
    assert tables.groups == ["vae", "bev_cr"] and tables.panels == ["100", "101"]
    for cell in tables.cells["success_rate"]:
        v = [results[cell.group, s, cell.panel]["success_rate"] for s in (0, 1)]
        assert cell.seeds == [0, 1] and cell.values == v
        assert cell.mean == pytest.approx(np.mean(v))
        # Two seeds: t(1) * s / sqrt(2) with s = |a - b| / sqrt(2), i.e. t(1) * |a - b| / 2.
        assert cell.half_width == pytest.approx(T_975_1 * abs(v[0] - v[1]) / 2)
    straight = {(c.group, c.panel): c for c in tables.cells["per_class.straight"]}
    assert straight["bev_cr", "100"].values == [] and math.isnan(straight["bev_cr", "100"].mean)
    assert len(straight["vae", "101"].values) == 2
    failed = [r for r in tables.runs if r.problem]
    assert [r.path.name for r in failed] == ["tcn-t100-s0"]
    assert "no files matching metrics.json" in failed[0].problem
    assert len(tables.lacking) == 4 and all("per_class: no such key" in m for m in tables.lacking)
    # tcn seed 0 in town 100 has a (failed) run; the other three have none.
    assert sorted(tables.missing) == sorted(
        f"{t} tcn seed {s}: no run below {tmp_path}"
        for t, s in [("100", 1), ("101", 0), ("101", 1)]
    )


def test_the_report_writes_csv_markdown_bars_and_lists_the_missing_run(tmp_path):
    results = _sweep(tmp_path / "runs")
    report = write_tables_report(
        tmp_path / "runs",
        out=tmp_path,
        values=["success_rate"],
        panel_by=["tags.task"],
        confidence=0.9,
    )
    with open(tmp_path / "tables_success_rate.csv") as f:
        rows = {r["group"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"bev_cr", "vae"}
    v = [results["vae", s, "101"]["success_rate"] for s in (0, 1)]
    assert float(rows["vae"]["101/mean"]) == pytest.approx(np.mean(v))
    t_95_1 = 6.313751515  # the 90% interval's quantile, one degree of freedom
    assert float(rows["vae"]["101/ci_half_width"]) == pytest.approx(t_95_1 * abs(v[0] - v[1]) / 2)
    assert rows["vae"]["101/n_seeds"] == "2"
    md = (tmp_path / "tables_success_rate.md").read_text()
    first = np.mean([results["vae", s, "100"]["success_rate"] for s in (0, 1)])
    assert f"| vae | {first:.3f} ±" in md
    for suffix in (".png", ".pdf"):
        assert (tmp_path / f"tables_success_rate{suffix}").stat().st_size > 0
    text = report.read_text()
    assert md in text and "90% Student-t" in text
    missing = text.split("## Missing or failed runs")[1]
    assert "`tcn-t100-s0`: no files matching metrics.json" in missing
    assert "vae 101 seed 1: `vae-t101-s1`" in text.split("## Runs")[1]


def test_no_countable_run_and_no_values_are_one_line_errors(tmp_path):
    _job(tmp_path, "a", method="tcn", seed=0, task="100")
    with pytest.raises(ValueError, match="no run below .* can count: .*no files matching"):
        aggregate_tables(tmp_path)
    with pytest.raises(ValueError, match="values: expected at least one"):
        aggregate_tables(tmp_path, values=[])


def test_navlab_figure_tables_from_the_command_line(tmp_path):
    results = _sweep(tmp_path / "runs")
    proc = run_cli(
        "navlab-figure",
        "figure=tables",
        f"runs={tmp_path / 'runs'}",
        f"out={tmp_path / 'out'}",
        "figure.file=metrics.json",
        "figure.values=[success_rate,collision_rate]",
        "figure.methods=[bev_cr,vae,tcn]",
        "figure.seeds=[0,1]",
        "figure.plot=false",
        "figure.panel_by=[tags.task]",
        f"hydra.run.dir={tmp_path / 'fig'}",
    )
    assert proc.returncode == 0, proc.stderr
    with open(tmp_path / "out" / "tables_collision_rate.csv") as f:
        rows = {r["group"]: r for r in csv.DictReader(f)}
    v = [results["bev_cr", s, "100"]["collision_rate"] for s in (0, 1)]
    assert float(rows["bev_cr"]["100/mean"]) == pytest.approx(np.mean(v))
    assert rows["bev_cr"]["100/n_seeds"] == "2"
    assert not (tmp_path / "out" / "tables_collision_rate.png").exists()
    report = (tmp_path / "out" / "report.md").read_text()
    assert "tcn seed 1: no run below" in report and "`tcn-t100-s0`" in report


def test_panel_in_a_value_path_is_each_runs_own_panel(tmp_path):
    # Each run holds results for several towns; {panel} picks the run's own town's.
    for seed in (0, 1):
        for town in ("100", "101"):
            result = {"by_town": {t: 10 * seed + int(t) for t in ("100", "101")}}
            _job(tmp_path, f"m-t{town}-s{seed}", method="m", seed=seed, task=town, result=result)
    tables = aggregate_tables(tmp_path, values=["by_town.{panel}"], panel_by=["tags.task"])
    cells = {c.panel: c.values for c in tables.cells["by_town.{panel}"]}
    assert cells == {"100": [100, 110], "101": [101, 111]} and not tables.lacking
