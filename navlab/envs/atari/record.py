"""Records play data from ALE games into a sharded frame dataset (``navlab.storage``).

Emulation runs in ale-py's native vector environment (``ale_py.vector_env.AtariVectorEnv``: C++
threads with the standard preprocessing built in), which measured faster here than Gymnasium's
single-env ``AtariPreprocessing`` stepping in Python.

Preprocessing (thesis / upstream): up to 30 no-op actions at reset, frame skip 4 with a max-pool
over the last two emulator frames, 84x84 grayscale uint8, no episodic life, raw (unclipped)
rewards, the minimal action set, episodes capped at 108,000 emulator frames. Sticky actions
(Machado et al. 2018) are an argument: ``ALE/<game>-v5`` defaults to 0.25, upstream recorded
with NoFrameskip-v4 semantics, so the default here is 0.0.

Row ``t`` of an episode holds observation ``o_t``, the action ``a_t`` the agent took in it,
the reward ``r_t`` that action earned, and whether the episode ended right after it
(``terminal``: the game ended; ``truncated``: it was cut, by the frame cap or by the end of the
recording). The last observation of an episode is not stored (the DQN-replay convention).

The manifest's meta names the agent; for ``agent="policy"`` also the policy: ``policy`` (the
checkpoint's and encoder's SHA-256 and epsilon, which a resumed recording must match) and
``policy_run`` (where they were read from, the run's game and training frames).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import ale_py
import numpy as np
from ale_py.vector_env import AtariVectorEnv
from tqdm import tqdm

import navlab
from navlab.envs.atari.agents import AGENTS, Agent
from navlab.envs.atari.games import rom_id
from navlab.envs.atari.resume import resume_point
from navlab.storage import ShardWriter

FRAME_SHAPE = (84, 84)
COLUMNS = {
    "reward": "float32",
    "terminal": "bool",
    "truncated": "bool",
    "episode": "int64",
    "action": "int64",
    "step": "int32",
}
# Keyword arguments of AtariVectorEnv; the recorder's preprocessing, stored in the manifest.
PREPROCESSING: dict[str, Any] = {
    "frameskip": 4,
    "maxpool": True,
    "noop_max": 30,
    "img_height": FRAME_SHAPE[0],
    "img_width": FRAME_SHAPE[1],
    "grayscale": True,
    "stack_num": 1,
    "episodic_life": False,
    "reward_clipping": False,
    "use_fire_reset": False,
    "full_action_space": False,
    "max_num_frames_per_episode": 108_000,
}
# What must agree for a recording to be resumed (the rest of the meta may change).
RESUME_KEYS = ("game", "agent", "seed", "preprocessing", "policy")

log = logging.getLogger(__name__)


class _Episode:
    """The rows of one environment's running episode."""

    def __init__(self) -> None:
        self.frames: list[np.ndarray] = []
        self.action: list[int] = []
        self.reward: list[float] = []
        self.terminal: list[bool] = []
        self.truncated: list[bool] = []

    def __len__(self) -> int:
        return len(self.frames)

    def add(
        self, frame: np.ndarray, action: int, reward: float, terminal: bool, truncated: bool
    ) -> None:
        self.frames.append(frame.copy())
        self.action.append(action)
        self.reward.append(reward)
        self.terminal.append(terminal)
        self.truncated.append(truncated)

    def write(self, writer: ShardWriter, episode_id: int, limit: int) -> int:
        """Appends the first ``limit`` rows (at most) as episode ``episode_id``; returns the count.

        A cut-off episode gets ``truncated`` on its last written row.
        """
        n = min(len(self), limit)
        if n <= 0:
            return 0
        terminal = np.array(self.terminal[:n])
        truncated = np.array(self.truncated[:n])
        truncated[-1] |= not terminal[-1]
        writer.extend(
            np.stack(self.frames[:n]),
            reward=np.array(self.reward[:n], dtype=np.float32),
            terminal=terminal,
            truncated=truncated,
            episode=episode_id,
            action=np.array(self.action[:n], dtype=np.int64),
            step=np.arange(n, dtype=np.int32),
        )
        return n


def record_play(
    game: str,
    root: str | Path,
    *,
    num_frames: int,
    agent: str = "random",
    policy: str | os.PathLike | None = None,
    policy_epsilon: float = 0.05,
    seed: int = 0,
    shard_size: int = 10_000,
    num_envs: int = 8,
    repeat_action_probability: float = 0.0,
    progress: bool = True,
) -> Path:
    """Records ``num_frames`` frames of play in ``ALE/<game>-v5`` into the dataset at ``root``.

    Each environment's episode is buffered and written whole when it ends, so every episode is
    one contiguous run of rows with one global, increasing ``episode`` id. When ``num_frames``
    is reached, the still-running episodes are written as far as the total allows, flagged
    ``truncated``. Calling again on the same ``root`` resumes: it records only the frames
    missing from the manifest (new episodes, seeded from ``seed`` and the resume point).
    Ctrl-C or a crash leaves the complete shards and a valid manifest.

    Args:
        game: an ALE game, e.g. ``"SpaceInvaders"``.
        root: the dataset directory.
        num_frames: total frames the dataset should hold.
        agent: ``"random"``, ``"sticky_fire"`` or ``"policy"`` (``navlab.envs.atari.agents``).
        policy: with ``agent="policy"`` (and only then), the ``navlab-rl`` run directory or
            checkpoint that plays (``navlab.rl.policy.load_policy``).
        policy_epsilon: the policy agent's probability of a uniform random action.
        seed: fixes the environments' and the agent's randomness.
        shard_size: frames per shard.
        num_envs: environments stepped in parallel (memory: one running episode each).
        repeat_action_probability: ALE sticky-action probability (v5 uses 0.25).
        progress: show a progress bar with frames/s.

    Returns:
        ``root`` as a Path.
    """
    if agent not in AGENTS:
        raise ValueError(f"agent: expected one of {sorted(AGENTS)}, got {agent!r}")
    if agent == "policy" and policy is None:
        raise ValueError(
            "policy: agent='policy' needs a navlab-rl run directory "
            "(navlab-data: data.agent=policy data.policy=<run dir>)"
        )
    if agent != "policy" and policy is not None:
        raise ValueError(f"policy: {str(policy)!r} is set, but agent={agent!r} does not use it")
    if num_frames < 0 or num_envs < 1:
        raise ValueError(
            f"expected num_frames >= 0 and num_envs >= 1, got {num_frames}, {num_envs}"
        )
    rom = rom_id(game)
    root = Path(root)
    settings = {**PREPROCESSING, "repeat_action_probability": float(repeat_action_probability)}
    meta: dict[str, Any] = {
        "game": game,
        "env_id": f"ALE/{game}-v5",
        "agent": agent,
        "seed": seed,
        "preprocessing": settings,
        "backend": "ale_py.vector_env.AtariVectorEnv",
        "rows": "o_t, a_t, r_t (raw), terminal/truncated: the episode ended after a_t",
        "versions": {"navlab": navlab.__version__, "ale_py": ale_py.__version__},
        "policy": None,
    }
    options: dict[str, Any] = {}
    if policy is not None:
        # Imported here: torch and torchrl load only for this agent.
        from navlab.rl.policy import load_policy

        run = load_policy(policy)
        if rom_id(run.game) != rom:
            log.warning("policy: %s trained on %s plays %s", run.run_dir, run.game, game)
        options = {"policy": run, "epsilon": float(policy_epsilon)}
        meta["policy"] = {
            "checkpoint_sha256": run.checkpoint_sha256,
            "encoder_sha256": run.encoder_sha256,
            "epsilon": float(policy_epsilon),
        }
        meta["policy_run"] = {
            "run_dir": str(run.run_dir),
            "checkpoint": str(run.checkpoint),
            "encoder": str(run.encoder_path),
            "game": run.game,
            "frames": run.frames,
        }
    _, start, next_episode, unflagged = resume_point(root, meta, RESUME_KEYS, "recorded")
    # More emulator threads than cores only adds switching (measured: 8 envs on 2 cores ran
    # 2.8k steps/s with ale-py's default thread count, 3.7k with two threads).
    threads = min(num_envs, os.cpu_count() or 1)
    envs = AtariVectorEnv(rom, num_envs, num_threads=threads, autoreset_mode="SameStep", **settings)
    try:
        names = [a.name for a in envs.ale.get_action_set()]
        meta.update(action_names=names, num_envs=num_envs)
        # A resumed recording draws new episodes rather than replaying the first ones.
        env_seq, agent_seq = np.random.SeedSequence([seed, start]).spawn(2)
        # Built before the writer opens, so an agent that does not fit the game (a policy
        # with another action count) leaves no dataset behind.
        play = AGENTS[agent](names, num_envs, np.random.default_rng(agent_seq), **options)
        with ShardWriter(
            root, frame_shape=FRAME_SHAPE, columns=COLUMNS, shard_size=shard_size, meta=meta
        ) as writer:
            if unflagged:
                writer.amend_last(truncated=True)
            if start < num_frames:
                obs, _ = envs.reset(seed=(env_seq.generate_state(num_envs) >> 1).astype(np.int64))
                with tqdm(
                    total=num_frames,
                    initial=start,
                    unit="frame",
                    unit_scale=True,
                    desc=game,
                    disable=not progress,
                ) as bar:
                    _play(envs, obs, play, writer, num_frames - start, next_episode, bar)
    finally:
        envs.close()
    return root


def _play(
    envs: AtariVectorEnv,
    obs: np.ndarray,
    play: Agent,
    writer: ShardWriter,
    need: int,
    next_episode: int,
    bar: tqdm,
) -> None:
    """Steps ``envs`` until ``need`` more rows are written.

    Args:
        envs: the vector environment, just reset.
        obs: (num_envs, 1, 84, 84) uint8 first observations.
        play: the agent.
        writer: the open dataset writer.
        need: rows to write.
        next_episode: id of the first episode written.
        bar: progress bar advanced by the frames stepped.
    """
    running = [_Episode() for _ in range(envs.num_envs)]
    written = 0
    new_episode = np.ones(envs.num_envs, dtype=bool)
    while written + sum(map(len, running)) < need:
        actions = play.act(obs[:, 0], new_episode)
        # SameStep autoreset: an env whose episode ended returns its next episode's first frame.
        next_obs, reward, terminal, truncated, _ = envs.step(actions)
        for e, ep in enumerate(running):
            ep.add(obs[e, 0], actions[e], reward[e], terminal[e], truncated[e])
        new_episode = terminal | truncated
        for e in np.flatnonzero(new_episode):
            n = running[e].write(writer, next_episode, need - written)
            written, next_episode = written + n, next_episode + (n > 0)
            running[e] = _Episode()
        obs = next_obs
        bar.update(min(envs.num_envs, bar.total - bar.n))
    # The recording ends inside the episodes still running: keep what fits, flagged truncated.
    for ep in running:
        n = ep.write(writer, next_episode, need - written)
        written, next_episode = written + n, next_episode + (n > 0)
