"""Point-goal navigation by planning over a BEV (thesis ch. 2, Planning; Fig. 2.8's dotted lines).

Every camera step the robot-centred BEV (the ground truth, or the perception model's
reconstruction from the FPV) is inflated by the robot's footprint, A* plans from the robot's
cell to a local goal, and a carrot on the path gives the steering: the occupancy-map planner
the thesis runs (TEB there) reduced to plan-then-pursue. The local goal is the farthest route
waypoint not yet reached within ``horizon_m`` (the global route is given, as CARLA's waypoints
are); when the goal cell is blocked the plan goes to the reachable cell nearest it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from navlab.encoders import to_float_image
from navlab.envs.pointnav.dataset import goal_in_robot_frame
from navlab.envs.pointnav.env import DISCRETE_ACTIONS, PointNavEnv, velocity_to_action
from navlab.envs.pointnav.planner import astar, bev_goal_cell, inflate_obstacles, path_heading

# (obs, env, settings) -> (S, S) bool occupancy around the robot, forward up (render_bev's layout)
BEVSource = Callable[[dict[str, np.ndarray], PointNavEnv, "PlannerSettings"], np.ndarray]


@dataclass(frozen=True)
class PlannerSettings:
    """How the planner reads the BEV and steers.

    Attributes:
        bev_size: BEV side in cells (the perception model's output).
        bev_metres: side of the square the BEV covers.
        inflate_m: obstacles grow by this radius before planning (the robot's footprint).
        horizon_m: the local goal is the farthest remaining waypoint this close to the robot.
        lookahead_cells: the carrot's steps down the path.
        speed: cruise speed in m/s, scaled down by cos(heading error), 0 beyond 90 degrees.
        heading_gain: omega = gain * heading error (clipped to the robot's limit).
    """

    bev_size: int = 64
    bev_metres: float = 32.0
    inflate_m: float = 0.3
    horizon_m: float = 12.0
    lookahead_cells: int = 6
    speed: float = 1.5
    heading_gain: float = 2.0


def local_goal(
    pose: np.ndarray, waypoints: np.ndarray, reached: int, horizon_m: float
) -> np.ndarray:
    """The waypoint to plan to: the farthest not yet reached within ``horizon_m``.

    Args:
        pose: (3,) the robot's ``(x, y, yaw)``.
        waypoints: (N + 1, 2) the route, its start first.
        reached: waypoints reached after the start.
        horizon_m: the planning horizon; the next waypoint is taken when none is this close.

    Returns:
        (2,) world metres.
    """
    ahead = waypoints[reached + 1 :] if reached + 1 < len(waypoints) else waypoints[-1:]
    near = np.flatnonzero(np.hypot(*(ahead - pose[:2]).T) <= horizon_m)
    return ahead[near[-1]] if len(near) else ahead[0]


def plan_velocity(
    occupancy: np.ndarray, goal_m: tuple[float, float], settings: PlannerSettings, env_robot
) -> tuple[float, float, list[tuple[int, int]] | None]:
    """One planning step: the (v, omega) that follows an A* path towards a robot-frame goal.

    Args:
        occupancy: (S, S) bool, True where blocked, robot at the centre facing up.
        goal_m: (dx forward, dy left) metres to the local goal.
        settings: the planner's settings.
        env_robot: the ``DiffDrive`` whose speed limits clip the command.

    Returns:
        ``(v, omega, path)``; with no path out of the robot's cell (walled in), a turn in
        place and None.
    """
    s, metres = settings.bev_size, settings.bev_metres
    if np.shape(occupancy) != (s, s):
        raise ValueError(
            f"planner.bev_size: the BEV is {np.shape(occupancy)}, expected ({s}, {s}) cells"
        )
    blocked = inflate_obstacles(np.asarray(occupancy, bool), settings.inflate_m * s / metres)
    start = bev_goal_cell(0.0, 0.0, size=s, metres=metres)
    # A reconstruction may mark the robot's own cell; the robot stands there, so it is free.
    blocked[start] = False
    goal = bev_goal_cell(*goal_m, size=s, metres=metres, clip=True)
    _, labels = cv2.connectedComponents((~blocked).astype(np.uint8), connectivity=4)
    reachable = labels == labels[start]
    if not reachable[goal]:
        rows, cols = np.nonzero(reachable)
        nearest = np.argmin((rows - goal[0]) ** 2 + (cols - goal[1]) ** 2)
        goal = int(rows[nearest]), int(cols[nearest])
    path = astar(blocked, start, goal) if goal != start else None
    if path is None:
        return 0.0, env_robot.max_angular / 2, None
    _, heading = path_heading(path, size=s, metres=metres, lookahead_cells=settings.lookahead_cells)
    v = settings.speed * max(math.cos(heading), 0.0)
    omega = settings.heading_gain * heading
    clipped = env_robot.clip(v, omega)
    return clipped[0], clipped[1], path


def to_action(env: PointNavEnv, v: float, omega: float) -> np.ndarray | int:
    """The env action nearest (v, omega): exact for continuous actions, the closest entry of
    the discrete table (in speeds scaled by the robot's limits) otherwise."""
    if env.actions == "continuous":
        return velocity_to_action(env.robot, v, omega)
    r = env.robot
    table = np.array([env.velocity(i) for i in range(len(DISCRETE_ACTIONS))])
    scaled = table / [r.max_linear, r.max_angular]
    return int(np.argmin(np.sum((scaled - [v / r.max_linear, omega / r.max_angular]) ** 2, 1)))


def ground_truth_bev(
    obs: dict[str, np.ndarray], env: PointNavEnv, settings: PlannerSettings
) -> np.ndarray:
    """The env's true BEV at the robot's pose (an upper bound for the planner)."""
    del obs
    return env.bev(settings.bev_size, settings.bev_metres) > 0


class ReconstructedBEV:
    """The perception model's BEV: ``sigmoid(head(encoder(FPV))) > threshold``.

    Args:
        encoder: the frozen encoder, float images (B, 3, H, W) in [0, 1] -> (B, D).
        head: embeddings (B, D) -> BEV logits (B, 1, S, S) (``decoder.pt``).
        threshold: occupancy probability above which a cell is blocked.
    """

    def __init__(self, encoder: nn.Module, head: nn.Module, threshold: float = 0.5) -> None:
        if not 0.0 < threshold < 1.0:
            raise ValueError(
                f"planner.threshold: expected a probability in (0, 1), got {threshold}"
            )
        self.encoder, self.head = encoder.eval(), head.eval()
        self.logit = math.log(threshold / (1.0 - threshold))

    @torch.no_grad()
    def __call__(
        self, obs: dict[str, np.ndarray], env: PointNavEnv, settings: PlannerSettings
    ) -> np.ndarray:
        del env, settings
        frame = torch.from_numpy(np.ascontiguousarray(obs["pixels"].transpose(2, 0, 1)))
        logits = self.head(self.encoder(to_float_image(frame[None])))
        return (logits[0, 0] > self.logit).numpy()


def navigate(
    env: PointNavEnv,
    bev: BEVSource,
    *,
    episodes: int,
    seed: int,
    settings: PlannerSettings | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Runs the planner for ``episodes`` episodes (episode e reset with seed ``seed + e``).

    Args:
        env: the PointNav env (discrete or continuous actions).
        bev: where the occupancy comes from (:func:`ground_truth_bev`, :class:`ReconstructedBEV`).
        episodes: episodes to run, >= 1.
        seed: seeds the first episode's reset.
        settings: the planner's settings.
        progress: show a progress bar.

    Returns:
        ``success_rate``, ``collision_rate``, ``mean_reward`` (route fraction reached),
        ``mean_steps``, ``plan_ms`` (mean per step, BEV included) and ``episodes`` (one dict per
        episode: seed, town, success, collided, reward, steps, no_path steps).
    """
    if episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {episodes}")
    settings = settings or PlannerSettings()
    rows, plan_s, plan_steps = [], 0.0, 0
    for e in tqdm(range(episodes), desc="plan", unit="episode", disable=not progress):
        obs, info = env.reset(seed=seed + e)
        total, steps, stuck, done = 0.0, 0, 0, False
        while not done:
            t0 = time.perf_counter()
            pose = env.pose
            target = local_goal(
                pose, env.route_waypoints, info["waypoints_reached"], settings.horizon_m
            )
            dx, dy, _ = goal_in_robot_frame(pose[None], target)[0]
            v, omega, path = plan_velocity(bev(obs, env, settings), (dx, dy), settings, env.robot)
            plan_s += time.perf_counter() - t0
            plan_steps += 1
            stuck += path is None
            obs, reward, terminated, truncated, info = env.step(to_action(env, v, omega))
            total += float(reward)
            steps += 1
            done = terminated or truncated
        rows.append(
            {
                "seed": seed + e,
                "town": int(info["town_seed"]),
                "success": int(info["success"]),
                "collided": int(info["collided"]),
                "reward": total,
                "steps": steps,
                "no_path_steps": stuck,
            }
        )
    mean = {
        k: float(np.mean([r[k] for r in rows])) for k in ("success", "collided", "reward", "steps")
    }
    return {
        "success_rate": mean["success"],
        "collision_rate": mean["collided"],
        "mean_reward": mean["reward"],
        "mean_steps": mean["steps"],
        "plan_ms": 1000.0 * plan_s / plan_steps,
        "episodes": rows,
    }
