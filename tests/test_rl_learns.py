"""PPO with an end-to-end encoder learns a pixel task: navlab/Catch-v0 from 84x84 frames."""

import csv

import numpy as np
import pytest
import torch

from navlab.rl import StackedEncoder, make_env
from navlab.rl.ppo import PPOConfig, train_ppo

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_torch_thread")]

NUM_ENVS = 8


def _random_policy_return(episodes: int = 800) -> float:
    """Mean return of uniformly random actions on the same env (each episode is 6 steps)."""
    env = make_env("navlab/Catch-v0", num_envs=NUM_ENVS, seed=1)
    td = env.rollout(6 * episodes // NUM_ENVS, break_when_any_done=False)
    nxt = td["next"]
    returns = nxt["episode_reward"][nxt["episode_done"]]
    assert len(returns) == episodes
    return returns.mean().item()


def test_e2e_ppo_learns_catch(tmp_path):
    """About 2 minutes on 2 busy cores: a Nature-CNN (32-d) on the newest frame, trained with
    the heads from scratch, ends up catching nearly every ball (torch seeds 0 and 2 tried: the
    last 10 iterations averaged 0.95 and 0.97 on the -1..1 scale; random plays about -0.7)."""
    torch.manual_seed(0)
    cnn = {"_target_": "navlab.encoders.NatureCNN", "in_channels": 1, "embedding_dim": 32}
    # One frame is a Markov state here: the ball's row tells how long it has left.
    trunk = StackedEncoder(cnn, num_stack=1)
    env = make_env("navlab/Catch-v0", num_envs=NUM_ENVS, seed=0, frame_stack=trunk.frames_needed)
    cfg = PPOConfig(
        total_frames=20_480,
        frames_per_batch=256,  # small batches: more updates for the same compute
        minibatch_size=64,
        epochs=4,
        lr=1e-3,
        clip_epsilon=0.2,
    )
    summary = train_ppo(env, cfg, tmp_path, trunk=trunk)
    with open(summary["metrics"]) as f:
        rewards = [float(r["train/episode_reward"]) for r in csv.DictReader(f)]
    assert len(rewards) == 80  # every 256-step batch ends dozens of 6-step episodes
    random_return = _random_policy_return()
    assert -0.85 < random_return < -0.55
    first, last = np.mean(rewards[:5]), np.mean(rewards[-10:])
    assert first < random_return + 0.3  # the untrained policy plays about randomly
    # Random catches about 15% of the balls; this asks for about 75%.
    assert last > random_return + 1.2, (random_return, rewards)
