"""navlab-rl resume: a killed run continues from its checkpoint, deterministically."""

import csv
import dataclasses
import logging
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from torchrl.envs import TransformedEnv

from navlab.encoders import NatureCNN, save_encoder
from navlab.rl import FrozenEncoder, make_env, make_heads
from navlab.rl.ppo import (
    COLUMNS,
    LAST_CHECKPOINT,
    METRICS_FILE,
    PPOConfig,
    _MetricsCSV,
    load_checkpoint,
    train_ppo,
)
from navlab.tracking.runs import config_changes, find_resume_dir

BIN = Path(sys.executable).parent


pytestmark = pytest.mark.usefixtures("one_torch_thread")


ITERATIONS = 10
# 64 frames per iteration, a checkpoint every 2 and an evaluation every 2 (128 frames); with a
# 200-emulator-frame cap every Pong game ends within 50 steps, so evaluations finish.
RUN = [
    "env.game=Pong",
    "env.num_envs=2",
    "env.max_num_frames_per_episode=200",
    f"ppo.total_frames={64 * ITERATIONS}",
    "ppo.frames_per_batch=64",
    "ppo.minibatch_size=32",
    "ppo.epochs=2",
    "ppo.checkpoint_every=2",
    "ppo.eval_every=128",
    "ppo.eval_episodes=2",
    "ppo.eval_max_steps=60",
]


@pytest.fixture(scope="module")
def artifact(tmp_path_factory):
    torch.manual_seed(1)
    config = {
        "_target_": "navlab.encoders.NatureCNN",
        "in_channels": 1,
        "embedding_dim": 16,
        "input_size": 84,
        "layout": "nature",
    }
    path = tmp_path_factory.mktemp("encoders") / "enc.pt"
    return save_encoder(path, NatureCNN(in_channels=1, embedding_dim=16), config)


def _command(artifact, hydra_dir, *extra):
    return [
        str(BIN / "navlab-rl"),
        f"encoder.artifact={artifact}",
        f"hydra.run.dir={hydra_dir}",
        *RUN,
        *extra,
    ]


def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / METRICS_FILE, newline="") as f:
        return list(csv.DictReader(f))


def _kill_after_first_checkpoints(artifact, run: Path) -> int:
    """Starts a run, SIGKILLs it once it is past its first checkpoint; returns that iteration."""
    proc = subprocess.Popen(
        _command(artifact, run), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    checkpoint, deadline = run / LAST_CHECKPOINT, time.monotonic() + 240
    try:
        # Kill after an odd iteration's row (no checkpoint there), so the metrics hold a row
        # that the resumed run must drop.
        while time.monotonic() < deadline and proc.poll() is None:
            rows = len(_rows(run)) if (run / METRICS_FILE).exists() else 0
            if checkpoint.exists() and rows >= 3 and rows % 2:
                break
            time.sleep(0.01)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -9, "the run finished or failed before it could be killed"
    return torch.load(checkpoint, weights_only=True)["iteration"]


def test_killed_run_resumes_once_per_iteration_and_deterministically(artifact, tmp_path):
    killed = tmp_path / "killed"
    at = _kill_after_first_checkpoints(artifact, killed)
    assert 2 <= at < ITERATIONS
    copies = [tmp_path / "a", tmp_path / "b"]
    for copy in copies:
        shutil.copytree(killed, copy)
    procs = [
        subprocess.Popen(
            _command(artifact, tmp_path / f"hydra_{c.name}", f"resume={c}"),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for c in copies
    ]
    for copy, proc in zip(copies, procs, strict=True):
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err[-2000:]
        assert f"resuming {copy}" in out + err
        assert "start new games" in out + err
    rows = _rows(copies[0])
    assert [int(r["iteration"]) for r in rows] == list(range(1, ITERATIONS + 1))
    assert [int(r["frames"]) for r in rows] == [64 * i for i in range(1, ITERATIONS + 1)]
    wall = [float(r["wall_s"]) for r in rows]
    assert all(a < b for a, b in zip(wall, wall[1:], strict=False)), wall  # the clock goes on
    # Evaluations after every second iteration, before and after the resume.
    assert [r["eval/episodes"] for r in rows] == ["", "2"] * (ITERATIONS // 2)
    final = [torch.load(c / LAST_CHECKPOINT, weights_only=True) for c in copies]
    assert (final[0]["iteration"], final[0]["frames"]) == (ITERATIONS, 64 * ITERATIONS)
    for part in ("policy", "value"):
        for key, tensor in final[0][part].items():
            assert torch.equal(tensor, final[1][part][key]), (part, key)
    adam = [f["optimizer"]["state"] for f in final]
    for index, state in adam[0].items():
        assert torch.equal(state["exp_avg_sq"], adam[1][index]["exp_avg_sq"])
    # 2 epochs x 2 minibatches per iteration, counted across the resume.
    assert int(adam[0][0]["step"]) == ITERATIONS * 4
    clocks = ("wall_s", "train/fps")
    logged = [[{k: v for k, v in r.items() if k not in clocks} for r in _rows(c)] for c in copies]
    assert logged[0] == logged[1]


def test_resume_refuses_changed_settings_and_a_new_run_refuses_the_dir(artifact, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("seed: 0\n")
    (run / LAST_CHECKPOINT).parent.mkdir()
    (run / LAST_CHECKPOINT).write_bytes(b"")
    out = subprocess.run(
        _command(artifact, tmp_path / "hydra", f"resume={run}"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 2
    line = out.stderr.strip().splitlines()[-1]
    assert line.startswith("navlab-rl: error: resume: this command's settings differ from the run")
    assert "env.game: <unset> -> Pong" in line and "ppo.lr: <unset> -> 0.00025" in line
    assert "seed: " not in line and "resume: " not in line.removeprefix("navlab-rl: error: resume:")
    # Without resume=, the run directory is not overwritten.
    out = subprocess.run(_command(artifact, run), capture_output=True, text=True, timeout=300)
    assert out.returncode == 2
    assert out.stderr.strip() == (
        f"navlab-rl: error: {run} already holds a run: continue it with resume={run} "
        "or write elsewhere (hydra.run.dir=...)"
    )


def _pong_env(seed: int = 0):
    torch.manual_seed(0)
    encoder = NatureCNN(in_channels=1, embedding_dim=8)
    return TransformedEnv(make_env("Pong", num_envs=2, seed=seed), FrozenEncoder(encoder))


def test_resumed_trainer_starts_from_the_checkpoint(tmp_path, caplog):
    # lr 0: Adam changes no weight, so the resumed run ends on the checkpoint's weights only if
    # it started from them (its own initialisation differs, torch being seeded elsewhere).
    cfg = PPOConfig(total_frames=128, frames_per_batch=64, minibatch_size=32, epochs=2, lr=0.0)
    torch.manual_seed(0)
    train_ppo(_pong_env(), cfg, tmp_path, seed=5)
    first = torch.load(tmp_path / LAST_CHECKPOINT, weights_only=True)
    longer = dataclasses.replace(cfg, total_frames=192)
    torch.manual_seed(123)
    with caplog.at_level(logging.INFO, logger="navlab.rl.ppo"):
        summary = train_ppo(_pong_env(), longer, tmp_path, seed=5, resume=True)
    assert summary["resumed_from_iteration"] == 2 and summary["frames"] == 192
    assert "start new games" in caplog.text
    last = torch.load(tmp_path / LAST_CHECKPOINT, weights_only=True)
    for part in ("policy", "value"):
        for key, tensor in first[part].items():
            assert torch.equal(last[part][key], tensor), (part, key)
    # The optimiser's step count goes on from the checkpoint's (4 steps per iteration).
    assert [int(s["step"]) for s in first["optimizer"]["state"].values()] == [8] * 4
    assert [int(s["step"]) for s in last["optimizer"]["state"].values()] == [12] * 4
    assert [int(r["iteration"]) for r in _rows(tmp_path)] == [1, 2, 3]
    assert last["wall_s"] > first["wall_s"]
    with pytest.raises(ValueError, match=r"already finished \(3 of 3 iterations\)"):
        train_ppo(_pong_env(), longer, tmp_path, resume=True)


def test_load_checkpoint_restores_weights_optimiser_and_rng(tmp_path):
    torch.manual_seed(0)
    env = _pong_env()
    cfg = PPOConfig(total_frames=64, frames_per_batch=64, minibatch_size=32, epochs=1)
    train_ppo(env, cfg, tmp_path)
    saved = torch.load(tmp_path / LAST_CHECKPOINT, weights_only=True)
    torch.manual_seed(99)
    actor, value = make_heads(_pong_env())
    optim = torch.optim.Adam([*actor.parameters(), *value.parameters()])
    counters = load_checkpoint(tmp_path / LAST_CHECKPOINT, actor, value, optim)
    assert counters["frames"] == 64 and counters["iteration"] == 1
    assert counters["train_s"] <= counters["wall_s"]
    assert torch.equal(torch.get_rng_state(), saved["torch_rng"])
    for key, tensor in saved["policy"].items():
        assert torch.equal(actor.state_dict()[key], tensor)
    state = optim.state_dict()["state"]
    for index, expected in saved["optimizer"]["state"].items():
        assert torch.equal(state[index]["exp_avg"], expected["exp_avg"])


def test_metrics_cut_keeps_rows_through_the_checkpoint(tmp_path):
    path = tmp_path / METRICS_FILE
    metrics = _MetricsCSV(path)
    for i in range(1, 6):
        metrics.write({"iteration": i, "frames": 10 * i})
    metrics.close()
    resumed = _MetricsCSV(path, keep_through=3)
    resumed.write({"iteration": 4, "frames": 41})
    resumed.close()
    rows = _rows(tmp_path)
    assert [(r["iteration"], r["frames"]) for r in rows] == [
        ("1", "10"),
        ("2", "20"),
        ("3", "30"),
        ("4", "41"),
    ]
    assert list(rows[0]) == list(COLUMNS)
    assert sorted(p.name for p in tmp_path.iterdir()) == [METRICS_FILE]  # no temporary left


def test_find_resume_dir_looks_for_the_rl_checkpoint(tmp_path):
    for name in ("2026-01-01_00-00-00", "2026-01-02_00-00-00"):
        (tmp_path / name / LAST_CHECKPOINT).parent.mkdir(parents=True)
        (tmp_path / name / LAST_CHECKPOINT).write_bytes(b"x")
    (tmp_path / "2026-01-03_00-00-00" / "checkpoints").mkdir(parents=True)
    # newer, but with navlab-pretrain's checkpoint only
    (tmp_path / "2026-01-03_00-00-00" / "checkpoints" / "last.ckpt").write_bytes(b"x")
    assert find_resume_dir(True, tmp_path, LAST_CHECKPOINT) == tmp_path / "2026-01-02_00-00-00"
    assert find_resume_dir(None, tmp_path, LAST_CHECKPOINT) is None
    assert find_resume_dir(
        str(tmp_path / "2026-01-01_00-00-00"), tmp_path, LAST_CHECKPOINT
    ).name.startswith("2026-01-01")
    with pytest.raises(FileNotFoundError, match="expected a run directory with"):
        find_resume_dir(str(tmp_path / "2026-01-03_00-00-00"), tmp_path, LAST_CHECKPOINT)
    with pytest.raises(FileNotFoundError, match="resume=true: no run under"):
        find_resume_dir(True, tmp_path / "2026-01-03_00-00-00", LAST_CHECKPOINT)


def test_config_changes_name_every_differing_key_but_resume_and_output_dir():
    run = {"a": {"b": 1, "c": 2}, "resume": False, "paths": {"output_dir": "x"}, "e": {}}
    command = {"a": {"b": 1, "c": 3}, "resume": "/x", "paths": {"output_dir": "y"}, "d": [1]}
    assert config_changes(run, command) == ["a.c: 2 -> 3", "d: <unset> -> [1]", "e: {} -> <unset>"]
    assert config_changes(run, run) == []
