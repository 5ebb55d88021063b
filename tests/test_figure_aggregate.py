"""Run tags on the dashboards, and navlab-figure figure=curves over a sweep's runs."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import run_cli
from hydra.utils import instantiate

from navlab.figures import aggregate_runs, confidence_interval, write_curves_report
from navlab.figures.aggregate import read_run
from navlab.tracking.wandb import run_name, run_tags, wandb_logger

T_975_1 = 12.706204736  # Student t, 97.5% quantile, one degree of freedom
HEADER = ["iteration", "frames", "wall_s", "train/episode_reward", "train/episodes"]


# -- Tags ---------------------------------------------------------------------------------------


def test_run_names_and_tags_carry_the_set_tags():
    tags = {"figure": "fig3_3", "method": "vep", "task": "Phoenix", "seed": 0}
    assert run_name(tags, "rl") == "fig3_3-vep-Phoenix-s0"
    assert run_tags(tags) == ["figure:fig3_3", "method:vep", "task:Phoenix", "seed:0"]
    untagged = {"figure": None, "method": None, "task": None, "seed": 3}
    assert run_name(untagged, "pretrain") == "pretrain-s3"
    assert run_tags(untagged) == ["seed:3"]


def test_logger_configs_take_the_tags_from_the_run_config(compose_cfg, monkeypatch):
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    tags = ["tags.figure=fig3_3", "tags.method=vep", "tags.task=Phoenix", "seed=2"]
    cfg = compose_cfg("pretrain", ["logger=wandb", *tags])
    init = instantiate(cfg.logger.wandb)._wandb_init
    assert init["group"] == "fig3_3" and init["name"] == "fig3_3-vep-Phoenix-s2"
    assert init["tags"] == ["figure:fig3_3", "method:vep", "task:Phoenix", "seed:2"]
    # Untagged: the sweep's group is the task_name.
    plain = instantiate(compose_cfg("pretrain", ["logger=wandb"]).logger.wandb)._wandb_init
    assert plain["group"] == "pretrain" and plain["name"] == "pretrain-s0"
    tb = instantiate(compose_cfg("pretrain", ["logger=tensorboard", *tags]).logger.tensorboard)
    assert Path(tb.log_dir) == Path(cfg.paths.output_dir) / "tensorboard/fig3_3-vep-Phoenix-s2"


def test_offline_wandb_runs_record_group_and_tags_and_do_not_share_a_run(tmp_path, monkeypatch):
    """A Hydra multirun's jobs share a process: the second job must get a run of its own."""
    import wandb

    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    tags = {"figure": "fig3_3", "method": "vep", "task": None, "seed": 0}
    first = wandb_logger(project="p", save_dir=tmp_path / "a", mode="offline", tags=tags)
    try:
        run = first.experiment
        assert (run.group, run.name) == ("fig3_3", "fig3_3-vep-s0")
        assert set(run.tags) == {"figure:fig3_3", "method:vep", "seed:0"}
        second = wandb_logger(project="p", save_dir=tmp_path / "b", mode="offline", tags=tags)
        assert second.experiment.id != run.id
    finally:
        wandb.finish()
    # What `wandb sync` uploads later: the run's record holds the group and the tags.
    (record,) = (tmp_path / "a").glob("wandb/offline-run-*/run-*.wandb")
    data = record.read_bytes()
    assert b"fig3_3" in data and b"method:vep" in data


# -- A synthetic sweep ----------------------------------------------------------------------------


def _write_csv(path: Path, header: list[str], rows: list[list[object]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)


def _job(root, num, *, method, seed, rows=None, manifest=True, encoder="frozen", task=None):
    """One sweep job's directory, as Hydra and navlab-rl leave it."""
    overrides = [f"seed={seed}"] + ([f"tags.method={method}"] if method else [])
    overrides += [f"tags.task={task}"] if task else []
    job = root / f"{num}_{','.join(overrides)}"
    (job / ".hydra").mkdir(parents=True)
    config = {
        "task_name": "rl",
        "seed": seed,
        "tags": {"figure": "fig3_3", "method": method, "task": task, "seed": "${seed}"},
        "paths": {"output_dir": "${hydra:runtime.output_dir}"},
    }
    (job / ".hydra" / "config.yaml").write_text(yaml.safe_dump(config))
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    choices = {"hydra": {"runtime": {"choices": {"env": "catch", "encoder": encoder}}}}
    (job / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump(choices))
    if rows is not None:
        _write_csv(job / "metrics.csv", HEADER, rows)
    if manifest:
        (job / "manifest.json").write_text(json.dumps({"task": "rl"}))
    return job


def _rows(rewards, episodes):
    return [
        [i, 100 * i, 0.1 * i, "" if n == 0 else r, n]
        for i, (r, n) in enumerate(zip(rewards, episodes, strict=True), start=1)
    ]


def _sweep(root: Path) -> dict:
    """2 methods x 2 seeds of 6 rows, one failed job; returns (method, seed) -> rows."""
    rng = np.random.default_rng(7)
    runs = {}
    num = 0
    for method in ("vep", "e2e"):
        for seed in (0, 1):
            episodes = rng.integers(0, 4, size=6)
            episodes[-1] = 2
            rewards = rng.normal(size=6).round(3)
            runs[method, seed] = _rows(rewards, episodes)
            _job(root, num, method=method, seed=seed, rows=runs[method, seed])
            num += 1
    _job(root, num, method="vep", seed=2, manifest=False)  # exit 2 before any metrics
    return runs


def _final_from_csv(path: Path, window: int) -> float:
    """The episode-weighted mean return of the last ``window`` rows, read here independently."""
    with open(path) as f:
        rows = list(csv.DictReader(f))[-window:]
    pairs = [(float(r["train/episode_reward"]), int(r["train/episodes"])) for r in rows]
    pairs = [(r, n) for r, n in pairs if n > 0]
    return sum(r * n for r, n in pairs) / sum(n for _, n in pairs)


def _read(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def test_confidence_interval_is_student_t_over_seeds():
    mean, half = confidence_interval([1.0, 3.0])
    # s = sqrt(2), n = 2: t * sqrt(2) / sqrt(2) = t.
    assert mean == 2.0 and half == pytest.approx(T_975_1)
    mean, half = confidence_interval([5.0])
    assert mean == 5.0 and math.isnan(half)
    with pytest.raises(ValueError, match="confidence"):
        confidence_interval([1.0, 2.0], confidence=95)


def test_curves_report_holds_the_runs_own_logged_numbers(tmp_path):
    root = tmp_path / "multirun" / "2026-01-01_00-00-00"
    _sweep(root)
    out = tmp_path / "figure"
    report = write_curves_report(
        root, out=out, window=3, methods=["vep", "e2e"], seeds=[0, 1, 2], title="Fig 3.3"
    )
    for name in ("curves.png", "curves.pdf"):
        assert (out / name).stat().st_size > 1000
    assert (out / "curves.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "curves.pdf").read_bytes()[:4] == b"%PDF"
    table = {r["group"]: r for r in _read(out / "curves.csv")}
    assert list(table) == ["vep", "e2e"]  # the expected order
    for method in ("vep", "e2e"):
        jobs = sorted(root.glob(f"*_seed=*,tags.method={method}"))
        finals = [
            _final_from_csv(j / "metrics.csv", 3) for j in jobs if (j / "manifest.json").exists()
        ]
        row = table[method]
        assert row["n_seeds"] == "2"
        for seed, value in zip((0, 1), finals, strict=True):
            assert float(row[f"seed_{seed}"]) == pytest.approx(value, abs=1e-12)
        assert float(row["mean"]) == pytest.approx(np.mean(finals))
        half = T_975_1 * np.std(finals, ddof=1) / np.sqrt(2)
        assert float(row["ci_half_width"]) == pytest.approx(half)
    text = report.read_text()
    assert "![Fig 3.3](curves.png)" in text and "(curves.pdf)" in text and "(curves.csv)" in text
    assert (out / "curves.md").read_text() in text
    failed = "`4_seed=2,tags.method=vep`: no manifest.json: the run failed or did not finish"
    assert failed in text
    assert "- e2e seed 2: no run below" in text
    assert "vep seed 2: no run" not in text  # it ran and failed: listed once, as failed


def test_mean_curve_averages_the_smoothed_runs_on_their_common_grid(tmp_path):
    _sweep(tmp_path)
    agg = aggregate_runs(tmp_path, window=1)
    vep = agg.groups[[g.name for g in agg.groups].index("vep")]
    # window=1: each run's curve is its logged reward at the rows where episodes ended.
    logged = []
    for run in vep.runs:
        m = _read(run.path / "metrics.csv")
        logged.append(
            {
                int(r["frames"]): float(r["train/episode_reward"])
                for r in m
                if r["train/episode_reward"]
            }
        )
    lo = max(min(d) for d in logged)
    hi = min(max(d) for d in logged)
    both = sorted(set(logged[0]) & set(logged[1]))
    for x in (x for x in both if lo <= x <= hi):
        i = list(vep.x).index(x)
        assert vep.mean[i] == pytest.approx((logged[0][x] + logged[1][x]) / 2)
        diff = abs(logged[0][x] - logged[1][x])
        # Two seeds: half-width = t * |a - b| / sqrt(2) / sqrt(2) = t * |a - b| / 2.
        assert vep.half_width[i] == pytest.approx(T_975_1 * diff / 2)
    assert vep.x[0] == lo and vep.x[-1] == hi


def test_short_repeated_and_ungrouped_runs_are_listed_not_counted(tmp_path):
    rows = _rows([1.0, 2.0, 3.0], [1, 1, 1])
    _job(tmp_path, 0, method="vep", seed=0, rows=rows)
    _job(tmp_path, 1, method="vep", seed=1, rows=rows[:2])  # killed early, yet a manifest
    _job(tmp_path / "again", 0, method="vep", seed=0, rows=rows)
    _job(tmp_path, 2, method=None, seed=0, rows=rows)
    agg = aggregate_runs(tmp_path, group_by=["tags.method"], window=1)
    problems = {str(r.path.relative_to(tmp_path)): r.problem for r in agg.excluded}
    assert problems == {
        "1_seed=1,tags.method=vep": "unfinished: 2 rows, the longest run of vep has 3",
        "again/0_seed=0,tags.method=vep": "a second run of vep seed 0 (counted: "
        "0_seed=0,tags.method=vep)",
        "2_seed=0": "no group: it sets none of ['tags.method']",
    }
    (vep,) = agg.groups
    assert [r.seed for r in vep.runs] == [0] and math.isnan(vep.half_width[-1])


def test_a_repeated_x_keeps_its_last_row(tmp_path):
    """Lightning's CSV logs a train row and a val row at the same step."""
    rows = [[1, 100, 0, 1.0, 1], [2, 200, 0, 2.0, 1], [3, 200, 0, 5.0, 1], [4, 300, 0, 3.0, 1]]
    run = read_run(
        _job(tmp_path, 0, method="vep", seed=0, rows=rows),
        group_by=["tags.method"],
        x="frames",
        y="train/episode_reward",
        weights="train/episodes",
        window=1,
    )
    np.testing.assert_array_equal(run.x, [100, 200, 300])
    np.testing.assert_array_equal(run.y, [1.0, 5.0, 3.0])


def test_panels_hold_one_game_each(tmp_path):
    finals = {}
    for num, (game, seed) in enumerate([("Pong", 0), ("Pong", 1), ("Phoenix", 0), ("Phoenix", 1)]):
        rows = _rows([num, 10.0 * num + seed], [1, 1])
        job = _job(tmp_path / "runs", num, method="vep", seed=seed, rows=rows, task=game)
        finals[game, seed] = _final_from_csv(job / "metrics.csv", 1)
    out = tmp_path / "out"
    report = write_curves_report(
        tmp_path / "runs",
        out=out,
        window=1,
        panel_by=["tags.task"],
        panels=["Pong", "Phoenix", "Carnival"],
        methods=["vep"],
        seeds=[0, 1],
    )
    table = {(r["panel"], r["group"]): r for r in _read(out / "curves.csv")}
    assert list(table) == [("Pong", "vep"), ("Phoenix", "vep")]
    for (game, seed), value in finals.items():
        assert float(table[game, "vep"][f"seed_{seed}"]) == value
    text = report.read_text()
    assert "- Carnival vep seed 0: no run below" in text and "| Pong | vep | 2 |" in text


def test_group_by_falls_back_to_a_config_group_choice(tmp_path):
    rows = _rows([1.0, 2.0], [1, 1])
    _job(tmp_path, 0, method=None, seed=0, rows=rows, encoder="e2e")
    _job(tmp_path, 1, method=None, seed=0, rows=rows, encoder="frozen")
    agg = aggregate_runs(tmp_path, group_by=["tags.method", "encoder"])
    assert [g.name for g in agg.groups] == ["e2e", "frozen"]


def test_no_usable_run_is_an_error_naming_the_reason(tmp_path):
    with pytest.raises(ValueError, match="runs: no run directory"):
        aggregate_runs(tmp_path)
    _job(tmp_path, 0, method="vep", seed=0, rows=_rows([1.0], [1]))
    with pytest.raises(ValueError, match=r"no run .* can count: .*missing columns \['loss'\]"):
        aggregate_runs(tmp_path, y="loss")


def test_navlab_figure_curves_writes_the_report(tmp_path):
    _sweep(tmp_path / "runs")
    args = ["figure=curves", f"runs={tmp_path / 'runs'}", f"out={tmp_path / 'out'}"]
    done = run_cli("navlab-figure", *args, f"hydra.run.dir={tmp_path / 'log'}", "figure.window=2")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out" / "report.md").is_file() and (
        tmp_path / "out" / "curves.pdf"
    ).is_file()
    bad = run_cli("navlab-figure", *args, f"hydra.run.dir={tmp_path / 'log2'}", "figure.y=loss")
    assert bad.returncode == 2 and "navlab-figure: error: runs: no run" in bad.stderr


# -- End to end: a real sweep ---------------------------------------------------------------------

TINY_PPO = [
    "env=catch",
    "env.num_envs=2",
    "encoder.arch.embedding_dim=8",
    "ppo.total_frames=128",
    "ppo.frames_per_batch=32",
    "ppo.minibatch_size=16",
    "ppo.epochs=2",
    "ppo.lr=0.01",  # large: the methods' policies part after the first batch
    "ppo.eval_every=0",
]


@pytest.mark.slow
def test_a_tiny_sweep_end_to_end(tmp_path, one_torch_thread):
    """navlab-rl -m over 2 methods (e2e, a frozen random encoder) x 2 seeds, then navlab-figure:
    the table holds the runs' own metrics.csv numbers."""
    import torch

    from navlab.encoders import NatureCNN, save_encoder

    torch.manual_seed(0)
    artifact = tmp_path / "random" / "encoder.pt"
    cnn = {"_target_": "navlab.encoders.NatureCNN", "in_channels": 1, "embedding_dim": 8}
    save_encoder(artifact, NatureCNN(in_channels=1, embedding_dim=8), cnn)
    sweep = tmp_path / "multirun"
    # One sweep directory for both methods; each job's directory is named by its tags.
    common = [f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=${tags.method}-s${seed}"]
    common += ["tags.figure=tiny", "tags.task=catch", *TINY_PPO]
    for method in (["encoder=e2e"], [f"encoder.artifact={artifact}"]):
        name = "e2e" if method == ["encoder=e2e"] else "random"
        done = run_cli("navlab-rl", "-m", *common, "seed=0,1", *method, f"tags.method={name}")
        assert done.returncode == 0, done.stderr[-3000:]
    missing = ["seed=2", "encoder.artifact=/no/such/encoder.pt", "tags.method=random"]
    failed = run_cli("navlab-rl", "-m", *common, *missing)
    assert failed.returncode == 1 and "no encoder artifact at /no/such" in failed.stderr
    out = tmp_path / "figure"
    args = [f"runs={sweep}", f"out={out}", f"hydra.run.dir={tmp_path / 'log'}"]
    fig = run_cli(
        "navlab-figure",
        "figure=curves",
        *args,
        "figure.window=2",
        "figure.methods=[e2e,random]",
        "figure.seeds=[0,1]",
    )
    assert fig.returncode == 0, fig.stderr[-3000:]
    table = {r["group"]: r for r in _read(out / "curves.csv")}
    assert sorted(table) == ["e2e", "random"]
    for name, row in table.items():
        assert row["n_seeds"] == "2"
        for seed in (0, 1):
            run = sweep / f"{name}-s{seed}"
            assert json.loads((run / "manifest.json").read_text())["config"]["tags"] == {
                "figure": "tiny",
                "method": name,
                "task": "catch",
                "seed": seed,
            }
            assert float(row[f"seed_{seed}"]) == pytest.approx(
                _final_from_csv(run / "metrics.csv", 2), abs=1e-12
            )
    problems = (out / "report.md").read_text().split("## Missing or failed runs")[1]
    assert "`random-s2`: no manifest.json: the run failed" in problems
    assert (out / "curves.png").is_file() and (out / "curves.pdf").is_file()
