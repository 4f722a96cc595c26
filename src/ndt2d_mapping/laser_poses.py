"""The laser pose of every ray of a scan: the one home of it (the node, the bag reader
and the in-process experiments all call these).

A scan's ray i was measured at ``stamp + i·time_increment``; the laser pose at that time
comes either from transforms (:func:`from_lookups`: tf looked up at the first, middle and
last ray, interpolated between) or from an odometry history of the robot's base plus the
laser's mounting (:func:`from_odometry`).  Both return (N, 3) poses, or (3,) for a scan
taken at one instant (time_increment 0)."""
from __future__ import annotations

from typing import Callable, List, Sequence, Tuple

import numpy as np

from . import se2
from .poses import PoseHistory
from .scan import ScanData, beam_times

# A transform: (x, y, yaw, tilt) of a frame in another at a time; tilt (rad) is how far
# the frame's z axis leans from the fixed frame's.
Transform = Tuple[float, float, float, float]
Lookup = Callable[[str, str, float], Transform]     # (fixed frame, frame, time s) -> Transform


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


def from_lookups(scan: ScanData, lookup: Lookup, fixed_frame: str) -> Tuple[np.ndarray, float]:
    """(laser pose per ray, the largest tilt) from ``lookup`` of ``scan.frame_id`` in
    ``fixed_frame`` at :func:`sample_times`."""
    history = PoseHistory()
    tilt = 0.0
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
                  tolerance: float = 0.0) -> np.ndarray:
    """The laser pose per ray from an odometry ``history`` of the robot's base and the
    laser's ``mounting`` in it."""
    return mounted(ray_poses(scan, history, tolerance), mounting)
