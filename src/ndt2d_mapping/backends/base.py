"""The interface every back end offers the front end, the session and the node."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..reasons import ScanCounters


@dataclass
class MapChanges:
    """Cells to re-send since the last :meth:`Backend.take_changes`: ``reset`` means the
    grid was rebuilt (its slots are new: every drawn cell is in ``slots``)."""

    reset: bool
    slots: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))


class Backend:
    """What a used scan does.  Subclasses set :attr:`grid` (an NDTGrid, as of the last
    :meth:`update_map`) and implement :meth:`add`."""

    needs_poses = True            # False: scans without odometry are welcome (laser-only SLAM)
    adds_to_map = True            # False: nothing to save (localization)

    def __init__(self, settings):
        self.settings = settings
        self.counters = ScanCounters()
        self.grid = None
        self._reset_pending = True
        self._changed: set = set()

    # ------------------------------------------------------------------ scans
    def add(self, scan, poses: Optional[np.ndarray], valid: np.ndarray):
        """Use one scan that passed the front end: ``poses`` the laser pose (3,) or per
        ray (N, 3) in the odometry frame (None: no odometry), ``valid`` its usable beams.
        Returns a :class:`~ndt2d_mapping.frontend.Outcome`."""
        raise NotImplementedError

    # ------------------------------------------------------------------ the map
    def update_map(self) -> None:
        """Bring :attr:`grid` up to the latest estimate (SLAM: the keyframes' poses);
        the cells this changes are kept for :meth:`take_changes`."""
        self._collect()

    def take_changes(self) -> MapChanges:
        """The map brought up to date, and the cells changed since the last call (all
        drawn ones when the grid was rebuilt: ``reset``).  One consumer (the markers)."""
        self.update_map()
        reset, self._reset_pending = self._reset_pending, False
        if reset:
            self._changed.clear()
            return MapChanges(True, self.grid.parametrised_slots())
        slots = np.array(sorted(self._changed), dtype=np.int64)
        self._changed.clear()
        return MapChanges(False, slots)

    def _collect(self) -> None:
        self._changed.update(self.grid.pop_changed().tolist())

    # ------------------------------------------------------------------ estimates
    def trajectory(self) -> Tuple[np.ndarray, np.ndarray]:
        """(stamps (S,), laser poses (S, 3) in the map frame) of every scan used."""
        raise NotImplementedError

    @property
    def map_to_odom(self) -> np.ndarray:
        """The correction (3,): map pose = map_to_odom ⊕ odometry pose."""
        return np.zeros(3)

    @property
    def covariance(self) -> np.ndarray:
        """(3, 3) of the latest pose (the laser's, map frame)."""
        return np.diag([1e-4, 1e-4, 1e-4])

    def set_pose(self, laser_pose: np.ndarray, covariance: Optional[np.ndarray]) -> Optional[str]:
        """The user's pose for the laser (``/initialpose``); returns why it is ignored, or None."""
        return "the poses are given (backend known_poses): an initial pose changes nothing"

    def pose_graph(self) -> Optional[Tuple[np.ndarray, List[Tuple[int, int, str]]]]:
        """(keyframe poses (K, 3), [(i, j, kind)] of the active edges), or None."""
        return None

    def state(self) -> Optional[Dict[str, object]]:
        """What a map file needs beyond the cells to continue this map (keyframes, pose
        graph), or None."""
        return None

    def statistics(self) -> Dict[str, object]:
        """The back end's own numbers (SLAM, localization), for diagnostics and summaries."""
        return {}

    @property
    def revision(self) -> int:
        """Changes whenever earlier poses changed (SLAM: an optimisation)."""
        return 0

    @property
    def full(self) -> bool:
        """The map holds what a map file can: further scans are skipped (map_full)."""
        return False
