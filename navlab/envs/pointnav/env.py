"""``navlab/PointNav-v0``: point-goal navigation in the procedural town (thesis ch. 2, Policy
Learning).

The differential-drive robot of :mod:`.robot` drives a random goal route of a seeded town,
seeing the FPV of :func:`~navlab.envs.pointnav.render.render_fpv` and the goal in its own frame,
and earns reward in proportion to the route's waypoints it reaches. One env step is one 15 Hz
camera frame; the action is held over the 50 Hz control steps until the camera is next due, the
frame pattern of the FPV/BEV dataset recorder (:func:`~navlab.envs.pointnav.robot.camera_due`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import Env, spaces

from navlab.envs.pointnav.dataset import goal_in_robot_frame
from navlab.envs.pointnav.planner import bev_goal_cell
from navlab.envs.pointnav.render import render_bev, render_fpv
from navlab.envs.pointnav.robot import (
    DiffDrive,
    camera_due,
    disc_overlaps,
    random_goal_route,
    start_pose,
    waypoints,
)
from navlab.envs.pointnav.town import Town, make_town
from navlab.envs.pointnav.traffic import Traffic

# (name, throttle, steer) of each discrete action; steer > 0 turns left (counter-clockwise).
DISCRETE_ACTIONS: tuple[tuple[str, float, float], ...] = (
    ("stop", -1.0, 0.0),
    ("forward", 1.0, 0.0),
    ("forward_left", 0.0, 0.5),
    ("forward_right", 0.0, -0.5),
    ("turn_left", -1.0, 1.0),
    ("turn_right", -1.0, -1.0),
)
ACTION_MODES = ("continuous", "discrete")
GOAL_TARGETS = ("route_end", "next_waypoint")
START_JITTER_M = 0.5  # the start lies within this distance of the route's first tile centre
START_YAW_JITTER = math.pi / 12  # and faces along the route within this angle
BEV_SIZE = 64  # bev()'s defaults: conf/data/fpv_bev.yaml's BEV
BEV_METRES = 32.0


def action_to_velocity(robot: DiffDrive, throttle: float, steer: float) -> tuple[float, float]:
    """The (v, omega) a (throttle, steer) pair commands; both are clipped to [-1, 1] first.

    Throttle maps affinely onto forward speeds, -1 standing still and 1 the robot's top speed
    (no reverse: the camera looks forward, as in the play data); steer scales the angular
    speed limit, positive counter-clockwise (left).

    Args:
        robot: the robot, for its speed limits.
        throttle: in [-1, 1].
        steer: in [-1, 1].

    Returns:
        ``(v, omega)``: v in [0, max_linear] m/s, omega in [-max_angular, max_angular] rad/s.
    """
    throttle = min(max(float(throttle), -1.0), 1.0)
    steer = min(max(float(steer), -1.0), 1.0)
    return (throttle + 1.0) / 2.0 * robot.max_linear, steer * robot.max_angular


def check_modes(env: Any, render_mode: str | None, actions: str) -> None:
    """Checks a PointNav or BeoGym env's ``render_mode`` and ``actions`` arguments; errors name
    the env's class."""
    name, modes = type(env).__name__, env.metadata["render_modes"]
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"{name}: render_mode must be None or one of {modes}, got {render_mode!r}")
    if actions not in ACTION_MODES:
        raise ValueError(f"{name}: actions must be one of {ACTION_MODES}, got {actions!r}")


def action_space(actions: str) -> spaces.Space:
    """The action space of a PointNav or BeoGym env for its ``actions`` mode: ``(throttle,
    steer)`` in [-1, 1] (continuous) or an index into :data:`DISCRETE_ACTIONS`."""
    if actions == "continuous":
        return spaces.Box(-1.0, 1.0, (2,), np.float32)
    return spaces.Discrete(len(DISCRETE_ACTIONS))


def command(env: Any, action: np.ndarray | int) -> tuple[float, float]:
    """The (v, omega) an action commands in ``env`` (PointNav or BeoGym: ``env.actions``,
    ``env.action_space``, ``env.robot``); bad actions are errors naming the env's class.

    Args:
        env: the env.
        action: a (2,) ``(throttle, steer)`` or a discrete action index.

    Returns:
        ``(v, omega)`` in m/s and rad/s.
    """
    name = type(env).__name__
    if env.actions == "discrete":
        if not env.action_space.contains(action):
            raise ValueError(
                f"{name}: action must be an integer in [0, {env.action_space.n}), got {action!r}"
            )
        _, throttle, steer = DISCRETE_ACTIONS[int(action)]
    else:
        pair = np.asarray(action, dtype=np.float64)
        if pair.shape != (2,) or not np.isfinite(pair).all():
            raise ValueError(
                f"{name}: action must be a finite (throttle, steer) pair, got {action!r}"
            )
        throttle, steer = pair
    return action_to_velocity(env.robot, throttle, steer)


def velocity_to_action(robot: DiffDrive, v: float, omega: float) -> np.ndarray:
    """The inverse of :func:`action_to_velocity`: the (2,) float32 (throttle, steer) that
    commands (v, omega), clipped to [-1, 1] (so a reverse speed becomes a stop)."""
    action = np.array([2.0 * v / robot.max_linear - 1.0, omega / robot.max_angular])
    return action.clip(-1.0, 1.0).astype(np.float32)


class PointNavEnv(Env[dict, np.ndarray]):
    """Drive a differential-drive robot along a random route of a procedural town to its goal.

    ## Action Space
    ``actions="continuous"``: ``Box(-1, 1, (2,), float32)`` ``(throttle, steer)`` (values
    outside are clipped); :func:`action_to_velocity` makes them ``(v, omega)``: throttle -1..1
    is forward speed 0..2 m/s (no reverse), steer -1..1 angular speed -2..2 rad/s, positive
    counter-clockwise (left). ``actions="discrete"``: ``Discrete(6)``, the (throttle, steer)
    pairs of :data:`DISCRETE_ACTIONS` through the same mapping:

    ===  =============  ========  =====  =========  ============
    id   name           throttle  steer  v (m/s)    omega (rad/s)
    ===  =============  ========  =====  =========  ============
    0    stop           -1        0      0          0
    1    forward        1         0      2          0
    2    forward_left   0         0.5    1          1
    3    forward_right  0         -0.5   1          -1
    4    turn_left      -1        1      0          2
    5    turn_right     -1        -1     0          -2
    ===  =============  ========  =====  =========  ============

    One step holds the action for the 3 or 4 50 Hz control steps until the 15 Hz camera is next
    due (4, 3, 3, 4, 3, 3, ... from a reset; 10 control steps per 3 frames).

    ## Observation Space
    ``Dict``: ``pixels`` ``Box(0, 255, (fpv_size, fpv_size, 3), uint8)`` the FPV (90 degree
    field of view, camera 1 m up); ``goal`` ``Box(-1, 1, (3,), float32)`` the goal as
    :func:`~navlab.envs.pointnav.dataset.goal_in_robot_frame` gives it, ``(dx / D, dy / D,
    heading_error / pi)``, dx metres ahead and dy metres to the left; the goal is the
    route's end (``goal_target="route_end"``, D the town's diagonal: the robot and the goal
    are both in the town, so the bound holds) or the next waypoint not yet reached
    (``"next_waypoint"``: the thesis's "directional vector pointing towards the waypoint";
    D is ``4 * waypoint_spacing_m``, so a waypoint a spacing away reads 0.25, and farther
    than D clips to the bound);
    ``control`` ``Box(-limits, limits, (2,), float32)`` the ``(v, omega)`` in m/s and rad/s
    applied during the last step (zeros after a reset, when the robot stands still): the units
    of the recordings' ``action`` column, which the memory model (TSC) learned on.

    ## Rewards
    The route's waypoints after its start, N of them ``waypoint_spacing_m`` apart along the road
    centre line, the last the goal, are reached in order: a control step within
    ``waypoint_radius_m`` of a later waypoint reaches it and every one before it. Each waypoint
    reached pays 1 / N, so a full route is worth 1 (thesis: reward proportional to the
    waypoints the robot achieves). No bonus and no collision penalty: a collision forfeits
    the rest of the route.

    ## Starting State
    A town drawn from ``town_seeds``, a random goal route of k tiles, k drawn uniformly from
    ``min_route_tiles`` to ``max_route_tiles`` (the first k tiles of a random shortest route of
    at least k, :func:`~navlab.envs.pointnav.robot.random_goal_route`), the robot within
    :data:`START_JITTER_M` of its first tile's centre, facing along the route within
    :data:`START_YAW_JITTER`.

    ## Episode End
    Terminates when the goal is reached (``info["success"]`` 1) or at a collision
    (``info["collided"]`` 1, with a building, a prop or a vehicle; the robot stays at its last
    collision-free pose), checked at every control step; truncated after ``max_steps`` steps.
    ``info`` holds numbers only: ``waypoints_reached``, ``waypoints_total`` (N), ``success``,
    ``collided``, ``distance_to_goal_m`` (straight line to the route's end) and ``town_seed``.

    ## Rendering
    ``render_mode="rgb_array"``: :meth:`render` returns the FPV; with ``render_bev`` the
    ground-truth BEV (``fpv_size`` cells over :data:`BEV_METRES` m, obstacles black, forward
    up) is placed to its right, the waypoints still ahead blue, the goal red (on the border,
    in its direction, when it is farther) and the robot green.

    Args:
        town_seeds: seeds of the towns (``make_town``); each episode draws one.
        town: other ``make_town`` arguments (size, tile_m, ...); its defaults (8 x 8 tiles of
            20 m) are conf/data/fpv_bev.yaml's.
        fpv_size: FPV width and height in pixels.
        actions: ``"continuous"`` or ``"discrete"``.
        max_steps: camera steps before truncation (15 per second).
        waypoint_spacing_m: most distance between neighbouring waypoints.
        waypoint_radius_m: how close reaches a waypoint; less than a tile minus
            :data:`START_JITTER_M`, so no goal is reached at the start.
        min_route_tiles: least tiles on a route, start and goal included, >= 2.
        max_route_tiles: most tiles on a route (None: no limit).
        goal_target: ``"route_end"`` or ``"next_waypoint"``, what ``goal`` points at.
        traffic_vehicles: non-player vehicles (:class:`~navlab.envs.pointnav.traffic.Traffic`,
            seeded by the reset): they drive the right-hand lanes, yield to the robot, show in
            the FPV and the BEV, and running into one is a collision; 0: none.
        traffic_speed_mps: their cruise speed.
        render_mode: None or ``"rgb_array"``.
        render_bev: :meth:`render` also shows the BEV.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(
        self,
        *,
        town_seeds: Sequence[int] = tuple(range(8)),
        town: Mapping[str, Any] | None = None,
        fpv_size: int = 84,
        actions: str = "discrete",
        max_steps: int = 900,
        waypoint_spacing_m: float = 4.0,
        waypoint_radius_m: float = 2.0,
        min_route_tiles: int = 2,
        max_route_tiles: int | None = 4,
        goal_target: str = "route_end",
        traffic_vehicles: int = 0,
        traffic_speed_mps: float = 5.0,
        render_mode: str | None = None,
        render_bev: bool = False,
    ) -> None:
        check_modes(self, render_mode, actions)
        if goal_target not in GOAL_TARGETS:
            raise ValueError(
                f"PointNavEnv: goal_target must be one of {GOAL_TARGETS}, got {goal_target!r}"
            )
        if len(town_seeds) == 0:
            raise ValueError("PointNavEnv: town_seeds must hold at least one town seed")
        for name, value, least in (
            ("fpv_size", fpv_size, 1),
            ("max_steps", max_steps, 1),
            ("min_route_tiles", min_route_tiles, 2),
            ("traffic_vehicles", traffic_vehicles, 0),
        ):
            if not isinstance(value, int | np.integer) or value < least:
                raise ValueError(f"PointNavEnv: {name} must be an int >= {least}, got {value!r}")
        if max_route_tiles is not None and not (
            isinstance(max_route_tiles, int | np.integer) and max_route_tiles >= min_route_tiles
        ):
            raise ValueError(
                f"PointNavEnv: max_route_tiles must be None or an int >= min_route_tiles "
                f"({min_route_tiles}), got {max_route_tiles!r}"
            )
        if not waypoint_spacing_m > 0 or not waypoint_radius_m > 0:
            raise ValueError(
                f"PointNavEnv: waypoint_spacing_m and waypoint_radius_m must be > 0, got "
                f"{waypoint_spacing_m}, {waypoint_radius_m}"
            )
        self.render_mode = render_mode
        self.render_bev = bool(render_bev)
        self.town_seeds = [int(s) for s in town_seeds]
        self.town_kwargs = dict(town or {})
        self.fpv_size = int(fpv_size)
        self.actions = actions
        self.max_steps = int(max_steps)
        self.waypoint_spacing_m = float(waypoint_spacing_m)
        self.waypoint_radius_m = float(waypoint_radius_m)
        self.min_route_tiles = int(min_route_tiles)
        self.max_route_tiles = None if max_route_tiles is None else int(max_route_tiles)
        self.goal_target = goal_target
        self.traffic_vehicles, self.traffic_speed_mps = int(traffic_vehicles), traffic_speed_mps
        self.robot = DiffDrive()
        self._towns: dict[int, Town] = {}
        first = self._get_town(self.town_seeds[0])  # also checks the make_town arguments
        if self.waypoint_radius_m + START_JITTER_M >= first.tile_m:
            raise ValueError(
                f"PointNavEnv: waypoint_radius_m ({waypoint_radius_m}) + {START_JITTER_M} m of "
                f"start jitter must be under a tile ({first.tile_m} m), the shortest route"
            )
        self.action_space = action_space(actions)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Box(0, 255, (self.fpv_size, self.fpv_size, 3), np.uint8),
                "goal": spaces.Box(-1.0, 1.0, (3,), np.float32),
                # The recordings' action units, so a memory model trained on them reads it.
                "control": spaces.Box(
                    -np.array([self.robot.max_linear, self.robot.max_angular], np.float32),
                    np.array([self.robot.max_linear, self.robot.max_angular], np.float32),
                    (2,),
                    np.float32,
                ),
            }
        )
        self._town = first
        self._town_seed = self.town_seeds[0]
        self._points: np.ndarray | None = None  # (N + 1, 2) route waypoints; None until reset
        self._pose = np.zeros(3)
        self._control = np.zeros(2, np.float32)
        self._reached = 0  # waypoints reached after the start
        self._point_value = 0.0
        self._tick = 0  # control steps since the reset
        self._steps = 0
        self._collided = False
        self._traffic: Traffic | None = None
        self._travelled = np.zeros(0)  # each vehicle's arc length along its route
        self._cars: np.ndarray | None = None  # (N, 5) vehicle boxes now, None without traffic

    def _get_town(self, seed: int) -> Town:
        if seed not in self._towns:
            self._towns[seed] = make_town(seed, **self.town_kwargs)
        return self._towns[seed]

    def _route(self) -> np.ndarray:
        if self._points is None:
            raise RuntimeError("PointNavEnv: call reset() before using the episode")
        return self._points

    @property
    def town(self) -> Town:
        """The current episode's town."""
        self._route()
        return self._town

    @property
    def pose(self) -> np.ndarray:
        """(3,) the robot's ``(x, y, yaw)`` in world metres and radians (a copy)."""
        self._route()
        return self._pose.copy()

    @property
    def route_waypoints(self) -> np.ndarray:
        """(N + 1, 2) the route's waypoints in world metres, its start first and goal last."""
        return self._route().copy()

    @property
    def goal_xy(self) -> np.ndarray:
        """(2,) the route's end, the goal, in world metres."""
        return self._route()[-1].copy()

    def bev(self, size: int = BEV_SIZE, metres: float = BEV_METRES) -> np.ndarray:
        """The ground-truth robot-centred BEV at the current pose (:func:`render_bev`).

        Args:
            size: side in cells.
            metres: side of the covered square in metres.

        Returns:
            (size, size) uint8, 1 where occupied or outside the town, forward up.
        """
        self._route()
        return render_bev(
            self._town, tuple(self._pose), size=size, metres=metres, extra_boxes=self._cars
        )

    def velocity(self, action: np.ndarray | int) -> tuple[float, float]:
        """The (v, omega) an action of this env's action space commands (:func:`command`)."""
        return command(self, action)

    def _advance_waypoints(self) -> None:
        """Reaches the farthest waypoint ahead within the radius, and all before it."""
        ahead = self._points[self._reached + 1 :]
        near = np.flatnonzero(np.hypot(*(ahead - self._pose[:2]).T) < self.waypoint_radius_m)
        if len(near):
            self._reached += int(near[-1]) + 1

    def _success(self) -> bool:
        return self._reached == len(self._points) - 1

    def _fpv(self) -> np.ndarray:
        return render_fpv(
            self._town,
            tuple(self._pose),
            width=self.fpv_size,
            height=self.fpv_size,
            extra_boxes=self._cars,
            extra_rgb=None if self._traffic is None else self._traffic.rgb,
        )

    def _obs(self) -> dict[str, np.ndarray]:
        pixels = self._fpv()
        if self.goal_target == "route_end":
            target, reach = self._points[-1], math.hypot(*self._town.extent_m)
        else:
            target = self._points[min(self._reached + 1, len(self._points) - 1)]
            reach = 4.0 * self.waypoint_spacing_m
        goal = goal_in_robot_frame(self._pose[None], target)[0]
        scale = np.array([reach, reach, math.pi])
        return {
            "pixels": pixels,
            "goal": (goal / scale).clip(-1.0, 1.0).astype(np.float32),
            "control": self._control.copy(),
        }

    def _info(self) -> dict[str, Any]:
        # Numbers only: TorchRL's vector wrapper stacks info values.
        return {
            "waypoints_reached": self._reached,
            "waypoints_total": len(self._points) - 1,
            "success": int(self._success()),
            "collided": int(self._collided),
            "distance_to_goal_m": float(np.hypot(*(self._points[-1] - self._pose[:2]))),
            "town_seed": self._town_seed,
        }

    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        rng = self.np_random
        self._town_seed = self.town_seeds[int(rng.integers(len(self.town_seeds)))]
        self._town = self._get_town(self._town_seed)
        if self.max_route_tiles is None:
            route = random_goal_route(self._town, rng, self.min_route_tiles)
        else:
            # Lengths drawn uniformly: most shortest routes are long, so a cut to the maximum
            # alone would nearly always give the longest. A prefix of a shortest route is a
            # shortest route to its own end.
            tiles = int(rng.integers(self.min_route_tiles, self.max_route_tiles + 1))
            route = random_goal_route(self._town, rng, tiles)[:tiles]
        self._points = waypoints(self._town, route, self.waypoint_spacing_m)
        pose = start_pose(self._points)
        r, a = START_JITTER_M * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
        pose += [r * math.cos(a), r * math.sin(a), rng.uniform(-START_YAW_JITTER, START_YAW_JITTER)]
        pose[2] = (pose[2] + math.pi) % (2 * math.pi) - math.pi  # DiffDrive.step's yaw range
        if self.robot.collides(self._town, pose):
            raise ValueError(
                f"PointNavEnv: the start pose {pose.tolist()} collides; the town's roads are too "
                f"narrow for {START_JITTER_M} m of start jitter"
            )
        self._pose = pose
        self._traffic, self._cars = None, None
        if self.traffic_vehicles:
            self._traffic = Traffic(
                self._town,
                self.traffic_vehicles,
                int(rng.integers(2**63)),
                speed_mps=self.traffic_speed_mps,
                clear_of=(pose[0], pose[1], self.robot.radius_m),
            )
            self._travelled = self._traffic.start
            self._cars = self._traffic.boxes_of(self._travelled)
        self._control = np.zeros(2, np.float32)
        self._reached = 0
        self._advance_waypoints()  # only a waypoint spacing under the radius reaches one here
        self._point_value = 1.0 / (len(self._points) - 1 - self._reached)
        self._tick = 0
        self._steps = 0
        self._collided = False
        return self._obs(), self._info()

    def step(
        self, action: np.ndarray | int
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        self._route()
        v, omega = self.velocity(action)
        before = self._reached
        while True:
            nxt = self.robot.step(self._pose, v, omega)
            self._tick += 1
            if self._traffic is not None:
                # Vehicles yield to where the robot is going; running into one is a collision.
                self._travelled, self._cars = self._traffic.advance(
                    self._travelled, self._cars, self.robot.dt, nxt[:2], self.robot.radius_m
                )
            hit_car = self._cars is not None and disc_overlaps(
                nxt[:2], self.robot.radius_m, self._cars
            )
            if self.robot.collides(self._town, nxt) or hit_car:
                self._collided = True
                break
            self._pose = nxt
            self._advance_waypoints()
            if self._success() or camera_due(self._tick, self.robot.dt):
                break
        self._control = np.array([v, omega], np.float32)
        self._steps += 1
        reward = (self._reached - before) * self._point_value
        terminated = self._collided or self._success()
        truncated = not terminated and self._steps >= self.max_steps
        return self._obs(), float(reward), terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        self._route()
        fpv = self._fpv()
        if not self.render_bev:
            return fpv
        size = self.fpv_size
        grey = np.where(self.bev(size, BEV_METRES) == 1, 0, 230).astype(np.uint8)
        image = np.repeat(grey[..., None], 3, axis=2)
        half = BEV_METRES / 2
        for point in self._points[self._reached + 1 : -1]:
            dx, dy, _ = goal_in_robot_frame(self._pose[None], point)[0]
            if abs(dx) < half and abs(dy) < half:
                image[bev_goal_cell(dx, dy, size=size, metres=BEV_METRES)] = (40, 80, 255)
        dx, dy, _ = goal_in_robot_frame(self._pose[None], self._points[-1])[0]
        image[bev_goal_cell(dx, dy, size=size, metres=BEV_METRES)] = (255, 0, 0)
        image[bev_goal_cell(0.0, 0.0, size=size, metres=BEV_METRES)] = (0, 200, 0)
        return np.concatenate([fpv, image], axis=1)
