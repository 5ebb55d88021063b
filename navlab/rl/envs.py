"""``make_env``: one batched TorchRL env (batch size ``[num_envs]``) from an env id.

Env families are looked up by id prefix in ``ENV_FAMILIES``; an id with no known prefix is an
ALE game when it is a bare game name (``"SpaceInvaders"``), and otherwise a Gymnasium id
(``"CartPole-v1"``) run in Gymnasium's synchronous vector env. Every family's discrete actions
are ``Categorical`` (an int64 index), so one actor head fits all.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium
import torch
from torchrl.envs import EnvBase, GymWrapper

from navlab.envs.atari.games import rom_id
from navlab.rl.atari_vector_env import BatchedAtariEnv


def make_atari_env(game: str, *, seed: int = 0, **kw: Any) -> BatchedAtariEnv:
    """Builds ``BatchedAtariEnv`` for ``"ALE/<game>-v5"`` or a bare game name.

    The ``-v5`` suffix only names the game: preprocessing and sticky actions (0.0 unless
    ``repeat_action_probability`` says otherwise) are navlab's, not Gymnasium's v5 defaults.

    Args:
        game: ``"ALE/SpaceInvaders-v5"`` or ``"SpaceInvaders"``.
        seed: seeds the emulators.
        **kw: ``BatchedAtariEnv`` arguments (num_envs, frame_stack, episodic_life, ...).
    """
    name = game.removeprefix("ALE/").split("-v")[0]
    return BatchedAtariEnv(name, seed=seed, **kw)


def make_gym_env(
    env_id: str,
    *,
    num_envs: int = 8,
    seed: int = 0,
    device: str | torch.device = "cpu",
    **kw: Any,
) -> EnvBase:
    """Wraps ``num_envs`` copies of a Gymnasium env, stepped in one process.

    Same-step autoreset lets TorchRL see each episode's final observation.

    Args:
        env_id: a registered Gymnasium id, e.g. ``"CartPole-v1"``.
        num_envs: copies in the vector env.
        seed: seeds the copies.
        device: where the output tensors live.
        **kw: keyword arguments of the Gymnasium env.
    """
    vec = gymnasium.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gymnasium.vector.AutoresetMode.SAME_STEP},
        **kw,
    )
    env = GymWrapper(vec, device=device, categorical_action_encoding=True)
    env.set_seed(seed)
    return env


# Id prefix -> factory(env_id, *, num_envs, seed, device, frame_stack, episodic_life,
# reward_clipping, **kw). New families register here.
ENV_FAMILIES: dict[str, Callable[..., EnvBase]] = {"ALE/": make_atari_env}


def _is_ale_game(name: str) -> bool:
    try:
        rom_id(name)
    except ValueError:
        return False
    return True


def make_env(
    env_id: str,
    *,
    num_envs: int = 8,
    seed: int = 0,
    frame_stack: int = 1,
    episodic_life: bool = False,
    reward_clipping: bool = True,
    device: str | torch.device = "cpu",
    **kw: Any,
) -> EnvBase:
    """Builds the batched TorchRL env that ``env_id`` names.

    Args:
        env_id: ``"ALE/<Game>-v5"``, a bare ALE game name, another registered prefix, or a
            Gymnasium id.
        num_envs: environments stepped together (the env's batch size).
        seed: seeds the environments.
        frame_stack: frames per pixel observation (ALE only; others refuse != 1).
        episodic_life: a life loss ends the RL episode (ALE only; others refuse True).
        reward_clipping: clip rewards to their sign (ALE only; Gymnasium envs ignore it).
        device: where the output tensors live.
        **kw: family-specific arguments (ALE: ``repeat_action_probability``,
            ``max_num_frames_per_episode``, ``num_threads``; Gymnasium: env kwargs).

    Returns:
        An ``EnvBase`` with batch size ``[num_envs]``.

    Raises:
        ValueError: ``env_id`` is neither an ALE game nor a registered Gymnasium id, or an
            ALE-only argument is set for a Gymnasium env.
    """
    common = {"num_envs": num_envs, "seed": seed, "device": device, **kw}
    pixels = {
        "frame_stack": frame_stack,
        "episodic_life": episodic_life,
        "reward_clipping": reward_clipping,
    }
    for prefix, factory in ENV_FAMILIES.items():
        if env_id.startswith(prefix):
            return factory(env_id, **common, **pixels)
    if "-v" not in env_id and "/" not in env_id and _is_ale_game(env_id):
        return make_atari_env(env_id, **common, **pixels)
    try:
        gymnasium.spec(env_id)
    except gymnasium.error.Error as exc:
        raise ValueError(
            f"make_env: env_id {env_id!r} is not an ALE game ('ALE/<Game>-v5' or a bare name "
            f"like 'SpaceInvaders'), a prefix in {sorted(ENV_FAMILIES)}, or a Gymnasium id: {exc}"
        ) from None
    if frame_stack != 1 or episodic_life:
        raise ValueError(
            f"make_env({env_id!r}): frame_stack and episodic_life apply to ALE games only, "
            f"got frame_stack={frame_stack}, episodic_life={episodic_life}"
        )
    return make_gym_env(env_id, **common)
