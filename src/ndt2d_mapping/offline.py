"""Maps from recorded data at full speed (no ROS master, not in real time): the core of
``build_map``.  Sources yield (scan, laser pose) pairs; :func:`build` feeds them through
the same mappers as the node, with a progress callback (the inputs: ``commands/sources``).

For data without ground truth, ``held_out`` scores the odd scans against a map of the
even ones, each at its estimated pose (share of their points inside some cell's k·σ
ellipse, mean NDT score); the map itself holds every scan.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Dict, Iterator, List, Optional, Tuple

import numpy as np

from . import se2
from .carmen import CarmenLog, CarmenScan, LaserGeometry, laser_pose, read_carmen
from .mapping import NO_POSE, MappingConfig
from .metrics import HeldOutScores, score_held_out
from .ndt import NDTGrid
from .scan import deskewed_points, validate_scan
from .session import MappingSession


@dataclass
class BuildReport:
    """What a build read and did."""

    source: str
    scans_read: int = 0
    seconds: float = 0.0
    skipped_messages: Dict[str, int] = field(default_factory=dict)
    error: Optional[str] = None          # what stopped reading early (keep_partial)
    held_out: Optional[HeldOutScores] = None
    # (scan stamp [s], laser pose (3,) at that stamp) of every scan mapped, in order
    trajectory: List[Tuple[float, np.ndarray]] = field(default_factory=list)

    @property
    def scans_per_second(self) -> float:
        return self.scans_read / self.seconds if self.seconds else math.nan


def carmen_records(path: str, pose: str = "corrected", laser_offset: Optional[float] = None,
                   geometry: Optional[LaserGeometry] = None, keep_partial: bool = False,
                   log: Optional[CarmenLog] = None) -> Iterator[Tuple[object, np.ndarray]]:
    """(scan, laser pose) of every FLASER: ``pose`` 'corrected' (FLASER's logged x y θ, the
    laser's pose: corrected by someone's SLAM in a corrected log, the odometry in a raw
    one), 'odometry' (odom_x odom_y odom_θ, the robot's centre, moved forward by the log's
    robot_frontlaser_offset) or 'none' (no pose: SLAM from the laser alone);
    ``laser_offset`` (m ahead of the chosen pose) replaces that default offset.  See
    :func:`~ndt2d_mapping.carmen.laser_pose`."""
    if pose not in ("corrected", "odometry", "none"):
        raise ValueError("pose must be 'corrected', 'odometry' or 'none', got {!r}".format(pose))
    log = log if log is not None else CarmenLog()
    for record in read_carmen(path, geometry, keep_partial, log):
        if not isinstance(record, CarmenScan):
            continue
        yield record.scan, (None if pose == "none" else laser_pose(record, pose, log.params, laser_offset))


def build(config: MappingConfig, records: Iterator[Tuple[object, np.ndarray]], source: str = "",
          progress: Optional[Callable[[int], None]] = None, held_out: bool = False,
          frame_id: str = "odom") -> Tuple[MappingSession, BuildReport]:
    """Map ``records`` ((scan, laser poses) pairs: the truth for presets that trust the
    poses, odometry for SLAM, None for no odometry).  ``report.trajectory`` gets (stamp,
    laser pose) of every scan mapped (with SLAM: the optimised estimate); with
    ``held_out`` the odd scans are scored against a map of the even ones, each at its
    estimated pose."""
    session = MappingSession(config, frame_id)
    report = BuildReport(source)
    scans_kept: List[np.ndarray] = []     # each used scan's points in its own frame (held_out)
    started = time.perf_counter()
    for scan, pose in records:
        report.scans_read += 1
        if pose is None and not session.slam:
            session.mapper.skip(NO_POSE)
        elif session.mapper.integrate(scan, pose) is None:
            session.record_pose(session.mapper.last_pose)
            if held_out:
                scans_kept.append(_own_frame_points(config, scan, pose))
        if progress is not None and report.scans_read % 50 == 0:
            progress(report.scans_read)
    stamps, poses = session.mapper.trajectory()
    report.seconds = time.perf_counter() - started
    report.trajectory = list(zip(stamps.tolist(), poses))
    if held_out:
        report.held_out = held_out_scores(config, poses, scans_kept)
    return session, report


def _own_frame_points(config: MappingConfig, scan, pose) -> np.ndarray:
    valid = validate_scan(scan)
    if config.max_range != math.inf:
        valid &= np.asarray(scan.ranges) <= config.max_range
    return deskewed_points(scan, pose if pose is not None else np.zeros(3), valid).astype(np.float32)


def held_out_scores(config: MappingConfig, poses: np.ndarray, scans: List[np.ndarray]) -> HeldOutScores:
    """Score the odd scans (points in their own frame, at ``poses``) against the NDT map of
    the even ones."""
    grid = NDTGrid(config.ndt)
    for k in range(0, len(scans), 2):
        grid.add_points(se2.transform_points(poses[k], scans[k]))
    grid.update()
    odd = [se2.transform_points(poses[k], scans[k]) for k in range(1, len(scans), 2)]
    points = np.vstack(odd) if odd else np.zeros((0, 2))
    return score_held_out(grid.parameters(), config.ndt.cell_size, points, config.ellipse_sigma)
