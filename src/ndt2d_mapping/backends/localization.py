"""Localization in a saved map: every scan matched against the map's keyframes
(:class:`~ndt2d_mapping.slam.localizer.Localizer`); the map itself is left as it is."""
from __future__ import annotations

import math
import time
from typing import Optional, Tuple

import numpy as np

from .. import se2
from ..errors import MapFileError
from ..frontend import Outcome
from ..reasons import Reason
from ..scan import deskewed_points
from ..slam.localizer import TRACKING, Localizer
from ..validation import poses_finite, user_pose_covariance
from .base import Backend


class LocalizationBackend(Backend):
    """Scans with odometry in, the robot's pose in the saved map out (the map unchanged)."""

    adds_to_map = False

    def __init__(self, settings, loaded):
        super().__init__(settings)
        if loaded.slam_state is None:
            raise MapFileError("{}: localization needs a map with keyframes (built with SLAM, the default preset); "
                               "this one has none".format(loaded.source or "the map"))
        self.grid = loaded.grid
        self.localizer = Localizer(loaded.keyframe_points(), settings.matcher, settings.localization, settings.motion)
        self._correction = np.asarray(loaded.slam_state["map_to_odom"], dtype=float)
        self._stamps = []
        self._poses = []

    def add(self, scan, poses, valid):
        started = time.perf_counter()
        self.counters.received += 1
        poses = np.asarray(poses, dtype=float)
        odom = poses if poses.ndim == 1 else poses[0]
        localizer = self.localizer
        if localizer.pose is None:
            # Start from the saved map → odom correction (the odometry frame went on).
            localizer.set_pose(se2.compose(self._correction, odom))
        estimate = localizer.process(deskewed_points(scan, poses, valid), odom)
        correction = localizer.map_to_odom
        if correction is not None:
            self._correction = np.asarray(correction, dtype=float)
        self._stamps.append(float(scan.stamp))
        self._poses.append(estimate.pose.copy())
        if estimate.status != TRACKING:
            return Outcome(self.counters.skip(Reason.NOT_LOCALIZED), estimate.pose.copy(), odom.copy())
        self.counters.use(len(valid), time.perf_counter() - started)
        return Outcome(None, estimate.pose.copy(), odom.copy())

    def trajectory(self) -> Tuple[np.ndarray, np.ndarray]:
        return np.array(self._stamps), np.array(self._poses).reshape(-1, 3)

    @property
    def map_to_odom(self) -> np.ndarray:
        return self._correction.copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.localizer.covariance

    def set_pose(self, laser_pose, covariance) -> Optional[str]:
        laser_pose = np.asarray(laser_pose, dtype=float).reshape(3)
        extent = self.settings.cells.max_extent
        if not poses_finite(laser_pose, extent):
            return "the pose ({:.4g}, {:.4g}, {:.4g}) is not finite or lies beyond max_extent ({:.0f} m)".format(
                *laser_pose, extent)
        # Floored at the matcher's own uncertainty, at most the map's extent (validation).
        floor_xy, floor_yaw = self.settings.matcher.covariance_floor
        covariance = user_pose_covariance(covariance, extent, max(0.01, floor_xy), max(math.radians(0.5), floor_yaw))
        self.localizer.set_pose(laser_pose, covariance)
        return None

    def statistics(self):
        loc = self.localizer
        return {"localization": {"status": loc.status, "matched": loc.matched, "failed": loc.failed,
                                 "recoveries": loc.recoveries}}
