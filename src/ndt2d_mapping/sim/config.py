"""Typed, validated configuration of the simulator; defaults live here only.

``config/simulator.yaml`` documents every key; the node reads the parameters once into
:class:`SimulatorConfig` via :func:`simulator_config_from_dict`, which names the
parameter at fault in any error.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Dict, Mapping, Tuple

from ..errors import ConfigError
from ..odometry_noise import ALIASES, DEFAULT_WHEEL_SEPARATION, LEVELS, resolve_level


@dataclass(frozen=True)
class LaserConfig:
    """A spinning 2D laser scanner (defaults: the thesis's Hokuyo in Gazebo)."""

    beams: int = 720                    # rays per revolution, evenly spaced over 360°
    rate: float = 10.0                  # revolutions per second, Hz
    range_min: float = 0.10             # m; rays start here, outside the robot's body
    range_max: float = 30.0             # m
    range_resolution: float = 0.01      # m; ranges are rounded to multiples of this
    range_noise_stddev: float = 0.01    # m; Gaussian noise added before rounding
    rolling_scan: bool = True           # each ray cast at its own moment of the sweep
    angle_min: float = -math.pi         # rad; direction of the first ray (laser frame)
    ray_threads: int = 1                # threads PyBullet casts the rays with (0: all cores)


@dataclass(frozen=True)
class DriveConfig:
    """The differential drive controller (like Gazebo's diff drive plugin)."""

    max_linear_speed: float = 1.0             # m/s; |cmd_vel.linear.x| is clamped to it
    max_angular_speed: float = 2.0            # rad/s; |cmd_vel.angular.z| is clamped to it
    max_linear_acceleration: float = 1.0      # m/s²
    max_angular_acceleration: float = 3.0     # rad/s²
    wheel_torque: float = 5.0                 # N·m, torque limit of each wheel motor
    cmd_timeout: float = 0.5                  # s without /cmd_vel after which the robot stops


@dataclass(frozen=True)
class OdometryNoise:
    """Wheel odometry errors; all zero with ``ideal_odometry``.  A named level
    (``odometry_level``) sets them from ``ndt2d_mapping.odometry_noise.LEVELS``, the
    package's one vocabulary (:func:`level_noise`).

    ``wheel_slip_stddev``: random error of each wheel's travel, m per √m travelled
    (a random walk: after s metres the error's std dev is wheel_slip_stddev·√s).
    ``yaw_drift``: systematic heading error, rad per metre travelled (positive =
    counter-clockwise).
    ``scale_error``: the wheel radius the odometry assumes, relative to the true one,
    minus 1 (both wheels): +0.015 reports 1.5 % more distance than driven.
    ``radius_mismatch``: the right wheel's assumed radius relative to the left's, minus 1:
    a systematic turn of radius_mismatch / wheel separation rad per metre (0.005 with
    the 0.34 m axle: 0.84°/m counter-clockwise).
    """

    wheel_slip_stddev: float = 0.002
    yaw_drift: float = 0.0005
    scale_error: float = 0.0
    radius_mismatch: float = 0.0


def level_noise(name: str, wheel_separation: float = DEFAULT_WHEEL_SEPARATION) -> OdometryNoise:
    """The wheel noise of odometry level ``name`` (none, low, moderate, bad, or the aliases
    ideal, realistic) on a robot whose wheels are ``wheel_separation`` m apart:
    ``OdometryDrift.wheel_noise`` (scale error = the level's distance scale error, radius
    mismatch = its yaw drift × separation, per-wheel slip = √2 × its translation spread)."""
    try:
        drift = resolve_level(name)
    except ValueError as error:
        raise ConfigError("parameter 'odometry_level': {}".format(error)) from None
    return OdometryNoise(**drift.wheel_noise(wheel_separation))


# The odometry levels of `odometry_level` (sim.launch odometry_noise:=...) on the default
# robot (0.34 m axle), by name and alias; the numbers live in odometry_noise.LEVELS.
# moderate (formerly realistic) is what wheel odometry on a real floor does: 1.5 % of
# distance systematic from the wheel radius, 3 mm/√m of random slip per wheel, and a
# systematic yaw drift of 0.84°/m (a 0.5 % difference between the wheels); bad is about
# three times that (5 %, 2.5°/m, 1 cm/√m).
ODOMETRY_LEVELS = {name: level_noise(name) for name in tuple(LEVELS) + tuple(ALIASES)}


GUI_CAMERAS = ("follow", "top", "free")


@dataclass(frozen=True)
class GuiConfig:
    """PyBullet's window (``gui: true``): what it shows and where its camera looks."""

    camera: str = "follow"              # follow: behind the robot | top: the whole world from above | free: the mouse's
    follow_distance: float = 3.5        # m from the camera to the robot (follow)
    follow_pitch: float = -0.95         # rad, the camera's look down from the horizontal (follow; -pi/2 straight down)
    show_laser: bool = True             # the laser's hits as red points and some of its rays dotted
    laser_lines: int = 48               # rays per scan drawn (dotted, to the hit; 0: the hits only)
    refresh_rate: float = 20.0          # Hz of wall time at which the camera and the laser drawing follow


@dataclass(frozen=True)
class SimulatorConfig:
    physics_rate: float = 240.0               # Hz, physics steps per simulated second
    odom_rate: float = 50.0                   # Hz, /odom, tf, /joint_states and drive control
    clock_rate: float = 50.0                  # Hz of sim time at which /clock is published
    real_time_factor: float = 1.0             # 1 real time, N times faster, 0 as fast as possible
    ideal_odometry: bool = False              # True: no added odometry noise (encoders still integrate)
    odometry_source: str = "encoders"         # encoders | world (the true pose, as Gazebo's odometrySource world)
    seed: int = 0                             # random seed of laser and odometry noise
    gui: bool = False                         # PyBullet's window instead of DIRECT mode
    gui_view: GuiConfig = field(default_factory=GuiConfig)  # the window's camera and drawing
    spawn: Tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y (m), yaw (rad) in the world
    map_wall_height: float = 1.0              # m, walls extruded from map_server images
    laser: LaserConfig = field(default_factory=LaserConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    odometry_noise: OdometryNoise = field(default_factory=OdometryNoise)
    odometry_level: str = ""                  # none | low | moderate | bad (ideal, realistic: aliases); empty: odometry_noise

    def __post_init__(self):
        # The former names are aliases: a config says which level it runs by its new name.
        if self.odometry_level in ALIASES:
            object.__setattr__(self, "odometry_level", ALIASES[self.odometry_level])

    @property
    def effective_noise(self) -> OdometryNoise:
        """The odometry noise on the default robot (:meth:`noise_for` the one simulated)."""
        return self.noise_for(DEFAULT_WHEEL_SEPARATION)

    def noise_for(self, wheel_separation: float) -> OdometryNoise:
        """The odometry noise to simulate on a robot whose wheels are ``wheel_separation``
        m apart: none with ideal odometry or the true pose; the level's; else odometry_noise."""
        if self.ideal_odometry or self.odometry_source == "world":
            return OdometryNoise(0.0, 0.0, 0.0, 0.0)
        return level_noise(self.odometry_level, wheel_separation) if self.odometry_level else self.odometry_noise


def _check(name: str, value: Any, kind: type, minimum: float = None, exclusive: bool = False,
           maximum: float = None) -> Any:
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError("parameter {!r} must be a string, got {!r}".format(name, value))
        return value
    if kind is bool:
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        if not isinstance(value, bool):
            raise ConfigError("parameter {!r} must be true or false, got {!r}".format(name, value))
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ConfigError("parameter {!r} must be an integer, got {!r}".format(name, value))
    else:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError("parameter {!r} must be a number, got {!r}".format(name, value))
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError("parameter {!r} must be finite, got {!r}".format(name, value))
    if minimum is not None and (value <= minimum if exclusive else value < minimum):
        raise ConfigError("parameter {!r} must be {} {}, got {!r}".format(
            name, ">" if exclusive else ">=", minimum, value))
    if maximum is not None and value > maximum:
        raise ConfigError("parameter {!r} must be <= {}, got {!r}".format(name, maximum, value))
    return value


def _section(cls, values: Mapping[str, Any], prefix: str, limits: Dict[str, tuple]):
    known = {f.name: f for f in fields(cls)}
    unknown = set(values) - set(known)
    if unknown:
        raise ConfigError("unknown parameter(s) {} (known: {})".format(
            ", ".join(sorted(prefix + u for u in unknown)), ", ".join(sorted(prefix + k for k in known))))
    kwargs = {}
    for name, value in values.items():
        default = getattr(cls(), name)
        kind = type(default)
        lo, excl, hi = limits.get(name, (None, False, None))
        kwargs[name] = _check(prefix + name, value, kind, lo, excl, hi)
    return replace(cls(), **kwargs)


_LASER_LIMITS = {
    "beams": (3, False, 100000), "rate": (0.0, True, 1000.0), "range_min": (0.0, False, None),
    "range_max": (0.0, True, None), "range_resolution": (0.0, False, None),
    "range_noise_stddev": (0.0, False, None), "ray_threads": (0, False, 64),
}
_DRIVE_LIMITS = {name: (0.0, True, None) for name in (
    "max_linear_speed", "max_angular_speed", "max_linear_acceleration", "max_angular_acceleration",
    "wheel_torque", "cmd_timeout")}
_NOISE_LIMITS = {"wheel_slip_stddev": (0.0, False, None), "yaw_drift": (None, False, None),
                 "scale_error": (-0.5, False, 0.5), "radius_mismatch": (-0.5, False, 0.5)}
_GUI_LIMITS = {"follow_distance": (0.0, True, None), "follow_pitch": (-1.5708, False, 0.0),
               "laser_lines": (0, False, 100000), "refresh_rate": (0.0, True, None)}
_TOP_LIMITS = {"physics_rate": (0.0, True, 10000.0), "odom_rate": (0.0, True, None),
               "clock_rate": (0.0, True, None), "real_time_factor": (0.0, False, None),
               "map_wall_height": (0.0, True, None)}


def simulator_config_from_dict(values: Mapping[str, Any]) -> SimulatorConfig:
    """Build and validate a :class:`SimulatorConfig` from a nested mapping
    (``laser:``, ``drive:``, ``odometry_noise:`` sections, the rest top level)."""
    values = dict(values)
    sections = {}
    for key, cls, limits in (("laser", LaserConfig, _LASER_LIMITS), ("drive", DriveConfig, _DRIVE_LIMITS),
                             ("odometry_noise", OdometryNoise, _NOISE_LIMITS), ("gui_view", GuiConfig, _GUI_LIMITS)):
        section = values.pop(key, {}) or {}
        if not isinstance(section, Mapping):
            raise ConfigError("parameter {!r} must be a mapping, got {!r}".format(key, section))
        sections[key] = _section(cls, section, key + "/", limits)
    spawn = values.pop("spawn", None)
    config = _section(SimulatorConfig, {k: v for k, v in values.items()}, "", _TOP_LIMITS) if values else SimulatorConfig()
    if spawn is not None:
        if not (isinstance(spawn, (list, tuple)) and len(spawn) == 3):
            raise ConfigError("parameter 'spawn' must be [x, y, yaw], got {!r}".format(spawn))
        spawn = tuple(_check("spawn", v, float) for v in spawn)
        config = replace(config, spawn=spawn)
    config = replace(config, **sections)
    laser = config.laser
    if config.odometry_level not in ("",) + tuple(LEVELS):
        raise ConfigError("parameter 'odometry_level' must be one of {} (aliases: {}; or empty for odometry_noise/*), "
                          "got {!r}".format(", ".join(LEVELS), ", ".join("{} = {}".format(a, c) for a, c in ALIASES.items()),
                                            config.odometry_level))
    if config.odometry_source not in ("encoders", "world"):
        raise ConfigError("parameter 'odometry_source' must be 'encoders' or 'world', got {!r}".format(
            config.odometry_source))
    if laser.range_max <= laser.range_min:
        raise ConfigError("parameter 'laser/range_max' ({}) must exceed 'laser/range_min' ({})".format(
            laser.range_max, laser.range_min))
    if config.gui_view.camera not in GUI_CAMERAS:
        raise ConfigError("parameter 'gui_view/camera' must be one of {}, got {!r}".format(
            ", ".join(GUI_CAMERAS), config.gui_view.camera))
    if config.odom_rate > config.physics_rate:
        raise ConfigError("parameter 'odom_rate' ({}) must not exceed 'physics_rate' ({})".format(
            config.odom_rate, config.physics_rate))
    if laser.rate > config.physics_rate:
        raise ConfigError("parameter 'laser/rate' ({}) must not exceed 'physics_rate' ({})".format(
            laser.rate, config.physics_rate))
    return config
