"""A short, time-stamped history of 2D poses, interpolated at any instant inside it.

Used for the laser pose of every ray of a scan (from tf lookups or odometry), and by
``OdometryHandler`` for motion gating."""
from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np


class PoseOutOfRange(LookupError):
    """The requested time lies outside the history (older than kept, or not yet seen)."""


class PoseHistory:
    """Poses (x, y, yaw) and twists (v, ω) at increasing times, at most ``max_age`` s old.

    ``interpolate`` is linear in x, y and the unwrapped yaw; ``tolerance`` (s) allows
    asking slightly beyond the newest / before the oldest sample (held constant).
    """

    def __init__(self, max_age: float = 10.0, capacity: int = 4096):
        self.max_age = max_age
        self._t = np.empty(capacity)
        self._pose = np.empty((capacity, 3))
        self._twist = np.zeros((capacity, 2))
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def clear(self) -> None:
        self._n = 0

    def append(self, t: float, pose, twist=(0.0, 0.0)) -> None:
        """Add a sample; a time going backwards (a replayed bag, a reset clock) clears
        the history first."""
        if self._n and t < self._t[self._n - 1]:
            self.clear()
        if self._n and t == self._t[self._n - 1]:
            self._n -= 1  # same instant: keep the newer sample
        if self._n == len(self._t):
            self._compact(t)
        x, y, yaw = pose
        if self._n:
            # Unwrap yaw against the previous sample so that interpolation is short.
            prev = self._pose[self._n - 1, 2]
            yaw = prev + math.remainder(yaw - prev, 2 * math.pi)
        self._t[self._n] = t
        self._pose[self._n] = (x, y, yaw)
        self._twist[self._n] = twist
        self._n += 1

    def _compact(self, now: float) -> None:
        keep = self._t[:self._n] >= now - self.max_age
        if keep.all():  # everything is young: grow
            self._t = np.concatenate([self._t, np.empty_like(self._t)])
            self._pose = np.concatenate([self._pose, np.empty_like(self._pose)])
            self._twist = np.concatenate([self._twist, np.zeros_like(self._twist)])
            return
        count = int(keep.sum())
        self._t[:count] = self._t[:self._n][keep]
        self._pose[:count] = self._pose[:self._n][keep]
        self._twist[:count] = self._twist[:self._n][keep]
        self._n = count

    @property
    def times(self) -> np.ndarray:
        return self._t[:self._n]

    def latest(self) -> Optional[Tuple[float, np.ndarray, np.ndarray]]:
        """(t, pose (3,), twist (2,)) of the newest sample, yaw wrapped; None if empty."""
        if not self._n:
            return None
        pose = self._pose[self._n - 1].copy()
        pose[2] = math.remainder(pose[2], 2 * math.pi)
        return float(self._t[self._n - 1]), pose, self._twist[self._n - 1].copy()

    def wait_until(self, t: float) -> bool:
        """Whether a sample at or after ``t`` is here.  A recording's history is complete,
        so nothing is waited for; the node's live odometry (``OdometryTracker``) waits for
        the sample to arrive, so that both answer alike."""
        return bool(self._n) and self._t[self._n - 1] >= t

    def at_or_before(self, t: float) -> np.ndarray:
        """The pose (3,) of the newest sample at or before ``t`` (the latest odometry at
        that time), yaw wrapped; raises :class:`PoseOutOfRange` if none is that old."""
        if not self._n:
            raise PoseOutOfRange("no pose received yet")
        index = int(np.searchsorted(self._t[:self._n], t, side="right")) - 1
        if index < 0:
            raise PoseOutOfRange("poses are known from {:.3f} s, asked for the latest at {:.3f} s".format(
                self._t[0], t))
        pose = self._pose[index].copy()
        pose[2] = math.remainder(pose[2], 2 * math.pi)
        return pose

    def interpolate(self, times, tolerance: float = 0.0) -> np.ndarray:
        """(len(times), 3) poses at ``times``, yaw wrapped to [-π, π].  Raises
        :class:`PoseOutOfRange` if a time is outside the history by more than ``tolerance``."""
        times = np.atleast_1d(np.asarray(times, dtype=float))
        if not self._n:
            raise PoseOutOfRange("no pose received yet")
        t = self._t[:self._n]
        if times.min() < t[0] - tolerance or times.max() > t[-1] + tolerance:
            raise PoseOutOfRange("poses are known from {:.3f} to {:.3f} s, asked for {:.3f}..{:.3f} s".format(
                t[0], t[-1], times.min(), times.max()))
        p = self._pose[:self._n]
        out = np.column_stack([np.interp(times, t, p[:, 0]), np.interp(times, t, p[:, 1]),
                               np.interp(times, t, p[:, 2])])
        out[:, 2] = np.remainder(out[:, 2] + math.pi, 2 * math.pi) - math.pi
        return out

    def max_speeds(self, t0: float, t1: float) -> Tuple[float, float]:
        """Largest |v| (m/s) and |ω| (rad/s) over the samples in [t0, t1] and the one
        just before t0 (which holds at t0); (inf, inf) when nothing covers the window."""
        if not self._n:
            return math.inf, math.inf
        t = self._t[:self._n]
        first = max(0, int(np.searchsorted(t, t0, side="right")) - 1)
        last = int(np.searchsorted(t, t1, side="right"))
        if last <= first:
            return math.inf, math.inf
        tw = np.abs(self._twist[first:last])
        return float(tw[:, 0].max()), float(tw[:, 1].max())
