"""navlab-pretrain end to end on a small synthetic play dataset (a few steps per run)."""

import csv
import json
import os
import subprocess
import time

import pytest
import torch
from conftest import BIN, group_options, run_cli, write_game

from navlab.encoders import load_encoder, read_artifact
from navlab.storage import FrameDataset

GAMES = ("DemonAttack", "SpaceInvaders")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    for g, game in enumerate(GAMES):
        write_game(
            root / "atari_play" / game,
            [120, 90, 150, 80, 110],
            value_offset=50 * g,
            frame_shape=(84, 84),
            shard_size=200,
        )
    return root


def pretrain(data_dir, run_dir, *overrides, wait=True):
    """navlab-pretrain in this process (run_cli); ``wait=False`` starts the installed console
    script in a process of its own and returns it (a run to kill)."""
    args = [
        f"paths.data_dir={data_dir}",
        f"hydra.run.dir={run_dir}",
        "data.datamodule.batch_size=8",
        "data.datamodule.num_workers=0",
        "trainer.enable_progress_bar=false",
        "trainer.log_every_n_steps=1",
        "encoder.embedding_dim=32",
        *overrides,
    ]
    if not wait:
        cmd = [str(BIN / "navlab-pretrain"), *args]
        return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return run_cli("navlab-pretrain", *args)


def metric_rows(run_dir):
    with open(run_dir / "csv" / "metrics.csv") as f:
        return [r for r in csv.DictReader(f) if r.get("train/loss")]


def test_run_writes_a_true_artifact_metrics_and_manifest(data_dir, tmp_path):
    run = tmp_path / "run"
    out = pretrain(data_dir, run, "trainer.max_steps=5")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "max |embedding diff| = 0)" in out.stdout
    encoder = load_encoder(run / "encoder.pt")
    assert not encoder.training and not any(p.requires_grad for p in encoder.parameters())
    assert encoder(torch.rand(2, 1, 84, 84)).shape == (2, 32)
    # The artifact and the manifest name the data they came from.
    hashes = [FrameDataset(data_dir / "atari_play" / g).content_hash for g in GAMES]
    manifest = json.loads((run / "manifest.json").read_text())
    payload = read_artifact(run / "encoder.pt")
    assert payload["dataset_hash"] == manifest["inputs"]["dataset"]
    assert len(payload["dataset_hash"]) == 64 and payload["dataset_hash"] not in hashes
    assert manifest["config"]["objective"]["name"] == "tcn"
    assert [int(r["step"]) for r in metric_rows(run)] == list(range(5))
    assert (run / "config.yaml").is_file() and (run / "checkpoints" / "last.ckpt").is_file()


def test_killed_run_resumes_to_the_same_weights_and_keeps_its_log(data_dir, tmp_path):
    args = ("trainer.max_steps=30", "checkpoint.every_n_train_steps=3")
    full = tmp_path / "full"
    assert pretrain(data_dir, full, *args).returncode == 0
    killed = tmp_path / "killed"
    proc = pretrain(data_dir, killed, *args, wait=False)
    deadline = time.time() + 120
    while not (killed / "checkpoints" / "last.ckpt").exists() and time.time() < deadline:
        time.sleep(0.05)
    proc.kill()
    proc.wait()
    step = torch.load(killed / "checkpoints" / "last.ckpt", weights_only=True)["global_step"]
    assert 0 < step < 30, "the run finished before it could be killed"
    out = pretrain(data_dir, tmp_path / "ignored", f"resume={killed}", *args)
    assert out.returncode == 0, out.stderr[-2000:]
    a = read_artifact(full / "encoder.pt")["state_dict"]
    b = read_artifact(killed / "encoder.pt")["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    # The pre-kill rows are kept and the replayed ones are not doubled. Lightning writes a
    # checkpoint before it logs that step's metrics, so the row of the step the last checkpoint
    # was taken in can be missing.
    full_loss = {int(r["step"]): r["train/loss"] for r in metric_rows(full)}
    steps = [int(r["step"]) for r in metric_rows(killed)]
    assert steps == sorted(set(steps)) and steps[-1] == 29 and len(steps) >= 29
    assert all(full_loss[int(r["step"])] == r["train/loss"] for r in metric_rows(killed))


def test_random_objective_needs_no_data_and_is_seeded(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    for run in (a, b):
        out = pretrain(tmp_path / "no_data", run, "objective=random", "probe.enabled=false")
        assert out.returncode == 0, out.stderr[-2000:]
    sa, sb = read_artifact(a / "encoder.pt"), read_artifact(b / "encoder.pt")
    assert sa["metadata"]["objective"] == "random" and sa["dataset_hash"] is None
    assert all(torch.equal(sa["state_dict"][k], sb["state_dict"][k]) for k in sa["state_dict"])


def _one_line_error(out, *needles):
    assert out.returncode == 2, out.stderr[-2000:]
    lines = [ln for ln in out.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0]


def test_missing_data_is_one_line_naming_the_dataset(tmp_path):
    out = pretrain(tmp_path / "nothing", tmp_path / "run", "trainer.max_steps=1")
    _one_line_error(out, "DemonAttack", "manifest.json", "navlab-data")


def test_truncated_shard_is_one_line_naming_the_file(data_dir, tmp_path):
    import shutil

    broken = tmp_path / "data"
    shutil.copytree(data_dir, broken)
    shard = sorted((broken / "atari_play" / "SpaceInvaders").glob("frames-*.npy"))[0]
    shard.write_bytes(shard.read_bytes()[:1000])
    out = pretrain(broken, tmp_path / "run", "trainer.max_steps=1")
    _one_line_error(out, shard.name)


def test_resume_without_checkpoint_is_one_line(data_dir, tmp_path):
    out = pretrain(data_dir, tmp_path / "run", f"resume={tmp_path / 'nope'}")
    _one_line_error(out, "resume=", "last.ckpt")


def test_unknown_option_is_rejected_naming_the_group(data_dir, tmp_path):
    out = pretrain(data_dir, tmp_path / "run", "objective=nope")
    assert out.returncode != 0 and "objective/nope" in out.stderr
    out = pretrain(data_dir, tmp_path / "run", "trainer.no_such_key=1")
    assert out.returncode != 0 and "no_such_key" in out.stderr


def test_a_new_run_never_overwrites_an_old_one(data_dir, tmp_path):
    run = tmp_path / "run"
    assert pretrain(data_dir, run, "trainer.max_steps=2").returncode == 0
    before = (run / "encoder.pt").read_bytes()
    out = pretrain(data_dir, run, "trainer.max_steps=2", "seed=1")
    _one_line_error(out, "already holds a run", "resume=")
    assert (run / "encoder.pt").read_bytes() == before


def test_fractional_epoch_stops_after_that_share_of_the_batches(data_dir, tmp_path):
    import math

    run = tmp_path / "run"
    out = pretrain(data_dir, run, "trainer.max_epochs=0.1")
    assert out.returncode == 0, out.stderr[-2000:]
    outputs = json.loads((run / "manifest.json").read_text())["outputs"]
    assert outputs["max_steps"] == math.ceil(0.1 * outputs["batches_per_epoch"]) > 1
    assert len(metric_rows(run)) == outputs["max_steps"]


def write_rewarded_game(root, episodes=6, length=100, seed=0):
    """A play dataset of random frames with a reward every 9th frame, so a probe has targets."""
    import numpy as np

    from navlab.storage import ShardWriter

    columns = {"reward": np.float32, "terminal": bool, "truncated": bool, "episode": np.int64}
    rng = np.random.default_rng(seed)
    with ShardWriter(root, frame_shape=(84, 84), columns=columns, shard_size=300) as w:
        for ep in range(episodes):
            terminal = np.zeros(length, bool)
            terminal[-1] = True
            w.extend(
                rng.integers(0, 256, (length, 84, 84), dtype=np.uint8),
                reward=(np.arange(length) % 9 == 8).astype(np.float32),
                terminal=terminal,
                truncated=np.zeros(length, bool),
                episode=np.full(length, ep),
            )


def test_probe_scores_held_out_games_and_writes_pictures(data_dir, tmp_path):
    # The synthetic games have no rewards: give a third game rewards so the probe has targets.
    game = data_dir / "atari_play" / "Rewarded"
    if not game.exists():
        write_rewarded_game(game)
    run = tmp_path / "run"
    out = pretrain(data_dir, run, "objective=random", "probe.games=[Rewarded]")
    assert out.returncode == 0, out.stderr[-2000:]
    manifest = json.loads((run / "manifest.json").read_text())
    probe = manifest["outputs"]["probe"]
    assert set(probe) == {"Rewarded"} and not probe["Rewarded"]["pretrained_on"]
    # probe.test_fraction 0.5 of 6 episodes are scored: 3 of them, 99 rewarded frames each
    assert probe["Rewarded"]["test_frames"] == 3 * 99 and probe["Rewarded"]["fit_frames"] == 297
    assert manifest["inputs"] == {"probe:Rewarded": FrameDataset(game).content_hash}
    assert "value probe Rewarded (held out of pretraining): held-out R^2" in out.stdout
    assert (run / "value_pca_Rewarded.png").is_file()


def test_transfer_probe_never_scores_a_recording_the_encoder_was_pretrained_on(tmp_path):
    import shutil

    root = tmp_path / "data" / "atari_play"
    write_rewarded_game(root / "Trained", seed=1)
    write_rewarded_game(root / "Unseen", seed=2)
    run = tmp_path / "run"
    games = ("data.games=[Trained]", "probe.games=[Unseen,Trained]", "trainer.max_steps=2")
    out = pretrain(tmp_path / "data", run, "objective=tcn", *games)
    assert out.returncode == 0, out.stderr[-2000:]
    manifest = json.loads((run / "manifest.json").read_text())
    inputs, probe = manifest["inputs"], manifest["outputs"]["probe"]
    # What pretraining read and what each probe scored, by content hash, in the manifest:
    assert inputs["dataset:Trained"] == FrameDataset(root / "Trained").content_hash
    assert inputs["probe:Unseen"] == FrameDataset(root / "Unseen").content_hash
    assert inputs["probe:Unseen"] not in {v for k, v in inputs.items() if k.startswith("dataset")}
    assert list(probe) == ["Unseen", "Trained"]
    assert probe["Trained"]["pretrained_on"] and not probe["Unseen"]["pretrained_on"]
    assert probe["Trained"]["dataset"] == inputs["dataset:Trained"]
    # A training game is scored on its validation episodes (val_fraction 0.1 of 6: one episode)
    assert probe["Trained"]["test_frames"] == 99
    assert "value probe Unseen (held out of pretraining)" in out.stdout
    assert "value probe Trained (pretrained on)" in out.stdout

    # The same recording under another game's name is not a held-out game.
    shutil.copytree(root / "Trained", root / "Copy")
    out = pretrain(
        tmp_path / "data",
        tmp_path / "leak",
        "objective=tcn",
        "data.games=[Trained]",
        "probe.games=[Copy]",
        "trainer.max_steps=2",
    )
    assert out.returncode == 2
    assert "probe.games: Copy's play data" in out.stderr and "of Trained" in out.stderr
    assert not (tmp_path / "leak" / "manifest.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize("preset", group_options("experiment"))
def test_every_experiment_preset_runs_a_few_steps(preset, tmp_path):
    import numpy as np

    from navlab.storage import ShardWriter

    columns = {"reward": np.float32, "terminal": bool, "truncated": bool, "episode": np.int64}
    rng = np.random.default_rng(0)
    for game in GAMES:
        with ShardWriter(
            tmp_path / "atari_play" / game, frame_shape=(84, 84), columns=columns, shard_size=256
        ) as w:
            for ep in range(8):
                terminal = np.zeros(80, bool)
                terminal[-1] = True
                w.extend(
                    rng.integers(0, 256, (80, 84, 84), dtype=np.uint8),
                    reward=(np.arange(80) % 7 == 6).astype(np.float32),
                    terminal=terminal,
                    truncated=np.zeros(80, bool),
                    episode=np.full(80, ep),
                )
    out = pretrain(tmp_path, tmp_path / "run", f"experiment={preset}", "trainer.max_steps=3")
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "run" / "encoder.pt").is_file()


def test_resume_auto_skips_a_finished_run_and_refuses_other_settings(data_dir, tmp_path):
    # A re-run sweep job (resume=auto) finds its own finished run: nothing is redone.
    run = tmp_path / "run"
    args = ("objective=random", "probe.enabled=false", "resume=auto")
    out = pretrain(data_dir, run, *args)
    assert out.returncode == 0, out.stderr[-2000:]
    written = (run / "encoder.pt").stat().st_mtime_ns
    out = pretrain(data_dir, run, *args)
    assert out.returncode == 0 and f"finished already: {run}" in out.stdout
    assert (run / "encoder.pt").stat().st_mtime_ns == written
    out = pretrain(data_dir, run, *args, "seed=5")
    _one_line_error(out, str(run), "finished run with other settings", "seed: 0 -> 5")


def test_resume_auto_continues_an_unfinished_run_in_its_own_directory(data_dir, tmp_path):
    from navlab.tracking import find_resume_dir

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    assert find_resume_dir("auto", tmp_path, run_dir=run) is None  # nothing to continue: new
    (run / "checkpoints" / "last.ckpt").write_bytes(b"")
    assert find_resume_dir("auto", tmp_path, run_dir=run) == run
    assert find_resume_dir("auto", tmp_path, run_dir=tmp_path / "other") is None


@pytest.mark.parametrize(
    ("threads", "omp", "expected"), [(3, "1", 3), (None, "1", 1), (None, None, 0)]
)
def test_torch_threads_are_the_configs_then_omp_num_threads_then_every_core(
    monkeypatch, threads, omp, expected
):
    """joblib's workers get OMP_NUM_THREADS = cores / jobs; ``threads: null`` must keep to it."""
    from navlab.cli import _setup

    if omp is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", omp)
    before = torch.get_num_threads()
    try:
        _setup(threads)
        assert torch.get_num_threads() == (expected or os.cpu_count())
    finally:
        torch.set_num_threads(before)
