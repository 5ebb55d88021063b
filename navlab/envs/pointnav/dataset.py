"""Records FPV + BEV play data in procedural towns, one row per 15 Hz camera frame.

Episodes alternate, by a seeded coin, between expert routes (pure pursuit along the centre line
of a random goal route, :func:`~navlab.envs.pointnav.robot.drive`) and random trajectories
(smooth random actions from a pose on the road, :func:`~navlab.envs.pointnav.robot.replay`),
each in one town of ``town_seeds`` (cycled by episode). The controller runs at 50 Hz; only the
control steps at which the camera is due become rows, so each row carries the pose, the BEV
and the action of that step.

Episode ``e`` is a function of ``(seed, e)`` alone, so a recording that is cut by
``num_frames`` (or by a crash) and resumed continues the cut episode and gives the same
dataset as one uninterrupted run. :func:`write_fpv_bev` holds the columns, the resume logic and
the row writing; the CARLA recorder (:mod:`.carla_source`) writes through it too.

Optional non-player traffic (``traffic_vehicles``, thesis ch. 2.3.2.1): each episode gets its
own :class:`~navlab.envs.pointnav.traffic.Traffic`, seeded by ``(seed, e)`` and clear of the
robot's start. Each frame shows the vehicles where they are at that frame's control step, in
the FPV and as occupied cells in the BEV (the road layout plus the vehicles: what a planner
over the BEV has to avoid; ``road_class`` still labels the layout alone). The vehicles yield to
the robot (they hold rather than drive into it); the robot does not react to them, and running
into one ends its episode like a static obstacle. With no vehicles the recording is
byte-identical to one made before traffic existed.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from tqdm import tqdm

import navlab
from navlab.envs.atari.resume import resume_point
from navlab.envs.pointnav.render import render_bev, render_fpv
from navlab.envs.pointnav.robot import (
    CONTROL_HZ,
    DiffDrive,
    Step,
    disc_overlaps,
    drive,
    random_actions,
    random_goal_route,
    replay,
    start_pose,
    waypoints,
)
from navlab.envs.pointnav.town import Town, make_town
from navlab.envs.pointnav.traffic import VEHICLE_SIZE_M, YIELD_GAP_M, Traffic
from navlab.storage import FrameDataset, ShardWriter

RESUME_KEYS = ("seed", "towns", "episodes", "views")
EXPERT_SPEED = 1.5  # m/s cruise speed of the expert
WAYPOINT_SPACING_M = 1.0
GOAL_TOL_M = 0.5
# The expert gets this many times its route's cruise time before it is cut (it never needs it
# unless it is stuck), plus a fixed margin for the slow-down near the goal.
EXPERT_TIME_FACTOR = 3.0
EXPERT_TIME_MARGIN_S = 5.0
START_YAW_JITTER = math.pi / 8  # random trajectories start near, not exactly along, the road
TRAFFIC_STREAM = 1  # episode e's traffic is seeded (seed, e, 1), apart from its route's (seed, e)


def _columns(bev_size: int) -> dict[str, Any]:
    return {
        "bev": ("uint8", (bev_size, bev_size)),
        "pose": ("float32", (3,)),
        "goal": ("float32", (3,)),
        "action": ("float32", (2,)),
        "road_class": "int64",
        "town": "int64",
        "expert": "bool",
        "reward": "float32",
        "terminal": "bool",
        "truncated": "bool",
        "episode": "int64",
        "step": "int32",
    }


def goal_in_robot_frame(pose: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
    """The goal as seen from the robot: forward and left displacement, and heading error.

    Args:
        pose: (N, 3) ``(x, y, yaw)`` poses.
        goal_xy: (2,) world goal.

    Returns:
        (N, 3) float ``(dx, dy, atan2(dy, dx))``: dx forward, dy to the left, in metres; the
        heading error is the turn (radians, counter-clockwise positive) that faces the goal.
    """
    gx, gy = goal_xy[0] - pose[:, 0], goal_xy[1] - pose[:, 1]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    dx, dy = c * gx + s * gy, -s * gx + c * gy
    return np.stack([dx, dy, np.arctan2(dy, dx)], axis=1)


def plan_episode(
    town: Town,
    robot: DiffDrive,
    rng: np.random.Generator,
    *,
    expert: bool,
    episode_s: float,
    traffic: Callable[[np.ndarray], Traffic] | None = None,
) -> dict[str, Any]:
    """Rolls out one episode (no rendering) and keeps its camera-frame steps.

    Args:
        town: the town.
        robot: the robot.
        rng: draws the route or the start pose and actions.
        expert: an expert route to a goal, else a random trajectory.
        episode_s: length of a random trajectory in seconds (it ends earlier on a collision).
        traffic: the robot's start pose (3,) -> the episode's vehicles, which must be clear of
            it; they yield to the robot, and the rollout ends where the robot runs into one
            (:func:`drive_traffic`).

    Returns:
        ``pose`` (F, 3) and ``action`` (F, 2) at the F camera-frame steps, ``goal`` (2,) the
        route's end (for a random trajectory its last collision-free position) and
        ``reached`` (the expert stopped within the goal tolerance); with traffic also
        ``vehicles`` (F, N, 5), the N vehicles' boxes at each row's control step, and
        ``vehicle_rgb`` (N, 3) their colours.
    """
    if expert:
        points = waypoints(town, random_goal_route(town, rng), WAYPOINT_SPACING_M)
        length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
        seconds = EXPERT_TIME_FACTOR * length / EXPERT_SPEED + EXPERT_TIME_MARGIN_S
        steps: list[Step] = list(
            drive(
                town,
                robot,
                start_pose(points),
                points,
                steps=math.ceil(seconds * CONTROL_HZ),
                speed=EXPERT_SPEED,
                goal_tol_m=GOAL_TOL_M,
            )
        )
        goal = points[-1]
    else:
        nx, ny = town.size
        ix, iy = int(rng.integers(nx)), int(rng.integers(ny))
        mask = int(town.openings[iy, ix])
        side = int(rng.choice([s for s in range(4) if mask >> s & 1]))
        yaw = side * math.pi / 2 + rng.uniform(-START_YAW_JITTER, START_YAW_JITTER)
        pose = np.array([(ix + 0.5) * town.tile_m, (iy + 0.5) * town.tile_m, yaw])
        actions = random_actions(rng, robot, math.ceil(episode_s * CONTROL_HZ))
        steps, goal = list(replay(town, robot, pose, actions)), None
    if traffic is None:
        return episode_rows(steps, goal)
    vehicles = traffic(steps[0].pose)
    steps, boxes = drive_traffic(steps, vehicles, robot)
    rows = episode_rows(steps, goal)
    rows["vehicles"] = boxes[[s.frame_due for s in steps]]
    rows["vehicle_rgb"] = vehicles.rgb
    return rows


def drive_traffic(
    steps: Sequence[Step], traffic: Traffic, robot: DiffDrive
) -> tuple[list[Step], np.ndarray]:
    """Drives the traffic along a rollout, yielding to the robot, and ends the rollout where
    the robot runs into a vehicle.

    The robot does not react to vehicles, so its rollout is made without them; the vehicles
    (:meth:`~navlab.envs.pointnav.traffic.Traffic.advance`) hold wherever they would drive
    into it, and the first step that ends inside a vehicle becomes the rollout's collision.

    Args:
        steps: the rollout; step ``i`` runs from time ``i * robot.dt`` to ``(i + 1) * robot.dt``.
        traffic: the vehicles, clear of the robot's start.
        robot: the robot, for its footprint and control period.

    Returns:
        The steps up to the first that runs into a vehicle (that one marked ``collided``), and
        (len(steps kept), N, 5) the vehicles' boxes at each kept step's start.
    """
    s = traffic.start
    boxes = [traffic.boxes_of(s)]
    for k, step in enumerate(steps):
        s, nxt = traffic.advance(s, boxes[-1], robot.dt, step.next_pose[:2], robot.radius_m)
        if disc_overlaps(step.next_pose[:2], robot.radius_m, nxt):
            return [*steps[:k], dataclasses.replace(step, collided=True)], np.stack(boxes)
        boxes.append(nxt)
    return list(steps), np.stack(boxes[:-1])


def episode_rows(steps: Sequence[Step], goal: np.ndarray | None) -> dict[str, Any]:
    """The camera-frame rows of a rollout, its goal and whether it was reached.

    Args:
        steps: the rollout, at least one step.
        goal: (2,) the expert's goal; None for a random trajectory, whose goal is then its last
            collision-free position.

    Returns:
        As :func:`plan_episode`.
    """
    last = steps[-1]
    if goal is None:
        goal = (last.pose if last.collided else last.next_pose)[:2]
        reached = False
    else:
        reached = (
            not last.collided and float(np.linalg.norm(goal - last.next_pose[:2])) < GOAL_TOL_M
        )
    due = [s for s in steps if s.frame_due]
    return {
        "pose": np.stack([s.pose for s in due]),
        "action": np.stack([s.action for s in due]),
        "goal": np.asarray(goal, dtype=np.float64),
        "reached": reached,
    }


def check_recording_args(
    num_frames: int,
    expert_fraction: float,
    fpv_size: int,
    bev_size: int,
    bev_metres: float,
    episode_s: float,
) -> None:
    """Raises ValueError naming the first argument of a recorder that is out of range."""
    if not isinstance(num_frames, int | np.integer) or num_frames < 0:
        raise ValueError(f"num_frames: expected an int >= 0, got {num_frames!r}")
    if not 0.0 <= expert_fraction <= 1.0:
        raise ValueError(f"expert_fraction: expected a fraction in [0, 1], got {expert_fraction}")
    for name, size in (("fpv_size", fpv_size), ("bev_size", bev_size)):
        if not isinstance(size, int | np.integer) or size < 1:
            raise ValueError(f"{name}: expected an int >= 1 (pixels), got {size!r}")
    if not bev_metres > 0:
        raise ValueError(f"bev_metres: expected > 0, got {bev_metres}")
    if not episode_s > 0:
        raise ValueError(f"episode_s: expected > 0 seconds, got {episode_s}")


class PlannedEpisode(NamedTuple):
    """One episode before its views are rendered.

    Attributes:
        town: the ``town`` column's value.
        expert: an expert route, else a random trajectory.
        rows: :func:`episode_rows`' ``pose``, ``action``, ``goal`` and ``reached``, plus
            whatever the recorder's renderer needs (per-row arrays, e.g. the vehicles).
    """

    town: int
    expert: bool
    rows: dict[str, Any]


# Renders rows ``steps`` of an episode at their stored (float32-rounded) poses (n, 3): the
# (n, 3, fpv, fpv) uint8 FPV, the (n, bev, bev) uint8 BEV and the (n,) int64 road class.
Render = Callable[[PlannedEpisode, slice, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def write_fpv_bev(
    root: Path,
    meta: Mapping[str, Any],
    *,
    num_frames: int,
    fpv_size: int,
    bev_size: int,
    shard_size: int,
    plan: Callable[[int], PlannedEpisode],
    render: Render,
    progress: bool,
    desc: str = "fpv_bev",
) -> Path:
    """Writes planned and rendered episodes as FPV/BEV rows, resuming what ``root`` holds.

    Every FPV/BEV recorder writes through this, so they share the columns, the manifest check
    on resume (:data:`RESUME_KEYS` of ``meta``) and the end flags. ``plan(e)`` must depend on
    ``e`` and the recorder's settings alone: on resume the last stored episode is replanned,
    and when it was cut (by ``num_frames`` or a crash) its remaining rows come first.

    Args:
        root: the dataset directory.
        meta: what made the data, JSON-compatible (stored in the manifest).
        num_frames: total rows the dataset should hold.
        fpv_size: FPV width and height in pixels.
        bev_size: BEV side in cells.
        shard_size: frames per shard.
        plan: episode index -> the episode's rows before rendering.
        render: the views of a run of rows (:data:`Render`).
        progress: show a progress bar.
        desc: the progress bar's label.

    Returns:
        ``root``.
    """
    _, start, episode, _ = resume_point(root, meta, RESUME_KEYS, "recorded")
    if start and start >= num_frames:
        return root
    row, pending = 0, None
    if start:
        last_step = int(FrameDataset(root).column("step")[-1])
        pending = plan(episode - 1)
        if len(pending.rows["pose"]) > last_step + 1:
            episode, row = episode - 1, last_step + 1
        else:
            pending = None
    with ShardWriter(
        root,
        frame_shape=(3, fpv_size, fpv_size),
        columns=_columns(bev_size),
        shard_size=shard_size,
        meta=meta,
    ) as writer:
        if pending is not None:
            writer.amend_last(truncated=False)
        written = start
        with tqdm(
            total=num_frames, initial=start, unit="frame", desc=desc, disable=not progress
        ) as bar:
            while written < num_frames:
                planned = pending or plan(episode)
                pending = None
                rows = planned.rows
                total = len(rows["pose"])
                end = min(total, row + num_frames - written)
                # Rendered at the stored float32 pose, so the stored pose reproduces each view.
                pose = rows["pose"][row:end].astype(np.float32).astype(np.float64)
                n = end - row
                terminal = np.zeros(n, bool)
                truncated = np.zeros(n, bool)
                if end == total:
                    terminal[-1] = rows["reached"]
                    truncated[-1] = not rows["reached"]
                else:
                    truncated[-1] = True  # the recording ends inside the episode
                fpv, bev, road_class = render(planned, slice(row, end), pose)
                writer.extend(
                    fpv,
                    bev=bev,
                    pose=pose,
                    goal=goal_in_robot_frame(pose, rows["goal"]).astype(np.float32),
                    action=rows["action"][row:end].astype(np.float32),
                    road_class=road_class,
                    town=np.int64(planned.town),
                    expert=planned.expert,
                    reward=np.float32(0.0),
                    terminal=terminal,
                    truncated=truncated,
                    episode=np.int64(episode),
                    step=np.arange(row, end, dtype=np.int32),
                )
                written, episode, row = written + n, episode + 1, 0
                bar.update(n)
    return root


def record_fpv_bev(
    root: str | Path,
    *,
    num_frames: int,
    town_seeds: Sequence[int],
    seed: int = 0,
    expert_fraction: float = 0.5,
    fpv_size: int = 84,
    bev_size: int = 64,
    bev_metres: float = 32.0,
    episode_s: float = 30.0,
    town_kwargs: Mapping[str, Any] | None = None,
    shard_size: int = 10_000,
    progress: bool = True,
    traffic_vehicles: int = 0,
    traffic_speed_mps: float = 5.0,
) -> Path:
    """Records ``num_frames`` camera frames of expert and random driving into ``root``.

    Rows: frames are the (3, fpv_size, fpv_size) FPV, channels first; ``bev`` the
    (bev_size, bev_size) occupancy around the same pose; ``pose`` (x, y, yaw); ``goal`` the
    route end as :func:`goal_in_robot_frame` gives it; ``action`` the (v, omega) applied at
    that control step; ``road_class`` the tile's class along the heading; ``town`` its seed;
    ``expert``; and the play columns ``reward`` (0), ``terminal`` (the expert reached its goal),
    ``truncated`` (any other end: a collision, the time limit, the end of the recording),
    ``episode`` and ``step`` (the row's index in its episode). Calling again on the same
    ``root`` with the same settings resumes, continuing a cut episode. With traffic the views
    and BEV show the vehicles and a collision with one ends an episode (module docstring);
    the columns stay the same.

    Args:
        root: the dataset directory.
        num_frames: total rows the dataset should hold.
        town_seeds: seeds of the towns (``make_town``); episode ``e`` drives in the
            ``e % len(town_seeds)``-th.
        seed: fixes every random choice.
        expert_fraction: probability that an episode is an expert route.
        fpv_size: FPV width and height in pixels.
        bev_size: BEV side in cells.
        bev_metres: side of the square the BEV covers, in metres.
        episode_s: length of a random trajectory in seconds.
        town_kwargs: other ``make_town`` arguments (size, tile_m, ...).
        shard_size: frames per shard.
        progress: show a progress bar.
        traffic_vehicles: vehicles driving in the town during each episode (0: none).
        traffic_speed_mps: their speed in m/s.

    Returns:
        ``root`` as a Path.
    """
    if len(town_seeds) == 0:
        raise ValueError("town_seeds: expected at least one town seed, got none")
    check_recording_args(num_frames, expert_fraction, fpv_size, bev_size, bev_metres, episode_s)
    if not isinstance(traffic_vehicles, int | np.integer) or traffic_vehicles < 0:
        raise ValueError(f"traffic_vehicles: expected an int >= 0, got {traffic_vehicles!r}")
    if not (math.isfinite(traffic_speed_mps) and traffic_speed_mps > 0):
        raise ValueError(f"traffic_speed_mps: expected > 0 m/s, got {traffic_speed_mps}")
    seeds = [int(s) for s in town_seeds]
    kwargs = dict(town_kwargs or {})
    robot = DiffDrive()
    towns: dict[int, Town] = {}

    def get_town(town_seed: int) -> Town:
        if town_seed not in towns:
            towns[town_seed] = make_town(town_seed, **kwargs)
        return towns[town_seed]

    episodes: dict[str, Any] = {
        "expert_fraction": expert_fraction,
        "random_s": episode_s,
        "expert_speed": EXPERT_SPEED,
        "robot": {k: getattr(robot, k) for k in robot.__dataclass_fields__},
    }
    if traffic_vehicles:  # absent without traffic: older recordings still resume
        episodes["traffic"] = {
            "vehicles": int(traffic_vehicles),
            "speed_mps": float(traffic_speed_mps),
            "size_m": list(VEHICLE_SIZE_M),
            "yield_gap_m": YIELD_GAP_M,
        }
        for town_seed in seeds:  # refuses roads too narrow for the vehicles before writing
            Traffic(get_town(town_seed), 0, 0)
    # A JSON round trip: the stored manifest is compared with this on resume.
    meta: dict[str, Any] = json.loads(
        json.dumps(
            {
                "seed": seed,
                "towns": {"seeds": seeds, "kwargs": kwargs},
                "episodes": episodes,
                "views": {"fpv_size": fpv_size, "bev_size": bev_size, "bev_metres": bev_metres},
                "rows": "15 Hz camera frames of 50 Hz control: FPV (3, H, W), bev, pose, goal",
                "versions": {"navlab": navlab.__version__},
            }
        )
    )

    def plan(e: int) -> PlannedEpisode:
        rng = np.random.default_rng([seed, e])
        town_seed = seeds[e % len(seeds)]
        town = get_town(town_seed)
        expert = bool(rng.random() < expert_fraction)

        def traffic(start: np.ndarray) -> Traffic:
            return Traffic(
                town,
                int(traffic_vehicles),
                (seed, e, TRAFFIC_STREAM),
                speed_mps=float(traffic_speed_mps),
                clear_of=(float(start[0]), float(start[1]), robot.radius_m),
            )

        rows = plan_episode(
            town,
            robot,
            rng,
            expert=expert,
            episode_s=episode_s,
            traffic=traffic if traffic_vehicles else None,
        )
        return PlannedEpisode(town_seed, expert, rows)

    def render(
        planned: PlannedEpisode, steps: slice, pose: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        town = towns[planned.town]
        rows = planned.rows
        vehicles = rows["vehicles"][steps] if "vehicles" in rows else [None] * len(pose)
        rgb = rows.get("vehicle_rgb")
        fpv, bev = [], []
        for p, boxes in zip(pose, vehicles, strict=True):
            fpv.append(
                render_fpv(
                    town, p, width=fpv_size, height=fpv_size, extra_boxes=boxes, extra_rgb=rgb
                )
            )
            bev.append(render_bev(town, p, size=bev_size, metres=bev_metres, extra_boxes=boxes))
        road_class = np.array([town.road_class_at(*p) for p in pose], np.int64)
        return np.stack(fpv).transpose(0, 3, 1, 2), np.stack(bev), road_class

    return write_fpv_bev(
        Path(root),
        meta,
        num_frames=num_frames,
        fpv_size=fpv_size,
        bev_size=bev_size,
        shard_size=shard_size,
        plan=plan,
        render=render,
        progress=progress,
    )
