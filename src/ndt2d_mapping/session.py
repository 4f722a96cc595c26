"""A mapping session without ROS: the one front end, its back end, and what the tools
around them need (the robot's path, saving the map file + PNG + map_server export, the
statistics and a summary).

The ``data_handle`` node, ``build_map``, the in-process experiments and the benchmark all
feed scans through :meth:`Session.process`, so all of them map alike, write the same
files and report the same numbers.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from .backends import Backend, make_backend
from .frontend import FrontEnd, Outcome
from .laser_poses import PoseSource
from .mapfile import LoadedMap, load_map, save_map
from .nodes.config import LOCALIZATION, MAPPING
from .ndt import CellArrays
from .occupancy import (FreeSpace, OccupancyGrid, map_bounds, occupancy_grid_size, raster_bounds, render_map,
                        write_map_server)
from .presets import Settings
from .reasons import Reason, ScanCounters, merged
from .validation import MAX_RASTER_PIXELS

FREE_SPACE_RESOLUTION = 0.05     # m: the free-space layer's pixels (the map_server export's)


@dataclass
class MapSnapshot:
    """What a raster of the map needs, taken under the node's lock (:meth:`Session.snapshot`)
    and rendered outside it (:meth:`Session.occupancy`)."""

    cells: CellArrays
    path: np.ndarray                                               # (P, 3) the laser's path, map frame
    keyframes: Optional[Tuple[np.ndarray, Sequence[np.ndarray]]]   # see Session.keyframe_scans


class Session:
    """Build one map (or localize in one): :meth:`process` each scan with its pose source."""

    def __init__(self, settings: Settings, frame_id: str = "odom", loaded: Optional[LoadedMap] = None,
                 mode: str = MAPPING, lock=None):
        """``lock``: held while the back end works on a scan (the node's, shared with its
        publishers), not while the pose source waits."""
        self.settings = settings.validate()
        self.frame_id = frame_id
        self.mode = mode
        self.backend: Backend = make_backend(settings, mode, loaded)
        self.frontend = FrontEnd(settings.frontend, self.backend, settings.cells.max_extent, lock)
        self.counters = ScanCounters()        # scans skipped before the front end (the node's queue)
        self._loaded_path = np.asarray(loaded.trajectory, dtype=float).reshape(-1, 3) \
            if loaded is not None and mode == MAPPING else np.zeros((0, 3))
        self._path_cache = (None, np.zeros((0, 3)))
        self.loaded_from: Optional[str] = loaded.source if loaded is not None else None
        self.save_notes: List[str] = []      # what the last save had to do (a cropped export)
        self.last: Optional[Outcome] = None
        # Free space from the rays: the keyframes' (SLAM; a localized-in map's), else the
        # scans' own at the keyframes' spacing (known poses: the poses never change).
        self.free_space = FreeSpace(FREE_SPACE_RESOLUTION, MAX_RASTER_PIXELS)
        self._loaded_keyframes = None
        if mode == LOCALIZATION and loaded is not None and loaded.slam_state is not None:
            state = loaded.slam_state
            ends = np.cumsum(np.asarray(state["point_counts"], dtype=np.int64))
            self._loaded_keyframes = (np.asarray(state["poses"], dtype=float).reshape(-1, 3),
                                      np.split(np.asarray(state["points"], dtype=float).reshape(-1, 2), ends[:-1]))
        self._last_ray_pose: Optional[np.ndarray] = None

    @classmethod
    def open(cls, settings: Settings, map_file: str = "", mode: str = MAPPING, frame_id: str = "odom",
             lock=None) -> "Session":
        """A new map, or the one in ``map_file`` continued (mode mapping: same cell_size
        and cell_update required) or localized in (mode localization)."""
        if not map_file:
            return cls(settings, frame_id, None, mode, lock)
        loaded = load_map(map_file, expect=settings if mode == MAPPING else None)
        if mode == LOCALIZATION:
            return cls(settings, frame_id, loaded, mode, lock)
        return cls(settings, loaded.frame_id or frame_id, loaded, mode, lock)

    # ------------------------------------------------------------------ scans
    def process(self, scan, source: Optional[PoseSource]) -> Outcome:
        """One scan through the front end and the back end."""
        self.last = self.frontend.process(scan, source)
        if self.last.reason is None and self.last.pose is not None and self.mode == MAPPING and \
                getattr(self.backend, "estimator", None) is None:
            self._remember_rays(scan, self.last.pose)
        return self.last

    def _remember_rays(self, scan, pose: np.ndarray) -> None:
        """Known poses: the rays of a scan used, at the keyframes' spacing, into the free
        space (traced at once: poses that never change need no memory of them)."""
        last, spacing = self._last_ray_pose, self.settings.keyframes
        if last is not None and math.hypot(pose[0] - last[0], pose[1] - last[1]) < spacing.distance and \
                abs(math.remainder(pose[2] - last[2], 2 * math.pi)) < spacing.angle:
            return
        ranges = np.asarray(scan.ranges, dtype=float)
        angles = scan.angle_min + scan.angle_increment * np.arange(len(ranges))
        range_max = scan.range_max if not math.isnan(scan.range_max) else math.inf
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(ranges) & (ranges >= scan.range_min) & (ranges < range_max) & \
                (ranges <= self.settings.frontend.max_range)
        points = np.column_stack([ranges[valid] * np.cos(angles[valid]), ranges[valid] * np.sin(angles[valid])])
        self.free_space.add(pose, points)
        self._last_ray_pose = np.array(pose, dtype=float)

    def skip(self, reason) -> None:
        """Count a scan that never reached the front end (dropped from the node's queue)."""
        self.counters.received += 1
        self.counters.skip(reason)

    # ------------------------------------------------------------------ the map
    @property
    def grid(self):
        """The NDT grid as of the last :meth:`update_map` (SLAM) or scan."""
        return self.backend.grid

    def update_map(self) -> None:
        """Bring the map up to the latest estimate (SLAM: rebuilt at the keyframe poses)."""
        self.backend.update_map()

    def map_version(self):
        """Changes whenever the map or the poses may have: scans used, keyframe poses."""
        return self.backend.counters.used, self.backend.revision

    def keyframe_scans(self) -> Optional[Tuple[np.ndarray, Sequence[np.ndarray]]]:
        """(poses (K, 3) the laser in the map frame, [points (M_k, 2) in keyframe k's own
        frame]) of the map's keyframes - the running SLAM's, or those of the map localized
        in - or None (known poses).  The arrays are the keyframes' own: do not change them."""
        estimator = getattr(self.backend, "estimator", None)
        if estimator is not None:
            frames = estimator.keyframes.frames
            poses = np.array(estimator.keyframe_poses, dtype=float).reshape(-1, 3)
            count = min(len(frames), len(poses))
            return poses[:count], [frame.points for frame in frames[:count]]
        return self._loaded_keyframes

    def snapshot(self) -> MapSnapshot:
        """The map brought up to date and what a raster of it needs (the caller holds the
        node's lock, if any)."""
        self.update_map()
        return MapSnapshot(self.grid.parameters(), self.path, self.keyframe_scans())

    def occupancy(self, resolution: float = 0.05, max_pixels: int = MAX_RASTER_PIXELS,
                  snapshot: Optional[MapSnapshot] = None) -> Tuple[Optional[OccupancyGrid], Optional[str]]:
        """(the map as an occupancy grid - occupied inside the cells' ellipses and where a
        ray ended, free where one crossed, unknown elsewhere - or None for an empty map, a
        note when the raster was cropped to ``max_pixels``).  Needs no lock when given a
        ``snapshot`` (the free space has its own): the node renders /map outside its lock."""
        snapshot = snapshot if snapshot is not None else self.snapshot()
        if snapshot.keyframes is not None:
            self.free_space.update(*snapshot.keyframes)
        cells = snapshot.cells
        if not len(cells):
            return None, None
        sigma = self.settings.cells.ellipse_sigma
        path_xy = snapshot.path[:, :2] if len(snapshot.path) else None
        bounds, note = raster_bounds(cells, resolution, sigma, max_pixels, path_xy)
        return render_map(cells, resolution, sigma, bounds, self.free_space), note

    @property
    def path(self) -> np.ndarray:
        """(P, 3) the laser's path in the map frame (a point every 5 cm, the latest pose
        last; with SLAM at the optimised poses), after a loaded map's own path."""
        stamps, poses = self.backend.trajectory()
        key = (len(stamps), getattr(getattr(self.backend, "estimator", None), "version", None))
        if self._path_cache[0] != key:
            self._path_cache = (key, np.vstack([self._loaded_path, thin_path(poses, 0.05)]))
        return self._path_cache[1]

    # ------------------------------------------------------------------ numbers
    def statistics(self) -> Dict[str, Any]:
        """Cells, points, scans (received, used, skipped by reason), bytes, and the back
        end's own numbers."""
        front, back = self.frontend.counters, self.backend.counters
        grid = self.grid
        cells = grid.parameters()
        bounds = map_bounds(cells, self.settings.cells.ellipse_sigma)
        occupancy_bytes = 0
        if bounds is not None:
            width, height = occupancy_grid_size(bounds, 0.05)
            occupancy_bytes = width * height
        out = {
            "cells": len(grid),
            "cells_drawn": len(cells),
            "points": grid.points_seen,
            "scans_received": front.received + self.counters.received,
            "scans_used": back.used,
            "scans_skipped": merged(self.counters.skipped, front.skipped, back.skipped),
            "points_refused": back.points_refused,
            "map_bytes": grid.nbytes(),
            "occupancy_grid_bytes_0.05m": occupancy_bytes,
            "mean_processing_ms": 1000.0 * back.processing_time / back.used if back.used else 0.0,
        }
        if bounds is not None:
            out["extent_m"] = [round(bounds[2] - bounds[0], 2), round(bounds[3] - bounds[1], 2)]
        extra = self.backend.statistics()
        if "slam" in extra:
            slam = extra["slam"]
            out["slam"] = {"keyframes": slam["keyframes"], "keyframe_bytes": slam["keyframe_bytes"],
                           "scans_matched": slam["matched"], "scans_predicted": slam["predicted"],
                           "failed_matches": sum(slam["failed"].values()), "degenerate": slam["degenerate"],
                           "failed_by_reason": dict(slam["failed"]),
                           "loops_closed": slam["loops_closed"], "loops_removed": slam["loops_removed"],
                           "loops_inconsistent": slam["loops_inconsistent"], "graph_errors": slam["graph_errors"],
                           "closures_dropped": slam["closures_dropped"]}
        if "localization" in extra:
            out["localization"] = extra["localization"]
        return out

    def summary(self) -> str:
        """A few lines for the terminal: cells, points, scans, bytes, SLAM."""
        s = self.statistics()
        skipped = ", ".join("{} {}".format(v, k) for k, v in sorted(s["scans_skipped"].items())) or "none"
        lines = ["cells: {} ({} drawn), points: {}, scans used: {} of {} (skipped: {})".format(
            s["cells"], s["cells_drawn"], s["points"], s["scans_used"], s["scans_received"], skipped)]
        if s["occupancy_grid_bytes_0.05m"]:
            ratio = s["occupancy_grid_bytes_0.05m"] / max(1, s["map_bytes"])
            lines.append("map: {:,} bytes in memory; a 0.05 m occupancy grid of the same {} m x {} m: {:,} bytes "
                         "({:.1f}x more)".format(s["map_bytes"], s["extent_m"][0], s["extent_m"][1],
                                                 s["occupancy_grid_bytes_0.05m"], ratio))
        if s["points_refused"]:
            lines.append("points refused beyond max_extent: {}".format(s["points_refused"]))
        slam = s.get("slam")
        if slam:
            lines.append("SLAM: {} keyframes, {} scans matched, {} failed matches, {} degenerate, {} loop closures "
                         "kept ({} removed)".format(slam["keyframes"], slam["scans_matched"], slam["failed_matches"],
                                                   slam["degenerate"], slam["loops_closed"], slam["loops_removed"]))
            if slam["graph_errors"]:
                lines.append("SLAM: {} optimisations GTSAM could not do (the edge weakened, mapping went on{})".format(
                    slam["graph_errors"], "; {} loop closures dropped to solve it".format(slam["closures_dropped"])
                    if slam["closures_dropped"] else ""))
        return "\n".join(lines)

    # ------------------------------------------------------------------ files
    def save(self, path: str, png: bool = True, occupancy: bool = True, title: Optional[str] = None,
             truth=None, force: bool = False) -> Dict[str, str]:
        """Write the map file (checked and atomically: it must load back, and an empty
        map does not replace one with cells unless ``force``), then its PNG and a
        map_server export beside it (at most MAX_RASTER_PIXELS pixels: cropped to the
        robot's path, with a note in :attr:`save_notes`, when the points spread further).

        Returns {"map": …, "png": …, "occupancy_yaml": …, "occupancy_pgm": …}.  Raises
        :class:`~ndt2d_mapping.errors.WriteRefused` (nothing written) or OSError."""
        self.update_map()
        base = os.path.splitext(path)[0]
        written = {"map": path}
        stats = self.statistics()
        self.save_notes = []
        path_poses = self.path
        save_map(path, self.grid, self.settings, self.frame_id, stats, path_poses, force=force,
                 slam_state=self.backend.state())
        cells = self.grid.parameters()
        sigma = self.settings.cells.ellipse_sigma
        if png:
            from .viz import save_map_png

            path_xy = path_poses[:, :2] if len(path_poses) else None
            pose = path_poses[-1] if len(path_poses) else None
            subtitle = "preset {}: {} cells, {} points, {} scans used".format(
                self.settings.preset, stats["cells_drawn"], stats["points"], stats["scans_used"])
            save_map_png(base + ".png", cells, sigma, pose, path_xy, title=title or os.path.basename(base),
                         subtitle=subtitle, truth=truth)
            written["png"] = base + ".png"
        if occupancy and len(cells):
            grid, note = self.occupancy(0.05, MAX_RASTER_PIXELS, MapSnapshot(cells, path_poses, self.keyframe_scans()))
            if note:
                self.save_notes.append("map_server export: " + note)
            written["occupancy_pgm"] = write_map_server(grid, base + "_occupancy.yaml")
            written["occupancy_yaml"] = base + "_occupancy.yaml"
        return written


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


__all__ = ["Session", "thin_path", "Reason"]
