"""Unit tests of ndt2d_mapping.scan: formulas (3.1)/(3.2), generalised LaserScans,
range filtering and rejected scans.  No ROS master needed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ndt2d_mapping.reasons import Reason
from ndt2d_mapping.scan import (ScanData, ScanRejected, beam_angles, beam_times, local_to_global, polar_to_local,
                                scan_points, validate_scan)

LENGTH_MISMATCH, NO_VALID_RANGES = Reason.LENGTH_MISMATCH, Reason.NO_VALID_RANGES
ZERO_INCREMENT, BAD_HEADER = Reason.ZERO_INCREMENT, Reason.BAD_HEADER


def make_scan(ranges, angle_min=0.0, angle_increment=math.radians(0.5), **kwargs) -> ScanData:
    """A scan whose angle_max agrees with its number of ranges."""
    ranges = np.asarray(ranges, dtype=float)
    angle_max = angle_min + angle_increment * (len(ranges) - 1)
    return ScanData(stamp=kwargs.pop("stamp", 10.0), ranges=ranges, angle_min=angle_min, angle_max=angle_max,
                    angle_increment=angle_increment, **kwargs)


def test_formulas_3_1_and_3_2_hand_example():
    # d = 2 m at α = 30°:  x_l = cos 30°·2 = √3 ≈ 1.7320508,  y_l = sin 30°·2 = 1.
    local = polar_to_local(np.array([2.0]), np.array([math.radians(30.0)]))
    assert local[0] == pytest.approx([math.sqrt(3.0), 1.0], abs=1e-12)
    # Robot at (1, 2, 90°): x = cos 90°·√3 − sin 90°·1 + 1 = 0 − 1 + 1 = 0,
    #                       y = sin 90°·√3 + cos 90°·1 + 2 = √3 + 2 ≈ 3.7320508.
    world = local_to_global(local, (1.0, 2.0, math.radians(90.0)))
    assert world[0] == pytest.approx([0.0, 2.0 + math.sqrt(3.0)], abs=1e-12)
    # The same through a whole scan: beam 60 of a 0.5° scan from 0 is at 60·0.5° = 30°.
    ranges = np.full(720, np.inf)
    ranges[60] = 2.0
    points, index = scan_points(make_scan(ranges), (1.0, 2.0, math.radians(90.0)))
    assert index.tolist() == [60]
    assert points[0] == pytest.approx([0.0, 2.0 + math.sqrt(3.0)], abs=1e-12)


def test_second_hand_example_robot_facing_backwards():
    # d = 4 m at α = −90° (to the robot's right), robot at (−3, 0.5, 180°):
    # x_l = cos(−90°)·4 = 0, y_l = sin(−90°)·4 = −4;
    # x = cos 180°·0 − sin 180°·(−4) + (−3) = −3,  y = sin 180°·0 + cos 180°·(−4) + 0.5 = 4.5.
    scan = make_scan([4.0], angle_min=-math.pi / 2)
    points, _ = scan_points(scan, (-3.0, 0.5, math.pi))
    assert points[0] == pytest.approx([-3.0, 4.5], abs=1e-12)


@pytest.mark.parametrize("angle_min, increment, count", [
    (0.0, math.radians(0.5), 720),            # the thesis's laser
    (-2.356194, 0.0043633, 1081),             # a typical Hokuyo: −135°..135°, 0.25°
    (1.0, -0.01, 37),                         # negative increment (a laser mounted upside down)
    (math.pi, -math.radians(1.0), 360),
    (-0.3, 0.2, 1),                           # a single beam
])
def test_generalised_scans_match_beam_by_beam_formulas(angle_min, increment, count):
    rng = np.random.default_rng(7)
    ranges = rng.uniform(0.2, 9.0, count)
    scan = make_scan(ranges, angle_min, increment, time_increment=1e-4)
    pose = (0.7, -1.3, 2.4)
    points, index = scan_points(scan, pose)
    assert index.tolist() == list(range(count))
    expected = []
    for i, d in enumerate(ranges):
        alpha = angle_min + i * increment
        xl, yl = math.cos(alpha) * d, math.sin(alpha) * d
        expected.append((math.cos(pose[2]) * xl - math.sin(pose[2]) * yl + pose[0],
                         math.sin(pose[2]) * xl + math.cos(pose[2]) * yl + pose[1]))
    np.testing.assert_allclose(points, np.array(expected), atol=1e-9, rtol=0)
    np.testing.assert_allclose(beam_angles(scan), angle_min + increment * np.arange(count), atol=1e-15, rtol=0)
    np.testing.assert_allclose(beam_times(scan), 10.0 + 1e-4 * np.arange(count), atol=1e-12, rtol=0)


def test_negative_increment_runs_clockwise():
    # 3 beams from 90° with −90° steps: 90°, 0°, −90°; d = 1 each, robot at the origin.
    scan = make_scan([1.0, 1.0, 1.0], math.pi / 2, -math.pi / 2)
    points, _ = scan_points(scan, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(points, [[0.0, 1.0], [1.0, 0.0], [0.0, -1.0]], atol=1e-12)


def test_invalid_ranges_are_dropped():
    ranges = np.array([1.0, np.nan, np.inf, -np.inf, 0.05, 0.1, 5.0, 30.0, 30.5, 2.0])
    scan = make_scan(ranges, range_min=0.1, range_max=30.0)
    valid = validate_scan(scan)
    # Kept: finite and within [0.1, 30): 1.0, 0.1, 5.0, 2.0 (a reading at range_max is the
    # laser's "no return", REP 117).
    assert valid.tolist() == [True, False, False, False, False, True, True, False, False, True]
    points, index = scan_points(scan, (0.0, 0.0, 0.0))
    assert index.tolist() == [0, 5, 6, 9]
    np.testing.assert_allclose(np.hypot(points[:, 0], points[:, 1]), [1.0, 0.1, 5.0, 2.0], rtol=1e-12)


def test_nan_range_max_means_no_upper_limit():
    scan = make_scan([1.0, 500.0], range_max=float("nan"))
    assert validate_scan(scan).tolist() == [True, True]


def reason_of(scan: ScanData) -> str:
    with pytest.raises(ScanRejected) as info:
        validate_scan(scan)
    return info.value.reason


def test_length_mismatch_rejected_beyond_tolerance():
    inc = math.radians(0.5)
    # angle_min 0, angle_max 359.5° with 0.5° steps describe 359.5/0.5 + 1 = 720 ranges.
    good = ScanData(0.0, np.ones(720), 0.0, math.radians(359.5), inc)
    assert validate_scan(good).all()
    # One more or less is tolerated (drivers differ at the end of a full circle) ...
    assert validate_scan(ScanData(0.0, np.ones(721), 0.0, math.radians(359.5), inc)).all()
    assert validate_scan(ScanData(0.0, np.ones(719), 0.0, math.radians(359.5), inc)).all()
    # ... two are not.
    assert reason_of(ScanData(0.0, np.ones(722), 0.0, math.radians(359.5), inc)) == LENGTH_MISMATCH
    assert reason_of(ScanData(0.0, np.ones(360), 0.0, math.radians(359.5), inc)) == LENGTH_MISMATCH
    # An increment of the wrong sign describes a negative number of beams.
    assert reason_of(ScanData(0.0, np.ones(720), 0.0, math.radians(359.5), -inc)) == LENGTH_MISMATCH


def test_zero_increment_and_bad_header_rejected():
    assert reason_of(ScanData(0.0, np.ones(5), 0.0, 0.0, 0.0)) == ZERO_INCREMENT
    assert reason_of(ScanData(0.0, np.ones(5), float("nan"), 1.0, 0.25)) == BAD_HEADER
    assert reason_of(ScanData(0.0, np.ones(5), 0.0, 1.0, float("inf"))) == BAD_HEADER


def test_all_ranges_invalid_rejected():
    scan = make_scan([np.nan, np.inf, 0.01, 99.0], range_min=0.1, range_max=30.0)
    with pytest.raises(ScanRejected) as info:
        validate_scan(scan)
    assert info.value.reason == NO_VALID_RANGES
    assert isinstance(info.value, ValueError)
    assert reason_of(make_scan(np.full(10, np.nan))) == NO_VALID_RANGES


def test_per_beam_poses_equal_formula_3_2_beam_by_beam():
    rng = np.random.default_rng(3)
    count = 50
    ranges = rng.uniform(0.5, 8.0, count)
    ranges[[4, 17]] = np.nan
    scan = make_scan(ranges, -1.2, 0.05, range_min=0.1, range_max=10.0)
    poses = np.column_stack([rng.uniform(-5, 5, count), rng.uniform(-5, 5, count), rng.uniform(-math.pi, math.pi, count)])
    points, index = scan_points(scan, poses)
    assert index.tolist() == [i for i in range(count) if i not in (4, 17)]
    alphas = -1.2 + 0.05 * np.arange(count)
    for row, i in enumerate(index):
        local = polar_to_local(np.array([ranges[i]]), np.array([alphas[i]]))
        one = local_to_global(local, poses[i])
        np.testing.assert_allclose(points[row], one[0], atol=1e-9, rtol=0)
    # local_to_global with an (N, 3) array applies each pose to its own point.
    local = polar_to_local(ranges[index], alphas[index])
    np.testing.assert_allclose(local_to_global(local, poses[index]), points, atol=1e-9, rtol=0)
    # Identical per-beam poses give the same points as the single pose.
    same, _ = scan_points(scan, np.tile(poses[0], (count, 1)))
    single, _ = scan_points(scan, poses[0])
    np.testing.assert_allclose(same, single, atol=1e-9, rtol=0)


def test_cached_directions_follow_the_geometry():
    # Two scans with the same count but a different angle_min must not share directions.
    a, _ = scan_points(make_scan([1.0, 1.0], 0.0, math.pi / 2), (0.0, 0.0, 0.0))
    b, _ = scan_points(make_scan([1.0, 1.0], math.pi, math.pi / 2), (0.0, 0.0, 0.0))
    np.testing.assert_allclose(a, [[1.0, 0.0], [0.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(b, [[-1.0, 0.0], [0.0, -1.0]], atol=1e-12)
