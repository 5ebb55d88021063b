"""Differential-drive robot in the town: kinematics, collisions, expert and random driving.

Conventions follow :mod:`navlab.envs.pointnav.town`: world metres with x east, y north; a pose
is ``(x, y, yaw)`` with yaw 0 facing +x, counter-clockwise positive; tiles are ``(ix, iy)``.
An action is ``(v, omega)``: linear speed (m/s, forward positive) and angular speed (rad/s,
counter-clockwise positive). The controller runs at 50 Hz and the camera at 15 Hz (upstream
facts), so a rollout marks the control steps at which a camera frame is captured.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from navlab.envs.pointnav.town import SIDE_STEP, Town

CONTROL_HZ = 50.0
CAMERA_HZ = 15.0

Tile = tuple[int, int]


@dataclass(frozen=True)
class DiffDrive:
    """A differential-drive robot with a circular footprint.

    Attributes:
        radius_m: footprint radius, the disc used for collisions.
        wheel_base_m: distance between the two drive wheels.
        max_linear: |v| limit in m/s.
        max_angular: |omega| limit in rad/s.
        dt: control period in seconds.
    """

    radius_m: float = 0.3
    wheel_base_m: float = 0.4
    max_linear: float = 2.0
    max_angular: float = 2.0
    dt: float = 1.0 / CONTROL_HZ

    def __post_init__(self) -> None:
        for name in ("radius_m", "wheel_base_m", "max_linear", "max_angular", "dt"):
            if not getattr(self, name) > 0:
                raise ValueError(f"DiffDrive.{name}: expected > 0, got {getattr(self, name)}")

    def clip(self, v: float, omega: float) -> tuple[float, float]:
        """(v, omega) clipped to the speed limits."""
        return (
            float(np.clip(v, -self.max_linear, self.max_linear)),
            float(np.clip(omega, -self.max_angular, self.max_angular)),
        )

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """(left, right) wheel rim speeds in m/s that realise (v, omega)."""
        half = self.wheel_base_m / 2
        return v - omega * half, v + omega * half

    def step(self, pose: np.ndarray, v: float, omega: float, dt: float | None = None) -> np.ndarray:
        """Integrate the unicycle model exactly for one control period.

        Constant (v, omega) traces an arc of radius v / omega (a straight line when omega is 0),
        so the closed form has no integration error and any split of a period gives one pose.

        Args:
            pose: (3,) ``(x, y, yaw)``.
            v: linear speed, clipped to the limit.
            omega: angular speed, clipped to the limit.
            dt: seconds; defaults to the control period.

        Returns:
            (3,) the new pose, yaw wrapped to [-pi, pi).
        """
        dt = self.dt if dt is None else dt
        if dt < 0:
            raise ValueError(f"DiffDrive.step: dt must be >= 0, got {dt}")
        v, omega = self.clip(v, omega)
        x, y, yaw = (float(c) for c in pose)
        turn = omega * dt
        if abs(turn) < 1e-12:
            x, y = x + v * dt * math.cos(yaw), y + v * dt * math.sin(yaw)
        else:
            r = v / omega
            x += r * (math.sin(yaw + turn) - math.sin(yaw))
            y -= r * (math.cos(yaw + turn) - math.cos(yaw))
        return np.array([x, y, _wrap(yaw + turn)])

    def collides(self, town: Town, pose: np.ndarray) -> bool:
        """Whether the footprint disc at a pose overlaps an obstacle or leaves the town.

        Exact disc-versus-box distances, so no obstacle slips between sample points.

        Args:
            town: the town.
            pose: (3,) ``(x, y, yaw)``; only the position matters.

        Returns:
            True on a collision.
        """
        x, y, r = float(pose[0]), float(pose[1]), self.radius_m
        width, height = town.extent_m
        if x - r < 0 or y - r < 0 or x + r > width or y + r > height:
            return True
        return bool(disc_overlaps(np.array([x, y]), r, town.boxes))


def disc_overlaps(xy: np.ndarray, radius: float, boxes: np.ndarray) -> np.ndarray:
    """Whether discs overlap any of their boxes (exact disc-versus-box distance).

    Args:
        xy: (..., 2) disc centres.
        radius: disc radius.
        boxes: (..., M, 5) ``[xmin, ymin, xmax, ymax, height]`` per disc, or (M, 5) shared.

    Returns:
        (...) bool, True where the disc comes closer than ``radius`` to a box's footprint.
    """
    x, y = np.asarray(xy)[..., 0, None], np.asarray(xy)[..., 1, None]
    b = np.asarray(boxes)
    dx = np.maximum(np.maximum(b[..., 0] - x, x - b[..., 2]), 0.0)
    dy = np.maximum(np.maximum(b[..., 1] - y, y - b[..., 3]), 0.0)
    return (dx * dx + dy * dy < radius * radius).any(axis=-1)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def _neighbours(town: Town, tile: Tile) -> Iterator[Tile]:
    mask = int(town.openings[tile[1], tile[0]])
    for side, (dx, dy) in enumerate(SIDE_STEP):
        if mask >> side & 1:
            yield tile[0] + dx, tile[1] + dy


def _check_tile(town: Town, tile: Tile, where: str) -> Tile:
    nx, ny = town.size
    if len(tile) != 2 or not (0 <= tile[0] < nx and 0 <= tile[1] < ny):
        raise ValueError(f"{where}: tile {tuple(tile)} is outside the town's {nx}x{ny} tiles")
    return int(tile[0]), int(tile[1])


def _bfs(town: Town, start: Tile) -> dict[Tile, Tile | None]:
    """Each tile reachable from start by road, mapped to its BFS parent (start maps to None)."""
    parent: dict[Tile, Tile | None] = {start: None}
    queue = deque([start])
    while queue:
        tile = queue.popleft()
        for nxt in _neighbours(town, tile):
            if nxt not in parent:
                parent[nxt] = tile
                queue.append(nxt)
    return parent


def _path(parent: dict[Tile, Tile | None], goal: Tile) -> list[Tile]:
    route = [goal]
    while (prev := parent[route[-1]]) is not None:
        route.append(prev)
    return route[::-1]


def tile_route(town: Town, start: Tile, goal: Tile) -> list[Tile]:
    """A shortest route of tiles joined by road from start to goal (breadth-first search).

    Args:
        town: the town.
        start: ``(ix, iy)`` first tile.
        goal: ``(ix, iy)`` last tile.

    Returns:
        The tiles from start to goal inclusive.
    """
    start = _check_tile(town, start, "tile_route")
    goal = _check_tile(town, goal, "tile_route")
    parent = _bfs(town, start)
    if goal not in parent:
        raise ValueError(f"tile_route: no road connects tile {start} to tile {goal}")
    return _path(parent, goal)


def random_goal_route(town: Town, rng: np.random.Generator, min_tiles: int = 2) -> list[Tile]:
    """A shortest route between a random start tile and a random goal at least min_tiles away.

    Args:
        town: the town.
        rng: source of the start and goal choice.
        min_tiles: least number of tiles on the route, start and goal included.

    Returns:
        The route, as :func:`tile_route` gives it.
    """
    if min_tiles < 1:
        raise ValueError(f"random_goal_route: min_tiles must be >= 1, got {min_tiles}")
    nx, ny = town.size
    for k in rng.permutation(nx * ny):
        start = (int(k % nx), int(k // nx))
        parent = _bfs(town, start)
        routes = [r for r in (_path(parent, g) for g in parent) if len(r) >= min_tiles]
        if routes:
            return routes[int(rng.integers(len(routes)))]
    raise ValueError(f"random_goal_route: no route in the town spans {min_tiles} tiles")


def waypoints(town: Town, route: list[Tile], spacing_m: float) -> np.ndarray:
    """Evenly spaced points along the road centre line of a route.

    The centre line runs straight from each tile's centre to the midpoint of the edge it shares
    with the next tile, then on to that tile's centre, which follows the road arms exactly.

    Args:
        town: the town.
        route: tiles, consecutive ones joined by road (as :func:`tile_route` gives them).
        spacing_m: most distance between neighbouring points; the ends are kept exactly.

    Returns:
        (N, 2) world points from the first tile's centre to the last one's.
    """
    if spacing_m <= 0:
        raise ValueError(f"waypoints: spacing_m must be > 0, got {spacing_m}")
    if not route:
        raise ValueError("waypoints: the route is empty")
    tiles = [_check_tile(town, t, "waypoints") for t in route]
    for a, b in zip(tiles[:-1], tiles[1:], strict=True):
        if b not in _neighbours(town, a):
            raise ValueError(f"waypoints: tiles {a} and {b} are not joined by a road")
    centres = (np.array(tiles, dtype=np.float64) + 0.5) * town.tile_m
    corners = [centres[0]]
    for c0, c1 in zip(centres[:-1], centres[1:], strict=True):
        corners += [(c0 + c1) / 2, c1]
    poly = np.array(corners)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    s = np.linspace(0.0, arc[-1], math.ceil(arc[-1] / spacing_m - 1e-9) + 1)
    return np.stack([np.interp(s, arc, poly[:, 0]), np.interp(s, arc, poly[:, 1])], axis=1)


def start_pose(points: np.ndarray) -> np.ndarray:
    """(3,) pose at the first waypoint facing the second (east when there is only one)."""
    if len(points) < 2:
        return np.array([points[0][0], points[0][1], 0.0])
    d = points[1] - points[0]
    return np.array([points[0][0], points[0][1], math.atan2(d[1], d[0])])


def follow(
    robot: DiffDrive,
    pose: np.ndarray,
    points: np.ndarray,
    *,
    lookahead_m: float = 4.0,
    speed: float = 1.5,
) -> tuple[float, float]:
    """Pure pursuit: the action that steers along an arc through a point lookahead_m ahead.

    The carrot is the first waypoint at least lookahead_m away beyond the nearest one (else
    the last). The arc through it has curvature 2 y / L^2 (y its lateral offset in the robot
    frame, L its distance). The robot slows linearly within lookahead_m of the goal, and when
    omega would exceed the limit both speeds shrink so the arc is kept.

    Args:
        robot: the robot, for its speed limits.
        pose: (3,) current ``(x, y, yaw)``.
        points: (N, 2) waypoints in driving order.
        lookahead_m: carrot distance.
        speed: cruise linear speed in m/s.

    Returns:
        ``(v, omega)`` within the robot's limits.
    """
    if lookahead_m <= 0 or speed <= 0:
        raise ValueError(f"follow: lookahead_m and speed must be > 0, got {lookahead_m}, {speed}")
    xy, yaw = np.asarray(pose[:2], dtype=np.float64), float(pose[2])
    dist = np.linalg.norm(points - xy, axis=1)
    nearest = int(np.argmin(dist))
    ahead = np.nonzero(dist[nearest:] >= lookahead_m)[0]
    carrot = points[nearest + ahead[0]] if len(ahead) else points[-1]
    dx, dy = carrot - xy
    c, s = math.cos(yaw), math.sin(yaw)
    lateral = -s * dx + c * dy
    length_sq = dx * dx + dy * dy
    v = min(speed, robot.max_linear) * min(1.0, dist[-1] / lookahead_m)
    omega = v * 2.0 * lateral / length_sq if length_sq > 0 else 0.0
    if abs(omega) > robot.max_angular:
        v, omega = v * robot.max_angular / abs(omega), math.copysign(robot.max_angular, omega)
    return v, omega


def camera_due(step: int, dt: float = 1.0 / CONTROL_HZ, camera_hz: float = CAMERA_HZ) -> bool:
    """Whether a camera frame is captured at a control step.

    The camera clock starts with a frame at step 0 and fires again each time it passes another
    1 / camera_hz seconds, so over one second at 50 Hz control a 15 Hz camera fires 15 times.
    """
    ticks = step * dt * camera_hz
    return step == 0 or math.floor(ticks + 1e-9) > math.floor(ticks - dt * camera_hz + 1e-9)


@dataclass(frozen=True)
class Step:
    """One control step of a rollout.

    Attributes:
        index: control step number from 0.
        pose: (3,) pose at the start of the step, when the action is chosen.
        action: (2,) ``(v, omega)`` applied for one control period (after clipping).
        next_pose: (3,) pose at the end of the step.
        frame_due: whether the camera captures a frame at ``pose``.
        collided: whether ``next_pose`` collides; such a step is the rollout's last.
    """

    index: int
    pose: np.ndarray
    action: np.ndarray
    next_pose: np.ndarray
    frame_due: bool
    collided: bool


def _rollout(
    town: Town,
    robot: DiffDrive,
    pose: np.ndarray,
    policy: Callable[[int, np.ndarray], tuple[float, float] | None],
    steps: int,
    camera_hz: float,
) -> Iterator[Step]:
    """Steps chosen by policy(index, pose) until it returns None, a collision, or steps."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (3,):
        raise ValueError(f"rollout: pose must be (x, y, yaw), got shape {pose.shape}")
    if robot.collides(town, pose):
        raise ValueError(f"rollout: the start pose {tuple(pose.tolist())} collides")
    for i in range(steps):
        action = policy(i, pose)
        if action is None:
            return
        action = np.array(robot.clip(*action))
        nxt = robot.step(pose, *action)
        hit = robot.collides(town, nxt)
        yield Step(i, pose, action, nxt, camera_due(i, robot.dt, camera_hz), hit)
        if hit:
            return
        pose = nxt


def drive(
    town: Town,
    robot: DiffDrive,
    pose: np.ndarray,
    points: np.ndarray,
    *,
    steps: int,
    lookahead_m: float = 4.0,
    speed: float = 1.5,
    goal_tol_m: float = 0.5,
    camera_hz: float = CAMERA_HZ,
) -> Iterator[Step]:
    """Drive along waypoints with :func:`follow` (the expert).

    Args:
        town: the town.
        robot: the robot.
        pose: (3,) start pose, which must be collision-free.
        points: (N, 2) waypoints, the last one the goal.
        steps: most control steps.
        lookahead_m: pure-pursuit carrot distance.
        speed: cruise speed in m/s.
        goal_tol_m: the rollout ends once the robot is this close to the goal.
        camera_hz: camera frame rate.

    Yields:
        One :class:`Step` per control step; it stops at the goal, at a collision, or after steps.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0:
        raise ValueError("drive: no waypoints")

    def expert(_: int, p: np.ndarray) -> tuple[float, float] | None:
        if np.linalg.norm(points[-1] - p[:2]) < goal_tol_m:
            return None
        return follow(robot, p, points, lookahead_m=lookahead_m, speed=speed)

    return _rollout(town, robot, pose, expert, steps, camera_hz)


def replay(
    town: Town,
    robot: DiffDrive,
    pose: np.ndarray,
    actions: np.ndarray,
    *,
    camera_hz: float = CAMERA_HZ,
) -> Iterator[Step]:
    """Apply a fixed action sequence (e.g. :func:`random_actions`), stopping at a collision.

    Args:
        town: the town.
        robot: the robot.
        pose: (3,) start pose, which must be collision-free.
        actions: (T, 2) ``(v, omega)`` per control step.
        camera_hz: camera frame rate.

    Yields:
        One :class:`Step` per action until the first collision (included).
    """
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim != 2 or actions.shape[1] != 2:
        raise ValueError(f"replay: actions must be (T, 2), got shape {actions.shape}")
    return _rollout(town, robot, pose, lambda i, _: tuple(actions[i]), len(actions), camera_hz)


def random_actions(
    rng: np.random.Generator,
    robot: DiffDrive,
    steps: int,
    *,
    mean_speed: float | None = None,
    theta: float = 1.0,
    sigma_v: float = 0.5,
    sigma_omega: float = 1.0,
) -> np.ndarray:
    """Smooth random actions: independent Ornstein-Uhlenbeck processes for v and omega.

    Each process reverts to its mean at rate theta (1/s) with diffusion sigma, discretised
    exactly at the control period, so the lag-k autocorrelation is exp(-theta k dt) and the
    stationary std is sigma / sqrt(2 theta). v starts at its mean and is kept in
    [0, max_linear] (the camera looks forward); omega starts at 0 and is clipped to the limit.

    Args:
        rng: noise source.
        robot: the robot, for its control period and limits.
        steps: number of actions.
        mean_speed: mean linear speed; half the robot's limit by default.
        theta: mean-reversion rate in 1/s.
        sigma_v: linear-speed diffusion in m/s per sqrt(s).
        sigma_omega: angular-speed diffusion in rad/s per sqrt(s).

    Returns:
        (steps, 2) float ``(v, omega)``.
    """
    if steps < 0 or theta <= 0:
        raise ValueError(f"random_actions: need steps >= 0 and theta > 0, got {steps}, {theta}")
    mean = np.array([robot.max_linear / 2 if mean_speed is None else mean_speed, 0.0])
    decay = math.exp(-theta * robot.dt)
    scale = np.array([sigma_v, sigma_omega]) * math.sqrt((1 - decay**2) / (2 * theta))
    noise = rng.standard_normal((steps, 2)) * scale
    out = np.empty((steps, 2))
    state = mean.copy()
    for i in range(steps):
        out[i] = state
        state = mean + (state - mean) * decay + noise[i]
    out[:, 0] = out[:, 0].clip(0.0, robot.max_linear)
    out[:, 1] = out[:, 1].clip(-robot.max_angular, robot.max_angular)
    return out
