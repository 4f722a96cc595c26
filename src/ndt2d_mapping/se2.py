"""SE(2) maths, the one home of it: poses (x, y, yaw) as numpy arrays (…, 3), metres and
radians.

``compose(a, b)`` is a ⊕ b (b expressed in a's frame, returned in a's parent frame);
``between(a, b)`` = a⁻¹ ⊕ b, the pose of b in a's frame; every function broadcasts over
leading dimensions, so (N, 3) arrays of poses are composed in one call.  Yaw is wrapped
to [−π, π) on output.  Quaternions are (x, y, z, w) tuples of a rotation about z.
"""
from __future__ import annotations

import math
from typing import Tuple

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap(angle):
    """Angle(s) wrapped to [−π, π)."""
    return np.remainder(np.asarray(angle, dtype=float) + math.pi, TWO_PI) - math.pi


def as_pose(pose) -> np.ndarray:
    """``pose`` as a float array (…, 3); raises ValueError for any other shape."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape[-1:] != (3,):
        raise ValueError("a pose is (x, y, yaw), got an array of shape {}".format(pose.shape))
    return pose


def compose(a, b) -> np.ndarray:
    """a ⊕ b: (…, 3) poses; b is given in a's frame."""
    a, b = as_pose(a), as_pose(b)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1],
                     a[..., 1] + s * b[..., 0] + c * b[..., 1],
                     wrap(a[..., 2] + b[..., 2])], -1)


def inverse(a) -> np.ndarray:
    """a⁻¹: the pose of a's parent frame in a's frame."""
    a = as_pose(a)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], wrap(-a[..., 2])], -1)


def between(a, b) -> np.ndarray:
    """a⁻¹ ⊕ b: the pose of b in a's frame (the relative motion from a to b)."""
    a, b = as_pose(a), as_pose(b)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(b[..., 2] - a[..., 2])], -1)


def rotation(yaw) -> np.ndarray:
    """(…, 2, 2) rotation matrices."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def transform_points(pose, points) -> np.ndarray:
    """(N, 2) points given in ``pose``'s frame, expressed in its parent frame.  ``pose``:
    one pose (3,) for all points, or (N, 3), one per point."""
    pose = as_pose(pose)
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x, y = points[:, 0], points[:, 1]
    return np.column_stack([c * x - s * y + pose[..., 0], s * x + c * y + pose[..., 1]])


def adjoint(pose) -> np.ndarray:
    """(3, 3) adjoint of ``pose``: maps a small motion expressed in ``pose``'s frame to its
    parent frame, so a covariance Σ in the local frame is Ad·Σ·Adᵀ in the parent."""
    x, y, yaw = as_pose(pose)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, y], [s, c, -x], [0.0, 0.0, 1.0]])


def yaw_to_quaternion(yaw: float) -> Tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """The rotation about z of a quaternion (x, y, z, w) (its yaw, for any tilt)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_tilt(x: float, y: float, z: float, w: float) -> float:
    """Angle (rad) between the rotated z axis and the original z axis: how far a plane
    rotated by this quaternion is tilted from the horizontal (roll and pitch together)."""
    norm = x * x + y * y + z * z + w * w
    if not norm > 0:
        return math.nan
    # The z component of R·ẑ is 1 − 2(x² + y²) for a unit quaternion.
    cos_tilt = 1.0 - 2.0 * (x * x + y * y) / norm
    return math.acos(max(-1.0, min(1.0, cos_tilt)))


def distance(a, b):
    """Translation distance between poses (…, 3)."""
    a, b = as_pose(a), as_pose(b)
    return np.hypot(b[..., 0] - a[..., 0], b[..., 1] - a[..., 1])


def angle_difference(a, b):
    """|yaw_b − yaw_a| wrapped to [0, π]."""
    return np.abs(wrap(as_pose(b)[..., 2] - as_pose(a)[..., 2]))
