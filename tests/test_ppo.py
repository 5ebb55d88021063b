"""Frozen-encoder PPO: derived sizes, the trainer in process, and navlab-rl end to end."""

import csv
import json
import math
import subprocess
from pathlib import Path

import pytest
import torch
from conftest import BIN, run_cli
from torchrl.envs import TransformedEnv

from navlab.encoders import NatureCNN, save_encoder
from navlab.rl import FrozenEncoder, make_env
from navlab.rl.ppo import LAST_CHECKPOINT, PPOConfig, derive_sizes, ppo_config, train_ppo
from navlab.storage.atomic import sha256_file

TINY = {"frames_per_batch": 64, "minibatch_size": 32, "epochs": 2, "checkpoint_every": 2}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _artifact(path: Path, in_channels: int) -> Path:
    torch.manual_seed(in_channels)
    config = {
        "_target_": "navlab.encoders.NatureCNN",
        "in_channels": in_channels,
        "embedding_dim": 16,
        "input_size": 84,
        "layout": "nature",
    }
    return save_encoder(path, NatureCNN(in_channels=in_channels, embedding_dim=16), config)


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    root = tmp_path_factory.mktemp("encoders")
    return {c: _artifact(root / f"enc{c}.pt", c) for c in (1, 4)}


def navlab_rl(artifact, run_dir, *overrides, process=False):
    """navlab-rl in this process (run_cli), or with ``process`` the installed console script in
    a process of its own."""
    args = [
        *([f"encoder.artifact={artifact}"] if artifact else []),
        f"hydra.run.dir={run_dir}",
        "env.game=Pong",
        "env.num_envs=2",
        *overrides,
    ]
    if process:
        cmd = [str(BIN / "navlab-rl"), *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    return run_cli("navlab-rl", *args)


def test_sizes_round_total_frames_up_to_whole_batches():
    s = derive_sizes(PPOConfig(total_frames=1000, frames_per_batch=64, minibatch_size=16), 4)
    assert (s.iterations, s.total_frames, s.steps_per_env) == (16, 1024, 16)
    assert s.minibatches_per_epoch == 4
    assert s.gradient_steps == 16 * 4 * 4  # iterations * epochs (default 4) * minibatches
    assert (s.workers, s.envs_per_worker) == (1, 4)
    # The single collector ignores collector_workers; multi_sync splits the envs.
    single = derive_sizes(PPOConfig(frames_per_batch=64, minibatch_size=16, collector_workers=3), 4)
    assert (single.workers, single.envs_per_worker) == (1, 4)
    multi = PPOConfig(frames_per_batch=64, minibatch_size=16, collector="multi_sync")
    assert (derive_sizes(multi, 4).workers, derive_sizes(multi, 4).envs_per_worker) == (2, 2)


@pytest.mark.parametrize(
    ("every", "evaluations"),
    # 16 iterations of 64 frames (1024). Every 100: the iterations whose frames pass 100, 200,
    # ..., 1000 (2, 4, 5, 7, 8, 10, 11, 13, 15, 16; the last is one). Every 256: 4, 8, 12, 16.
    # Every 5000: only the last. 0: none.
    [(100, 10), (256, 4), (5000, 1), (0, 0)],
)
def test_sizes_count_the_evaluations(every, evaluations):
    s = derive_sizes(
        PPOConfig(total_frames=1024, frames_per_batch=64, minibatch_size=64, eval_every=every), 4
    )
    assert s.evaluations == evaluations


@pytest.mark.parametrize(
    ("kw", "envs", "needle"),
    [
        ({"frames_per_batch": 60}, 8, "multiple of env.num_envs (8)"),
        ({"frames_per_batch": 64, "minibatch_size": 48}, 2, "must divide ppo.frames_per_batch"),
        ({"epochs": 0}, 2, "must be >= 1"),
        ({"eval_every": -1}, 2, "eval_every must be >= 0"),
        ({"eval_max_steps": 0}, 2, "eval_max_steps >= 1"),
        ({"collector": "multi"}, 2, "expected one of ('single', 'multi_sync', 'ray')"),
        ({"collector": "ray", "collector_workers": 3}, 4, "(3) must be >= 1 and divide"),
        ({"collector": "multi_sync", "collector_workers": 3}, 4, "(3) must be >= 1 and divide"),
        ({"collector": "multi_sync", "collector_workers": 0}, 4, "(0) must be >= 1 and divide"),
    ],
)
def test_sizes_reject_bad_settings(kw, envs, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        derive_sizes(PPOConfig(**kw), envs)


def test_unknown_ppo_key_is_named():
    with pytest.raises(ValueError, match=r"ppo: unknown keys \['entropy_coef'\]"):
        ppo_config({"lr": 1e-3, "entropy_coef": 0.01})
    assert ppo_config({"lr": 1e-3}).lr == 1e-3


def test_updates_use_stored_embeddings_and_leave_the_encoder_alone(tmp_path):
    torch.manual_seed(0)
    encoder = NatureCNN(in_channels=1, embedding_dim=16)
    before = {k: v.clone() for k, v in encoder.state_dict().items()}
    embedded = []  # rows embedded per forward call
    encoder.register_forward_hook(lambda m, args, out: embedded.append(out.shape[0]))
    env = TransformedEnv(make_env("Pong", num_envs=2, seed=0), FrozenEncoder(encoder))
    # vf_clip on: the clipped value loss reads the values stored at collection time.
    cfg = PPOConfig(total_frames=256, vf_clip=10.0, **TINY)
    summary = train_ppo(env, cfg, tmp_path)
    assert summary["frames"] == 256
    # Spec checks embed one zero frame; otherwise three full resets of the 2 envs (the
    # collector's first, the restart from the run's seed, the restart after the checkpoint at
    # iteration 2), then one frame per env step: the PPO epochs (4 iterations of minibatches
    # here) never call the CNN. No Pong game ends in 128 steps, so no partial reset embeds more.
    assert set(embedded[:2]) == {1}
    assert sum(n for n in embedded if n > 1) == 3 * 2 + 256
    for k, v in encoder.state_dict().items():
        assert torch.equal(v, before[k]), k


def test_navlab_rl_trains_logs_and_checkpoints(artifacts, tmp_path):
    run = tmp_path / "run"
    digest = sha256_file(artifacts[1])
    # A 200-emulator-frame cap ends every Pong episode within 50 steps, so games finish.
    out = navlab_rl(
        artifacts[1],
        run,
        "ppo.total_frames=256",
        *(f"ppo.{k}={v}" for k, v in TINY.items()),
        "env.kwargs.max_num_frames_per_episode=200",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert f"checkpoint: {run / LAST_CHECKPOINT}" in out.stdout
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["frames"]) for r in rows] == [64, 128, 192, 256]
    for r in rows:
        for key in ("train/loss_objective", "train/loss_critic", "train/loss_entropy"):
            assert math.isfinite(float(r[key])), (key, r)
        assert float(r["train/fps"]) > 0
    # 128 steps per env and episodes of at most 50 steps: at least 2 games per env end.
    assert sum(int(r["train/episodes"]) for r in rows) >= 4
    returns = [float(r["train/episode_reward"]) for r in rows if r["train/episode_reward"]]
    assert returns and all(-21 <= x <= 21 for x in returns)  # raw Pong scores, not clipped sums
    ckpt = torch.load(run / LAST_CHECKPOINT, weights_only=True)
    assert (ckpt["frames"], ckpt["iteration"]) == (256, 4)
    # One linear layer over 4 stacked 16-d embeddings, one logit per Pong action.
    assert ckpt["policy"]["module.0.module.weight"].shape == (6, 4 * 16)
    assert ckpt["optimizer"]["state"]
    assert sha256_file(artifacts[1]) == digest
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["inputs"]["encoder"] == digest
    assert manifest["outputs"]["gradient_steps"] == 4 * 2 * 2


def test_learn_false_plays_the_uniform_random_policy_and_never_updates(artifacts, tmp_path):
    run = tmp_path / "floor"
    args = ["ppo.total_frames=128", *(f"ppo.{k}={v}" for k, v in TINY.items())]
    args += ["env.kwargs.max_num_frames_per_episode=200", "ppo.eval_every=0"]
    out = navlab_rl(artifacts[1], run, "ppo.learn=false", *args)
    assert out.returncode == 0, out.stderr[-2000:]
    ckpt = torch.load(run / LAST_CHECKPOINT, weights_only=True)
    # The policy layer is zero (equal logits: every Pong action has probability 1/6), and
    # stays so: no gradient step was taken.
    assert not ckpt["policy"]["module.0.module.weight"].any()
    assert not ckpt["policy"]["module.0.module.bias"].any()
    assert not ckpt["optimizer"]["state"]
    assert json.loads((run / "manifest.json").read_text())["outputs"]["gradient_steps"] == 0
    rows = _metrics(run)
    assert [r["train/loss_objective"] for r in rows] == ["", ""]
    assert sum(int(r["train/episodes"]) for r in rows) >= 2  # games are played and counted
    refused = navlab_rl(artifacts[1], tmp_path / "e", "ppo.learn=false", "ppo.eval_every=64")
    assert refused.returncode == 2 and "set ppo.eval_every=0" in refused.stderr


# 2 workers with 1 Pong env each; 3 iterations of 64 frames (32 steps per env).
WORKERS = [
    "ppo.collector_workers=2",
    "ppo.total_frames=192",
    *(f"ppo.{k}={v}" for k, v in TINY.items()),
    "env.kwargs.max_num_frames_per_episode=200",
]


@pytest.fixture(scope="module")
def multi_sync_run(artifacts, tmp_path_factory):
    run = tmp_path_factory.mktemp("multi_sync") / "run"
    out = navlab_rl(artifacts[1], run, "ppo.collector=multi_sync", *WORKERS)
    assert out.returncode == 0, out.stderr[-2000:]
    return run


def _metrics(run: Path) -> list[dict[str, str]]:
    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_navlab_rl_collects_in_worker_processes_with_multi_sync(multi_sync_run):
    rows = _metrics(multi_sync_run)
    assert [int(r["frames"]) for r in rows] == [64, 128, 192]
    for r in rows:
        for key in ("train/loss_objective", "train/loss_critic", "train/loss_entropy"):
            assert math.isfinite(float(r[key])), (key, r)
    # 96 steps per env, games of at most 50 steps: each worker's env ends at least one.
    assert sum(int(r["train/episodes"]) for r in rows) >= 2
    sizes = json.loads((multi_sync_run / "manifest.json").read_text())["outputs"]
    assert (sizes["workers"], sizes["envs_per_worker"], sizes["frames"]) == (2, 1, 192)
    ckpt = torch.load(multi_sync_run / LAST_CHECKPOINT, weights_only=True)
    assert [int(s["step"]) for s in ckpt["optimizer"]["state"].values()] == [3 * 2 * 2] * 4


def test_ray_actors_train_exactly_what_multi_sync_workers_train(
    artifacts, multi_sync_run, tmp_path
):
    # The same split over 2 Ray actors on a local Ray instance: the actors seed their games and
    # action samples as the worker processes do and act on the weights sent after each update,
    # so the run is the multi_sync run, weight for weight and row for row (clocks apart). (Without
    # the weights sent, through Ray's object store, the runs part after the first update.)
    run = tmp_path / "run"
    out = navlab_rl(artifacts[1], run, "ppo.collector=ray", *WORKERS)
    assert out.returncode == 0, out.stderr[-2000:]
    clocks = ("wall_s", "train/fps")
    rows = [
        [{k: v for k, v in r.items() if k not in clocks} for r in _metrics(d)]
        for d in (run, multi_sync_run)
    ]
    assert rows[0] == rows[1]
    final = [torch.load(d / LAST_CHECKPOINT, weights_only=True) for d in (run, multi_sync_run)]
    for part in ("policy", "value"):
        for key, tensor in final[0][part].items():
            assert torch.equal(tensor, final[1][part][key]), (part, key)


def test_encoder_input_shape_mismatch_fails_before_training(artifacts, tmp_path):
    run = tmp_path / "run"
    out = navlab_rl(artifacts[4], run, "ppo.total_frames=64", "ppo.frames_per_batch=64")
    assert out.returncode == 2, out.stderr[-2000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("navlab-rl: error: ")
    assert "(4, 84, 84)" in lines[0] and "(1, 84, 84)" in lines[0]
    assert not (run / "metrics.csv").exists()
    assert not (run / LAST_CHECKPOINT).exists()


@pytest.mark.parametrize(
    ("artifact", "message", "process"),
    [
        # The installed script in a real process: the one line is all of its stderr.
        (None, "required, e.g. encoder.artifact=path/to/encoder.pt", True),
        ("missing.pt", "no encoder artifact at missing.pt", False),
    ],
    ids=["process", "in_process"],
)
def test_missing_artifact_is_one_line(tmp_path, artifact, message, process):
    out = navlab_rl(artifact, tmp_path / "run", process=process)
    assert out.returncode == 2
    assert out.stderr.strip() == f"navlab-rl: error: encoder.artifact: {message}"
