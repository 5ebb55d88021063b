"""encoder=e2e: the end-to-end baseline's trunk, its training, and navlab-rl end to end."""

import csv
import json

import pytest
import torch
from conftest import run_cli
from tensordict import TensorDict
from torchrl.objectives import ClipPPOLoss

from navlab.encoders import to_float_image
from navlab.rl import StackedEncoder, make_env, make_heads
from navlab.rl.evaluate import evaluate_checkpoint, evaluate_policy
from navlab.rl.ppo import LAST_CHECKPOINT, PPOConfig, train_ppo

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cnn(in_channels: int, dim: int = 8) -> dict:
    return {
        "_target_": "navlab.encoders.NatureCNN",
        "in_channels": in_channels,
        "embedding_dim": dim,
        "input_size": 84,
        "layout": "nature",
    }


def test_each_observation_of_the_stack_is_embedded_oldest_first():
    torch.manual_seed(0)
    trunk = StackedEncoder(_cnn(2), num_stack=3)  # observations of 2 frames, 3 of them
    assert trunk.frames_needed == 4
    pixels = torch.randint(0, 256, (5, 4, 84, 84), dtype=torch.uint8)
    out = trunk(pixels)
    assert out.shape == (5, 3 * 8)
    for i in range(3):  # observation i is frames i, i + 1
        expected = trunk.encoder(to_float_image(pixels[:, i : i + 2]))
        torch.testing.assert_close(out[:, 8 * i : 8 * (i + 1)], expected)
    # Leading batch dims (B, T) are kept.
    assert trunk(pixels.reshape(5, 1, 4, 84, 84)).shape == (5, 1, 24)
    with pytest.raises(
        ValueError, match=r"expected 4 stacked frames of 1 channel\(s\) \(3 observations of 2\)"
    ):
        trunk(pixels[:, :3])


def test_colour_frames_are_windows_of_three_channels_and_extras_follow():
    torch.manual_seed(0)
    trunk = StackedEncoder(_cnn(3), num_stack=2, channels_per_frame=3, extra_keys=("odometry",))
    assert trunk.frames_needed == 2  # one colour frame per observation
    pixels = torch.randint(0, 256, (4, 6, 84, 84), dtype=torch.uint8)
    odometry = torch.randn(4, 2)
    out = trunk(pixels, odometry)
    assert out.shape == (4, 2 * 8 + 2)
    for i in range(2):  # observation i is channels 3i .. 3i + 2
        expected = trunk.encoder(to_float_image(pixels[:, 3 * i : 3 * i + 3]))
        torch.testing.assert_close(out[:, 8 * i : 8 * (i + 1)], expected)
    torch.testing.assert_close(out[:, -2:], odometry)
    assert StackedEncoder.from_config(trunk.config).config == trunk.config
    with pytest.raises(ValueError, match=r"expected the extra inputs \['odometry'\], got 0"):
        trunk(pixels)
    with pytest.raises(ValueError, match="4 input channels are not whole frames of 3"):
        StackedEncoder(_cnn(4), num_stack=1, channels_per_frame=3)


def _pong(trunk: StackedEncoder, seed: int = 0):
    # A 200-emulator-frame cap ends every Pong game within 50 steps.
    return make_env(
        "Pong",
        num_envs=2,
        seed=seed,
        frame_stack=trunk.frames_needed,
        max_num_frames_per_episode=200,
    )


def test_value_loss_trains_the_shared_trunk_and_the_optimiser_sees_each_parameter_once():
    torch.manual_seed(0)
    trunk = StackedEncoder(_cnn(1), num_stack=4)
    actor, value = make_heads(_pong(trunk), trunk=trunk)
    loss = ClipPPOLoss(actor, value)
    unique = {id(p) for p in [*actor.parameters(), *value.parameters()]}
    assert len(list(loss.parameters())) == len(unique) == len(list(trunk.parameters())) + 4
    n = 6
    batch = TensorDict(
        {
            "pixels": torch.randint(0, 256, (n, 4, 84, 84), dtype=torch.uint8),
            "action": torch.randint(0, 6, (n,)),
            "action_log_prob": torch.zeros(n),
            "advantage": torch.randn(n, 1),
            "value_target": torch.randn(n, 1),
            "state_value": torch.zeros(n, 1),
        },
        [n],
    )
    # The stored batch has no embedding: the value head reads the one the actor computed.
    loss(batch)["loss_critic"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in trunk.parameters())


def test_e2e_updates_train_the_encoder_and_its_checkpoint_evaluates(tmp_path):
    torch.manual_seed(0)
    trunk = StackedEncoder(_cnn(1), num_stack=4)
    before = {k: v.clone() for k, v in trunk.state_dict().items()}
    cfg = PPOConfig(total_frames=128, frames_per_batch=64, minibatch_size=32, epochs=2)
    summary = train_ppo(_pong(trunk), cfg, tmp_path, trunk=trunk)
    assert summary["frames"] == 128
    for k, v in trunk.state_dict().items():
        assert not torch.equal(v, before[k]), k
    state = torch.load(tmp_path / LAST_CHECKPOINT, weights_only=True)
    assert state["e2e"] == {
        "encoder": _cnn(1),
        "num_stack": 4,
        "channels_per_frame": 1,
        "extra_keys": [],
    }
    # The checkpoint alone rebuilds the trained policy: same games as the live actor.
    result = evaluate_checkpoint(
        tmp_path / LAST_CHECKPOINT, _pong(trunk, seed=7), tmp_path / "eval.json", episodes=2
    )
    actor, _ = make_heads(_pong(trunk), trunk=trunk)
    actor.load_state_dict(state["policy"])
    assert result["returns"] == evaluate_policy(_pong(trunk, seed=7), actor, episodes=2)


def test_navlab_rl_e2e_runs_end_to_end(tmp_path):
    run = tmp_path / "run"
    overrides = (
        "encoder=e2e",
        "encoder.arch.embedding_dim=16",
        f"hydra.run.dir={run}",
        "env.game=Pong",
        "env.num_envs=2",
        "env.kwargs.max_num_frames_per_episode=200",
        "ppo.total_frames=128",
        "ppo.frames_per_batch=64",
        "ppo.minibatch_size=32",
        "ppo.epochs=2",
        "ppo.eval_every=128",
        "ppo.eval_episodes=2",
        "ppo.eval_max_steps=60",
    )
    out = run_cli("navlab-rl", *overrides)
    assert out.returncode == 0, out.stderr[-2000:]
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["frames"]) for r in rows] == [64, 128]
    assert all(float(r["wall_s"]) > 0 for r in rows)
    assert rows[-1]["eval/episodes"] == "2"
    ckpt = torch.load(run / LAST_CHECKPOINT, weights_only=True)
    # One encoder of the env's frame_stack (1) channels over 4 observations: 4 stacked frames.
    assert ckpt["e2e"]["encoder"]["in_channels"] == 1 and ckpt["e2e"]["num_stack"] == 4
    assert ckpt["policy"]["module.0.module.1.module.weight"].shape == (6, 4 * 16)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["inputs"] == {}
    assert manifest["config"]["encoder"]["mode"] == "e2e"
    # re-run as a sweep job (resume=auto): the finished run is found and nothing is redone
    written = (run / "metrics.csv").stat().st_mtime_ns
    again = run_cli("navlab-rl", *overrides, "resume=auto")
    assert again.returncode == 0 and f"finished already: {run}" in again.stdout, again.stderr
    assert (run / "metrics.csv").stat().st_mtime_ns == written


def test_navlab_rl_reaches_a_gymnasium_pixel_env(tmp_path):
    run = tmp_path / "run"
    out = run_cli(
        "navlab-rl",
        "env=catch",
        "encoder=e2e",
        "encoder.arch.embedding_dim=8",
        "env.num_envs=2",
        "env.kwargs.num_balls=2",
        f"hydra.run.dir={run}",
        "ppo.total_frames=64",
        "ppo.frames_per_batch=32",
        "ppo.minibatch_size=16",
        "ppo.epochs=1",
        "ppo.eval_every=0",
    )
    assert out.returncode == 0, out.stderr[-2000:]
    with open(run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    # Two balls of 6 steps each: every env ends a game each 12 steps, with a return in [-2, 2].
    assert int(rows[-1]["train/episodes"]) > 0
    assert -2.0 <= float(rows[-1]["train/episode_reward"]) <= 2.0
    ckpt = torch.load(run / LAST_CHECKPOINT, weights_only=True)
    assert ckpt["policy"]["module.0.module.1.module.weight"].shape == (3, 8)  # 3 actions, 1 x 8


@pytest.mark.parametrize("name", ["e2e", "frozen"])
def test_navlab_pretrain_refuses_the_rl_encoder_names(name, tmp_path):
    out = run_cli("navlab-pretrain", f"encoder={name}", f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode != 0
    assert f"Could not find 'encoder/{name}'" in out.stderr
    assert "nature_cnn" in out.stderr  # the options it does take
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["encoder=resnet18"], "encoder=resnet18: navlab-rl takes encoder=frozen"),
        (
            ["encoder=e2e", "encoder.artifact=enc.pt"],
            "encoder.artifact: encoder=e2e trains encoder.arch from scratch; drop it",
        ),
    ],
)
def test_navlab_rl_refuses_other_encoders(overrides, message, tmp_path):
    out = run_cli("navlab-rl", *overrides, f"hydra.run.dir={tmp_path / 'run'}")
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"navlab-rl: error: {message}"), out.stderr
