import csv

import pytest

from navlab.tracking import ResumableCSVLogger, find_resume_dir, wandb_logger
from navlab.tracking.runs import LAST_CHECKPOINT


def _run(root, name, with_checkpoint=True):
    run = root / name
    (run / LAST_CHECKPOINT).parent.mkdir(parents=True)
    if with_checkpoint:
        (run / LAST_CHECKPOINT).write_bytes(b"x")
    return run


def test_resume_true_picks_the_newest_run_with_a_checkpoint(tmp_path):
    _run(tmp_path, "2026-12-01_10-00-00")
    newest = _run(tmp_path, "2026-12-02_10-00-00")
    _run(tmp_path, "2026-12-03_10-00-00", with_checkpoint=False)
    assert find_resume_dir(True, tmp_path) == newest
    assert find_resume_dir(None, tmp_path) is None and find_resume_dir(False, tmp_path) is None
    assert find_resume_dir(str(newest), tmp_path) == newest


def test_resume_errors_name_what_is_missing(tmp_path):
    with pytest.raises(FileNotFoundError, match="resume=true: no run under"):
        find_resume_dir(True, tmp_path)
    with pytest.raises(FileNotFoundError, match="last.ckpt"):
        find_resume_dir(str(tmp_path / "nope"), tmp_path)


def _rows(path):
    with open(path) as f:
        return [(int(r["step"]), r["train/loss"]) for r in csv.DictReader(f)]


def _log(save_dir, steps, tag):
    logger = ResumableCSVLogger(save_dir, name="csv", version="")
    for step in steps:
        logger.log_metrics({"train/loss": f"{tag}{step}"}, step=step)
    logger.save()
    return logger.experiment.metrics_file_path


def test_csv_rows_survive_a_resume_and_replayed_steps_are_not_doubled(tmp_path):
    _log(tmp_path, range(6), "a")
    # The resumed run restarts from step 4: rows 0-3 stay, 4-5 come from the new run.
    path = _log(tmp_path, range(4, 8), "b")
    assert _rows(path) == [(0, "a0"), (1, "a1"), (2, "a2"), (3, "a3")] + [
        (s, f"b{s}") for s in range(4, 8)
    ]


def test_csv_resume_that_logs_nothing_keeps_everything(tmp_path):
    path = _log(tmp_path, range(3), "a")
    _log(tmp_path, [], "b")
    assert _rows(path) == [(0, "a0"), (1, "a1"), (2, "a2")]


def test_wandb_is_offline_without_a_key_and_rejects_unknown_modes(tmp_path, monkeypatch):
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    assert wandb_logger(project="p", save_dir=tmp_path)._offline
    assert wandb_logger(project="p", save_dir=tmp_path, mode="offline")._offline
    monkeypatch.setenv("WANDB_API_KEY", "k" * 40)
    assert not wandb_logger(project="p", save_dir=tmp_path)._offline
    with pytest.raises(ValueError, match="logger.wandb.mode"):
        wandb_logger(project="p", save_dir=tmp_path, mode="cloud")
