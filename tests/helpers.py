"""Shared helpers for the unit tests (no ROS master needed)."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from ndt2d_mapping.sim.config import LaserConfig, SimulatorConfig
from ndt2d_mapping.sim.robot_description import process_xacro
from ndt2d_mapping.sim.world import BOX, Primitive, World

_URDF = None


def robot_urdf() -> str:
    global _URDF
    if _URDF is None:
        _URDF = process_xacro()
    return _URDF


def box(cx, cy, sx, sy, height=1.0, yaw=0.0, name="box"):
    pose = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[:3, 3] = (cx, cy, height / 2)
    return Primitive(BOX, (sx, sy, height), pose, name)


def box_room(half_x=4.0, half_y=3.0, thickness=0.2):
    """A closed rectangular room: the walls' inner faces at x = ±half_x, y = ±half_y."""
    t = thickness
    return World("box_room", [
        box(half_x + t / 2, 0, t, 2 * half_y + 2 * t, name="east"),
        box(-half_x - t / 2, 0, t, 2 * half_y + 2 * t, name="west"),
        box(0, half_y + t / 2, 2 * half_x + 2 * t, t, name="north"),
        box(0, -half_y - t / 2, 2 * half_x + 2 * t, t, name="south"),
    ])


def exact_config(**laser) -> SimulatorConfig:
    """No noise of any kind, ideal odometry; laser fields overridable."""
    values = dict(range_noise_stddev=0.0, range_resolution=0.0)
    values.update(laser)
    laser_cfg = replace(LaserConfig(), **values)
    return replace(SimulatorConfig(), ideal_odometry=True, laser=laser_cfg)


def room_ranges(x, y, angles, half_x, half_y):
    """Analytic distance from (x, y) along world angles to the inner faces of a box room."""
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (half_x - x) / c, np.where(c < 0, (-half_x - x) / c, np.inf))
        ty = np.where(s > 0, (half_y - y) / s, np.where(s < 0, (-half_y - y) / s, np.inf))
    return np.minimum(tx, ty)
