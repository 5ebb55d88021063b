"""navlab-quickstart: its stages, skipping and resuming them, and one tiny run end to end."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from navlab.quickstart import plan, prepare

BIN = Path(sys.executable).parent


@pytest.fixture
def cfg(compose_cfg, tmp_path):
    return compose_cfg("quickstart", [f"out={tmp_path / 'qs'}", "encoders=[vep,random]"])


def test_plan_runs_data_then_each_encoder_then_ppo_then_the_report(cfg, tmp_path):
    stages = plan(cfg)
    names = [s.name for s in stages]
    assert names == [
        "record play data",
        "pretrain vep",
        "pretrain random",
        "PPO on Phoenix with the vep encoder",
        "PPO on Phoenix with the random encoder",
        "report",
    ]
    rl_vep = stages[3]
    assert f"encoder.artifact={tmp_path / 'qs' / 'pretrain' / 'vep' / 'encoder.pt'}" in (
        rl_vep.command
    )
    assert rl_vep.run_dir == tmp_path / "qs" / "rl" / "vep"
    # The preset's extra overrides are appended to their stage.
    assert "experiment=atari_quickstart" in stages[1].command
    # The held-out game is recorded and probed, never pretrained on.
    assert "data.games=[DemonAttack,SpaceInvaders,Phoenix]" in stages[0].command
    assert "data.games=[DemonAttack,SpaceInvaders]" in stages[1].command
    assert "probe.games=[DemonAttack,SpaceInvaders,Phoenix]" in stages[1].command


def test_prepare_keeps_finished_runs_resumes_unfinished_ones_and_refuses_others(cfg):
    stage = plan(cfg)[1]
    assert prepare(stage) == stage.command  # nothing there yet: a fresh run
    (stage.run_dir / "checkpoints").mkdir(parents=True)
    (stage.run_dir / "checkpoints" / "last.ckpt").write_bytes(b"")
    assert prepare(stage) == [*stage.command, f"resume={stage.run_dir}"]
    manifest = stage.run_dir / "manifest.json"
    manifest.write_text(json.dumps({"command": [*stage.command, f"resume={stage.run_dir}"]}))
    assert prepare(stage) is None  # finished by the same command (resumed or not)
    manifest.write_text(json.dumps({"command": [*stage.command[:-1], "experiment=other"]}))
    with pytest.raises(FileExistsError, match=r"holds a run made by .*experiment=other"):
        prepare(stage)


@pytest.mark.slow
def test_a_tiny_quickstart_writes_its_report_and_a_rerun_keeps_every_stage(tmp_path):
    out = tmp_path / "qs"
    cmd = [
        str(BIN / "navlab-quickstart"),
        f"out={out}",
        "frames_per_game=1500",
        "encoders=[tcn,random]",
        'pretrain=["experiment=atari_quickstart","trainer.max_steps=10","probe.max_frames=200"]',
        'rl=["ppo.total_frames=512","env.num_envs=2","ppo.frames_per_batch=256",'
        '"ppo.eval_every=0"]',
    ]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr[-3000:]
    report = (out / "report.md").read_text()
    assert "| tcn |" in report and "| random |" in report and "Missing runs" not in report
    assert (out / "reward_vs_frames.png").is_file()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("done before, kept") == 4  # both pretrain and both PPO runs
