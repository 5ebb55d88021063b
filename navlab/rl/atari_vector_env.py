"""ALE games as one batched TorchRL env over ale-py's native vector environment.

Emulation and preprocessing run in ale-py's C++ threads (``ale_py.vector_env.AtariVectorEnv``,
the backend the recorder uses, with its ``PREPROCESSING``); this module only maps the arrays
onto TorchRL's ``_step``/``_reset`` contract, with no per-env Python objects.

Autoreset: the C++ env runs in ``SameStep`` mode. A step that ends an episode returns the next
episode's first frame and puts the ended episode's last frame in ``info["final_obs"]``.
``_step`` reports that last frame as ``("next", "pixels")`` (so a truncated episode can be
bootstrapped from it) and keeps the new first frame; the ``_reset`` TorchRL sends next for the
ended envs returns it without touching the emulator. Only envs reset while still running (a
``_reset`` mask on live envs, or a full reset) are reset in C++. ``NextStep`` mode would instead
spend the step after a done on the reset and ignore that step's action, which TorchRL's
contract has no room for.

Episodic life: ale-py's own ``episodic_life`` restarts the whole game at every life loss, so
the agent would never play past its first life. DeepMind's EpisodicLife semantics are built
from ``life_loss_info`` instead: a life loss reports ``terminated`` (TorchRL then resets that
env, which here just hands back the current frame) while the game goes on; only a game over
or the frame cap restarts the emulator.
"""

from __future__ import annotations

import os

import numpy as np
import torch
from ale_py.vector_env import AtariVectorEnv
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from navlab.envs.atari.games import rom_id
from navlab.envs.atari.record import FRAME_SHAPE, PREPROCESSING


def _seeds(seed: int, n: int) -> np.ndarray:
    """``n`` independent emulator seeds in [0, 2**31) drawn from ``seed`` (C++ takes an int)."""
    return (np.random.SeedSequence(seed).generate_state(n) >> 1).astype(np.int64)


class BatchedAtariEnv(EnvBase):
    """``num_envs`` copies of one ALE game stepped together, batch size ``[num_envs]``.

    Preprocessing is the recorder's (``navlab.envs.atari.record.PREPROCESSING``: up to 30
    no-ops at reset, frame skip 4 with a max-pool over the last two frames, 84x84 grey,
    minimal action set, 108,000-frame cap) plus FIRE at reset, as in upstream's RL wrappers.

    Keys (B = num_envs, k = frame_stack):

    - ``action``: (B,) int64 index into the minimal action set (a ``Categorical`` spec, what a
      ``torch.distributions.Categorical`` actor samples and ``ClipPPOLoss`` scores).
    - ``pixels``: (B, k, 84, 84) uint8, the last k frames, oldest first. After a reset the
      C++ stack holds zeros in front of the first frame (ale-py's convention).
    - ``reward``: (B, 1) float32, clipped to its sign when ``reward_clipping``.
    - ``done`` / ``terminated`` / ``truncated``: (B, 1) bool; with ``episodic_life`` a life
      loss is ``terminated``; the frame cap is ``truncated``.
    - ``episode_reward``: (B, 1) float32, the raw (unclipped) return of the running game,
      this step's reward included; on an ``episode_done`` step it is the finished game's
      total. A game spans all lives, whatever ``episodic_life`` says.
    - ``episode_done``: (B, 1) bool, the game ended (game over or frame cap) at this step;
      the same as ``done`` unless ``episodic_life``. Log ``episode_reward[episode_done]``.

    Args:
        game: an ALE game name, e.g. ``"SpaceInvaders"``.
        num_envs: emulators stepped in parallel.
        seed: seeds the first reset (see ``set_seed``).
        frame_stack: frames per observation, stacked in C++.
        episodic_life: end the RL episode (``terminated``) at every life loss.
        reward_clipping: report ``sign(reward)`` as ``reward``.
        repeat_action_probability: sticky actions (``ALE/<game>-v5`` uses 0.25; upstream 0).
        max_num_frames_per_episode: emulator frames before an episode is truncated.
        num_threads: C++ worker threads; None uses min(num_envs, CPU count), since more
            threads than cores only adds switching.
        device: where the output tensors live.
    """

    def __init__(
        self,
        game: str,
        *,
        num_envs: int = 8,
        seed: int = 0,
        frame_stack: int = 1,
        episodic_life: bool = False,
        reward_clipping: bool = True,
        repeat_action_probability: float = 0.0,
        max_num_frames_per_episode: int = 108_000,
        num_threads: int | None = None,
        device: str | torch.device = "cpu",
    ) -> None:
        if num_envs < 1 or frame_stack < 1:
            raise ValueError(
                f"BatchedAtariEnv: expected num_envs >= 1 and frame_stack >= 1, "
                f"got {num_envs}, {frame_stack}"
            )
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.game = game
        self.episodic_life = episodic_life
        self.reward_clipping = reward_clipping
        # Clipping happens here rather than in C++ so the raw reward stays known.
        self.preprocessing = {
            **PREPROCESSING,
            "stack_num": frame_stack,
            "use_fire_reset": True,
            "episodic_life": False,
            "life_loss_info": episodic_life,
            "reward_clipping": False,
            "repeat_action_probability": float(repeat_action_probability),
            "max_num_frames_per_episode": max_num_frames_per_episode,
        }
        threads = num_threads or min(num_envs, os.cpu_count() or 1)
        self._vec = AtariVectorEnv(
            rom_id(game),
            num_envs,
            num_threads=threads,
            autoreset_mode="SameStep",
            **self.preprocessing,
        )
        self.is_closed = False
        self.action_names = [a.name for a in self._vec.ale.get_action_set()]
        self._make_specs(num_envs, frame_stack)
        # Emulator state mirrored on the Python side (all (B,) or (B, k, 84, 84) arrays).
        self._obs: np.ndarray | None = None  # what each env shows the agent now
        self._ended = np.zeros(num_envs, dtype=bool)  # ended at the last step, reset pending
        self._lives = np.zeros(num_envs, dtype=np.int32)
        self._return = np.zeros(num_envs, dtype=np.float32)
        self._next_seeds: np.ndarray | None = None
        self.set_seed(seed)

    def _make_specs(self, num_envs: int, frame_stack: int) -> None:
        b = (num_envs,)
        self.observation_spec = Composite(
            pixels=Bounded(
                0, 255, shape=(*b, frame_stack, *FRAME_SHAPE), dtype=torch.uint8, device=self.device
            ),
            episode_reward=Unbounded(shape=(*b, 1), dtype=torch.float32, device=self.device),
            episode_done=Categorical(2, shape=(*b, 1), dtype=torch.bool, device=self.device),
            shape=b,
            device=self.device,
        )
        self.action_spec = Categorical(
            len(self.action_names), shape=b, dtype=torch.int64, device=self.device
        )
        self.reward_spec = Unbounded(shape=(*b, 1), dtype=torch.float32, device=self.device)
        flag = Categorical(2, shape=(*b, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(),
            terminated=flag.clone(),
            truncated=flag.clone(),
            shape=b,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        """Seeds the emulators at the next full reset (None: continue their own streams)."""
        self._next_seeds = None if seed is None else _seeds(seed, self.batch_size[0])

    def _output(
        self,
        pixels: np.ndarray,
        reward: np.ndarray | None,
        terminated: np.ndarray,
        truncated: np.ndarray,
        episode_reward: np.ndarray,
        episode_done: np.ndarray,
    ) -> TensorDict:
        """Wraps (B, ...) arrays as the env's output; ``reward`` is None on reset."""

        def col(a: np.ndarray) -> torch.Tensor:  # (B,) -> (B, 1)
            return torch.from_numpy(a).unsqueeze(-1)

        out = {
            "pixels": torch.from_numpy(pixels),
            "done": col(terminated | truncated),
            "terminated": col(terminated),
            "truncated": col(truncated),
            "episode_reward": col(episode_reward),
            "episode_done": col(episode_done),
        }
        if reward is not None:
            out["reward"] = col(reward)
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        n = self.batch_size[0]
        if mask is None or self._obs is None:
            fresh = np.ones(n, dtype=bool)
            obs, info = self._vec.reset(seed=self._next_seeds)
            self._next_seeds = None
            self._obs = obs
        else:
            mask = mask.reshape(n).cpu().numpy()
            # Envs that ended at the last step were already reset by SameStep autoreset.
            fresh = mask & ~self._ended
            if fresh.any():
                obs, info = self._vec.reset(options={"reset_mask": fresh})
                self._obs = np.where(fresh[:, None, None, None], obs, self._obs)
            self._ended &= ~mask
        if fresh.any():
            self._lives = np.where(fresh, info["lives"], self._lives)
            self._return[fresh] = 0.0
        self._ended[fresh] = False
        no = np.zeros(n, dtype=bool)
        return self._output(self._obs, None, no, no, self._return.copy(), no)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(self.batch_size).cpu().numpy()
        obs, reward, terminated, truncated, info = self._vec.step(action.astype(np.int64))
        raw = reward.astype(np.float32)
        if self.episodic_life:
            # A game over restarts the emulator, which restores the starting lives; a life
            # loss lowers them.
            game_over = truncated | (terminated & (info["lives"] >= self._lives))
        else:
            game_over = terminated | truncated
        self._lives = info["lives"]
        pixels = obs
        if game_over.any():
            pixels = np.where(game_over[:, None, None, None], info["final_obs"], obs)
        self._obs = obs
        self._ended = terminated | truncated
        self._return += raw
        episode_reward = self._return.copy()
        self._return[game_over] = 0.0
        clipped = np.sign(raw) if self.reward_clipping else raw
        return self._output(pixels, clipped, terminated, truncated, episode_reward, game_over)

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Closes the C++ vector env."""
        self._vec.close()
        super().close(raise_if_closed=raise_if_closed)
