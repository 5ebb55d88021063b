"""FrozenEncoder: stacked frozen embeddings of an env's pixels."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from navlab.encoders import NatureCNN, save_encoder, to_float_image
from navlab.rl import BatchedAtariEnv
from navlab.rl.frozen_encoder import FrozenEncoder

SHORT = {"max_num_frames_per_episode": 200}  # Pong episodes of 50 steps


class MeanPixel(nn.Module):
    """Embeds a frame as (mean, -2 * mean) of its pixels in [0, 1]."""

    in_channels = 1
    input_size = 84

    def __init__(self) -> None:
        super().__init__()
        self.scale = nn.Parameter(torch.tensor([1.0, -2.0]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.mean((1, 2, 3))[:, None] * self.scale


def _mean_embedding(pixels: torch.Tensor) -> torch.Tensor:
    """(..., 1, 84, 84) uint8 -> (..., 2), MeanPixel computed independently in float64."""
    m = pixels.double().mean((-3, -2, -1)) / 255.0
    return torch.stack([m, -2 * m], dim=-1)


def _pong(**kw) -> BatchedAtariEnv:
    return BatchedAtariEnv("Pong", num_envs=2, **SHORT, **kw)


def _rollout(env, steps: int, seed: int = 0) -> TensorDict:
    rng = np.random.default_rng(seed)
    actions = iter(torch.from_numpy(rng.integers(0, 6, (steps, 2))))

    def policy(td):
        return td.set("action", next(actions))

    return env.rollout(steps, policy, break_when_any_done=False)


def test_stack_matches_hand_computed_expectation():
    k = 3
    env = TransformedEnv(_pong(), FrozenEncoder(MeanPixel(), num_stack=k, keep_pixels=True))
    td = _rollout(env, 120)
    done = td["next", "done"][..., 0]
    assert done.any(dim=1).all()  # both envs cross an episode boundary
    for e in range(2):
        stack = [_mean_embedding(td["pixels"][e, 0])] * k
        for t in range(120):
            assert torch.allclose(td["embedding"][e, t].double(), torch.cat(stack), atol=1e-6)
            stack = [*stack[1:], _mean_embedding(td["next", "pixels"][e, t])]
            assert torch.allclose(
                td["next", "embedding"][e, t].double(), torch.cat(stack), atol=1e-6
            )
            if done[e, t] and t + 1 < 120:
                stack = [_mean_embedding(td["pixels"][e, t + 1])] * k  # the new episode
    check_env_specs(env)


def test_reset_refills_only_the_envs_being_reset():
    env = TransformedEnv(_pong(), FrozenEncoder(MeanPixel(), num_stack=3, keep_pixels=True))
    td = env.reset()
    for _ in range(4):
        td = step_mdp(env.step(env.rand_action(td)))
    before = td["embedding"].clone()
    td.set("_reset", torch.tensor([[True], [False]]))
    td = env.reset(td)
    first = _mean_embedding(td["pixels"][0]).float()
    assert torch.allclose(td["embedding"][0], torch.cat([first] * 3), atol=1e-6)
    assert torch.equal(td["embedding"][1], before[1])
    nxt = env.step(env.rand_action(td))["next"]
    expected = torch.cat([before[1, 2:], _mean_embedding(nxt["pixels"][1]).float()])
    assert torch.allclose(nxt["embedding"][1], expected, atol=1e-6)  # env 1's stack went on
    assert torch.allclose(nxt["embedding"][0, :4], torch.cat([first] * 2), atol=1e-6)


def test_extra_keys_follow_the_stack():
    transform = FrozenEncoder(MeanPixel(), num_stack=2, extra_keys=("step_count",))
    env = TransformedEnv(_pong(), Compose(StepCounter(), transform))
    assert env.observation_spec["embedding"].shape == (2, 2 * 2 + 1)
    td = _rollout(env, 60)
    assert torch.equal(td["next", "embedding"][..., -1], td["next", "step_count"][..., 0].float())
    assert td["next", "embedding"][0, 60 - 1, -1] == 60 - 50  # restarted after step 49's done
    check_env_specs(env)


def test_frame_shape_mismatch_fails_at_construction():
    with pytest.raises(ValueError) as info:
        TransformedEnv(_pong(frame_stack=4), FrozenEncoder(NatureCNN(in_channels=1)))
    assert str(info.value) == (
        "FrozenEncoder: encoder expects (1, 84, 84) frames, env gives pixels of shape (4, 84, 84)"
    )
    with pytest.raises(KeyError, match="no observation \\['odometry'\\]"):
        TransformedEnv(_pong(), FrozenEncoder(MeanPixel(), extra_keys=("odometry",)))


def test_encoder_is_frozen_and_embeddings_can_train_a_policy():
    encoder = NatureCNN(in_channels=1, embedding_dim=16)
    encoder.train()
    weights = {k: v.clone() for k, v in encoder.state_dict().items()}
    env = TransformedEnv(_pong(), FrozenEncoder(encoder, num_stack=4))
    env.train()
    assert not encoder.training
    assert not any(p.requires_grad for p in encoder.parameters())
    td = _rollout(env, 30)
    assert "pixels" not in td and "pixels" not in td["next"]
    assert td["next", "embedding"].shape == (2, 30, 64)
    head = nn.Linear(64, 1)
    head(td["next", "embedding"]).sum().backward()  # not an inference tensor
    assert head.weight.grad is not None
    for k, v in encoder.state_dict().items():
        assert torch.equal(v, weights[k]), k


def test_artifact_path_gives_the_same_embeddings(tmp_path):
    encoder = NatureCNN(in_channels=1, embedding_dim=8).eval()
    path = save_encoder(
        tmp_path / "enc.pt",
        encoder,
        {"_target_": "navlab.encoders.NatureCNN", "in_channels": 1, "embedding_dim": 8},
    )
    env = TransformedEnv(_pong(), FrozenEncoder(path, num_stack=1, keep_pixels=True))
    td = env.reset()
    with torch.no_grad():
        expected = encoder(to_float_image(td["pixels"]))
    assert torch.allclose(td["embedding"], expected, atol=1e-5)
