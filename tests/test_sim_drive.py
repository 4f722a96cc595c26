"""The differential drive and its odometry (no ROS master)."""
import math
from dataclasses import replace

import numpy as np
import pytest

from helpers import box_room, exact_config, robot_urdf
from ndt2d_mapping.sim.config import OdometryNoise, SimulatorConfig
from ndt2d_mapping.sim.simulation import Simulation


def drive(sim, linear, angular, seconds):
    """Send a command every 0.1 s for ``seconds`` (as a teleop would), then stop."""
    steps = int(round(seconds * sim.config.physics_rate))
    for i in range(steps):
        if i % 24 == 0:
            sim.set_command(linear, angular)
        sim.step()
    sim.set_command(0.0, 0.0)
    sim.run(1.0)  # come to rest


def yaw_change(before, after):
    return math.remainder(after - before, 2 * math.pi)


def test_half_a_metre_per_second_for_two_seconds_moves_about_one_metre():
    with Simulation(box_room(8, 8), robot_urdf(), exact_config()) as sim:
        sim.run(0.5)
        x0, y0, yaw0 = sim.true_pose()
        drive(sim, 0.5, 0.0, 2.0)
        x1, y1, yaw1 = sim.true_pose()
        odom = sim.odometry().pose
    # 2 s at 0.5 m/s with a 1 m/s^2 ramp up and down: 1.0 m (the ramps cancel).
    assert math.hypot(x1 - x0, y1 - y0) == pytest.approx(1.0, abs=0.03)
    assert abs(y1 - y0) < 0.01 and abs(yaw_change(yaw0, yaw1)) < 0.01
    # Ideal odometry from the wheel encoders agrees with the ground truth.
    assert odom[0] == pytest.approx(x1, abs=0.01) and odom[1] == pytest.approx(y1, abs=0.01)


def test_one_radian_per_second_for_pi_seconds_turns_about_pi():
    with Simulation(box_room(8, 8), robot_urdf(), exact_config()) as sim:
        sim.run(0.5)
        x0, y0, yaw0 = sim.true_pose()
        drive(sim, 0.0, 1.0, math.pi)
        x1, y1, yaw1 = sim.true_pose()
        odom = sim.odometry().pose
    turned = yaw_change(yaw0, yaw1) % (2 * math.pi)
    assert turned == pytest.approx(math.pi, abs=0.05)
    assert math.hypot(x1 - x0, y1 - y0) < 0.02  # on the spot
    assert abs(yaw_change(odom[2], yaw1)) < 0.01


def test_the_robot_stops_without_a_new_command_for_half_a_second():
    with Simulation(box_room(8, 8), robot_urdf(), exact_config()) as sim:
        sim.run(0.2)
        sim.set_command(0.5, 0.0)
        sim.run(3.0)   # one command only: 0.5 s at most, then the watchdog stops it
        x, _, _ = sim.true_pose()
        linear, angular = sim.true_twist()
    # Ramp to 0.5 m/s (0.5 s, 0.125 m) lasts until the 0.5 s timeout, then ramps down (0.125 m).
    assert x == pytest.approx(0.25, abs=0.03)
    assert abs(linear) < 1e-3 and abs(angular) < 1e-3


def test_commands_are_clamped_and_non_finite_ones_refused():
    with Simulation(box_room(8, 8), robot_urdf(), exact_config()) as sim:
        limits = sim.config.drive
        assert sim.set_command(10.0, -10.0) == (limits.max_linear_speed, -limits.max_angular_speed)
        with pytest.raises(ValueError):
            sim.set_command(float("nan"), 0.0)
        with pytest.raises(ValueError):
            sim.set_command(0.0, float("inf"))
        for _ in range(3 * 240):
            if _ % 24 == 0:
                sim.set_command(10.0, 0.0)
            sim.step()
        linear, _ = sim.true_twist()
    assert linear == pytest.approx(limits.max_linear_speed, rel=0.02)


def drive_north(config, seconds=3.0):
    """Spawned facing +y, drive forward at 0.5 m/s; the last odometry, truth, travel."""
    with Simulation(box_room(8, 8), robot_urdf(), config, spawn=(0.0, 0.0, math.pi / 2)) as sim:
        sim.run(0.3)
        for i in range(int(240 * seconds)):
            if i % 24 == 0:
                sim.set_command(0.5, 0.0)
            out = sim.step()
            if out.odometry is not None:
                last = out.odometry
        return last, sim.true_pose(), sim._odom_travel


def test_odometry_twist_is_in_the_child_frame():
    odom, truth, _ = drive_north(exact_config())
    # Facing +y and driving forward: the twist is +x in the robot's own frame.
    assert odom.linear == pytest.approx(0.5, abs=0.01) and abs(odom.angular) < 0.01
    assert math.hypot(odom.pose[0] - truth[0], odom.pose[1] - truth[1]) < 0.01
    assert abs(yaw_change(odom.pose[2], truth[2])) < 0.005


def test_yaw_drift_adds_the_configured_heading_error_per_metre():
    drift = replace(SimulatorConfig(), odometry_noise=OdometryNoise(wheel_slip_stddev=0.0, yaw_drift=0.02))
    odom, truth, travel = drive_north(drift)
    assert travel == pytest.approx(1.4, abs=0.1)
    assert yaw_change(truth[2], odom.pose[2]) == pytest.approx(0.02 * travel, abs=0.003)


def test_wheel_slip_noise_is_seeded_and_grows_the_covariance():
    slip = replace(SimulatorConfig(), odometry_noise=OdometryNoise(wheel_slip_stddev=0.01, yaw_drift=0.0))
    odom_a, truth_a, _ = drive_north(slip)
    odom_b, _, _ = drive_north(slip)
    odom_c, _, _ = drive_north(replace(slip, seed=7))
    ideal, _, _ = drive_north(exact_config())
    assert odom_a.pose == odom_b.pose                 # same seed, same run
    assert odom_a.pose != odom_c.pose                 # another seed, another run
    assert math.hypot(odom_a.pose[0] - truth_a[0], odom_a.pose[1] - truth_a[1]) > 1e-4
    assert np.all(np.diag(odom_a.pose_covariance)[[0, 1, 5]] > np.diag(ideal.pose_covariance)[[0, 1, 5]])


def test_reset_returns_to_the_spawn_pose():
    with Simulation(box_room(8, 8), robot_urdf(), exact_config(), spawn=(1.0, -1.0, 0.5)) as sim:
        drive(sim, 0.5, 0.5, 1.0)
        assert math.hypot(sim.true_pose()[0] - 1.0, sim.true_pose()[1] + 1.0) > 0.2
        t = sim.time
        sim.reset()
        sim.run(0.2)
        x, y, yaw = sim.true_pose()
        assert (x, y) == pytest.approx((1.0, -1.0), abs=0.005) and yaw == pytest.approx(0.5, abs=0.005)
        assert sim.odometry().pose == pytest.approx((1.0, -1.0, 0.5), abs=0.005)
        assert sim.time > t   # time goes on


def test_the_watchdog_counts_the_moving_commands_it_stops():
    with Simulation(box_room(8, 8), robot_urdf(), exact_config()) as sim:
        sim.set_command(0.3, 0.0)
        sim.run(1.0)                        # one command: stopped 0.5 s later
        assert sim.command_timeouts == 1
        sim.set_command(0.0, 0.0)
        sim.run(1.0)                        # a stop that expires is no event
        drive(sim, 0.3, 0.2, 1.0)           # repeated at 10 Hz, then a zero command
        assert sim.command_timeouts == 1


@pytest.mark.parametrize("before, slide", [("spawned", 1e-5), ("after_driving", 2e-4)])
def test_a_stopped_robot_stands_still(before, slide):
    """Under a zero command the wheels are held: PyBullet's velocity motor alone let them
    creep (0.0023 / 0.0008 rad/s: in 5 s the robot moved 0.4 mm and turned 0.06 deg), and
    with noisy odometry that creep's travel moved the odometry's heading before the first
    scan.  What is left after driving is the contacts' slide (friction anchors hold only
    contacts made while stopped): 0.09 mm in 5 s."""
    noisy = replace(exact_config(), ideal_odometry=False, odometry_level="realistic")
    with Simulation(box_room(8, 8), robot_urdf(), noisy, spawn=(0.0, 0.0, 0.3)) as sim:
        if before == "after_driving":
            drive(sim, 0.6, 0.8, 1.5)          # then an abrupt stop
        sim.run(0.5)                           # settled on its wheels
        pose, odometry, wheels = sim.true_pose(), sim.odometry().pose, sim.wheel_states()[0]
        sim.run(5.0)
        after = sim.true_pose()
        assert math.hypot(after[0] - pose[0], after[1] - pose[1]) < slide
        assert abs(math.degrees(yaw_change(pose[2], after[2]))) < 0.003
        assert np.abs(sim.wheel_states()[0] - wheels).max() < 1e-4
        assert sim.odometry().pose == pytest.approx(odometry, abs=1e-6)
