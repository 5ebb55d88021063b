"""Non-player traffic for the procedural town: vehicles driving random routes in the right lane.

The thesis made its CARLA data more realistic with "weather randomization and non-player
traffic" (ch. 2.3.2.1); :class:`Traffic` is the town's counterpart. Each vehicle drives a seeded
random walk over the road tiles (at every tile a random exit other than the way it came; a dead
end turns it round) at one constant speed, along the right-hand lane of the road centre lines.
A vehicle's state is its arc length ``s`` along its route: driving freely, ``s = start + speed
* t``, so :meth:`Traffic.boxes_at` is a pure function of ``(town, seed, t)`` that can be asked
for any time in any order. :meth:`Traffic.advance` is the alternative that yields to a robot,
as CARLA's autopilot brakes for obstacles: a vehicle holds still for a control step whenever
moving on would bring it, or the ``gap_m`` ahead of it, onto the robot's disc. Its positions
then depend on the robot's path too, step by step.

Geometry (conventions of :mod:`.town`):

* The renderers intersect axis-aligned boxes, so a vehicle is one: ``length x width`` on an
  east-west arm, ``width x length`` on a north-south one, ``height`` tall. A turn is two
  straight lane segments meeting at a corner point near the tile centre, where the box snaps to
  the new axis; a dead end's U-turn slides across to the other lane, still along the road.
* The lane line is ``lane_offset_m = min(R / 2, R - length / 2)`` right of the centre line
  (``R`` half the road width): the middle of the lane, or nearer the centre line where that is
  what keeps a long vehicle on the road while it turns (its box reaches ``lane_offset_m +
  length / 2`` from the tile centre at the corner point). The default vehicles (3.5 x 1.8 x
  1.5 m city cars, short enough to turn there) keep to the middle of the default 7 m road's
  lanes, 1.75 m right of the centre line and 0.85 m clear of it: a robot on the centre line
  has 0.55 m to either side before it touches a passing car.
* Vehicles are ghosts to each other: they are placed apart at ``t = 0`` but do not yield to
  one another, so two may cross through each other at a junction, or merge into one longer box
  when their routes join in step. The FPV renderer draws overlapping vehicles exactly while the
  camera is below their roofs (the robot's 1 m camera, 1.5 m vehicles).
* They start clear of a ``clear_of`` disc (the robot's start).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from navlab.envs.pointnav.robot import disc_overlaps
from navlab.envs.pointnav.town import SIDE_STEP, Town

VEHICLE_SIZE_M = (3.5, 1.8, 1.5)  # length, width, height: a city car
YIELD_GAP_M = 2.0  # a yielding vehicle keeps this much road between its front and the robot
_PLACE_TRIES = 200  # random placements per vehicle before the town counts as full
_START_GAP_M = 1.0  # least gap between vehicles, and to the clear_of disc, at t = 0
_EXTEND_TILES = 16  # tiles added to a route each time a query runs past its end


class _Route:
    """One vehicle's lane polyline: points (P, 2), the box axis of each segment (P - 1,) and
    the arc length at each point (P,), extended tile by tile as far as it is asked for."""

    def __init__(self, town: Town, offset: float, rng: np.random.Generator) -> None:
        self.town, self.offset, self.rng = town, offset, rng
        nx, ny = town.size
        self.tile = (int(rng.integers(nx)), int(rng.integers(ny)))
        mask = int(town.openings[self.tile[1], self.tile[0]])
        self.entry = int(rng.choice([s for s in range(4) if mask >> s & 1]))
        self.points, self.axes = self._traverse()
        self.arc = _arc(self.points)

    def _traverse(self) -> tuple[np.ndarray, np.ndarray]:
        """The lane points and segment axes across the current tile; steps on to the next."""
        town, o = self.town, self.offset
        (ix, iy), a = self.tile, self.entry
        mask = int(town.openings[iy, ix])
        exits = [s for s in range(4) if mask >> s & 1 and s != a]
        b = int(self.rng.choice(exits)) if exits else a  # a dead end turns the vehicle round
        centre = (np.array([ix, iy], dtype=np.float64) + 0.5) * town.tile_m
        d_in, d_out = -np.array(SIDE_STEP[a], float), np.array(SIDE_STEP[b], float)
        r_in, r_out = _right(d_in), _right(d_out)
        half = town.tile_m / 2
        points = [centre - d_in * half + o * r_in]
        if b == a:  # U-turn: up to the centre, across to the other lane
            points += [centre + o * r_in, centre + o * r_out]
        elif b != (a + 2) % 4:  # a turn: where the two lane lines cross
            points.append(centre + o * (r_in + r_out))
        points.append(centre + d_out * half + o * r_out)
        axes = [_axis(d_in)] * (len(points) - 2) + [_axis(d_out)]
        self.tile, self.entry = (ix + SIDE_STEP[b][0], iy + SIDE_STEP[b][1]), (b + 2) % 4
        return np.array(points), np.array(axes, dtype=np.int64)

    def extend_past(self, s: float) -> None:
        """Extends the route until it runs past arc length s."""
        while self.arc[-1] <= s:
            parts = [self._traverse() for _ in range(_EXTEND_TILES)]
            # each traversal starts where the previous one ended
            self.points = np.concatenate([self.points, *(p[1:] for p, _ in parts)])
            self.axes = np.concatenate([self.axes, *(a for _, a in parts)])
            self.arc = _arc(self.points)


def _right(d: np.ndarray) -> np.ndarray:
    return np.array([d[1], -d[0]])


def _axis(d: np.ndarray) -> int:
    return 0 if d[0] != 0 else 1  # 0: along x (east-west), 1: along y


def _arc(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _locate(
    points: np.ndarray, axes: np.ndarray, arc: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (..., 2), box axes (...) and unit headings (..., 2) at arc lengths s (...) of a
    polyline with ``arc[0] <= s < arc[-1]``."""
    k = np.searchsorted(arc, s, side="right") - 1
    seg = points[k + 1] - points[k]
    length = arc[k + 1] - arc[k]
    centre = points[k] + seg * ((s - arc[k]) / length)[..., None]
    return centre, axes[k], seg / length[..., None]


class Traffic:
    """Vehicles driving seeded random routes along the right-hand lanes at a constant speed.

    Args:
        town: the town.
        num_vehicles: how many, >= 0.
        seed: int or ints; vehicle ``k`` draws from its own stream of it, so the first
            vehicles of a larger fleet are those of a smaller one (same ``clear_of``).
        speed_mps: driving speed along the lane, > 0.
        size_m: (length, width, height) of every vehicle in metres.
        clear_of: ``(x, y, radius)``: a disc that every vehicle keeps 1 m away from at
            ``t = 0`` (they also start 1 m apart), e.g. the robot's start.

    Attributes:
        start: (num_vehicles,) arc lengths along the routes at ``t = 0``.
        rgb: (num_vehicles, 3) float32 body colours in [0, 1].
        lane_offset_m: distance from the road centre line to the vehicles' centres.
    """

    def __init__(
        self,
        town: Town,
        num_vehicles: int,
        seed: int | Sequence[int],
        *,
        speed_mps: float = 5.0,
        size_m: tuple[float, float, float] = VEHICLE_SIZE_M,
        clear_of: tuple[float, float, float] | None = None,
    ) -> None:
        if not isinstance(num_vehicles, int | np.integer) or num_vehicles < 0:
            raise ValueError(f"Traffic: num_vehicles must be an int >= 0, got {num_vehicles!r}")
        if not (math.isfinite(speed_mps) and speed_mps > 0):
            raise ValueError(f"Traffic: speed_mps must be a finite number > 0, got {speed_mps}")
        if len(size_m) != 3 or not all(v > 0 for v in size_m):
            raise ValueError(f"Traffic: size_m must be (length, width, height) > 0, got {size_m}")
        length, width, height = (float(v) for v in size_m)
        half = town.road_width_m / 2
        offset = min(half / 2, half - length / 2)
        if offset < width / 2:  # the vehicle would cross the centre line
            raise ValueError(
                f"Traffic: a {length} x {width} m vehicle needs road_width_m >= "
                f"{max(2 * width, width + length)} to keep to its lane through turns, got "
                f"{town.road_width_m}"
            )
        self.town, self.speed_mps, self.lane_offset_m = town, float(speed_mps), offset
        self.size_m = (length, width, height)
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(num_vehicles)]
        self.rgb = np.array([r.uniform(0.05, 0.95, 3) for r in rngs], np.float32).reshape(-1, 3)
        self._routes: list[_Route] = []
        start, placed = [], np.zeros((0, 5))
        for k, rng in enumerate(rngs):
            for _ in range(_PLACE_TRIES):
                route = _Route(town, offset, rng)
                s = float(rng.uniform(0.0, route.arc[-1]))
                centre, axis, _ = _locate(route.points, route.axes, route.arc, np.array(s))
                box = self._box(centre, axis)
                if not (_near(box, placed) or _near_disc(box, clear_of)):
                    break
            else:
                raise ValueError(
                    f"Traffic: no room for vehicle {k} of {num_vehicles} in the town after "
                    f"{_PLACE_TRIES} tries; use fewer vehicles"
                )
            self._routes.append(route)
            start.append(s)
            placed = np.concatenate([placed, box[None]])
        self.start = np.array(start, dtype=np.float64)
        self._flatten()

    def __len__(self) -> int:
        return len(self._routes)

    def _flatten(self) -> None:
        """All routes as one polyline (route k's arc lengths shifted by ``_base[k]``), so one
        search locates every vehicle."""
        ends = np.array([r.arc[-1] for r in self._routes])
        self._ends = ends
        self._base = np.concatenate([[0.0], np.cumsum(ends + 1.0)])[:-1]
        if not self._routes:
            return
        self._points = np.concatenate([r.points for r in self._routes])
        # one axis per point: the last point's (never used: s stays below the route's end)
        self._axes = np.concatenate([np.append(r.axes, 0) for r in self._routes])
        shifted = zip(self._routes, self._base, strict=True)
        self._arc = np.concatenate([r.arc + b for r, b in shifted])

    def _locate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres (..., N, 2), axes (..., N), headings (..., N, 2) at arc lengths s (..., N)."""
        far = s.reshape(-1, len(self)).max(axis=0, initial=-np.inf)
        if (far >= self._ends).any():
            for route, f in zip(self._routes, far, strict=True):
                route.extend_past(f)
            self._flatten()
        return _locate(self._points, self._axes, self._arc, s + self._base)

    def boxes_of(self, s: np.ndarray) -> np.ndarray:
        """The boxes of the vehicles at arc lengths s along their routes.

        Args:
            s: (..., num_vehicles) arc lengths in metres, >= 0.

        Returns:
            (..., num_vehicles, 5) float64 ``[xmin, ymin, xmax, ymax, height]``.
        """
        s = np.asarray(s, dtype=np.float64)
        if s.shape[-1:] != (len(self),) or not (np.isfinite(s).all() and (s >= 0).all()):
            raise ValueError(
                f"Traffic.boxes_of: s must be finite arc lengths >= 0 of shape (..., "
                f"{len(self)}), got shape {s.shape}"
            )
        if not self._routes:
            return np.zeros((*s.shape, 5))
        centre, axis, _ = self._locate(s)
        return self._box(centre, axis)

    def boxes_at(self, t: float | np.ndarray) -> np.ndarray:
        """The boxes of the freely driving vehicles at time t.

        Args:
            t: seconds since the start, >= 0; a float or an array of any shape.

        Returns:
            (..., num_vehicles, 5) float64 ``[xmin, ymin, xmax, ymax, height]`` (``...`` the
            shape of t).
        """
        t = np.asarray(t, dtype=np.float64)
        if not (np.isfinite(t).all() and (t >= 0).all()):
            raise ValueError(f"Traffic.boxes_at: t must be finite seconds >= 0, got {t}")
        return self.boxes_of(self.start + self.speed_mps * t[..., None])

    def advance(
        self,
        s: np.ndarray,
        boxes: np.ndarray,
        dt: float,
        robot_xy: np.ndarray,
        radius: float,
        gap_m: float = YIELD_GAP_M,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One step of vehicles that yield to a robot.

        Each vehicle drives on ``speed_mps * dt`` unless its box there, stretched ``gap_m``
        forward, would come within ``radius`` of the robot; then it holds. A vehicle that
        moves so never overlaps the robot's disc; one that holds may be run into.

        Args:
            s: (num_vehicles,) arc lengths now (:attr:`start` at ``t = 0``).
            boxes: (num_vehicles, 5) their boxes, ``boxes_of(s)``.
            dt: the step in seconds, >= 0.
            robot_xy: (2,) the robot's position at the end of the step.
            radius: the robot's footprint radius.
            gap_m: road kept clear ahead of a vehicle.

        Returns:
            (num_vehicles,) arc lengths and (num_vehicles, 5) boxes at the end of the step.
        """
        s = np.asarray(s, dtype=np.float64)
        if not self._routes:
            return s, boxes
        moved = s + self.speed_mps * dt
        centre, axis, heading = self._locate(moved)
        ahead = self._box(centre, axis)
        # the box swept gap_m further along the heading
        reach = np.concatenate([ahead[:, :2] + np.minimum(heading, 0) * gap_m, ahead[:, 2:4]], 1)
        reach[:, 2:4] += np.maximum(heading, 0) * gap_m
        discs = np.broadcast_to(np.asarray(robot_xy, dtype=np.float64), (len(self), 2))
        held = disc_overlaps(discs, radius, reach[:, None])  # (N,): one box per disc
        return np.where(held, s, moved), np.where(held[:, None], boxes, ahead)

    def _box(self, centre: np.ndarray, axis: np.ndarray) -> np.ndarray:
        """(..., 5) boxes of vehicles with centres (..., 2) and axes (...)."""
        length, width, height = self.size_m
        along_x = (axis == 0)[..., None]
        half = np.where(along_x, [length / 2, width / 2], [width / 2, length / 2])
        lo, hi = centre - half, centre + half
        return np.concatenate([lo, hi, np.full((*lo.shape[:-1], 1), height)], axis=-1)


def _near(box: np.ndarray, others: np.ndarray) -> bool:
    """Whether a box comes within the start gap of any of others (M, 5)."""
    g = _START_GAP_M
    return bool(
        (
            (others[:, 0] < box[2] + g)
            & (box[0] - g < others[:, 2])
            & (others[:, 1] < box[3] + g)
            & (box[1] - g < others[:, 3])
        ).any()
    )


def _near_disc(box: np.ndarray, disc: tuple[float, float, float] | None) -> bool:
    if disc is None:
        return False
    x, y, r = disc
    return bool(disc_overlaps(np.array([x, y]), r + _START_GAP_M, box[None]))
