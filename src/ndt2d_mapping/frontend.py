"""The one front end every source goes through - the ``data_handle`` node, ``build_map``
(CARMEN logs and rosbags), the in-process experiments and the benchmark:

    validate the scan → its laser pose per ray from a pose source → the tilt gate →
    motion gating → the back end (known poses, SLAM or localization)

A reader hands each scan with its :class:`~ndt2d_mapping.laser_poses.PoseSource` (tf
lookups, an odometry history, a log's own pose) or None (no odometry: laser-only SLAM).
What is skipped is counted once, under a :class:`~ndt2d_mapping.reasons.Reason`, by the
component that skipped it.  No rospy.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from .errors import ConfigError, InputRejected
from .laser_poses import PoseSource, last_ray_time
from .poses import PoseOutOfRange
from .reasons import Reason, ScanCounters
from .scan import ScanData, ScanRejected, validate_scan
from .settings import check, knob
from .validation import poses_finite

POSE_SOURCES = ("tf", "odom")
GATINGS = ("none", "no_rotation", "stationary_only")


@dataclass(frozen=True)
class FrontEndConfig:
    """Which scans are used, and with what poses (preset section ``frontend``)."""

    pose_source: str = knob("tf", "where each ray's laser pose comes from: tf (the pose at the ray's own time, "
                            "stamp + i time_increment, interpolated) | odom (the thesis: the latest odometry for the "
                            "whole scan)", choices=POSE_SOURCES)
    deskew_window: float = knob(0.0, "de-skewing with smoothed motion: > 0 takes a sweep's motion from local linear "
                                "fits of the odometry over the sweep +- half this window (0: as measured; 0.2 to 2)",
                                "s", ge=0, le=2)
    gating: str = knob("none", "which scans are used, judged from the odometry over the sweep: all | not while "
                       "rotating faster than gating_angular_speed | only while standing still", choices=GATINGS)
    gating_linear_speed: float = knob(0.01, "slower than this counts as standing still", "m/s", gt=0)
    gating_angular_speed: float = knob(0.05, "slower than this counts as not rotating", "rad/s", gt=0)
    max_range: float = knob(math.inf, "ranges beyond this are not used (.inf: every valid range up to the "
                            "laser's range_max)", "m", gt=0, inf=True)
    max_tilt: float = knob(math.radians(5.0), "scans whose laser plane leans more than this from the map's plane "
                           "are skipped (a robot on a ramp or tipping)", "rad", gt=0, le=math.pi / 2)
    max_odom_jump: float = knob(0.5, "odometry messages further apart than this (m or rad) are reported as a jump",
                                gt=0)

    def check(self) -> None:
        if 0 < self.deskew_window < 0.2:
            raise ConfigError("parameter '@deskew_window' must be 0 (off) or 0.2 to 2 s (a fit needs the odometry "
                              "0.1 s either side of the sweep), got {!r}".format(self.deskew_window))

    def validate(self) -> "FrontEndConfig":
        return check(self, "frontend.")


@dataclass
class Outcome:
    """What became of one scan."""

    reason: Optional[str]                     # None: used; else why it was skipped (a Reason's value)
    pose: Optional[np.ndarray] = None         # the laser pose in the map frame at the scan's stamp
    odom_pose: Optional[np.ndarray] = None    # the laser pose in the odometry frame at the stamp
    keyframe: bool = False
    loops_closed: int = 0


class FrontEnd:
    """Scans in, each handed to ``backend`` with its laser poses, or counted as skipped.
    ``lock`` (optional): held while the back end works, not while the pose source waits
    (for tf, say), so that readers of the back end are never held up by a wait."""

    def __init__(self, config: FrontEndConfig, backend, max_extent: float = math.inf, lock=None):
        self.config = config.validate()
        self.backend = backend
        self.max_extent = max_extent
        self.counters = ScanCounters()
        self.lock = lock if lock is not None else contextlib.nullcontext()

    def gate(self, max_linear: float, max_angular: float) -> Optional[str]:
        """Why a scan taken while the robot moved at up to ``max_linear`` m/s and
        ``max_angular`` rad/s is skipped, or None."""
        cfg = self.config
        if cfg.gating == "none":
            return None
        if not (math.isfinite(max_linear) and math.isfinite(max_angular)):
            return Reason.NO_POSE.value
        if max_angular > cfg.gating_angular_speed:
            return Reason.ROTATING.value
        if cfg.gating == "stationary_only" and max_linear > cfg.gating_linear_speed:
            return Reason.MOVING.value
        return None

    def process(self, scan: ScanData, source: Optional[PoseSource]) -> Outcome:
        """One scan and where its poses come from (None: no odometry).  Never raises for
        bad input: a scan that cannot be used is counted and its reason returned."""
        cfg = self.config
        self.counters.received += 1
        try:
            valid = validate_scan(scan)
        except ScanRejected as rejected:
            return self.skip(rejected.reason)
        if cfg.max_range != math.inf:
            valid &= np.asarray(scan.ranges, dtype=float) <= cfg.max_range
            if not valid.any():     # every usable range is beyond max_range: nothing to map
                return self.skip(Reason.NO_VALID_RANGES)
        poses, tilt = None, 0.0
        if source is not None:
            try:
                poses, tilt = source.laser_poses(scan, cfg.pose_source == "odom", cfg.deskew_window)
            except InputRejected as rejected:       # e.g. a stamp no transform can ever come for
                return self.skip(rejected.reason)
            except (LookupError, PoseOutOfRange):
                return self.skip(Reason.NO_POSE)
            if not poses_finite(poses, self.max_extent):
                return self.skip(Reason.BAD_POSE)
        elif self.backend.needs_poses:
            return self.skip(Reason.NO_POSE)
        if tilt > cfg.max_tilt:
            return self.skip(Reason.TILTED)
        if cfg.gating != "none":
            motion = source.motion(scan.stamp, last_ray_time(scan)) if source is not None else (math.inf, math.inf)
            reason = self.gate(*motion)
            if reason is not None:
                return self.skip(reason)
        with self.lock:
            return self.backend.add(scan, poses, valid)

    def skip(self, reason) -> Outcome:
        return Outcome(self.counters.skip(reason))
