"""The data_handle node's pipeline without ROS (the thesis's ``Robot``): a scan and the
transforms at its times in; the map, the map → odom correction and what the node
publishes out.  The node (``nodes/data_handle_node.py``) only turns messages into these
calls and the results into messages, as tf2_ros's listener does for ``BufferCore``.

Frames (REP 105): poses are looked up in ``odom_frame`` (the odometry frame: the laser
pose of every ray, ``odom → laser``); the map is in ``map_frame``.  With SLAM the
correction ``map → odom`` comes from the estimator; presets that trust their poses
publish it as the identity.  With ``publish_map_to_odom`` false (someone else, e.g. a
localizer, publishes it) the poses are looked up in ``map_frame`` itself.

Modes: ``mapping`` (build the map; with a loaded map, continue it) and ``localization``
(match scans against a loaded map, add nothing).
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from . import se2
from .errors import ConfigError
from . import laser_poses
from .laser_poses import Lookup
from .mapping import NO_POSE
from .poses import PoseHistory, PoseOutOfRange
from .scan import ScanData, ScanRejected, deskewed_points, validate_scan
from .session import MappingSession

MAPPING = "mapping"
LOCALIZATION = "localization"
MODES = (MAPPING, LOCALIZATION)

# Reasons a scan is not used, besides those of the scan and the mapper.
TILTED = "tilted"
NOT_LOCALIZED = "not_localized"

OFFSET_RETRY = 5.0      # s before a failed lookup of the laser's mounting is tried again


@dataclass(frozen=True)
class NodeConfig:
    """The data_handle node's own parameters (the private parameters that are not mapping
    keys), read once and validated; the defaults live here (README, "Parameters")."""

    preset: str = "default"               # a preset of config/presets, or a preset YAML path
    mode: str = MAPPING                   # mapping | localization (needs map_file)
    map_frame: str = "map"                # the map's frame: /map, ~markers, ~pose, ~trajectory
    odom_frame: str = "odom"              # the odometry frame: laser poses are looked up in it
    base_frame: str = "base_footprint"    # the robot frame (~pose, ~initialpose, pose_source odom)
    publish_map_to_odom: bool = True      # publish tf map -> odom (false: another node does)
    transform_publish_period: float = 0.05    # s between tf map -> odom messages (20 Hz)
    transform_tolerance: float = 0.1      # s the map -> odom stamp is dated ahead (as gmapping's tf_delay)
    map_file: str = ""                    # a saved map to continue (or to localize in)
    save_path: str = "ndt_map.yaml"       # where ~save_map and shutdown write (default: map_file if set)
    save_on_shutdown: bool = True
    trajectory_file: str = ""             # on shutdown, the robot's trajectory (every scan) as TUM here
    show_window: bool = True              # matplotlib map window (Agg + PNG snapshots without a display)
    window_rate: float = 2.0              # Hz, map window refresh
    snapshot_period: float = 10.0         # s between PNG snapshots without a display (0: none)
    marker_rate: float = 2.0              # Hz, ~markers (changed cells only)
    pose_graph_rate: float = 1.0          # Hz, ~pose_graph and ~trajectory
    map_rate: float = 0.5                 # Hz, /map
    map_resolution: float = 0.05          # m per /map pixel
    diagnostics_rate: float = 1.0         # Hz, /diagnostics
    transform_timeout: float = 0.3        # s to wait for tf at a scan's times before skipping it
    max_odom_jump: float = 0.5            # m (or rad) between /odom messages reported as a jump
    max_tilt: float = 0.0873              # rad (5°): scans whose laser plane leans more are skipped

    def pipeline(self) -> "PipelineConfig":
        return PipelineConfig(self.map_frame, self.odom_frame, self.base_frame, self.publish_map_to_odom, self.mode,
                              self.max_tilt, self.max_odom_jump)


NODE_KEYS = frozenset(NodeConfig.__dataclass_fields__)
_POSITIVE = ("transform_publish_period", "transform_tolerance", "window_rate", "marker_rate", "pose_graph_rate",
             "map_rate", "map_resolution", "diagnostics_rate", "transform_timeout", "max_odom_jump", "max_tilt")


def node_config_from_dict(values: Dict[str, object]) -> NodeConfig:
    """A :class:`NodeConfig` from the node's parameters (unknown keys are an error, every
    value checked; the message names the parameter)."""
    unknown = set(values) - NODE_KEYS
    if unknown:
        raise ConfigError("unknown node parameter(s): {}".format(", ".join("~" + k for k in sorted(unknown))))
    fields_ = {}
    defaults = NodeConfig()
    for key, value in values.items():
        default = getattr(defaults, key)
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError("parameter '~{}' must be true or false, got {!r}".format(key, value))
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError("parameter '~{}' must be a number, got {!r}".format(key, value))
            value = float(value)
        else:
            value = str(value)
        fields_[key] = value
    config = NodeConfig(**fields_)
    for key in _POSITIVE:
        if not getattr(config, key) > 0:
            raise ConfigError("parameter '~{}' must be positive, got {!r}".format(key, getattr(config, key)))
    if config.snapshot_period < 0:
        raise ConfigError("parameter '~snapshot_period' must be >= 0, got {!r}".format(config.snapshot_period))
    if config.mode not in MODES:
        raise ConfigError("parameter '~mode' must be mapping or localization, got {!r}".format(config.mode))
    if config.mode == LOCALIZATION and not config.map_file:
        raise ConfigError("parameter '~mode: localization' needs '~map_file', the map to localize in")
    return config


@dataclass(frozen=True)
class PipelineConfig:
    """The node's own parameters that the pipeline needs (read once, validated)."""

    map_frame: str = "map"
    odom_frame: str = "odom"
    base_frame: str = "base_footprint"
    publish_map_to_odom: bool = True
    mode: str = MAPPING
    max_tilt: float = math.radians(5.0)     # rad: scans whose laser plane leans more are skipped
    max_odom_jump: float = 0.5              # m or rad between /odom messages reported as a jump

    def validate(self, slam: bool) -> "PipelineConfig":
        if self.mode not in MODES:
            raise ConfigError("parameter '~mode' must be mapping or localization, got {!r}".format(self.mode))
        if slam and not self.publish_map_to_odom:
            raise ConfigError("parameter '~publish_map_to_odom' must be true with SLAM: the correction is what "
                              "the node estimates")
        if not (0 < self.max_tilt <= math.pi / 2):
            raise ConfigError("parameter '~max_tilt' must lie in (0, pi/2] rad, got {!r}".format(self.max_tilt))
        for name in ("map_frame", "odom_frame", "base_frame"):
            if not getattr(self, name):
                raise ConfigError("parameter '~{}' must not be empty".format(name))
        return self

    @property
    def pose_frame(self) -> str:
        """The fixed frame the laser's poses are looked up in."""
        return self.odom_frame if self.publish_map_to_odom else self.map_frame


@dataclass
class ScanOutcome:
    """What became of one scan."""

    reason: Optional[str]                  # None: used; else why it was skipped
    pose: Optional[np.ndarray] = None      # the laser pose in the map frame at the scan's stamp
    odom_pose: Optional[np.ndarray] = None # the laser pose in the pose frame at the stamp
    loop_closed: bool = False
    keyframe: bool = False


class OdometryTracker:
    """The latest odometry and a short history (gating, the thesis's "latest odometry"),
    odometry jumps counted.  Thread-safe: the node feeds it from its /odom callback."""

    def __init__(self, max_jump: float):
        self.history = PoseHistory(max_age=10.0)
        self.max_jump = max_jump
        self.jumps = 0
        self._lock = threading.Lock()
        self._last: Optional[Tuple[float, Tuple[float, float, float]]] = None

    def add(self, stamp: float, pose, twist) -> Optional[Tuple[float, float, float]]:
        """A validated odometry sample; returns (distance, turn, dt) when it jumped."""
        jumped = None
        with self._lock:
            if self._last is not None:
                last_t, last = self._last
                jump = math.hypot(pose[0] - last[0], pose[1] - last[1])
                turn = abs(math.remainder(pose[2] - last[2], 2 * math.pi))
                if stamp >= last_t and (jump > self.max_jump or turn > self.max_jump):
                    self.jumps += 1
                    jumped = (jump, turn, stamp - last_t)
            self._last = (stamp, tuple(pose))
            self.history.append(stamp, pose, twist)
        return jumped

    def latest(self):
        with self._lock:
            return self.history.latest()

    def max_speeds(self, t0: float, t1: float):
        with self._lock:
            return self.history.max_speeds(t0, t1)


class ScanPipeline:
    """Scans → poses → the mapper (or the localizer) → what the node publishes.

    Thread safety: :meth:`process` runs in the node's worker; the node's publishers read
    under :attr:`lock`; :attr:`map_to_odom` is replaced as one tuple, so the tf thread
    reads it without the lock."""

    def __init__(self, session: MappingSession, config: PipelineConfig, lookup: Lookup,
                 odometry: Optional[OdometryTracker] = None, localizer=None):
        self.session = session
        self.mapping = session.config
        self.config = config.validate(session.slam)
        if config.mode == LOCALIZATION and localizer is None:
            raise ConfigError("localization needs a map to localize in (~map_file)")
        self.lookup = lookup
        self.odometry = odometry or OdometryTracker(config.max_odom_jump)
        self.localizer = localizer
        self.lock = threading.Lock()
        self.map_to_odom: Tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.pose: Optional[np.ndarray] = None                 # the latest laser pose in the map frame
        self.pose_covariance = np.diag([1e-4, 1e-4, 1e-4])
        self.changed_cells: set = set()                        # slots to re-send as markers
        self.markers_reset = False                             # every marker must be re-sent
        self._marker_ids: Dict[int, set] = {}                  # slot -> the marker ids sent for it
        self.map_dirty = True
        self.graph_version = -1
        self._grid_version = None
        self._static_offsets: Dict[Tuple[str, str], Tuple[float, float, float]] = {}
        self._offset_failures: Dict[Tuple[str, str], Tuple[float, str]] = {}
        self.skipped: Dict[str, int] = {}
        self.localized = 0
        self.last_processing = 0.0
        self.laser_frame: Optional[str] = None                 # the frame of the scans seen
        if session.slam:
            correction = session.mapper.estimator.map_to_odom
            if session.mapper.estimator._saved_map_to_odom is not None:
                correction = session.mapper.estimator._saved_map_to_odom
            self.map_to_odom = tuple(float(v) for v in correction)

    # ------------------------------------------------------------------ poses
    def laser_offset(self, scan_frame: str) -> Tuple[float, float, float]:
        """The laser's fixed pose in the base frame (looked up once, at any time).  A failed
        lookup is not tried again for ``OFFSET_RETRY`` seconds: callers fall back to the
        laser's own pose, and a missing base frame must not slow every scan by tf's wait."""
        key = (scan_frame, self.config.base_frame)
        if key not in self._static_offsets:
            failed = self._offset_failures.get(key)
            if failed is not None and time.monotonic() - failed[0] < OFFSET_RETRY:
                raise PoseOutOfRange(failed[1])
            try:
                x, y, yaw, _ = self.lookup(self.config.base_frame, scan_frame, 0.0)
            except (LookupError, PoseOutOfRange) as error:
                self._offset_failures[key] = (time.monotonic(), "no transform from {} to the base frame {}: {}".format(
                    scan_frame, self.config.base_frame, error))
                raise PoseOutOfRange(self._offset_failures[key][1]) from None
            self._static_offsets[key] = (x, y, yaw)
            self._offset_failures.pop(key, None)
        return self._static_offsets[key]

    def scan_poses(self, scan: ScanData) -> Tuple[np.ndarray, float]:
        """The laser pose per ray in the pose frame and the largest tilt."""
        if self.mapping.pose_source == "tf":
            return laser_poses.from_lookups(scan, self.lookup, self.config.pose_frame, self.mapping.deskew_window)
        latest = self.odometry.latest()
        if latest is None:
            raise PoseOutOfRange("no odometry received yet")
        return laser_poses.mounted(latest[1], self.laser_offset(scan.frame_id)), 0.0

    # ------------------------------------------------------------------ the pipeline
    def process(self, scan: ScanData) -> ScanOutcome:
        """One scan (already converted from its message).  Never raises for bad input: a
        scan that cannot be used is counted and its reason returned."""
        started = time.perf_counter()
        mapper = self.session.mapper
        try:
            validate_scan(scan)
        except ScanRejected as rejected:
            return self._skip(rejected.reason)
        self.laser_frame = scan.frame_id
        try:
            poses, tilt = self.scan_poses(scan)
        except (LookupError, PoseOutOfRange):
            return self._skip(NO_POSE)
        if tilt > self.config.max_tilt:
            return self._skip(TILTED)
        motion = None
        if self.mapping.gating != "none":
            last = scan.stamp + scan.time_increment * (len(scan.ranges) - 1)
            motion = self.odometry.max_speeds(scan.stamp, max(last, scan.stamp))
            if not all(math.isfinite(v) for v in motion):
                return self._skip(NO_POSE)
        odom_pose = np.asarray(poses if np.ndim(poses) == 1 else poses[0], dtype=float)
        if self.config.mode == LOCALIZATION:
            outcome = self._localize(scan, poses, odom_pose)
        else:
            with self.lock:
                reason = mapper.integrate(scan, poses, motion)
                if reason is not None:
                    self.skipped[reason] = self.skipped.get(reason, 0) + 1
                    return ScanOutcome(reason)
                outcome = ScanOutcome(None, np.array(mapper.last_pose, dtype=float), odom_pose)
                self.session.record_pose(outcome.pose)
                if self.session.slam:
                    estimate = mapper.last_estimate
                    outcome.keyframe, outcome.loop_closed = estimate.keyframe, estimate.loops_closed > 0
                    if estimate.match is not None and estimate.match.success:
                        self.pose_covariance = estimate.match.covariance
                    self.map_to_odom = tuple(float(v) for v in mapper.map_to_odom)
                self._note_map_changes()
                self.pose = outcome.pose
        self.last_processing = time.perf_counter() - started
        return outcome

    def _localize(self, scan: ScanData, poses, odom_pose: np.ndarray) -> ScanOutcome:
        localizer = self.localizer
        if localizer.pose is None:
            # Start from the saved map → odom correction (the odometry frame went on).
            localizer.set_pose(se2.compose(np.asarray(self.map_to_odom), odom_pose))
        points = deskewed_points(scan, poses)
        estimate = localizer.process(points, odom_pose)
        with self.lock:
            self.pose = estimate.pose
            self.pose_covariance = localizer.covariance
            correction = localizer.map_to_odom
            if correction is not None:
                self.map_to_odom = tuple(float(v) for v in correction)
            self.localized += 1
        reason = None if estimate.status == "tracking" else NOT_LOCALIZED
        if reason is not None:
            self.skipped[reason] = self.skipped.get(reason, 0) + 1
        return ScanOutcome(reason, estimate.pose, odom_pose)

    def _skip(self, reason: str) -> ScanOutcome:
        with self.lock:
            self.session.mapper.skip(reason)
            self.skipped[reason] = self.skipped.get(reason, 0) + 1
        return ScanOutcome(reason)

    def _note_map_changes(self) -> None:
        """Record which cells changed (for the markers) and whether the map was rebuilt
        (a loop closure moved keyframes: every marker is re-sent)."""
        mapper = self.session.mapper
        if self.session.slam:
            version = mapper.estimator.version
            if version == self._grid_version:
                return
            rebuilds = mapper.rebuilds
            grid = mapper.grid                         # brings the grid up to date
            first = self._grid_version is None
            self._grid_version = version
            if mapper.rebuilds != rebuilds or first:
                # A new grid (new slots): delete every marker, then send all of its cells.
                self.markers_reset = True
                grid.pop_changed()
                self.changed_cells = set(grid.parametrised_slots().tolist())
            else:
                self.changed_cells.update(grid.pop_changed().tolist())
        else:
            self.changed_cells.update(mapper.grid.pop_changed().tolist())
        self.map_dirty = True

    def marker_ids(self, slots: np.ndarray, cells, reset: bool = False) -> Tuple[np.ndarray, List[int]]:
        """(the marker id of each row of ``cells``, the ids sent before for ``slots`` that
        they no longer use - a cell that became mixed or whole - to delete).  ``cells``:
        the drawn ones among the changed ``slots``; ``reset``: every marker was deleted.
        A whole cell is marker 4·slot, its quarter q 4·slot + q."""
        if reset:
            self._marker_ids.clear()
        ids = 4 * np.asarray(cells.slots, dtype=np.int64) + np.maximum(cells.part, 0)
        now: Dict[int, set] = {}
        for slot, marker in zip(np.asarray(cells.slots).tolist(), ids.tolist()):
            now.setdefault(slot, set()).add(marker)
        stale: List[int] = []
        for slot in np.asarray(slots).tolist():
            sent = now.get(slot)
            stale.extend(sorted(self._marker_ids.pop(slot, set()) - (sent or set())))
            if sent:
                self._marker_ids[slot] = sent
        return ids, stale

    # ------------------------------------------------------------------ the user's pose
    def set_initial_pose(self, pose, covariance: Optional[np.ndarray] = None) -> None:
        """RViz's "2D Pose Estimate" (``~initialpose``): the base frame's pose (3,) in the
        map frame with its covariance (3, 3).  Localization restarts from it; SLAM
        continues the map from it (as after a reboot: the odometry restarted)."""
        pose = np.asarray(pose, dtype=float)
        offset = np.zeros(3)
        if self.laser_frame is not None:
            try:
                offset = np.asarray(self.laser_offset(self.laser_frame))
            except (LookupError, PoseOutOfRange):
                pass
        laser = se2.compose(pose, offset)
        valid = covariance is not None and covariance[0, 0] > 0 and covariance[2, 2] > 0
        with self.lock:
            if self.config.mode == LOCALIZATION:
                self.localizer.set_pose(laser, covariance if valid else None)
            elif self.session.slam:
                xy = math.sqrt(max(covariance[0, 0], covariance[1, 1])) if valid else 0.5
                yaw = math.sqrt(covariance[2, 2]) if valid else math.radians(15.0)
                self.session.mapper.estimator.relocalize(laser, xy, yaw)

    @property
    def mounting_problem(self) -> Optional[str]:
        """Why the laser's pose in the base frame is unknown (the outputs then give the
        laser's own pose), or None."""
        if self.laser_frame is None or (self.laser_frame, self.config.base_frame) in self._static_offsets:
            return None
        failed = self._offset_failures.get((self.laser_frame, self.config.base_frame))
        return failed[1] if failed else None

    # ------------------------------------------------------------------ for the publishers
    def robot_pose(self) -> Optional[np.ndarray]:
        """The base frame's pose in the map frame (the laser pose moved back by its mounting)."""
        if self.pose is None or self.laser_frame is None:
            return None if self.pose is None else self.pose.copy()
        try:
            offset = np.asarray(self.laser_offset(self.laser_frame))
        except (LookupError, PoseOutOfRange):
            return self.pose.copy()
        return se2.compose(self.pose, se2.inverse(offset))

    def robot_trajectory(self) -> Tuple[np.ndarray, np.ndarray]:
        """(stamps (S,), base-frame poses (S, 3) in the map frame) of every scan used (with
        SLAM: at the optimised keyframe poses)."""
        stamps, poses = self.session.mapper.trajectory()
        if len(poses) and self.laser_frame is not None:
            try:
                offset = np.asarray(self.laser_offset(self.laser_frame))
                poses = se2.compose(poses, se2.inverse(offset))
            except (LookupError, PoseOutOfRange):
                pass
        return stamps, poses

    def pose_graph(self) -> Optional[Tuple[np.ndarray, List[Tuple[int, int, str]]]]:
        """(keyframe poses (K, 3), [(i, j, kind)] of the active edges) with SLAM, else None
        (call under :attr:`lock`: the worker adds a keyframe's pose and then its edge)."""
        if not self.session.slam:
            return None
        graph = self.session.mapper.estimator.graph
        poses = graph.poses.copy()
        count = len(poses)
        return poses, [(e.i, e.j, e.kind) for e in list(graph.edges) if e.active and e.i < count and e.j < count]

    def statistics(self) -> Dict[str, object]:
        """Numbers for /diagnostics (call under :attr:`lock`)."""
        out = dict(self.session.statistics())
        out["scans_skipped"] = dict(self.skipped)
        out["processing_ms"] = round(1000.0 * self.last_processing, 3)
        if self.session.slam:
            out["slam"] = self.session.mapper.slam_statistics()
        if self.localizer is not None:
            loc = self.localizer
            out["localization"] = {"status": loc.status, "matched": loc.matched, "failed": loc.failed,
                                   "recoveries": loc.recoveries}
        return out
