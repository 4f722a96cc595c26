"""CARMEN logs (Radish datasets): FLASER laser scans and ODOM odometry, plain or gzipped.

Lines (whitespace separated, one message each)::

    FLASER n r_1 … r_n x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp
    ODOM x y theta tv rv accel ipc_timestamp hostname logger_timestamp
    PARAM name value ipc_timestamp hostname logger_timestamp

FLASER's ``x y theta`` is the laser's pose, ``odom_x odom_y odom_theta`` the robot's
(centre) odometry; see :func:`laser_pose`.  ``#`` comments are ignored and PARAM lines
are read for the laser's settings (:func:`geometry_from_params`); other message types
(RLASER, NEFF, ROBOTLASER1, …) are skipped and counted; lines whose first word is not
a message name (binary data, say) are counted as ``(not CARMEN lines)``.  A FLASER or
ODOM whose pose or timestamp is not finite, or a FLASER of more than MAX_BEAMS beams,
is skipped and counted in ``CarmenLog.invalid`` (``ndt2d_mapping.validation``).  A
malformed line (or one longer than MAX_LINE_BYTES) raises :class:`LogFormatError`
with its line number, unless ``keep_partial`` is set, in which case reading stops
there and the scans before it are kept.
"""
from __future__ import annotations

import gzip
import math
import re
import zlib
from dataclasses import dataclass, field, replace
from typing import Dict, Iterator, List, Optional, Tuple

import numpy as np

from .errors import InputRejected, LogFormatError, UntrustedFileError
from .scan import ScanData
from .reasons import Reason
from .validation import MAX_BEAMS, ROS_TIME_MAX, is_finite, is_number_text, read_bounded_lines, shorten

MESSAGE_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,31}$")   # FLASER, ROBOTLASER1, NEFF, ...
NOT_CARMEN = "(not CARMEN lines)"


@dataclass
class LaserGeometry:
    """How FLASER beams are laid out: from −fov/2 (right) to the left, ``fov`` wide
    (default π), at CARMEN's resolutions: an odd count spans the whole field (181 beams
    at 1°, 361 at 0.5°), an even one leaves out its last beam (180 at 1°, 360 at 0.5°:
    the SICK's 1° and 0.5° modes as CARMEN logs them), unless ``angle_increment`` is given.

    ``range_max``: readings at or beyond it are no returns (REP 117: not hits); None:
    the smaller of the log's PARAM robot_front_laser_max and the saturation value the
    log's own readings show (:func:`saturation_range`: the 50.0, 32.767 or 81.91 m that
    lasers report for "nothing within range"); inf: every reading is a hit."""

    fov: float = math.pi
    angle_increment: Optional[float] = None
    range_max: Optional[float] = None
    range_min: float = 0.01             # m; zero readings are invalid

    def layout(self, beams: int) -> Tuple[float, float]:
        """(angle_min, angle_increment) for ``beams`` readings."""
        if self.angle_increment:
            return -self.angle_increment * (beams - 1) / 2.0, self.angle_increment
        increment = self.fov / max(1, beams if beams % 2 == 0 else beams - 1)
        return -self.fov / 2.0, increment


@dataclass
class CarmenScan:
    """One FLASER: the scan, the logged (corrected) pose - the laser's - and the
    odometry pose - the robot's centre - (x, y, θ)."""

    scan: ScanData
    pose: Tuple[float, float, float]
    odom_pose: Tuple[float, float, float]
    line: int


@dataclass
class CarmenOdom:
    stamp: float
    pose: Tuple[float, float, float]
    linear: float
    angular: float
    line: int


@dataclass
class CarmenLog:
    """What reading a log found: its PARAMs, counts, and the error that stopped it."""

    params: Dict[str, str] = field(default_factory=dict)
    skipped: Dict[str, int] = field(default_factory=dict)
    invalid: Dict[str, int] = field(default_factory=dict)   # FLASER/ODOM records skipped, by reason
    first_invalid: Optional[str] = None                      # the first of them, with its line
    lines: int = 0
    error: Optional[str] = None

    def reject(self, rejected: InputRejected, path: str, number: int) -> None:
        self.invalid[rejected.reason] = self.invalid.get(rejected.reason, 0) + 1
        if self.first_invalid is None:
            self.first_invalid = "{}: line {}: {}".format(path, number, rejected)
    synthetic_clock: Optional[float] = None   # carmen_to_bag: the time step it stamped messages with
    no_return: Optional[float] = None         # m: readings at or beyond it were taken as no returns


def open_log(path: str):
    """A text stream of a plain or gzipped log."""
    with open(path, "rb") as probe:
        magic = probe.read(2)
    if magic == b"\x1f\x8b":
        return gzip.open(path, "rt", errors="replace")
    return open(path, "r", errors="replace")


def geometry_from_params(params: Dict[str, str], saturation: Optional[float] = None) -> LaserGeometry:
    """Laser settings from a log's PARAM lines: the field of view
    (laser_front_laser_fov) and the no-return range (robot_front_laser_max, m, or the
    ``saturation`` the readings show, whichever is smaller; inf with neither).

    CARMEN gives the field of view in degrees (its laser driver refuses radians:
    ``laser_front_laser_fov 180``); a value above 2π is read as degrees, a smaller one
    as radians (logs written by other tools).  Values that are not positive finite
    numbers are ignored (default field of view: π)."""
    g = LaserGeometry()
    fov, range_max = g.fov, math.inf
    try:
        value = float(params.get("laser_front_laser_fov", g.fov))
        if math.isfinite(value) and value > 0:
            fov = math.radians(value) if value > 2 * math.pi else value
    except ValueError:
        pass
    try:
        value = float(params.get("robot_front_laser_max", math.inf))
        if math.isfinite(value) and value > 0:
            range_max = value
    except ValueError:
        pass
    if saturation is not None:
        range_max = min(range_max, saturation)
    return LaserGeometry(fov, None, range_max, g.range_min)


SATURATION_SAMPLE = 2000       # FLASER lines read for the saturation value
SATURATION_RATIO = 20.0        # a saturation value repeats this much more often than the readings below it
SATURATION_ABOVE = 0.001       # at most this fraction of the readings lies above a saturation value


def saturation_range(ranges: np.ndarray) -> Optional[float]:
    """The reading a laser reports for "no return", if ``ranges`` (a sample of a log's
    readings, m) show one: the smallest of the top values (within 10 % of the largest,
    with at most ``SATURATION_ABOVE`` of the readings above it) that repeats at least 5 times and ``SATURATION_RATIO`` times more often than the
    distinct readings within a metre below it (real readings, logged to the centimetre,
    spread out; a saturation value is one exact number, thousands of times).  None if
    no value stands out."""
    ranges = np.asarray(ranges, dtype=float)
    ranges = ranges[np.isfinite(ranges) & (ranges > 0)]
    if not len(ranges):
        return None
    values, counts = np.unique(ranges, return_counts=True)
    # A laser reports nothing beyond its saturation value: (almost) no reading lies above it.
    above = len(ranges) - np.cumsum(counts)
    top = (values >= 0.9 * values[-1]) & (above <= SATURATION_ABOVE * len(ranges))
    found = None
    for index in np.flatnonzero(top & (counts >= 5)):
        below = (values >= values[index] - 1.0) & (values < values[index]) & ~(counts >= 5 * SATURATION_RATIO)
        typical = float(counts[below].mean()) if below.any() else 0.0
        if counts[index] >= SATURATION_RATIO * max(1.0, typical):
            found = float(values[index]) if found is None else min(found, float(values[index]))
    return found


def sample_saturation(path: str) -> Optional[float]:
    """:func:`saturation_range` of the readings of a log's first ``SATURATION_SAMPLE``
    FLASER lines (None if it has none or cannot be read: reading proper reports that)."""
    sample = []
    try:
        with open_log(path) as stream:
            for line in read_bounded_lines(stream):
                if not line.startswith("FLASER"):
                    continue
                parts = line.split()
                try:
                    beams = int(parts[1])
                    sample.append(np.array(parts[2:2 + beams], dtype=float))
                except (ValueError, IndexError):
                    continue
                if len(sample) >= SATURATION_SAMPLE:
                    break
    except (OSError, EOFError, zlib.error, LogFormatError, UntrustedFileError):
        return None
    return saturation_range(np.concatenate(sample)) if sample else None


def read_carmen(path: str, geometry: Optional[LaserGeometry] = None, keep_partial: bool = False,
                log: Optional[CarmenLog] = None) -> Iterator[object]:
    """Yield :class:`CarmenScan` and :class:`CarmenOdom` records in file order.

    ``log`` (optional) collects the PARAMs, skipped message types and a stopping error.
    The laser geometry is taken from the PARAMs seen before the first scan unless
    ``geometry`` is given; its ``range_max`` None (and the default): the no-return range
    from the PARAMs and the readings (:class:`LaserGeometry`, found in ``log.no_return``).
    """
    log = log if log is not None else CarmenLog()
    layouts: Dict[int, Tuple[float, float]] = {}
    g = geometry
    saturation = sample_saturation(path) if geometry is None or geometry.range_max is None else None
    try:
        stream = open_log(path)
    except OSError as exc:
        raise LogFormatError("{}: cannot open: {}".format(path, exc)) from None
    with stream:
        number = 0
        try:
            for number, line in enumerate(read_bounded_lines(stream), 1):
                log.lines = number
                fields = line.split(None, 1)
                if not fields or fields[0].startswith("#"):
                    continue
                kind, rest = fields[0], fields[1] if len(fields) > 1 else ""
                try:
                    if kind == "FLASER":
                        if g is None:
                            g = geometry_from_params(log.params, saturation)
                            log.no_return = g.range_max
                        elif g.range_max is None:
                            g = replace(g, range_max=geometry_from_params(log.params, saturation).range_max)
                            log.no_return = g.range_max
                        yield _flaser(path, number, rest, g, layouts)
                    elif kind == "ODOM":
                        yield _odom(path, number, rest)
                    elif kind == "PARAM":
                        parts = rest.split()
                        if len(parts) >= 2 and len(log.params) < 10_000:
                            log.params[parts[0][:200]] = parts[1][:200]
                    else:
                        kind = kind if MESSAGE_NAME.match(kind) else NOT_CARMEN
                        if kind in log.skipped or len(log.skipped) < 100:
                            log.skipped[kind] = log.skipped.get(kind, 0) + 1
                        else:
                            log.skipped[NOT_CARMEN] = log.skipped.get(NOT_CARMEN, 0) + 1
                except InputRejected as rejected:
                    log.reject(rejected, path, number)
        except UntrustedFileError as exc:
            message = "{}: line {}: {}".format(path, number + 1, exc)
            if not keep_partial:
                raise LogFormatError(message) from None
            log.error = message
        except LogFormatError as exc:
            if not keep_partial:
                raise
            log.error = str(exc)
        except (EOFError, OSError, zlib.error) as exc:  # a truncated or corrupt gzip stream
            message = "{}: the file is truncated or corrupt after line {}: {}".format(path, number, exc)
            if not keep_partial:
                raise LogFormatError(message) from None
            log.error = message


def _fields(path: str, number: int, parts: List[str], count: int, what: str) -> List[float]:
    if len(parts) < count:
        raise LogFormatError("{}: line {}: {} needs {} fields, got {}".format(path, number, what, count, len(parts)))
    try:
        return [float(v) for v in parts[:count]]
    except ValueError:
        bad = next(v for v in parts[:count] if not is_number_text(v))
        raise LogFormatError("{}: line {}: {}: {} is not a number".format(path, number, what, shorten(bad, 40))) from None


def _flaser(path: str, number: int, rest: str, g: LaserGeometry, layouts) -> CarmenScan:
    parts = rest.split()
    try:
        beams = int(parts[0])
    except (ValueError, IndexError):
        raise LogFormatError("{}: line {}: FLASER: the beam count {} is not an integer".format(
            path, number, shorten(parts[0] if parts else "", 40))) from None
    if beams < 1:
        raise LogFormatError("{}: line {}: FLASER: the beam count must be positive, got {}".format(path, number, beams))
    if beams > MAX_BEAMS:
        raise InputRejected(Reason.TOO_MANY_BEAMS, "FLASER of {} beams (at most {})".format(beams, MAX_BEAMS))
    if len(parts) < beams + 8:   # the count, the ranges, 6 pose values, the timestamp
        raise LogFormatError("{}: line {}: FLASER with {} beams needs at least {} fields after the count (ranges, "
                             "pose, odometry pose, timestamp), got {} (truncated line?)".format(
                                 path, number, beams, beams + 7, len(parts) - 1))
    try:
        ranges = np.array(parts[1:beams + 1], dtype=float)
    except ValueError:
        bad = next(v for v in parts[1:beams + 1] if not is_number_text(v))
        raise LogFormatError("{}: line {}: FLASER range {} is not a number".format(
            path, number, shorten(bad, 40))) from None
    x, y, theta, ox, oy, otheta, stamp = _fields(path, number, parts[beams + 1:beams + 8], 7, "FLASER pose")
    if not is_finite(x, y, theta, ox, oy, otheta, stamp):
        raise InputRejected(Reason.BAD_POSE, "FLASER pose, odometry pose or timestamp not finite: {} {} {} {} {} {} {}".format(
            x, y, theta, ox, oy, otheta, stamp))
    layout = layouts.get(beams)
    if layout is None:
        layout = layouts[beams] = g.layout(beams)
    angle_min, increment = layout
    ranges[ranges >= g.range_max] = np.inf
    scan = ScanData(stamp=stamp, ranges=ranges, angle_min=angle_min, angle_max=angle_min + increment * (beams - 1),
                    angle_increment=increment, time_increment=0.0, scan_time=0.0, range_min=g.range_min,
                    range_max=g.range_max, frame_id="laser")
    return CarmenScan(scan, (x, y, theta), (ox, oy, otheta), number)


def _odom(path: str, number: int, rest: str) -> CarmenOdom:
    x, y, theta, tv, rv, _accel, stamp = _fields(path, number, rest.split(), 7, "ODOM")
    if not is_finite(x, y, theta, tv, rv, stamp):
        raise InputRejected(Reason.BAD_POSE, "ODOM pose, speeds or timestamp not finite: {} {} {} {} {} {}".format(
            x, y, theta, tv, rv, stamp))
    return CarmenOdom(stamp, (x, y, theta), tv, rv, number)


def laser_offset_from_params(params: Dict[str, str]) -> float:
    """The front laser's forward offset on the robot (PARAM robot_frontlaser_offset, m)."""
    try:
        value = float(params.get("robot_frontlaser_offset", 0.0))
    except ValueError:
        return 0.0
    return value if math.isfinite(value) else 0.0


def laser_pose(record: CarmenScan, pose: str = "corrected", params: Optional[Dict[str, str]] = None,
               laser_offset: Optional[float] = None) -> np.ndarray:
    """The laser's pose (x, y, θ) at a FLASER.

    ``pose='corrected'``: FLASER's logged x y θ, which CARMEN writes as the laser's own
    pose (``odom_x …`` is the robot's centre); ``pose='odometry'``: the odometry pose
    moved forward by the laser's mounting, PARAM robot_frontlaser_offset.
    ``laser_offset`` (m, ahead of the chosen pose) replaces that default offset
    (0 for 'corrected', robot_frontlaser_offset for 'odometry')."""
    if pose not in ("corrected", "odometry"):
        raise ValueError("pose must be 'corrected' or 'odometry', got {!r}".format(pose))
    x, y, theta = record.pose if pose == "corrected" else record.odom_pose
    if laser_offset is None:
        laser_offset = 0.0 if pose == "corrected" else laser_offset_from_params(params or {})
    return np.array([x + laser_offset * math.cos(theta), y + laser_offset * math.sin(theta), theta])


def timestamps_usable(path: str, keep_partial: bool = True) -> bool:
    """Whether the FLASER/ODOM timestamps of a log can serve as a clock: increasing
    from message to message (95 % of steps), no step over a minute.  Some logs print
    them with six significant digits (e.g. ``1.13486e+09``: a 10,000 s resolution)),
    and every one a valid ROS time (0 to 2³² s)."""
    stamps = [r.scan.stamp if isinstance(r, CarmenScan) else r.stamp
              for r in read_carmen(path, keep_partial=keep_partial) if isinstance(r, (CarmenScan, CarmenOdom))]
    if stamps and not all(0.0 <= t <= ROS_TIME_MAX for t in stamps):
        return False
    if len(stamps) < 2:
        return True
    steps = np.diff(np.asarray(stamps, dtype=float))
    return bool(np.mean(steps > 0) >= 0.95 and steps.max() <= 60.0)


def carmen_scans(path: str, pose: str = "corrected", laser_offset: Optional[float] = None,
                 geometry: Optional[LaserGeometry] = None, keep_partial: bool = False,
                 log: Optional[CarmenLog] = None) -> Iterator[Tuple[ScanData, object]]:
    """(scan, pose source) of every FLASER, for :meth:`ndt2d_mapping.session.Session.process`:
    ``pose`` 'corrected' (FLASER's logged x y θ, the laser's pose: corrected by someone's
    SLAM in a corrected log, the odometry in a raw one), 'odometry' (odom_x odom_y odom_θ,
    the robot's centre, moved forward by the log's robot_frontlaser_offset) or 'none' (no
    pose: the source is None, SLAM from the laser alone); ``laser_offset`` (m ahead of
    the chosen pose) replaces that default offset (:func:`laser_pose`).

    The robot's motion (for gating) is the log's ODOM velocities up to the scan; a log
    without ODOM lines gets it from consecutive FLASER poses."""
    from .laser_poses import FixedSource
    from .poses import PoseHistory

    if pose not in ("corrected", "odometry", "none"):
        raise ValueError("pose must be 'corrected', 'odometry' or 'none', got {!r}".format(pose))
    log = log if log is not None else CarmenLog()
    motion = PoseHistory(max_age=60.0)
    odom_seen = False
    previous = None
    for record in read_carmen(path, geometry, keep_partial, log):
        if isinstance(record, CarmenOdom):
            odom_seen = True
            motion.append(record.stamp, record.pose, (record.linear, record.angular))
            continue
        if not isinstance(record, CarmenScan):
            continue
        if pose == "none":
            yield record.scan, None
            continue
        laser = laser_pose(record, pose, log.params, laser_offset)
        if not odom_seen:
            twist = (math.inf, math.inf)
            if previous is not None and record.scan.stamp > previous[0]:
                dt = record.scan.stamp - previous[0]
                twist = (math.hypot(*(laser[:2] - previous[1][:2])) / dt,
                         abs(math.remainder(laser[2] - previous[1][2], 2 * math.pi)) / dt)
            motion.append(record.scan.stamp, tuple(laser), twist)
            previous = (record.scan.stamp, laser)
        yield record.scan, FixedSource(laser, motion)


# ------------------------------------------------------------------------ writing
NO_RETURN_RANGE = 81.91   # m, written for a beam with no return (the SICK LMS's maximum reading)
WRITER_HOST = "ndt2d_mapping"


def _host(host: str) -> str:
    if not host or any(c.isspace() for c in host):
        raise ValueError("a CARMEN hostname is one word, got {!r}".format(host))
    return host


def _stamps(stamp: float, logger_stamp: Optional[float]) -> Tuple[float, float]:
    stamp = float(stamp)
    logger_stamp = stamp if logger_stamp is None else float(logger_stamp)
    if not (math.isfinite(stamp) and math.isfinite(logger_stamp)):
        raise ValueError("CARMEN timestamps must be finite, got {} and {}".format(stamp, logger_stamp))
    return stamp, logger_stamp


def _pose_text(pose) -> str:
    values = [float(v) for v in pose]
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ValueError("a CARMEN pose is 3 finite numbers (x, y, theta), got {!r}".format(pose))
    return "{:.6f} {:.6f} {:.6f}".format(*values)


def format_flaser(ranges, pose, odom_pose, stamp: float, host: str = WRITER_HOST,
                  logger_stamp: Optional[float] = None, no_return: float = NO_RETURN_RANGE) -> str:
    """One FLASER line (no newline): ``ranges`` (n,) [m] in beam order (right to left),
    each in its shortest exact form, a non-finite one (no return) as ``no_return``;
    ``pose`` the laser's pose and ``odom_pose`` the robot centre's odometry (x, y, θ)
    to 1e-6; ``stamp`` the ipc timestamp [s] and ``logger_stamp`` (default: the same)
    to 1 µs.  :func:`read_carmen` reads ``no_return`` back as +inf when it is at or
    beyond the reader's range_max (PARAM robot_front_laser_max, default 81 m)."""
    ranges = np.asarray(ranges, dtype=float).reshape(-1)
    if not len(ranges):
        raise ValueError("a FLASER needs at least one range")
    ranges = np.where(np.isfinite(ranges), ranges, float(no_return))
    stamp, logger_stamp = _stamps(stamp, logger_stamp)
    return "FLASER {} {} {} {} {:.6f} {} {:.6f}".format(len(ranges), " ".join(repr(float(r)) for r in ranges),
                                                        _pose_text(pose), _pose_text(odom_pose), stamp, _host(host),
                                                        logger_stamp)


def format_odom(pose, linear: float, angular: float, stamp: float, accel: float = 0.0, host: str = WRITER_HOST,
                logger_stamp: Optional[float] = None) -> str:
    """One ODOM line: the robot centre's odometry pose (x, y, θ), translational [m/s]
    and rotational [rad/s] velocity, acceleration, ipc and logger timestamps [s]."""
    stamp, logger_stamp = _stamps(stamp, logger_stamp)
    return "ODOM {} {:.6f} {:.6f} {:.6f} {:.6f} {} {:.6f}".format(_pose_text(pose), float(linear), float(angular),
                                                                  float(accel), stamp, _host(host), logger_stamp)


def format_param(name: str, value: str, stamp: float = 0.0, host: str = WRITER_HOST,
                 logger_stamp: Optional[float] = None) -> str:
    """One PARAM line; ``name`` and ``value`` are single words."""
    for what, text in (("name", name), ("value", value)):
        if not str(text) or any(c.isspace() for c in str(text)):
            raise ValueError("a CARMEN PARAM {} is one word, got {!r}".format(what, text))
    stamp, logger_stamp = _stamps(stamp, logger_stamp)
    return "PARAM {} {} {:.6f} {} {:.6f}".format(name, value, stamp, _host(host), logger_stamp)


def write_carmen(path: str, lines) -> int:
    """Write log ``lines`` (strings without newlines: :func:`format_flaser`, ``#``
    comments, …) atomically; gzipped when ``path`` ends with ``.gz`` (with no time in
    the gzip header, so the same lines give the same bytes).  Returns the line count."""
    import io

    from .safe_write import checked_write

    count = 0
    with checked_write(path, "wb") as raw:
        binary = gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) if path.endswith(".gz") else None
        stream = io.TextIOWrapper(binary if binary is not None else raw, encoding="ascii", newline="\n")
        try:
            for line in lines:
                if "\n" in line:
                    raise ValueError("a CARMEN line holds no newline: {!r}".format(line[:80]))
                stream.write(line + "\n")
                count += 1
            stream.flush()
        finally:
            stream.detach()
            if binary is not None:
                binary.close()
    return count
