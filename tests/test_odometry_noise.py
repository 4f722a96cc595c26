"""The odometry noise models of ndt2d_mapping.odometry_noise against their stated numbers:
on long synthetic straight lines, circles and turns on the spot, over many seeds, the
measured distance scale error, yaw drift per metre and spread of the random part agree
with each level's within statistical tolerance (about 4 standard errors); standing still
drifts not at all; the simulator's wheel noise is derived from the same levels.
Probabilistic Robotics' odometry motion model: the sampled increments' means and
variances against Table 5.6's formulas, its bias and scale, backward and zero motion.
No ROS master needed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ndt2d_mapping import se2
from ndt2d_mapping.odometry_noise import (ALIASES, BAD, LEVELS, LOW, MODELS, MODERATE, PR_BAD, PR_MODERATE,
                                          OdometryDrift, OdometryMotionModel, corrupt_motions, corrupt_poses,
                                          customised, integrate_motions, odometry_increments, pr_model,
                                          resolve_level, resolve_model, sample_motion_model_odometry,
                                          scan_clock_usable, severity)

SEEDS = 1000


def test_the_levels_numbers():
    assert list(LEVELS) == ["none", "low", "moderate", "bad"]
    assert ALIASES == {"ideal": "none", "realistic": "moderate"}
    assert resolve_level("realistic") is MODERATE and resolve_level("ideal") is LEVELS["none"]
    with pytest.raises(ValueError, match="one of none, low, moderate, bad"):
        resolve_level("terrible")
    # none: the truth itself (a raw log with perfect odometry).
    truth = np.column_stack([np.linspace(0, 5, 50), np.sin(np.linspace(0, 3, 50)), np.linspace(0, 2, 50)])
    np.testing.assert_allclose(corrupt_poses(truth, LEVELS["none"], np.random.default_rng(0)), truth, atol=1e-9)
    # Moderate: wheel odometry on a good floor, 1.5 % of distance, 0.84 deg/m (a 0.5 % radius
    # difference on a 0.34 m axle: the simulator's former 'realistic').
    assert MODERATE.distance_scale_error == 0.015
    assert math.degrees(MODERATE.yaw_drift) == pytest.approx(0.84, abs=0.005)
    # Bad: about three times each number of moderate.
    for key in ("distance_scale_error", "yaw_drift", "translation_noise", "rotation_noise_per_rotation",
                "rotation_noise_per_distance"):
        assert getattr(BAD, key) >= 2.9 * getattr(MODERATE, key)
        assert getattr(MODERATE, key) >= getattr(LOW, key)
    text = MODERATE.describe()
    assert "+1.5%" in text and "+0.84 deg/m" in text and "0.0021 m per sqrt(m)" in text
    with pytest.raises(ValueError, match="translation_noise"):
        OdometryDrift("x", 0.0, 0.0, -1.0, 0.0, 0.0)
    with pytest.raises(Exception):     # frozen: the numbers live in one place
        MODERATE.yaw_drift = 0.0


# The simulator's former wheel levels (sim/config.py before the vocabulary was one):
# (wheel_slip_stddev, yaw_drift, scale_error, radius_mismatch).
FORMER_SIMULATOR_LEVELS = {"ideal": (0.0, 0.0, 0.0, 0.0), "low": (0.002, 0.0005, 0.0, 0.0),
                           "realistic": (0.003, 0.0, 0.015, 0.005), "bad": (0.01, 0.0, 0.05, 0.015)}


def test_the_simulator_derives_its_wheel_noise_from_the_levels():
    from ndt2d_mapping.sim.config import ODOMETRY_LEVELS, SimulatorConfig, level_noise, simulator_config_from_dict

    separation = 0.34
    for name, drift in LEVELS.items():
        wheels = level_noise(name, separation)
        assert wheels.scale_error == drift.distance_scale_error
        assert wheels.radius_mismatch == pytest.approx(drift.yaw_drift * separation)
        # Two wheels slipping independently by σ_w·√s each: the centre's distance by σ_w·√(s/2).
        assert wheels.wheel_slip_stddev / math.sqrt(2) == pytest.approx(drift.translation_noise)
        assert ODOMETRY_LEVELS[name] == level_noise(name)
    # The former simulator levels, within 1.1 % (their drift as yaw_drift or as the mismatch).
    for former, (slip, yaw, scale, mismatch) in FORMER_SIMULATOR_LEVELS.items():
        wheels = level_noise(former, separation)
        assert wheels.wheel_slip_stddev == pytest.approx(slip, rel=0.011)
        assert wheels.scale_error == scale
        drift_per_metre = wheels.yaw_drift + wheels.radius_mismatch / separation
        assert drift_per_metre == pytest.approx(yaw + mismatch / separation, rel=0.011)
    # A wider robot gets the mismatch that makes the same drift per metre.
    assert level_noise("bad", 0.5).radius_mismatch == pytest.approx(BAD.yaw_drift * 0.5)
    # The aliases are read as the new names.
    config = simulator_config_from_dict({"odometry_level": "realistic"})
    assert config.odometry_level == "moderate" and config.noise_for(separation) == level_noise("moderate")
    assert SimulatorConfig(odometry_level="ideal").odometry_level == "none"
    assert SimulatorConfig(odometry_level="bad", odometry_source="world").noise_for(separation).wheel_slip_stddev == 0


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


# ------------------------------------------------- Probabilistic Robotics' model
DRAWS = 200_000


def test_the_pr_settings():
    assert PR_MODERATE.alpha == (0.05, 0.01, 0.03, 0.01) and PR_MODERATE.yaw_bias == 0.01
    assert PR_MODERATE.distance_scale_error == 0.01
    assert PR_BAD.alpha == (0.10, 0.02, 0.06, 0.02) and PR_BAD.yaw_bias == 0.03 and PR_BAD.distance_scale_error == 0.03
    assert pr_model(0.05).alpha == PR_MODERATE.alpha and pr_model(0.1).alpha == PR_BAD.alpha
    assert pr_model(0.02).name == "pr_a0.02" and pr_model(0.02).alpha == pytest.approx((0.02, 0.004, 0.012, 0.004))
    assert resolve_model("pr_bad") is PR_BAD and set(MODELS) == set(LEVELS) | {"pr_moderate", "pr_bad"}
    assert [severity(m) for m in (LOW, MODERATE, BAD, PR_MODERATE, PR_BAD, pr_model(0.02), pr_model(0.08))] == \
        ["moderate", "moderate", "bad", "moderate", "bad", "moderate", "bad"]
    assert "alpha 0.05 0.01 0.03 0.01" in PR_MODERATE.describe() and "+1.0%" in PR_MODERATE.describe()
    with pytest.raises(ValueError, match="alpha"):
        OdometryMotionModel("x", (0.1, -0.1, 0.0, 0.0))
    custom = customised(PR_MODERATE, alpha=(0.2, 0.0, 0.0, 0.0), yaw_bias=0.0)
    assert custom.alpha == (0.2, 0.0, 0.0, 0.0) and custom.yaw_bias == 0.0 and custom.distance_scale_error == 0.01
    assert customised(MODERATE, distance_scale_error=0.1).yaw_drift == MODERATE.yaw_drift
    assert customised(MODERATE) is MODERATE


def test_increments_are_the_books_and_rebuild_the_motion():
    motions = np.array([[0.3, 0.1, 0.5], [-0.3, 0.0, 0.0], [-0.2, 0.2, -0.4], [0.0, 0.0, 1.0], [0.0, 0.5, 0.0]])
    rot1, trans, rot2 = odometry_increments(motions)
    # Forward: δrot1 = atan2(Δy, Δx) - θ (θ = 0 in the robot's frame), δtrans, δrot2 = Δθ - δrot1.
    assert rot1[0] == pytest.approx(math.atan2(0.1, 0.3)) and trans[0] == pytest.approx(math.hypot(0.3, 0.1))
    assert rot2[0] == pytest.approx(0.5 - math.atan2(0.1, 0.3))
    # Backwards: no 180 deg turn, a negative translation along the reversed heading.
    assert (rot1[1], trans[1], rot2[1]) == pytest.approx((0.0, -0.3, 0.0))
    assert rot1[2] == pytest.approx(-math.pi / 4) and trans[2] == pytest.approx(-math.hypot(0.2, 0.2))
    assert (rot1[3], trans[3], rot2[3]) == pytest.approx((0.0, 0.0, 1.0))       # on the spot
    assert rot1[4] == pytest.approx(math.pi / 2) and trans[4] == pytest.approx(0.5)   # sideways: a quarter turn
    rebuilt = np.column_stack([trans * np.cos(rot1), trans * np.sin(rot1), se2.wrap(rot1 + rot2)])
    np.testing.assert_allclose(rebuilt, motions, atol=1e-12)
    # With no noise, bias or scale the model reports the truth exactly.
    exact = OdometryMotionModel("exact", (0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(exact.corrupt(motions, np.random.default_rng(0)), motions, atol=1e-12)


@pytest.mark.parametrize("noise", [PR_MODERATE, PR_BAD], ids=lambda n: n.name)
@pytest.mark.parametrize("motion", [(0.3, 0.05, 0.2), (0.5, -0.1, -0.6), (-0.25, 0.02, 0.1)],
                         ids=["left", "right", "backwards"])
def test_sampled_increments_mean_and_variance_are_the_formulas(noise, motion):
    """δ̂rot1 = δrot1 - ε(α1 δrot1² + α2 δtrans²), δ̂trans = (1 + s) δtrans - ε(α3 δtrans² +
    α4 (δrot1² + δrot2²)), δ̂rot2 = δrot2 + b |δtrans| - ε(α1 δrot2² + α2 δtrans²), ε(v) of
    variance v: means within 4 standard errors, variances within 4 standard errors of a
    normal sample variance (σ²·√(2/N))."""
    a1, a2, a3, a4 = noise.alpha
    dx, dy, dtheta = motion
    direction = math.atan2(dy, dx)
    backward = abs(direction) > math.pi / 2
    rot1 = direction - math.copysign(math.pi, direction) if backward else direction
    trans = -math.hypot(dx, dy) if backward else math.hypot(dx, dy)
    rot2 = dtheta - rot1
    expected_mean = (rot1, (1 + noise.distance_scale_error) * trans, rot2 + noise.yaw_bias * abs(trans))
    expected_var = (a1 * rot1 ** 2 + a2 * trans ** 2, a3 * trans ** 2 + a4 * (rot1 ** 2 + rot2 ** 2),
                    a1 * rot2 ** 2 + a2 * trans ** 2)
    samples = noise.sample_increments(np.broadcast_to(motion, (DRAWS, 3)), np.random.default_rng(11))
    for sample, mean, var in zip(samples, expected_mean, expected_var):
        assert sample.mean() == pytest.approx(mean, abs=4 * math.sqrt(var / DRAWS))
        assert sample.var() == pytest.approx(var, rel=4 * math.sqrt(2 / DRAWS))
    # The motion they make, component by component against the same draws.
    motions = noise.corrupt(np.broadcast_to(motion, (DRAWS, 3)), np.random.default_rng(11))
    r1, t, r2 = samples
    np.testing.assert_allclose(motions[:, 0], t * np.cos(r1), atol=1e-12)
    np.testing.assert_allclose(motions[:, 2], se2.wrap(r1 + r2), atol=1e-12)
    if backward:      # it still drives backwards (the sign of the book's 180 deg turn is gone)
        assert np.mean(motions[:, 0] < 0) > 0.99


def test_backwards_noise_is_that_of_driving_forwards():
    """The book's δrot1 of a backward step is 180 deg, whose α1·δrot1² would be a 0.7 rad
    spread at α1 0.05; reversed, backwards spreads as forwards does."""
    forward = PR_MODERATE.variances(np.array([0.3, 0.0, 0.0]))
    backward = PR_MODERATE.variances(np.array([-0.3, 0.0, 0.0]))
    np.testing.assert_allclose(forward, backward, rtol=0, atol=1e-15)
    assert forward[0] == pytest.approx(0.01 * 0.09)


def test_the_bias_and_the_scale_are_systematic():
    """With the alphas zero the model is its bias and scale only: after 20 m straight the
    heading is b·20 and every step 1 + s times as long."""
    noise = OdometryMotionModel("systematic", (0.0, 0.0, 0.0, 0.0), yaw_bias=0.01, distance_scale_error=0.03)
    true = np.column_stack([np.arange(101) * 0.2, np.zeros(101), np.zeros(101)])
    odometry = corrupt_poses(true, noise, np.random.default_rng(0))
    assert odometry[-1, 2] == pytest.approx(0.01 * 20.0, abs=1e-12)
    steps = se2.between(odometry[:-1], odometry[1:])
    np.testing.assert_allclose(np.hypot(steps[:, 0], steps[:, 1]), 0.2 * 1.03, atol=1e-12)
    # With the noise on, the mean over many runs is the same bias and scale.
    runs = np.broadcast_to([0.2, 0.0, 0.0], (20_000, 100, 3))
    odometry = integrate_motions(np.zeros(3), PR_MODERATE.corrupt(runs, np.random.default_rng(3)))
    heading = odometry[:, -1, 2]
    assert heading.mean() == pytest.approx(PR_MODERATE.yaw_bias * 20.0, abs=4 * heading.std() / math.sqrt(20_000))
    lengths = PR_MODERATE.sample_increments(runs, np.random.default_rng(4))[1]
    assert lengths.mean() / 0.2 - 1 == pytest.approx(0.01, abs=4 * lengths.std() / math.sqrt(lengths.size) / 0.2)


def test_zero_and_tiny_motion():
    for noise in (PR_MODERATE, PR_BAD):
        assert np.array_equal(noise.corrupt(np.zeros((50, 3)), np.random.default_rng(0)), np.zeros((50, 3)))
    # A step under 1 mm has no direction: δrot1 counts as 0, δrot2 as dθ (no α1·(90°)² spread).
    var_rot1, var_trans, var_rot2 = PR_MODERATE.variances(np.array([0.0, 0.0005, 0.1]))
    assert var_rot1 == pytest.approx(0.01 * 0.0005 ** 2)
    assert var_rot2 == pytest.approx(0.05 * 0.1 ** 2 + 0.01 * 0.0005 ** 2)
    assert var_trans == pytest.approx(0.03 * 0.0005 ** 2 + 0.01 * 0.1 ** 2)
    # Standing still between scans: the odometry does not move.
    true = np.zeros((60, 3))
    true[:20, 0] = np.arange(20) * 0.2
    true[20:40] = true[19]
    true[40:, 0] = true[19, 0] + np.arange(1, 21) * 0.2
    odometry = corrupt_poses(true, PR_BAD, np.random.default_rng(5))
    assert np.all(odometry[20:40] == odometry[19])


def test_pr_model_is_seeded_and_has_the_books_interface():
    true = np.column_stack([np.arange(50) * 0.3, np.zeros(50), np.linspace(0, 2, 50)])
    a = corrupt_poses(true, PR_MODERATE, np.random.default_rng(7))
    b = corrupt_poses(true, PR_MODERATE, np.random.default_rng(7))
    c = corrupt_poses(true, PR_MODERATE, np.random.default_rng(8))
    assert np.array_equal(a, b) and not np.allclose(a, c)
    # sample_motion_model_odometry(ū_{t-1}, ū_t, x_{t-1}): the odometry's step from x_{t-1}.
    previous, current, pose = np.array([1.0, 2.0, 0.3]), np.array([1.2, 2.1, 0.5]), np.array([-3.0, 0.0, 2.0])
    drawn = sample_motion_model_odometry(previous, current, pose, PR_MODERATE, np.random.default_rng(1))
    expected = se2.compose(pose, PR_MODERATE.corrupt(se2.between(previous, current), np.random.default_rng(1)))
    np.testing.assert_allclose(drawn, expected, atol=1e-12)
    exact = OdometryMotionModel("exact", (0.0, 0.0, 0.0, 0.0))
    np.testing.assert_allclose(sample_motion_model_odometry(previous, current, previous, exact,
                                                            np.random.default_rng(1)), current, atol=1e-12)
