"""The odometry noise model of ndt2d_mapping.odometry_noise against its stated numbers:
on long synthetic straight lines, circles and turns on the spot, over many seeds, the
measured distance scale error, yaw drift per metre and spread of the random part agree
with each level's within statistical tolerance (about 4 standard errors); standing still
drifts not at all.  No ROS master needed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ndt2d_mapping import se2
from ndt2d_mapping.odometry_noise import (BAD, LEVELS, MODERATE, OdometryDrift, corrupt_motions, corrupt_poses,
                                          integrate_motions, scan_clock_usable)

SEEDS = 1000


def test_the_levels_numbers():
    assert set(LEVELS) == {"none", "moderate", "bad"}
    # none: the truth itself (a raw log with perfect odometry).
    truth = np.column_stack([np.linspace(0, 5, 50), np.sin(np.linspace(0, 3, 50)), np.linspace(0, 2, 50)])
    np.testing.assert_allclose(corrupt_poses(truth, LEVELS["none"], np.random.default_rng(0)), truth, atol=1e-9)
    # Moderate: wheel odometry on a good floor, ~1-2 % distance, ~0.5 deg/m.
    assert 0.01 <= MODERATE.distance_scale_error <= 0.02
    assert math.degrees(MODERATE.yaw_drift) == pytest.approx(0.5)
    # Bad: several times each number.
    for key in ("distance_scale_error", "yaw_drift", "translation_noise", "rotation_noise_per_rotation",
                "rotation_noise_per_distance"):
        assert getattr(BAD, key) >= 3 * getattr(MODERATE, key) * (1 - 1e-12)
    text = MODERATE.describe()
    assert "+1.5%" in text and "+0.50 deg/m" in text and "0.010 m per sqrt(m)" in text
    with pytest.raises(ValueError, match="translation_noise"):
        OdometryDrift("x", 0.0, 0.0, -1.0, 0.0, 0.0)
    with pytest.raises(Exception):     # frozen: the numbers live in one place
        MODERATE.yaw_drift = 0.0


def integrated(motions, noise, seed=0):
    """(seeds, N + 1, 3) odometry from the origin and the corrupted motions."""
    corrupted = corrupt_motions(motions, noise, np.random.default_rng(seed))
    return integrate_motions(np.zeros(3), corrupted), corrupted


@pytest.mark.parametrize("noise", [MODERATE, BAD], ids=lambda n: n.name)
@pytest.mark.parametrize("step", [0.5, 0.01])
def test_straight_line_scale_yaw_drift_and_spread(noise, step):
    length = 20.0
    n = int(round(length / step))
    motions = np.zeros((SEEDS, n, 3))
    motions[..., 0] = step
    odometry, _ = integrated(motions, noise)
    # What the odometry says each step was (measured from its poses).
    measured = se2.between(odometry[:, :-1], odometry[:, 1:])
    per_step_sigma = noise.translation_noise * math.sqrt(step)
    standard_error = per_step_sigma / math.sqrt(SEEDS * n)
    # Distance scale: the mean forward step is (1 + s) times the true one.
    assert measured[..., 0].mean() / step - 1 == pytest.approx(noise.distance_scale_error,
                                                               abs=4 * standard_error / step)
    # Random translation: σ per axis = translation_noise·√d (variance ∝ distance).
    assert measured[..., 1].std() == pytest.approx(per_step_sigma, rel=0.02)
    assert (measured[..., 0] - (1 + noise.distance_scale_error) * step).std() == pytest.approx(per_step_sigma, rel=0.02)
    # Yaw drift per metre: the mean heading after 20 m; its spread: σ·√20 whatever the step.
    heading = odometry[:, -1, 2]
    final_sigma = noise.rotation_noise_per_distance * math.sqrt(length)
    assert heading.mean() / length == pytest.approx(noise.yaw_drift, abs=4 * final_sigma / math.sqrt(SEEDS) / length)
    assert heading.std() == pytest.approx(final_sigma, rel=4 / math.sqrt(2 * SEEDS))


@pytest.mark.parametrize("noise", [MODERATE, BAD], ids=lambda n: n.name)
def test_circle_heading_mean_and_spread(noise):
    radius, turn = 2.0, 0.05               # 0.1 m arcs, 0.05 rad each
    n = 126                                # a little over one lap
    chord = 2 * radius * math.sin(turn / 2)
    step = np.array([radius * math.sin(turn), radius * (1 - math.cos(turn)), turn])
    assert math.hypot(step[0], step[1]) == pytest.approx(chord)
    odometry, _ = integrated(np.broadcast_to(step, (SEEDS, n, 3)), noise, seed=1)
    error = se2.wrap(odometry[:, -1, 2] - n * turn)
    expected_mean = noise.yaw_drift * chord * n
    expected_sigma = math.sqrt(n * (noise.rotation_noise_per_rotation ** 2 * turn
                                    + noise.rotation_noise_per_distance ** 2 * chord))
    assert error.mean() == pytest.approx(expected_mean, abs=4 * expected_sigma / math.sqrt(SEEDS))
    assert error.std() == pytest.approx(expected_sigma, rel=4 / math.sqrt(2 * SEEDS))
    # The chord is scaled as a straight step is.
    measured = se2.between(odometry[:, :-1], odometry[:, 1:])
    lengths = np.hypot(measured[..., 0], measured[..., 1])
    assert lengths.mean() / chord - 1 == pytest.approx(noise.distance_scale_error, abs=0.002 + noise.translation_noise ** 2 / chord)


@pytest.mark.parametrize("noise", [MODERATE, BAD], ids=lambda n: n.name)
def test_turning_on_the_spot_moves_nothing_and_spreads_the_heading(noise):
    n, turn = 100, 0.1
    odometry, corrupted = integrated(np.broadcast_to([0.0, 0.0, turn], (SEEDS, n, 3)), noise, seed=2)
    assert np.all(corrupted[..., :2] == 0.0) and np.all(odometry[..., :2] == 0.0)
    error = odometry[:, -1, 2] - se2.wrap(n * turn)
    error = se2.wrap(error)
    sigma = noise.rotation_noise_per_rotation * math.sqrt(n * turn)
    assert error.mean() == pytest.approx(0.0, abs=4 * sigma / math.sqrt(SEEDS))     # no drift without driving
    assert error.std() == pytest.approx(sigma, rel=4 / math.sqrt(2 * SEEDS))


@pytest.mark.parametrize("noise", [MODERATE, BAD], ids=lambda n: n.name)
def test_standing_still_adds_nothing(noise):
    assert np.array_equal(corrupt_motions(np.zeros((50, 3)), noise, np.random.default_rng(0)), np.zeros((50, 3)))
    # Drive, stand for 40 scans, drive on: the odometry does not move while standing.
    true = np.zeros((100, 3))
    true[:30, 0] = np.arange(30) * 0.2
    true[30:70] = true[29]
    true[70:, 0] = true[29, 0] + np.arange(1, 31) * 0.2
    odometry = corrupt_poses(true, noise, np.random.default_rng(5))
    assert np.array_equal(odometry[0], true[0])
    assert np.all(odometry[30:70] == odometry[29])
    assert not np.allclose(odometry[70:], true[70:], atol=1e-3)       # but it drifts when driving


def test_seeded_and_repeatable():
    true = np.column_stack([np.arange(50) * 0.3, np.zeros(50), np.linspace(0, 2, 50)])
    a = corrupt_poses(true, MODERATE, np.random.default_rng(7))
    b = corrupt_poses(true, MODERATE, np.random.default_rng(7))
    c = corrupt_poses(true, MODERATE, np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_integrate_motions_is_composition():
    rng = np.random.default_rng(9)
    motions = np.column_stack([rng.normal(0, 1, (20, 2)), rng.normal(0, 1, 20)])
    start = np.array([1.0, -2.0, 0.5])
    poses = integrate_motions(start, motions)
    pose = start
    for i, m in enumerate(motions):
        pose = se2.compose(pose, m)
        assert poses[i + 1] == pytest.approx(pose, abs=1e-12)
    assert np.array_equal(poses[0], start)


def test_scan_clock_usable():
    assert scan_clock_usable(1000 + 0.1 * np.arange(10), 0.01)
    assert not scan_clock_usable(np.full(10, 1.13486e9), 0.01)                 # CSAIL: repeated
    assert not scan_clock_usable([0.0, 0.015, 0.1], 0.01)                       # could pair one scan twice
    assert not scan_clock_usable([0.0, 1.0, 100.0], 0.01)                       # a gap of 99 s
