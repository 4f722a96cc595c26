"""Known poses (the thesis's ``Robot`` core): a scan's points, at the laser poses given,
binned into the NDT grid."""
from __future__ import annotations

import time
from typing import Tuple

import numpy as np

from ..frontend import Outcome
from ..ndt import NDTGrid
from ..reasons import Reason
from ..scan import scan_points
from ..validation import MAX_CELLS
from .base import Backend


class KnownPosesBackend(Backend):
    """The poses given are the truth; the map stops growing at ``max_cells`` (map_full)."""

    max_cells = MAX_CELLS

    def __init__(self, settings, loaded=None):
        super().__init__(settings)
        self.grid = loaded.grid if loaded is not None else NDTGrid(settings.cells)
        self._stamps = []
        self._poses = []

    @property
    def full(self) -> bool:
        return len(self.grid) >= self.max_cells

    def add(self, scan, poses, valid):
        started = time.perf_counter()
        self.counters.received += 1
        if self.full:
            return Outcome(self.counters.skip(Reason.MAP_FULL))
        points, _ = scan_points(scan, poses, valid)
        refused = self.grid.points_refused
        taken = self.grid.add_points(points)
        self.counters.points_refused += self.grid.points_refused - refused
        self.grid.update()
        pose = np.array(poses if np.ndim(poses) == 1 else poses[0], dtype=float)
        self._stamps.append(float(scan.stamp))
        self._poses.append(pose)
        self.counters.use(taken, time.perf_counter() - started)
        return Outcome(None, pose.copy(), pose.copy())

    def trajectory(self) -> Tuple[np.ndarray, np.ndarray]:
        return np.array(self._stamps), np.array(self._poses).reshape(-1, 3)
