"""Following a route of waypoints (no rospy): turn in place towards the next waypoint,
drive straight to it, optionally stop to scan.  The ``drive_route`` node and the
in-process experiments both use :class:`RouteFollower`, so they drive the same way.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np
import yaml

from .resources import package_path
from .errors import ConfigError

ROUTES_DIR = package_path("config", "routes")


@dataclass(frozen=True)
class RouteConfig:
    linear_speed: float = 0.4          # m/s while driving a segment
    angular_speed: float = 0.8         # rad/s while turning at a waypoint
    goal_tolerance: float = 0.10       # m: a waypoint is reached within this distance
    heading_tolerance: float = 0.05    # rad: turning ends when the heading error is below this
    stop_and_scan: bool = False        # stop at each waypoint (and every scan_spacing m)
    stop_duration: float = 1.5         # s standing still at each stop
    scan_spacing: float = 1.0          # m between stops along a segment (stop_and_scan only; 0: waypoints only)

    def validate(self) -> "RouteConfig":
        for name in ("linear_speed", "angular_speed", "goal_tolerance", "heading_tolerance", "stop_duration"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or not math.isfinite(value):
                raise ConfigError("parameter {!r} must be a positive number, got {!r}".format(name, value))
        if not (self.scan_spacing >= 0 and math.isfinite(self.scan_spacing)):
            raise ConfigError("parameter 'scan_spacing' must be >= 0, got {!r}".format(self.scan_spacing))
        return self


def load_route(name_or_path: str) -> Tuple[str, np.ndarray]:
    """(world name, (W, 2) waypoints) of ``config/routes/<name>.yaml`` or a route YAML path."""
    path = name_or_path if os.path.isfile(name_or_path) else os.path.join(ROUTES_DIR, name_or_path + ".yaml")
    if not os.path.isfile(path):
        known = sorted(os.path.splitext(f)[0] for f in os.listdir(ROUTES_DIR)) if os.path.isdir(ROUTES_DIR) else []
        raise ConfigError("unknown route {!r}: give one of {} or a route YAML path".format(name_or_path, ", ".join(known)))
    try:
        with open(path) as stream:
            doc = yaml.safe_load(stream) or {}
    except yaml.YAMLError as exc:
        raise ConfigError("{}: not valid YAML: {}".format(path, exc)) from None
    points = doc.get("waypoints") if isinstance(doc, dict) else None
    if not isinstance(points, list) or len(points) < 1:
        raise ConfigError("{}: 'waypoints' must be a list of [x, y]".format(path))
    try:
        waypoints = np.array([[float(p[0]), float(p[1])] for p in points])
    except (TypeError, ValueError, IndexError):
        raise ConfigError("{}: every waypoint must be [x, y] in metres".format(path)) from None
    if not np.isfinite(waypoints).all():
        raise ConfigError("{}: waypoints must be finite".format(path))
    return str(doc.get("world", "")), waypoints


def densify_stops(waypoints: np.ndarray, spacing: float) -> List[Tuple[np.ndarray, bool]]:
    """Targets (point, is_waypoint): the waypoints with extra stops every ``spacing`` m."""
    targets = [(waypoints[0], True)]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        length = float(np.hypot(*(b - a)))
        count = int(length // spacing) if spacing > 0 else 0
        for i in range(1, count + 1):
            if length - i * spacing > spacing / 3:
                targets.append((a + (b - a) * (i * spacing / length), False))
        targets.append((b, True))
    return targets


def route_length(waypoints: np.ndarray) -> float:
    return float(np.hypot(*np.diff(waypoints, axis=0).T).sum()) if len(waypoints) > 1 else 0.0


class RouteFollower:
    """Give (v, ω) commands that take the robot through the waypoints.

    Call :meth:`command` with the time (s) and the robot's pose (x, y, yaw) in the
    waypoints' frame, at the control rate; :attr:`done` once the last one is reached.
    """

    TURN, DRIVE, STOP = "turn", "drive", "stop"

    def __init__(self, waypoints: Sequence[Sequence[float]], config: RouteConfig = RouteConfig()):
        self.config = config.validate()
        waypoints = np.asarray(waypoints, dtype=float).reshape(-1, 2)
        if config.stop_and_scan:
            self.targets = densify_stops(waypoints, config.scan_spacing)
        else:
            self.targets = [(p, True) for p in waypoints]
        self.index = 0
        self.state = self.TURN
        self.stop_until = None
        self.done = False
        self.stops = 0

    @property
    def progress(self) -> float:
        """Share of the targets reached, 0 to 1."""
        return 1.0 if self.done else min(1.0, self.index / max(1, len(self.targets)))

    @property
    def target(self) -> Optional[np.ndarray]:
        return None if self.done else self.targets[self.index][0]

    def _advance(self, t: float) -> None:
        if self.config.stop_and_scan:
            self.state = self.STOP
            self.stop_until = t + self.config.stop_duration
            self.stops += 1
        else:
            self._next()

    def _next(self) -> None:
        self.index += 1
        self.state = self.TURN
        if self.index >= len(self.targets):
            self.done = True

    def command(self, t: float, pose: Sequence[float]) -> Tuple[float, float]:
        cfg = self.config
        if self.done:
            return 0.0, 0.0
        if self.state == self.STOP:
            if t < self.stop_until:
                return 0.0, 0.0
            self._next()
            if self.done:
                return 0.0, 0.0
        x, y, yaw = pose
        tx, ty = self.targets[self.index][0]
        dx, dy = tx - x, ty - y
        distance = math.hypot(dx, dy)
        if distance < cfg.goal_tolerance:
            self._advance(t)
            return 0.0, 0.0
        error = math.remainder(math.atan2(dy, dx) - yaw, 2 * math.pi)
        if self.state == self.DRIVE and distance < 0.3 and abs(error) > math.pi / 2:
            self._advance(t)  # rolled just past it: as good as reached
            return 0.0, 0.0
        if self.state == self.TURN:
            if abs(error) < cfg.heading_tolerance:
                self.state = self.DRIVE
            else:
                # Slow down over the last 0.3 rad so that the turn ends without overshoot.
                w = math.copysign(min(cfg.angular_speed, max(0.15, cfg.angular_speed * abs(error) / 0.3)), error)
                return 0.0, w
        if abs(error) > 0.5 and distance > 0.3:
            self.state = self.TURN
            return 0.0, 0.0
        v = min(cfg.linear_speed, max(0.08, 0.8 * distance))
        w = max(-0.3, min(0.3, 1.5 * error))
        if distance < 0.3:
            w = 0.0  # close to the goal the bearing swings; just roll onto it
        return v, w


class PoseDrivenControl:
    """Runs a follower (``command(t, pose)``, ``done``) from pose messages, in their own
    time: :meth:`on_pose` with each pose's stamp (s, sim time) gives a command for the
    first pose ``start_delay`` s after the first one and then for every pose at least
    1/``rate`` s after the previous command, else None.

    Driven by the poses rather than by a timer, a controller in another process keeps up
    with a simulation that runs many times faster than real time: each command is
    computed from the newest pose as soon as it arrives, and no /clock wake-ups are
    needed in between."""

    def __init__(self, follower, rate: float = 20.0, start_delay: float = 1.0):
        if not (rate > 0 and math.isfinite(rate)):
            raise ConfigError("parameter 'rate' must be a positive number, got {!r}".format(rate))
        if not (start_delay >= 0 and math.isfinite(start_delay)):
            raise ConfigError("parameter 'start_delay' must be >= 0, got {!r}".format(start_delay))
        self.follower = follower
        self.period = 1.0 / rate
        self.start_delay = start_delay
        self.first_stamp: Optional[float] = None
        self.next_stamp: Optional[float] = None
        self.commands = 0

    @property
    def done(self) -> bool:
        return self.follower.done

    def on_pose(self, stamp: float, pose: Sequence[float]) -> Optional[Tuple[float, float]]:
        if self.first_stamp is None:
            self.first_stamp = stamp
            self.next_stamp = stamp + self.start_delay
        if self.follower.done or stamp + 1e-9 < self.next_stamp:
            return None
        # On the schedule, so that the commands keep the rate; slots a late pose missed are skipped.
        self.next_stamp += self.period
        if self.next_stamp <= stamp:
            self.next_stamp = stamp + self.period
        self.commands += 1
        return self.follower.command(stamp, pose)
