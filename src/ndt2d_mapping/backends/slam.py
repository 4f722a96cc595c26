"""SLAM: the poses given are odometry (or none), corrected by the
:class:`~ndt2d_mapping.slam.estimator.SlamEstimator`; the map is every keyframe's points
at its optimised pose.

:meth:`SlamBackend.update_map` brings the grid up to the keyframe poses: a new keyframe
only adds its points; an optimisation that moved any keyframe by more than
``rebuild_tolerance`` rebuilds it all (every marker is re-sent).  Reading :attr:`grid`
never rebuilds: callers refresh at their own rate (the node at its marker rate, the
offline tools once at the end).
"""
from __future__ import annotations

import math
import time
from typing import Optional, Tuple

import numpy as np

from .. import se2
from ..errors import MapFileError
from ..frontend import Outcome
from ..ndt import NDTGrid
from ..reasons import Reason
from ..scan import deskewed_points
from ..slam.estimator import MATCHED, SlamEstimator
from ..slam.pose_graph import GraphError
from ..validation import MAX_CELLS, MAX_KEYFRAME_BYTES, MAX_KEYFRAMES
from .base import Backend


class SlamBackend(Backend):
    """Scans with odometry poses in, a corrected map and trajectory out."""

    needs_poses = False
    rebuild_tolerance = (0.005, math.radians(0.1))   # m, rad: keyframe moves that rebuild the grid
    # Beyond these (what a map file holds: validation.py), scans are skipped as map_full, so
    # memory stays bounded and the map can always be saved.
    max_keyframes = MAX_KEYFRAMES
    max_keyframe_bytes = MAX_KEYFRAME_BYTES
    max_cells = MAX_CELLS

    def __init__(self, settings, loaded=None):
        super().__init__(settings)
        if loaded is not None:
            if loaded.slam_state is None:
                raise MapFileError("{}: the map has no keyframes (built by a preset that trusts its poses, or by an "
                                   "older version): SLAM cannot continue it; continue it with preset known_poses, or "
                                   "start a new map".format(loaded.source or "the map"))
            try:
                self.estimator = SlamEstimator.from_state(settings, loaded.slam_state)
            except GraphError as error:
                raise MapFileError("{}: its pose graph cannot be optimised ({}): the keyframes or edges hold "
                                   "values no map this program writes has".format(loaded.source or "the map",
                                                                                  error)) from None
        else:
            self.estimator = SlamEstimator(settings)
        self.grid = NDTGrid(settings.cells)
        self.last_estimate = None
        self.rebuilds = 0
        self._grid_poses = np.zeros((0, 3))        # keyframe poses the grid was built at
        self._grid_version = -1
        self.update_map()

    @property
    def full(self) -> bool:
        keyframes = self.estimator.keyframes
        return len(keyframes) >= self.max_keyframes or keyframes.nbytes >= self.max_keyframe_bytes or \
            len(self.grid) >= self.max_cells

    def add(self, scan, poses, valid):
        started = time.perf_counter()
        self.counters.received += 1
        if self.full:
            return Outcome(self.counters.skip(Reason.MAP_FULL))
        odom = None
        if poses is not None:
            poses = np.asarray(poses, dtype=float)
            odom = poses if poses.ndim == 1 else poses[0]
            points = deskewed_points(scan, poses, valid)
        else:
            points = deskewed_points(scan, np.zeros(3), valid)
        times = None
        if scan.time_increment > 0 and len(points) > 1:    # a sweep: each point's ray time after the stamp
            times = scan.time_increment * (np.arange(len(valid)) if valid.all() else np.flatnonzero(valid))
        estimate = self.estimator.process(scan.stamp, points, odom, times)
        self.last_estimate = estimate
        self.counters.use(len(points), time.perf_counter() - started)
        return Outcome(None, estimate.pose.copy(), None if odom is None else odom.copy(), estimate.keyframe,
                       estimate.loops_closed)

    # ------------------------------------------------------------------ the map
    def update_map(self) -> None:
        estimator = self.estimator
        if estimator.version != self._grid_version:
            poses = estimator.keyframe_poses
            built = len(self._grid_poses)
            moved = False
            if built:
                old, new = self._grid_poses, poses[:built]
                moved = bool((se2.distance(old, new) > self.rebuild_tolerance[0]).any() or
                             (se2.angle_difference(old, new) > self.rebuild_tolerance[1]).any())
            if moved or built > len(poses):
                self.grid = NDTGrid(self.settings.cells)
                built = 0
                self.rebuilds += 1
                self._reset_pending = True
            if len(poses) > built:
                self.grid.add_points(estimator.keyframes.points_in_map(poses, range(built, len(poses))))
            self._grid_poses = poses.copy() if built == 0 else np.vstack([self._grid_poses, poses[built:]])
            self._grid_version = estimator.version
        self._collect()

    # ------------------------------------------------------------------ estimates
    def trajectory(self) -> Tuple[np.ndarray, np.ndarray]:
        return self.estimator.trajectory()

    @property
    def map_to_odom(self) -> np.ndarray:
        estimator = self.estimator
        if estimator.pose is None and estimator._saved_map_to_odom is not None:
            return estimator._saved_map_to_odom.copy()      # a loaded map, no scan yet
        return estimator.map_to_odom

    @property
    def covariance(self) -> np.ndarray:
        estimate = self.last_estimate
        if estimate is not None and estimate.status == MATCHED and estimate.match is not None:
            return estimate.match.covariance
        return super().covariance

    def set_pose(self, laser_pose, covariance) -> Optional[str]:
        valid = covariance is not None and covariance[0, 0] > 0 and covariance[2, 2] > 0
        xy = math.sqrt(max(covariance[0, 0], covariance[1, 1])) if valid else 0.5
        yaw = math.sqrt(covariance[2, 2]) if valid else math.radians(15.0)
        self.estimator.relocalize(laser_pose, xy, yaw)
        return None

    def pose_graph(self):
        graph = self.estimator.graph
        poses = graph.poses.copy()
        count = len(poses)
        return poses, [(e.i, e.j, e.kind) for e in list(graph.edges) if e.active and e.i < count and e.j < count]

    def state(self):
        return self.estimator.state()

    @property
    def revision(self) -> int:
        return self.estimator.version

    def statistics(self):
        out = self.estimator.stats.as_dict()
        out["keyframe_bytes"] = self.estimator.keyframes.nbytes
        out["map_rebuilds"] = self.rebuilds
        return {"slam": out}
