"""The user's pose (``/initialpose``) between the node's callback and its mapping worker.

Every number is bounded before it reaches a back end: the pose within max_extent (one
3 km away made a keyframe no map file could hold, and every save failed), its stamp
within the time tf and the scan queue cover.  At most one message a second is taken (a
flood of them made every scan a keyframe: each one relocalizes); the others are counted,
not obeyed.  A pose taken waits for the scan its stamp belongs to - the first one stamped
at or after it (less half a scan period) - so a mapper that lags behind its queue does
not give it to an older scan; a stamp of 0 means "now": the next scan.  No rospy.
"""
from __future__ import annotations

import math
import threading
from typing import Dict, Optional, Tuple

import numpy as np

from .errors import InputRejected
from .validation import check_stamp_window, poses_finite

MIN_INTERVAL = 1.0          # s (wall clock) between two poses taken
MAX_AGE = 30.0              # s a pose's stamp may lie behind the clock (tf's cache; the queue holds 5 s)
MAX_AHEAD = 10.0            # s ... and ahead of it
REFUSED, FLOODED = "refused", "flooded"


class InitialPoseGate:
    """Takes, bounds and holds the latest user pose until the worker applies it."""

    def __init__(self, max_extent: float, min_interval: float = MIN_INTERVAL):
        self.max_extent = max_extent
        self.min_interval = min_interval
        self.received = 0
        self.applied = 0
        self.refused = 0            # not finite, beyond max_extent, in the wrong frame, a stamp no scan has
        self.flooded = 0            # more than one a min_interval: counted, not obeyed
        self.replaced = 0           # taken, then replaced by a newer one before a scan came
        self._pending: Optional[Tuple[float, np.ndarray, Optional[np.ndarray]]] = None
        self._last_taken: Optional[float] = None
        self._lock = threading.Lock()

    def refuse(self) -> None:
        """Count a message refused before :meth:`offer` (e.g. in the wrong frame)."""
        with self._lock:
            self.received += 1
            self.refused += 1

    def offer(self, stamp: float, pose, covariance, clock: float, wall: float) -> Optional[Tuple[str, str]]:
        """A pose (3,) in the map frame at ``stamp`` (s; 0: now) with its covariance (3, 3)
        or None; ``clock`` the node's clock (s; 0: a simulated clock not started), ``wall``
        a monotonic wall time (s).  Returns None (taken: it waits for :meth:`due`) or
        (kind, why) when it was not taken, kind ``refused`` or ``flooded``."""
        pose = np.asarray(pose, dtype=float).reshape(3)
        with self._lock:
            self.received += 1
            if not poses_finite(pose, self.max_extent):
                self.refused += 1
                return REFUSED, "the pose ({:.4g}, {:.4g}) lies beyond max_extent ({:g} m) or is not finite".format(
                    pose[0], pose[1], self.max_extent)
            if not (math.isfinite(stamp) and stamp >= 0):
                self.refused += 1
                return REFUSED, "its stamp {!r} is not a time".format(stamp)
            if stamp > 0:
                try:
                    check_stamp_window(stamp, stamp, clock, MAX_AGE, MAX_AHEAD)
                except InputRejected as rejected:
                    self.refused += 1
                    return REFUSED, "its {} (no scan is stamped then)".format(rejected)
            if self._last_taken is not None and wall - self._last_taken < self.min_interval:
                self.flooded += 1
                return FLOODED, "more than one a second ({} ignored so far)".format(self.flooded)
            if self._pending is not None:
                self.replaced += 1
            self._last_taken = wall
            self._pending = (float(stamp), pose.copy(), None if covariance is None else np.array(covariance, dtype=float))
            return None

    def due(self, scan_stamp: float, half_period: float = 0.05):
        """The pose waiting for the scan stamped ``scan_stamp`` (s), as (stamp, pose,
        covariance), or None: it is this scan's when it was stamped 0 or at most
        ``half_period`` s after the scan (the scan nearest to it, or the first after it)."""
        with self._lock:
            pending = self._pending
            if pending is None or (pending[0] > 0 and scan_stamp < pending[0] - half_period):
                return None
            self._pending = None
            self.applied += 1
            return pending

    @property
    def pending(self) -> bool:
        with self._lock:
            return self._pending is not None

    def counters(self) -> Dict[str, int]:
        """For the node's diagnostics (``initial_poses/...``)."""
        with self._lock:
            return {"received": self.received, "applied": self.applied, "refused": self.refused,
                    "flooded": self.flooded, "replaced": self.replaced}
