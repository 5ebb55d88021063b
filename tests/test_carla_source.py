"""CARLA FPV/BEV recorder against a fake ``carla`` module: layout, views, cleanup, resume, errors.

The fake server holds a 3 x 3 grid of roads 40 m apart (CARLA's left-handed frame), each road
with a sidewalk on its +offset side only, so a mirrored BEV differs from the right one. Its
cameras ray-cast the ground plane (and the top faces of vehicles and walkers) from the sensor's
world transform, composed from the parent actor's as CARLA does, and deliver ``carla.Image``-like
objects whose ``raw_data`` is BGRA bytes.
"""

from __future__ import annotations

import copy
import fnmatch
import inspect
import math
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import yaml

from navlab.envs.pointnav import dataset as pointnav_dataset
from navlab.envs.pointnav.carla_source import (
    FREE_LABELS,
    bev_camera_height,
    footprint_cells,
    random_weather,
    record_carla_fpv_bev,
    rgb_of,
    road_class,
    tags_of,
    town_number,
)
from navlab.envs.pointnav.town import (
    DEAD_END,
    INTERSECTION,
    LEFT_TURN,
    RIGHT_TURN,
    STRAIGHT,
    T_JUNCTION,
)
from navlab.storage import FrameDataset

# ---------------------------------------------------------------- the fake carla module

GRID = (0.0, 40.0, 80.0)
ROAD_HALF, WALK_HALF, LINE_HALF, JUNCTION_M = 3.0, 5.0, 0.15, 6.0
TAG = {"NONE": 0, "Roads": 1, "Sidewalks": 2, "Buildings": 3, "Car": 14, "RoadLines": 24}
SKY = 255
BOXES = {  # blueprint -> (bounding box location, extent)
    "walker.pedestrian.0001": ((0.0, 0.0, 0.0), (0.2, 0.2, 0.9)),
    "walker.pedestrian.0002": ((0.0, 0.0, 0.0), (0.2, 0.2, 0.9)),
    "vehicle.fake.box": ((0.0, 0.0, 0.75), (0.6, 0.35, 0.75)),
    "vehicle.fake.van": ((0.0, 0.0, 1.0), (2.0, 1.0, 1.0)),
}


def tag_at(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Semantic tags of the fake's ground at CARLA world points."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    tags = np.full(np.broadcast(x, y).shape, TAG["Buildings"])
    offsets = [y - g for g in GRID] + [x - g for g in GRID]
    inside = (x > -WALK_HALF) & (x < 85) & (y > -WALK_HALF) & (y < 85)
    side = np.any([(o >= ROAD_HALF) & (o < WALK_HALF) for o in offsets], axis=0) & inside
    road = np.any([np.abs(o) < ROAD_HALF for o in offsets], axis=0) & inside
    line = np.any([np.abs(o) < LINE_HALF for o in offsets], axis=0) & inside
    tags[side] = TAG["Sidewalks"]
    tags[road] = TAG["Roads"]
    tags[line] = TAG["RoadLines"]
    return tags


def occupancy(tags: np.ndarray) -> np.ndarray:
    return (~np.isin(tags, [TAG[n] for n in FREE_LABELS])).astype(np.uint8)


def rotation_matrix(r) -> np.ndarray:
    """Columns: the forward, right and up axes of a CARLA rotation (Unreal's convention)."""
    cp, sp = math.cos(math.radians(r.pitch)), math.sin(math.radians(r.pitch))
    cy, sy = math.cos(math.radians(r.yaw)), math.sin(math.radians(r.yaw))
    cr, sr = math.cos(math.radians(r.roll)), math.sin(math.radians(r.roll))
    forward = [cp * cy, cp * sy, sp]
    right = [sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, -sr * cp]
    up = [-(cr * sp * cy + sr * sy), cy * sr - cr * sp * sy, cr * cp]
    return np.array([forward, right, up]).T


def make_fake_carla() -> types.ModuleType:
    carla = types.ModuleType("carla")

    class Vector3D:
        def __init__(self, x=0.0, y=0.0, z=0.0):
            self.x, self.y, self.z = float(x), float(y), float(z)

    class Location(Vector3D):
        pass

    class Rotation:
        def __init__(self, pitch=0.0, yaw=0.0, roll=0.0):
            self.pitch, self.yaw, self.roll = float(pitch), float(yaw), float(roll)

    class Transform:
        def __init__(self, location=None, rotation=None):
            self.location = location or Location()
            self.rotation = rotation or Rotation()

    class BoundingBox:
        def __init__(self, location, extent):
            self.location, self.extent = location, extent

    class LaneType:
        Driving, Sidewalk = 2, 32

    class CityObjectLabel:
        pass

    for name, value in TAG.items():
        setattr(CityObjectLabel, name, value)

    class WeatherParameters:
        def __init__(self, **kwargs):
            self.cloudiness = 0.0
            self.__dict__.update(kwargs)

    class WorldSettings:
        def __init__(self):
            self.synchronous_mode, self.fixed_delta_seconds, self.no_rendering_mode = (
                False,
                None,
                False,
            )

    class Image:
        def __init__(self, frame, bgra, fov):
            self.frame, self.fov = frame, fov
            self.height, self.width = bgra.shape[:2]
            self.raw_data = bgra.astype(np.uint8).tobytes()

    class Blueprint:
        def __init__(self, bp_id):
            self.id, self.attributes = bp_id, {}

        def has_attribute(self, name):
            return name == "role_name" or self.id.startswith("sensor.")

        def set_attribute(self, name, value):
            assert isinstance(value, str), "carla blueprint attributes are strings"
            self.attributes[name] = value

    class BlueprintLibrary:
        ids = [
            *BOXES,
            "sensor.camera.rgb",
            "sensor.camera.semantic_segmentation",
            "controller.ai.walker",
        ]

        def find(self, bp_id):
            if bp_id not in self.ids:
                raise IndexError(f"blueprint {bp_id!r} not found")
            return Blueprint(bp_id)

        def filter(self, pattern):
            return [Blueprint(i) for i in self.ids if fnmatch.fnmatch(i, pattern)]

    class Actor:
        def __init__(self, server, bp, transform, parent):
            self.server, self.type_id, self.attributes = server, bp.id, dict(bp.attributes)
            self.transform, self.parent, self.alive = copy.deepcopy(transform), parent, True
            box = BOXES.get(bp.id)
            if box is not None:
                self.bounding_box = BoundingBox(Location(*box[0]), Vector3D(*box[1]))
            self.physics, self.autopilot, self.calls = True, None, []
            self.listener = None

        def get_transform(self):
            return self.transform

        def set_transform(self, transform):
            self.transform = copy.deepcopy(transform)
            self.server.poses.append((self.type_id, copy.deepcopy(transform)))

        def set_simulate_physics(self, enabled):
            self.physics = enabled

        def set_autopilot(self, enabled, port):
            self.autopilot = (enabled, port)

        def destroy(self):
            self.alive = False
            return True

        # sensors
        def listen(self, callback):
            self.listener = callback

        def stop(self):
            self.listener = None

        # walker controllers
        def start(self):
            self.calls.append("start")

        def go_to_location(self, location):
            self.calls.append("go")

        def set_max_speed(self, speed):
            self.calls.append("speed")

        def world_axes(self):
            own = np.array(
                [self.transform.location.x, self.transform.location.y, self.transform.location.z]
            )
            rot = rotation_matrix(self.transform.rotation)
            if self.parent is None:
                return own, rot
            origin, axes = self.parent.world_axes()
            return origin + axes @ own, axes @ rot

    class Waypoint:
        def __init__(self, cmap, edge, s, lane_type=LaneType.Driving):
            self.map, self.edge, self.s, self.lane_type = cmap, edge, float(s), lane_type
            (ax, ay), (bx, by) = edge
            self.length = math.hypot(bx - ax, by - ay)
            ux, uy = (bx - ax) / self.length, (by - ay) / self.length
            self.transform = Transform(
                Location(ax + ux * self.s, ay + uy * self.s, 0.0),
                Rotation(yaw=math.degrees(math.atan2(uy, ux))),
            )
            self.is_junction = self.s < JUNCTION_M or self.s > self.length - JUNCTION_M

        def next(self, d):
            if self.s + d <= self.length:
                return [Waypoint(self.map, self.edge, self.s + d)]
            rest, (a, b) = self.s + d - self.length, self.edge
            out = []
            for e in self.map.edges_from(b):
                if e[1] != a:
                    out += Waypoint(self.map, e, 0.0).next(rest)
            return out

        def previous(self, d):
            if self.s - d >= 0:
                return [Waypoint(self.map, self.edge, self.s - d)]
            rest, (a, b) = d - self.s, self.edge
            out = []
            for e in self.map.edges_into(a):
                if e[0] != b:
                    out += Waypoint(self.map, e, self.length).previous(rest)
            return out

        def get_junction(self):
            return Junction(self.map, self.edge[0] if self.s < JUNCTION_M else self.edge[1])

    class Junction:
        def __init__(self, cmap, node):
            self.map, self.node = cmap, node
            self.bounding_box = BoundingBox(Location(*node), Vector3D(JUNCTION_M, JUNCTION_M))

        def get_waypoints(self, lane_type):
            pairs = []
            for into in self.map.edges_into(self.node):
                for out in self.map.edges_from(self.node):
                    if out[1] != into[0]:
                        length = math.dist(*into)
                        pairs.append(
                            (
                                Waypoint(self.map, into, length - JUNCTION_M),
                                Waypoint(self.map, out, JUNCTION_M),
                            )
                        )
            return pairs

    class Map:
        def __init__(self, name, roads):
            self.name = f"Carla/Maps/{name}"
            self.roads = roads  # undirected ((x, y), (x, y)) pairs
            self.edges = [*roads, *((b, a) for a, b in roads)]

        def edges_from(self, node):
            return [e for e in self.edges if e[0] == node]

        def edges_into(self, node):
            return [e for e in self.edges if e[1] == node]

        def get_spawn_points(self):
            out = []
            for (ax, ay), (bx, by) in self.edges:
                yaw = math.degrees(math.atan2(by - ay, bx - ax))
                out.append(
                    Transform(Location((ax + bx) / 2, (ay + by) / 2, 0.5), Rotation(yaw=yaw))
                )
            return out

        def get_waypoint(self, location, project_to_road=True, lane_type=LaneType.Driving):
            best = None
            for a, b in self.roads:
                (ax, ay), (bx, by) = a, b
                length = math.hypot(bx - ax, by - ay)
                t = ((location.x - ax) * (bx - ax) + (location.y - ay) * (by - ay)) / length
                t = min(max(t, 0.0), length)
                px, py = ax + (bx - ax) * t / length, ay + (by - ay) * t / length
                d = math.hypot(location.x - px, location.y - py)
                if best is None or d < best[0]:
                    best = (d, (a, b), t)
            d, edge, t = best
            if lane_type & LaneType.Driving and (project_to_road or d <= ROAD_HALF):
                return Waypoint(self, edge, t, LaneType.Driving)
            if lane_type & LaneType.Sidewalk and (project_to_road or d <= WALK_HALF):
                return Waypoint(self, edge, t, LaneType.Sidewalk)
            return None

    def grid_roads():
        nodes = [(x, y) for x in GRID for y in GRID]
        return [
            (a, b) for a in nodes for b in nodes if a < b and math.dist(a, b) == GRID[1] - GRID[0]
        ]

    class TrafficManager:
        def __init__(self, server, port):
            self.server, self.port = server, port

        def get_port(self):
            return self.port

        def set_synchronous_mode(self, enabled):
            self.server.tm_sync = enabled

        def set_random_device_seed(self, seed):
            self.server.tm_seed = seed

    class Server:
        """What a fake CARLA server process holds."""

        def __init__(self, towns=("Town01", "Town02")):
            self.towns, self.map_name = towns, towns[0]
            self.settings, self.weather = WorldSettings(), WeatherParameters(cloudiness=7.0)
            self.frame, self.fail_at, self.actors, self.deliver = 0, None, [], True
            self.applied, self.weathers, self.poses, self.loads = [], [], [], []
            self.tm_sync, self.tm_seed = None, None
            self.rng = np.random.default_rng(0)

        def alive(self):
            return [a for a in self.actors if a.alive]

        def render(self, sensor):
            origin, axes = sensor.world_axes()
            size = int(sensor.attributes["image_size_x"])
            fov = float(sensor.attributes["fov"])
            focal = size / 2 / math.tan(math.radians(fov) / 2)
            k = np.arange(size) + 0.5
            across = (k - size / 2) / focal
            up = (size / 2 - k) / focal
            local = np.stack(
                np.broadcast_arrays(1.0, across[None, :], up[:, None]), axis=-1
            )  # (H, W, 3)
            rays = local @ axes.T
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(rays[..., 2] < 0, -origin[2] / rays[..., 2], np.inf)
            ground = np.isfinite(t)
            hit = origin + np.where(ground, t, 0.0)[..., None] * rays
            tags = np.where(ground, tag_at(hit[..., 0], hit[..., 1]), SKY)
            for actor in self.alive():
                box = getattr(actor, "bounding_box", None)
                if box is None:
                    continue
                at, rot = actor.transform.location, actor.transform.rotation
                top = at.z + box.location.z + box.extent.z
                if origin[2] <= top:
                    continue
                with np.errstate(divide="ignore", invalid="ignore"):
                    tt = np.where(rays[..., 2] < 0, (top - origin[2]) / rays[..., 2], np.inf)
                above = np.isfinite(tt)
                tt = np.where(above, tt, 0.0)
                px = origin[0] + tt * rays[..., 0] - at.x
                py = origin[1] + tt * rays[..., 1] - at.y
                cy, sy = math.cos(math.radians(rot.yaw)), math.sin(math.radians(rot.yaw))
                fx, ry = px * cy + py * sy, -px * sy + py * cy
                on = (np.abs(fx - box.location.x) <= box.extent.x) & (
                    np.abs(ry - box.location.y) <= box.extent.y
                )
                tags = np.where(on & above, TAG["Car"], tags)
            alpha = np.full(tags.shape, 255)
            if sensor.type_id.endswith("semantic_segmentation"):
                bgra = np.stack([np.zeros_like(tags), np.zeros_like(tags), tags, alpha], -1)
            else:
                red = np.where(tags == SKY, 250, tags * 10)
                green = np.broadcast_to(np.arange(size)[None, :], tags.shape)
                blue = np.full(tags.shape, int(self.weather.cloudiness))
                bgra = np.stack([blue, green, red, alpha], -1)
            return Image(self.frame, bgra, fov)

    class World:
        def __init__(self, server):
            self.server = server

        def get_settings(self):
            return copy.copy(self.server.settings)

        def apply_settings(self, settings):
            self.server.settings = copy.copy(settings)
            self.server.applied.append(copy.copy(settings))
            return self.server.frame

        def get_weather(self):
            return self.server.weather

        def set_weather(self, weather):
            self.server.weather = weather
            self.server.weathers.append(weather)

        def get_map(self):
            return Map(self.server.map_name, grid_roads())

        def get_blueprint_library(self):
            return BlueprintLibrary()

        def spawn_actor(self, bp, transform, attach_to=None):
            actor = Actor(self.server, bp, transform, attach_to)
            self.server.actors.append(actor)
            return actor

        def try_spawn_actor(self, bp, transform, attach_to=None):
            here = (transform.location.x, transform.location.y)
            for other in self.server.alive():
                there = (other.transform.location.x, other.transform.location.y)
                solid = other.parent is None and hasattr(other, "bounding_box")
                if solid and math.dist(here, there) < 1.0:
                    return None
            return self.spawn_actor(bp, transform, attach_to)

        def tick(self, seconds=10.0):
            server = self.server
            server.frame += 1
            if server.frame == server.fail_at:
                raise RuntimeError("boom: the fake server stopped")
            for actor in server.alive():
                if actor.listener is not None and server.deliver:
                    actor.listener(server.render(actor))
            return server.frame

        def set_pedestrians_seed(self, seed):
            self.server.walker_seed = seed

        def get_random_location_from_navigation(self):
            return Location(float(self.server.rng.uniform(0, 80)), 40.0 + WALK_HALF - 1, 0.0)

    class Client:
        def __init__(self, host, port, worker_threads=0):
            self.server = carla.SERVERS.get((host, port))
            self.host, self.port, self.timeouts = host, port, []

        def set_timeout(self, seconds):
            self.timeouts.append(seconds)

        def _check(self):
            if self.server is None:
                raise RuntimeError(
                    "time-out of 10000ms while waiting for the simulator, make sure the "
                    f"simulator is ready and connected to {self.host}:{self.port}"
                )

        def get_server_version(self):
            self._check()
            return "0.9.15-fake"

        def get_client_version(self):
            return "0.9.15-fake"

        def get_world(self):
            self._check()
            return World(self.server)

        def load_world(self, name):
            if name not in self.server.towns:
                raise RuntimeError(f"map '{name}' not found")
            for actor in self.server.actors:
                actor.alive = False
            self.server.map_name = name
            self.server.settings = WorldSettings()
            self.server.loads.append(name)
            return World(self.server)

        def get_trafficmanager(self, port=8000):
            return TrafficManager(self.server, port)

    for cls in (
        Vector3D, Location, Rotation, Transform, BoundingBox, LaneType, CityObjectLabel,
        WeatherParameters, WorldSettings, Image, Client,
    ):  # fmt: skip
        setattr(carla, cls.__name__, cls)
    carla.Server, carla.Map, carla.Waypoint, carla.SERVERS = Server, Map, Waypoint, {}
    carla.grid_roads = grid_roads
    return carla


@pytest.fixture
def carla(monkeypatch):
    fake = make_fake_carla()
    monkeypatch.setitem(sys.modules, "carla", fake)
    fake.SERVERS[("localhost", 2000)] = fake.Server()
    return fake


ARGS = {
    "fpv_size": 16,
    "bev_size": 16,
    "bev_metres": 12.0,
    "episode_s": 4.0,
    "expert_fraction": 0.5,
    "ego_blueprint": "vehicle.fake.box",
    "shard_size": 64,
    "progress": False,
}
N = 400


def server(carla):
    return carla.SERVERS[("localhost", 2000)]


def to_carla(pose: np.ndarray) -> tuple[float, float, float]:
    """Stored (navlab) pose -> CARLA (x, y, yaw degrees), by hand: y and yaw flip."""
    return float(pose[0]), -float(pose[1]), -math.degrees(float(pose[2]))


# ---------------------------------------------------------------- recording


@pytest.fixture
def recorded(carla, tmp_path):
    root = record_carla_fpv_bev(tmp_path / "c", num_frames=N, **ARGS)
    return FrameDataset(root), server(carla)


def test_layout_matches_the_procedural_recorder(recorded, tmp_path):
    ds, _ = recorded
    town = {"size": (2, 2), "tile_m": 12.0, "road_width_m": 5.0, "sidewalk_m": 1.0}
    ref = FrameDataset(
        pointnav_dataset.record_fpv_bev(
            tmp_path / "p", num_frames=10, town_seeds=[0], fpv_size=16, bev_size=16,
            town_kwargs=town, shard_size=64, progress=False,
        )
    )  # fmt: skip
    assert len(ds) == N and tuple(ds.frame_shape) == (3, 16, 16)
    assert ds.manifest["columns"] == ref.manifest["columns"]
    assert set(np.unique(ds.column("bev"))) == {0, 1}
    assert set(np.unique(ds.column("town"))) == {1}
    assert not ds.column("reward").any()
    starts, ends = ds.episodes()
    step, terminal, truncated = ds.column("step"), ds.column("terminal"), ds.column("truncated")
    expert = ds.column("expert")
    assert set(expert[starts]) == {True, False}
    for a, b in zip(starts, ends, strict=True):
        np.testing.assert_array_equal(step[a:b], np.arange(b - a))
        assert terminal[b - 1] != truncated[b - 1] and not (terminal[a : b - 1].any())
        if b < N and expert[a]:
            assert terminal[b - 1]  # experts reach their goal on the fake's roads


def test_synchronous_mode_at_fps_then_settings_restored_and_actors_destroyed(recorded):
    _, srv = recorded
    first = srv.applied[0]
    assert first.synchronous_mode and first.fixed_delta_seconds == pytest.approx(1 / 15)
    assert not srv.settings.synchronous_mode and srv.settings.fixed_delta_seconds is None
    assert srv.actors and not srv.alive()
    assert all(a.listener is None for a in srv.actors)
    assert srv.weather.cloudiness == 7.0  # the server's weather, restored
    ego = [a for a in srv.actors if a.type_id == "vehicle.fake.box"]
    assert len(ego) == 1 and not ego[0].physics and ego[0].attributes["role_name"] == "hero"


def test_poses_are_the_ego_transforms_in_navlab_frame(recorded):
    ds, srv = recorded
    pose = ds.column("pose")
    ego = [t for kind, t in srv.poses if kind == "vehicle.fake.box"]
    assert len(ego) == N
    for i in (0, 1, 137, N - 1):
        t = ego[i]
        x, y, yaw = to_carla(pose[i])
        assert (t.location.x, t.location.y) == pytest.approx((x, y), abs=1e-4)
        assert t.rotation.yaw == pytest.approx(yaw, abs=1e-3)
        assert t.rotation.pitch == 0.0 and t.location.z == pytest.approx(0.0)  # lift 0: a car
    # one row per 1/15 s tick: the expert cruises at 1.5 m/s, 0.1 m a row
    starts, ends = ds.episodes()
    expert = ds.column("expert")
    moves = np.concatenate(
        [
            np.linalg.norm(np.diff(pose[a:b, :2], axis=0), axis=1)
            for a, b in zip(starts, ends, strict=True)
            if expert[a]
        ]
    )
    assert np.median(moves) == pytest.approx(0.1, abs=1e-3)


def test_fpv_is_the_camera_image_in_rgb_order(recorded):
    ds, srv = recorded
    frames = ds.frames(np.arange(N))
    # fake RGB camera: red = 10 * tag (250 for sky), green = column index, blue = cloudiness
    np.testing.assert_array_equal(frames[:, 1], np.broadcast_to(np.arange(16), (N, 16, 16)))
    assert frames[:, 0, :8].max() == 250 and frames[:, 0, 12:].max() < 250  # sky above
    assert set(np.unique(frames[:, 0, 12:])) <= {10 * t for t in TAG.values()}
    starts, ends = ds.episodes()
    for e, (a, b) in enumerate(zip(starts, ends, strict=True)):
        # one seeded weather per episode
        weather = random_weather(np.random.default_rng([0, e, 1]))
        assert (frames[a:b, 2] == int(weather["cloudiness"])).all()
    assert len({int(frames[a, 2, 0, 0]) for a in starts}) > 1
    assert srv.weathers and all(isinstance(w.cloudiness, float) for w in srv.weathers)


def test_bev_cells_are_the_tags_at_the_cell_centres(recorded):
    ds, _ = recorded
    pose, bev = ds.column("pose").astype(np.float64), ds.column("bev")
    size, metres = 16, 12.0
    cell = metres / size
    k = np.arange(size) + 0.5
    forward = (size / 2 - k)[:, None] * cell  # row 0 farthest ahead
    right = (k - size / 2)[None, :] * cell  # column 0 farthest left
    box = footprint_cells(size, metres, (0.0, 0.0), (0.6, 0.35), 6.0 / (6.0 - 1.5))
    mirrored = 0
    for i in range(0, N, 7):
        x, y, yaw = pose[i]
        # navlab frame (y left of +x): right of a heading yaw is (sin yaw, -cos yaw)
        wx = x + forward * math.cos(yaw) + right * math.sin(yaw)
        wy = y + forward * math.sin(yaw) - right * math.cos(yaw)
        want = occupancy(tag_at(wx, -wy))
        want[box] = 0
        np.testing.assert_array_equal(bev[i], want, err_msg=f"row {i}")
        mirrored += not np.array_equal(bev[i], bev[i][:, ::-1])
    assert mirrored > 0  # the sidewalks make left and right differ


def test_the_ego_seen_from_above_is_cleared(carla, tmp_path):
    # 8 cells of 1 m; the camera is 4 m up (90 degrees), so the 1.5 m tall car's top is
    # magnified 4 / 2.5 = 1.6 times: 0.96 x 0.56 m half sizes cover just the 2 x 2 centre cells
    assert bev_camera_height(8.0, 90.0) == pytest.approx(4.0)
    cells = footprint_cells(8, 8.0, (0.0, 0.0), (0.6, 0.35), 1.6)
    want = np.zeros((8, 8), bool)
    want[3:5, 3:5] = True
    np.testing.assert_array_equal(cells, want)
    fake, raw = server(carla), []
    render = fake.render

    def spy(sensor):
        image = render(sensor)
        if sensor.type_id.endswith("semantic_segmentation"):
            raw.append(tags_of(image))
        return image

    fake.render = spy
    args = {**ARGS, "bev_size": 8, "bev_metres": 8.0, "expert_fraction": 1.0}
    ds = FrameDataset(record_carla_fpv_bev(tmp_path / "e", num_frames=30, **args))
    assert len(raw) == 30 and all((r[3:5, 3:5] == TAG["Car"]).all() for r in raw)
    assert all((r[2] != TAG["Car"]).all() and (r[:, 2] != TAG["Car"]).all() for r in raw)
    assert not ds.column("bev")[:, 3:5, 3:5].any()


def test_bgra_and_tag_decoding_by_hand():
    image = types.SimpleNamespace(
        width=2, height=1, raw_data=bytes([10, 20, 30, 255, 1, 2, 7, 255])
    )  # two BGRA pixels
    np.testing.assert_array_equal(rgb_of(image), [[[30, 20, 10], [7, 2, 1]]])
    np.testing.assert_array_equal(tags_of(image), [[30, 7]])


def test_road_class_from_waypoint_topology(carla):
    cmap = carla.Map("Town01", carla.grid_roads())
    drive = carla.LaneType.Driving

    def wp(a, b, s):
        return carla.Waypoint(cmap, (a, b), s)

    east = 0.0
    assert road_class(wp((0.0, 40.0), (40.0, 40.0), 38.0), east, drive) == INTERSECTION
    assert road_class(wp((0.0, 0.0), (40.0, 0.0), 38.0), east, drive) == T_JUNCTION
    assert road_class(wp((0.0, 0.0), (40.0, 0.0), 20.0), east, drive) == STRAIGHT
    assert road_class(wp((0.0, 0.0), (40.0, 0.0), 20.0), math.pi, drive) == STRAIGHT
    # The corner (80, 0) joins the road east with the one to +y, which is CARLA's right of +x
    # (left-handed), so driving east into it is a right turn, and driving back west a left one.
    corner = wp((40.0, 0.0), (80.0, 0.0), 77.0)
    assert road_class(corner, east, drive) == RIGHT_TURN
    assert road_class(corner, math.pi, drive) == LEFT_TURN
    # just past the corner heading +y in CARLA (-pi/2 in navlab's frame): the same right turn;
    # towards it heading -y, the road then goes to -x, which is on CARLA's left of -y
    leaving = wp((80.0, 0.0), (80.0, 40.0), 2.0)
    assert road_class(leaving, -math.pi / 2, drive) == RIGHT_TURN
    assert road_class(leaving, math.pi / 2, drive) == LEFT_TURN
    stub = carla.Map("Town01", [((0.0, 0.0), (40.0, 0.0))])
    assert road_class(carla.Waypoint(stub, ((0.0, 0.0), (40.0, 0.0)), 20.0), 0.0, drive) == STRAIGHT
    assert road_class(carla.Waypoint(stub, ((0.0, 0.0), (40.0, 0.0)), 35.0), 0.0, drive) == DEAD_END


def test_error_mid_recording_restores_settings_and_destroys_actors(carla, tmp_path):
    fake = server(carla)
    fake.fail_at = 150
    args = {**ARGS, "traffic_vehicles": 2, "traffic_walkers": 2}
    with pytest.raises(RuntimeError, match="boom"):
        record_carla_fpv_bev(tmp_path / "x", num_frames=N, **args)
    assert fake.applied[0].synchronous_mode
    assert not fake.settings.synchronous_mode and fake.settings.fixed_delta_seconds is None
    kinds = {a.type_id.split(".")[0] for a in fake.actors}
    assert kinds == {"vehicle", "walker", "sensor", "controller"} and not fake.alive()
    assert fake.tm_sync is False and fake.tm_seed == 0
    assert fake.weather.cloudiness == 7.0
    kept = len(FrameDataset(tmp_path / "x"))  # the complete shards before the crash
    assert kept % 64 == 0 and kept < 150


def test_traffic_is_seeded_autopilot_and_walkers_are_started(carla, tmp_path):
    args = {**ARGS, "traffic_vehicles": 3, "traffic_walkers": 2, "tm_port": 8123, "seed": 4}
    record_carla_fpv_bev(tmp_path / "t", num_frames=20, **args)
    fake = server(carla)
    cars = [a for a in fake.actors if a.type_id.startswith("vehicle.") and a.autopilot]
    assert len(cars) == 3 and {c.autopilot for c in cars} == {(True, 8123)}
    assert fake.tm_seed == 4 and fake.tm_sync is False and fake.walker_seed == 4
    controllers = [a for a in fake.actors if a.type_id == "controller.ai.walker"]
    assert len(controllers) == 2 and all(c.calls == ["start", "go", "speed"] for c in controllers)
    assert all(c.parent.type_id.startswith("walker.") for c in controllers)
    assert not fake.alive()


def test_resume_equals_one_run(carla, tmp_path, monkeypatch):
    whole = FrameDataset(record_carla_fpv_bev(tmp_path / "w", num_frames=N, **ARGS))
    root = tmp_path / "r"
    record_carla_fpv_bev(root, num_frames=90, **ARGS)
    cut = FrameDataset(root)
    assert cut.column("truncated")[-1] and cut.column("step")[-1] > 0  # cut mid-episode
    fake = server(carla)
    fake.fail_at = fake.frame + 200  # then a crash, resumed on a fresh server
    with pytest.raises(RuntimeError, match="boom"):
        record_carla_fpv_bev(root, num_frames=N, **ARGS)
    carla.SERVERS[("localhost", 2000)] = carla.Server()
    record_carla_fpv_bev(root, num_frames=N, **ARGS)
    assert FrameDataset(root).content_hash == whole.content_hash
    other = record_carla_fpv_bev(tmp_path / "o", num_frames=N, **{**ARGS, "seed": 1})
    assert FrameDataset(other).content_hash != whole.content_hash
    with pytest.raises(ValueError, match="cannot resume.*views="):
        record_carla_fpv_bev(root, num_frames=N + 10, **{**ARGS, "bev_metres": 10.0})


def test_towns_take_turns_by_blocks_of_episodes(carla, tmp_path):
    args = {**ARGS, "town": ["Town02", "Town01"], "episodes_per_town": 2, "expert_fraction": 0.0}
    ds = FrameDataset(record_carla_fpv_bev(tmp_path / "m", num_frames=N, **args))
    episode, town = ds.column("episode"), ds.column("town")
    np.testing.assert_array_equal(town, np.where(episode // 2 % 2 == 0, 2, 1))
    fake = server(carla)
    blocks = (int(episode[-1]) // 2) + 1
    assert fake.loads == ["Town02", "Town01"] * (blocks // 2) + ["Town02"] * (blocks % 2)
    # synchronous again after every load (towns load asynchronously)
    assert sum(a.synchronous_mode for a in fake.applied) == 1 + len(fake.loads)


def test_client_factory_is_used(carla, tmp_path):
    seen = []

    def factory(host, port, timeout_s):
        seen.append((host, port, timeout_s))
        client = carla.Client("localhost", 2000)
        client.set_timeout(timeout_s)
        return client

    record_carla_fpv_bev(
        tmp_path / "f", num_frames=5, host="sim", port=3000, timeout_s=4.0, client_factory=factory,
        **ARGS,
    )  # fmt: skip
    assert seen == [("sim", 3000, 4.0)]


def test_missing_package_says_what_is_needed(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "carla", None)  # makes `import carla` raise ImportError
    with pytest.raises(ImportError, match=r"needs the CARLA Python API \(pip install carla==") as e:
        record_carla_fpv_bev(tmp_path / "n", num_frames=5, host="h", port=7, **ARGS)
    assert "running CARLA server at h:7" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "n").exists()


def test_connection_error_names_host_and_port(carla, tmp_path):
    with pytest.raises(ConnectionError, match="no CARLA server answered at simhost:2345"):
        record_carla_fpv_bev(tmp_path / "n", num_frames=5, host="simhost", port=2345, **ARGS)
    assert not (tmp_path / "n").exists()


def test_silent_sensors_time_out_naming_the_server_and_clean_up(carla, tmp_path):
    fake = server(carla)
    fake.deliver = False
    with pytest.raises(TimeoutError, match="sensor.camera.rgb: no image .* at localhost:2000"):
        record_carla_fpv_bev(tmp_path / "s", num_frames=5, timeout_s=0.05, **ARGS)
    assert fake.actors and not fake.alive() and not fake.settings.synchronous_mode


def test_unknown_ego_blueprint(carla, tmp_path):
    with pytest.raises(ValueError, match="ego_blueprint: .* no blueprint 'vehicle.robot'"):
        record_carla_fpv_bev(
            tmp_path / "b", num_frames=5, **{**ARGS, "ego_blueprint": "vehicle.robot"}
        )
    assert not server(carla).settings.synchronous_mode


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"town": []}, "town: expected at least one"),
        ({"town": "Mcity"}, "town: expected CARLA town names"),
        ({"fov_deg": 180.0}, r"fov_deg: expected a value in \(0.0, 180.0\)"),
        ({"fps": 0.0}, "fps: expected a value in"),
        ({"traffic_vehicles": -1}, "traffic_vehicles: expected an int >= 0"),
        ({"episodes_per_town": 0}, "episodes_per_town: expected an int >= 1"),
        ({"bev_size": 0}, "bev_size: expected an int >= 1"),
    ],
)
def test_bad_args(carla, tmp_path, change, match):
    with pytest.raises(ValueError, match=match):
        record_carla_fpv_bev(tmp_path / "x", num_frames=5, **{**ARGS, **change})
    assert not (tmp_path / "x").exists()


def test_town_numbers():
    assert [town_number(n) for n in ("Town01", "Town10HD_Opt", "Town05_Opt")] == [1, 10, 5]


def test_config_keys_are_recorder_arguments():
    conf = Path(__file__).resolve().parent.parent / "conf" / "data" / "carla_fpv_bev.yaml"
    cfg = yaml.safe_load(conf.read_text())
    params = set(inspect.signature(record_carla_fpv_bev).parameters)
    builder_keys = {"root", "towns", "frames_per_split", "traffic", "weather", "channels"}
    builder_keys |= {"datamodule", "bev_probe"}  # navlab-pretrain's, not the recorder's
    assert set(cfg) - builder_keys <= params, sorted(set(cfg) - builder_keys - params)
    assert set(cfg["traffic"]) == {"vehicles", "walkers"}
    assert all(town_number(t) for towns in cfg["towns"].values() for t in towns)
