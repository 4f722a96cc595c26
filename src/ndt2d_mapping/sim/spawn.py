"""The spawn pose checked against the world before the robot is put there (no rospy).

Gazebo puts a model wherever it is asked to, and a robot started inside a wall is shot
out of it by the contact solver, or stays stuck, with nothing said.  Here a spawn pose
whose robot body would start inside or overlapping static geometry is refused (a
:class:`ConfigError` naming the shape and the nearest free spot, so the fix is one
copy); a spawn so far outside the world that the laser sees none of it is allowed, as in
Gazebo, with a warning.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..errors import ConfigError
from .world import MAX_COORDINATE, PLANE, Primitive, World, half_extents, slice_primitives

CLEARANCE = 0.02          # m of free space wanted around the robot's body at a suggested spot
SEARCH_RADIUS = 5.0       # m searched around a refused spawn for a free spot
SEARCH_STEP = 0.1         # m between the rings (and the points on a ring) searched
# Points times shapes tested before the search gives up (~1 s; a spawn inside a large
# one-pixel checkerboard would take minutes to search to the end).
MAX_SEARCH_WORK = 2_000_000


@dataclass(frozen=True)
class RobotExtent:
    """The robot's body seen from above: within ``radius`` m of base_footprint, from
    ``bottom`` to ``top`` m above the floor (the casters and wheels touch the floor, so
    ``bottom`` is a little above it)."""

    radius: float
    bottom: float
    top: float

    def heights(self) -> np.ndarray:
        """Heights (m) at which the body is checked against the world."""
        return np.linspace(self.bottom, max(self.bottom, self.top), 4)


def _g(value: float) -> str:
    return "{:.3g}".format(value)


class _Solids:
    """The static non-plane primitives of a world with their bounding boxes, computed once."""

    def __init__(self, world: World):
        self.primitives = [p for p in world.primitives if p.static and p.kind != PLANE]
        self.centres, self.half = half_extents(self.primitives)

    def near(self, point: Tuple[float, float], reach: float, inner: float = -1.0) -> List[Primitive]:
        """Those whose bounding box comes within ``reach`` m of ``point`` and reaches
        beyond ``inner`` m from it (an annulus; the default: a disc)."""
        if not self.primitives:
            return []
        offset = np.abs(self.centres[:, :2] - np.asarray(point))
        gap = np.maximum(offset - self.half[:, :2], 0.0)
        far = offset + self.half[:, :2]
        chosen = (np.hypot(gap[:, 0], gap[:, 1]) <= reach) & (np.hypot(far[:, 0], far[:, 1]) >= inner)
        return [self.primitives[i] for i in np.flatnonzero(chosen)]


def _blocked(primitives: Sequence[Primitive], points: np.ndarray, robot: RobotExtent,
             margin: float = 0.0) -> np.ndarray:
    """(N,) True where the robot's body at (N, 2) ``points`` would be inside or within
    ``margin`` m of ``primitives``, at any of its heights."""
    blocked = np.zeros(len(points), dtype=bool)
    for height in robot.heights():
        footprint = slice_primitives(primitives, float(height))
        blocked |= footprint.inside(points) | (footprint.distance(points) < robot.radius + margin)
    return blocked


def nearest_free_spot(world: World, point: Tuple[float, float], robot: RobotExtent,
                      search_radius: float = SEARCH_RADIUS, step: float = SEARCH_STEP,
                      solids: Optional[_Solids] = None) -> Tuple[Optional[Tuple[float, float]], float]:
    """The nearest point (x, y) to ``point`` found on rings ``step`` m apart where the
    robot stands clear of static geometry (by CLEARANCE m), or None; and the radius (m)
    searched (``search_radius``, less when MAX_SEARCH_WORK ran out first)."""
    solids = solids or _Solids(world)
    reach = robot.radius + CLEARANCE
    work, searched = 0, 0.0
    for ring in np.arange(step, search_radius + 1e-9, step):
        count = max(8, int(math.ceil(2 * math.pi * ring / step)))
        angles = np.arange(count) * (2 * math.pi / count)
        points = np.column_stack([point[0] + ring * np.cos(angles), point[1] + ring * np.sin(angles)])
        nearby = solids.near(point, ring + reach, ring - reach)
        work += count * len(nearby) * len(robot.heights())
        if work > MAX_SEARCH_WORK:
            return None, searched      # a plan dense all round (a checkerboard): not worth the wait
        free = ~_blocked(nearby, points, robot, CLEARANCE) if nearby else np.ones(count, dtype=bool)
        if free.any():
            x, y = points[np.flatnonzero(free)[0]]
            return (float(x), float(y)), float(ring)
        searched = float(ring)
    return None, searched


def check_spawn(world: World, spawn: Sequence[float], robot: RobotExtent, sight: float) -> List[str]:
    """Refuse a spawn pose (x, y, yaw; m, rad) that is not finite, lies beyond
    MAX_COORDINATE, or puts the robot's body inside or overlapping static geometry
    (ConfigError); return warnings: a spawn farther than ``sight`` m (the laser's
    range_max) from the world's geometry."""
    if len(spawn) != 3 or not all(math.isfinite(float(v)) for v in spawn):
        raise ConfigError("the spawn pose must be 3 finite numbers (x, y, yaw), got {}".format(
            ", ".join(_g(float(v)) for v in spawn)))
    x, y, _ = (float(v) for v in spawn)
    where = "{} ({})".format(world.name, world.source) if world.source else world.name
    if max(abs(x), abs(y)) > MAX_COORDINATE:
        raise ConfigError("spawn ({}, {}) lies beyond {} m from the origin of world {}: give spawn_x / spawn_y "
                          "within the world".format(_g(x), _g(y), _g(MAX_COORDINATE), where))
    solids = _Solids(world)
    nearby = solids.near((x, y), robot.radius)
    here = np.array([[x, y]])
    for prim in nearby:
        for height in robot.heights():
            footprint = slice_primitives([prim], float(height))
            inside = bool(footprint.inside(here)[0])
            gap = float(footprint.distance(here)[0])
            if inside or gap < robot.radius:
                what = ("the robot's centre inside the static shape {!r}".format(prim.name) if inside else
                        "the robot's body (radius {} m) into the static shape {!r} (its centre {} m from "
                        "it)".format(_g(robot.radius), prim.name, _g(gap)))
                free, searched = nearest_free_spot(world, (x, y), robot, solids=solids)
                hint = ("the nearest free spot is ({:.2f}, {:.2f})".format(*free) if free is not None else
                        "none found within {} m".format(_g(searched)))
                raise ConfigError("spawn ({}, {}) in world {} puts {}: the robot would start inside a wall.  Give "
                                  "spawn_x / spawn_y of a free spot: {}".format(_g(x), _g(y), where, what, hint))
    warnings = []
    if solids.primitives:
        xmin, ymin = (solids.centres - solids.half)[:, :2].min(axis=0)
        xmax, ymax = (solids.centres + solids.half)[:, :2].max(axis=0)
        outside = math.hypot(max(xmin - x, 0.0, x - xmax), max(ymin - y, 0.0, y - ymax))
        if outside > sight:
            warnings.append("spawn ({}, {}) lies {} m outside world {} (x {}..{}, y {}..{} m), beyond the laser's "
                            "range_max of {} m: the robot sees nothing there.  Is spawn_x / spawn_y (or the map's "
                            "origin) right?".format(_g(x), _g(y), _g(outside), where, _g(xmin), _g(xmax), _g(ymin),
                                                   _g(ymax), _g(sight)))
    return warnings
