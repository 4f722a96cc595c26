"""The one home of the laser pose per ray: from transforms and from odometry."""
import math

import numpy as np

from ndt2d_mapping import laser_poses, se2
from ndt2d_mapping.poses import PoseHistory
from ndt2d_mapping.scan import ScanData


def sweep(beams=90, time_increment=0.1 / 90):
    return ScanData(stamp=5.0, ranges=np.ones(beams), angle_min=-math.pi, angle_max=math.pi * (1 - 2 / beams),
                    angle_increment=2 * math.pi / beams, time_increment=time_increment, frame_id="laser")


def test_from_lookups_interpolates_between_the_first_middle_and_last_ray():
    asked = []

    def lookup(fixed, frame, t):      # the laser turns at 1 rad/s and drives at 2 m/s along x
        asked.append((fixed, frame, t))
        return 2.0 * (t - 5.0), 0.0, 1.0 * (t - 5.0), 0.01

    scan = sweep()
    poses, tilt = laser_poses.from_lookups(scan, lookup, "odom")
    last = scan.stamp + scan.time_increment * (len(scan.ranges) - 1)
    assert [a[2] for a in asked] == [scan.stamp, (scan.stamp + last) / 2, last] and tilt == 0.01
    times = scan.stamp + scan.time_increment * np.arange(len(scan.ranges))
    np.testing.assert_allclose(poses[:, 0], 2.0 * (times - 5.0), atol=1e-12)
    np.testing.assert_allclose(poses[:, 2], times - 5.0, atol=1e-12)
    still, _ = laser_poses.from_lookups(sweep(time_increment=0.0), lookup, "odom")
    assert still.shape == (3,)


def test_from_odometry_applies_the_mounting():
    history = PoseHistory()
    for t in np.arange(4.9, 5.3, 0.02):
        history.append(t, (t - 5.0, 0.5, math.pi / 2))
    mounting = (0.2, 0.0, 0.1)
    poses = laser_poses.from_odometry(sweep(), history, mounting)
    base = laser_poses.ray_poses(sweep(), history)
    np.testing.assert_allclose(poses, se2.compose(base, np.array(mounting)), atol=1e-12)
    # Facing +y, the laser 0.2 m ahead of the base is 0.2 m further in y.
    np.testing.assert_allclose(poses[0, :2] - base[0, :2], (0.0, 0.2), atol=1e-12)
    np.testing.assert_array_equal(laser_poses.mounted(base, (0.0, 0.0, 0.0)), base)
