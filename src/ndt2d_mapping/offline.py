"""Maps from recorded data at full speed (no ROS master, not in real time): the core of
``build_map``.  A reader (``carmen.carmen_scans``, ``nodes.bag_io.bag_records``) yields
(scan, pose source) pairs; :func:`build` feeds them through the same
:class:`~ndt2d_mapping.session.Session` as the node, with a progress callback.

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
from .errors import ConfigError
from .metrics import HeldOutScores, score_held_out
from .ndt import NDTGrid
from .presets import Settings
from .scan import deskewed_points, validate_scan
from .session import Session


@dataclass
class BuildReport:
    """What a build read and did."""

    source: str
    scans_read: int = 0
    seconds: float = 0.0
    skipped_messages: Dict[str, int] = field(default_factory=dict)
    error: Optional[str] = None          # what stopped reading early (keep_partial)
    held_out: Optional[HeldOutScores] = None
    stamps: np.ndarray = field(default_factory=lambda: np.zeros(0))           # every scan mapped (s) ...
    poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))       # ... and its laser pose (map frame)

    @property
    def scans_per_second(self) -> float:
        return self.scans_read / self.seconds if self.seconds else math.nan

    @property
    def trajectory(self) -> List[Tuple[float, np.ndarray]]:
        """(stamp, laser pose) of every scan mapped, in order."""
        return list(zip(self.stamps.tolist(), self.poses))


def check_offline(config: Settings, has_odometry: bool) -> None:
    """Refuse settings that a recording without odometry (``--pose none``) cannot honour,
    saying why (the node would skip every scan)."""
    if has_odometry:
        return
    if not config.slam:
        raise ConfigError("backend {!r} maps at the poses given, and --pose none gives none: use the default "
                          "(SLAM) preset, or a pose".format(config.backend))
    if config.frontend.gating != "none":
        raise ConfigError("frontend.gating {!r} judges the robot's motion from the odometry, and --pose none has "
                          "none: set --set frontend.gating=none".format(config.frontend.gating))


def build(config: Settings, records: Iterator[Tuple[object, object]], source: str = "",
          progress: Optional[Callable[[int], None]] = None, held_out: bool = False,
          frame_id: str = "odom") -> Tuple[Session, BuildReport]:
    """Map ``records`` ((scan, pose source) pairs; the source None for no odometry).
    ``report.stamps`` / ``report.poses`` get every scan mapped (with SLAM: the optimised
    estimate); with ``held_out`` the odd scans are scored against a map of the even ones,
    each at its estimated pose."""
    session = Session(config, frame_id)
    report = BuildReport(source)
    scans_kept: List[np.ndarray] = []     # each used scan's points in its own frame (held_out)
    started = time.perf_counter()
    for scan, poses in records:
        report.scans_read += 1
        outcome = session.process(scan, poses)
        if held_out and outcome.reason is None:
            scans_kept.append(_own_frame_points(config, scan, poses))
        if progress is not None and report.scans_read % 50 == 0:
            progress(report.scans_read)
    session.update_map()
    report.stamps, report.poses = session.backend.trajectory()
    report.seconds = time.perf_counter() - started
    if held_out:
        report.held_out = held_out_scores(config, report.poses, scans_kept)
    return session, report


def _own_frame_points(config: Settings, scan, source) -> np.ndarray:
    valid = validate_scan(scan)
    if config.frontend.max_range != math.inf:
        valid &= np.asarray(scan.ranges) <= config.frontend.max_range
    poses = np.zeros(3)
    if source is not None:
        poses, _ = source.laser_poses(scan, config.frontend.pose_source == "odom", config.frontend.deskew_window)
    return deskewed_points(scan, poses, valid).astype(np.float32)


def held_out_scores(config: Settings, poses: np.ndarray, scans: List[np.ndarray]) -> HeldOutScores:
    """Score the odd scans (points in their own frame, at ``poses``) against the NDT map of
    the even ones."""
    grid = NDTGrid(config.cells)
    for k in range(0, len(scans), 2):
        grid.add_points(se2.transform_points(poses[k], scans[k]))
    grid.update()
    odd = [se2.transform_points(poses[k], scans[k]) for k in range(1, len(scans), 2)]
    points = np.vstack(odd) if odd else np.zeros((0, 2))
    return score_held_out(grid.parameters(), config.cells.cell_size, points, config.cells.ellipse_sigma)
