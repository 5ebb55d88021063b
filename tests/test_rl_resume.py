"""navlab-rl resume: a killed run continues from its checkpoint and ends as the run would have."""

import csv
import dataclasses
import logging
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import torch
from conftest import BIN, run_cli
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

pytestmark = pytest.mark.usefixtures("one_torch_thread")


ITERATIONS = 6
# 64 frames per iteration, a checkpoint every 2 and an evaluation every 2 (128 frames); with a
# 200-emulator-frame cap every Pong game ends within 50 steps, so evaluations finish.
RUN = [
    "env.game=Pong",
    "env.num_envs=2",
    "env.kwargs.max_num_frames_per_episode=200",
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


def _args(artifact, hydra_dir, *extra):
    return [f"encoder.artifact={artifact}", f"hydra.run.dir={hydra_dir}", *RUN, *extra]


def _command(artifact, hydra_dir, *extra):
    return [str(BIN / "navlab-rl"), *_args(artifact, hydra_dir, *extra)]


def _start(artifact, hydra_dir, *extra) -> subprocess.Popen:
    return subprocess.Popen(
        _command(artifact, hydra_dir, *extra),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(proc: subprocess.Popen) -> str:
    """Waits for a run; returns its console output."""
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    return out + err


def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / METRICS_FILE, newline="") as f:
        return list(csv.DictReader(f))


def _kill_after_first_checkpoints(artifact, run: Path, *extra) -> int:
    """Starts a run, SIGKILLs it once it is past its first checkpoint; returns that iteration."""
    proc = subprocess.Popen(
        _command(artifact, run, *extra), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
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


def _assert_same_training(a: Path, b: Path) -> None:
    """Both runs end on the same weights and optimiser state and log the same rows, clocks
    (wall_s, train/fps) apart."""
    final = [torch.load(run / LAST_CHECKPOINT, weights_only=True) for run in (a, b)]
    for part in ("policy", "value"):
        assert final[0][part].keys() == final[1][part].keys()
        for key, tensor in final[0][part].items():
            assert torch.equal(tensor, final[1][part][key]), (part, key)
    adam = [f["optimizer"] for f in final]
    assert adam[0]["param_groups"] == adam[1]["param_groups"]
    assert adam[0]["state"].keys() == adam[1]["state"].keys()
    for index, state in adam[0]["state"].items():
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(state[name], adam[1]["state"][index][name]), (index, name)
    clocks = ("wall_s", "train/fps")
    logged = [
        [{k: v for k, v in r.items() if k not in clocks} for r in _rows(run)] for run in (a, b)
    ]
    assert logged[0] == logged[1]


@pytest.mark.parametrize(
    "collector",
    [
        [],
        # 2 worker processes x 1 env: each restart reseeds the workers' envs and torch RNGs.
        pytest.param(
            ["ppo.collector=multi_sync", "ppo.collector_workers=2"], marks=pytest.mark.slow
        ),
        # 2 Ray actors x 1 env (_RayWorkerCollector): the same reseeding in the actors.
        pytest.param(["ppo.collector=ray", "ppo.collector_workers=2"], marks=pytest.mark.slow),
    ],
    ids=["single", "multi_sync", "ray"],
)
def test_killed_and_resumed_run_equals_the_uninterrupted_run(artifact, tmp_path, collector):
    whole = _start(artifact, tmp_path / "whole", *collector)
    killed = tmp_path / "killed"
    at = _kill_after_first_checkpoints(artifact, killed, *collector)
    assert 2 <= at < ITERATIONS
    # The resumed run in this process, while the uninterrupted one goes on in its own.
    resumed = run_cli(
        "navlab-rl", *_args(artifact, tmp_path / "hydra", f"resume={killed}", *collector)
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    out = resumed.stdout + resumed.stderr
    assert f"resuming {killed}" in out
    assert f"at iteration {at} " in out and "start new games" in out
    _finish(whole)
    rows = _rows(killed)
    assert [int(r["iteration"]) for r in rows] == list(range(1, ITERATIONS + 1))
    assert [int(r["frames"]) for r in rows] == [64 * i for i in range(1, ITERATIONS + 1)]
    wall = [float(r["wall_s"]) for r in rows]
    assert all(a < b for a, b in zip(wall, wall[1:], strict=False)), wall  # the clock goes on
    # Evaluations after every second iteration, before and after the resume.
    assert [r["eval/episodes"] for r in rows] == ["", "2"] * (ITERATIONS // 2)
    final = torch.load(killed / LAST_CHECKPOINT, weights_only=True)
    assert (final["iteration"], final["frames"]) == (ITERATIONS, 64 * ITERATIONS)
    # 2 epochs x 2 minibatches per iteration, counted across the resume.
    assert {int(s["step"]) for s in final["optimizer"]["state"].values()} == {ITERATIONS * 4}
    # The restarts cut games but leave whole ones: each env's 64 steps between two restarts
    # hold at least one whole Pong game of at most 50 steps (3 stretches x 2 envs).
    assert sum(int(r["train/episodes"]) for r in rows) >= ITERATIONS // 2 * 2
    _assert_same_training(killed, tmp_path / "whole")


def test_resume_refuses_changed_settings_and_a_new_run_refuses_the_dir(artifact, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("seed: 0\n")
    (run / LAST_CHECKPOINT).parent.mkdir()
    (run / LAST_CHECKPOINT).write_bytes(b"")
    out = run_cli("navlab-rl", *_args(artifact, tmp_path / "hydra", f"resume={run}"))
    assert out.returncode == 2
    line = out.stderr.strip().splitlines()[-1]
    assert line.startswith("navlab-rl: error: resume: this command's settings differ from the run")
    assert "env.game: <unset> -> Pong" in line and "ppo.lr: <unset> -> 0.00025" in line
    changed = [entry.split("): ")[-1] for entry in line.split("; ")]  # "key: old -> new"
    assert not any(c.startswith(("seed: ", "resume: ")) for c in changed), changed
    # Without resume=, the run directory is not overwritten.
    out = run_cli("navlab-rl", *_args(artifact, run))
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


@pytest.mark.parametrize("restart", [True, False])
def test_a_resume_replays_the_uninterrupted_run_only_with_game_restarts(tmp_path, restart):
    # 4 iterations with a checkpoint after 2: straight through, and as the 2 iterations a
    # kill after that checkpoint leaves, resumed twice from copies.
    cfg = PPOConfig(
        total_frames=256,
        frames_per_batch=64,
        minibatch_size=32,
        epochs=1,
        checkpoint_every=2,
        restart_games_at_checkpoint=restart,
    )
    train_ppo(_pong_env(), cfg, tmp_path / "whole", seed=5)
    train_ppo(_pong_env(), dataclasses.replace(cfg, total_frames=128), tmp_path / "half", seed=5)
    copies = [tmp_path / "a", tmp_path / "b"]
    for copy in copies:
        shutil.copytree(tmp_path / "half", copy)
        torch.manual_seed(123)  # the checkpoint's RNG state replaces this
        train_ppo(_pong_env(), cfg, copy, seed=5, resume=True)
    assert [int(r["iteration"]) for r in _rows(copies[0])] == [1, 2, 3, 4]
    _assert_same_training(*copies)  # either way, a resume is a function of its checkpoint
    if restart:
        _assert_same_training(copies[0], tmp_path / "whole")
    else:
        # The uninterrupted run's games went on past the checkpoint; the resumed run's restarted.
        whole = torch.load(tmp_path / "whole" / LAST_CHECKPOINT, weights_only=True)
        resumed = torch.load(copies[0] / LAST_CHECKPOINT, weights_only=True)
        assert not torch.equal(whole["value"]["module.weight"], resumed["value"]["module.weight"])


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
    # a setting added since the run (or dropped), null, is no change; any other value is
    assert config_changes(run, {**run, "f": {"g": None}}) == []
    assert config_changes({**run, "f": None}, run) == []
    assert config_changes(run, {**run, "f": {"g": 0}}) == ["f.g: <unset> -> 0"]
    # the dashboards may change on resume: nothing under logger counts
    dashboards = {**run, "logger": {"tensorboard": {"save_dir": "x"}}}
    assert config_changes(run, dashboards) == []
    assert config_changes(dashboards, {**run, "logger": {}}) == []
