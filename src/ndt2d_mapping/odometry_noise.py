"""Drifting wheel odometry made from a true trajectory, and raw CARMEN logs made from
corrected ones (the core of ``corrupt_odometry``).  numpy only, no rospy.

The noise model, per step between consecutive scans.  The true motion of the robot's
centre is δ = (dx, dy, dθ) in its own frame (:func:`ndt2d_mapping.se2.between`), of length
d = ‖(dx, dy)‖ [m] and rotation |dθ| [rad].  The odometry reports

    translation' = (1 + distance_scale_error) · (dx, dy) + n_t,   n_t ~ N(0, translation_noise² · d · I₂)
    rotation'    = dθ + yaw_drift · d + n_θ,   n_θ ~ N(0, rotation_noise_per_rotation² · |dθ| + rotation_noise_per_distance² · d)

and the odometry pose is the composition of these steps from the true start.  So:

- **distance scale error** (systematic: a wheel-radius mismatch): every distance is
  (1 + s) times the true one;
- **yaw drift** (systematic: unequal wheels, UMBmark's type A): the heading turns by
  ``yaw_drift`` rad per metre driven, positive to the left;
- **random noise** proportional to the motion: its *variance* grows with the distance
  and the rotation of the step, so the spread after a path does not depend on how
  finely it was cut into steps (σ after 1 m straight is ``translation_noise`` per axis
  and ``rotation_noise_per_distance``, after turning 1 rad ``rotation_noise_per_rotation``;
  after L metres √L times that);
- nothing at all when the robot stands still (d = 0, dθ = 0).

Each level's numbers live in one frozen :class:`OdometryDrift` (:data:`LEVELS`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import se2


@dataclass(frozen=True)
class OdometryDrift:
    """One level of odometry error (see the module docstring for the model)."""

    name: str
    distance_scale_error: float         # fraction: odometry distance = (1 + this) × true distance
    yaw_drift: float                    # rad per metre driven, + = to the left
    translation_noise: float            # m/√m: σ per axis of the random translation error after 1 m
    rotation_noise_per_rotation: float  # rad/√rad: σ of the random heading error after turning 1 rad
    rotation_noise_per_distance: float  # rad/√m: σ of the random heading error after driving 1 m

    def __post_init__(self):
        for key in ("translation_noise", "rotation_noise_per_rotation", "rotation_noise_per_distance"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError("OdometryDrift.{} must be a non-negative number, got {!r}".format(key, value))
        for key in ("distance_scale_error", "yaw_drift"):
            if not math.isfinite(getattr(self, key)):
                raise ValueError("OdometryDrift.{} must be finite".format(key))
        if not self.distance_scale_error > -1:
            raise ValueError("OdometryDrift.distance_scale_error must exceed -1 (a positive scale)")

    def describe(self) -> str:
        """The level's numbers in the units people quote them in."""
        return ("odometry level '{}': distance scale error {:+.1%}, yaw drift {:+.2f} deg/m, random translation "
                "sigma {:.3f} m per sqrt(m) driven (each axis), random heading sigma {:.2f} deg per sqrt(rad) turned "
                "and {:.2f} deg per sqrt(m) driven".format(
                    self.name, self.distance_scale_error, math.degrees(self.yaw_drift), self.translation_noise,
                    math.degrees(self.rotation_noise_per_rotation), math.degrees(self.rotation_noise_per_distance)))

    def as_dict(self) -> Dict[str, float]:
        return {"level": self.name, "distance_scale_error": self.distance_scale_error,
                "yaw_drift_deg_per_m": math.degrees(self.yaw_drift), "translation_noise_m_per_sqrt_m": self.translation_noise,
                "rotation_noise_deg_per_sqrt_rad": math.degrees(self.rotation_noise_per_rotation),
                "rotation_noise_deg_per_sqrt_m": math.degrees(self.rotation_noise_per_distance)}


# Wheel odometry on a good floor drifts by 1-2 % of the distance and about 0.5° per metre
# (Borenstein & Feng's UMBmark figures for uncalibrated differential drives are of this
# order); "bad" is several times that: a worn or slipping wheel, a carpet.
MODERATE = OdometryDrift("moderate", distance_scale_error=0.015, yaw_drift=math.radians(0.5),
                         translation_noise=0.01, rotation_noise_per_rotation=math.radians(1.0),
                         rotation_noise_per_distance=math.radians(0.2))
BAD = OdometryDrift("bad", distance_scale_error=0.05, yaw_drift=math.radians(2.0),
                    translation_noise=0.03, rotation_noise_per_rotation=math.radians(3.0),
                    rotation_noise_per_distance=math.radians(0.6))
# No error at all: the log rewritten as a raw one (its clock made usable) with perfect odometry.
NONE = OdometryDrift("none", 0.0, 0.0, 0.0, 0.0, 0.0)
LEVELS: Dict[str, OdometryDrift] = {NONE.name: NONE, MODERATE.name: MODERATE, BAD.name: BAD}


def corrupt_motions(motions, noise: OdometryDrift, rng: np.random.Generator) -> np.ndarray:
    """The odometry's version of true relative motions ``motions`` (…, 3) (dx, dy [m] in
    the robot's frame at the step's start, dθ [rad]).  Draws exactly
    ``motions.size`` standard normals from ``rng`` (in the order of ``motions``)."""
    motions = se2.as_pose(motions)
    draws = rng.standard_normal(motions.shape)
    distance = np.hypot(motions[..., 0], motions[..., 1])
    rotation = np.abs(motions[..., 2])
    translation_sigma = noise.translation_noise * np.sqrt(distance)
    rotation_sigma = np.sqrt(noise.rotation_noise_per_rotation ** 2 * rotation
                             + noise.rotation_noise_per_distance ** 2 * distance)
    scale = 1.0 + noise.distance_scale_error
    return np.stack([scale * motions[..., 0] + translation_sigma * draws[..., 0],
                     scale * motions[..., 1] + translation_sigma * draws[..., 1],
                     se2.wrap(motions[..., 2] + noise.yaw_drift * distance + rotation_sigma * draws[..., 2])], -1)


def integrate_motions(start, motions) -> np.ndarray:
    """Poses (…, N + 1, 3): ``start`` (…, 3) then start ⊕ m_0 ⊕ … ⊕ m_i for motions
    (…, N, 3); leading dimensions are independent runs (e.g. one per seed)."""
    motions = se2.as_pose(motions)
    pose = np.broadcast_to(se2.as_pose(start), motions.shape[:-2] + (3,)).copy()
    poses = [pose]
    for i in range(motions.shape[-2]):
        pose = se2.compose(pose, motions[..., i, :])
        poses.append(pose)
    return np.stack(poses, -2)


def corrupt_poses(true_poses, noise: OdometryDrift, rng: np.random.Generator) -> np.ndarray:
    """Odometry (N, 3) along true robot poses (N, 3): it starts at the true first pose
    and integrates the corrupted true steps between consecutive poses."""
    true_poses = se2.as_pose(true_poses).reshape(-1, 3)
    if len(true_poses) < 2:
        return true_poses.copy()
    steps = se2.between(true_poses[:-1], true_poses[1:])
    return integrate_motions(true_poses[0], corrupt_motions(steps, noise, rng))


# --------------------------------------------------------------- CARMEN logs
SYNTHETIC_TIME_STEP = 0.05   # s between messages of a synthetic clock (as carmen_to_bag's)


def scan_clock_usable(stamps, max_diff: float) -> bool:
    """Whether scan timestamps can be kept as the trajectory's clock: strictly
    increasing by more than 2·``max_diff`` s (so that association by nearest timestamp
    within ``max_diff`` pairs each scan with itself only) and never by more than a
    minute.  CSAIL's (six significant digits, 1.13486e+09) cannot."""
    steps = np.diff(np.asarray(stamps, dtype=float))
    return bool(len(steps) == 0 or (np.all(steps > 2 * max_diff) and steps.max() <= 60.0))


@dataclass
class CorruptionReport:
    """What :func:`corrupt_log` read and wrote."""

    noise: OdometryDrift
    seed: int
    scans: int = 0
    odometry_messages: int = 0
    params: int = 0
    skipped: Optional[Dict[str, int]] = None
    laser_offset: float = 0.0              # m, PARAM robot_frontlaser_offset
    synthetic_time_step: Optional[float] = None   # s; None: the log's own timestamps were kept
    distance: float = 0.0                  # m driven by the robot's centre (truth)
    rotation: float = 0.0                  # rad turned (truth, absolute)
    final_position_error: float = 0.0      # m, odometry vs truth at the last scan (laser)
    final_heading_error: float = 0.0       # rad, wrapped
    lines_written: int = 0

    def as_dict(self) -> Dict[str, object]:
        return {"noise": self.noise.as_dict(), "seed": self.seed, "scans": self.scans,
                "odometry_messages": self.odometry_messages, "params": self.params, "skipped": dict(self.skipped or {}),
                "laser_offset": self.laser_offset, "synthetic_time_step": self.synthetic_time_step,
                "distance": self.distance, "rotation_deg": math.degrees(self.rotation),
                "final_position_error": self.final_position_error,
                "final_heading_error_deg": math.degrees(self.final_heading_error), "lines_written": self.lines_written}


def corrupt_log(corrected_path: str, raw_path: str, truth_path: str, noise: OdometryDrift, seed: int,
                time_step: Optional[float] = None, max_diff: float = 0.01) -> CorruptionReport:
    """Turn a corrected CARMEN log into a raw one with drifting odometry, and write its
    ground truth.

    The corrected FLASER pose is the laser's; the robot's centre is it moved back by
    PARAM robot_frontlaser_offset.  The odometry C (robot centre) starts at the true
    first pose and integrates the corrupted true steps between consecutive scans
    (:func:`corrupt_poses`).  In the raw log FLASER's x y θ is C moved forward by the
    offset (the laser, as ``build_map --pose corrected`` reads it) and its odom_x odom_y
    odom_θ is C (``--pose odometry`` adds the offset: the same laser pose); an ODOM line
    after scan i keeps its logged motion relative to scan i: C_i ⊕ (T_i⁻¹ ⊕ ODOM) (before
    the first scan: unchanged); velocities as logged.  PARAMs are kept (in their place
    relative to the messages); comments and other message types are dropped.

    ``truth_path`` (TUM) gets the corrected laser pose of each scan at its timestamp.
    Timestamps: the log's own when the scans' can serve as a clock
    (:func:`scan_clock_usable`) and ``time_step`` is None; else a synthetic clock
    (``time_step``, default 0.05 s, between consecutive FLASER/ODOM messages in the log's
    order, from the first message's stamp), written into both files.  Ranges are copied
    exactly.  Raises LogFormatError for a malformed input (naming its line)."""
    from .carmen import (CarmenLog, CarmenOdom, CarmenScan, LaserGeometry, format_flaser, format_odom,
                         format_param, laser_offset_from_params, read_carmen, write_carmen)
    from .errors import LogFormatError
    from .trajectory import write_tum

    log = CarmenLog()
    # range_max inf: the ranges come back exactly as logged (no-return readings too).
    geometry = LaserGeometry(range_max=math.inf)
    items: List[Tuple[str, object]] = []
    emitted: Dict[str, str] = {}
    for record in read_carmen(corrected_path, geometry, log=log):
        for name, value in log.params.items():
            if emitted.get(name) != value:
                items.append(("param", (name, value)))
                emitted[name] = value
        items.append(("record", record))
    for name, value in log.params.items():   # PARAMs after the last message
        if emitted.get(name) != value:
            items.append(("param", (name, value)))
            emitted[name] = value
    scans = [r for kind, r in items if kind == "record" and isinstance(r, CarmenScan)]
    if len(scans) < 2:
        raise LogFormatError("{}: {} FLASER scans; a trajectory needs at least 2".format(corrected_path, len(scans)))
    report = CorruptionReport(noise, seed, scans=len(scans), params=len(emitted), skipped=dict(log.skipped))
    offset = report.laser_offset = laser_offset_from_params(log.params)
    to_robot, to_laser = np.array([-offset, 0.0, 0.0]), np.array([offset, 0.0, 0.0])

    true_laser = np.array([r.pose for r in scans], dtype=float)
    true_robot = se2.compose(true_laser, to_robot)
    odometry = corrupt_poses(true_robot, noise, np.random.default_rng(seed))
    odometry_laser = se2.compose(odometry, to_laser)
    steps = se2.between(true_robot[:-1], true_robot[1:])
    report.distance = float(np.hypot(steps[:, 0], steps[:, 1]).sum())
    report.rotation = float(np.abs(steps[:, 2]).sum())
    report.final_position_error = float(se2.distance(odometry_laser[-1], true_laser[-1]))
    report.final_heading_error = float(se2.wrap(odometry_laser[-1, 2] - true_laser[-1, 2]))

    messages = [r for kind, r in items if kind == "record"]
    scan_stamps = np.array([r.scan.stamp for r in scans], dtype=float)
    if time_step is None and not scan_clock_usable(scan_stamps, max_diff):
        time_step = SYNTHETIC_TIME_STEP
    if time_step is not None:
        if not (0 < time_step < 3600):
            raise ValueError("time_step must be a positive number of seconds below an hour, got {!r}".format(time_step))
        if not time_step > 2 * max_diff:
            raise ValueError("time_step {} s must exceed twice the association tolerance {} s".format(time_step, max_diff))
        first = messages[0].scan.stamp if isinstance(messages[0], CarmenScan) else messages[0].stamp
        start = first if first > 0 else 1.0
        # As the log prints them (1 µs), so that the log and the TUM file hold the same numbers.
        message_stamps = np.array([float("{:.6f}".format(start + i * time_step)) for i in range(len(messages))])
        report.synthetic_time_step = time_step
    else:
        message_stamps = np.array([float("{:.6f}".format(m.scan.stamp if isinstance(m, CarmenScan) else m.stamp))
                                   for m in messages])
    is_scan = np.array([isinstance(m, CarmenScan) for m in messages])

    header = ["# raw log written by corrupt_odometry from {}".format(corrected_path),
              "# FLASER x y theta, odom_x odom_y odom_theta and ODOM poses are drifting odometry: " + noise.describe()
              + ", seed {}".format(seed),
              "# ground truth (corrected laser poses, TUM): {}".format(truth_path)]
    if time_step is not None:
        header.append("# timestamps: synthetic, one message every {} s in the corrected log's order".format(time_step))

    def lines():
        yield from header
        scan_index = message_index = -1
        for kind, item in items:
            if kind == "param":
                yield format_param(item[0], item[1])
                continue
            message_index += 1
            stamp = message_stamps[message_index]
            if isinstance(item, CarmenScan):
                scan_index += 1
                yield format_flaser(item.scan.ranges, odometry_laser[scan_index], odometry[scan_index], stamp)
            elif isinstance(item, CarmenOdom):
                report.odometry_messages += 1
                i = max(scan_index, 0)
                logged = se2.between(true_robot[i], np.asarray(item.pose, dtype=float))
                yield format_odom(se2.compose(odometry[i], logged), item.linear, item.angular, stamp)

    report.lines_written = write_carmen(raw_path, lines())
    write_tum(truth_path, message_stamps[is_scan], true_laser,
              ["ground truth of {}: the corrected laser pose of each scan of {}".format(raw_path, corrected_path)]
              + (["synthetic timestamps, as in the raw log (one message every {} s)".format(time_step)]
                 if time_step is not None else []))
    return report
