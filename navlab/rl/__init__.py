"""TorchRL side: the batched env factory, the frozen-encoder transform, PPO and evaluation."""

from navlab.rl.atari_vector_env import BatchedAtariEnv
from navlab.rl.envs import ENV_FAMILIES, make_env
from navlab.rl.evaluate import evaluate_checkpoint, evaluate_policy
from navlab.rl.frozen_encoder import FrozenEncoder
from navlab.rl.networks import StackedEncoder, make_heads
from navlab.rl.ppo import PPOConfig, ppo_config, train_ppo

__all__ = [
    "ENV_FAMILIES",
    "BatchedAtariEnv",
    "FrozenEncoder",
    "PPOConfig",
    "StackedEncoder",
    "evaluate_checkpoint",
    "evaluate_policy",
    "make_env",
    "make_heads",
    "ppo_config",
    "train_ppo",
]
