"""The ``policy`` play agent: a tiny navlab-rl run directory built here, recorded with ALE."""

from __future__ import annotations

import json
import logging
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import run_cli
from omegaconf import OmegaConf
from torch import nn
from torchrl.envs import TransformedEnv

from navlab.encoders import NatureCNN, load_encoder, save_encoder
from navlab.envs.atari import record_play
from navlab.rl import FrozenEncoder, make_env
from navlab.rl.policy import PolicyAgent, load_policy
from navlab.rl.ppo import LAST_CHECKPOINT, make_heads, save_checkpoint
from navlab.storage import FrameDataset
from navlab.storage.atomic import sha256_file

NAMES = ["NOOP", "FIRE", "RIGHT", "LEFT", "RIGHTFIRE", "LEFTFIRE"]  # SpaceInvaders' minimal set


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def make_run(
    root: Path,
    *,
    game: str = "SpaceInvaders",
    frame_stack: int = 1,
    embedding_stack: int = 2,
    head: Callable[[nn.Linear], None] | None = None,
    seed: int = 0,
) -> Path:
    """Writes a navlab-rl run directory: encoder artifact, config.yaml, checkpoints/last.pt.

    ``head`` sets the policy layer's weights (default: standard normal, a policy that depends
    on the frames).
    """
    torch.manual_seed(seed)
    kwargs = {"in_channels": frame_stack, "embedding_dim": 16}
    config = {"_target_": "navlab.encoders.NatureCNN", **kwargs}
    artifact = save_encoder(root / "encoder.pt", NatureCNN(**kwargs), config)
    env = TransformedEnv(
        make_env(game, num_envs=1, frame_stack=frame_stack),
        FrozenEncoder(artifact, num_stack=embedding_stack),
    )
    actor, value = make_heads(env)
    env.close()
    linear = actor.module[0].module
    with torch.no_grad():
        (head or (lambda layer: layer.weight.normal_()))(linear)
    run = root / "run"
    optim = torch.optim.Adam(actor.parameters())
    save_checkpoint(run / LAST_CHECKPOINT, actor, value, optim, frames=1000, iteration=1)
    cfg = {
        "encoder": {"artifact": str(artifact), "device": "cpu"},
        "env": {"game": game, "frame_stack": frame_stack, "embedding_stack": embedding_stack},
    }
    OmegaConf.save(OmegaConf.create(cfg), run / "config.yaml")
    return run


def favour(action: int) -> Callable[[nn.Linear], None]:
    """A head that ignores the frames and gives ``action`` a logit 50 above the others."""

    def set_head(layer: nn.Linear) -> None:
        layer.weight.zero_()
        layer.bias.zero_()
        layer.bias[action] = 50.0

    return set_head


def record(root: Path, run: Path, num_frames: int, **kwargs) -> FrameDataset:
    kwargs = {"num_envs": 2, "shard_size": 128, "progress": False, **kwargs}
    record_play("SpaceInvaders", root, num_frames=num_frames, agent="policy", policy=run, **kwargs)
    return FrameDataset(root, verify=True)


def test_recorded_actions_follow_the_policy(tmp_path: Path) -> None:
    run = make_run(tmp_path, head=favour(2))
    ds = record(tmp_path / "data", run, 400)
    actions = ds.column("action")
    # Besides epsilon = 0.05 uniform actions, every action is the favoured one:
    # P(another action) = 0.05 * 5/6, about 17 of 400.
    others = int((actions != 2).sum())
    assert 4 <= others <= 35 and set(np.unique(actions)) <= set(range(6))
    meta = ds.manifest["meta"]
    assert meta["agent"] == "policy"
    assert meta["policy"] == {
        "checkpoint_sha256": sha256_file(run / LAST_CHECKPOINT),
        "encoder_sha256": sha256_file(tmp_path / "encoder.pt"),
        "epsilon": 0.05,
    }
    assert meta["policy_run"]["run_dir"] == str(run.resolve())
    assert (meta["policy_run"]["game"], meta["policy_run"]["frames"]) == ("SpaceInvaders", 1000)
    # Without epsilon the favoured action is all there is.
    agent = PolicyAgent(NAMES, 2, np.random.default_rng(0), policy=run, epsilon=0.0)
    frames = np.random.default_rng(1).integers(0, 256, (50, 2, 84, 84), dtype=np.uint8)
    starts = np.zeros(2, dtype=bool)
    assert all((agent.act(f, starts) == 2).all() for f in frames)


def test_same_seed_same_recording(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    a = record(tmp_path / "a", run, 300, seed=5)
    b = record(tmp_path / "b", run, 300, seed=5)
    assert a.content_hash == b.content_hash
    # The frame-dependent policy is not stuck on one action.
    assert len(np.unique(a.column("action"))) > 1
    frames = np.random.default_rng(1).integers(0, 256, (40, 2, 84, 84), dtype=np.uint8)
    starts = np.arange(40) % 15 == 0

    def play(seed: int) -> np.ndarray:
        agent = PolicyAgent(NAMES, 2, np.random.default_rng(seed), policy=run)
        return np.stack([agent.act(f, np.full(2, s)) for f, s in zip(frames, starts, strict=True)])

    np.testing.assert_array_equal(play(0), play(0))
    assert (play(0) != play(1)).any()


def _reference_logits(
    run: Path, frames: np.ndarray, starts: np.ndarray, frame_stack: int, k: int
) -> np.ndarray:
    """Log-probabilities (T, N, A) from the run's files, both stacks kept by hand in float64.

    Args:
        frames: (T, N, 84, 84) uint8, each env's frame per step.
        starts: (T, N) bool, the frame starts an episode.
    """
    cfg = OmegaConf.load(run / "config.yaml")
    encoder = load_encoder(cfg.encoder.artifact).double()
    policy = torch.load(run / LAST_CHECKPOINT, weights_only=True)["policy"]
    weight, bias = policy["module.0.module.weight"].double(), policy["module.0.module.bias"]
    out = []
    pixels: list[list[np.ndarray]] = [[] for _ in frames[0]]
    embeddings: list[list[torch.Tensor]] = [[] for _ in frames[0]]
    for step, start in zip(frames, starts, strict=True):
        row = []
        for e, (frame, new) in enumerate(zip(step, start, strict=True)):
            if new:  # ale-py's stack: zeros before the first frame
                pixels[e] = [np.zeros_like(frame)] * (frame_stack - 1)
            pixels[e] = [*pixels[e], frame][-frame_stack:]
            x = torch.from_numpy(np.stack(pixels[e])[None]).double() / 255.0
            z = encoder(x)[0]
            embeddings[e] = [z] * k if new else [*embeddings[e], z][-k:]
            row.append((weight @ torch.cat(embeddings[e]) + bias.double()).log_softmax(-1))
        out.append(torch.stack(row))
    return torch.stack(out).detach().numpy()


def test_stacks_restart_at_episode_starts(tmp_path: Path) -> None:
    frame_stack, k, steps = 2, 3, 9
    run = make_run(tmp_path, frame_stack=frame_stack, embedding_stack=k)
    frames = np.random.default_rng(2).integers(0, 256, (steps, 2, 84, 84), dtype=np.uint8)
    starts = np.zeros((steps, 2), dtype=bool)
    starts[0] = True
    starts[4, 0] = True  # env 0 starts a new episode mid-way; env 1 plays on
    agent = PolicyAgent(NAMES, 2, np.random.default_rng(0), policy=run)
    got = [agent.log_probs(f, s).numpy() for f, s in zip(frames, starts, strict=True)]
    expected = _reference_logits(run, frames, starts, frame_stack, k)
    np.testing.assert_allclose(np.stack(got), expected, rtol=1e-4, atol=1e-4)
    # The restart matters: without it env 0's policy differs for as long as its embedding
    # stack holds z_4 (steps 4..6; z_4 itself saw frame 3 instead of zeros), then agrees.
    no_restart = starts.copy()
    no_restart[4, 0] = False
    unreset = _reference_logits(run, frames, no_restart, frame_stack, k)
    np.testing.assert_allclose(unreset[:, 1], expected[:, 1])
    assert np.abs(unreset[4:7, 0] - expected[4:7, 0]).max(-1).min() > 1e-2
    np.testing.assert_allclose(unreset[7:, 0], expected[7:, 0])


def test_policy_of_another_game_is_refused_or_warned(tmp_path: Path, caplog) -> None:
    breakout = make_run(tmp_path / "breakout", game="Breakout")  # 4 actions
    with pytest.raises(ValueError, match="trained on Breakout with 4 actions.*has 6"):
        record(tmp_path / "a", breakout, 10)
    assert not (tmp_path / "a" / "manifest.json").exists()
    # Same action count, another game: it plays, with a warning.
    pong = make_run(tmp_path / "pong", game="Pong")
    with caplog.at_level(logging.WARNING, logger="navlab.envs.atari.record"):
        assert len(record(tmp_path / "b", pong, 10)) == 10
    assert "trained on Pong plays SpaceInvaders" in caplog.text


def test_resume_with_another_policy_is_refused(tmp_path: Path) -> None:
    first, second = make_run(tmp_path / "a"), make_run(tmp_path / "b", head=favour(1))
    record(tmp_path / "data", first, 100)
    assert len(record(tmp_path / "data", first, 200)) == 200
    with pytest.raises(ValueError, match="cannot resume.*policy="):
        record(tmp_path / "data", second, 300)
    with pytest.raises(ValueError, match="cannot resume.*'epsilon': 0.05"):
        record(tmp_path / "data", first, 300, policy_epsilon=0.1)


def test_bad_run_directories_are_named(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    config = OmegaConf.load(run / "config.yaml")
    with pytest.raises(FileNotFoundError, match="no navlab-rl run directory or checkpoint at"):
        load_policy(tmp_path / "nowhere")
    # An end-to-end run (no frozen encoder) is not supported.
    e2e = tmp_path / "e2e"
    (e2e / LAST_CHECKPOINT).parent.mkdir(parents=True)
    (e2e / LAST_CHECKPOINT).write_bytes((run / LAST_CHECKPOINT).read_bytes())
    OmegaConf.save({"env": config.env, "encoder": {"device": "cpu"}}, e2e / "config.yaml")
    with pytest.raises(ValueError, match=f"run {e2e} has no encoder.artifact.*frozen encoder"):
        load_policy(e2e)
    OmegaConf.save(OmegaConf.merge(config, {"env": {"game": "CartPole-v1"}}), run / "config.yaml")
    with pytest.raises(ValueError, match="env.game 'CartPole-v1' is not an ALE game"):
        load_policy(run)
    # A head that does not fit the config's embedding stack.
    OmegaConf.save(OmegaConf.merge(config, {"env": {"embedding_stack": 3}}), run / "config.yaml")
    with pytest.raises(ValueError, match="does not fit SpaceInvaders's 6 actions over 48"):
        load_policy(run / LAST_CHECKPOINT)  # a checkpoint path finds its run too
    OmegaConf.save(config, run / "config.yaml")
    # The encoder artifact was rewritten after the run trained on it.
    (run / "manifest.json").write_text(json.dumps({"inputs": {"encoder": "0" * 64}}))
    with pytest.raises(ValueError, match="encoder.pt changed since run"):
        load_policy(run)
    (run / "manifest.json").unlink()
    with pytest.raises(ValueError, match="epsilon: expected a probability"):
        PolicyAgent(NAMES, 2, np.random.default_rng(0), policy=run, epsilon=1.5)
    (run / LAST_CHECKPOINT).unlink()
    with pytest.raises(FileNotFoundError, match="has no checkpoint checkpoints/last.pt"):
        load_policy(run)


def navlab_data(tmp_path: Path, *overrides: str) -> subprocess.CompletedProcess:
    return run_cli(
        "navlab-data",
        f"paths.data_dir={tmp_path / 'data'}",
        f"hydra.run.dir={tmp_path / 'log'}",
        "data.games=[SpaceInvaders]",
        "data.num_envs=2",
        "data.shard_size=200",
        *overrides,
    )


def test_navlab_data_records_with_a_policy(tmp_path: Path) -> None:
    run = make_run(tmp_path)
    out = navlab_data(
        tmp_path, "data.agent=policy", f"data.policy={run}", "data.frames_per_game=300"
    )
    assert out.returncode == 0, out.stderr[-2000:]
    ds = FrameDataset(tmp_path / "data" / "atari_play" / "SpaceInvaders")
    assert len(ds) == 300
    assert ds.manifest["meta"]["policy"]["checkpoint_sha256"] == sha256_file(run / LAST_CHECKPOINT)
    manifest = json.loads((tmp_path / "log" / "manifest.json").read_text())
    assert manifest["config"]["data"]["policy"] == str(run)
