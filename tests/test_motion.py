"""The motion prior without odometry: the hypotheses searched besides the constant
velocity (slam/motion.py), against poses composed by hand."""
import math

import numpy as np

from ndt2d_mapping.slam.motion import MotionConfig, predict, no_odometry_hypotheses


def test_a_thinned_log_gets_the_last_step_again_and_standing_still():
    """Scans a metre apart with irregular times (a log thinned by distance): the constant
    velocity over the time elapsed (here 2.5 times the last step's) is the prediction; the
    last step once more and the last pose are the other hypotheses."""
    config = MotionConfig()
    last = np.array([2.0, 1.0, math.pi / 2])
    step = np.array([1.0, 0.0, math.radians(20)])
    prediction, sxy, syaw = predict(config, last, None, None, velocity=(step, 2.0), elapsed=5.0)
    heading = math.pi / 2
    np.testing.assert_allclose(prediction, [2.0 + 2.5 * math.cos(heading), 1.0 + 2.5 * math.sin(heading),
                                            heading + 2.5 * step[2]], atol=1e-12)
    assert (sxy, syaw) == (config.no_odometry_stddev_xy, config.no_odometry_stddev_yaw)
    once, still = no_odometry_hypotheses(last, prediction, (step, 2.0), sxy, syaw)
    np.testing.assert_allclose(once, [2.0, 2.0, heading + step[2]], atol=1e-12)
    np.testing.assert_allclose(still, last)


def test_a_laser_at_its_own_rate_has_one_hypothesis():
    """40 Hz, 1.25 cm a scan: the three hypotheses lie within the prior's deviation of one
    another, and only the constant velocity is searched."""
    last = np.array([0.0, 0.0, 0.3])
    step = np.array([0.0125, 0.0, 0.01])
    prediction, sxy, syaw = predict(MotionConfig(), last, None, None, velocity=(step, 0.025), elapsed=0.025)
    assert no_odometry_hypotheses(last, prediction, (step, 0.025), sxy, syaw) == []


def test_turning_on_the_spot_keeps_standing_still_apart_by_its_heading():
    """A robot turning 40 deg a scan on the spot: the last step once more is the constant
    velocity itself (no time stamps: dt 0), standing still differs by the heading only."""
    last = np.array([1.0, -1.0, 0.0])
    step = np.array([0.0, 0.0, math.radians(40)])
    prediction, sxy, syaw = predict(MotionConfig(), last, None, None, velocity=(step, 0.0), elapsed=0.0)
    np.testing.assert_allclose(prediction, [1.0, -1.0, math.radians(40)], atol=1e-12)
    (still,) = no_odometry_hypotheses(last, prediction, (step, 0.0), sxy, syaw)
    np.testing.assert_allclose(still, last)
