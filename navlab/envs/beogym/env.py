"""``navlab/BeoGym-v0``: point-goal navigation in Gaussian-splat sectors of the campus (thesis
ch. 5, Algorithm 2).

The outer loop of Fig. 5.2 is the :class:`~navlab.envs.beogym.scene.Scene` (which sector, its
splat and maps, and the transforms of the sequence graph); the inner loop is the terrain motion
model of :mod:`navlab.envs.beogym.motion` and a render of the current sector's splat at the
camera pose. Steps follow ``navlab/PointNav-v0``: one step per 15 Hz camera frame, the action
held over the 50 Hz control steps until the camera is next due.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import Env, spaces

from navlab.campus.maps import FREE, GridMaps
from navlab.envs.beogym.motion import BodyPose, TerrainMotion, intrinsics
from navlab.envs.beogym.render import BACKENDS, render
from navlab.envs.beogym.scene import Scene, SectorData
from navlab.envs.pointnav.dataset import goal_in_robot_frame
from navlab.envs.pointnav.env import action_space, check_modes, command
from navlab.envs.pointnav.robot import DiffDrive, camera_due

BENCHMARK_SIZE = (1280, 720)  # Fig. 5.1's frame (width, height): fpv_size=[1280, 720]
START_TRIES = 32  # start poses tried per reset before giving up


def _cell_points(maps: GridMaps) -> np.ndarray:
    """(N, 3) the centres of the FREE cells of ``maps`` on their ground, in the maps' frame."""
    rows, cols = np.nonzero(maps.occupancy == FREE)
    xy = maps.origin_xy + (np.column_stack([cols, rows]) + 0.5) * maps.resolution_m
    return np.column_stack([xy, maps.elevation[rows, cols].astype(np.float64)])


class BeoGymEnv(Env[dict, np.ndarray]):
    """Drive a terrain-following differential-drive robot through splat sectors to a goal.

    ## Action Space
    As ``navlab/PointNav-v0`` (:class:`~navlab.envs.pointnav.env.PointNavEnv`):
    ``actions="discrete"``: ``Discrete(6)``, the (throttle, steer) pairs of
    :data:`~navlab.envs.pointnav.env.DISCRETE_ACTIONS` (stop, forward, forward-left,
    forward-right, turn left, turn right); ``actions="continuous"``: ``Box(-1, 1, (2,),
    float32)`` (throttle, steer), made ``(v, omega)`` by
    :func:`~navlab.envs.pointnav.env.action_to_velocity` (0..2 m/s forward, -2..2 rad/s,
    positive left). One step holds the action for the 3 or 4 50 Hz control steps until the 15 Hz
    camera is next due; each control step is one :meth:`TerrainMotion.step`.

    ## Observation Space
    ``Dict``: ``pixels`` ``Box(0, 255, (H, W, 3), uint8)`` the FPV rendered from the current
    sector's splat (``fpv_size``: 84 gives 84 x 84, ``[1280, 720]`` the Fig. 5.1 benchmark frame;
    ``hfov_deg`` across the width, the camera ``camera_height_m`` above the ground along the
    body's up axis, looking along its forward axis, so it pitches and rolls with the terrain);
    ``goal`` ``Box(-1, 1, (3,), float32)`` the goal as
    :func:`~navlab.envs.pointnav.dataset.goal_in_robot_frame` gives it in the current sector's
    frame, ``(dx / D, dy / D, heading_error / pi)``, dx metres ahead, dy to the left, D twice the
    largest goal distance, clipped to the bounds.

    ## Rewards
    Progress: each step pays the decrease of the straight-line (3D) distance between the robot's
    ground point and the goal's, divided by that distance at the start, so driving straight to
    the goal earns about 1; reaching it (within ``goal_radius_m``) adds ``success_bonus``. No
    collision penalty: a collision ends the episode and forfeits the rest (PointNav's rule).

    ## Starting State
    Algorithm 2: a random sector of the sequence graph, a random FREE cell of its occupancy map
    (a point within it) where the footprint is clear, a random heading; the goal is the centre
    of a random FREE cell of that sector or an adjacent one whose distance from the start lies in
    ``goal_distance_m`` (reachability by driving is not checked). ``reset(options=...)`` may fix
    ``{"start": [sector, x, y, yaw], "goal": [sector, x, y]}`` (either; sector frames).

    ## Episode End
    Terminates at the goal (``info["success"]`` 1) or at a collision (``info["collided"]`` 1: the
    move would put the robot's centre on a cell that is not FREE, its footprint on an OCCUPIED
    cell, or off every sector's known map; it stays at its last pose), checked at every control
    step; truncated after ``max_steps`` steps. Leaving the current sector's known map onto an
    adjacent one's switches sectors (the edge's transform carries the pose), which is no end.
    ``info`` holds numbers only: ``success``, ``collided``, ``distance_to_goal_m``, ``sector``,
    ``goal_sector``, ``sector_switches`` (this episode) and ``switched`` (this step).

    ## Rendering
    ``render_mode="rgb_array"``: :meth:`render` returns the last FPV.

    Args:
        scene: the session directory holding ``sequence_graph.json`` (or that file); see
            :mod:`navlab.envs.beogym.scene`.
        fpv_size: FPV side in pixels, or ``[width, height]``.
        hfov_deg: horizontal field of view.
        camera_height_m: camera height above the ground.
        actions: ``"discrete"`` or ``"continuous"``.
        max_steps: camera steps before truncation (15 per second).
        goal_distance_m: ``[least, most]`` start-to-goal distance.
        goal_radius_m: how close reaches the goal.
        success_bonus: reward added when the goal is reached.
        backend: renderer, one of :data:`navlab.envs.beogym.render.BACKENDS`.
        background: RGB in [0, 1] behind the splat.
        slope_window_m: side of the ground patch whose plane sets roll and pitch.
        prefetch: load the neighbours of the current sector in the background
            (:meth:`Scene.focus`).
        render_mode: None or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(
        self,
        *,
        scene: str | Path,
        fpv_size: int | Sequence[int] = 84,
        hfov_deg: float = 90.0,
        camera_height_m: float = 1.0,
        actions: str = "discrete",
        max_steps: int = 300,
        goal_distance_m: Sequence[float] = (3.0, 15.0),
        goal_radius_m: float = 1.0,
        success_bonus: float = 1.0,
        backend: str = "cpu",
        background: Sequence[float] = (0.0, 0.0, 0.0),
        slope_window_m: float = 1.0,
        prefetch: bool = True,
        render_mode: str | None = None,
    ) -> None:
        check_modes(self, render_mode, actions)
        if backend not in BACKENDS:
            raise ValueError(
                f"BeoGymEnv: backend must be one of {sorted(BACKENDS)}, got {backend!r}"
            )
        self.width, self.height = self._size(fpv_size)
        if not isinstance(max_steps, int | np.integer) or max_steps < 1:
            raise ValueError(f"BeoGymEnv: max_steps must be an int >= 1, got {max_steps!r}")
        if not goal_radius_m > 0:
            raise ValueError(f"BeoGymEnv: goal_radius_m must be > 0, got {goal_radius_m}")
        lo, hi = (float(v) for v in goal_distance_m)
        if not goal_radius_m <= lo <= hi:
            raise ValueError(
                f"BeoGymEnv: goal_distance_m must be [least, most] with goal_radius_m "
                f"({goal_radius_m}) <= least <= most, got {list(goal_distance_m)}"
            )
        bg = np.asarray(background, dtype=np.float64)
        if bg.shape != (3,):
            raise ValueError(f"BeoGymEnv: background must be an RGB triple, got {background!r}")
        self.render_mode = render_mode
        self.actions = actions
        self.max_steps = int(max_steps)
        self.goal_distance_m = (lo, hi)
        self.goal_radius_m = float(goal_radius_m)
        self.success_bonus = float(success_bonus)
        self.backend = backend
        self.background = tuple(bg.tolist())
        self.motion = TerrainMotion(
            DiffDrive(), slope_window_m=slope_window_m, camera_height_m=camera_height_m
        )
        self.K = intrinsics(self.width, self.height, hfov_deg)
        self.scene = Scene(scene, prefetch=prefetch, warm=self._warm)
        self.action_space = action_space(actions)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Box(0, 255, (self.height, self.width, 3), np.uint8),
                "goal": spaces.Box(-1.0, 1.0, (3,), np.float32),
            }
        )
        self._goal_cells: dict[int, list[tuple[int, np.ndarray, np.ndarray]]] = {}
        self._pose: BodyPose | None = None  # None until reset
        self._goal = (0, np.zeros(3))  # (sector, (3,) ground point in its frame)
        self._start_distance = 1.0
        self._distance = 0.0
        self._frame = np.zeros((self.height, self.width, 3), np.uint8)
        self._tick = 0
        self._steps = 0
        self._switches = 0
        self._switched = False
        self._collided = False

    @staticmethod
    def _size(fpv_size: int | Sequence[int]) -> tuple[int, int]:
        pair = (fpv_size, fpv_size) if isinstance(fpv_size, int | np.integer) else tuple(fpv_size)
        if len(pair) != 2 or not all(isinstance(v, int | np.integer) and v >= 1 for v in pair):
            raise ValueError(
                f"BeoGymEnv: fpv_size must be an int >= 1 or [width, height], got {fpv_size!r}"
            )
        return int(pair[0]), int(pair[1])

    @property
    def pose(self) -> BodyPose:
        """The robot's 6D pose in the current sector's frame."""
        if self._pose is None:
            raise RuntimeError("BeoGymEnv: call reset() before using the episode")
        return self._pose

    @property
    def goal(self) -> tuple[int, np.ndarray]:
        """(sector, (3,) the goal's ground point in that sector's frame)."""
        self.pose  # noqa: B018 - raises before a reset
        return self._goal[0], self._goal[1].copy()

    def goal_here(self) -> np.ndarray:
        """(3,) the goal in the current sector's frame (through the sequence graph)."""
        sector, point = self._goal
        T = self.scene.transform(self.pose.sector, sector)
        return T[:3, :3] @ point + T[:3, 3]

    @property
    def robot(self) -> DiffDrive:
        """The differential drive under the terrain motion model."""
        return self.motion.robot

    def velocity(self, action: np.ndarray | int) -> tuple[float, float]:
        """The (v, omega) an action of this env's action space commands."""
        return command(self, action)

    def _candidates(self, sector: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """Goal cells of ``sector`` and its neighbours: (sector, own-frame points, points in
        ``sector``'s frame)."""
        if sector not in self._goal_cells:
            out = []
            for s in (sector, *self.scene.neighbours(sector)):
                points = _cell_points(self.scene.maps(s))
                T = self.scene.transform(sector, s)
                out.append((s, points, points @ T[:3, :3].T + T[:3, 3]))
            self._goal_cells[sector] = out
        return self._goal_cells[sector]

    def _random_start(self, rng: np.random.Generator, sector: int) -> BodyPose | None:
        maps = self.scene.maps(sector)
        cells = _cell_points(maps)
        for k in rng.permutation(len(cells))[:START_TRIES]:
            x, y = cells[k, :2] + rng.uniform(-0.5, 0.5, 2) * maps.resolution_m
            pose = self.motion.place(maps, sector, x, y, rng.uniform(-math.pi, math.pi))
            if pose is not None:
                return pose
        return None

    def _random_goal(self, rng: np.random.Generator, start: BodyPose) -> tuple | None:
        lo, hi = self.goal_distance_m
        pools = []
        for s, own, here in self._candidates(start.sector):
            d = np.linalg.norm(here - start.xyz, axis=1)
            pools.append((s, own[(d >= lo) & (d <= hi)]))
        total = sum(len(points) for _, points in pools)
        if total == 0:
            return None
        k = int(rng.integers(total))  # uniform over the cells of every sector together
        for s, points in pools:
            if k < len(points):
                return s, points[k]
            k -= len(points)
        raise AssertionError("unreachable")

    def _fixed_start(self, start: Sequence[float]) -> BodyPose:
        if len(start) != 4:
            raise ValueError("BeoGymEnv: reset options['start'] must be [sector, x, y, yaw]")
        sector, x, y, yaw = start
        self.scene.focus(int(sector))
        pose = self.motion.place(self.scene.maps(int(sector)), int(sector), x, y, yaw)
        if pose is None:
            raise ValueError(f"BeoGymEnv: reset options['start'] {list(start)} is not a free pose")
        return pose

    def _fixed_goal(self, goal: Sequence[float]) -> tuple[int, np.ndarray]:
        if len(goal) != 3:
            raise ValueError("BeoGymEnv: reset options['goal'] must be [sector, x, y]")
        sector, x, y = goal
        maps = self.scene.maps(int(sector))
        rows, cols, inside = maps.cell_of(np.array([[x, y]], dtype=np.float64))
        if not inside[0] or maps.occupancy[rows[0], cols[0]] != FREE:
            raise ValueError(f"BeoGymEnv: reset options['goal'] {list(goal)} is not a FREE cell")
        z = float(maps.elevation[rows[0], cols[0]])
        return int(sector), np.array([x, y, z], dtype=np.float64)

    def _draw(self, rng: np.random.Generator) -> tuple[BodyPose, tuple[int, np.ndarray]]:
        ids = self.scene.ids
        for _ in range(START_TRIES):
            sector = ids[int(rng.integers(len(ids)))]
            self.scene.focus(sector)
            start = self._random_start(rng, sector)
            goal = None if start is None else self._random_goal(rng, start)
            if goal is not None:
                return start, goal
        raise ValueError(
            f"BeoGymEnv: found no free start with a FREE goal cell {list(self.goal_distance_m)} m "
            f"away in {START_TRIES} tries ({self.scene.graph_path}); check goal_distance_m"
        )

    def _measure(self) -> float:
        return float(np.linalg.norm(self.goal_here() - self.pose.xyz))

    def _warm(self, sector: SectorData) -> None:
        # A one-pixel frame makes the backend do its per-scene work (render_cpu lays the scene
        # out in a grid on its first frame) on the loading thread, not in the switching step.
        render(sector.gaussians, np.eye(4), self.K, 1, 1, backend=self.backend)

    def _fpv(self) -> np.ndarray:
        pose = self.pose
        image = render(
            self.scene.gaussians(pose.sector),
            self.motion.viewmat(pose),
            self.K,
            self.width,
            self.height,
            background=self.background,
            backend=self.backend,
        )
        return np.round(np.clip(image, 0.0, 1.0) * 255.0).astype(np.uint8)

    def _obs(self) -> dict[str, np.ndarray]:
        self._frame = self._fpv()
        goal = goal_in_robot_frame(self.pose.planar[None], self.goal_here()[:2])[0]
        reach = 2.0 * self.goal_distance_m[1]
        scale = np.array([reach, reach, math.pi])
        return {"pixels": self._frame.copy(), "goal": (goal / scale).clip(-1, 1).astype(np.float32)}

    def _success(self) -> bool:
        return self._distance < self.goal_radius_m

    def _info(self) -> dict[str, Any]:
        # Numbers only: TorchRL's vector wrapper stacks info values.
        return {
            "success": int(self._success()),
            "collided": int(self._collided),
            "distance_to_goal_m": self._distance,
            "sector": self.pose.sector,
            "goal_sector": self._goal[0],
            "sector_switches": self._switches,
            "switched": int(self._switched),
        }

    def reset(
        self, *, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"start", "goal"}
        if unknown:
            raise ValueError(f"BeoGymEnv: reset options: unknown keys {sorted(unknown)}")
        if "start" in options:
            start = self._fixed_start(options["start"])
            goal = self._random_goal(self.np_random, start) if "goal" not in options else None
            if goal is None and "goal" not in options:
                raise ValueError(
                    f"BeoGymEnv: no FREE goal cell {list(self.goal_distance_m)} m from reset "
                    f"options['start'] {list(options['start'])}"
                )
        else:
            start, goal = self._draw(self.np_random)
        self._pose = start
        self._goal = self._fixed_goal(options["goal"]) if "goal" in options else goal
        self._distance = self._measure()
        self._start_distance = max(self._distance, 1e-6)
        self._tick = self._steps = self._switches = 0
        self._switched = self._collided = False
        return self._obs(), self._info()

    def step(
        self, action: np.ndarray | int
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        pose = self.pose
        v, omega = self.velocity(action)
        before = self._distance
        self._switched = False
        while True:
            nxt, hit = self.motion.step(self.scene, pose, v, omega)
            self._tick += 1
            if hit:
                self._collided = True
                break
            if nxt.sector != pose.sector:
                self._switches += 1
                self._switched = True
                self.scene.focus(nxt.sector)
            pose = self._pose = nxt
            self._distance = self._measure()
            if self._success() or camera_due(self._tick, self.motion.robot.dt):
                break
        self._steps += 1
        reward = (before - self._distance) / self._start_distance
        reward += self.success_bonus if self._success() else 0.0
        terminated = self._collided or self._success()
        truncated = not terminated and self._steps >= self.max_steps
        return self._obs(), float(reward), terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        self.pose  # noqa: B018 - raises before a reset
        return self._frame.copy()

    def close(self) -> None:
        self.scene.close()
