"""SE(2) maths against homogeneous 3×3 matrices (an independent computation)."""
import math

import numpy as np
import pytest

from ndt2d_mapping import se2


def matrix(pose):
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0, 0, 1.0]])


def pose_of(m):
    return np.array([m[0, 2], m[1, 2], math.atan2(m[1, 0], m[0, 0])])


@pytest.fixture
def poses():
    rng = np.random.default_rng(3)
    return np.column_stack([rng.uniform(-20, 20, (50, 2)), rng.uniform(-4, 4, 50)])


def test_compose_inverse_between_match_matrices(poses):
    a, b = poses[:25], poses[25:]
    composed = se2.compose(a, b)
    inverted = se2.inverse(a)
    relative = se2.between(a, b)
    for i in range(25):
        np.testing.assert_allclose(composed[i], pose_of(matrix(a[i]) @ matrix(b[i])), atol=1e-9)
        np.testing.assert_allclose(inverted[i], pose_of(np.linalg.inv(matrix(a[i]))), atol=1e-9)
        np.testing.assert_allclose(relative[i], pose_of(np.linalg.inv(matrix(a[i])) @ matrix(b[i])), atol=1e-9)
    assert np.all(np.abs(composed[:, 2]) <= math.pi)


def test_transform_points_and_adjoint(poses):
    rng = np.random.default_rng(4)
    points = rng.uniform(-5, 5, (25, 2))
    pose = poses[0]
    out = se2.transform_points(pose, points)
    expected = (matrix(pose) @ np.column_stack([points, np.ones(25)]).T).T[:, :2]
    np.testing.assert_allclose(out, expected, atol=1e-9)
    per_point = se2.transform_points(poses[:25], points)
    for i in range(25):
        np.testing.assert_allclose(per_point[i], (matrix(poses[i]) @ [*points[i], 1])[:2], atol=1e-9)
    # The adjoint moves a small local motion to the parent frame: a ⊕ δ = (Ad δ) ⊕ a to first order.
    delta = np.array([1e-6, -2e-6, 1.5e-6])
    left = se2.compose(pose, delta)
    right = se2.compose(se2.adjoint(pose) @ delta, pose)
    np.testing.assert_allclose(left, right, atol=1e-11)


def test_quaternions_and_tilt():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 3.1):
        assert se2.quaternion_to_yaw(*se2.yaw_to_quaternion(yaw)) == pytest.approx(yaw)
        assert se2.quaternion_tilt(*se2.yaw_to_quaternion(yaw)) == pytest.approx(0.0, abs=1e-7)
    pitch = 0.1   # about y: q = (0, sin p/2, 0, cos p/2)
    assert se2.quaternion_tilt(0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2)) == pytest.approx(pitch)
    assert se2.wrap(math.pi) == pytest.approx(-math.pi)
    assert se2.angle_difference([0, 0, 3.1], [0, 0, -3.1]) == pytest.approx(2 * math.pi - 6.2)
