"""TorchRL side: the batched env factory, the frozen-encoder transform and PPO."""

from navlab.rl.atari_vector_env import BatchedAtariEnv
from navlab.rl.envs import ENV_FAMILIES, make_env
from navlab.rl.frozen_encoder import FrozenEncoder
from navlab.rl.ppo import PPOConfig, ppo_config, train_ppo

__all__ = [
    "ENV_FAMILIES",
    "BatchedAtariEnv",
    "FrozenEncoder",
    "PPOConfig",
    "make_env",
    "ppo_config",
    "train_ppo",
]
