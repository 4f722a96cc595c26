"""The mapper with SLAM: the interface of :class:`~ndt2d_mapping.mapping.Mapper`
(``integrate``, ``skip``, ``grid``, ``stats``, ``last_pose``, ``trajectory``), but the
poses it is given are odometry, which the :class:`~.estimator.SlamEstimator` corrects,
and the map is every keyframe's points at its optimised pose.

The NDT grid is rebuilt from the keyframes when it is read and the keyframe poses have
changed since (a new keyframe only adds its points; an optimisation that moved any
keyframe by more than ``rebuild_tolerance`` rebuilds it all), so the map follows every
loop closure, and reading it is cheap otherwise.
"""
from __future__ import annotations

import math
import time
from typing import Optional, Tuple

import numpy as np

from .. import se2
from ..mapping import MapperBase, MappingConfig
from ..ndt import NDTGrid
from ..scan import ScanData, deskewed_points
from ..validation import MAX_CELLS, MAX_KEYFRAME_BYTES, MAX_KEYFRAMES
from .estimator import FAILED, SlamEstimator


class SlamMapper(MapperBase):
    """Scans with odometry poses in, a corrected map and trajectory out."""

    rebuild_tolerance = (0.005, math.radians(0.1))   # m, rad: keyframe moves that rebuild the grid
    # Beyond these (what a map file holds: validation.py), scans are skipped as map_full, so
    # memory stays bounded and the map can always be saved: 12,000 keyframes (6 km of path
    # at 0.5 m), 46 MiB of keyframe points, 150,000 cells.
    max_keyframes = MAX_KEYFRAMES
    max_keyframe_bytes = MAX_KEYFRAME_BYTES
    max_cells = MAX_CELLS

    def __init__(self, config: MappingConfig, estimator: Optional[SlamEstimator] = None):
        super().__init__(config)
        self.estimator = estimator if estimator is not None else SlamEstimator(config.slam)
        self.last_estimate = None
        self._grid = NDTGrid(config.ndt)
        self._grid_poses = np.zeros((0, 3))        # keyframe poses the grid was built at
        self._grid_version = -1
        self.rebuilds = 0

    # ------------------------------------------------------------------ the Mapper interface
    def integrate(self, scan: ScanData, poses, motion=None) -> Optional[str]:
        """Add one scan.  ``poses``: the odometry's laser pose (3,) or one per ray (N, 3),
        or None without odometry (constant velocity).  Returns None when used, else the
        reason it was skipped."""
        started = time.perf_counter()
        keyframes = self.estimator.keyframes
        full = len(keyframes) >= self.max_keyframes or keyframes.nbytes >= self.max_keyframe_bytes or \
            len(self._grid) >= self.max_cells        # the grid as last built (reading it here would rebuild it)
        valid = self._intake(scan, poses, full)
        if isinstance(valid, str):
            return valid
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
        self.last_pose = estimate.pose.copy()
        self._used(started, len(points))
        return None

    def trajectory(self) -> Tuple[np.ndarray, np.ndarray]:
        """(stamps (S,), laser poses (S, 3) in the map frame) of every scan used, at the
        current (optimised) keyframe poses."""
        return self.estimator.trajectory()

    @property
    def map_to_odom(self) -> np.ndarray:
        return self.estimator.map_to_odom

    # ------------------------------------------------------------------ the map
    @property
    def grid(self) -> NDTGrid:
        """The NDT grid of every keyframe's points at its current pose."""
        estimator = self.estimator
        if estimator.version == self._grid_version:
            return self._grid
        poses = estimator.keyframe_poses
        built = len(self._grid_poses)
        moved = False
        if built:
            old, new = self._grid_poses, poses[:built]
            moved = bool((se2.distance(old, new) > self.rebuild_tolerance[0]).any() or
                         (se2.angle_difference(old, new) > self.rebuild_tolerance[1]).any())
        if moved or built > len(poses):
            self._grid = NDTGrid(self.config.ndt)
            built = 0
            self.rebuilds += 1
        if len(poses) > built:
            self._grid.add_points(estimator.keyframes.points_in_map(poses, range(built, len(poses))))
        self._grid_poses = poses.copy() if built == 0 else np.vstack([self._grid_poses, poses[built:]])
        self._grid_version = estimator.version
        return self._grid

    @property
    def failed_matches(self) -> int:
        return sum(self.estimator.stats.failed.values())

    def slam_statistics(self) -> dict:
        out = self.estimator.stats.as_dict()
        out["keyframe_bytes"] = self.estimator.keyframes.nbytes
        out["map_rebuilds"] = self.rebuilds
        return out


def make_mapper(config: MappingConfig, grid: Optional[NDTGrid] = None):
    """The mapper a configuration asks for: :class:`SlamMapper` with scan matching, else
    the plain :class:`~ndt2d_mapping.mapping.Mapper` (the poses are trusted)."""
    from ..mapping import Mapper

    if config.slam.scan_matching:
        return SlamMapper(config)
    return Mapper(config, grid)


__all__ = ["SlamMapper", "make_mapper", "FAILED"]
