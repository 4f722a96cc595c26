"""Untrusted input becomes numbers here, and only here: every rule a message, a log line,
a bag record or a map file must pass before its values reach numpy, tf2 or
``rospy.Time``.  No rospy: the node's conversions, the bag and CARMEN readers and the
map-file loader all call these functions, so one rule holds everywhere.

A value that breaks a rule raises :class:`~ndt2d_mapping.errors.InputRejected` with a
``reason`` (counted by the callers, e.g. ``scans_skipped/bad_time``) and a message that
names the field; untrusted text is echoed only through :func:`shorten`.

The limits (module constants) are far beyond any real sensor or map and keep memory
and time bounded whatever the data (see the README, "Input validation").
"""
from __future__ import annotations

import math
import numbers
import os
import re
from typing import Any, Iterable, Optional, Sequence, Tuple

from .errors import InputRejected, UntrustedFileError
from .reasons import Reason

# ------------------------------------------------------------------ limits
ROS_TIME_MAX = 4294967295.0       # s: ROS time is uint32 seconds (+ nanoseconds); tf2 aborts beyond
MAX_BEAMS = 100_000               # beams per scan (real 2D lasers: 181 to ~3,600)
MAX_SCAN_DURATION = 1.0           # s, |time_increment|·(beams − 1): a 2D sweep takes 0.01-0.2 s
MAX_ANGLE = 4.0 * math.pi         # rad, |angle_min| and |angle_max|
MAX_FRAME_ID_LENGTH = 256         # characters of a tf frame id
QUATERNION_TOLERANCE = 0.01       # | |q| − 1 | allowed (tf2's own tolerance)
MAX_LINE_BYTES = 4 << 20          # characters of one CARMEN log line (100,000 beams ≈ 1 MB)
MAX_MESSAGE_BYTES = 16 << 20      # bytes of one message read from a bag
MAX_CHUNK_BYTES = 256 << 20       # bytes of one (decompressed) bag chunk
MAX_POSE_SAMPLES = 2_000_000      # transforms / odometry messages kept from one bag
# A map file's limits, so that whatever the mapper holds can be saved, and loading stays
# bounded (measured: rows of numbers take ≈ 28 bytes of memory per byte while parsing,
# base64 lines ≈ 4; the largest file the mapper can write, 105 MB, peaks at 968 MB):
MAX_MAP_FILE_BYTES = 32 << 20     # bytes of a map file besides its base64 keyframe points
MAX_MAP_BLOB_BYTES = 80 << 20     # bytes of its base64 lines: keyframe points (one line each) and cell quarters
MAX_YAML_DEPTH = 16               # nesting of a map file (it needs 3)
MAX_YAML_SEPARATORS = 1_800_000   # commas, colons and line ends of a map file: a bound on its
                                  # scalars (the largest map the mapper can write has 1.6 million)
MAX_CELLS = 150_000               # cells of one map (≈ 125 bytes a row in the file: 19 MB; Willow Garage: 2,000)
MAX_KEYFRAMES = 12_000            # keyframes of one SLAM map (6 km of path at 0.5 m; rows of ≈ 300 bytes: 3.6 MB)
MAX_KEYFRAME_BYTES = 46 << 20     # their points (float32; base64 in the file: 4/3 of it, within MAX_MAP_BLOB_BYTES)
MAX_FILE_TRAJECTORY_ROWS = 50_000    # rows of the path a map file keeps (thinned when longer; ≈ 35 bytes a row)
MAX_PATH_POINTS = 1_000_000       # trajectory rows kept (then thinned to every other one)
MAX_RASTER_PIXELS = 50_000_000    # pixels of the map_server export: ≤ 50 MB
MAX_MAP_MESSAGE_PIXELS = 16_000_000   # pixels of /map (rospy turns them into a Python list)
MAX_QUEUED_SCANS = 50             # scans waiting for the mapper; older ones are dropped
MAX_TF_FRAMES = 10_000            # distinct tf frames a node accepts (tf2 keeps a cache for each)
MAX_TF_AHEAD = 10.0               # s a transform may be stamped ahead of the clock (tf2 would prune
                                  # every older transform of that frame to make room for it)
MAX_YAW = 1e5                     # rad, |yaw| of a pose given as a number (a CARMEN theta, an odometry
                                  # heading never wrapped: 16,000 turns; float64 keeps it to 1e-11 rad)
# Covariances read from files (pose-graph edges): standard deviations (m for x, y; rad for
# yaw) within these, and a correlation matrix whose smallest eigenvalue is at least
# MIN_CORRELATION_EIGENVALUE (a condition number below ~3e12: its inverse, the
# information GTSAM factors, keeps 4 significant digits in float64).  The mapper's edges
# are far inside (>= 3 mm / 1 mrad, eigenvalues >= 0.05 on real logs); the pose graph
# conditions whatever enters it anyway (slam.pose_graph.conditioned: 1 mm / 0.001 deg).
MIN_FILE_STDDEV = 1e-6
MAX_FILE_STDDEV = 1e6
MIN_CORRELATION_EIGENVALUE = 1e-12
# A user's pose (/initialpose): its standard deviations at least these (the scan matcher's
# own floor is 1 cm / 0.23 deg: no user knows the pose better), at most the map's extent
# and half a turn.
MIN_USER_STDDEV_XY = 0.01
MIN_USER_STDDEV_YAW = math.radians(0.5)


def shorten(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters, for echoing untrusted text in a
    message or log (a 1 MB frame id, binary garbage) without flooding it."""
    if isinstance(value, (bytes, bytearray)):
        value = bytes(value[:limit + 1])
    elif isinstance(value, str):
        value = value[:limit + 1]
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def printable(text: Any, limit: int = 80) -> str:
    """``text`` as it is when it is short printable text, else :func:`shorten`."""
    if isinstance(text, str) and len(text) <= limit and text.isprintable():
        return text
    return shorten(text, limit)


def is_number_text(text: str) -> bool:
    """Whether ``float(text)`` works (for naming the field at fault in a message)."""
    try:
        float(text)
        return True
    except ValueError:
        return False


def is_finite(*values: float) -> bool:
    """True if every value is a finite real number (bools and non-numbers are not)."""
    try:
        return all(not isinstance(v, bool) and math.isfinite(v) for v in values)
    except TypeError:
        return False


def check_finite(what: str, value, reason: str = Reason.BAD_HEADER) -> float:
    if not is_finite(value):
        raise InputRejected(reason, "{} is not a finite number: {}".format(what, shorten(value, 40)))
    return float(value)


# ------------------------------------------------------------------ time
def check_ros_time(seconds: float, what: str = "stamp") -> float:
    """``seconds`` if it is a valid ROS time (finite, 0 ≤ t ≤ ROS_TIME_MAX): the check
    that must precede every ``rospy.Time`` and tf2 call (tf2's C++ aborts the process on
    a time beyond the 32-bit range)."""
    if not is_finite(seconds) or not 0.0 <= seconds <= ROS_TIME_MAX:
        raise InputRejected(Reason.BAD_TIME, "{} {} s is outside ROS time (0 to {:.0f} s)".format(
            what, shorten(seconds, 40), ROS_TIME_MAX))
    return float(seconds)


def ros_time_parts(seconds: float, what: str = "stamp") -> Tuple[int, int]:
    """(secs, nsecs) of a checked ROS time, nsecs < 10⁹ (rospy.Time.from_sec can round
    up to a second beyond the range)."""
    seconds = check_ros_time(seconds, what)
    secs = int(math.floor(seconds))
    nsecs = min(999_999_999, max(0, int(round((seconds - secs) * 1e9))))
    return secs, nsecs


def check_stamp_window(first: float, last: float, now: float, max_age: float, max_ahead: float) -> None:
    """Reject a scan whose times [first, last] lie more than ``max_age`` s before ``now``
    or ``max_ahead`` s after it (no transform can come for it: waiting is wasted).
    ``now`` ≤ 0 (a simulated clock not started) accepts everything."""
    if now <= 0.0:
        return
    if last < now - max_age:
        raise InputRejected(Reason.BAD_TIME, "stamp {:.3f} s is {:.1f} s older than the clock (tf keeps {:.0f} s)".format(
            first, now - last, max_age))
    if first > now + max_ahead:
        raise InputRejected(Reason.BAD_TIME, "stamp {:.3f} s is {:.1f} s ahead of the clock".format(first, first - now))


# ------------------------------------------------------------------ frames, poses
def check_frame_id(frame_id: Any, what: str = "frame_id") -> str:
    """A tf frame id, with tf1's leading '/' removed (tf2 refuses it, and logs on every
    attempt); raises for an empty, over-long or non-printable one."""
    if not isinstance(frame_id, str):
        raise InputRejected(Reason.BAD_FRAME_ID, "{} is not text: {}".format(what, shorten(frame_id, 40)))
    if len(frame_id) > MAX_FRAME_ID_LENGTH:
        raise InputRejected(Reason.BAD_FRAME_ID, "{} is {} characters long (at most {}): {}".format(
            what, len(frame_id), MAX_FRAME_ID_LENGTH, shorten(frame_id, 40)))
    name = frame_id.lstrip("/")
    if not name:
        raise InputRejected(Reason.BAD_FRAME_ID, "{} is empty".format(what))
    if not name.isprintable() or any(c.isspace() for c in name):
        raise InputRejected(Reason.BAD_FRAME_ID, "{} holds spaces or unprintable characters: {}".format(
            what, shorten(frame_id, 40)))
    return name


def yaw_of_quaternion(x: float, y: float, z: float, w: float, what: str = "orientation") -> float:
    """The yaw of a quaternion that is a rotation (finite, unit length within tf2's
    tolerance); an all-zero quaternion (an unset field) is refused, not read as 0."""
    if not is_finite(x, y, z, w):
        raise InputRejected(Reason.BAD_POSE, "{} is not finite: ({}, {}, {}, {})".format(what, x, y, z, w))
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(norm - 1.0) > QUATERNION_TOLERANCE:
        raise InputRejected(Reason.BAD_POSE, "{} is not a rotation: |q| = {:.4g}".format(what, norm))
    from .se2 import quaternion_to_yaw

    return quaternion_to_yaw(x, y, z, w)


def check_pose(pose: Sequence[float], what: str = "pose", limit: Optional[float] = None) -> Tuple[float, float, float]:
    """(x, y, yaw) as floats, all finite, |x| and |y| ≤ ``limit`` (m) when given."""
    try:
        x, y, yaw = (float(v) for v in pose)
    except (TypeError, ValueError):
        raise InputRejected(Reason.BAD_POSE, "{} is not (x, y, yaw): {}".format(what, shorten(pose, 60))) from None
    if not is_finite(x, y, yaw):
        raise InputRejected(Reason.BAD_POSE, "{} is not finite: ({}, {}, {})".format(what, x, y, yaw))
    if limit is not None and (abs(x) > limit or abs(y) > limit):
        raise InputRejected(Reason.BAD_POSE, "{} ({:.4g}, {:.4g}) lies beyond {} m".format(what, x, y, limit))
    return x, y, yaw


def poses_finite(poses, limit: Optional[float] = None) -> bool:
    """Whether an array of poses (3,) or (N, 3) is all finite, positions within ``limit``
    and headings within ±MAX_YAW."""
    import numpy as np

    if len(poses) == 3 and np.ndim(poses) == 1:   # one pose: no array needed
        x, y, yaw = (float(v) for v in poses)
        return is_finite(x, y, yaw) and abs(yaw) <= MAX_YAW and (limit is None or (abs(x) <= limit and abs(y) <= limit))
    poses = np.asarray(poses, dtype=float)
    if not np.isfinite(poses).all() or not (np.abs(poses[..., 2]) <= MAX_YAW).all():
        return False
    return limit is None or bool((np.abs(poses[..., 0:2]) <= limit).all())


def covariance_problem(covariance) -> Optional[str]:
    """Why a (3, 3) pose covariance (x, y in m, yaw in rad) read from a file is not one
    to put into a pose graph (None if it is): not finite or symmetric, a standard
    deviation outside [MIN_FILE_STDDEV, MAX_FILE_STDDEV], or a correlation matrix
    nearer to singular than MIN_CORRELATION_EIGENVALUE (not positive definite, or so
    ill-conditioned that its inverse is noise)."""
    import numpy as np

    c = np.asarray(covariance, dtype=float)
    if c.shape != (3, 3) or not np.isfinite(c).all() or not np.allclose(c, c.T, rtol=1e-9, atol=0.0):
        return "is not a finite symmetric 3x3 matrix"
    variances = np.diag(c)
    if not (variances > 0).all():
        return "has a variance that is not positive"
    stddev = np.sqrt(variances)
    if (stddev < MIN_FILE_STDDEV).any() or (stddev > MAX_FILE_STDDEV).any():
        return "has standard deviations ({:.3g} m, {:.3g} m, {:.3g} rad) outside {:g} to {:g}".format(
            *stddev, MIN_FILE_STDDEV, MAX_FILE_STDDEV)
    with np.errstate(over="ignore", invalid="ignore"):
        correlation = c / np.outer(stddev, stddev)
    if not (np.isfinite(correlation).all() and (np.abs(correlation) <= 1.0 + 1e-12).all()):
        return "is not positive definite (a correlation beyond 1)"
    smallest = float(np.linalg.eigvalsh(correlation)[0])
    if not smallest >= MIN_CORRELATION_EIGENVALUE:
        return "is not positive definite, or too near to singular (its correlation matrix's smallest eigenvalue " \
               "{:.3g}, at least {:g})".format(smallest, MIN_CORRELATION_EIGENVALUE)
    return None


def user_pose_covariance(covariance, max_xy: float, min_xy: float = MIN_USER_STDDEV_XY,
                         min_yaw: float = MIN_USER_STDDEV_YAW, max_yaw: float = math.pi):
    """A user's (3, 3) pose covariance (x, y in m, yaw in rad; ``/initialpose``) made one
    the matcher can use: symmetric; in units of the floors (min_xy, min_yaw) its
    eigenvalues clipped to 1 ... (max_xy / min_xy)^2 (every direction at least the floor,
    a condition the matcher can invert); then each standard deviation at most max_xy m,
    max_yaw rad.  None, an unset (all-zero) or non-finite one gives None (the back end's
    default uncertainty).  A covariance of 1e-300 made every later match fail as
    singular."""
    import numpy as np

    if covariance is None:
        return None
    c = np.asarray(covariance, dtype=float).reshape(3, 3)
    if not np.isfinite(c).all() or not np.any(c):
        return None
    scale = np.array([min_xy, min_xy, min_yaw])
    largest = max(max_xy / min_xy, max_yaw / min_yaw) ** 2
    with np.errstate(over="ignore", invalid="ignore"):
        unit = np.clip(c / np.outer(scale, scale), -largest, largest)    # no overflow below
    unit = 0.5 * (unit + unit.T)
    values, vectors = np.linalg.eigh(unit)
    unit = (vectors * np.clip(values, 1.0, largest)) @ vectors.T
    c = 0.5 * (unit + unit.T) * np.outer(scale, scale)
    stddev = np.sqrt(np.diag(c))
    factor = np.minimum(1.0, np.array([max_xy, max_xy, max_yaw]) / stddev)
    return c * np.outer(factor, factor)


# ------------------------------------------------------------------ scans
def check_scan_header(stamp: float, beams: int, angle_min: float, angle_max: float, angle_increment: float,
                      time_increment: float, range_min: float, range_max: float) -> None:
    """The rules of a LaserScan's header fields (their agreement with the number of
    ranges is checked by :func:`ndt2d_mapping.scan.validate_scan`): finite angles within
    ±MAX_ANGLE, at most MAX_BEAMS beams, every ray's time a valid ROS time, the sweep
    at most MAX_SCAN_DURATION long (``bad_time``) and forwards in time (a negative
    ``time_increment``: ``bad_header``)."""
    isfinite = math.isfinite
    try:   # the usual case, in a few µs; anything else gets its message below
        last = stamp + time_increment * (beams - 1) if beams > 1 else stamp
        if (beams <= MAX_BEAMS and isfinite(angle_min) and isfinite(angle_max) and isfinite(angle_increment)
                and isfinite(range_min) and abs(angle_min) <= MAX_ANGLE and abs(angle_max) <= MAX_ANGLE
                and 0.0 <= time_increment and time_increment * max(0, beams - 1) <= MAX_SCAN_DURATION
                and 0.0 <= stamp <= ROS_TIME_MAX and 0.0 <= last <= ROS_TIME_MAX
                and isinstance(range_max, numbers.Real) and not isinstance(range_max, bool)
                and not isinstance(angle_min, bool)):
            return
    except TypeError:
        pass
    if beams > MAX_BEAMS:
        raise InputRejected(Reason.TOO_MANY_BEAMS, "{} beams (at most {})".format(beams, MAX_BEAMS))
    for name, value in (("angle_min", angle_min), ("angle_max", angle_max), ("angle_increment", angle_increment),
                        ("time_increment", time_increment), ("range_min", range_min)):
        check_finite(name, value)
    if isinstance(range_max, bool) or not isinstance(range_max, numbers.Real):   # NaN: no upper limit
        raise InputRejected(Reason.BAD_HEADER, "range_max is not a number: {}".format(shorten(range_max, 40)))
    for name, value in (("angle_min", angle_min), ("angle_max", angle_max)):
        if abs(value) > MAX_ANGLE:
            raise InputRejected(Reason.BAD_HEADER, "{} {:.4g} rad lies beyond ±4π".format(name, value))
    duration = abs(time_increment) * max(0, beams - 1)
    if duration > MAX_SCAN_DURATION:
        raise InputRejected(Reason.BAD_TIME, "time_increment {:.4g} s makes a {:.4g} s sweep (at most {} s)".format(
            time_increment, duration, MAX_SCAN_DURATION))
    if time_increment < 0:
        raise InputRejected(Reason.BAD_HEADER, "time_increment {:.4g} s is negative (each ray is measured after "
                                               "the one before)".format(time_increment))
    check_ros_time(stamp, "stamp")
    check_ros_time(stamp + time_increment * max(0, beams - 1), "the last ray's time")


# ------------------------------------------------------------------ files
def check_file_size(path: str, limit: int, what: str = "file") -> int:
    """The size of ``path``; raises :class:`UntrustedFileError` beyond ``limit`` bytes
    (before anything is read or parsed)."""
    size = os.path.getsize(path)
    if size > limit:
        raise UntrustedFileError("{}: {} of {:,} bytes is larger than the limit of {:,} bytes".format(
            path, what, size, limit))
    return size


def read_bounded_lines(stream, limit: int = MAX_LINE_BYTES) -> Iterable[str]:
    """The lines of a text stream, refusing one longer than ``limit`` characters (a file
    with no line ends would otherwise be read into memory whole)."""
    while True:
        line = stream.readline(limit + 1)
        if not line:
            return
        if len(line) > limit:
            raise UntrustedFileError("a line longer than {:,} characters".format(limit))
        yield line


# A block-sequence item that is one long base64 string (a map file's keyframe points).
_BLOB_LINE = re.compile(rb"^- '?[A-Za-z0-9+/]{64,}={0,2}'?\r?$", re.MULTILINE)


def safe_yaml_load(path: str, max_bytes: int = MAX_MAP_FILE_BYTES, max_depth: int = MAX_YAML_DEPTH,
                   max_blob_bytes: int = 0, max_separators: int = MAX_YAML_SEPARATORS, data: Optional[bytes] = None):
    """Load a YAML document from ``path`` under limits, before anything is expanded:
    at most ``max_bytes`` bytes, ``max_depth`` levels of nesting, no aliases or anchors
    (so no alias bomb), only the standard scalar tags (no ``!!python/...``), one document.
    Lines that are a single long base64 string (``- AAAA...``: one scalar each, cheap to
    parse) may add up to ``max_blob_bytes`` more.  At most ``max_separators`` commas,
    colons and line ends: every two scalars are separated by one of them, so this bounds
    the objects parsing can make, whatever the values are written like.

    Built from libyaml's event stream (libyaml's parser is not recursive; PyYAML's C
    composer is, and 50,000 nested brackets overflow its stack).  Raises
    :class:`UntrustedFileError` naming the line at fault.  ``data``: the document's bytes
    (e.g. the head of a file), parsed instead of reading ``path`` (then only named)."""
    import io
    import yaml

    given = data is not None
    if given:
        size = len(data)
        if size > max_bytes + max_blob_bytes:
            raise UntrustedFileError("{}: {:,} bytes of YAML, more than the limit of {:,} bytes".format(
                path, size, max_bytes + max_blob_bytes))
    else:
        size = check_file_size(path, max_bytes + max_blob_bytes, "the YAML file")
        with open(path, "rb") as stream:
            data = stream.read()
    if size > max_bytes:
        blobs = sum(m.end() - m.start() for m in _BLOB_LINE.finditer(data))
        if size - blobs > max_bytes:
            raise UntrustedFileError("{}: the YAML file of {:,} bytes besides its base64 lines is larger than the "
                                     "limit of {:,} bytes".format(path, size - blobs, max_bytes))
    separators = data.count(b",") + data.count(b":") + data.count(b"\n")
    source = io.BytesIO(data) if given else None
    del data
    if separators > max_separators:
        raise UntrustedFileError("{}: the YAML file has {:,} commas, colons and line ends, more than the limit of {:,} (too "
                                 "many values for a map file)".format(path, separators, max_separators))
    loader_class = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    resolver = yaml.resolver.Resolver()
    constructor = yaml.constructor.SafeConstructor()
    scalar_tags = {"tag:yaml.org,2002:" + t for t in ("null", "bool", "int", "float", "str", "timestamp")}
    stack: list = []          # [container, pending key or _NO_KEY]
    root: list = []
    no_key = object()

    def where(event) -> str:
        mark = getattr(event, "start_mark", None)
        return "line {}".format(mark.line + 1) if mark is not None else "somewhere"

    def add(value, event):
        if not stack:
            if root:
                raise UntrustedFileError("{}: more than one YAML document ({})".format(path, where(event)))
            root.append(value)
            return
        frame = stack[-1]
        container = frame[0]
        if isinstance(container, list):
            container.append(value)
        elif frame[1] is no_key:
            try:
                hash(value)
            except TypeError:
                raise UntrustedFileError("{}: {}: a mapping key must be a scalar".format(path, where(event))) from None
            frame[1] = value
        else:
            container[frame[1]] = value
            frame[1] = no_key

    with (source if source is not None else open(path, "rb")) as stream:
        try:
            for event in yaml.parse(stream, Loader=loader_class):
                if isinstance(event, yaml.AliasEvent):
                    raise UntrustedFileError("{}: {}: aliases (*{}) are not allowed".format(
                        path, where(event), shorten(event.anchor, 40)))
                if getattr(event, "anchor", None) is not None:
                    raise UntrustedFileError("{}: {}: anchors (&{}) are not allowed".format(
                        path, where(event), shorten(event.anchor, 40)))
                if isinstance(event, yaml.ScalarEvent):
                    tag = event.tag
                    if tag is None or tag == "!":
                        tag = resolver.resolve(yaml.ScalarNode, event.value, event.implicit)
                    if tag not in scalar_tags:
                        raise UntrustedFileError("{}: {}: the tag {} is not allowed".format(
                            path, where(event), shorten(tag, 60)))
                    node = yaml.ScalarNode(tag, event.value, event.start_mark, event.end_mark)
                    try:
                        value = constructor.construct_object(node)
                    except (yaml.YAMLError, ValueError, OverflowError) as exc:
                        raise UntrustedFileError("{}: {}: {}".format(path, where(event), shorten(str(exc), 120))) \
                            from None
                    add(value, event)
                elif isinstance(event, (yaml.SequenceStartEvent, yaml.MappingStartEvent)):
                    tag = event.tag
                    if tag not in (None, "!", "tag:yaml.org,2002:seq", "tag:yaml.org,2002:map"):
                        raise UntrustedFileError("{}: {}: the tag {} is not allowed".format(
                            path, where(event), shorten(tag, 60)))
                    if len(stack) >= max_depth:
                        raise UntrustedFileError("{}: {}: nested deeper than {} levels".format(
                            path, where(event), max_depth))
                    stack.append([[] if isinstance(event, yaml.SequenceStartEvent) else {}, no_key])
                elif isinstance(event, (yaml.SequenceEndEvent, yaml.MappingEndEvent)):
                    container = stack.pop()[0]
                    add(container, event)
        except yaml.YAMLError as exc:
            raise UntrustedFileError("{}: not valid YAML: {}".format(path, shorten(str(exc), 300))) from None
        except UnicodeDecodeError as exc:
            raise UntrustedFileError("{}: not UTF-8 text: {}".format(path, exc)) from None
    return root[0] if root else None
