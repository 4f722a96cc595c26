"""A short, time-stamped history of 2D poses, interpolated at any instant inside it.

Used for the laser pose of every ray of a scan (from tf lookups or odometry), and by
``OdometryHandler`` for motion gating."""
from __future__ import annotations

import math
import threading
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


class OdometryTracker:
    """The latest odometry and a short history (gating, the thesis's "latest odometry"),
    odometry jumps counted.  Thread-safe: the /odom callback adds, the worker reads.
    ``wait`` (s of wall time): how long :meth:`wait_until` waits for a sample."""

    def __init__(self, max_jump: float, wait: float = 0.0):
        self.history = PoseHistory(max_age=10.0)
        self.max_jump = max_jump
        self.wait = wait
        self.jumps = 0
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._samples = 0             # added so far
        self._quiet = False           # a whole wait passed without a sample
        self._last = None

    def add(self, stamp: float, pose, twist):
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
            self._samples += 1
            self._quiet = False
            self._arrived.notify_all()
        return jumped

    def wait_until(self, t: float) -> bool:
        """Wait (at most ``wait`` s) for a sample at or after ``t``; whether one is here.
        /odom and the scan come on connections of their own, and a scan's own odometry
        may arrive after it: gating and the latest odometry then see what a recording
        holds.  Odometry that stayed quiet for a whole wait is not waited for again
        until its next sample (a robot without /odom pays one wait, not one a scan)."""
        with self._arrived:
            if self._quiet or self.wait <= 0:
                return self.history.wait_until(t)
            before = self._samples
            covered = self._arrived.wait_for(lambda: self.history.wait_until(t), self.wait)
            if not covered and self._samples == before:
                self._quiet = True
            return covered

    def __len__(self) -> int:
        with self._lock:
            return len(self.history)

    def at_or_before(self, t: float):
        with self._lock:
            return self.history.at_or_before(t)

    def max_speeds(self, t0: float, t1: float):
        with self._lock:
            return self.history.max_speeds(t0, t1)
