"""Localization in a saved map: scans matched against the map's keyframes, the map left
as it is (numpy only, no ROS).

The target is the NDT of the keyframe points within ``window_radius`` of the robot
(rebuilt when the robot has moved ``window_radius`` / 4 from the window's centre), so
memory stays bounded whatever the map's size.  Each scan is predicted from the odometry
and matched with that prior.

When the robot is lost: after ``lost_after`` failed matches in a row the pose is
*lost*: the pose keeps following the odometry from the last good correction (map →
odom unchanged), its uncertainty grows with the distance driven and with every failed
match (``lost_growth_xy`` and ``lost_growth_yaw`` of σ each), and every
``recovery_interval`` scans a correlative search over ±3σ of it (at most
``max_recovery_radius`` m, headings ± 180° once σ_yaw is large) against the map looks
for the place; an unambiguous match with ``recovery_min_overlap`` of the scan within
3σ of the map's cells ends it.  :meth:`Localizer.set_pose` (RViz's "2D Pose Estimate",
``~initialpose``) resets the pose at once.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .. import se2
from ..settings import check, knob
from .loop_closure import LoopConfig, find_place
from .matcher import LocalMap, MatcherConfig, MatchResult, Prior, match, voxel_filter
from .motion import MotionConfig, odometry_growth

TRACKING = "tracking"
LOST = "lost"


@dataclass(frozen=True)
class LocalizerConfig:
    """Localization in a saved map (preset section ``localization``)."""

    window_radius: float = knob(30.0, "map around the robot that scans are matched to", "m", gt=0)
    lost_after: int = knob(10, "failed matches in a row before the pose counts as lost", ge=1)
    recovery_interval: int = knob(10, "scans between two recovery searches while lost", ge=1)
    max_recovery_radius: float = knob(10.0, "the largest recovery search window", "m", gt=0)
    recovery_min_overlap: float = knob(0.6, "share of the scan within 3 sigma of the map to recover", ge=0, le=1)
    recovery_max_ambiguity: float = knob(0.85, "the best other place must score below this times the best",
                                         ge=0, le=1)
    lost_growth_xy: float = knob(0.05, "sigma added per failed match in a row (linear growth)", "m", ge=0)
    lost_growth_yaw: float = knob(math.radians(1.5), "... and to the heading", "rad", ge=0)
    initial_stddev_xy: float = knob(0.5, "the uncertainty of a pose set by hand (/initialpose without one)", "m",
                                    gt=0)
    initial_stddev_yaw: float = knob(math.radians(15.0), "... of its heading", "rad", gt=0)

    def validate(self) -> "LocalizerConfig":
        return check(self, "localization.")


@dataclass
class LocalizationEstimate:
    pose: np.ndarray
    status: str                          # TRACKING or LOST
    match: Optional[MatchResult] = None
    recovered: bool = False


class Localizer:
    """Tracks the laser pose in a fixed map of keyframe points (see the module docstring)."""

    def __init__(self, points: np.ndarray, matcher: MatcherConfig, config: LocalizerConfig = LocalizerConfig(),
                 motion: MotionConfig = MotionConfig()):
        self.points = np.asarray(points, dtype=float).reshape(-1, 2)
        self.matcher = matcher
        self.config = config
        self.motion = motion
        self.window: Optional[LocalMap] = None
        self._window_centre: Optional[np.ndarray] = None
        self.pose: Optional[np.ndarray] = None
        self.covariance = np.diag([config.initial_stddev_xy ** 2] * 2 + [config.initial_stddev_yaw ** 2])
        self._odom: Optional[np.ndarray] = None
        self.status = LOST
        self.failures = 0
        self.since_recovery = 0
        self.recoveries = 0
        self.matched = 0
        self.failed = 0

    # ------------------------------------------------------------------ the pose
    def set_pose(self, pose, covariance: Optional[np.ndarray] = None) -> None:
        """Start (or restart) from ``pose`` (map frame) with ``covariance`` (default: the
        configured initial uncertainty); the next scan is matched with a search around it."""
        cfg = self.config
        self.pose = np.asarray(pose, dtype=float).copy()
        self.covariance = np.asarray(covariance, dtype=float) if covariance is not None else \
            np.diag([cfg.initial_stddev_xy ** 2] * 2 + [cfg.initial_stddev_yaw ** 2])
        self._odom = None
        self.status = TRACKING
        self.failures = 0
        self._update_window(self.pose, force=True)

    @property
    def map_to_odom(self) -> Optional[np.ndarray]:
        if self.pose is None or self._odom is None:
            return None
        return se2.compose(self.pose, se2.inverse(self._odom))

    def _update_window(self, pose: np.ndarray, force: bool = False) -> None:
        radius = self.config.window_radius
        if not force and self._window_centre is not None and \
                math.hypot(*(pose[:2] - self._window_centre)) < radius / 4:
            return
        near = np.hypot(*(self.points - pose[:2]).T) <= radius
        self.window = LocalMap(self.points[near], self.matcher)
        self._window_centre = pose[:2].copy()

    # ------------------------------------------------------------------ scans
    def process(self, points: np.ndarray, odom_pose) -> LocalizationEstimate:
        """One scan: ``points`` (N, 2) in the laser frame, ``odom_pose`` its odometry pose."""
        if self.pose is None:
            raise RuntimeError("the localizer has no pose yet: call set_pose first")
        cfg = self.config
        odom = np.asarray(odom_pose, dtype=float)
        if self._odom is not None:
            delta = se2.between(self._odom, odom)
            prediction = se2.compose(self.pose, delta)
            grow_xy, grow_yaw = odometry_growth(self.motion, delta)
            covariance = self.covariance + np.diag([grow_xy ** 2, grow_xy ** 2, grow_yaw ** 2])
        else:
            prediction, covariance = self.pose.copy(), self.covariance.copy()
        self._odom = odom
        query = voxel_filter(points, self.matcher.query_resolution, self.matcher.query_max_points)
        self._update_window(prediction)
        result, recovered = None, False
        if self.failures == 0:
            # Tracking: the prediction and its uncertainty as the prior.
            floor = np.diag([self.motion.stddev_xy ** 2] * 2 + [self.motion.stddev_yaw ** 2])
            prior = Prior(prediction, covariance + floor)
            syaw = math.sqrt(prior.covariance[2, 2])
            result = match(self.window, query, prediction, prior, self.matcher,
                           search_yaw=3 * syaw if 3 * syaw > math.radians(5) else 0.0)
        else:
            # After a failure a plain match is not trusted (it may converge to a look-alike
            # nearby); only the recovery search, with its overlap and ambiguity tests, every
            # recovery_interval scans (at once after the first failure).
            self.since_recovery += 1
            if self.failures == 1 or self.since_recovery >= cfg.recovery_interval:
                self.since_recovery = 0
                result = self._recover(query, prediction, covariance)
                recovered = result is not None
                if recovered:
                    self.recoveries += 1
        if result is not None and result.success:
            self.pose = result.pose
            self.covariance = result.covariance
            self.failures = 0
            self.status = TRACKING
            self.matched += 1
        else:
            self.pose = prediction
            # Every failed match widens the uncertainty (the longer lost, the wider the
            # recovery search), beyond what the odometry alone would say.
            grow = np.diag([cfg.lost_growth_xy ** 2] * 2 + [cfg.lost_growth_yaw ** 2])
            self.covariance = covariance + grow * (2 * self.failures + 1)
            self.failures += 1
            self.failed += 1
            if self.failures >= cfg.lost_after:
                self.status = LOST
        return LocalizationEstimate(self.pose.copy(), self.status, result, recovered)

    def _recover(self, query: np.ndarray, prediction: np.ndarray, covariance: np.ndarray) -> Optional[MatchResult]:
        """The place of ``query`` within ±3σ of ``covariance`` around ``prediction``: a
        correlative search, NDT, the overlap and ambiguity tests of loop closure."""
        cfg = self.config
        radius = min(cfg.max_recovery_radius, 3 * math.sqrt(max(covariance[0, 0], covariance[1, 1])) + 0.5)
        yaw_window = min(math.pi, 3 * math.sqrt(covariance[2, 2]) + math.radians(5))
        near = np.hypot(*(self.points - prediction[:2]).T) <= radius + cfg.window_radius
        local = LocalMap(self.points[near], self.matcher)
        if len(local) < 50:
            return None
        loop = LoopConfig(min_overlap=cfg.recovery_min_overlap, max_ambiguity=cfg.recovery_max_ambiguity,
                          yaw_step=math.radians(3.0))
        found = find_place(local, query, prediction, radius, yaw_window, self.matcher, loop)
        return found[0] if found is not None else None
