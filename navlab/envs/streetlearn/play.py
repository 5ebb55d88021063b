"""Play data on StreetLearn cities from a noisy shortest-path planner (thesis section 3.4.1).

Each play episode starts where the task's episodes start (a respawn near the source) and
follows shortest paths through random detour panos to an end pano on the way to the goal:
the first pano of the shortest path to the goal within (1 - c) of the start's distance to it,
for a completion ``c`` drawn from ``completion``, so an episode earns at least ``floor(c L)``
of the task's ``L`` reward points (the reward points lie evenly along that distance). With
probability ``noise`` the planner takes a uniform random action instead, and re-plans from
wherever that leaves it. Detours are added until the planned episode fits ``episode_steps``;
an episode that still falls outside the band is discarded and drawn again. This gives the
thesis's quality knobs: episode length bands (< 400, 500-800, 1000-1400 steps), partial task
completion (10 %), and the number of cities.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import navlab
from navlab.envs.atari.record import COLUMNS as PLAY_COLUMNS
from navlab.envs.atari.resume import resume_point
from navlab.envs.streetlearn.env import StreetLearnEnv
from navlab.envs.streetlearn.graph import StreetGraph, turn_deg
from navlab.storage import ShardWriter

# The Atari play rows (so the same datamodule and samplers read both) plus the odometry.
COLUMNS = {**PLAY_COLUMNS, "odometry": ("float32", (2,))}
RESUME_KEYS = ("city", "seed", "env", "planner")
MAX_TRIES = 100  # episodes drawn per kept episode before the band is declared unreachable
DETOUR_CANDIDATES = 8  # random detour panos weighed for each one inserted

log = logging.getLogger(__name__)


class Planner:
    """Turns towards the next pano of a route and moves forward, with random actions mixed in.

    Args:
        graph: the city's graph.
        turns: the env's action set (None = forward, else a yaw change in degrees).
        rng: draws the noise.
        noise: probability of a uniform random action.
    """

    def __init__(
        self,
        graph: StreetGraph,
        turns: Sequence[float | None],
        rng: np.random.Generator,
        noise: float,
    ) -> None:
        self.graph, self.rng, self.noise = graph, rng, noise
        self.forward = turns.index(None)
        self.turn_actions = [a for a, t in enumerate(turns) if t is not None]
        self.turns_deg = [float(turns[a]) for a in self.turn_actions]
        self.num_actions = len(turns)

    def act(self, node: int, yaw: float, target: int) -> int:
        """The action towards ``target``, a neighbour of ``node``."""
        if self.rng.random() < self.noise:
            return int(self.rng.integers(self.num_actions))
        if self.graph.forward(node, yaw) == target:
            return self.forward
        want = self.graph.bearings[node][target]
        # The turn that leaves the yaw nearest the wanted bearing.
        after = [abs(turn_deg(yaw + t, want)) for t in self.turns_deg]
        return self.turn_actions[after.index(min(after))]


class RouteFollower:
    """Where a planner heads next on its way through ``stops``, re-planning when pushed off.

    Args:
        graph: the city's graph.
        planner: picks each action.
        stops: nodes to pass through in order; the first is where the agent stands.
    """

    def __init__(self, graph: StreetGraph, planner: Planner, stops: Sequence[int]) -> None:
        self.graph, self.planner, self.stops = graph, planner, list(stops)
        self.stop = 1 if len(self.stops) > 1 else 0
        self.route = graph.shortest_path(self.stops[0], self.stops[self.stop])

    def action(self, node: int, yaw: float) -> int | None:
        """The next action from ``node`` facing ``yaw``; None once the last stop is reached."""
        while node == self.stops[self.stop] and self.stop < len(self.stops) - 1:
            self.stop += 1
            self.route = self.graph.shortest_path(node, self.stops[self.stop])
        if node == self.stops[self.stop] and self.stop == len(self.stops) - 1:
            return None
        if node not in self.route[:-1]:  # a random move left the route
            self.route = self.graph.shortest_path(node, self.stops[self.stop])
        return self.planner.act(node, yaw, self.route[self.route.index(node) + 1])


def dry_run_steps(
    graph: StreetGraph, turns: Sequence[float | None], stops: Sequence[int], yaw: float
) -> int:
    """Steps the noise-free planner takes through ``stops`` (no rendering: the graph alone)."""
    follower = RouteFollower(graph, Planner(graph, turns, np.random.default_rng(0), 0.0), stops)
    node, steps = stops[0], 0
    while (action := follower.action(node, yaw)) is not None:
        node, yaw = graph.move(node, yaw, turns[action])
        steps += 1
    return steps


def record_city_play(
    city: Mapping[str, Any],
    root: str | Path,
    *,
    num_frames: int,
    seed: int = 0,
    env_kwargs: Mapping[str, Any] | None = None,
    episode_steps: Sequence[int] | None = None,
    completion: Sequence[float] = (0.8, 1.0),
    noise: float = 0.1,
    shard_size: int = 10_000,
    progress: bool = True,
) -> Path:
    """Records ``num_frames`` frames of planner play in ``city`` into the dataset at ``root``.

    Rows are ``o_t`` (the (3, H, W) view, channels first), ``a_t``, ``r_t`` (the task's
    reward points), ``odometry`` (the env's), ``terminal`` (the play episode reached the
    task's goal) and ``truncated`` (it ended elsewhere, or the recording ended). Calling again
    on the same ``root`` resumes, as ``navlab.envs.atari.record_play`` does.

    Args:
        city: the env's ``city`` (``conf/env/city/*.yaml``).
        root: the dataset directory.
        num_frames: total frames the dataset should hold.
        seed: fixes every random choice.
        env_kwargs: other ``StreetLearnEnv`` arguments (view, actions, goal_offset_m, ...);
            ``max_steps`` is the recorder's (the band's upper end).
        episode_steps: [min, max] steps of a kept episode, or None for any length.
        completion: [lo, hi] of the task completion c each episode is planned for.
        noise: the planner's random-action probability.
        shard_size: frames per shard.
        progress: show a progress bar.

    Returns:
        ``root`` as a Path.
    """
    lo, hi = (float(c) for c in completion)
    if not 0.0 < lo <= hi <= 1.0:
        raise ValueError(f"completion: expected 0 < lo <= hi <= 1, got {list(completion)}")
    band = None if episode_steps is None else tuple(int(s) for s in episode_steps)
    if band is not None and not (len(band) == 2 and 1 <= band[0] <= band[1]):
        raise ValueError(f"episode_steps: expected [min, max] with 1 <= min <= max, got {band}")
    if not 0.0 <= noise < 1.0:
        raise ValueError(f"noise: expected a probability in [0, 1), got {noise}")
    kwargs = dict(env_kwargs or {})
    # One past the band: an episode the env truncates is too long and is drawn again.
    kwargs["max_steps"] = band[1] + 1 if band else 100_000
    env = StreetLearnEnv(dict(city), **kwargs)
    root = Path(root)
    # A JSON round trip: the stored manifest is compared with this on resume.
    meta: dict[str, Any] = json.loads(
        json.dumps(
            {
                "city": env.city_name,
                "seed": seed,
                "env": {"id": "navlab/StreetLearn-v0", "city": dict(city), **kwargs},
                "planner": {"episode_steps": band, "completion": [lo, hi], "noise": noise},
                "rows": "o_t (3, H, W), a_t, r_t, odometry_t; terminal: reached the task's goal",
                "versions": {"navlab": navlab.__version__},
            }
        )
    )
    _, start, next_episode, unflagged = resume_point(root, meta, RESUME_KEYS, "recorded")
    w, h, _ = env.view
    with ShardWriter(
        root, frame_shape=(3, h, w), columns=COLUMNS, shard_size=shard_size, meta=meta
    ) as writer:
        if unflagged:
            writer.amend_last(truncated=True)
        rng = np.random.default_rng([seed, start])
        written = start
        with tqdm(
            total=num_frames, initial=start, unit="frame", desc=env.city_name, disable=not progress
        ) as bar:
            while written < num_frames:
                rows = _episode(env, rng, band, (lo, hi), noise)
                n = min(len(rows["action"]), num_frames - written)
                rows = {k: v[:n] for k, v in rows.items()}
                rows["truncated"][-1] |= not rows["terminal"][-1]
                pixels = rows.pop("pixels")
                writer.extend(
                    pixels, episode=next_episode, step=np.arange(n, dtype=np.int32), **rows
                )
                written, next_episode = written + n, next_episode + 1
                bar.update(n)
    return root


def _episode(
    env: StreetLearnEnv,
    rng: np.random.Generator,
    band: tuple[int, int] | None,
    completion: tuple[float, float],
    noise: float,
) -> dict[str, np.ndarray]:
    """Plays planned episodes until one fits ``band``; returns its rows."""
    graph = env.graph
    planner = Planner(graph, env.turns, rng, noise)
    for _ in range(MAX_TRIES):
        obs, _ = env.reset(seed=int(rng.integers(2**31)))
        start, goal = env.node, env.goal
        stops = [start, _end_pano(graph, start, goal, rng.uniform(*completion))]
        if band is not None:
            stops = _lengthen(env, rng, stops, band, noise)
        rows = _follow(env, RouteFollower(graph, planner, stops), obs)
        if band is None or band[0] <= len(rows["action"]) <= band[1]:
            return rows
    raise ValueError(
        f"episode_steps: no episode of {band[0]}-{band[1]} steps in city {env.city_name!r} "
        f"after {MAX_TRIES} tries; widen the band or lower the noise"
    )


def _end_pano(graph: StreetGraph, start: int, goal: int, completion: float) -> int:
    """The first pano of the shortest path from ``start`` to ``goal`` within (1 - completion)
    of the start's distance to the goal: reaching it earns floor(completion L) reward points."""
    xy = graph.xy
    reach = (1.0 - completion) * math.hypot(*(xy[start] - xy[goal]))
    for node in graph.shortest_path(start, goal):
        if math.hypot(*(xy[node] - xy[goal])) <= reach + 1e-9:
            return int(node)
    return goal


def _lengthen(
    env: StreetLearnEnv,
    rng: np.random.Generator,
    stops: list[int],
    band: tuple[int, int],
    noise: float,
) -> list[int]:
    """Inserts detour stops until the expected steps reach the band (aiming at its middle)."""

    # A random action costs about itself and one more to undo.
    def expected(s: list[int]) -> float:
        return dry_run_steps(env.graph, env.turns, s, env.yaw) * (1.0 + noise)

    target = (band[0] + band[1]) / 2
    steps = expected(stops)
    while steps < band[0]:
        candidates = []
        for via in rng.integers(len(env.graph), size=DETOUR_CANDIDATES):
            longer = [*stops[:-1], int(via), stops[-1]]
            candidates.append((abs(expected(longer) - target), longer))
        _, stops = min(candidates, key=lambda c: c[0])
        steps = expected(stops)
    return stops


def _follow(
    env: StreetLearnEnv, follower: RouteFollower, obs: dict[str, np.ndarray]
) -> dict[str, np.ndarray]:
    """Steps ``env`` as ``follower`` says until its last stop, the goal or the step limit."""
    pixels, odometry, actions, rewards, terminal = [], [], [], [], []
    while True:
        action = follower.action(env.node, env.yaw)
        if action is None:
            if actions:
                break
            action = follower.planner.turn_actions[0]  # the route ends where it starts
        pixels.append(obs["pixels"].transpose(2, 0, 1))
        odometry.append(obs["odometry"])
        actions.append(action)
        obs, reward, term, trunc, _ = env.step(np.int64(action))
        rewards.append(reward)
        terminal.append(term)
        if term or trunc:
            break
    return {
        "pixels": np.stack(pixels),
        "odometry": np.stack(odometry).astype(np.float32),
        "action": np.array(actions, np.int64),
        "reward": np.array(rewards, np.float32),
        "terminal": np.array(terminal, bool),
        "truncated": np.zeros(len(actions), bool),
    }
