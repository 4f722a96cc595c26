"""The laser pose of every ray of a scan: the one home of it (the node, the bag reader
and the in-process experiments all call these).

A scan's ray i was measured at ``stamp + i·time_increment``; the laser pose at that time
comes either from transforms (:func:`from_lookups`: tf looked up at the first, middle and
last ray, interpolated between) or from an odometry history of the robot's base plus the
laser's mounting (:func:`from_odometry`).  Both return (N, 3) poses, or (3,) for a scan
taken at one instant (time_increment 0).

**De-skewing with smoothed motion** (``deskew_window`` > 0; off in every preset):
the motion within a sweep (0.1 s) is what straightens the scan, and over so short a time
wheel odometry's own noise dominates it (at ``realistic``, 0.1° of heading in 0.1 s,
which bends the scan by as much; the robot's true motion is smooth, its acceleration
bounded).  The odometry is then sampled every :data:`SMOOTHING_STEP` over the sweep
± half the window, and the motion within the sweep is taken from a local linear fit of
x, y and heading around each of the three sample times (the pose at the first ray stays
the odometry's own).  On replayed demos 0.3 s took the keyframe edges' heading error
from 0.11° to 0.06° RMS, but not the maps' coverage (README, "The presets").  Samples the odometry does not cover yet (the end of a log) are left
out of the fit; with fewer than :data:`MIN_SMOOTHING_SAMPLES` the raw motion is used."""
from __future__ import annotations

import math
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from . import se2
from .errors import InputRejected
from .poses import PoseHistory, PoseOutOfRange
from .scan import ScanData, beam_times

# A transform: (x, y, yaw, tilt) of a frame in another at a time; tilt (rad) is how far
# the frame's z axis leans from the fixed frame's.
Transform = Tuple[float, float, float, float]
Lookup = Callable[[str, str, float], Transform]     # (fixed frame, frame, time s) -> Transform

SMOOTHING_STEP = 0.1         # s between odometry samples of the smoothing window (outside the sweep)
MIN_SMOOTHING_SAMPLES = 4


def ray_poses(scan: ScanData, history: PoseHistory, tolerance: float = 0.0) -> np.ndarray:
    """The pose at each beam's time, interpolated from ``history``: (N, 3), or (3,) when
    the whole scan was taken at one instant (time_increment 0)."""
    if scan.time_increment == 0.0:
        return history.interpolate([scan.stamp], tolerance)[0]
    return history.interpolate(beam_times(scan), tolerance)


def sample_times(scan: ScanData) -> List[float]:
    """The times a scan's laser pose is looked up at: the stamp, and for a sweep with a
    time increment also its middle and last ray (poses in between interpolated)."""
    if scan.time_increment == 0:
        return [scan.stamp]
    last = scan.stamp + scan.time_increment * (len(scan.ranges) - 1)
    return [scan.stamp, (scan.stamp + last) / 2, last]


def window_times(scan: ScanData, window: float) -> np.ndarray:
    """The odometry sample times of the smoothing ``window`` (s): the sweep ± window / 2
    every :data:`SMOOTHING_STEP`, the sweep's own :func:`sample_times` among them."""
    first, middle, last = sample_times(scan)
    steps = np.arange(1, int(np.floor(window / 2 / SMOOTHING_STEP + 1e-9)) + 1) * SMOOTHING_STEP
    inside = np.linspace(first, last, max(3, int(np.ceil((last - first) / SMOOTHING_STEP)) + 1))
    return np.unique(np.concatenate([first - steps, inside, [middle], last + steps]))


def smoothed_samples(scan: ScanData, times: np.ndarray, poses: np.ndarray, window: float) -> PoseHistory:
    """The sweep's first, middle and last poses (a :class:`PoseHistory`) from odometry
    ``poses`` (M, 3) at ``times`` (M,; the sweep's :func:`sample_times` among them): the
    pose at the first ray as measured, the change from it in the fixed frame that of
    local linear fits over ±window / 2 around each (module docstring)."""
    targets = sample_times(scan)
    times = np.asarray(times, dtype=float)
    poses = np.array(poses, dtype=float).reshape(-1, 3)
    poses[:, 2] = np.unwrap(poses[:, 2])
    raw = np.array([poses[int(np.argmin(np.abs(times - t)))] for t in targets])
    fitted = []
    for t in targets:
        near = np.abs(times - t) <= window / 2 + 1e-9
        if np.count_nonzero(near) < MIN_SMOOTHING_SAMPLES:
            fitted = None
            break
        design = np.column_stack([np.ones(np.count_nonzero(near)), times[near] - t])
        fitted.append(np.linalg.lstsq(design, poses[near], rcond=None)[0][0])
    # The fits' changes in the fixed frame, from the measured first pose (a constant
    # acceleration offsets every fit alike, and that offset cancels in the changes).
    out = raw if fitted is None else raw[0] + (np.array(fitted) - fitted[0])
    history = PoseHistory()
    for t, pose in zip(targets, out):
        history.append(t, tuple(pose))
    return history


def from_lookups(scan: ScanData, lookup: Lookup, fixed_frame: str, window: float = 0.0) -> Tuple[np.ndarray, float]:
    """(laser pose per ray, the largest tilt) from ``lookup`` of ``scan.frame_id`` in
    ``fixed_frame`` at :func:`sample_times`; with a smoothing ``window`` (s) at
    :func:`window_times`, the sweep's motion smoothed (module docstring).  Samples
    outside the sweep that the lookup cannot give are left out."""
    history = PoseHistory()
    tilt = 0.0
    if window > 0 and scan.time_increment != 0:
        first, _, last = sample_times(scan)
        times, poses = [], []
        for t in window_times(scan, window):
            try:
                x, y, yaw, lean = lookup(fixed_frame, scan.frame_id, float(t))
            except (LookupError, PoseOutOfRange, InputRejected):
                if first <= t <= last:
                    raise
                continue
            times.append(t)
            poses.append((x, y, yaw))
            if first <= t <= last:
                tilt = max(tilt, lean)
        return ray_poses(scan, smoothed_samples(scan, np.array(times), np.array(poses), window)), tilt
    for t in sample_times(scan):
        x, y, yaw, lean = lookup(fixed_frame, scan.frame_id, t)
        history.append(t, (x, y, yaw))
        tilt = max(tilt, lean)
    return ray_poses(scan, history), tilt


def mounted(poses, mounting: Sequence[float]) -> np.ndarray:
    """Pose(s) (…, 3) of the robot's base ⊕ the laser's ``mounting`` (x, y, yaw) in it."""
    poses = np.asarray(poses, dtype=float)
    if mounting[0] == 0.0 and mounting[1] == 0.0 and mounting[2] == 0.0:
        return poses
    return se2.compose(poses, np.asarray(mounting, dtype=float))


def from_odometry(scan: ScanData, history: PoseHistory, mounting: Sequence[float],
                  tolerance: float = 0.0, window: float = 0.0) -> np.ndarray:
    """The laser pose per ray from an odometry ``history`` of the robot's base and the
    laser's ``mounting`` in it; with a smoothing ``window`` (s), the sweep's motion
    smoothed (module docstring) from the history's samples around it."""
    if window > 0 and scan.time_increment != 0:
        times = window_times(scan, window)
        first, _, last = sample_times(scan)
        # The sweep itself must be covered (within ``tolerance``, else it raises); samples
        # around it only where the history has them (held constant beyond, they would
        # pull the fit).
        covered = (times >= first) & (times <= last)
        if len(history):
            covered |= (times >= history.times[0]) & (times <= history.times[-1])
        times = times[covered]
        poses = mounted(history.interpolate(times, tolerance), mounting)
        return ray_poses(scan, smoothed_samples(scan, times, poses, window))
    return mounted(ray_poses(scan, history, tolerance), mounting)


# ---------------------------------------------------------------------- pose sources
# Where a scan's laser poses come from.  Every reader hands the front end a scan with one
# of these; the front end asks it for the poses (per ray, or the latest odometry for the
# thesis's pose_source odom) and for the robot's motion during the sweep (gating).  All
# poses are the laser's, in one fixed frame (the odometry frame).

class PoseSource:
    """The interface (see the comment above); ``laser_poses`` raises PoseOutOfRange (or
    LookupError) when the poses are not known."""

    def laser_poses(self, scan: ScanData, latest: bool, window: float) -> Tuple[np.ndarray, float]:
        """(laser pose per ray (N, 3) or for the whole scan (3,), the largest tilt [rad]):
        per ray at each ray's time, or with ``latest`` the newest odometry at the last
        ray's time for the whole scan; ``window`` > 0: a sweep's motion smoothed (module
        docstring)."""
        raise NotImplementedError

    def motion(self, first: float, last: float) -> Tuple[float, float]:
        """(max |v| [m/s], max |ω| [rad/s]) over [first, last]; (inf, inf) if unknown."""
        return math.inf, math.inf


def last_ray_time(scan: ScanData) -> float:
    return scan.stamp + max(0.0, scan.time_increment) * (len(scan.ranges) - 1)


class HistorySource(PoseSource):
    """Poses from an odometry :class:`PoseHistory` of the robot's base (with its twists)
    and the laser's fixed ``mounting`` (x, y, yaw) on it: a bag's nav_msgs/Odometry, the
    simulator's odometry in the in-process runs.  ``tolerance`` (s): how far beyond the
    history a ray may lie (held constant)."""

    def __init__(self, history: PoseHistory, mounting: Sequence[float] = (0.0, 0.0, 0.0), tolerance: float = 0.0):
        self.history, self.mounting, self.tolerance = history, tuple(float(v) for v in mounting), tolerance

    def laser_poses(self, scan, latest, window):
        if latest:
            return mounted(self.history.at_or_before(last_ray_time(scan)), self.mounting), 0.0
        return from_odometry(scan, self.history, self.mounting, self.tolerance, window), 0.0

    def motion(self, first, last):
        return self.history.max_speeds(first, last)


class LookupSource(PoseSource):
    """Poses from transform lookups (tf in the node, a bag's /tf in build_map): the laser
    frame in ``fixed_frame`` per ray; for the latest odometry, the newest sample of
    ``odometry`` (a PoseHistory of the base frame, e.g. from /odom) ⊕ the laser's
    mounting in ``base_frame`` (looked up once; a failed lookup is retried after
    ``retry`` s of wall time, so that a missing frame does not cost every scan tf's
    wait).  Motion for gating from ``odometry``'s twists.

    Both read ``odometry`` only once it reaches the scan's last ray
    (``odometry.wait_until``: at once for a recording, a bounded wait for the node's live
    /odom, which may arrive after the scan): what a scan is judged by is then the same
    whether the messages come from a bag read offline or from ``rosbag play``."""

    def __init__(self, lookup: Lookup, fixed_frame: str, base_frame: str, odometry: Optional[PoseHistory] = None,
                 retry: float = 5.0, clock: Callable[[], float] = time.monotonic):
        self.lookup, self.fixed_frame, self.base_frame = lookup, fixed_frame, base_frame
        self.odometry = odometry
        self.retry, self.clock = retry, clock
        self._mountings: Dict[str, Tuple[float, float, float]] = {}
        self._failures: Dict[str, Tuple[float, str]] = {}

    def mounting(self, laser_frame: str) -> Tuple[float, float, float]:
        """The laser frame's fixed pose in the base frame (looked up at any time)."""
        if laser_frame in self._mountings:
            return self._mountings[laser_frame]
        failed = self._failures.get(laser_frame)
        if failed is not None and self.clock() - failed[0] < self.retry:
            raise PoseOutOfRange(failed[1])
        try:
            x, y, yaw, _ = self.lookup(self.base_frame, laser_frame, 0.0)
        except (LookupError, PoseOutOfRange, InputRejected) as error:
            message = "no transform from {} to the base frame {}: {}".format(laser_frame, self.base_frame, error)
            self._failures[laser_frame] = (self.clock(), message)
            raise PoseOutOfRange(message) from None
        self._mountings[laser_frame] = (x, y, yaw)
        self._failures.pop(laser_frame, None)
        return self._mountings[laser_frame]

    def mounting_problem(self, laser_frame: Optional[str]) -> Optional[str]:
        """Why the laser's mounting is unknown (None if it is known or never asked)."""
        if laser_frame is None or laser_frame in self._mountings:
            return None
        failed = self._failures.get(laser_frame)
        return failed[1] if failed else None

    def laser_poses(self, scan, latest, window):
        if latest:
            if self.odometry is not None:
                self.odometry.wait_until(last_ray_time(scan))
            if self.odometry is None or not len(self.odometry):
                raise PoseOutOfRange("no odometry received yet")
            base = self.odometry.at_or_before(last_ray_time(scan))
            return mounted(base, self.mounting(scan.frame_id)), 0.0
        return from_lookups(scan, self.lookup, self.fixed_frame, window)

    def motion(self, first, last):
        if self.odometry is None:
            return math.inf, math.inf
        self.odometry.wait_until(last)
        return self.odometry.max_speeds(first, last)


class FixedSource(PoseSource):
    """One known laser pose for a scan taken at one instant (a CARMEN FLASER's logged
    pose), with the robot's motion from ``history`` (a PoseHistory with the log's ODOM
    velocities up to this scan), for gating."""

    def __init__(self, pose, history: Optional[PoseHistory] = None):
        self.pose = np.asarray(pose, dtype=float)
        self.history = history

    def laser_poses(self, scan, latest, window):
        return self.pose, 0.0

    def motion(self, first, last):
        if self.history is None:
            return math.inf, math.inf
        return self.history.max_speeds(first, last)
