"""Maps from recorded data at full speed (no ROS master, not in real time): the core of
``build_map``.  Sources yield (scan, laser pose) pairs; :func:`build` feeds them through
the same :class:`~ndt2d_mapping.mapping.Mapper` as the node, with a progress callback.

For data without ground truth, ``held_out`` builds the map from the even scans and
scores the odd ones (share of their points inside some cell's k·σ ellipse, mean NDT
score).
"""
from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass, field
from typing import Callable, Dict, Iterator, List, Optional, Tuple

import numpy as np

from .carmen import CarmenLog, CarmenScan, LaserGeometry, laser_pose, read_carmen
from .errors import LogFormatError, UntrustedFileError
from .mapping import MappingConfig
from .metrics import HeldOutScores, score_held_out
from .scan import ScanRejected, scan_points, validate_scan
from .session import MappingSession
from .validation import read_bounded_lines


@dataclass
class BuildReport:
    """What a build read and did."""

    source: str
    scans_read: int = 0
    seconds: float = 0.0
    skipped_messages: Dict[str, int] = field(default_factory=dict)
    error: Optional[str] = None          # what stopped reading early (keep_partial)
    held_out: Optional[HeldOutScores] = None

    @property
    def scans_per_second(self) -> float:
        return self.scans_read / self.seconds if self.seconds else math.nan


def carmen_records(path: str, pose: str = "corrected", laser_offset: Optional[float] = None,
                   geometry: Optional[LaserGeometry] = None, keep_partial: bool = False,
                   log: Optional[CarmenLog] = None) -> Iterator[Tuple[object, np.ndarray]]:
    """(scan, laser pose) of every FLASER: ``pose`` 'corrected' (the logged, SLAM-corrected
    pose, which is the laser's) or 'odometry' (the robot's centre, moved forward by the
    log's robot_frontlaser_offset); ``laser_offset`` (m ahead of the chosen pose) replaces
    that default offset.  See :func:`~ndt2d_mapping.carmen.laser_pose`."""
    if pose not in ("corrected", "odometry"):
        raise ValueError("pose must be 'corrected' or 'odometry', got {!r}".format(pose))
    log = log if log is not None else CarmenLog()
    for record in read_carmen(path, geometry, keep_partial, log):
        if not isinstance(record, CarmenScan):
            continue
        yield record.scan, laser_pose(record, pose, log.params, laser_offset)


def open_records(path: str, **options) -> Tuple[Iterator[Tuple[object, np.ndarray]], object]:
    """Records of a CARMEN log or a rosbag (by content), and the object that collects
    what reading found (skipped types, the stopping error)."""
    try:
        with open(path, "rb") as probe:
            head = probe.read(13)
    except OSError as exc:
        raise LogFormatError("{}: cannot open: {}".format(path, exc.strerror or exc)) from None
    if head.startswith(b"#ROSBAG V2.0"):
        from .nodes.bag_io import BagLog, bag_records  # rosbag needs the ROS Python packages

        log = BagLog()
        bag_options = {k: options[k] for k in ("topic", "odom_topic", "fixed_frame", "keep_partial") if k in options}
        return bag_records(path, log=log, **bag_options), log
    log = CarmenLog()
    carmen_options = {k: options[k] for k in ("pose", "laser_offset", "geometry", "keep_partial") if k in options}
    return carmen_records(path, log=log, **carmen_options), log


def build(config: MappingConfig, records: Iterator[Tuple[object, np.ndarray]], source: str = "",
          progress: Optional[Callable[[int], None]] = None, held_out: bool = False,
          frame_id: str = "odom") -> Tuple[MappingSession, BuildReport]:
    """Map ``records``; with ``held_out`` map the even scans and score the odd ones."""
    session = MappingSession(config, frame_id)
    report = BuildReport(source)
    test_points: List[np.ndarray] = []
    started = time.perf_counter()
    for index, (scan, pose) in enumerate(records):
        report.scans_read += 1
        if held_out and index % 2 == 1:
            try:
                valid = validate_scan(scan)
            except ScanRejected:
                continue
            if config.max_range != math.inf:
                valid &= np.asarray(scan.ranges) <= config.max_range
            test_points.append(scan_points(scan, pose, valid)[0])
        else:
            if session.mapper.integrate(scan, pose) is None:
                session.record_pose(pose if np.ndim(pose) == 1 else pose[-1])
        if progress is not None and report.scans_read % 50 == 0:
            progress(report.scans_read)
    report.seconds = time.perf_counter() - started
    if held_out:
        points = np.vstack(test_points) if test_points else np.zeros((0, 2))
        report.held_out = score_held_out(session.grid.parameters(), config.ndt.cell_size, points,
                                         config.ellipse_sigma)
    return session, report


def count_scans(path: str) -> Optional[int]:
    """Number of FLASER lines of a CARMEN log (for a progress bar), None for bags."""
    try:
        from .carmen import open_log

        with open(path, "rb") as probe:
            if probe.read(13).startswith(b"#ROSBAG V2.0"):
                return None
        with open_log(path) as stream:
            return sum(1 for line in read_bounded_lines(stream) if line.startswith("FLASER"))
    except (OSError, EOFError, zlib.error, LogFormatError, UntrustedFileError):   # reading proper will report it
        return None
