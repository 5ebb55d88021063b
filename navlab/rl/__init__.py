"""TorchRL side: the batched env factory and the frozen-encoder transform."""

from navlab.rl.atari_vector_env import BatchedAtariEnv
from navlab.rl.envs import ENV_FAMILIES, make_env
from navlab.rl.frozen_encoder import FrozenEncoder

__all__ = ["ENV_FAMILIES", "BatchedAtariEnv", "FrozenEncoder", "make_env"]
