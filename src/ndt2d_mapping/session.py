"""A mapping session without ROS: a :class:`Mapper` plus what the tools around it need
(the robot's path, saving the map file + PNG + map_server export, a summary).

Used by the ``data_handle`` node, ``build_map`` and the in-process experiments, so all
three write the same files and report the same numbers.
"""
from __future__ import annotations

import os
from typing import Any, Dict, List, Optional

import numpy as np

from .errors import MapFileError
from .mapfile import LoadedMap, load_map, save_map
from .mapping import MappingConfig
from .occupancy import map_bounds, occupancy_grid_size, raster_bounds, render_occupancy, write_map_server
from .slam.estimator import SlamEstimator
from .slam.mapper import SlamMapper, make_mapper
from .validation import MAX_PATH_POINTS, MAX_RASTER_PIXELS, poses_finite


class MappingSession:
    """Build one map: feed scans to :attr:`mapper`, record poses with :meth:`record_pose`."""

    def __init__(self, config: MappingConfig, frame_id: str = "odom", loaded: Optional[LoadedMap] = None):
        self.config = config
        self.frame_id = frame_id
        if config.slam.scan_matching and loaded is not None:
            if loaded.slam_state is None:
                raise MapFileError("{}: the map has no keyframes (built by a preset that trusts its poses, or by an "
                                   "older version): SLAM cannot continue it; continue it with preset known_poses, or "
                                   "start a new map".format(loaded.source or "the map"))
            self.mapper = SlamMapper(config, SlamEstimator.from_state(config.slam, loaded.slam_state))
        else:
            self.mapper = make_mapper(config, loaded.grid if loaded is not None else None)
        self._loaded_path = np.asarray(loaded.trajectory, dtype=float).reshape(-1, 3) if loaded is not None else \
            np.zeros((0, 3))
        self._path: List[tuple] = []
        self._slam_path = (None, np.zeros((0, 3)))   # (trajectory length, thinned path) cache
        self.pose: Optional[tuple] = None
        self.loaded_from: Optional[str] = None
        self.save_notes: List[str] = []     # what the last save had to do (a cropped export)

    @classmethod
    def continue_from(cls, path: str, config: MappingConfig, frame_id: str = "odom") -> "MappingSession":
        """Continue the map saved in ``path`` (same cell_size and cell_update required)."""
        loaded = load_map(path, expect=config)
        session = cls(config, loaded.frame_id or frame_id, loaded)
        session._path = [tuple(p) for p in loaded.trajectory]
        session.loaded_from = path
        return session

    @property
    def grid(self):
        return self.mapper.grid

    def record_pose(self, pose, min_step: float = 0.05) -> None:
        """Remember the robot's path (x, y, yaw), a point every ``min_step`` m.  A pose
        that is not finite is ignored; beyond MAX_PATH_POINTS the path is thinned to
        every other point (memory and the map file stay bounded)."""
        if not poses_finite(pose):
            return
        self.pose = tuple(float(v) for v in pose)
        if not self._path or np.hypot(pose[0] - self._path[-1][0], pose[1] - self._path[-1][1]) >= min_step:
            self._path.append(self.pose)
            if len(self._path) > MAX_PATH_POINTS:
                self._path = self._path[::2]

    @property
    def slam(self) -> bool:
        return isinstance(self.mapper, SlamMapper)

    @property
    def path(self) -> np.ndarray:
        """(P, 3) recorded poses, a point every 5 cm and the latest pose last (with SLAM:
        the corrected trajectory)."""
        if self.slam:
            stamps, poses = self.mapper.trajectory()
            key = (len(stamps), self.mapper.estimator.version)
            if self._slam_path[0] != key:
                self._slam_path = (key, np.vstack([self._loaded_path, thin_path(poses, 0.05)]))
            return self._slam_path[1]
        points = list(self._path)
        if self.pose is not None and (not points or points[-1] != self.pose):
            points.append(self.pose)
        return np.array(points, dtype=float).reshape(-1, 3)

    def statistics(self) -> Dict[str, Any]:
        stats = self.mapper.stats
        grid = self.grid
        cells = grid.parameters()
        bounds = map_bounds(cells, self.config.ellipse_sigma)
        occupancy_bytes = 0
        if bounds is not None:
            width, height = occupancy_grid_size(bounds, 0.05)
            occupancy_bytes = width * height
        out = {
            "cells": len(grid),
            "cells_drawn": len(cells),
            "points": grid.points_seen,
            "scans_received": stats.scans_received,
            "scans_used": stats.scans_used,
            "scans_skipped": dict(stats.scans_skipped),
            "points_refused": stats.points_refused,
            "map_bytes": grid.nbytes(),
            "occupancy_grid_bytes_0.05m": occupancy_bytes,
            "mean_processing_ms": 1000.0 * stats.processing_time / stats.scans_used if stats.scans_used else 0.0,
        }
        if bounds is not None:
            out["extent_m"] = [round(bounds[2] - bounds[0], 2), round(bounds[3] - bounds[1], 2)]
        if self.slam:
            slam = self.mapper.estimator.stats
            out["slam"] = {"keyframes": slam.keyframes, "keyframe_bytes": self.mapper.estimator.keyframes.nbytes,
                           "scans_matched": slam.matched, "scans_predicted": slam.predicted,
                           "failed_matches": sum(slam.failed.values()), "degenerate": slam.degenerate,
                           "loops_closed": slam.loops_closed, "loops_removed": slam.loops_removed}
        return out

    def save(self, path: str, png: bool = True, occupancy: bool = True, title: Optional[str] = None,
             truth=None, force: bool = False) -> Dict[str, str]:
        """Write the map file (checked and atomically: it must load back, and an empty
        map does not replace one with cells unless ``force``), then its PNG and a
        map_server export beside it (at most MAX_RASTER_PIXELS pixels: cropped to the
        robot's path, with a note in :attr:`save_notes`, when the points spread further).

        Returns {"map": …, "png": …, "occupancy_yaml": …, "occupancy_pgm": …}.  Raises
        :class:`~ndt2d_mapping.errors.WriteRefused` (nothing written) or OSError."""
        base = os.path.splitext(path)[0]
        written = {"map": path}
        stats = self.statistics()
        self.save_notes: List[str] = []
        save_map(path, self.grid, self.config, self.frame_id, stats, self.path, force=force,
                 slam_state=self.mapper.estimator.state() if self.slam else None)
        cells = self.grid.parameters()
        if png:
            from .viz import save_map_png

            path_xy = self.path[:, :2] if len(self.path) else None
            pose = self.path[-1] if len(self.path) else None
            subtitle = "preset {}: {} cells, {} points, {} scans used".format(
                self.config.preset, stats["cells_drawn"], stats["points"], stats["scans_used"])
            save_map_png(base + ".png", cells, self.config.ellipse_sigma, pose, path_xy,
                         title=title or os.path.basename(base), subtitle=subtitle, truth=truth)
            written["png"] = base + ".png"
        if occupancy and len(cells):
            path_xy = self.path[:, :2] if len(self.path) else None
            bounds, note = raster_bounds(cells, 0.05, self.config.ellipse_sigma, MAX_RASTER_PIXELS, path_xy)
            if note:
                self.save_notes.append("map_server export: " + note)
            grid = render_occupancy(cells, 0.05, self.config.ellipse_sigma, bounds)
            written["occupancy_pgm"] = write_map_server(grid, base + "_occupancy.yaml")
            written["occupancy_yaml"] = base + "_occupancy.yaml"
        return written

    def summary(self) -> str:
        """A few lines for the terminal: cells, points, scans, bytes against an occupancy grid."""
        s = self.statistics()
        skipped = ", ".join("{} {}".format(v, k) for k, v in sorted(s["scans_skipped"].items())) or "none"
        lines = [
            "cells: {} ({} drawn), points: {}, scans used: {} of {} (skipped: {})".format(
                s["cells"], s["cells_drawn"], s["points"], s["scans_used"], s["scans_received"], skipped),
        ]
        if s["occupancy_grid_bytes_0.05m"]:
            ratio = s["occupancy_grid_bytes_0.05m"] / max(1, s["map_bytes"])
            lines.append("map: {:,} bytes in memory; a 0.05 m occupancy grid of the same {} m x {} m: {:,} bytes "
                         "({:.1f}x more)".format(s["map_bytes"], s["extent_m"][0], s["extent_m"][1],
                                                 s["occupancy_grid_bytes_0.05m"], ratio))
        if s["points_refused"]:
            lines.append("points refused beyond max_extent: {}".format(s["points_refused"]))
        return "\n".join(lines)


def thin_path(poses: np.ndarray, min_step: float) -> np.ndarray:
    """(P, 3) of ``poses`` (N, 3): the first, then each one ``min_step`` m or more from the
    last one kept, and the last."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    if len(poses) < 3:
        return poses.copy()
    kept = [0]
    x, y = poses[0, 0], poses[0, 1]
    step2 = min_step * min_step
    for i, (px, py) in enumerate(poses[:, :2].tolist()):
        if (px - x) ** 2 + (py - y) ** 2 >= step2:
            kept.append(i)
            x, y = px, py
    if kept[-1] != len(poses) - 1:
        kept.append(len(poses) - 1)
    return poses[kept]
