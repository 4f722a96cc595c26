"""Unit tests of ndt2d_mapping.nodes.bag_io and the carmen_to_bag command: CARMEN log →
bag → records round trips (tf path), bags written here with rosbag (odometry path,
interpolation per beam, skipped topics), truncated and broken bags.  rosbag's Python
API needs no ROS master."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
import rosbag
import rospy
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu, LaserScan
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from ndt2d_mapping.commands import carmen_to_bag as carmen_to_bag_command
from ndt2d_mapping.errors import LogFormatError
from ndt2d_mapping.nodes.bag_io import BagLog, bag_records, carmen_to_bag
from ndt2d_mapping.nodes.conversions import quaternion_to_yaw, yaw_to_quaternion

from helpers import posed
from test_carmen import flaser_line, odom_line, param_line, write_log

OFFSET = 0.2     # robot_frontlaser_offset of the generated logs


def carmen_lines(count=20, seed=1):
    """A log: PARAMs, an ODOM before every FLASER (181 beams, some without return), NEFF
    lines in between; the robot drives along a curve."""
    rng = np.random.default_rng(seed)
    lines = ["# generated", param_line("robot_frontlaser_offset", OFFSET), param_line("robot_front_laser_max", "40.0")]
    for i in range(count):
        t = 500.0 + 0.2 * i
        pose = (0.3 * i, 0.1 * i * i, 0.05 * i - 0.4)
        odom = (pose[0] + 0.01, pose[1] - 0.02, pose[2] + 0.003)
        ranges = rng.uniform(0.5, 10.0, 181)
        ranges[i % 181] = 45.0        # no return
        lines.append(odom_line(odom, 0.5, 0.1, t - 0.05))
        lines.append(flaser_line(ranges, pose, odom, t))
        if i % 5 == 0:
            lines.append("NEFF 1 2 3 {} testhost 0".format(t))
    return lines


def parsed_flasers(lines):
    out = []
    for line in lines:
        if line.startswith("FLASER"):
            parts = line.split()
            n = int(parts[1])
            ranges = np.array([float(v) for v in parts[2:2 + n]])
            values = [float(v) for v in parts[2 + n:2 + n + 7]]
            out.append((ranges, tuple(values[0:3]), tuple(values[3:6]), values[6]))
    return out


def compose(pose, offset):
    x, y, th = pose
    ox, oy, oth = offset
    return np.array([x + ox * math.cos(th) - oy * math.sin(th), y + ox * math.sin(th) + oy * math.cos(th), th + oth])


def wrap(angle):
    return math.remainder(angle, 2 * math.pi)


# --------------------------------------------------------------------- CARMEN → bag → records
def test_carmen_to_bag_round_trip_with_tf(tmp_path):
    lines = carmen_lines()
    log_path = write_log(tmp_path / "run.log", lines)
    bag_path = str(tmp_path / "run.bag")
    log, scans = carmen_to_bag(log_path, bag_path)
    assert scans == 20
    assert log.skipped == {"NEFF": 4}
    assert not os.path.exists(bag_path + ".part")
    flasers = parsed_flasers(lines)

    # What the bag holds.
    with rosbag.Bag(bag_path) as bag:
        info = bag.get_type_and_topic_info().topics
        assert {k: (v.msg_type, v.message_count) for k, v in info.items()} == {
            "/laser": ("sensor_msgs/LaserScan", 20), "/odom": ("nav_msgs/Odometry", 20),
            "/tf": ("tf2_msgs/TFMessage", 20), "/tf_static": ("tf2_msgs/TFMessage", 1)}
        static = [(m, h) for _, m, _, h in bag.read_messages(topics=["/tf_static"], return_connection_header=True)]
        tfs = [m.transforms[0] for _, m, _ in bag.read_messages(topics=["/tf"])]
        odoms = [m for _, m, _ in bag.read_messages(topics=["/odom"])]
    (static_msg, header), = static
    assert header["latching"] in ("1", b"1")      # (rosbag reads header values back as bytes)
    mount = static_msg.transforms[0]
    assert (mount.header.frame_id, mount.child_frame_id) == ("base_footprint", "laser")
    assert (mount.transform.translation.x, mount.transform.translation.y) == (OFFSET, 0.0)
    assert quaternion_to_yaw(mount.transform.rotation) == 0.0
    for tf, (_, pose, _, stamp) in zip(tfs, flasers):
        assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_footprint")
        assert tf.header.stamp.to_sec() == pytest.approx(stamp, abs=1e-6)
        robot = (tf.transform.translation.x, tf.transform.translation.y, quaternion_to_yaw(tf.transform.rotation))
        # base_footprint ⊕ mounting = FLASER's logged pose (the laser's): by hand,
        # x_r + 0.2 cos θ = x, y_r + 0.2 sin θ = y.
        assert robot[0] + OFFSET * math.cos(robot[2]) == pytest.approx(pose[0], abs=1e-9)
        assert robot[1] + OFFSET * math.sin(robot[2]) == pytest.approx(pose[1], abs=1e-9)
        assert wrap(robot[2] - pose[2]) == pytest.approx(0.0, abs=1e-9)
    for msg, (_, _, odom, stamp) in zip(odoms, flasers):
        assert msg.header.stamp.to_sec() == pytest.approx(stamp - 0.05, abs=1e-6)
        assert (msg.pose.pose.position.x, msg.pose.pose.position.y) == pytest.approx(odom[:2])
        assert quaternion_to_yaw(msg.pose.pose.orientation) == pytest.approx(odom[2])
        assert (msg.twist.twist.linear.x, msg.twist.twist.angular.z) == pytest.approx((0.5, 0.1))

    # Reading it back.
    blog = BagLog()
    records, missing = posed(bag_records(bag_path, log=blog))
    assert len(records) == 20 and missing == 0 and blog.skipped == {} and blog.error is None
    assert blog.messages == 61
    for (scan, poses), (ranges, pose, _, stamp) in zip(records, flasers):
        expected = ranges.astype(np.float32).astype(float)
        expected[ranges >= 40.0] = np.inf
        assert np.array_equal(scan.ranges, expected)
        assert scan.angle_min == pytest.approx(-math.pi / 2, abs=1e-6)
        assert scan.angle_increment == pytest.approx(math.pi / 180, abs=1e-7)
        assert scan.stamp == pytest.approx(stamp, abs=1e-6)
        assert poses.shape == (3,)          # time_increment 0: one pose for the scan
        # (tf looks the pose up at the stamp rounded to 1 ns: 1.5 m/s x 1 ns)
        assert poses[:2] == pytest.approx(pose[:2], abs=1e-6)
        assert wrap(poses[2] - pose[2]) == pytest.approx(0.0, abs=1e-6)


def test_carmen_to_bag_with_odometry_poses(tmp_path):
    lines = carmen_lines(count=5)
    log_path = write_log(tmp_path / "run.log", lines)
    bag_path = str(tmp_path / "run.bag")
    carmen_to_bag(log_path, bag_path, pose="odometry", laser_topic="/front_scan", odom_topic="/wheels")
    records, _ = posed(bag_records(bag_path))
    assert len(records) == 5
    for (_, poses), (_, _, odom, _) in zip(records, parsed_flasers(lines)):
        # The odometry pose is the robot's centre: the laser 0.2 m ahead of it.
        assert poses == pytest.approx(compose(odom, (OFFSET, 0.0, 0.0)), abs=1e-6)
    with pytest.raises(ValueError):
        carmen_to_bag(log_path, bag_path, pose="truth")


def test_carmen_to_bag_on_a_bad_log(tmp_path):
    lines = carmen_lines(count=6)
    lines.insert(8, "FLASER 181 1.0 2.0")            # line 9, a cut line after the second scan
    log_path = write_log(tmp_path / "bad.log", lines)
    bag_path = str(tmp_path / "bad.bag")
    with pytest.raises(LogFormatError) as caught:
        carmen_to_bag(log_path, bag_path)
    assert "line 9" in str(caught.value)
    assert not os.path.exists(bag_path) and not os.path.exists(bag_path + ".part")   # no half bag left
    log, scans = carmen_to_bag(log_path, bag_path, keep_partial=True)
    assert scans == 2 and "line 9" in log.error
    assert len(list(bag_records(bag_path))) == 2


def test_carmen_to_bag_command(tmp_path, capsys):
    log_path = write_log(tmp_path / "run.log", carmen_lines(count=4))
    bag_path = str(tmp_path / "out.bag")
    assert carmen_to_bag_command.main([log_path, bag_path]) == 0
    out = capsys.readouterr().out
    assert "4 scans on /laser" in out and "NEFF x1" in out
    assert len(list(bag_records(bag_path))) == 4
    assert carmen_to_bag_command.main([str(tmp_path / "missing.log"), bag_path]) == 2
    assert "missing.log" in capsys.readouterr().err
    assert carmen_to_bag_command.main([log_path, bag_path, "--fov", "7"]) == 2
    assert "--fov" in capsys.readouterr().err
    (tmp_path / "a_file").write_text("not a folder")
    nowhere = str(tmp_path / "a_file" / "out.bag")       # its folder cannot exist
    assert carmen_to_bag_command.main([log_path, nowhere]) == 2
    assert "cannot write" in capsys.readouterr().err
    # --fov in radians with the log's no-return range (PARAM robot_front_laser_max 40).
    assert carmen_to_bag_command.main([log_path, bag_path, "--fov", "3.0"]) == 0
    (scan, _), = list(bag_records(bag_path))[:1]
    assert scan.angle_min == pytest.approx(-1.5, abs=1e-6) and scan.range_max == pytest.approx(40.0)
    assert np.isinf(scan.ranges).sum() == 1


# --------------------------------------------------------------------- bags written here
ODOM_T0 = 100.0


def odom_truth(t):
    """The robot's true motion: x = t'², y = sin t', yaw = 0.3 t' (t' = t - ODOM_T0)."""
    s = t - ODOM_T0
    return np.array([s * s, np.sin(s), 0.3 * s])


def write_test_bag(path, static_mount=None, chunk_threshold=768 * 1024, scans=10, odom=True, beams=11,
                   odom_count=None):
    """/scan LaserScan at 5 Hz with a 0.1 s sweep (time_increment > 0), /odom Odometry
    at 10 Hz, /chatter String and /imu Imu (unused), an optional /tf_static
    base_link → laser; no /tf."""
    with rosbag.Bag(str(path), "w", chunk_threshold=chunk_threshold) as bag:
        if static_mount is not None:
            tf = TransformStamped()
            tf.header.stamp = rospy.Time.from_sec(ODOM_T0)
            tf.header.frame_id, tf.child_frame_id = "base_link", "laser"
            tf.transform.translation.x, tf.transform.translation.y = static_mount[:2]
            tf.transform.rotation = yaw_to_quaternion(static_mount[2])
            bag.write("/tf_static", TFMessage([tf]), rospy.Time.from_sec(ODOM_T0))
        events = []
        if odom:
            for k in range(odom_count or scans * 2 + 6):
                events.append((ODOM_T0 + 0.1 * k, "odom"))
        for k in range(scans):
            events.append((ODOM_T0 + 0.3 + 0.2 * k, "scan"))
        for k in range(3):
            events.append((ODOM_T0 + 0.5 * k + 0.01, "chatter"))
            events.append((ODOM_T0 + 0.5 * k + 0.02, "imu"))
        for t, kind in sorted(events):
            stamp = rospy.Time.from_sec(t)
            if kind == "odom":
                msg = Odometry()
                msg.header.stamp = stamp
                msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
                x, y, yaw = odom_truth(t)
                msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
                msg.pose.pose.orientation = yaw_to_quaternion(yaw)
                bag.write("/odom", msg, stamp)
            elif kind == "scan":
                msg = LaserScan()
                msg.header.stamp = stamp
                msg.header.frame_id = "laser"
                msg.angle_min, msg.angle_increment = -1.0, 0.2
                msg.angle_max = -1.0 + 0.2 * (beams - 1)
                msg.time_increment = 0.01
                msg.scan_time = 0.2
                msg.range_min, msg.range_max = 0.1, 30.0
                msg.ranges = [1.0 + 0.1 * i + (t - ODOM_T0) for i in range(beams)]
                bag.write("/scan", msg, stamp)
            elif kind == "chatter":
                bag.write("/chatter", String(data="hello"), stamp)
            else:
                bag.write("/imu", Imu(), stamp)


@pytest.mark.parametrize("mount", [None, (0.1, 0.05, 0.2)], ids=["no-mount", "tf_static-mount"])
def test_odometry_poses_are_interpolated_per_beam(tmp_path, mount):
    path = tmp_path / "odom.bag"
    write_test_bag(path, static_mount=mount)
    log = BagLog()
    records, missing = posed(bag_records(str(path), log=log))
    assert len(records) == 10 and missing == 0
    assert log.skipped == {"std_msgs/String": 3, "sensor_msgs/Imu": 3}
    odom_t = ODOM_T0 + 0.1 * np.arange(26)
    samples = np.array([odom_truth(t) for t in odom_t])
    for k, (scan, poses) in enumerate(records):
        t0 = ODOM_T0 + 0.3 + 0.2 * k
        assert scan.stamp == pytest.approx(t0, abs=1e-6)
        assert poses.shape == (11, 3)
        beam_t = t0 + 0.01 * np.arange(11)
        # By hand: linear interpolation between the two odometry samples around each beam
        # (x = t'² is not linear, so this differs from the true pose between samples).
        base = np.column_stack([np.interp(beam_t, odom_t, samples[:, i]) for i in range(3)])
        assert not np.allclose(base[:, 0], (beam_t - ODOM_T0) ** 2)
        expected = base if mount is None else np.array([compose(p, mount) for p in base])
        assert poses == pytest.approx(expected, abs=1e-6)


def test_scans_outside_the_odometry_have_no_pose(tmp_path):
    # Odometry covers 100.0 .. 102.5 s; scans run to 100.3 + 0.2 * 14 = 103.1 s.
    path = tmp_path / "odom.bag"
    write_test_bag(path, scans=15, odom_count=26)
    log = BagLog()
    records, missing = posed(bag_records(str(path), log=log))
    # A scan is posed while its last beam (stamp + 0.1 s) is at most 0.05 s past 102.5 s:
    # stamps up to 102.45, i.e. k <= 10 (102.3); k = 11 (102.5) ends at 102.6: no pose.
    assert len(records) == 11 and missing == 4


def test_bag_without_poses_or_scans(tmp_path):
    path = tmp_path / "nopose.bag"
    write_test_bag(path, odom=False)
    with pytest.raises(LogFormatError) as caught:
        list(bag_records(str(path)))
    assert "no /tf and no nav_msgs/Odometry" in str(caught.value) and str(path) in str(caught.value)
    with pytest.raises(LogFormatError) as caught:
        list(bag_records(str(path), topic="/laser"))
    assert "no topic '/laser'" in str(caught.value) and "/scan" in str(caught.value)
    with pytest.raises(LogFormatError) as caught:
        list(bag_records(str(path), topic="/chatter"))
    assert "not a LaserScan topic: '/chatter'" in str(caught.value)
    empty = tmp_path / "empty.bag"
    with rosbag.Bag(str(empty), "w") as bag:
        bag.write("/chatter", String(data="x"), rospy.Time.from_sec(1.0))
    with pytest.raises(LogFormatError) as caught:
        list(bag_records(str(empty)))
    assert "no sensor_msgs/LaserScan topic" in str(caught.value) and "/chatter" in str(caught.value)


def test_tf_without_the_fixed_frame_counts_scans_without_pose(tmp_path):
    log_path = write_log(tmp_path / "run.log", carmen_lines(count=3))
    bag_path = str(tmp_path / "run.bag")
    carmen_to_bag(log_path, bag_path)
    log = BagLog()
    assert posed(bag_records(bag_path, fixed_frame="map", log=log)) == ([], 3)


# --------------------------------------------------------------------- broken bags
def test_truncated_bag(tmp_path):
    full = tmp_path / "full.bag"
    write_test_bag(full, scans=40, chunk_threshold=2000)        # many small chunks
    original, _ = posed(bag_records(str(full)))
    assert len(original) == 40
    data = full.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.raises(LogFormatError) as caught:
        list(bag_records(str(cut)))
    message = str(caught.value)
    assert str(cut) in message and "not indexed" in message and "rosbag reindex" in message
    assert "--keep-partial" in message
    # keep_partial: the complete chunks are read (the file is not touched), which hold a
    # prefix of the scans, each as in the full bag.
    log = BagLog()
    kept, _ = posed(bag_records(str(cut), keep_partial=True, log=log))
    assert cut.read_bytes() == data[:len(data) // 2]
    assert 5 <= len(kept) < 40
    assert "not indexed" in log.error
    for (scan, poses), (scan0, poses0) in zip(kept, original):
        assert np.array_equal(scan.ranges, scan0.ranges) and np.array_equal(poses, poses0)
    # Cut inside the index at the end: every chunk is still there.
    cut.write_bytes(data[:len(data) - 40])
    kept = list(bag_records(str(cut), keep_partial=True, log=BagLog()))
    assert 30 <= len(kept) <= 40
    # Cut so early that nothing is left: still a LogFormatError, not a crash.
    cut.write_bytes(data[:200])
    with pytest.raises(LogFormatError) as caught:
        list(bag_records(str(cut), keep_partial=True, log=BagLog()))
    assert "no sensor_msgs/LaserScan topic" in str(caught.value)


def test_garbage_after_a_bag_header(tmp_path):
    path = tmp_path / "garbage.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    for keep in (False, True):
        with pytest.raises(LogFormatError) as caught:
            list(bag_records(str(path), keep_partial=keep, log=BagLog()))
        assert str(path) in str(caught.value)


def test_coarse_log_timestamps_get_a_synthetic_clock(tmp_path):
    """Some logs print times with six significant digits (1.13486e+09: a 10,000 s
    resolution); the bag then gets one message every 0.05 s, in the log's order."""
    lines = []
    for line in carmen_lines(count=6):
        parts = line.split()
        if parts[0] in ("FLASER", "ODOM"):
            parts[-3] = "1.13486e+09"     # the ipc timestamp, as in such logs
        lines.append(" ".join(parts))
    log_path = write_log(tmp_path / "coarse.log", lines)
    bag_path = str(tmp_path / "coarse.bag")
    log, scans = carmen_to_bag(log_path, bag_path)
    assert scans == 6 and log.synthetic_clock == 0.05
    with rosbag.Bag(bag_path) as bag:
        laser = [t.to_sec() for _, _, t in bag.read_messages(topics=["/laser"])]
        odom = [t.to_sec() for _, _, t in bag.read_messages(topics=["/odom"])]
    # Messages alternate ODOM, FLASER: the k-th scan is message 2k + 1 (0-based).
    np.testing.assert_allclose(np.array(laser) - odom[0], 0.05 * (2 * np.arange(6) + 1), atol=1e-6)
    assert len(list(bag_records(bag_path))) == 6
    # A log with good timestamps keeps them.
    good, _ = carmen_to_bag(write_log(tmp_path / "good.log", carmen_lines(count=3)), str(tmp_path / "good.bag"))
    assert good.synthetic_clock is None
