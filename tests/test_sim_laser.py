"""The simulated laser against analytic ranges in a box room (no ROS master)."""
import math

import numpy as np
import pytest

from helpers import box, box_room, exact_config, robot_urdf, room_ranges
from ndt2d_mapping.sim.simulation import Simulation
from ndt2d_mapping.sim.world import World

HALF_X, HALF_Y = 4.0, 3.0


def first_scan(sim, seconds=1.0):
    scans = [o.scan for o in sim.run(seconds) if o.scan is not None]
    assert scans, "no scan within {} s".format(seconds)
    return scans[-1]


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (1.5, -0.7, 0.6), (-2.2, 1.1, -2.5)])
def test_ranges_match_the_analytic_distances_to_the_walls(pose):
    with Simulation(box_room(HALF_X, HALF_Y), robot_urdf(), exact_config(rolling_scan=False), spawn=pose) as sim:
        scan = first_scan(sim)
        x, y, yaw = sim.true_pose()
    assert abs(x - pose[0]) < 2e-3 and abs(y - pose[1]) < 2e-3
    angles = yaw + scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))
    expected = room_ranges(x, y, angles, HALF_X, HALF_Y)
    assert np.all(np.isfinite(scan.ranges))
    np.testing.assert_allclose(scan.ranges, expected, atol=2e-3)


def test_angle_conventions():
    """720 rays over 360 deg, the first at angle_min = -pi (behind), no duplicated ray;
    ray 360 points along the robot's +x."""
    with Simulation(box_room(HALF_X, HALF_Y), robot_urdf(), exact_config(rolling_scan=False), spawn=(1.0, 0.0, 0.0)) as sim:
        scan = first_scan(sim)
    assert len(scan.ranges) == 720
    assert scan.angle_min == pytest.approx(-math.pi)
    assert scan.angle_increment == pytest.approx(2 * math.pi / 720)
    last = scan.angle_min + scan.angle_increment * 719
    assert last == pytest.approx(math.pi - 2 * math.pi / 720)   # not +pi: no ray twice
    assert scan.ranges[360] == pytest.approx(HALF_X - 1.0, abs=2e-3)   # ahead: east wall
    assert scan.ranges[0] == pytest.approx(HALF_X + 1.0, abs=2e-3)     # behind: west wall
    assert scan.ranges[540] == pytest.approx(HALF_Y, abs=2e-3)         # +90 deg: left, north wall
    assert scan.ranges[180] == pytest.approx(HALF_Y, abs=2e-3)         # -90 deg: right, south wall


def test_rays_that_hit_nothing_are_inf_and_hits_respect_range_limits():
    """One wall 5 m ahead in an open world: rays away from it give +inf (REP 117)."""
    world = World("one_wall", [box(5.1, 0.0, 0.2, 4.0)])
    with Simulation(world, robot_urdf(), exact_config(rolling_scan=False, range_max=8.0), spawn=(0, 0, 0)) as sim:
        scan = first_scan(sim)
    angles = scan.angle_min + scan.angle_increment * np.arange(720)
    ahead = np.abs(angles) < math.atan2(1.9, 5.0)
    behind = np.abs(angles) > math.pi / 2
    assert np.all(np.isfinite(scan.ranges[ahead]))
    np.testing.assert_allclose(scan.ranges[ahead], 5.0 / np.cos(angles[ahead]), atol=2e-3)
    assert np.all(np.isposinf(scan.ranges[behind]))
    finite = scan.ranges[np.isfinite(scan.ranges)]
    assert finite.min() >= scan.range_min and finite.max() <= scan.range_max


def test_quantisation_and_noise():
    """Ranges are multiples of 0.01 m; the noise has the configured standard deviation."""
    config = exact_config(rolling_scan=False, range_resolution=0.01, range_noise_stddev=0.03)
    with Simulation(box_room(HALF_X, HALF_Y), robot_urdf(), config, spawn=(0.3, 0.2, 0.1)) as sim:
        scans = [o.scan for o in sim.run(3.0) if o.scan is not None]
        x, y, yaw = sim.true_pose()
    ranges = np.concatenate([s.ranges for s in scans]).astype(float)
    np.testing.assert_allclose(ranges / 0.01, np.round(ranges / 0.01), atol=1e-3)
    angles = yaw + scans[0].angle_min + scans[0].angle_increment * np.arange(720)
    errors = ranges - np.tile(room_ranges(x, y, angles, HALF_X, HALF_Y), len(scans))
    # Rounding to 0.01 adds variance 0.01^2/12 to the 0.03^2 of the noise.
    assert np.std(errors) == pytest.approx(math.sqrt(0.03 ** 2 + 0.01 ** 2 / 12), rel=0.05)
    assert abs(np.mean(errors)) < 0.003


def test_scan_timing_fields():
    with Simulation(box_room(), robot_urdf(), exact_config(rolling_scan=True)) as sim:
        scans = [o.scan for o in sim.run(1.15) if o.scan is not None]
    # Scans start at multiples of 0.1 s (0.1 ... 1.0) and are published when their sweep ends.
    assert len(scans) == 10
    assert all(s.scan_time == pytest.approx(0.1) for s in scans)
    assert all(s.time_increment == pytest.approx(0.1 / 720) for s in scans)
    stamps = np.array([s.stamp for s in scans])
    np.testing.assert_allclose(stamps, 0.1 * np.arange(1, 11), atol=1e-9)
    with Simulation(box_room(), robot_urdf(), exact_config(rolling_scan=False)) as sim:
        scan = first_scan(sim)
    assert scan.time_increment == 0.0 and scan.scan_time == pytest.approx(0.1)


def test_rolling_scan_casts_each_ray_from_the_pose_of_its_own_moment():
    """Turning at 1 rad/s, ray i is cast from the heading the robot had at
    stamp + i * time_increment; ranges agree with the analytic ones from those poses."""
    with Simulation(box_room(HALF_X, HALF_Y), robot_urdf(), exact_config(rolling_scan=True)) as sim:
        for _ in range(int(2.0 * 240)):
            sim.set_command(0.0, 1.0)
            out = sim.step()
        scans = []
        while len(scans) < 2:
            sim.set_command(0.0, 1.0)
            out = sim.step()
            if out.scan is not None:
                scans.append((out.scan, out.scan_truth))
    scan, poses = scans[-1]
    yaw = np.unwrap(poses[:, 2])
    # Heading grows by about 1 rad/s * 0.1 s over the sweep, linearly in the ray index.
    assert yaw[-1] - yaw[0] == pytest.approx(1.0 * 0.1 * 719 / 720, rel=0.03)
    slope = np.polyfit(np.arange(720), yaw, 1)[0]
    assert slope == pytest.approx(1.0 * scan.time_increment, rel=0.03)
    angles = poses[:, 2] + scan.angle_min + scan.angle_increment * np.arange(720)
    expected = room_ranges(poses[:, 0], poses[:, 1], angles, HALF_X, HALF_Y)
    np.testing.assert_allclose(scan.ranges, expected, atol=2e-3)
    # ...which a single pose for the whole sweep cannot explain (the thesis's doubled walls).
    single = room_ranges(poses[-1, 0], poses[-1, 1], poses[-1, 2] + scan.angle_min
                         + scan.angle_increment * np.arange(720), HALF_X, HALF_Y)
    assert np.max(np.abs(scan.ranges - single)) > 0.1


def test_two_stage_casting_gives_the_ranges_of_one_pass():
    """The laser casts each ray first to a little beyond its previous range, then the
    misses over the rest: the ranges must be exactly those of one full-length cast (done
    here with PyBullet directly, from the laser poses the scan reports), whatever moves:
    driving, turning, an obstacle appearing and going away behind the robot."""
    from ndt2d_mapping.sim.simulation import WORLD_GROUP

    world = World("corridor", [box(0.0, 2.0, 30.0, 0.2, name="north"), box(0.0, -2.0, 30.0, 0.2, name="south"),
                               box(12.0, 0.0, 0.2, 3.8, name="end"), box(3.0, 1.0, 0.4, 0.4, name="pillar")])
    with Simulation(world, robot_urdf(), exact_config(), spawn=(-3.0, 0.0, 0.0)) as sim:
        p, cid = sim._p, sim._client
        laser_z = sim.geometry.laser_offset[2]
        checked = seconds_turning = 0
        for step in range(240 * 8):
            if step % 24 == 0:
                turning = (step // 240) % 3 == 2          # every third second a turn on the spot
                sim.set_command(0.0 if turning else 0.8, 2.0 if turning else 0.0)
                seconds_turning += turning
            out = sim.step()
            if out.scan is None:
                continue
            scan = out.scan
            x, y, yaw = out.scan_truth.T
            angles = yaw + scan.angle_min + scan.angle_increment * np.arange(len(scan.ranges))
            direction = np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)])
            origin = np.column_stack([x, y, np.full_like(x, laser_z)])
            results = p.rayTestBatch(origin + direction * scan.range_min, origin + direction * scan.range_max,
                                     collisionFilterMask=WORLD_GROUP, physicsClientId=cid)
            expected = np.array([scan.range_min + r[2] * (scan.range_max - scan.range_min) if r[0] >= 0 else np.inf
                                 for r in results])
            assert np.array_equal(np.isinf(scan.ranges), np.isinf(expected))
            np.testing.assert_allclose(scan.ranges[np.isfinite(expected)], expected[np.isfinite(expected)], atol=1e-5)
            checked += 1
    assert checked >= 75 and seconds_turning >= 2
