"""The BEV world model end to end through its commands, at toy sizes: FPV/BEV data ->
perception model (bev_cr) with decoder, anchors and the Fig. 2.5 table -> decoder-only fit on
the frozen artifact -> memory model (mdn_rnn) -> PPO in navlab/PointNav-v0 with ASC + TSC ->
planning over the reconstructed BEV."""

import json

import pytest
import torch
from conftest import run_cli

from navlab.encoders import load_encoder, read_artifact
from navlab.rl.robustness import AnchorStateCheck, load_anchors

BEV = ["data.bev_size=16", "data.bev_metres=16.0"]


def run(command, tmp, *overrides):
    out = run_cli(command, f"paths.data_dir={tmp / 'data'}", *overrides)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


@pytest.fixture(scope="module")
def tmp(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bev")
    run(
        "navlab-data",
        tmp,
        "data=fpv_bev",
        f"hydra.run.dir={tmp / 'logs' / 'data'}",
        "data.frames_per_split=240",
        "data.towns={train: [0, 1], heldout: [100]}",
        *BEV,
    )
    return tmp


@pytest.fixture(scope="module")
def perception(tmp):
    run_dir = tmp / "bev_cr"
    stdout = run(
        "navlab-pretrain",
        tmp,
        "objective=bev_cr",
        "data=fpv_bev",
        "encoder=nature_cnn",
        "encoder.embedding_dim=32",
        f"hydra.run.dir={run_dir}",
        "trainer.max_steps=4",
        "trainer.max_epochs=-1",
        "data.datamodule.batch_size=8",
        "data.bev_probe.max_frames=120",
        "data.bev_probe.anchors_per_class=10",
        *BEV,
    )
    return run_dir, stdout


def test_perception_run_writes_encoder_decoder_anchors_and_the_class_table(perception):
    run_dir, stdout = perception
    encoder, decoder = load_encoder(run_dir / "encoder.pt"), load_encoder(run_dir / "decoder.pt")
    bev = decoder(encoder(torch.rand(2, 3, 84, 84)))
    assert bev.shape == (2, 1, 16, 16)
    anchors = load_anchors(run_dir / "anchors.pt")
    assert isinstance(anchors, AnchorStateCheck) and anchors.dim == 32
    labels = anchors.labels.tolist()
    assert all(labels.count(c) <= 10 for c in set(labels)) and min(labels) >= 0
    table = json.loads((run_dir / "bev_probe.json").read_text())
    assert table["frames"] == 120 == sum(table["class_frames"].values())
    assert set(table["reconstruction"]["per_class"]) == set(table["class_frames"])
    assert "| mean | 120 |" in (run_dir / "bev_probe.md").read_text()
    assert "prototype acc" in stdout and "anchors.pt" in stdout


@pytest.mark.parametrize(
    ("objective", "head", "accuracy"),
    [
        ("vae", "decoder.pt", "prototype_accuracy"),
        ("bev_classifier", "classifier.pt", "classifier_accuracy"),
    ],
)
def test_baselines_write_their_heads_and_score_with_them(tmp, objective, head, accuracy):
    run_dir = tmp / objective
    run(
        "navlab-pretrain",
        tmp,
        f"objective={objective}",
        "data=fpv_bev",
        "encoder=nature_cnn",
        "encoder.embedding_dim=32",
        f"hydra.run.dir={run_dir}",
        "trainer.max_steps=2",
        "trainer.max_epochs=-1",
        "data.datamodule.batch_size=8",
        "data.bev_probe.max_frames=60",
        *BEV,
    )
    out = load_encoder(run_dir / head)(torch.zeros(2, 32))
    assert out.shape == ((2, 1, 16, 16) if head == "decoder.pt" else (2, 6))
    table = json.loads((run_dir / "bev_probe.json").read_text())
    assert set(table[accuracy]["per_class"]) == set(table["class_frames"])


def test_decoder_only_fit_keeps_the_artifact_encoder_frozen(tmp, perception):
    source = perception[0] / "encoder.pt"
    run_dir = tmp / "decoder_only"
    overrides = (
        "objective=bev_decoder",
        "data=fpv_bev",
        "encoder=artifact",
        f"encoder.artifact={source}",
        f"hydra.run.dir={run_dir}",
        "trainer.max_steps=3",
        "trainer.max_epochs=-1",
        "data.datamodule.batch_size=8",
        "probe.enabled=false",
        "resume=auto",
        *BEV,
    )
    run("navlab-pretrain", tmp, *overrides)
    # a re-run sweep job finds the fit finished (its config holds the artifact's encoder)
    assert f"finished already: {run_dir}" in run("navlab-pretrain", tmp, *overrides)
    before, after = read_artifact(source), read_artifact(run_dir / "encoder.pt")
    assert after["config"] == before["config"]
    for name, weight in before["state_dict"].items():
        assert torch.equal(after["state_dict"][name], weight), name
    assert load_encoder(run_dir / "decoder.pt")(torch.zeros(1, 32)).shape == (1, 1, 16, 16)


@pytest.fixture(scope="module")
def memory(tmp, perception):
    run_dir = tmp / "memory"
    run(
        "navlab-pretrain",
        tmp,
        "objective=mdn_rnn",
        "data=embedded_sequences",
        f"data.encoder_artifact={perception[0] / 'encoder.pt'}",
        "data.datamodule.seq_len=8",
        "data.datamodule.batch_size=4",
        f"hydra.run.dir={run_dir}",
        "trainer.max_steps=3",
        "trainer.max_epochs=-1",
    )
    return run_dir / "memory.pt"


def test_memory_run_writes_an_mdn_rnn_over_the_encoder_latents(memory):
    model = load_encoder(memory)
    assert (model.latent_dim, model.action_dim) == (32, 2)


def test_ppo_in_pointnav_with_asc_and_tsc(tmp, perception, memory):
    run_dir = tmp / "rl"
    stdout = run(
        "navlab-rl",
        tmp,
        "env=pointnav",
        f"encoder.artifact={perception[0] / 'encoder.pt'}",
        "robustness=asc_tsc",
        f"robustness.anchors={perception[0] / 'anchors.pt'}",
        f"robustness.memory={memory}",
        f"hydra.run.dir={run_dir}",
        "env.num_envs=2",
        "env.kwargs.town_seeds=[0]",
        "ppo.total_frames=64",
        "ppo.frames_per_batch=32",
        "ppo.minibatch_size=16",
        "ppo.epochs=1",
        "ppo.eval_every=0",
    )
    assert "trained 64 frames" in stdout
    assert (run_dir / "checkpoints" / "last.pt").is_file()


def test_planning_over_the_reconstructed_bev(tmp, perception):
    run_dir = tmp / "plan"
    stdout = run(
        "navlab-plan",
        tmp,
        f"encoder.artifact={perception[0] / 'encoder.pt'}",
        f"hydra.run.dir={run_dir}",
        "episodes=2",
        "env.kwargs.town_seeds=[100]",
        "env.kwargs.max_steps=20",
        "planner.bev_size=16",
        "planner.bev_metres=16.0",
    )
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert len(metrics["episodes"]) == 2 and 0.0 <= metrics["success_rate"] <= 1.0
    assert all(e["steps"] <= 20 for e in metrics["episodes"])
    assert "planning (reconstruction BEV, 2 episodes)" in stdout


def test_shifted_set_and_the_evaluation_tables(tmp, perception, memory):
    run(
        "navlab-data",
        tmp,
        "data=fpv_bev_shifted",
        "data.per_class=4",
        f"hydra.run.dir={tmp / 'logs' / 'shifted'}",
    )
    classes = run(
        "navlab-eval", tmp, f"run={perception[0]}", "split=shifted", f"hydra.run.dir={tmp / 'e1'}"
    )
    result = json.loads((tmp / "e1" / "classes_shifted.json").read_text())
    assert all(n <= 4 for n in result["class_frames"].values())
    assert "| mean |" in classes
    sequences = run(
        "navlab-eval",
        tmp,
        "table=sequences",
        f"run={perception[0]}",
        f"sequences.memory={memory}",
        "sequences.episodes=1",
        "sequences.min_frames=10",
        "sequences.corrupt=0.3",
        f"hydra.run.dir={tmp / 'e2'}",
    )
    rows = json.loads((tmp / "e2" / "sequences_heldout.json").read_text())["rows"]
    assert [r["mode"] for r in rows] == ["perception", "asc", "tsc", "asc_tsc"]
    assert "| asc_tsc |" in sequences
