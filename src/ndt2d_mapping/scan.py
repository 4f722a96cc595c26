"""Laser scans as plain arrays: validation, formulas (3.1) and (3.2) of the thesis,
generalised to any LaserScan (any angle_min, either sign of angle_increment, any
number of beams)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

import numpy as np

from .errors import InputRejected
from .reasons import Reason
from .validation import check_scan_header



class ScanRejected(InputRejected):
    """A scan that cannot be used; ``reason`` is one of the constants above."""


@dataclass
class ScanData:
    """A LaserScan's content.  ``ranges``: (N,) m.  Angles in rad in the laser frame,
    times in s; ray i was measured at ``stamp + i·time_increment``."""

    stamp: float
    ranges: np.ndarray
    angle_min: float
    angle_max: float
    angle_increment: float
    time_increment: float = 0.0
    scan_time: float = 0.0
    range_min: float = 0.0
    range_max: float = math.inf
    frame_id: str = ""


def validate_scan(scan: ScanData, length_tolerance: int = 1) -> np.ndarray:
    """Check a scan and return the mask (N,) of its usable ranges.

    Raises :class:`ScanRejected` when a header field breaks a rule of
    :func:`ndt2d_mapping.validation.check_scan_header` (not finite, out of bounds, a ray
    time outside ROS time, too many beams), when the increment is zero, when the
    number of ranges disagrees with (angle_max − angle_min)/angle_increment + 1 by more
    than ``length_tolerance`` (drivers differ by one at the end of a full circle), or
    when no range is finite and within [range_min, range_max) (a reading at range_max
    is a no return, REP 117).
    """
    try:
        check_scan_header(scan.stamp, len(scan.ranges), scan.angle_min, scan.angle_max, scan.angle_increment,
                          scan.time_increment, scan.range_min, scan.range_max)
    except InputRejected as rejected:
        raise ScanRejected(rejected.reason, str(rejected)) from None
    if scan.angle_increment == 0.0:
        raise ScanRejected(Reason.ZERO_INCREMENT, "angle_increment is zero")
    count = len(scan.ranges)
    expected = (scan.angle_max - scan.angle_min) / scan.angle_increment + 1.0
    if not abs(count - expected) <= length_tolerance + 1e-6:
        raise ScanRejected(Reason.LENGTH_MISMATCH, "{} ranges, but angle_min/angle_max/angle_increment describe {:.1f}".format(
            count, expected))
    ranges = np.asarray(scan.ranges, dtype=float)
    range_max = scan.range_max if not math.isnan(scan.range_max) else math.inf
    # A reading at range_max is the laser's "no return" (REP 117: not a hit).
    # (Comparisons with NaN are simply False; numpy does not warn about them.)
    valid = np.isfinite(ranges) & (ranges >= scan.range_min) & (ranges < range_max)
    if not valid.any():
        raise ScanRejected(Reason.NO_VALID_RANGES, "none of the {} ranges is finite and within [{}, {}]".format(
            count, scan.range_min, scan.range_max))
    return valid


def beam_angles(scan: ScanData) -> np.ndarray:
    """(N,) angle of each beam in the laser frame: α_i = angle_min + i·angle_increment."""
    return scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))


def beam_times(scan: ScanData) -> np.ndarray:
    """(N,) time of each beam: stamp + i·time_increment (s)."""
    return scan.stamp + scan.time_increment * np.arange(len(scan.ranges))


_GEOMETRY_CACHE: dict = {}


def _beam_geometry(scan: ScanData) -> Tuple[np.ndarray, np.ndarray]:
    """(angles (N,), unit directions (N, 2)) of the beams, cached per scan geometry and
    read-only."""
    key = (scan.angle_min, scan.angle_increment, len(scan.ranges))
    geometry = _GEOMETRY_CACHE.get(key)
    if geometry is None:
        if len(_GEOMETRY_CACHE) > 64:
            _GEOMETRY_CACHE.clear()
        angles = beam_angles(scan)
        directions = np.column_stack([np.cos(angles), np.sin(angles)])
        angles.flags.writeable = False
        directions.flags.writeable = False
        geometry = _GEOMETRY_CACHE[key] = (angles, directions)
    return geometry


def beam_directions(scan: ScanData) -> np.ndarray:
    """(N, 2) unit vectors (cos α_i, sin α_i) of the beams (cached, read-only)."""
    return _beam_geometry(scan)[1]


def polar_to_local(ranges: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Formula (3.1): (N, 2) points in the laser frame, x_l = cos α·d, y_l = sin α·d."""
    return np.column_stack([np.cos(angles) * ranges, np.sin(angles) * ranges])


def local_to_global(local: np.ndarray, poses) -> np.ndarray:
    """Formula (3.2): (N, 2) laser-frame points to the map frame.

    ``poses``: one laser pose (x_r, y_r, φ) for all points, or (N, 3), one per point
    (a scan taken while moving).  x = cos φ·x_l − sin φ·y_l + x_r,
    y = sin φ·x_l + cos φ·y_l + y_r.
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim == 1:
        x_r, y_r, phi = poses
    else:
        x_r, y_r, phi = poses[:, 0], poses[:, 1], poses[:, 2]
    c, s = np.cos(phi), np.sin(phi)
    x_l, y_l = local[:, 0], local[:, 1]
    return np.column_stack([c * x_l - s * y_l + x_r, s * x_l + c * y_l + y_r])


def scan_points(scan: ScanData, poses, valid: np.ndarray = None) -> Tuple[np.ndarray, np.ndarray]:
    """Points (M, 2) in the map frame of a scan's usable beams, and their beam indices (M,).

    ``poses``: the laser pose (3,) for every beam, or (N, 3) per beam.  The same as
    :func:`local_to_global` of :func:`polar_to_local`, with the beam directions cached.
    """
    if valid is None:
        valid = validate_scan(scan)
    every = bool(valid.all())          # the usual case indoors: nothing to drop
    index = np.arange(len(valid)) if every else np.flatnonzero(valid)
    ranges = np.asarray(scan.ranges, dtype=float)
    poses = np.asarray(poses, dtype=float)
    if poses.ndim == 1:
        directions = beam_directions(scan)
        if every:
            local = directions * ranges[:, None]
        else:
            local = directions[index] * ranges[index, None]
        return local_to_global(local, poses), index
    # One pose per beam: rotate each beam by its own heading, φ_i + α_i.  Computed for
    # every beam (invalid ranges as 0), then the valid ones are kept: one selection.
    if not every:
        ranges = np.where(valid, ranges, 0.0)
    heading = poses[:, 2] + _beam_geometry(scan)[0]
    points = np.empty((len(ranges), 2))
    np.multiply(ranges, np.cos(heading), out=points[:, 0])
    np.multiply(ranges, np.sin(heading), out=points[:, 1])
    points += poses[:, 0:2]
    return (points if every else points[index]), index


def deskewed_points(scan: ScanData, poses, valid: np.ndarray = None) -> np.ndarray:
    """(M, 2) a scan's usable points in the laser frame at its stamp (the first ray's
    time), each ray moved by the laser's motion between the stamp and its own time:
    ``poses`` is the laser pose (3,) for the whole scan or (N, 3) per ray, in any fixed
    frame."""
    from . import se2

    poses = np.asarray(poses, dtype=float)
    relative = np.zeros(3) if poses.ndim == 1 else se2.between(poses[0], poses)
    return scan_points(scan, relative, valid)[0]
