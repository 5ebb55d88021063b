"""A seeded procedural town: a grid of road tiles with sidewalks, buildings, props and weather.

Conventions:

* World frame: metres, x east, y north, z up; the town's south-west corner is the origin.
  ``size = (nx, ny)`` tiles of ``tile_m`` metres; tile ``(ix, iy)`` covers
  ``[ix * tile_m, (ix + 1) * tile_m) x [iy * tile_m, (iy + 1) * tile_m)``. Per-tile arrays are
  indexed ``[iy, ix]``.
* Yaw: radians, 0 faces +x (east), counter-clockwise positive (pi / 2 faces north).
* Tile sides are numbered counter-clockwise from east: 0 E, 1 N, 2 W, 3 S. ``openings[iy, ix]``
  is a 4-bit mask, bit ``s`` set when the road leaves the tile through side ``s``. Roads are
  generated as edges between neighbouring tiles, so both sides of every tile edge agree by
  construction, and no road leaves the town.
* Road-layout classes (the six of the thesis's Fig. 2.5), :data:`ROAD_CLASSES`: straight, left
  turn, right turn, T-junction, 4-way intersection, dead end. A corner is a left or a right turn
  depending on the way it is driven, so a tile's class is the one seen when entering it from its
  *entry side*: the side towards the tile it was reached from in a breadth-first walk of the
  road network from tile ``(0, 0)`` (a walk's first tile enters from its lowest open side).
  :meth:`Town.road_class_at` with a ``yaw`` labels a corner by the robot's heading instead.
* Ground, :data:`GROUND_CLASSES`: road (with a dashed centre line), sidewalk beside it, and verge
  (everything else at ground level: setbacks, empty lots). Road, sidewalk and verge are free;
  buildings and props are the obstacles, all axis-aligned boxes standing on the ground, their
  edges on a :data:`RASTER_M` grid so the occupancy raster is exact.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

ROAD_CLASSES = ("straight", "left_turn", "right_turn", "t_junction", "intersection", "dead_end")
STRAIGHT, LEFT_TURN, RIGHT_TURN, T_JUNCTION, INTERSECTION, DEAD_END = range(6)

GROUND_CLASSES = ("road", "marking", "sidewalk", "verge")
ROAD, MARKING, SIDEWALK, VERGE = range(4)

RASTER_M = 0.25  # raster cell; box edges snap to it, so raster lookups equal exact box tests
SIDE_STEP = ((1, 0), (0, 1), (-1, 0), (0, -1))  # (dix, diy) through sides E, N, W, S
_DASH_M = 3.0  # centre-line dash period: half paint, half gap
_MARKING_HALF_M = 0.15
_MIN_SETBACK_M = 0.5  # least gap between the sidewalk and a building


@dataclass(frozen=True)
class Weather:
    """Seeded lighting and colour parameters of a town.

    Attributes:
        sun_azimuth: radians, counter-clockwise from +x.
        sun_elevation: radians above the horizon.
        brightness: multiplies every lit colour.
        ambient: fraction of light that reaches faces turned away from the sun.
        fog_density: per metre; a colour at distance d keeps ``exp(-fog_density * d)``.
        fog_rgb: (3,) float in [0, 1], also the sky's colour at the horizon.
        sky_rgb: (3,) float in [0, 1], the sky's colour at the top of a 90-degree view.
        ground_rgb: (4, 3) float in [0, 1], one colour per ground class.
    """

    sun_azimuth: float
    sun_elevation: float
    brightness: float
    ambient: float
    fog_density: float
    fog_rgb: np.ndarray
    sky_rgb: np.ndarray
    ground_rgb: np.ndarray

    @property
    def sun_dir(self) -> np.ndarray:
        """(3,) unit vector towards the sun."""
        ce = math.cos(self.sun_elevation)
        return np.array(
            [
                ce * math.cos(self.sun_azimuth),
                ce * math.sin(self.sun_azimuth),
                math.sin(self.sun_elevation),
            ]
        )


@dataclass(frozen=True)
class Town:
    """A grid of road tiles with its obstacles and weather; the rasters derive from the fields.

    Build one with :func:`make_town`; ``dataclasses.replace(town, boxes=..., box_rgb=...)`` gives
    the same town with other obstacles (the rasters are rebuilt).

    Attributes:
        openings: (ny, nx) uint8 side masks (bit 0 E, 1 N, 2 W, 3 S).
        tile_m: tile edge length in metres.
        road_width_m: full width of the road.
        sidewalk_m: width of the sidewalk on each side of the road.
        boxes: (M, 5) float ``[xmin, ymin, xmax, ymax, height]`` of obstacles, x/y edges on the
            :data:`RASTER_M` grid, half-open in x and y (``xmin <= x < xmax``).
        box_rgb: (M, 3) float in [0, 1], each box's colour.
        weather: lighting and colours.
        classes: (ny, nx) int8 road-layout class per tile (derived).
        entry_sides: (ny, nx) int8 side each tile is entered from (derived).
        occupancy: (ny * tile_m / RASTER_M, nx * tile_m / RASTER_M) bool, row = y cell (derived).
        ground: like ``occupancy``, uint8 ground class per cell (derived).
    """

    openings: np.ndarray
    tile_m: float
    road_width_m: float
    sidewalk_m: float
    boxes: np.ndarray
    box_rgb: np.ndarray
    weather: Weather
    classes: np.ndarray = field(init=False, repr=False)
    entry_sides: np.ndarray = field(init=False, repr=False)
    occupancy: np.ndarray = field(init=False, repr=False)
    ground: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        openings = np.asarray(self.openings, dtype=np.uint8)
        if openings.ndim != 2 or openings.size < 2 or openings.max() > 15:
            raise ValueError(
                f"Town.openings: expected an (ny, nx) array of 4-bit masks with >= 2 tiles, "
                f"got shape {openings.shape}"
            )
        cells = self.tile_m / RASTER_M
        if not (
            cells == round(cells) and 0 < self.road_width_m + 2 * self.sidewalk_m < self.tile_m
        ):
            raise ValueError(
                f"Town: tile_m must be a multiple of {RASTER_M} and exceed road_width_m + "
                f"2 * sidewalk_m, got tile_m={self.tile_m}, road_width_m={self.road_width_m}, "
                f"sidewalk_m={self.sidewalk_m}"
            )
        boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 5)
        box_rgb = np.asarray(self.box_rgb, dtype=np.float32).reshape(-1, 3)
        if len(boxes) != len(box_rgb):
            raise ValueError(f"Town: {len(boxes)} boxes but {len(box_rgb)} box_rgb rows")
        classes, entry = _classify(openings)
        ny, nx = openings.shape
        shape = (ny * round(cells), nx * round(cells))
        setattr_ = object.__setattr__  # frozen: the derived fields are set once, here
        setattr_(self, "openings", openings)
        setattr_(self, "boxes", boxes)
        setattr_(self, "box_rgb", box_rgb)
        setattr_(self, "classes", classes)
        setattr_(self, "entry_sides", entry)
        setattr_(self, "occupancy", _rasterise_boxes(boxes, shape))
        centres = (np.arange(max(shape)) + 0.5) * RASTER_M
        gx, gy = np.meshgrid(centres[: shape[1]], centres[: shape[0]])
        setattr_(self, "ground", self.ground_class(np.stack([gx, gy], axis=-1)))

    @property
    def size(self) -> tuple[int, int]:
        """(nx, ny) tiles."""
        return self.openings.shape[1], self.openings.shape[0]

    @property
    def extent_m(self) -> tuple[float, float]:
        """(width, height) of the town in metres."""
        return self.size[0] * self.tile_m, self.size[1] * self.tile_m

    def tile_at(self, x: float, y: float) -> tuple[int, int]:
        """The (ix, iy) tile under a world point; raises ValueError outside the town."""
        ix, iy = math.floor(x / self.tile_m), math.floor(y / self.tile_m)
        if not (0 <= ix < self.size[0] and 0 <= iy < self.size[1]):
            raise ValueError(f"Town.tile_at: point ({x}, {y}) is outside the town {self.extent_m}")
        return ix, iy

    def road_class_at(self, x: float, y: float, yaw: float | None = None) -> int:
        """The road-layout class (index into :data:`ROAD_CLASSES`) of the tile under a point.

        Args:
            x: world x in metres.
            y: world y in metres.
            yaw: optional heading (radians); when given, a corner is labelled left or right turn
                as driven along the heading (snapped to the nearest side) instead of from the
                tile's entry side. Other classes do not depend on the heading.

        Returns:
            The class index.
        """
        ix, iy = self.tile_at(x, y)
        cls = int(self.classes[iy, ix])
        if yaw is None or cls not in (LEFT_TURN, RIGHT_TURN):
            return cls
        travel = round(yaw / (math.pi / 2)) % 4
        return _corner_class(int(self.openings[iy, ix]), entry=(travel + 2) % 4)

    def occupied(self, points_xy: np.ndarray) -> np.ndarray:
        """Whether world points are inside an obstacle (exact box test; outside the town too).

        Args:
            points_xy: (..., 2) world points in metres.

        Returns:
            (...) bool, True inside a building or prop or outside the town.
        """
        p = np.asarray(points_xy, dtype=np.float64)
        x, y = p[..., 0, None], p[..., 1, None]
        b = self.boxes
        inside = (b[:, 0] <= x) & (x < b[:, 2]) & (b[:, 1] <= y) & (y < b[:, 3])
        width, height = self.extent_m
        outside = (p[..., 0] < 0) | (p[..., 0] >= width) | (p[..., 1] < 0) | (p[..., 1] >= height)
        return inside.any(axis=-1) | outside

    def ground_class(self, points_xy: np.ndarray) -> np.ndarray:
        """The ground class (index into :data:`GROUND_CLASSES`) under world points.

        Points outside the town are verge.

        Args:
            points_xy: (..., 2) world points in metres.

        Returns:
            (...) uint8 ground classes.
        """
        p = np.asarray(points_xy, dtype=np.float64)
        nx, ny = self.size
        ix = np.floor(p[..., 0] / self.tile_m).astype(np.int64)
        iy = np.floor(p[..., 1] / self.tile_m).astype(np.int64)
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        mask = np.where(inside, self.openings[iy.clip(0, ny - 1), ix.clip(0, nx - 1)], 0)
        u = p[..., 0] - (ix + 0.5) * self.tile_m  # tile-local, origin at the tile's centre
        v = p[..., 1] - (iy + 0.5) * self.tile_m
        half = self.road_width_m / 2
        road = _road_shape(u, v, mask, half) & inside
        walk = _road_shape(u, v, mask, half + self.sidewalk_m) & inside
        # the centre line runs along each open arm; dashes are measured from the tile centre
        along = np.where(np.abs(v) < _MARKING_HALF_M, np.abs(u), np.abs(v))
        line = (np.abs(u) < _MARKING_HALF_M) | (np.abs(v) < _MARKING_HALF_M)
        marking = road & line & (along % _DASH_M < _DASH_M / 2) & (along > half)
        out = np.full(p.shape[:-1], VERGE, dtype=np.uint8)
        out[walk] = SIDEWALK
        out[road] = ROAD
        out[marking] = MARKING
        return out

    def patterns(self, radius: int = 1) -> frozenset[bytes]:
        """The tile neighbourhoods the town uses, to check that a held-out town is unseen.

        Args:
            radius: neighbourhood radius in tiles; 0 gives the opening masks used.

        Returns:
            One ``bytes`` key per distinct ``(2 radius + 1)^2`` window of opening masks (tiles
            outside the town read 255).
        """
        if radius < 0:
            raise ValueError(f"Town.patterns: radius must be >= 0, got {radius}")
        padded = np.pad(self.openings, radius, constant_values=255)
        ny, nx = self.openings.shape
        k = 2 * radius + 1
        return frozenset(
            padded[iy : iy + k, ix : ix + k].tobytes() for iy in range(ny) for ix in range(nx)
        )


def check_unseen_towns(
    train_seeds: Sequence[int],
    heldout_seeds: Sequence[int],
    *,
    radius: int = 1,
    town_kwargs: Mapping[str, Any] | None = None,
) -> None:
    """Refuses held-out towns that reuse a tile neighbourhood of a training town.

    A held-out town is a true unseen test only if none of its ``(2 radius + 1)^2`` windows of
    road openings (:meth:`Town.patterns`) occurs in any training town: each tile's road layout
    together with its neighbours' is new. With radius 1, eight 8x8 training towns (seeds 0-7)
    and held-out seeds 100-103 share no window.

    Args:
        train_seeds: the training towns' seeds.
        heldout_seeds: the held-out towns' seeds.
        radius: neighbourhood radius in tiles (0 compares single tiles' opening masks, which
            any two towns of some size share).
        town_kwargs: the other ``make_town`` arguments both splits use.

    Raises:
        ValueError: a held-out seed is also a training seed, or a held-out town shares
            windows with the training towns (the message names the seeds and counts).
    """
    kwargs = dict(town_kwargs or {})
    both = sorted(set(train_seeds) & set(heldout_seeds))
    if both:
        raise ValueError(f"towns: seeds {both} are in both the training and the held-out towns")
    seen: set[bytes] = set()
    for seed in train_seeds:
        seen |= make_town(seed, **kwargs).patterns(radius)
    clashes = {}
    for seed in heldout_seeds:
        shared = len(make_town(seed, **kwargs).patterns(radius) & seen)
        if shared:
            clashes[seed] = shared
    if clashes:
        listed = ", ".join(f"seed {s}: {n}" for s, n in clashes.items())
        raise ValueError(
            f"towns.heldout: towns reuse radius-{radius} tile neighbourhoods of the training "
            f"towns ({listed} shared windows); pick other held-out seeds"
        )


def _road_shape(u: np.ndarray, v: np.ndarray, mask: np.ndarray, half: float) -> np.ndarray:
    """Whether tile-local points lie in the centre square or an open arm of half-width half."""
    centre = (np.abs(u) <= half) & (np.abs(v) <= half)
    arms = (
        (((mask >> 0) & 1).astype(bool) & (u >= 0) & (np.abs(v) <= half))
        | (((mask >> 1) & 1).astype(bool) & (v >= 0) & (np.abs(u) <= half))
        | (((mask >> 2) & 1).astype(bool) & (u <= 0) & (np.abs(v) <= half))
        | (((mask >> 3) & 1).astype(bool) & (v <= 0) & (np.abs(u) <= half))
    )
    return centre | arms


def _sides(mask: int) -> list[int]:
    return [s for s in range(4) if mask >> s & 1]


def _corner_class(mask: int, entry: int) -> int:
    """Left or right turn for a corner tile driven in from side ``entry``.

    A corner joins sides a and a + 1 (mod 4). Entering from a and leaving through a + 1 turns
    clockwise, i.e. right; the other way is a left turn. A heading that points out through an
    opening counts as having entered from the other opening.
    """
    a = next(s for s in range(4) if mask >> s & 1 and mask >> ((s + 1) % 4) & 1)
    return RIGHT_TURN if entry in (a, (a + 3) % 4) else LEFT_TURN


def layout_class(mask: int, entry: int) -> int:
    """The road-layout class of a tile with opening ``mask`` entered from side ``entry``.

    Args:
        mask: 4-bit opening mask (bit 0 E, 1 N, 2 W, 3 S), at least one bit set.
        entry: the side (0-3) the tile is entered from.

    Returns:
        An index into :data:`ROAD_CLASSES`.
    """
    sides = _sides(mask)
    if not sides:
        raise ValueError(f"layout_class: mask {mask} has no open side")
    if len(sides) == 1:
        return DEAD_END
    if len(sides) == 3:
        return T_JUNCTION
    if len(sides) == 4:
        return INTERSECTION
    if (sides[1] - sides[0]) % 4 == 2:
        return STRAIGHT
    return _corner_class(mask, entry)


def _classify(openings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry sides from a BFS of the road network from tile (0, 0), and the classes they give."""
    ny, nx = openings.shape
    entry = np.full((ny, nx), -1, dtype=np.int8)
    classes = np.zeros((ny, nx), dtype=np.int8)
    for iy0 in range(ny):
        for ix0 in range(nx):
            if entry[iy0, ix0] >= 0:
                continue
            mask0 = int(openings[iy0, ix0])
            if mask0 == 0:
                raise ValueError(f"Town.openings: tile ({ix0}, {iy0}) has no road")
            entry[iy0, ix0] = _sides(mask0)[0]
            queue = deque([(ix0, iy0)])
            while queue:
                ix, iy = queue.popleft()
                mask = int(openings[iy, ix])
                classes[iy, ix] = layout_class(mask, int(entry[iy, ix]))
                for side in _sides(mask):
                    jx, jy = ix + SIDE_STEP[side][0], iy + SIDE_STEP[side][1]
                    back = (side + 2) % 4
                    if not (0 <= jx < nx and 0 <= jy < ny) or not openings[jy, jx] >> back & 1:
                        raise ValueError(
                            f"Town.openings: the road leaving tile ({ix}, {iy}) through side "
                            f"{side} does not enter tile ({jx}, {jy})"
                        )
                    if entry[jy, jx] < 0:
                        entry[jy, jx] = back
                        queue.append((jx, jy))
    return classes, entry


def _rasterise_boxes(boxes: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    occ = np.zeros(shape, dtype=bool)
    cells = np.rint(boxes[:, :4] / RASTER_M).astype(np.int64)
    for x0, y0, x1, y1 in cells:
        occ[max(y0, 0) : max(y1, 0), max(x0, 0) : max(x1, 0)] = True
    return occ


def make_town(
    seed: int,
    *,
    size: tuple[int, int] = (8, 8),
    tile_m: float = 20.0,
    road_width_m: float = 7.0,
    sidewalk_m: float = 2.0,
    loop_prob: float = 0.3,
    building_prob: float = 0.85,
    props_per_tile: float = 3.0,
) -> Town:
    """Generate a town: a random spanning tree of tile edges plus extra loop edges.

    The spanning tree makes every tile reachable and gives dead ends, straights and turns; each
    remaining tile edge becomes road with probability ``loop_prob``, which adds junctions.

    Args:
        seed: seeds everything (layout, obstacles, colours, weather).
        size: (nx, ny) tiles, at least two tiles in all.
        tile_m: tile edge in metres, a multiple of :data:`RASTER_M`.
        road_width_m: full road width.
        sidewalk_m: sidewalk width on each side.
        loop_prob: probability that a non-tree tile edge carries a road.
        building_prob: probability that each building lot (a tile corner, or a closed side)
            holds a building rather than an empty lot.
        props_per_tile: mean number of props (small boxes) per tile, placed on verge.

    Returns:
        The town.
    """
    if (
        len(size) != 2
        or not all(isinstance(n, int | np.integer) and n >= 1 for n in size)
        or size[0] * size[1] < 2
    ):
        raise ValueError(f"make_town: size must be (nx, ny) positive ints, >= 2 tiles, got {size}")
    for name, p in (("loop_prob", loop_prob), ("building_prob", building_prob)):
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"make_town: {name} must be in [0, 1], got {p}")
    rng = np.random.default_rng(seed)
    openings = _road_network(rng, int(size[0]), int(size[1]), loop_prob)
    town = Town(
        openings=openings,
        tile_m=tile_m,
        road_width_m=road_width_m,
        sidewalk_m=sidewalk_m,
        boxes=np.zeros((0, 5)),
        box_rgb=np.zeros((0, 3)),
        weather=_weather(rng),
    )
    buildings = _buildings(town, rng, building_prob)
    props = _props(town, rng, buildings, props_per_tile)
    boxes = np.concatenate([buildings, props])
    rgb = np.concatenate(
        [
            rng.uniform(0.35, 0.9, (len(buildings), 3)),  # facades
            rng.uniform(0.05, 1.0, (len(props), 3)),  # bins, kiosks, posts: anything goes
        ]
    )
    return dataclasses.replace(town, boxes=boxes, box_rgb=rgb)


def _road_network(rng: np.random.Generator, nx: int, ny: int, loop_prob: float) -> np.ndarray:
    """Opening masks from a randomised-Kruskal spanning tree plus random extra edges."""
    # an edge is (ix, iy, side) with side 0 (to the east neighbour) or 1 (to the north one)
    edges = [(ix, iy, 0) for iy in range(ny) for ix in range(nx - 1)]
    edges += [(ix, iy, 1) for iy in range(ny - 1) for ix in range(nx)]
    order = rng.permutation(len(edges))
    parent = list(range(nx * ny))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    openings = np.zeros((ny, nx), dtype=np.uint8)
    extra = rng.random(len(edges)) < loop_prob
    for k in order:
        ix, iy, side = edges[k]
        jx, jy = ix + SIDE_STEP[side][0], iy + SIDE_STEP[side][1]
        a, b = root(iy * nx + ix), root(jy * nx + jx)
        if a != b or extra[k]:
            parent[a] = b
            openings[iy, ix] |= 1 << side
            openings[jy, jx] |= 1 << (side + 2)
    return openings


def _weather(rng: np.random.Generator) -> Weather:
    road = rng.uniform(0.18, 0.35) * np.ones(3) + rng.uniform(-0.03, 0.03, 3)
    marking = np.array([0.9, 0.85, rng.uniform(0.3, 0.9)])  # white to yellow
    sidewalk = rng.uniform(0.5, 0.7) * np.ones(3) + rng.uniform(-0.05, 0.05, 3)
    verge = np.array([rng.uniform(0.2, 0.45), rng.uniform(0.4, 0.6), rng.uniform(0.15, 0.3)])
    return Weather(
        sun_azimuth=float(rng.uniform(0, 2 * math.pi)),
        sun_elevation=float(rng.uniform(math.radians(15), math.radians(75))),
        brightness=float(rng.uniform(0.7, 1.2)),
        ambient=float(rng.uniform(0.3, 0.6)),
        fog_density=float(rng.uniform(0.003, 0.03)),
        fog_rgb=rng.uniform(0.65, 0.9) * np.ones(3) + rng.uniform(-0.05, 0.05, 3),
        sky_rgb=np.array([rng.uniform(0.2, 0.5), rng.uniform(0.4, 0.7), rng.uniform(0.8, 1.0)]),
        ground_rgb=np.clip(np.stack([road, marking, sidewalk, verge]), 0.0, 1.0),
    )


def _snap(v: float) -> float:
    return round(v / RASTER_M) * RASTER_M


def _buildings(town: Town, rng: np.random.Generator, prob: float) -> np.ndarray:
    """Buildings on each tile's four corner lots and on the lot across each closed side.

    Lots start one setback (0.5-2 m, snapped) beyond the sidewalk and run to the tile edge, so
    neighbouring tiles' buildings form city blocks.
    """
    half, edge = town.road_width_m / 2 + town.sidewalk_m, town.tile_m / 2
    out = []
    nx, ny = town.size
    for iy in range(ny):
        for ix in range(nx):
            cx, cy = (ix + 0.5) * town.tile_m, (iy + 0.5) * town.tile_m
            mask = int(town.openings[iy, ix])
            for side in range(4):
                if mask >> side & 1 or rng.random() >= prob:
                    continue
                s = _snap(rng.uniform(_MIN_SETBACK_M, 2.0))
                du, dv = SIDE_STEP[side]
                # across the road's width, up to the corner lots' least setback: boxes stay
                # disjoint, which the FPV's nearest-entry occlusion relies on
                across = half + _MIN_SETBACK_M
                if du:
                    u0, u1 = sorted((du * (half + s), du * edge))
                    v0, v1 = -across, across
                else:
                    v0, v1 = sorted((dv * (half + s), dv * edge))
                    u0, u1 = -across, across
                out.append((cx + u0, cy + v0, cx + u1, cy + v1, rng.uniform(3.0, 18.0)))
            for su, sv in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
                if rng.random() >= prob:
                    continue
                s = _snap(rng.uniform(_MIN_SETBACK_M, 2.0))
                u0, u1 = sorted((su * (half + s), su * edge))
                v0, v1 = sorted((sv * (half + s), sv * edge))
                out.append((cx + u0, cy + v0, cx + u1, cy + v1, rng.uniform(3.0, 25.0)))
    boxes = np.array(out, dtype=np.float64).reshape(-1, 5)
    boxes[:, :4] = np.rint(boxes[:, :4] / RASTER_M) * RASTER_M
    return boxes


def _props(
    town: Town, rng: np.random.Generator, buildings: np.ndarray, per_tile: float
) -> np.ndarray:
    """Small boxes dropped at random on verge, rejected where they touch road, sidewalk or
    another box."""
    placed = [buildings]
    nx, ny = town.size
    counts = rng.poisson(per_tile, nx * ny)
    for tile, count in enumerate(counts):
        ox, oy = (tile % nx) * town.tile_m, (tile // nx) * town.tile_m
        for _ in range(count):
            w, d = _snap(rng.uniform(0.25, 1.0)), _snap(rng.uniform(0.25, 1.0))
            x0 = _snap(ox + rng.uniform(0, town.tile_m - w))
            y0 = _snap(oy + rng.uniform(0, town.tile_m - d))
            box = np.array([x0, y0, x0 + w, y0 + d, rng.uniform(0.4, 2.5)])
            corners = np.array(
                [
                    [x0, y0],
                    [x0 + w - 1e-6, y0],
                    [x0, y0 + d - 1e-6],
                    [x0 + w - 1e-6, y0 + d - 1e-6],
                    [x0 + w / 2, y0 + d / 2],
                ]
            )
            if (town.ground_class(corners) != VERGE).any():
                continue
            others = np.concatenate(placed)
            overlap = (
                (others[:, 0] < box[2])
                & (box[0] < others[:, 2])
                & (others[:, 1] < box[3])
                & (box[1] < others[:, 3])
            )
            if not overlap.any():
                placed.append(box[None])
    return np.concatenate(placed[1:]) if len(placed) > 1 else np.zeros((0, 5))
