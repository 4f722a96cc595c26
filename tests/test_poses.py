"""Unit tests of ndt2d_mapping.poses.PoseHistory: interpolation, yaw wrapping, range
checks, clock resets and max_speeds.  No ROS master needed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ndt2d_mapping.poses import PoseHistory, PoseOutOfRange


def angle_difference(a, b):
    return abs(math.remainder(a - b, 2 * math.pi))


def three_samples() -> PoseHistory:
    history = PoseHistory()
    history.append(0.0, (0.0, 0.0, 0.0))
    history.append(1.0, (1.0, 2.0, 0.5))
    history.append(3.0, (3.0, 0.0, 1.5))
    return history


def test_linear_interpolation_hand_values():
    history = three_samples()
    poses = history.interpolate([0.0, 0.5, 1.0, 2.0, 2.5, 3.0])
    expected = [
        (0.0, 0.0, 0.0),
        (0.5, 1.0, 0.25),     # halfway between t = 0 and 1
        (1.0, 2.0, 0.5),
        (2.0, 1.0, 1.0),      # halfway between t = 1 and 3: ((1 + 3)/2, (2 + 0)/2, (0.5 + 1.5)/2)
        (2.5, 0.5, 1.25),     # three quarters: 1 + 0.75·2, 2 − 0.75·2, 0.5 + 0.75·1
        (3.0, 0.0, 1.5),
    ]
    np.testing.assert_allclose(poses, expected, atol=1e-12)
    assert poses.shape == (6, 3)
    assert history.interpolate(0.25).shape == (1, 3)   # a scalar time gives one row
    assert len(history) == 3


def test_yaw_interpolates_across_pi_not_through_zero():
    history = PoseHistory()
    history.append(0.0, (0.0, 0.0, 3.1))
    history.append(1.0, (0.0, 0.0, -3.1))
    # The short way from 3.1 to −3.1 rad is +0.0832 rad through π (2π − 6.2 = 0.08319).
    step = 2 * math.pi - 6.2
    for t in np.linspace(0.0, 1.0, 11):
        yaw = history.interpolate([t])[0, 2]
        assert -math.pi <= yaw <= math.pi
        assert angle_difference(yaw, 3.1 + t * step) < 1e-9
        assert abs(yaw) > 3.0          # never near 0
    # Halfway: 3.1 + 0.5·0.08319 = 3.14159 = π (or −π, the same heading).
    assert angle_difference(history.interpolate([0.5])[0, 2], math.pi) < 1e-9
    # And the other direction, −3.1 → 3.1, goes through −π too.
    history = PoseHistory()
    history.append(0.0, (0.0, 0.0, -3.1))
    history.append(1.0, (0.0, 0.0, 3.1))
    assert angle_difference(history.interpolate([0.25])[0, 2], -3.1 - 0.25 * step) < 1e-9


def test_yaw_accumulates_over_several_turns():
    # A robot turning at 1 rad/s for 10 s, sampled every 0.5 s with wrapped yaws.
    history = PoseHistory()
    for t in np.arange(0.0, 10.01, 0.5):
        history.append(float(t), (0.0, 0.0, math.remainder(t, 2 * math.pi)))
    for t in (0.75, 3.3, 6.29, 9.9):
        assert angle_difference(history.interpolate([t])[0, 2], t) < 1e-9
    t, pose, twist = history.latest()
    assert t == 10.0 and angle_difference(pose[2], 10.0) < 1e-12 and -math.pi <= pose[2] <= math.pi


def test_out_of_range_times_raise():
    history = three_samples()
    with pytest.raises(PoseOutOfRange):
        history.interpolate([-0.01])
    with pytest.raises(PoseOutOfRange):
        history.interpolate([1.0, 3.2])
    # Within the tolerance, the end samples are held.
    np.testing.assert_allclose(history.interpolate([-0.05, 3.05], tolerance=0.1), [[0, 0, 0], [3, 0, 1.5]], atol=1e-12)
    with pytest.raises(PoseOutOfRange):
        history.interpolate([3.2], tolerance=0.1)
    with pytest.raises(PoseOutOfRange):
        PoseHistory().interpolate([0.0])
    assert PoseHistory().latest() is None


def test_time_going_backwards_clears_the_history():
    history = three_samples()
    history.append(2.0, (9.0, 9.0, 0.0))     # a replayed bag: older than 3.0
    assert len(history) == 1
    with pytest.raises(PoseOutOfRange):
        history.interpolate([1.0])
    np.testing.assert_allclose(history.interpolate([2.0]), [[9.0, 9.0, 0.0]], atol=1e-12)


def test_same_time_keeps_the_newer_sample():
    history = three_samples()
    history.append(3.0, (5.0, 5.0, 0.2))
    assert len(history) == 3
    # Halfway between t = 1 (1, 2, 0.5) and t = 3 (5, 5, 0.2): (3, 3.5, 0.35).
    np.testing.assert_allclose(history.interpolate([2.0]), [[3.0, 3.5, 0.35]], atol=1e-12)


def test_old_samples_are_dropped_when_full():
    history = PoseHistory(max_age=1.0, capacity=8)
    for i in range(100):
        history.append(0.1 * i, (0.1 * i, 0.0, 0.0))
    assert len(history) < 50                    # bounded: not all 100 samples
    assert history.times[-1] == pytest.approx(9.9)
    np.testing.assert_allclose(history.interpolate([9.45]), [[9.45, 0.0, 0.0]], atol=1e-12)
    with pytest.raises(PoseOutOfRange):
        history.interpolate([5.0])


def test_max_speeds_over_a_window():
    history = PoseHistory()
    twists = [(0.0, (0.1, 0.0)), (1.0, (0.5, -0.3)), (2.0, (-0.2, 0.8)), (3.0, (0.0, 0.0))]
    for t, twist in twists:
        history.append(t, (t, 0.0, 0.0), twist)
    # [1.5, 2.5]: the sample at 2 plus the one just before 1.5 (t = 1), which holds at 1.5:
    # max |v| = max(0.5, 0.2) = 0.5, max |ω| = max(0.3, 0.8) = 0.8.
    assert history.max_speeds(1.5, 2.5) == pytest.approx((0.5, 0.8))
    # [2.2, 2.9]: no sample inside, the one at 2 holds: (|−0.2|, 0.8).
    assert history.max_speeds(2.2, 2.9) == pytest.approx((0.2, 0.8))
    # [0, 0.5]: only t = 0.
    assert history.max_speeds(0.0, 0.5) == pytest.approx((0.1, 0.0))
    # [2.0, 3.0]: samples at 2 and 3 (the one at 2 is at t0 itself): (0.2, 0.8).
    assert history.max_speeds(2.0, 3.0) == pytest.approx((0.2, 0.8))
    # [0, 3]: everything: (0.5, 0.8).
    assert history.max_speeds(0.0, 3.0) == pytest.approx((0.5, 0.8))
    # Nothing covers a window before the first sample, nor an empty history.
    assert history.max_speeds(-2.0, -1.0) == (math.inf, math.inf)
    assert PoseHistory().max_speeds(0.0, 1.0) == (math.inf, math.inf)
