"""navlab-figure figure=claims: paired differences and verdicts, against a hand computation."""

import csv
import json
import math

import pytest
import yaml
from conftest import run_cli

from navlab.figures.claims import (
    CONTRADICTED,
    INCONCLUSIVE,
    REPRODUCED,
    paired_difference,
    ratio_interval,
    write_claims_report,
)

T_975_4 = 2.776445105  # Student t, 97.5% quantile, 4 degrees of freedom (a printed table)


def _job(root, name, *, method, seed, task=None, manifest=None, metrics=None):
    """One run directory as Hydra and navlab leave it: config, overrides, manifest, metrics."""
    job = root / name
    (job / ".hydra").mkdir(parents=True)
    config = {"task_name": "rl", "seed": seed, "tags": {"method": method, "task": task}}
    (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"seed={seed}"]))
    (job / "manifest.json").write_text(json.dumps(manifest or {"task": "rl"}))
    if metrics is not None:
        with open(job / "metrics.csv", "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["frames", "train/episode_reward", "train/episodes"])
            writer.writerows(metrics)
    return job


# Probe R^2 per seed on one held-out game, by method: vep - tcn = 0.1, 0.2, 0.3, 0.4, 0.5.
VEP = [0.5, 0.6, 0.7, 0.8, 0.9]
TCN = [0.4, 0.4, 0.4, 0.4, 0.4]
RANDOM = [0.9, 1.0, 1.1, 1.2, 1.4]


def _probe_runs(root):
    for method, values in (("vep", VEP), ("tcn", TCN), ("random", RANDOM)):
        for seed, r2 in enumerate(values):
            probe = {"Phoenix": {"r2": r2}, "Pong": {"r2": 0.1 * (seed % 2) - 0.05}}
            _job(
                root / "pretrain",
                f"{method}-s{seed}",
                method=method,
                seed=seed,
                manifest={"task": "pretrain", "outputs": {"probe": probe}},
            )


def test_paired_difference_equals_a_hand_computation():
    mean, low, high, n = paired_difference(dict(enumerate(VEP)), dict(enumerate(TCN)))
    # d = 0.1 .. 0.5: mean 0.3, s = sqrt(0.025) = 0.158114, half = t * s / sqrt(5)
    half = T_975_4 * math.sqrt(0.025) / math.sqrt(5)
    assert n == 5 and mean == pytest.approx(0.3)
    assert (low, high) == pytest.approx((0.3 - half, 0.3 + half), abs=1e-9)
    # Only the seeds both sides have are paired.
    mean, low, high, n = paired_difference({0: 1.0, 1: 3.0, 7: 9.0}, {0: 0.0, 1: 0.0})
    assert n == 2 and mean == pytest.approx(2.0)
    assert low == pytest.approx(2.0 - 12.706204736 * math.sqrt(2.0) / math.sqrt(2))


def test_ratio_interval_brackets_the_ratio_of_means_and_is_reproducible():
    ratio, low, high = ratio_interval([4.0, 5.0, 6.0], [2.0, 2.5, 3.0])
    assert ratio == pytest.approx(2.0) and low < 2.0 < high
    assert ratio_interval([4.0, 5.0, 6.0], [2.0, 2.5, 3.0]) == (ratio, low, high)
    # every draw of the equal-shaped samples is exactly 2: the interval is the point
    assert ratio_interval([2.0, 2.0], [1.0, 1.0])[1:] == pytest.approx((2.0, 2.0))


def test_claims_table_gives_each_row_and_claim_its_verdict(tmp_path):
    _probe_runs(tmp_path)
    for method, per_seed in (("vep", [30, 32, 34, 36, 38]), ("tcn", [10, 11, 12, 13, 14])):
        for seed, reward in enumerate(per_seed):
            # two rows: 2 episodes of `reward` - 10, then 1 episode of `reward` + 20
            rows = [[100, reward - 10, 2], [200, reward + 20, 1]]
            _job(
                tmp_path / "rl",
                f"{method}-Phoenix-s{seed}",
                method=method,
                seed=seed,
                task="Phoenix",
                metrics=rows,
            )
    probe = {"source": "pretrain", "metric": "outputs.probe.{panel}.r2", "file": "manifest.json"}
    rl = {"source": "rl", "method": "vep", "baselines": ["tcn"], "panel_by": ["tags.task"]}
    rl["panels"] = ["Phoenix"]
    claims = [
        {"claim": "VEP's probe beats TCN and random", **probe, "method": "vep",
         "baselines": ["tcn", "random"], "panels": ["Phoenix"]},
        {"claim": "VEP beats TCN on Pong's probe", **probe, "method": "vep",
         "baselines": ["tcn"], "panels": ["Pong"]},
        {"claim": "VEP beats TCN in RL", **rl, "metric": "auc"},
        {"claim": "up to 2x the best baseline", **rl, "metric": "final", "kind": "ratio",
         "ratio": 2.0},
        *({"claim": f"apart by {f}x", **rl, "metric": "auc", "kind": "apart", "factor": f}
          for f in (3, 6)),
    ]  # fmt: skip
    report = write_claims_report(tmp_path, out=tmp_path / "claims", claims=claims)
    with open(tmp_path / "claims" / "claims.csv") as f:
        rows = list(csv.DictReader(f))
    assert [(r["claim"][:12], r["baseline"], r["verdict"], r["claim_verdict"]) for r in rows] == [
        ("VEP's probe ", "tcn", REPRODUCED, CONTRADICTED),
        ("VEP's probe ", "random", CONTRADICTED, CONTRADICTED),
        ("VEP beats TC", "tcn", INCONCLUSIVE, INCONCLUSIVE),
        ("VEP beats TC", "tcn", REPRODUCED, REPRODUCED),
        ("up to 2x the", "tcn", CONTRADICTED, CONTRADICTED),
        ("apart by 3x", "tcn", REPRODUCED, REPRODUCED),
        ("apart by 6x", "tcn", CONTRADICTED, CONTRADICTED),
    ]
    probe_tcn = rows[0]
    half = T_975_4 * math.sqrt(0.025) / math.sqrt(5)
    assert float(probe_tcn["estimate"]) == pytest.approx(0.3)
    assert float(probe_tcn["low"]) == pytest.approx(0.3 - half)
    assert int(probe_tcn["n"]) == 5
    # random - vep = 0.4, 0.4, 0.4, 0.4, 0.5 per seed: vep is below with certainty
    assert float(rows[1]["high"]) < 0
    # auc: the episode-weighted mean over the run, (2 (r - 10) + (r + 20)) / 3 = r;
    # vep - tcn = 20, 21, 22, 23, 24 per seed: mean 22, s = sqrt(2.5)
    auc = rows[3]
    assert float(auc["method_mean"]) == pytest.approx(34.0)
    assert float(auc["baseline_mean"]) == pytest.approx(12.0)
    assert float(auc["low"]) == pytest.approx(22 - T_975_4 * math.sqrt(2.5) / math.sqrt(5))
    # final: the smoothed curve's last point (a trailing mean over a tenth of 2 rows: 1 row)
    ratio = rows[4]
    assert float(ratio["estimate"]) == pytest.approx((34 + 20) / (12 + 20))
    assert 1.0 < float(ratio["low"]) < float(ratio["high"]) < 2.0
    # apart: gap 22 against the half-widths t s / sqrt(5), s = sqrt(10) (vep), sqrt(2.5) (tcn):
    # 3 x 3.93 = 11.8 < 22 < 6 x 3.93 = 23.6
    assert float(rows[5]["estimate"]) == pytest.approx(22.0)
    assert float(rows[5]["low"]) == pytest.approx(T_975_4 * math.sqrt(10) / math.sqrt(5))
    assert float(rows[5]["high"]) == pytest.approx(T_975_4 * math.sqrt(2.5) / math.sqrt(5))
    text = report.read_text()
    assert "| VEP's probe beats TCN and random | outputs.probe.{panel}.r2 |" in text
    assert "**contradicted** (reproduced)" in text and "Student-t" in text


def test_bad_claims_are_one_line_errors(tmp_path):
    _probe_runs(tmp_path)
    out = run_cli(
        "navlab-figure",
        "figure=claims",
        f"runs={tmp_path}",
        f"hydra.run.dir={tmp_path / 'f'}",
        "figure.claims=[{claim:x,source:pretrain,metric:outputs.probe.Phoenix.r2,method:vep,"
        "baselines:[tcn]}]",
    )
    assert out.returncode == 2
    assert out.stderr.strip().endswith(
        "figure.claims.0.file: required for the JSON value 'outputs.probe.Phoenix.r2'"
    )
    out = run_cli(
        "navlab-figure", "figure=claims", f"runs={tmp_path}", f"hydra.run.dir={tmp_path / 'g'}"
    )
    assert out.returncode == 2 and "figure.claims: expected at least one claim" in out.stderr


def test_a_claim_can_compare_runs_of_two_sources(tmp_path):
    _probe_runs(tmp_path)  # pretrain/: vep, tcn, random
    for seed, r2 in enumerate(VEP):  # the same method on other play data: 0.05 better a seed
        probe = {"Phoenix": {"r2": r2 + 0.05}}
        manifest = {"task": "pretrain", "outputs": {"probe": probe}}
        _job(tmp_path / "agent", f"s{seed}", method="vep_agent", seed=seed, manifest=manifest)
    claim = {
        "claim": "play data of a trained agent helps",
        "source": ["pretrain", "agent"],
        "metric": "outputs.probe.{panel}.r2",
        "file": "manifest.json",
        "method": "vep_agent",
        "baselines": ["vep"],
        "panels": ["Phoenix"],
    }
    # A claim whose runs are not there (yet) has no verdict; the others still get theirs.
    later = {**claim, "claim": "RL later", "source": "rl", "metric": "auc"}
    text = write_claims_report(tmp_path, out=tmp_path / "c", claims=[claim, later]).read_text()
    assert "| RL later | auc | no runs: runs: no directory" in text
    assert "| **inconclusive** |" in text
    with open(tmp_path / "c" / "claims.csv") as f:
        (row,) = list(csv.DictReader(f))
    assert float(row["estimate"]) == pytest.approx(0.05) and int(row["n"]) == 5
    assert row["verdict"] == REPRODUCED  # the same +0.05 every seed: a zero-width interval
