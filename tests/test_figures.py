"""Metrics reading, reward summaries, the quickstart report and navlab-figure."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from navlab.figures import episode_weighted_mean, read_metrics, smooth_rewards
from navlab.figures.quickstart import collect, write_report

HEADER = ["iteration", "frames", "wall_s", "train/episode_reward", "train/episodes"]


def _write_csv(path: Path, header: list[str], rows: list[list[object]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(rows)
    return path


def test_read_metrics_turns_empty_cells_into_nan(tmp_path):
    path = _write_csv(tmp_path / "m.csv", HEADER, [[1, 64, 0.5, "", 0], [2, 128, 1.0, 3.5, 2]])
    m = read_metrics(path, required=("frames",))
    np.testing.assert_array_equal(m["frames"], [64, 128])
    assert np.isnan(m["train/episode_reward"][0]) and m["train/episode_reward"][1] == 3.5


def test_read_metrics_errors_name_the_file_and_the_cell(tmp_path):
    with pytest.raises(FileNotFoundError, match="no metrics file"):
        read_metrics(tmp_path / "absent.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ValueError, match="empty.csv: empty file"):
        read_metrics(tmp_path / "empty.csv")
    path = _write_csv(tmp_path / "m.csv", HEADER, [[1, 64, 0.5, "oops", 1]])
    with pytest.raises(ValueError, match=r"m.csv: row 2, column 'train/episode_reward'.*'oops'"):
        read_metrics(path)
    with pytest.raises(ValueError, match=r"missing columns \['eval/episode_reward'\]"):
        read_metrics(path, required=("eval/episode_reward",))


def test_episode_weighted_mean_weighs_rows_by_their_episodes():
    rewards = np.array([np.nan, 10.0, 1.0])
    episodes = np.array([0, 1, 3])
    assert episode_weighted_mean(rewards, episodes) == pytest.approx((10 + 3 * 1) / 4)
    assert np.isnan(episode_weighted_mean(np.array([np.nan]), np.array([0])))


def test_smooth_rewards_is_an_episode_weighted_trailing_mean_with_gaps():
    rewards = np.array([2.0, np.nan, 4.0, np.nan, np.nan, np.nan])
    episodes = np.array([1, 0, 3, 0, 0, 0])
    out = smooth_rewards(rewards, episodes, window=2)
    # Row 2's window holds rows 1-2 (3 episodes at 4); row 4's holds rows 3-4: none ended.
    np.testing.assert_allclose(out[:4], [2.0, 2.0, 4.0, 4.0])
    assert np.isnan(out[4]) and np.isnan(out[5])
    with pytest.raises(ValueError, match="window"):
        smooth_rewards(rewards, episodes, window=0)


def _fake_runs(root: Path) -> None:
    """Two encoders with probes; vep has a PPO run, random's PPO run never finished."""
    for name, r2 in (("vep", 0.25), ("random", 0.1)):
        probe = {
            "GameA": {"r2": r2, "r2_low": r2 - 0.1, "r2_high": r2 + 0.1, "pretrained_on": True},
            # held out: vep [0.115, 0.135] and random [0.04, 0.06] are apart
            "GameB": {"r2": r2 / 2, "r2_low": r2 / 2 - 0.01, "r2_high": r2 / 2 + 0.01},
        }
        manifest = {"outputs": {"probe": probe}}
        (root / "pretrain" / name).mkdir(parents=True)
        (root / "pretrain" / name / "manifest.json").write_text(json.dumps(manifest))
    header = [*HEADER, "eval/episode_reward"]
    rows = [
        [i, 100 * i, i, r, n, e]
        for i, (r, n, e) in enumerate(
            [(1.0, 2, ""), ("", 0, ""), (2.0, 1, 5.0), (4.0, 1, ""), (6.0, 3, 7.5)], start=1
        )
    ]
    _write_csv(root / "rl" / "vep" / "metrics.csv", header, rows)
    (root / "rl" / "vep" / "manifest.json").write_text(json.dumps({"outputs": {"wall_s": 12.5}}))
    (root / "rl" / "random").mkdir(parents=True)  # killed before it wrote a manifest


def test_collect_summarises_finished_runs_and_lists_the_others(tmp_path):
    _fake_runs(tmp_path)
    found = collect(tmp_path, ["vep", "random", "tcn"], final_fraction=0.4)
    (row,) = found["rows"]
    assert row["encoder"] == "vep" and row["frames"] == 500 and row["wall_s"] == 12.5
    # The last 40% of 500 frames are rows 4-5 (frames 400, 500): (4 * 1 + 6 * 3) / 4.
    assert row["final_reward"] == pytest.approx(5.5)
    assert row["last_eval"] == 7.5
    assert row["probe"] == {"GameA": 0.25, "GameB": 0.125}
    assert found["games"] == ["GameA", "GameB"]
    assert found["missing"] == [
        "rl/random: no manifest.json (the run did not finish)",
        "pretrain/tcn: no manifest.json (the run did not finish)",
        "rl/tcn: no manifest.json (the run did not finish)",
    ]
    frames, _, eval_frames, evals = found["curves"]["vep"]
    np.testing.assert_array_equal(eval_frames, [300, 500])
    np.testing.assert_array_equal(evals, [5.0, 7.5])
    assert len(frames) == 5


def test_write_report_writes_table_figure_and_markdown(tmp_path):
    _fake_runs(tmp_path)
    out = tmp_path / "report"
    report = write_report(
        tmp_path, encoders=["vep", "random"], rl_game="Phoenix", out=out, commands=["navlab-x"]
    )
    text = report.read_text()
    assert "| encoder | R^2 GameA | R^2 GameB (held out) |" in text
    assert "| vep | 0.250 [0.150, 0.350] | 0.125 [0.115, 0.135] |" in text
    assert "| random | 0.100 [0.000, 0.200] | 0.050 [0.040, 0.060] |" in text
    assert "| vep | 500 | 12 | 6.00 | 7.50 |" in text
    # the noise statement: the number of seeds, and which differences are within noise
    assert "Seeds: 1 per encoder." in text
    assert "Value probe on GameA: within the noise of its held-out episodes: vep vs random." in (
        text
    )
    assert "Value probe on GameB (held out): apart beyond it (disjoint intervals, one seed): " in (
        text
    )
    assert "- rl/random: no manifest.json" in text and "navlab-x" in text
    assert (out / "reward_vs_frames.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with open(out / "results.csv") as f:
        table = list(csv.DictReader(f))
    assert [r["encoder"] for r in table] == ["vep"]
    # Default: the last 20% of 500 frames is row 5 alone (frames > 400).
    assert float(table[0]["final_train_reward"]) == 6.0
    assert float(table[0]["last_eval_reward"]) == 7.5


def test_navlab_figure_needs_runs_and_writes_the_report(tmp_path):
    cmd = ["navlab-figure", f"hydra.run.dir={tmp_path / 'log'}"]
    missing = run_cli(*cmd)
    assert missing.returncode == 2
    assert "navlab-figure: error: runs: required" in missing.stderr
    _fake_runs(tmp_path)
    done = run_cli(*cmd, f"runs={tmp_path}", "figure.encoders=[vep]")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "report.md").is_file()
