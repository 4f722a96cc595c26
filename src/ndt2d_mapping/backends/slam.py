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
from ..slam.matcher import MAX_REFINEMENT
from ..slam.pose_graph import GraphError
from ..validation import MAX_CELLS, MAX_KEYFRAME_BYTES, MAX_KEYFRAMES, poses_finite, user_pose_covariance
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

    @property
    def pose_limit(self) -> float:
        """|x|, |y| (m) a scan's predicted pose may have: max_extent less the farthest a
        match moves a pose from its prediction (the search window, then the refinement),
        so that no keyframe lies beyond max_extent (a map file could not hold it)."""
        window = self.settings.matcher.search_window_xy[1]
        return self.settings.cells.max_extent - window - MAX_REFINEMENT[0]

    def _prediction(self, odom: Optional[np.ndarray]) -> np.ndarray:
        """Where the estimator will start from for the next scan (map frame)."""
        estimator = self.estimator
        if not len(estimator.keyframes):
            return odom if odom is not None else np.zeros(3)
        if estimator._relocalize_at is not None:
            return estimator._relocalize_at
        if estimator.pose is None:          # a loaded map: the saved correction (or its last keyframe)
            if odom is None:
                return estimator.keyframe_poses[-1]
            correction = estimator._saved_map_to_odom if estimator._saved_map_to_odom is not None else np.zeros(3)
            return se2.compose(correction, odom)
        if odom is not None and estimator._last_odom is not None:
            return se2.compose(estimator.map_to_odom, odom)
        return estimator.pose

    def add(self, scan, poses, valid):
        started = time.perf_counter()
        self.counters.received += 1
        if self.full:
            return Outcome(self.counters.skip(Reason.MAP_FULL))
        odom = None
        if poses is not None:
            poses = np.asarray(poses, dtype=float)
            odom = poses if poses.ndim == 1 else poses[0]
        if not poses_finite(self._prediction(odom), self.pose_limit):
            # A pose given far away (/initialpose, a map's map_to_odom): not a keyframe.
            return Outcome(self.counters.skip(Reason.BAD_POSE))
        if poses is not None:
            points = deskewed_points(scan, poses, valid)
        else:
            points = deskewed_points(scan, np.zeros(3), valid)
        times = None
        if scan.time_increment > 0 and len(points) > 1:    # a sweep: each point's ray time after the stamp
            times = scan.time_increment * (np.arange(len(valid)) if valid.all() else np.flatnonzero(valid))
        # A keyframe keeps its points in its own frame, and a map file holds them within
        # max_extent: a return farther away (a 3 km reading) made every save fail its check.
        near = (np.abs(points) <= self.settings.cells.max_extent).all(axis=1)
        if not near.all():
            self.counters.points_refused += int((~near).sum())
            points = points[near]
            times = None if times is None else times[near]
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
        laser_pose = np.asarray(laser_pose, dtype=float).reshape(3)
        if not poses_finite(laser_pose, self.pose_limit):
            return "the pose ({:.4g}, {:.4g}, {:.4g}) is not finite or lies beyond {:g} m (max_extent less the " \
                   "match's reach)".format(*laser_pose, self.pose_limit)
        # The user's uncertainty floored at the matcher's own and at most the map's extent:
        # a covariance of 1e-300 made every later match singular.
        floor_xy, floor_yaw = self.settings.matcher.covariance_floor
        covariance = user_pose_covariance(covariance, self.settings.cells.max_extent, max(0.01, floor_xy),
                                          max(math.radians(0.5), floor_yaw))
        xy = math.sqrt(max(covariance[0, 0], covariance[1, 1])) if covariance is not None else 0.5
        yaw = math.sqrt(covariance[2, 2]) if covariance is not None else math.radians(15.0)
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
