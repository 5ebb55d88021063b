"""navlab-rl logger=tensorboard|wandb: the metrics.csv rows reach the dashboards, tagged."""

import csv

import pytest
from conftest import run_cli

from navlab.tracking import wandb_logger

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Two PPO iterations of 32 frames on Catch, the second with an evaluation.
TINY = [
    "env=catch",
    "encoder=e2e",
    "encoder.arch.embedding_dim=8",
    "env.num_envs=2",
    "ppo.total_frames=64",
    "ppo.frames_per_batch=32",
    "ppo.minibatch_size=16",
    "ppo.epochs=1",
    "ppo.eval_every=64",
    "ppo.eval_episodes=2",
    "ppo.eval_max_steps=20",
    "tags.figure=fig3_6",
    "tags.method=e2e",
    "tags.task=catch",
]


def _rows(run):
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _resume_as_killed(run, logger):
    """Resumes the finished 64-frame run in ``run`` as if it were a 96-frame run killed after
    its last checkpoint."""
    config = run / "config.yaml"
    config.write_text(config.read_text().replace("total_frames: 64", "total_frames: 96"))
    return run_cli(
        "navlab-rl",
        *TINY,
        "ppo.total_frames=96",
        f"logger={logger}",
        f"resume={run}",
        f"hydra.run.dir={run.parent / 'again'}",
    )


def test_tensorboard_gets_each_metrics_row_at_its_frames(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    out = run_cli("navlab-rl", *TINY, "logger=tensorboard", f"hydra.run.dir={run}")
    assert out.returncode == 0, out.stderr[-2000:]
    rows = _rows(run)
    # The run is named by its tags, as navlab-pretrain's.
    events = EventAccumulator(str(run / "tensorboard" / "fig3_6-e2e-catch-s0"))
    events.Reload()
    for key in ("train/loss_objective", "train/fps", "eval/episode_reward"):
        logged = [(e.step, e.value) for e in events.Scalars(key)]
        expected = [(int(r["frames"]), float(r[key])) for r in rows if r[key] != ""]
        assert [s for s, _ in logged] == [s for s, _ in expected], key
        assert [v for _, v in logged] == pytest.approx([v for _, v in expected], rel=1e-6), key
    # Only the evaluating iteration has an eval row.
    assert len(events.Scalars("eval/episode_reward")) == 1
    assert "frames" not in events.Tags()["scalars"]
    # metrics.csv is unchanged by the extra logger: the CSV logger's own file is not written.
    assert not (run / "csv").exists()


def test_offline_wandb_run_holds_the_group_tags_and_rows(tmp_path, monkeypatch):
    import wandb

    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    run = tmp_path / "run"
    out = run_cli("navlab-rl", *TINY, "logger=wandb", f"hydra.run.dir={run}")
    assert out.returncode == 0, out.stderr[-2000:]
    assert wandb.run is None  # navlab-rl finished its run
    assert len(_rows(run)) == 2
    (record,) = run.glob("wandb/offline-run-*/run-*.wandb")
    data = record.read_bytes()
    assert b"fig3_6" in data and b"method:e2e" in data and b"task:catch" in data
    assert b"train/loss_objective" in data


def test_default_logger_adds_no_dashboard(tmp_path):
    run = tmp_path / "run"
    out = run_cli("navlab-rl", *TINY, "ppo.eval_every=0", f"hydra.run.dir={run}")
    assert out.returncode == 0, out.stderr[-2000:]
    assert len(_rows(run)) == 2
    assert not (run / "tensorboard").exists() and not (run / "wandb").exists()


def test_a_resumed_run_hides_the_interrupted_runs_later_tensorboard_steps(tmp_path):
    """A run killed after its checkpoint at 64 frames had logged step 96 already; the resumed
    run's step 96 replaces it, and the steps up to the checkpoint stay."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / "run"
    first = run_cli("navlab-rl", *TINY, "logger=tensorboard", f"hydra.run.dir={run}")
    assert first.returncode == 0, first.stderr[-2000:]
    board = run / "tensorboard" / "fig3_6-e2e-catch-s0"
    with SummaryWriter(str(board)) as stale:  # what the killed run wrote after its checkpoint
        stale.add_scalar("train/loss_objective", 1.0e6, global_step=96)
    resumed = _resume_as_killed(run, "tensorboard")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    rows = _rows(run)
    assert [int(r["frames"]) for r in rows] == [32, 64, 96]
    events = EventAccumulator(str(board))
    events.Reload()
    logged = [(e.step, e.value) for e in events.Scalars("train/loss_objective")]
    assert logged == [
        (32, pytest.approx(float(rows[0]["train/loss_objective"]), rel=1e-6)),
        (64, pytest.approx(float(rows[1]["train/loss_objective"]), rel=1e-6)),
        (96, pytest.approx(float(rows[2]["train/loss_objective"]), rel=1e-6)),
    ]


def test_a_resumed_run_continues_its_wandb_run(tmp_path, monkeypatch):
    """The resumed run logs to the interrupted run's W&B id (offline: a second record of that
    run, which `wandb sync` uploads to it); a new run in the directory gets a new id."""
    import wandb

    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    run = tmp_path / "run"
    first = run_cli("navlab-rl", *TINY, "logger=wandb", f"hydra.run.dir={run}")
    assert first.returncode == 0, first.stderr[-2000:]
    run_id = (run / "wandb" / "run_id").read_text()
    resumed = _resume_as_killed(run, "wandb")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert wandb.run is None
    records = sorted(run.glob("wandb/offline-run-*"))
    # offline-run-<time>-<id>, with -1 added when both start within a second
    assert len(records) == 2 and all(f"-{run_id}" in r.name for r in records)
    assert (run / "wandb" / "run_id").read_text() == run_id
    # Not a resume: a W&B run of its own.
    fresh = wandb_logger(project="p", save_dir=run, mode="offline")
    assert fresh.version != run_id
    assert (run / "wandb" / "run_id").read_text() == fresh.version
