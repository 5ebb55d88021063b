"""PPO with continuous (Box) actions: the tanh-Gaussian head, learning, reloading, resuming."""

from __future__ import annotations

import csv
import dataclasses
import shutil

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces
from tensordict import TensorDict
from torchrl.data import Bounded, Unbounded
from torchrl.envs import RenameTransform
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import TanhNormal

from navlab.rl import make_env
from navlab.rl.evaluate import evaluate_checkpoint
from navlab.rl.networks import continuous_bounds, make_heads, rebuild_actor
from navlab.rl.policy import load_actor
from navlab.rl.ppo import LAST_CHECKPOINT, METRICS_FILE, PPOConfig, save_checkpoint, train_ppo

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ENV_ID = "navlab_test/Target-v0"
STEPS = 4  # per episode
NUM_ENVS = 8
# Small batches and a high rate: the toy task needs many small updates, not big batches.
CFG = PPOConfig(
    total_frames=4096,
    frames_per_batch=256,
    minibatch_size=64,
    epochs=4,
    lr=1e-2,
    gamma=0.9,
    clip_epsilon=0.2,
    checkpoint_every=2,
)


class TargetEnv(gymnasium.Env):
    """Hit a shown target: a contextual bandit with a known optimum.

    ## Action Space
    ``Box(low, high, (d,), float32)``.

    ## Observation Space
    ``Box(-1, 1, (d,), float32)``: the target t, uniform in [-0.8, 0.8]^d, new every step.

    ## Rewards
    ``-sum |a - a*|`` with a* = mid + half * t, mid and half the centre and half-width of the
    action bounds: 0 at best.

    ## Episode End
    Terminates after ``STEPS`` steps.
    """

    metadata = {"render_modes": [], "render_fps": 1}

    def __init__(self, low=-1.0, high=1.0, render_mode: str | None = None) -> None:
        low = np.asarray(low, dtype=np.float32).reshape(-1)
        high = np.asarray(high, dtype=np.float32).reshape(-1)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = spaces.Box(-1.0, 1.0, low.shape, dtype=np.float32)
        self.mid, self.half = (high + low) / 2, (high - low) / 2
        self.render_mode = render_mode

    def _new_target(self) -> np.ndarray:
        self.target = self.np_random.uniform(-0.8, 0.8, self.mid.shape).astype(np.float32)
        return self.target.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return self._new_target(), {}

    def step(self, action):
        best = self.mid + self.half * self.target
        reward = -float(np.abs(np.asarray(action) - best).sum())
        self.t += 1
        return self._new_target(), reward, self.t >= STEPS, False, {}


if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point=TargetEnv)


def _env(seed: int = 0, **bounds):
    return make_env(ENV_ID, num_envs=NUM_ENVS, seed=seed, **bounds)


def _random_policy_return(episodes: int = 800) -> float:
    """Mean return of uniform actions in the bounds (the spec's rand, a rollout's default)."""
    td = _env(seed=1).rollout(STEPS * episodes // NUM_ENVS, break_when_any_done=False)
    returns = td["next", "episode_reward"][td["next", "episode_done"]]
    assert len(returns) == episodes
    return returns.mean().item()


def _rows(run) -> list[dict[str, str]]:
    with open(run / METRICS_FILE, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run = tmp_path_factory.mktemp("continuous")
    torch.manual_seed(0)
    summary = train_ppo(_env(), CFG, run, in_key="observation", seed=0)
    return run, summary


def _by_hand_log_prob(action, loc, scale, low, high) -> torch.Tensor:
    """log p(action) of tanh(N(loc, scale)) scaled into [low, high], in float64.

    The change of variables a = mid + half * tanh(u): log N(u) - log(1 - tanh(u)^2) -
    log(half), summed over the action's dimensions. All (N, d).
    """
    action, loc, scale = action.double(), loc.double(), scale.double()
    mid, half = (high + low).double() / 2, (high - low).double() / 2
    y = (action - mid) / half
    u = torch.atanh(y)
    normal = -0.5 * ((u - loc) / scale) ** 2 - scale.log() - 0.5 * np.log(2 * np.pi)
    return (normal - torch.log1p(-(y**2)) - half.log()).sum(-1)


def test_continuous_head_samples_in_bounds_with_exact_log_probs():
    low, high = [0.0, -3.0], [2.0, 1.0]
    env = _env(low=low, high=high)
    low_t, high_t = torch.tensor(low), torch.tensor(high)
    torch.manual_seed(0)
    actor, value = make_heads(env, "observation")
    head = actor.module[0].module
    # A state-independent log-std per action dimension, starting at 0 (std 1); the mean's
    # layer starts small and unbiased, so the first policy is centred in the bounds.
    assert torch.equal(head.log_std.detach(), torch.zeros(2))
    assert head.mean.weight.abs().max() < 0.02 and torch.equal(
        head.mean.bias.detach(), torch.zeros(2)
    )
    assert [tuple(p.shape) for p in value.parameters()] == [(1, 2), (1,)]
    with torch.no_grad():
        head.mean.weight.copy_(torch.tensor([[2.0, -1.0], [0.5, 1.5]]))
        head.mean.bias.copy_(torch.tensor([0.3, -0.2]))
        head.log_std.copy_(torch.tensor([-0.5, 0.3]))
    obs = torch.rand(4000, 2) * 1.6 - 0.8
    td = TensorDict({"observation": obs}, batch_size=[4000])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        out = actor(td.clone())
    action = out["action"]
    assert ((action >= low_t) & (action <= high_t)).all()
    # Not collapsed onto one value: the samples cover most of each range.
    assert ((action.amax(0) - action.amin(0)) > 0.7 * (high_t - low_t)).all()
    loc = obs @ head.mean.weight.T + head.mean.bias
    scale = head.log_std.exp().expand_as(loc)
    assert torch.allclose(out["loc"], loc) and torch.allclose(out["scale"], scale)
    expected = _by_hand_log_prob(action, loc, scale, low_t, high_t)
    torch.testing.assert_close(out["action_log_prob"].double(), expected, atol=2e-3, rtol=1e-4)
    # What ClipPPOLoss recomputes from the stored action is what the actor stored.
    with torch.no_grad():
        rescored = actor.get_dist(out).log_prob(action)
    torch.testing.assert_close(rescored, out["action_log_prob"])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        mode = actor(td.clone())["action"]
    mid, half = (high_t + low_t) / 2, (high_t - low_t) / 2
    torch.testing.assert_close(mode, mid + half * torch.tanh(loc))


def test_saturated_samples_are_scored_as_the_loss_rescores_them():
    """A pre-tanh mean of 8: float32 tanh keeps few digits, so atanh(action) is not the draw.

    TorchRL's TanhNormal stores the draw's exact log-prob, which then disagrees with the
    loss's rescoring by nats for most samples; the head's distribution stores the rescoring.
    """
    env = _env()
    actor, _ = make_heads(env, "observation")
    with torch.no_grad():
        actor.module[0].module.mean.bias.fill_(8.0)
    td = TensorDict({"observation": torch.zeros(2000, 1)}, batch_size=[2000])
    torch.manual_seed(1)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        out = actor(td.clone())
        rescored = actor.get_dist(out).log_prob(out["action"])
        plain = TanhNormal(out["loc"], out["scale"])
        draw, draw_log_prob = plain.sample_and_log_prob()
        plain_rescored = plain.log_prob(draw)
    assert torch.equal(rescored, out["action_log_prob"])
    assert ((draw_log_prob - plain_rescored).abs() > 0.1).float().mean() > 0.5


def test_continuous_bounds_refuse_unbounded_or_matrix_actions():
    with pytest.raises(ValueError, match="needs finite bounds.*got UnboundedContinuous"):
        continuous_bounds(Unbounded(shape=(4, 2)), 1)
    with pytest.raises(ValueError, match=r"one action vector per env.*\(4, 2, 2\)"):
        continuous_bounds(Bounded(-1.0, 1.0, shape=(4, 2, 2)), 1)
    low = torch.tensor([[-1.0], [-2.0]])
    with pytest.raises(ValueError, match="bounds differ between the envs"):
        continuous_bounds(Bounded(low, 1.0, shape=(2, 1)), 1)
    spec = Bounded(torch.tensor([[-1.0, 0.0]] * 3), torch.tensor([[1.0, 5.0]] * 3), shape=(3, 2))
    low, high = continuous_bounds(spec, 1)
    assert low.tolist() == [-1.0, 0.0] and high.tolist() == [1.0, 5.0]


def test_ppo_learns_to_hit_the_target(trained):
    run, summary = trained
    rows = _rows(run)
    assert len(rows) == 16 and summary["frames"] == 4096
    for r in rows:
        for key in ("train/loss_objective", "train/loss_critic", "train/loss_entropy"):
            assert np.isfinite(float(r[key])), (key, r)
    rewards = [float(r["train/episode_reward"]) for r in rows]
    random_return = _random_policy_return()
    # A uniform action u in [-1, 1] misses a target t by E|u - t| = (1 + t^2) / 2 on average,
    # (1 + 0.8^2 / 3) / 2 over t uniform in [-0.8, 0.8]: 0.607 a step.
    assert random_return == pytest.approx(-STEPS * (1 + 0.8**2 / 3) / 2, abs=0.15)
    first, last = np.mean(rewards[:2]), np.mean(rewards[-4:])
    assert first < random_return + 0.5  # the untrained policy plays about randomly
    # Seeds 0-2 ended near -0.3 (tried with lr 1e-2); this asks for well under half the miss.
    assert last > random_return + 1.2, (random_return, rewards)
    ckpt = torch.load(run / LAST_CHECKPOINT, weights_only=True)
    assert ckpt["action_space"] == {"type": "continuous", "low": [-1.0], "high": [1.0]}
    assert ckpt["in_key"] == "observation"
    assert ckpt["policy"]["module.0.module.log_std"].item() < -0.5  # the policy got surer


def test_checkpoint_reloads_and_acts_with_its_mean(trained, tmp_path):
    run, _ = trained
    env = _env(seed=5)
    actor = load_actor(run, env)
    assert not any(p.requires_grad for p in actor.parameters())
    policy = torch.load(run / LAST_CHECKPOINT, weights_only=True)["policy"]
    weight, bias = policy["module.0.module.mean.weight"], policy["module.0.module.mean.bias"]
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        action = actor(td)["action"]
    torch.testing.assert_close(action, torch.tanh(td["observation"] @ weight.T + bias))
    # Deterministic evaluation: repeatable, and close to the optimum 0 (tanh of a linear map
    # cannot follow the target exactly).
    first = evaluate_checkpoint(
        run / LAST_CHECKPOINT, _env(seed=5), tmp_path / "a.json", episodes=16
    )
    again = evaluate_checkpoint(
        run / LAST_CHECKPOINT, _env(seed=5), tmp_path / "b.json", episodes=16
    )
    assert first["returns"] == again["returns"]
    assert first["mean"] > -0.6, first
    # Other bounds: the squashing would differ, so the loader refuses.
    with pytest.raises(ValueError, match=r"trained for the actions .*'high': \[1.0\].*\[2.0\]"):
        load_actor(run, _env(low=0.0, high=2.0))


def test_discrete_checkpoints_record_their_actions_and_old_ones_still_load(tmp_path):
    discrete = make_env("CartPole-v1", num_envs=2).append_transform(
        RenameTransform(["observation"], ["embedding"])
    )
    torch.manual_seed(0)
    actor, value = make_heads(discrete)
    ckpt = tmp_path / "last.pt"
    save_checkpoint(ckpt, actor, value, torch.optim.Adam(actor.parameters()), 64, 1)
    state = torch.load(ckpt, weights_only=True)
    assert state["action_space"] == {"type": "categorical", "n": 2}
    assert state["in_key"] == "embedding"
    legacy = {k: v for k, v in state.items() if k not in ("action_space", "in_key")}
    rebuilt = rebuild_actor(legacy, discrete)  # reads "embedding", as those runs did
    td = discrete.reset()
    with torch.no_grad():
        torch.testing.assert_close(rebuilt.get_dist(td).logits, actor.get_dist(td).logits)
    continuous = _env().append_transform(RenameTransform(["observation"], ["embedding"]))
    with pytest.raises(ValueError, match="trained for the actions.*categorical.*continuous"):
        rebuild_actor(state, continuous, source=str(ckpt))


def test_a_resumed_continuous_run_equals_the_uninterrupted_one(tmp_path):
    cfg = dataclasses.replace(CFG, total_frames=1024)  # 4 iterations, a checkpoint after 2
    torch.manual_seed(0)
    train_ppo(_env(), cfg, tmp_path / "whole", in_key="observation", seed=3)
    torch.manual_seed(0)
    half = dataclasses.replace(cfg, total_frames=512)
    train_ppo(_env(), half, tmp_path / "half", in_key="observation", seed=3)
    shutil.copytree(tmp_path / "half", tmp_path / "resumed")
    torch.manual_seed(123)  # the checkpoint's RNG state replaces this
    summary = train_ppo(
        _env(), cfg, tmp_path / "resumed", in_key="observation", seed=3, resume=True
    )
    assert summary["resumed_from_iteration"] == 2
    final = [
        torch.load(tmp_path / r / LAST_CHECKPOINT, weights_only=True) for r in ("whole", "resumed")
    ]
    for part in ("policy", "value"):
        assert final[0][part].keys() == final[1][part].keys()
        for key, tensor in final[0][part].items():
            assert torch.equal(tensor, final[1][part][key]), (part, key)
    assert "module.0.module.log_std" in final[0]["policy"]
    for index, state in final[0]["optimizer"]["state"].items():
        assert torch.equal(state["exp_avg"], final[1]["optimizer"]["state"][index]["exp_avg"])
    clocks = ("wall_s", "train/fps")
    rows = [
        [{k: v for k, v in r.items() if k not in clocks} for r in _rows(tmp_path / run)]
        for run in ("whole", "resumed")
    ]
    assert rows[0] == rows[1] and len(rows[0]) == 4
    # The half run's checkpoint differs from the whole run's end: the resume did train on.
    start = torch.load(tmp_path / "half" / LAST_CHECKPOINT, weights_only=True)["policy"]
    assert not torch.equal(
        start["module.0.module.log_std"], final[1]["policy"]["module.0.module.log_std"]
    )
