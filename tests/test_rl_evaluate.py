import json

import pytest
import torch
from torchrl.envs import TransformedEnv

from navlab.encoders import NatureCNN
from navlab.rl import FrozenEncoder, make_env
from navlab.rl.evaluate import evaluate_checkpoint, evaluate_policy
from navlab.rl.ppo import make_heads, save_checkpoint


def _env():
    torch.manual_seed(0)
    encoder = NatureCNN(in_channels=1, embedding_dim=8).eval()
    # A 200-emulator-frame cap ends every Pong game within 50 steps.
    base = make_env("Pong", num_envs=2, seed=3, max_num_frames_per_episode=200)
    return TransformedEnv(base, FrozenEncoder(encoder))


def test_checkpoint_evaluation_is_deterministic_and_written(tmp_path):
    env = _env()
    actor, value = make_heads(env)
    with torch.no_grad():
        actor.module[0].module.weight.normal_()  # a policy with a preference
    ckpt = tmp_path / "last.pt"
    save_checkpoint(ckpt, actor, value, torch.optim.Adam(actor.parameters()), 1234, 5)
    first = evaluate_checkpoint(ckpt, env, tmp_path / "eval.json", episodes=3)
    again = evaluate_checkpoint(ckpt, _env(), tmp_path / "eval2.json", episodes=3)
    assert first["returns"] == again["returns"] and len(first["returns"]) == 3
    assert json.loads((tmp_path / "eval.json").read_text()) == first
    assert first["frames"] == 1234 and first["mean"] == pytest.approx(sum(first["returns"]) / 3)
    # Pong scores lie in [-21, 21]; a 200-frame game ends long before either side gets far.
    assert all(-21 <= r <= 21 for r in first["returns"])


def test_bad_episode_count_is_named():
    env = _env()
    actor, _ = make_heads(env)
    with pytest.raises(ValueError, match="episodes"):
        evaluate_policy(env, actor, episodes=0)
