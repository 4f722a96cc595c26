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


# ---------------------------------------------------------------------- 2D scans without a simulator
def box_segments(cx, cy, sx, sy, yaw=0.0):
    """(4, 4) segments (x0, y0, x1, y1) of a rectangle's sides."""
    c, s = math.cos(yaw), math.sin(yaw)
    corners = np.array([[-sx / 2, -sy / 2], [sx / 2, -sy / 2], [sx / 2, sy / 2], [-sx / 2, sy / 2]])
    corners = corners @ np.array([[c, s], [-s, c]]) + (cx, cy)
    return np.hstack([corners, np.roll(corners, -1, axis=0)])


def cast_segments(segments, pose, angles, max_range=30.0):
    """(N,) ranges from the laser at ``pose`` (x, y, yaw) along ``angles`` (laser frame) to
    the nearest of ``segments`` (S, 4); inf where nothing is hit within max_range."""
    segments = np.asarray(segments, dtype=float).reshape(-1, 4)
    x, y, yaw = pose
    heading = yaw + np.asarray(angles, dtype=float)
    dx, dy = np.cos(heading)[:, None], np.sin(heading)[:, None]
    ax, ay = segments[None, :, 0], segments[None, :, 1]
    ex, ey = segments[None, :, 2] - ax, segments[None, :, 3] - ay
    denominator = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((ax - x) * ey - (ay - y) * ex) / denominator      # along the ray
        u = ((ax - x) * dy - (ay - y) * dx) / denominator      # along the segment
    hit = (np.abs(denominator) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    t = np.where(hit, t, np.inf).min(axis=1)
    return np.where(t <= max_range, t, np.inf)


def furnished_room():
    """Segments of an 8 × 6 m room with an alcove, a pillar, a cabinet and a rotated table:
    enough structure to constrain every direction."""
    walls = [(-4, -3, 4, -3), (4, -3, 4, 1), (4, 1, 5, 1), (5, 1, 5, 3), (5, 3, -4, 3), (-4, 3, -4, -3)]
    return np.vstack([np.array(walls, dtype=float), box_segments(1.5, 0.5, 0.4, 0.4),
                      box_segments(-2.5, -2.0, 1.2, 0.6), box_segments(-1.0, 1.5, 1.0, 0.5, yaw=0.5)])


def corridor(length=40.0, width=2.0):
    """Two parallel walls along x, and nothing else: a featureless corridor."""
    h = width / 2
    return np.array([(-length / 2, -h, length / 2, -h), (-length / 2, h, length / 2, h)], dtype=float)


def scan_points_at(segments, pose, beams=720, fov=2 * math.pi, noise=0.0, rng=None):
    """Points (M, 2) in the laser frame of a scan from ``pose``: ``beams`` rays over
    ``fov`` (centred on the heading), range noise σ ``noise``."""
    if fov >= 2 * math.pi - 1e-9:
        angles = -math.pi + np.arange(beams) * (2 * math.pi / beams)
    else:
        angles = -fov / 2 + np.arange(beams) * (fov / (beams - 1))
    ranges = cast_segments(segments, pose, angles)
    if noise:
        rng = rng if rng is not None else np.random.default_rng(0)
        ranges = ranges + rng.normal(0.0, noise, len(ranges))
    ok = np.isfinite(ranges)
    return np.column_stack([np.cos(angles[ok]) * ranges[ok], np.sin(angles[ok]) * ranges[ok]])


def posed(records, latest: bool = False, window: float = 0.0):
    """([(scan, laser poses)] of the reader's (scan, pose source) records whose source
    gives poses, the number whose source does not) - what the front end would ask."""
    out, missing = [], 0
    for scan, source in records:
        try:
            out.append((scan, source.laser_poses(scan, latest, window)[0]))
        except LookupError:
            missing += 1
    return out, missing
