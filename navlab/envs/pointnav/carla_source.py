"""Records the FPV/BEV dataset of :mod:`.dataset` from a CARLA server (``data=carla_fpv_bev``).

The thesis trained the BEV world model on FPV/BEV pairs collected in CARLA with a
differential-drive robot, weather randomisation and traffic (ch. 2.3.2). This recorder drives
an ego actor in a running CARLA server and writes the same rows, columns and manifest as
:func:`~navlab.envs.pointnav.dataset.record_fpv_bev` (through its
:func:`~navlab.envs.pointnav.dataset.write_fpv_bev`), so the same datamodules read either.

Frames. The pose is stored in navlab's right-handed frame: CARLA is left-handed (x forward,
y right, z up, yaw clockwise seen from above, in degrees), so a CARLA ``(x, y, yaw)`` is stored
as ``(x, -y, -radians(yaw))``; yaw is then counter-clockwise and ``goal`` (forward, left) means
what it means in the procedural town.

Driving. The world runs in synchronous mode at ``fps`` (``fixed_delta_seconds = 1 / fps``),
one row per tick, and the ego is kinematic: physics off, ``set_transform`` each tick to the
pose of a :class:`~navlab.envs.pointnav.robot.DiffDrive` integrated over the tick, kept level
on the height of the nearest road or sidewalk lane. So control runs at the camera rate here,
not at the procedural recorder's 50 Hz. Expert episodes follow a route of map waypoints
(``Waypoint.next``, a seeded branch at each fork) by pure pursuit; random episodes play smooth
random actions from a spawn point. Leaving the map's driving and sidewalk lanes plays the part
of a collision: it ends the episode (``truncated``). Each episode is planned from the map
alone before any tick, so it depends on ``(seed, episode)`` and the town only, and a resumed
recording replans a cut episode and continues it. Traffic is not replayed: after a resume the
other vehicles and walkers differ from an unbroken run (poses, actions and weather do not).

Views. The FPV is ``sensor.camera.rgb`` at ``camera_height_m`` above the ground, at the front
of the ego's bounding box (so it never sees the ego), ``fov_deg`` horizontal. The BEV is a
``sensor.camera.semantic_segmentation`` looking straight down (pitch -90) from
:func:`bev_camera_height` above the ground, ``bev_size`` pixels square: looking down, the
image's top is the ego's forward and its left column the ego's left, the orientation of
:func:`~navlab.envs.pointnav.render.render_bev`, and pixel (i, j)'s ray meets the ground at
exactly that BEV cell's centre. A cell is 1 (occupied, as in ``render_bev``) unless its tag is
one of :data:`FREE_LABELS`. The approximation: it is a pinhole, not an orthographic camera,
so only the ground plane is at BEV scale. Anything above the ground appears larger and pushed
outwards from the centre, so a tall object can hide free ground behind it (from the centre's
point of view) but never the free ground between it and the robot; trees and bridges over a
road hide it. Cells under the ego's own body, the footprint scaled by that magnification, are
free: the robot stands there, and the camera would otherwise see its roof.

Written against the Python API of CARLA 0.9.13-0.9.15 (``CityObjectLabel``, seeded Traffic
Manager and walkers); no server was at hand to run it, the tests drive a fake ``carla``.

Road classes (:data:`~navlab.envs.pointnav.town.ROAD_CLASSES`), from the driving lane nearest
the robot (:func:`road_class`): inside a junction, its arms (distinct directions of the lanes
entering and leaving it) give ``intersection`` (4 or more), ``t_junction`` (3) or
``dead_end`` (1 or none); elsewhere, and in a 2-arm junction, the lane's heading change from
``ROAD_HORIZON_M`` behind the robot to ``ROAD_HORIZON_M`` ahead along its direction of travel:
under 45 degrees ``straight`` (the straightest continuation counts at a fork), else
``left_turn`` / ``right_turn``; no lane ahead is a ``dead_end``.
"""

from __future__ import annotations

import contextlib
import json
import math
import queue
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

import navlab
from navlab.envs.pointnav.dataset import (
    EXPERT_SPEED,
    EXPERT_TIME_FACTOR,
    EXPERT_TIME_MARGIN_S,
    GOAL_TOL_M,
    START_YAW_JITTER,
    WAYPOINT_SPACING_M,
    PlannedEpisode,
    check_recording_args,
    episode_rows,
    write_fpv_bev,
)
from navlab.envs.pointnav.render import _bev_offsets
from navlab.envs.pointnav.robot import (
    DiffDrive,
    _wrap,
    drive,
    random_actions,
    replay,
    start_pose,
)
from navlab.envs.pointnav.town import (
    DEAD_END,
    INTERSECTION,
    LEFT_TURN,
    RIGHT_TURN,
    STRAIGHT,
    T_JUNCTION,
)

# carla.CityObjectLabel names of the free ground: looked up by name because their numbers
# changed in CARLA 0.9.14 (Roads 7 -> 1, Sidewalks 8 -> 2, RoadLines 6 -> 24).
FREE_LABELS = ("Roads", "Sidewalks", "RoadLines")
ROUTE_M = (40.0, 150.0)  # range of an expert route's length
ROAD_HORIZON_M = 10.0  # half the procedural town's tile: how far a lane's turn is looked for
_ARM_TOL = math.pi / 4  # lane directions closer than this belong to one junction arm
_LOAD_TIMEOUT_S = 120.0  # loading a town takes far longer than one RPC
_MISSING = (
    "data=carla_fpv_bev needs the CARLA Python API (pip install carla==<server version>) and a "
    "running CARLA server at {host}:{port}"
)

ClientFactory = Callable[[str, int, float], Any]


def _import_carla(host: str, port: int) -> ModuleType:
    try:
        import carla
    except ImportError as err:
        raise ImportError(_MISSING.format(host=host, port=port)) from err
    return carla


def _client(host: str, port: int, timeout_s: float) -> Any:
    """The default ``client_factory``: a ``carla.Client`` with its RPC timeout set."""
    import carla

    client = carla.Client(host, port)
    client.set_timeout(timeout_s)
    return client


def bev_camera_height(bev_metres: float, fov_deg: float) -> float:
    """Height above the ground at which a pinhole of ``fov_deg`` covers ``bev_metres`` of it."""
    return bev_metres / (2.0 * math.tan(math.radians(fov_deg) / 2.0))


def _bgra(image: Any) -> np.ndarray:
    """(H, W, 4) uint8 view of a ``carla.Image`` (its ``raw_data`` is 32-bit BGRA pixels)."""
    return np.frombuffer(image.raw_data, dtype=np.uint8).reshape(image.height, image.width, 4)


def rgb_of(image: Any) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a ``sensor.camera.rgb`` image."""
    return _bgra(image)[..., 2::-1]


def tags_of(image: Any) -> np.ndarray:
    """(H, W) uint8 semantic tags of a ``sensor.camera.semantic_segmentation`` image.

    The raw semantic image carries the tag in the red channel.
    """
    return _bgra(image)[..., 2]


def footprint_cells(
    size: int,
    metres: float,
    box_centre: tuple[float, float],
    box_extent: tuple[float, float],
    magnification: float,
) -> np.ndarray:
    """The BEV cells whose centres fall on a box around the robot, as the camera sees it.

    Args:
        size: BEV side in cells.
        metres: BEV side in metres.
        box_centre: (forward, right) of the box centre from the robot, metres.
        box_extent: (forward, right) half sizes, metres.
        magnification: how much larger than on the ground the camera sees the box.

    Returns:
        (size, size) bool.
    """
    forward, right = _bev_offsets(int(size), float(metres))
    (cf, cr), (ef, er) = box_centre, box_extent
    m = magnification
    return (np.abs(forward - cf * m) <= ef * m) & (np.abs(right - cr * m) <= er * m)


def _yaw(waypoint: Any) -> float:
    """A waypoint's heading in navlab's frame (radians, counter-clockwise)."""
    return -math.radians(waypoint.transform.rotation.yaw)


def _arms(junction: Any, lane_type: Any) -> int:
    """Distinct directions in which a junction's lanes enter or leave it."""
    out = []
    for start, end in junction.get_waypoints(lane_type):
        out += [_yaw(start) + math.pi, _yaw(end)]  # entering traffic comes from behind its yaw
    if not out:
        return 0
    angles = np.sort(np.mod(out, 2 * math.pi))
    gaps = np.diff(np.append(angles, angles[0] + 2 * math.pi))
    return max(1, int(np.count_nonzero(gaps > _ARM_TOL)))


def road_class(waypoint: Any, yaw: float, lane_type: Any, horizon_m: float = ROAD_HORIZON_M) -> int:
    """The road-layout class at a driving-lane waypoint for a robot heading ``yaw``.

    See the module docstring for the rules.

    Args:
        waypoint: the driving-lane ``carla.Waypoint`` nearest the robot.
        yaw: the robot's heading in navlab's frame (radians, counter-clockwise).
        lane_type: ``carla.LaneType.Driving``, for the junction's lanes.
        horizon_m: how far behind and ahead the lane's turn is measured.

    Returns:
        An index into :data:`~navlab.envs.pointnav.town.ROAD_CLASSES`.
    """
    if waypoint.is_junction:
        arms = _arms(waypoint.get_junction(), lane_type)
        if arms >= 4:
            return INTERSECTION
        if arms == 3:
            return T_JUNCTION
        if arms <= 1:
            return DEAD_END
    along = math.cos(yaw - _yaw(waypoint)) >= 0  # driving with the lane, not against it
    ahead = waypoint.next(horizon_m) if along else waypoint.previous(horizon_m)
    behind = waypoint.previous(horizon_m) if along else waypoint.next(horizon_m)
    if not ahead:
        return DEAD_END
    # The lane's yaws are along the lane: against it, both flip by pi and the difference holds.
    origin = _yaw(behind[0]) if behind else _yaw(waypoint)
    turn = min((_wrap(_yaw(w) - origin) for w in ahead), key=abs)
    if abs(turn) < math.pi / 4:
        return STRAIGHT
    return LEFT_TURN if turn > 0 else RIGHT_TURN


def random_weather(rng: np.random.Generator) -> dict[str, float]:
    """Seeded ``carla.WeatherParameters`` keywords: daylight, any cloud, sometimes rain."""
    rain = rng.random() < 0.3
    wet = rng.uniform(0.0, 100.0, size=3) * rain
    return {
        "cloudiness": float(rng.uniform(0.0, 100.0)),
        "precipitation": float(wet[0]),
        "precipitation_deposits": float(wet[1]),
        "wetness": float(wet[2]),
        "wind_intensity": float(rng.uniform(0.0, 100.0)),
        "sun_azimuth_angle": float(rng.uniform(0.0, 360.0)),
        "sun_altitude_angle": float(rng.uniform(10.0, 90.0)),
        "fog_density": float(rng.uniform(0.0, 30.0)),
    }


def town_number(name: str) -> int:
    """The ``town`` column's value for a CARLA town: 1 for "Town01", 10 for "Town10HD_Opt"."""
    match = re.fullmatch(r"Town(\d+)\w*", name)
    if match is None:
        raise ValueError(f"town: expected CARLA town names like 'Town01', got {name!r}")
    return int(match.group(1))


class _Lanes:
    """The loaded town's map, as :func:`drive` and :func:`replay` see the world.

    Their ``town`` argument only reaches :meth:`_LaneBound.collides`, which asks :meth:`off`.
    """

    def __init__(self, carla: ModuleType, cmap: Any) -> None:
        self.map = cmap
        self._location = carla.Location
        self.driving = carla.LaneType.Driving
        self.walkable = carla.LaneType.Driving | carla.LaneType.Sidewalk
        self.z = 0.0  # the ground height the last query found (towns have hills and bridges)

    def _at(self, pose: np.ndarray) -> Any:
        return self._location(x=float(pose[0]), y=-float(pose[1]), z=self.z)

    def off(self, pose: np.ndarray) -> bool:
        """Whether a pose is off every driving and sidewalk lane."""
        wp = self.map.get_waypoint(self._at(pose), project_to_road=False, lane_type=self.walkable)
        if wp is None:
            return True
        self.z = wp.transform.location.z
        return False

    def annotate(self, pose: np.ndarray, z: float) -> tuple[np.ndarray, np.ndarray]:
        """Ground height and road class along an episode's (F, 3) poses from height ``z``."""
        self.z = z
        heights, classes = np.empty(len(pose)), np.empty(len(pose), np.int64)
        for i, p in enumerate(pose):
            ground = self.map.get_waypoint(self._at(p), lane_type=self.walkable)
            self.z = heights[i] = ground.transform.location.z
            lane = self.map.get_waypoint(self._at(p), lane_type=self.driving)
            classes[i] = road_class(lane, float(p[2]), self.driving)
        return heights, classes


@dataclass(frozen=True)
class _LaneBound(DiffDrive):
    """A :class:`DiffDrive` whose collision is leaving the map's lanes (``town``: _Lanes)."""

    def collides(self, town: Any, pose: np.ndarray) -> bool:
        return town.off(pose)


def _route(lanes: _Lanes, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """(N, 2) waypoints of a seeded route from a spawn point, in navlab's frame; start height."""
    spawns = lanes.map.get_spawn_points()
    for k in rng.permutation(len(spawns)):
        wp = lanes.map.get_waypoint(spawns[k].location, lane_type=lanes.driving)
        route, target = [wp], rng.uniform(*ROUTE_M)
        while len(route) * WAYPOINT_SPACING_M < target:
            nxt = route[-1].next(WAYPOINT_SPACING_M)
            if not nxt:
                break
            route.append(nxt[int(rng.integers(len(nxt)))])
        if len(route) >= 2:
            locs = [w.transform.location for w in route]
            return np.array([[p.x, -p.y] for p in locs]), locs[0].z
    raise ValueError(f"{lanes.map.name}: no spawn point is on a lane that leads anywhere")


def _plan_rows(
    lanes: _Lanes,
    robot: _LaneBound,
    rng: np.random.Generator,
    *,
    expert: bool,
    episode_s: float,
    fps: float,
) -> dict[str, Any]:
    """One episode in the loaded town: episode_rows plus per-row ``z`` and ``road_class``."""
    if expert:
        points, z = _route(lanes, rng)
        length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
        seconds = EXPERT_TIME_FACTOR * length / EXPERT_SPEED + EXPERT_TIME_MARGIN_S
        lanes.z = z
        steps = drive(
            lanes,
            robot,
            start_pose(points),
            points,
            steps=math.ceil(seconds * fps),
            speed=EXPERT_SPEED,
            goal_tol_m=GOAL_TOL_M,
            camera_hz=fps,
        )
        rows = episode_rows(list(steps), points[-1])
    else:
        spawns = lanes.map.get_spawn_points()
        wp = lanes.map.get_waypoint(
            spawns[int(rng.integers(len(spawns)))].location, lane_type=lanes.driving
        )
        at = wp.transform.location
        yaw = _yaw(wp) + rng.uniform(-START_YAW_JITTER, START_YAW_JITTER)
        actions = random_actions(rng, robot, math.ceil(episode_s * fps))
        z = lanes.z = at.z
        steps = replay(lanes, robot, np.array([at.x, -at.y, yaw]), actions, camera_hz=fps)
        rows = episode_rows(list(steps), None)
    rows["z"], rows["road_class"] = lanes.annotate(rows["pose"], z)
    return rows


class _Frames:
    """A sensor's listen callback and the queue its images wait in until their tick."""

    def __init__(self, name: str, where: str, timeout_s: float) -> None:
        self.name, self.where, self.timeout_s = name, where, timeout_s
        self.queue: queue.Queue[Any] = queue.Queue()

    def __call__(self, image: Any) -> None:
        self.queue.put(image)

    def get(self, frame: int) -> Any:
        while True:
            try:
                image = self.queue.get(timeout=self.timeout_s)
            except queue.Empty:
                raise TimeoutError(
                    f"{self.name}: no image of frame {frame} within {self.timeout_s} s from the "
                    f"CARLA server at {self.where}"
                ) from None
            if image.frame == frame:
                return image


class _Session:
    """Synchronous mode, the loaded town and every actor spawned in it; all undone on exit.

    Leaving the ``with`` block (normally or by an exception) destroys the actors, takes the
    Traffic Manager out of synchronous mode and restores the world's settings and weather; the
    last loaded town stays loaded.
    """

    def __init__(self, carla: ModuleType, client: Any, where: str, **cfg: Any) -> None:
        self.carla, self.client, self.where, self.cfg = carla, client, where, cfg
        self.free = np.array([int(getattr(carla.CityObjectLabel, n)) for n in FREE_LABELS])
        self._stack = contextlib.ExitStack()
        self._actors = contextlib.ExitStack()  # the current town's actors
        self._name: str | None = None
        self._lanes: _Lanes | None = None
        self._weather: dict[str, float] | None = None

    def __enter__(self) -> _Session:
        world = self.client.get_world()
        original, weather = world.get_settings(), world.get_weather()
        self._original = original
        self._stack.callback(lambda: self.client.get_world().apply_settings(original))
        if self.cfg["weather_randomise"]:
            self._stack.callback(lambda: self.client.get_world().set_weather(weather))
        self._stack.callback(self._actors.close)  # the actors go first (callbacks run LIFO)
        try:
            self._sync(world)
        except BaseException:
            self._stack.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

    def _sync(self, world: Any) -> None:
        settings = world.get_settings()
        settings.synchronous_mode = True
        settings.fixed_delta_seconds = 1.0 / self.cfg["fps"]
        world.apply_settings(settings)

    def lanes(self, name: str) -> _Lanes:
        """The town ``name``, loaded (when another one is) and populated on first use."""
        if name == self._name and self._lanes is not None:
            return self._lanes
        self._actors.close()
        world = self.client.get_world()
        cmap = world.get_map()  # a map name is a path: "Carla/Maps/Town01"
        if cmap.name.split("/")[-1] != name:
            # Loading in synchronous mode can stall: load asynchronously, then resume.
            world.apply_settings(self._original)
            self.client.set_timeout(max(self.cfg["timeout_s"], _LOAD_TIMEOUT_S))
            self.client.load_world(name)
            self.client.set_timeout(self.cfg["timeout_s"])
            world = self.client.get_world()
            self._sync(world)
            cmap = world.get_map()
        self.world, self._name, self._weather = world, name, None
        self._lanes = _Lanes(self.carla, cmap)
        self._populate(town_number(name))
        return self._lanes

    def _spawn(self, blueprint: Any, transform: Any, attach_to: Any = None) -> Any:
        actor = self.world.spawn_actor(blueprint, transform, attach_to=attach_to)
        self._actors.callback(actor.destroy)
        return actor

    def _populate(self, town: int) -> None:
        cfg, carla = self.cfg, self.carla
        library = self.world.get_blueprint_library()
        spawns = self._lanes.map.get_spawn_points()
        rng = np.random.default_rng([cfg["seed"], town, 1])
        try:
            ego_bp = library.find(cfg["ego_blueprint"])
        except IndexError:
            raise ValueError(
                f"ego_blueprint: the CARLA server at {self.where} has no blueprint "
                f"{cfg['ego_blueprint']!r}"
            ) from None
        if ego_bp.has_attribute("role_name"):
            ego_bp.set_attribute("role_name", "hero")
        order = rng.permutation(len(spawns))
        ego = None
        for k in order:
            ego = self.world.try_spawn_actor(ego_bp, spawns[k])
            if ego is not None:
                self._actors.callback(ego.destroy)
                break
        if ego is None:
            raise RuntimeError(f"{self._name}: the ego {cfg['ego_blueprint']} fits no spawn point")
        ego.set_simulate_physics(False)
        self.ego = ego
        box = ego.bounding_box
        # The actor's origin above the bottom of its box: 0 for vehicles, half a walker's height.
        self.lift = box.extent.z - box.location.z
        bev_h = bev_camera_height(cfg["bev_metres"], cfg["bev_fov_deg"])
        top = box.location.z + box.extent.z + self.lift
        self.ego_cells = footprint_cells(
            cfg["bev_size"],
            cfg["bev_metres"],
            (box.location.x, box.location.y),
            (box.extent.x, box.extent.y),
            bev_h / (bev_h - top),
        )
        self.cameras = [
            self._camera(
                library,
                "sensor.camera.rgb",
                cfg["fpv_size"],
                cfg["fov_deg"],
                carla.Transform(
                    carla.Location(
                        x=box.location.x + box.extent.x, z=cfg["camera_height_m"] - self.lift
                    )
                ),
            ),
            self._camera(
                library,
                "sensor.camera.semantic_segmentation",
                cfg["bev_size"],
                cfg["bev_fov_deg"],
                carla.Transform(carla.Location(z=bev_h - self.lift), carla.Rotation(pitch=-90.0)),
            ),
        ]
        self._traffic(library, spawns, rng)

    def _camera(self, library: Any, kind: str, size: int, fov: float, at: Any) -> _Frames:
        bp = library.find(kind)
        bp.set_attribute("image_size_x", str(size))
        bp.set_attribute("image_size_y", str(size))
        bp.set_attribute("fov", str(fov))
        bp.set_attribute("sensor_tick", "0.0")
        sensor = self._spawn(bp, at, attach_to=self.ego)
        frames = _Frames(kind, self.where, self.cfg["timeout_s"])
        sensor.listen(frames)
        self._actors.callback(sensor.stop)  # runs before the sensor's destroy
        return frames

    def _traffic(self, library: Any, spawns: Sequence[Any], rng: np.random.Generator) -> None:
        cfg, carla = self.cfg, self.carla
        if cfg["traffic_vehicles"] > 0:
            tm = self.client.get_trafficmanager(cfg["tm_port"])
            tm.set_synchronous_mode(True)
            tm.set_random_device_seed(int(cfg["seed"]))
            self._actors.callback(tm.set_synchronous_mode, False)
            cars = sorted(library.filter("vehicle.*"), key=lambda b: b.id)
            placed = 0
            for k in rng.permutation(len(spawns)):
                if placed == cfg["traffic_vehicles"]:
                    break
                car = self.world.try_spawn_actor(cars[int(rng.integers(len(cars)))], spawns[k])
                if car is not None:
                    self._actors.callback(car.destroy)
                    car.set_autopilot(True, tm.get_port())
                    placed += 1
        if cfg["traffic_walkers"] > 0:
            self.world.set_pedestrians_seed(int(cfg["seed"]))
            people = sorted(library.filter("walker.pedestrian.*"), key=lambda b: b.id)
            ai = library.find("controller.ai.walker")
            controllers = []
            for _ in range(cfg["traffic_walkers"]):
                at = self.world.get_random_location_from_navigation()
                bp = people[int(rng.integers(len(people)))]
                walker = None if at is None else self.world.try_spawn_actor(bp, carla.Transform(at))
                if walker is not None:
                    self._actors.callback(walker.destroy)
                    controllers.append(self._spawn(ai, carla.Transform(), attach_to=walker))
            self.world.tick()  # controllers start on a tick after their walkers exist
            for controller in controllers:
                self._actors.callback(controller.stop)
                controller.start()
                controller.go_to_location(self.world.get_random_location_from_navigation())
                controller.set_max_speed(float(rng.uniform(0.8, 1.8)))

    def capture(
        self, pose: np.ndarray, z: float, weather: dict[str, float] | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Puts the ego at a pose, ticks, and returns its (H, W, 3) RGB and (B, B) BEV."""
        carla = self.carla
        if weather is not None and weather != self._weather:
            self.world.set_weather(carla.WeatherParameters(**weather))
            self._weather = weather
        self.ego.set_transform(
            carla.Transform(
                carla.Location(x=float(pose[0]), y=-float(pose[1]), z=z + self.lift),
                carla.Rotation(yaw=-math.degrees(float(pose[2]))),
            )
        )
        frame = self.world.tick(self.cfg["timeout_s"])
        rgb, tags = (rgb_of(self.cameras[0].get(frame)), tags_of(self.cameras[1].get(frame)))
        bev = ~np.isin(tags, self.free) & ~self.ego_cells
        return rgb, bev.astype(np.uint8)


def record_carla_fpv_bev(
    root: str | Path,
    *,
    num_frames: int,
    host: str = "localhost",
    port: int = 2000,
    town: str | Sequence[str] = "Town01",
    seed: int = 0,
    fpv_size: int = 84,
    bev_size: int = 64,
    bev_metres: float = 32.0,
    camera_height_m: float = 1.0,
    fov_deg: float = 90.0,
    bev_fov_deg: float = 90.0,
    weather_randomise: bool = True,
    traffic_vehicles: int = 0,
    traffic_walkers: int = 0,
    expert_fraction: float = 0.5,
    episode_s: float = 30.0,
    episodes_per_town: int = 5,
    ego_blueprint: str = "walker.pedestrian.0001",
    fps: float = 15.0,
    tm_port: int = 8000,
    timeout_s: float = 10.0,
    shard_size: int = 10_000,
    progress: bool = True,
    client_factory: ClientFactory | None = None,
) -> Path:
    """Records ``num_frames`` CARLA ticks of expert and random driving into ``root``.

    The rows are those of :func:`~navlab.envs.pointnav.dataset.record_fpv_bev` (see the module
    docstring for how each comes from CARLA); ``town`` holds the town's number (1 for Town01).
    Calling again on the same ``root`` with the same settings resumes, continuing a cut
    episode.

    Args:
        root: the dataset directory.
        num_frames: total rows the dataset should hold.
        host: the CARLA server's host.
        port: its RPC port.
        town: CARLA town name(s); episode ``e`` drives in the
            ``(e // episodes_per_town) % len(town)``-th, so towns load in turn, not each episode.
        seed: fixes every random choice of the recorder (routes, actions, weather, spawns) and
            seeds the Traffic Manager and the walkers.
        fpv_size: FPV width and height in pixels.
        bev_size: BEV side in cells.
        bev_metres: side of the square the BEV covers, in metres.
        camera_height_m: FPV camera height above the ground.
        fov_deg: FPV horizontal field of view in degrees.
        bev_fov_deg: field of view of the downward semantic camera; smaller puts it higher
            (:func:`bev_camera_height`), nearer an orthographic view.
        weather_randomise: draw ``carla.WeatherParameters`` per episode (else keep the
            server's weather).
        traffic_vehicles: autopilot vehicles under a seeded Traffic Manager, per town.
        traffic_walkers: AI-controlled pedestrians, per town.
        expert_fraction: probability that an episode is an expert route.
        episode_s: length of a random trajectory in seconds.
        episodes_per_town: consecutive episodes in one town.
        ego_blueprint: the ego actor's blueprint id; the default pedestrian is about the
            size of the thesis's differential-drive robot.
        fps: world ticks (rows) per second.
        tm_port: the Traffic Manager's port.
        timeout_s: RPC and sensor timeout in seconds.
        shard_size: frames per shard.
        progress: show a progress bar.
        client_factory: ``(host, port, timeout_s) -> client``; the default builds a
            ``carla.Client``. Tests pass a fake.

    Returns:
        ``root`` as a Path.

    Raises:
        ImportError: the ``carla`` package is missing.
        ConnectionError: no CARLA server answered at ``host:port``.
        ValueError: an argument is out of range.
    """
    names = [town] if isinstance(town, str) else [str(t) for t in town]
    if not names:
        raise ValueError("town: expected at least one CARLA town name, got none")
    towns = [town_number(n) for n in names]
    check_recording_args(num_frames, expert_fraction, fpv_size, bev_size, bev_metres, episode_s)
    for name, value, low, high in (
        ("camera_height_m", camera_height_m, 0.0, math.inf),
        ("fov_deg", fov_deg, 0.0, 180.0),
        ("bev_fov_deg", bev_fov_deg, 0.0, 180.0),
        ("fps", fps, 0.0, math.inf),
        ("timeout_s", timeout_s, 0.0, math.inf),
    ):
        if not low < value < high:
            raise ValueError(f"{name}: expected a value in ({low}, {high}), got {value}")
    for name, count, least in (
        ("traffic_vehicles", traffic_vehicles, 0),
        ("traffic_walkers", traffic_walkers, 0),
        ("episodes_per_town", episodes_per_town, 1),
    ):
        if not isinstance(count, int | np.integer) or count < least:
            raise ValueError(f"{name}: expected an int >= {least}, got {count!r}")
    robot = _LaneBound(dt=1.0 / fps)
    # A JSON round trip: the stored manifest is compared with this on resume.
    meta: dict[str, Any] = json.loads(
        json.dumps(
            {
                "seed": seed,
                "towns": {"names": names, "episodes_per_town": episodes_per_town},
                "episodes": {
                    "expert_fraction": expert_fraction,
                    "random_s": episode_s,
                    "expert_speed": EXPERT_SPEED,
                    "route_m": ROUTE_M,
                    "robot": {k: getattr(robot, k) for k in robot.__dataclass_fields__},
                    "ego_blueprint": ego_blueprint,
                    "weather_randomise": weather_randomise,
                    "traffic": {"vehicles": traffic_vehicles, "walkers": traffic_walkers},
                },
                "views": {
                    "fpv_size": fpv_size,
                    "bev_size": bev_size,
                    "bev_metres": bev_metres,
                    "camera_height_m": camera_height_m,
                    "fov_deg": fov_deg,
                    "bev_fov_deg": bev_fov_deg,
                    "free_labels": FREE_LABELS,
                },
                "rows": "one row per CARLA tick at fps: FPV (3, H, W), semantic top-down bev, "
                "pose (x, -y, -yaw) of CARLA's (x, y, yaw)",
                "versions": {"navlab": navlab.__version__},
            }
        )
    )
    carla = _import_carla(host, port)
    where = f"{host}:{port}"
    try:
        client = (client_factory or _client)(host, port, timeout_s)
        meta["source"] = {
            "simulator": "carla",
            "server_version": client.get_server_version(),
            "client_version": client.get_client_version(),
        }
    except (RuntimeError, OSError) as err:
        raise ConnectionError(
            f"data=carla_fpv_bev: no CARLA server answered at {where} within {timeout_s} s ({err})"
        ) from err
    cfg = {
        "seed": seed,
        "fps": fps,
        "timeout_s": timeout_s,
        "weather_randomise": weather_randomise,
        "ego_blueprint": ego_blueprint,
        "fpv_size": fpv_size,
        "fov_deg": fov_deg,
        "camera_height_m": camera_height_m,
        "bev_size": bev_size,
        "bev_metres": bev_metres,
        "bev_fov_deg": bev_fov_deg,
        "traffic_vehicles": traffic_vehicles,
        "traffic_walkers": traffic_walkers,
        "tm_port": tm_port,
    }
    with _Session(carla, client, where, **cfg) as session:

        def plan(e: int) -> PlannedEpisode:
            rng = np.random.default_rng([seed, e])
            k = (e // episodes_per_town) % len(names)
            expert = bool(rng.random() < expert_fraction)
            rows = _plan_rows(
                session.lanes(names[k]), robot, rng, expert=expert, episode_s=episode_s, fps=fps
            )
            rows["town_name"] = names[k]
            weather = np.random.default_rng([seed, e, 1])
            rows["weather"] = random_weather(weather) if weather_randomise else None
            return PlannedEpisode(towns[k], expert, rows)

        def render(
            planned: PlannedEpisode, steps: slice, pose: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            rows = planned.rows
            session.lanes(rows["town_name"])
            fpv = np.empty((len(pose), 3, fpv_size, fpv_size), np.uint8)
            bev = np.empty((len(pose), bev_size, bev_size), np.uint8)
            for i, (p, z) in enumerate(zip(pose, rows["z"][steps], strict=True)):
                rgb, bev[i] = session.capture(p, float(z), rows["weather"])
                fpv[i] = rgb.transpose(2, 0, 1)
            return fpv, bev, rows["road_class"][steps]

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
            desc="carla_fpv_bev",
        )
