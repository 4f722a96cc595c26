"""The mapping pipeline without ROS: scan → points → cells, with motion gating, the
laser pose per ray, statistics, and the presets of ``config/presets``.

The ``data_handle`` node, ``build_map`` and the in-process experiments all feed scans
through :class:`Mapper`; only where the poses come from differs.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np
import yaml

from .resources import package_root
from .errors import ConfigError
from .ndt import NDTConfig, NDTGrid
from .scan import NO_VALID_RANGES, ScanData, ScanRejected, scan_points, validate_scan
from .slam.estimator import SlamConfig
from .validation import BAD_POSE, MAX_CELLS, poses_finite

PACKAGE_ROOT = package_root()
PRESETS_DIR = os.path.join(PACKAGE_ROOT, "config", "presets")
DEFAULT_PRESET = "default"
POSE_SOURCES = ("tf", "odom")
GATINGS = ("none", "no_rotation", "stationary_only")

# Reasons a scan is not used, besides those of ndt2d_mapping.scan.
ROTATING = "rotating"
MOVING = "moving"
NO_POSE = "no_pose"
MAP_FULL = "map_full"     # the map reached max_cells: scans are no longer added
QUEUE_FULL = "queue_full"  # the node's mapper was behind: the oldest queued scan was dropped


@dataclass(frozen=True)
class MappingConfig:
    """Everything that decides how a map is built (the NDT cells plus the pipeline)."""

    ndt: NDTConfig = field(default_factory=NDTConfig)
    # SLAM off unless a preset turns scan_matching on: the poses given are trusted.
    slam: SlamConfig = field(default_factory=lambda: SlamConfig(scan_matching=False))
    pose_source: str = "tf"               # tf: pose per ray at its time; odom: the latest odometry
    gating: str = "none"                  # none | no_rotation | stationary_only
    gating_linear_speed: float = 0.01     # m/s; slower counts as standing still
    gating_angular_speed: float = 0.02    # rad/s; slower counts as not rotating
    ellipse_sigma: float = 3.0            # k: ellipses are drawn with semi-axes k·σ
    max_range: float = math.inf           # m; longer ranges are not used (inf: all valid ones)
    deskew_window: float = 0.0            # s; > 0: a sweep's motion from odometry smoothed over it (laser_poses)
    preset: str = DEFAULT_PRESET          # the preset this came from (for map files)

    def validate(self) -> "MappingConfig":
        self.ndt.validate()
        self.slam.validate()
        if self.slam.scan_matching and self.ndt.cell_update != "exact":
            raise ConfigError("parameter 'scan_matching: true' rebuilds the map from keyframes at their corrected "
                              "poses, which needs 'cell_update: exact' (got {!r}); the thesis's update rules trust the "
                              "poses they are given".format(self.ndt.cell_update))
        if self.pose_source not in POSE_SOURCES:
            raise ConfigError("parameter 'pose_source' must be one of {}, got {!r}".format(
                ", ".join(POSE_SOURCES), self.pose_source))
        if self.gating not in GATINGS:
            raise ConfigError("parameter 'gating' must be one of {}, got {!r}".format(", ".join(GATINGS), self.gating))
        for name in ("gating_linear_speed", "gating_angular_speed", "ellipse_sigma", "max_range"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or math.isnan(value):
                raise ConfigError("parameter {!r} must be a positive number, got {!r}".format(name, value))
        value = self.deskew_window
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (value == 0 or 0.2 <= value <= 2.0):
            raise ConfigError("parameter 'deskew_window' must be 0 (off) or 0.2 to 2 s (a fit needs the odometry "
                              "0.1 s either side of the sweep), got {!r}".format(value))
        return self


_NDT_KEYS = {f.name for f in fields(NDTConfig)}
_SLAM_KEYS = {f.name for f in fields(SlamConfig)}
_PIPELINE_KEYS = {f.name for f in fields(MappingConfig)} - {"ndt", "slam"}
MAPPING_KEYS = frozenset(_NDT_KEYS | _SLAM_KEYS | _PIPELINE_KEYS)


def mapping_config_from_dict(values: Mapping[str, Any], base: Optional[MappingConfig] = None) -> MappingConfig:
    """A :class:`MappingConfig` from flat keys (those of NDTConfig, SlamConfig and
    MappingConfig), over ``base`` (default: the built-in defaults).  Unknown keys are an
    error."""
    base = base or MappingConfig()
    unknown = set(values) - MAPPING_KEYS
    if unknown:
        raise ConfigError("unknown mapping parameter(s): {} (known: {})".format(
            ", ".join(sorted(unknown)), ", ".join(sorted(MAPPING_KEYS))))
    groups: Dict[str, Dict[str, Any]] = {"ndt": {}, "slam": {}, "pipeline": {}}
    for key, value in values.items():
        group = "ndt" if key in _NDT_KEYS else "slam" if key in _SLAM_KEYS else "pipeline"
        default = getattr(base.ndt if group == "ndt" else base.slam if group == "slam" else base, key)
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(default, float) and isinstance(value, str) and value.strip().lower() in ("inf", ".inf"):
            value = math.inf
        if isinstance(default, tuple):
            if not isinstance(value, (list, tuple)):
                raise ConfigError("parameter {!r} must be a list, got {!r}".format(key, value))
            value = tuple(float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value)
        groups[group][key] = value
    config = replace(base, ndt=replace(base.ndt, **groups["ndt"]), slam=replace(base.slam, **groups["slam"]),
                     **groups["pipeline"])
    return config.validate()


def available_presets() -> Dict[str, str]:
    """Preset name → file, from config/presets."""
    if not os.path.isdir(PRESETS_DIR):
        return {}
    return {os.path.splitext(f)[0]: os.path.join(PRESETS_DIR, f)
            for f in sorted(os.listdir(PRESETS_DIR)) if f.endswith(".yaml")}


def load_preset(name_or_path: str, overrides: Optional[Mapping[str, Any]] = None) -> MappingConfig:
    """A preset by name (``config/presets/<name>.yaml``) or path, with ``overrides``."""
    presets = available_presets()
    path = presets.get(name_or_path, name_or_path)
    if not os.path.isfile(path):
        raise ConfigError("unknown preset {!r}: give one of {} or the path of a preset YAML".format(
            name_or_path, ", ".join(presets) or "(none found)"))
    try:
        with open(path) as stream:
            values = yaml.safe_load(stream) or {}
    except yaml.YAMLError as exc:
        raise ConfigError("{}: not valid YAML: {}".format(path, exc)) from None
    if not isinstance(values, dict):
        raise ConfigError("{}: a preset is a mapping of parameters".format(path))
    values = dict(values)
    values.setdefault("preset", os.path.splitext(os.path.basename(path))[0])
    try:
        config = mapping_config_from_dict(values)
    except ConfigError as exc:
        raise ConfigError("{}: {}".format(path, exc)) from None
    return mapping_config_from_dict(dict(overrides or {}), base=config) if overrides else config


def config_as_dict(config: MappingConfig) -> Dict[str, Any]:
    """Flat dict of a MappingConfig (the keys of a preset file)."""
    flat = asdict(config.ndt)
    flat.update({k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config.slam).items()})
    flat.update({k: v for k, v in asdict(config).items() if k not in ("ndt", "slam")})
    return flat


@dataclass
class MapStatistics:
    """What happened to the scans and points so far."""

    scans_received: int = 0
    scans_used: int = 0
    scans_skipped: Dict[str, int] = field(default_factory=dict)
    points_used: int = 0
    points_refused: int = 0
    processing_time: float = 0.0      # s spent in Mapper.integrate
    last_processing_time: float = 0.0

    def skip(self, reason: str) -> None:
        self.scans_skipped[reason] = self.scans_skipped.get(reason, 0) + 1


class MapperBase:
    """What every mapper shares: the statistics, the scans it skips and why, and the
    checks a scan passes first (one home for them)."""

    def __init__(self, config: MappingConfig):
        self.config = config.validate()
        self.stats = MapStatistics()
        self.last_pose: Optional[np.ndarray] = None     # laser pose at the last used scan's stamp

    def skip(self, reason: str) -> str:
        """Count a scan skipped before it reached :meth:`integrate` (e.g. no pose)."""
        self.stats.scans_received += 1
        self.stats.skip(reason)
        return reason

    def _intake(self, scan: ScanData, poses, full: bool):
        """The scan's usable-beam mask (N,), or the reason (str) to skip it, counted: a scan
        that fails :func:`~ndt2d_mapping.scan.validate_scan`, poses that are not finite or
        lie beyond ``max_extent`` (``bad_pose``; None: no poses, for SLAM without
        odometry), a ``full`` map (``map_full``), no range within ``max_range``."""
        self.stats.scans_received += 1
        try:
            valid = validate_scan(scan)
        except ScanRejected as rejected:
            self.stats.skip(rejected.reason)
            return rejected.reason
        if poses is not None and not poses_finite(poses, self.config.ndt.max_extent):
            self.stats.skip(BAD_POSE)
            return BAD_POSE
        if full:
            self.stats.skip(MAP_FULL)
            return MAP_FULL
        if self.config.max_range != math.inf:
            valid &= np.asarray(scan.ranges, dtype=float) <= self.config.max_range
            if not valid.any():   # every usable range is beyond max_range: nothing to map
                self.stats.skip(NO_VALID_RANGES)
                return NO_VALID_RANGES
        return valid

    def _used(self, started: float, points: int) -> None:
        """Count a scan used: its points, the time since ``started``."""
        self.stats.scans_used += 1
        self.stats.points_used += points
        elapsed = time.perf_counter() - started
        self.stats.processing_time += elapsed
        self.stats.last_processing_time = elapsed


class Mapper(MapperBase):
    """The ``Robot`` pipeline's core: gate a scan on the robot's motion, turn it into
    points with the given laser poses and bin them into the NDT grid."""

    def __init__(self, config: MappingConfig, grid: Optional[NDTGrid] = None, max_cells: int = MAX_CELLS):
        """``max_cells``: once the map has that many cells, further scans are skipped
        (counted as ``map_full``): memory stays bounded whatever the points."""
        super().__init__(config)
        self.grid = grid if grid is not None else NDTGrid(config.ndt)
        self.max_cells = max_cells
        self._stamps: List[float] = []
        self._poses: List[np.ndarray] = []

    def trajectory(self) -> Tuple[np.ndarray, np.ndarray]:
        """(stamps (S,), laser poses (S, 3)) at the stamp of every scan used."""
        return np.array(self._stamps), np.array(self._poses).reshape(-1, 3)

    def gate(self, max_linear: float, max_angular: float) -> Optional[str]:
        """Reason to skip a scan taken while the robot moved at up to ``max_linear`` m/s
        and ``max_angular`` rad/s, or None to use it."""
        cfg = self.config
        if cfg.gating == "none":
            return None
        if max_angular > cfg.gating_angular_speed:
            return ROTATING
        if cfg.gating == "stationary_only" and max_linear > cfg.gating_linear_speed:
            return MOVING
        return None

    def integrate(self, scan: ScanData, poses, motion: Optional[Tuple[float, float]] = None) -> Optional[str]:
        """Add one scan.  ``poses``: the laser pose (3,) or one per beam (N, 3) in the map
        frame; ``motion``: (max |v|, max |ω|) during the scan, for gating.  Returns None
        when the scan was used, else the reason it was skipped (also counted): a scan that
        fails :func:`~ndt2d_mapping.scan.validate_scan`, poses that are not finite or lie
        beyond ``max_extent`` (``bad_pose``), a full map (``map_full``)."""
        started = time.perf_counter()
        if motion is not None:
            reason = self.gate(*motion)
            if reason is not None:
                return self.skip(reason)
        valid = self._intake(scan, poses, len(self.grid) >= self.max_cells)
        if isinstance(valid, str):
            return valid
        points, _ = scan_points(scan, poses, valid)
        refused_before = self.grid.points_refused
        taken = self.grid.add_points(points)
        self.stats.points_refused += self.grid.points_refused - refused_before
        self.grid.update()
        self.last_pose = np.array(poses if np.ndim(poses) == 1 else poses[0], dtype=float)
        self._stamps.append(float(scan.stamp))
        self._poses.append(self.last_pose)
        self._used(started, taken)
        return None
