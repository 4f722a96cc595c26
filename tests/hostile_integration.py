#!/usr/bin/env python3
"""rostest node (hostile.test): hostile messages never kill the data_handle node, never
destroy its map, and the node listens on loopback only.  The test publishes the laser,
odometry and tf itself (wall time) and reads the node's /diagnostics."""
import glob
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import unittest
import xmlrpc.client

import rosgraph
import rosnode
import rospy
import rostest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage

from ndt2d_mapping.mapfile import load_map

MAIN = "/data_handle"
SECOND = "/unwritable/data_handle"
BEAMS = 360
HERE = os.path.dirname(os.path.abspath(__file__))
DATA_HANDLE = os.path.join(os.path.dirname(HERE), "scripts", "data_handle")


def room_ranges(half=3.0, beams=BEAMS):
    """Ranges from the room's centre to the walls of a square room |x|, |y| <= half."""
    out = []
    for i in range(beams):
        a = -math.pi + 2 * math.pi * i / beams
        c, s = abs(math.cos(a)), abs(math.sin(a))
        out.append(min(half / c if c > 1e-9 else 1e9, half / s if s > 1e-9 else 1e9))
    return out


def scan(frame="laser", stamp=None, time_increment=1e-4, ranges=None, beams=BEAMS):
    msg = LaserScan()
    msg.header.stamp = stamp if stamp is not None else rospy.Time.now()
    msg.header.frame_id = frame
    msg.angle_min, msg.angle_increment = -math.pi, 2 * math.pi / beams
    msg.angle_max = msg.angle_min + msg.angle_increment * (beams - 1)
    msg.time_increment = time_increment
    msg.scan_time = 0.1
    msg.range_min, msg.range_max = 0.1, 2500.0
    msg.ranges = ranges if ranges is not None else room_ranges(beams=beams)
    return msg


def transform(parent, child, x=0.0):
    tf = TransformStamped()
    tf.header.stamp = rospy.Time.now()
    tf.header.frame_id, tf.child_frame_id = parent, child
    tf.transform.translation.x = x
    tf.transform.rotation.w = 1.0
    return tf


def odometry(x=0.0, value=None):
    msg = Odometry()
    msg.header.stamp = rospy.Time.now()
    msg.header.frame_id, msg.child_frame_id = "odom", "base_footprint"
    msg.pose.pose.position.x = x if value is None else value
    msg.pose.pose.orientation.w = 1.0 if value is None else value
    msg.twist.twist.linear.x = 0.0 if value is None else value
    return msg


def initial_pose(x=0.0, y=0.0, frame="map", variance=0.01, stamp=None, w=1.0):
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp if stamp is not None else rospy.Time.now()
    msg.header.frame_id = frame
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.w = w
    covariance = [0.0] * 36
    covariance[0] = covariance[7] = covariance[35] = variance
    msg.pose.covariance = covariance
    return msg


def square_room_ranges(x, y, half=3.0, beams=BEAMS):
    """Ranges from (x, y), heading 0, to the walls of the square room |x|, |y| <= half."""
    out = []
    for i in range(beams):
        a = -math.pi + 2 * math.pi * i / beams
        c, s = math.cos(a), math.sin(a)
        tx = (half - x) / c if c > 1e-9 else (-half - x) / c if c < -1e-9 else 1e9
        ty = (half - y) / s if s > 1e-9 else (-half - y) / s if s < -1e-9 else 1e9
        out.append(min(tx, ty))
    return out


def hostile_slam_map(path):
    """A SLAM map of the square room whose first pose-graph edge has a covariance of
    1e-300 (F1: continuing one raised GTSAM's 'Indeterminate linear system')."""
    import numpy as np
    from ndt2d_mapping.laser_poses import FixedSource
    from ndt2d_mapping.presets import load_preset
    from ndt2d_mapping.scan import ScanData
    from ndt2d_mapping.session import Session

    session = Session(load_preset("default"), "map")
    for k in range(12):
        x = 0.1 * k
        ranges = np.array(square_room_ranges(x, 0.0))
        session.process(ScanData(10.0 + 0.1 * k, ranges, -math.pi, -math.pi + 2 * math.pi * (BEAMS - 1) / BEAMS,
                                 2 * math.pi / BEAMS, range_min=0.1, range_max=30.0, frame_id="laser"),
                        FixedSource((x, 0.0, 0.0)))
    session.save(path, png=False, occupancy=False)
    text = open(path).read()
    start = text.index("\nedges:\n- [") + len("\nedges:\n- [")
    end = text.index("]", start)
    fields = text[start:end].split(", ")
    fields[5:11] = ["1.0e-300", "0.0", "0.0", "1.0e-300", "0.0", "1.0e-300"]
    with open(path, "w") as stream:
        stream.write(text[:start] + ", ".join(fields) + text[end:])


def start_data_handle(name, *args):
    """A data_handle process of its own (output to files: returns (process, stdout, stderr paths))."""
    folder = os.path.join(os.environ.get("ROS_HOME", "/tmp"), "hostile_processes")
    os.makedirs(folder, exist_ok=True)
    out, err = os.path.join(folder, name + ".out"), os.path.join(folder, name + ".err")
    with open(out, "ab") as stdout, open(err, "ab") as stderr:
        process = subprocess.Popen([sys.executable, DATA_HANDLE, "__name:=" + name, "_show_window:=false"] + list(args),
                                   stdout=stdout, stderr=stderr)
    return process, out, err


def node_registered(name):
    try:
        rosgraph.Master("/hostile_integration").lookupNode(name)
        return True
    except (rosgraph.MasterError, OSError):
        return False


def node_pid(name):
    uri = rosnode.get_api_uri(rosgraph.Master("/hostile_integration"), name)
    return xmlrpc.client.ServerProxy(uri).getPid("/hostile_integration")[2], uri


def peak_rss(pid):
    with open("/proc/{}/status".format(pid)) as stream:
        for line in stream:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def log_lines(node="data_handle", exclude="unwritable"):
    """Lines the node has written to its log files (output="log") so far."""
    total = 0
    for path in glob.glob(os.path.join(os.environ.get("ROS_HOME", os.path.expanduser("~/.ros")), "log", "**",
                                       "*{}*.log".format(node)), recursive=True):
        if exclude in os.path.basename(path):
            continue
        with open(path, "rb") as stream:
            total += stream.read().count(b"\n")
    return total


class HostileIntegration(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("hostile_integration")
        cls.lock = threading.Lock()
        cls.diagnostics = {}
        cls.grid = None
        rospy.Subscriber("/diagnostics", DiagnosticArray, cls._on_diagnostics, callback_args=MAIN, queue_size=20)
        rospy.Subscriber("/unwritable/diagnostics", DiagnosticArray, cls._on_diagnostics, callback_args=SECOND,
                         queue_size=20)
        rospy.Subscriber("/map", OccupancyGrid, cls._on_map, queue_size=2, buff_size=1 << 26)
        cls.laser = rospy.Publisher("/laser", LaserScan, queue_size=500)
        cls.second_laser = rospy.Publisher("/unwritable/laser", LaserScan, queue_size=100)
        cls.second_odom = rospy.Publisher("/unwritable/odom", Odometry, queue_size=200)
        cls.tf = rospy.Publisher("/tf", TFMessage, queue_size=10)
        cls.odom = rospy.Publisher("/odom", Odometry, queue_size=200)
        cls.initialpose = rospy.Publisher("/initialpose", PoseWithCovarianceStamped, queue_size=200)
        cls.second_initialpose = rospy.Publisher(SECOND + "/initialpose", PoseWithCovarianceStamped, queue_size=200)
        cls.tf_static = rospy.Publisher("/tf_static", TFMessage, queue_size=2, latch=True)
        cls.tf_static.publish(TFMessage([transform("odom", "base_footprint"),
                                         transform("base_footprint", "laser", 0.1)]))
        for name in (MAIN, SECOND):
            deadline = time.time() + 60
            while time.time() < deadline and cls.value(name, "cells") is None:
                time.sleep(0.2)
        cls.wait_subscribers(cls.laser)
        cls.wait_subscribers(cls.tf)
        cls.wait_subscribers(cls.second_laser)
        cls.wait_subscribers(cls.second_odom)
        for publisher in (cls.odom, cls.initialpose, cls.second_initialpose):
            cls.wait_subscribers(publisher)

    @staticmethod
    def wait_subscribers(publisher, timeout=30.0):
        deadline = time.time() + timeout
        while publisher.get_num_connections() == 0 and time.time() < deadline:
            time.sleep(0.1)

    @classmethod
    def _on_diagnostics(cls, msg, name):
        for status in msg.status:
            if status.name.startswith("data_handle"):
                with cls.lock:
                    cls.diagnostics[name] = {kv.key: kv.value for kv in status.values}

    @classmethod
    def _on_map(cls, msg):
        with cls.lock:
            cls.grid = msg

    @classmethod
    def raw(cls, name, key, default=None):
        with cls.lock:
            return cls.diagnostics.get(name, {}).get(key, default)

    @classmethod
    def value(cls, name, key, default=None):
        with cls.lock:
            return int(float(cls.diagnostics.get(name, {}).get(key, default))) \
                if key in cls.diagnostics.get(name, {}) else default

    def wait_for(self, name, key, at_least, timeout=30.0):
        deadline = time.time() + timeout
        while time.time() < deadline:
            if (self.value(name, key, 0) or 0) >= at_least:
                return self.value(name, key)
            time.sleep(0.1)
        self.fail("{} {} stayed at {} (expected >= {}); diagnostics: {}".format(
            name, key, self.value(name, key), at_least, self.diagnostics.get(name)))

    def good_scans(self, count, rate=20.0, publisher=None):
        publisher = publisher or self.laser
        for _ in range(count):
            publisher.publish(scan())
            time.sleep(1.0 / rate)

    def burst(self, publish, seconds=3.0, rate=100.0):
        """``publish(k)`` at ``rate`` Hz for ``seconds``; returns the lines the main node
        logged meanwhile (and in the 2 s after)."""
        before = log_lines()
        for k in range(int(seconds * rate)):
            publish(k)
            time.sleep(1.0 / rate)
        time.sleep(2.0)
        return log_lines() - before

    # ------------------------------------------------------------------ the cases
    def test_0_a_hostile_map_file_ends_the_node_with_code_2(self):
        """F1: continuing a map whose edge covariance is 1e-300: the node exits with code 2
        and a message naming the file and row (it was a GTSAM traceback, exit code 0)."""
        path = os.path.join(os.environ.get("ROS_HOME", "/tmp"), "hostile_maps", "tiny_covariance.yaml")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        hostile_slam_map(path)
        process, out, err = start_data_handle("hostile_map", "_map_file:=" + path,
                                              "_save_path:=" + path + ".saved.yaml")
        try:
            code = process.wait(90)
        finally:
            if process.poll() is None:
                process.kill()
        output = open(out, errors="replace").read() + open(err, errors="replace").read()
        self.assertEqual(code, 2, output[-3000:])
        self.assertIn(path, output)
        self.assertIn("edges row 1", output)
        self.assertNotIn("Traceback", output)
        self.assertFalse(os.path.exists(path + ".saved.yaml"))

    def test_1_good_scans_are_mapped(self):
        self.good_scans(20)
        self.wait_for(MAIN, "scans_used", 15)
        self.wait_for(MAIN, "cells", 20)

    def test_2_hostile_scans_are_skipped_and_the_node_lives(self):
        """time_increment ±1e9 (tf2 aborted on it), NaN, a stamp 10^6 s ahead, a 1 KB
        frame id, 200,000 beams: each skipped and counted, the node goes on mapping."""
        pid, _ = node_pid(MAIN)
        used = self.wait_for(MAIN, "scans_used", 1)
        now = rospy.Time.now()
        self.laser.publish(scan(time_increment=1e9))
        self.laser.publish(scan(time_increment=-1e9))
        self.laser.publish(scan(time_increment=float("nan")))
        self.laser.publish(scan(stamp=rospy.Time(now.secs + 1000000, 0)))
        self.laser.publish(scan(frame="x" * 1024))
        self.laser.publish(scan(beams=200000, ranges=[1.0] * 200000))
        # Transforms that would wipe or poison tf's cache: NaN, far in the future, to itself.
        bad = [transform("odom", "base_footprint"), transform("odom", "base_footprint"), transform("laser", "laser")]
        bad[0].transform.translation.x = float("nan")
        bad[1].header.stamp = rospy.Time(now.secs + 1000000, 0)
        self.tf.publish(TFMessage(bad))
        self.good_scans(10)
        self.wait_for(MAIN, "scans_skipped/bad_time", 3)    # ±1e9 s sweeps, 10^6 s ahead (NaN: bad_header)
        self.wait_for(MAIN, "scans_skipped/bad_header", 1)
        self.wait_for(MAIN, "scans_skipped/bad_frame_id", 1)
        self.wait_for(MAIN, "scans_too_large", 1)
        self.wait_for(MAIN, "transforms_rejected", 3)
        self.wait_for(MAIN, "scans_used", used + 8)
        self.assertEqual(node_pid(MAIN)[0], pid, "data_handle was restarted or replaced")

    def test_2b_laser_garbage_is_throttled(self):
        """F7 /laser: 300 bad scans in 3 s (stamp 0, a negative time_increment, NaN and
        mismatched headers): a few log lines; each counted (stamp 0 as bad_time: it was
        mapped at the latest tf; a negative time_increment as bad_header: it was no_pose)."""
        bad_time = self.value(MAIN, "scans_skipped/bad_time", 0) or 0
        bad_header = self.value(MAIN, "scans_skipped/bad_header", 0) or 0
        kinds = [lambda: scan(stamp=rospy.Time(0)), lambda: scan(time_increment=-1e-4),
                 lambda: scan(time_increment=float("nan")), lambda: scan(ranges=[1.0] * 10)]
        written = self.burst(lambda k: self.laser.publish(kinds[k % len(kinds)]()))
        self.assertLessEqual(written, rospy.get_param("~max_log_lines"), "{} log lines".format(written))
        self.wait_for(MAIN, "scans_skipped/bad_time", bad_time + 70)
        self.wait_for(MAIN, "scans_skipped/bad_header", bad_header + 140)

    def test_2c_odometry_garbage_is_throttled(self):
        """F7 /odom: 300 NaN odometry messages in 3 s: a few log lines, each counted."""
        rejected = self.value(MAIN, "odometry_rejected", 0) or 0
        written = self.burst(lambda k: self.odom.publish(odometry(value=float("nan"))))
        self.assertLessEqual(written, rospy.get_param("~max_log_lines"), "{} log lines".format(written))
        self.wait_for(MAIN, "odometry_rejected", rejected + 250)

    def test_2d_tf_garbage_is_throttled(self):
        """F7 /tf: 300 messages of bad transforms in 3 s: a few log lines, each counted."""
        rejected = self.value(MAIN, "transforms_rejected", 0) or 0

        def bad(k):
            tf = transform("odom", "base_footprint")
            if k % 3 == 0:
                tf.transform.translation.x = float("nan")
            elif k % 3 == 1:
                tf.transform.rotation.w = 0.0          # not a rotation
            else:
                tf.child_frame_id = "odom"             # to itself
            self.tf.publish(TFMessage([tf]))

        written = self.burst(bad)
        self.assertLessEqual(written, rospy.get_param("~max_log_lines"), "{} log lines".format(written))
        self.wait_for(MAIN, "transforms_rejected", rejected + 250)

    def test_2e_initial_poses_in_the_wrong_frame_are_throttled(self):
        """F7 /initialpose in the wrong frame at 100 Hz: 1,000 warnings in 10 s before; now
        a few lines, each counted."""
        refused = self.value(MAIN, "initial_poses/refused", 0) or 0
        written = self.burst(lambda k: self.initialpose.publish(initial_pose(frame="odom")))
        self.assertLessEqual(written, rospy.get_param("~max_log_lines"), "{} log lines".format(written))
        self.wait_for(MAIN, "initial_poses/refused", refused + 250)

    def test_2f_initial_poses_with_bad_values_are_refused_and_throttled(self):
        """F2, F7: initial poses 3 km and 1e12 m away, NaN, a zero quaternion, at 100 Hz:
        refused (beyond max_extent, not finite, not a rotation), a few lines."""
        refused = self.value(MAIN, "initial_poses/refused", 0) or 0
        kinds = [lambda: initial_pose(x=3000.0), lambda: initial_pose(y=1e12), lambda: initial_pose(x=float("nan")),
                 lambda: initial_pose(w=0.0)]
        written = self.burst(lambda k: self.initialpose.publish(kinds[k % len(kinds)]()))
        self.assertLessEqual(written, rospy.get_param("~max_log_lines"), "{} log lines".format(written))
        self.wait_for(MAIN, "initial_poses/refused", refused + 250)

    def test_2g_garbage_on_the_service_port_is_one_throttled_line(self):
        """Bytes that are no ROS handshake, 40 times, on the node's TCPROS port (its
        services' and topics'): a line or two in the log, not a traceback each; the node
        and its ~save_map go on."""
        uri = rosgraph.Master("/hostile_integration").lookupService(MAIN + "/save_map")
        host, port = re.match(r"rosrpc://([^:]+):(\d+)", uri).groups()
        before = log_lines()
        for k in range(40):
            with socket.create_connection((host, int(port)), timeout=5) as connection:
                connection.sendall(os.urandom(64) if k % 2 else b"\x10\x00\x00\x00garbage!" * 3)
            time.sleep(0.05)
        time.sleep(2.0)
        written = log_lines() - before
        self.assertLessEqual(written, 4, "{} log lines for 40 bad connections".format(written))
        text = "".join(open(p, errors="replace").read() for p in glob.glob(os.path.join(
            os.environ["ROS_HOME"], "log", "**", "*data_handle*.log"), recursive=True) if "unwritable" not in p)
        self.assertIn("refusing connections that are not ROS", text)
        self.assertNotIn("ROSHandshakeException", text)         # rospy's traceback of each connection
        response = rospy.ServiceProxy(MAIN + "/save_map", Trigger)()
        self.assertTrue(response.success, response.message)

    def test_3_nan_odometry_is_skipped_and_the_saved_map_loads(self):
        """One second of NaN /odom (50 Hz) while mapping from odometry: rejected and
        counted; ~save_map writes a map that loads, with a finite trajectory."""
        for k in range(20):
            self.second_odom.publish(odometry(0.01 * k))
            self.second_laser.publish(scan())
            time.sleep(0.05)
        self.wait_for(SECOND, "scans_used", 10)
        for _ in range(50):
            self.second_odom.publish(odometry(value=float("nan")))
            self.second_laser.publish(scan())
            time.sleep(0.02)
        time.sleep(1.0)
        response = rospy.ServiceProxy(SECOND + "/save_map", Trigger)()
        # The save_path cannot be written: the node chose the fallback folder at start.
        self.assertTrue(response.success, response.message)
        path = response.message
        # This session's fallback (F6: the fallbacks of two sessions no longer replace each other).
        self.assertRegex(path, "^" + re.escape(os.path.join(os.environ["ROS_HOME"], "ndt2d_mapping", "unwritable."))
                         + r"[0-9a-f]{12}\.yaml$")
        loaded = load_map(path)
        self.assertGreater(len(loaded.grid), 10)
        self.assertTrue(len(loaded.trajectory) and all(math.isfinite(v) for row in loaded.trajectory for v in row))
        type(self).fallback_map = path
        type(self).fallback_cells = len(loaded.grid)
        self.wait_for(SECOND, "odometry_rejected", 45)

    def test_3b_initial_poses_a_tiny_covariance_and_a_flood(self):
        """F3: an initial pose with covariance 1e-300 through the node (it made every later
        scan fail as a singular matrix): applied, mapping goes on without errors.  F2: one
        1e12 m away is refused, map -> odom stays near.  F8: 300 true poses at 100 Hz: at
        most one a second applied (each relocalizes: one keyframe), the rest counted."""
        used = self.wait_for(SECOND, "scans_used", 1)
        errors = self.value(SECOND, "scans_skipped/error", 0) or 0
        applied = self.value(SECOND, "initial_poses/applied", 0) or 0
        self.second_initialpose.publish(initial_pose(variance=1e-300))
        for k in range(20):
            self.second_odom.publish(odometry(0.2))
            self.second_laser.publish(scan())
            time.sleep(0.05)
        self.wait_for(SECOND, "initial_poses/applied", applied + 1)
        self.wait_for(SECOND, "scans_used", used + 15)
        self.assertEqual(self.value(SECOND, "scans_skipped/error", 0) or 0, errors)
        refused = self.value(SECOND, "initial_poses/refused", 0) or 0
        self.second_initialpose.publish(initial_pose(x=1e12))
        self.wait_for(SECOND, "initial_poses/refused", refused + 1)
        keyframes = self.wait_for(SECOND, "slam/keyframes", 1)
        applied = self.value(SECOND, "initial_poses/applied")
        for k in range(300):
            self.second_initialpose.publish(initial_pose())
            if k % 5 == 0:
                self.second_odom.publish(odometry(0.2))
                self.second_laser.publish(scan())
            time.sleep(0.01)
        self.wait_for(SECOND, "initial_poses/flooded", 250)
        time.sleep(1.5)
        self.assertLessEqual(self.value(SECOND, "initial_poses/applied") - applied, 5)
        self.assertLessEqual(self.value(SECOND, "slam/keyframes") - keyframes, 6)
        correction = [float(v) for v in self.raw(SECOND, "map_to_odom", "0 0 0").split()]
        self.assertLess(max(abs(correction[0]), abs(correction[1])), 10.0, correction)
        self.assertEqual(self.value(SECOND, "scans_skipped/error", 0) or 0, errors)

    def test_4_far_returns_keep_map_and_memory_bounded(self):
        """Returns 300 m away: /map stays within its pixel limit, the node's peak RSS
        within its bound."""
        pid, _ = node_pid(MAIN)
        ranges = room_ranges()
        for i in (10, 100, 200, 300):
            ranges[i] = 300.0
        with self.lock:
            type(self).grid = None
        for _ in range(20):
            self.laser.publish(scan(ranges=list(ranges)))
            time.sleep(0.05)
        deadline = time.time() + 30
        grid = None
        while time.time() < deadline:
            with self.lock:
                grid = type(self).grid
            if grid is not None and self.value(MAIN, "scans_used", 0) >= 40:
                break
            time.sleep(0.2)
        self.assertIsNotNone(grid, "no /map after the far returns")
        time.sleep(3.0)    # a /map drawn after them (map_rate 0.5 Hz)
        with self.lock:
            grid = type(self).grid
        self.assertLessEqual(grid.info.width * grid.info.height, rospy.get_param("~max_map_pixels"))
        self.assertGreater(sum(1 for v in grid.data if v == 100), 100)   # the room is in it
        self.assertLessEqual(peak_rss(pid), rospy.get_param("~max_rss_bytes"))

    def test_5_a_frame_without_tf_does_not_hold_up_the_queue(self):
        """200 scans of a frame tf never heard of at 100 Hz, with good scans at 10 Hz
        between them: the queue stays bounded and the good scans are mapped at once."""
        used = self.wait_for(MAIN, "scans_used", 1)
        for k in range(200):
            self.laser.publish(scan(frame="nowhere"))
            if k % 10 == 0:
                self.laser.publish(scan())
            time.sleep(0.01)
        self.wait_for(MAIN, "scans_used", used + 18, timeout=5.0)
        time.sleep(1.5)
        self.assertLessEqual(self.value(MAIN, "max_queue_length"), rospy.get_param("~max_queued_scans"))
        self.assertEqual(self.value(MAIN, "queue_length"), 0)
        self.assertGreaterEqual(self.value(MAIN, "scans_skipped/no_pose"), 200)

    def test_6_empty_frame_ids_do_not_flood_the_log(self):
        """300 scans with an empty frame id in 3 s: a handful of log lines (tf2 logged an
        error for every attempt to look one up: 2,904 lines in 3 s)."""
        before = log_lines()
        for _ in range(300):
            self.laser.publish(scan(frame=""))
            time.sleep(0.01)
        time.sleep(2.0)
        written = log_lines() - before
        self.assertLessEqual(written, rospy.get_param("~max_log_lines"), "{} log lines".format(written))
        self.wait_for(MAIN, "scans_skipped/bad_frame_id", 250)

    def test_6b_two_mappers_with_one_save_path_keep_both_maps(self):
        """F6: a second data_handle with the same name and save_path: the first is shut
        down and saves its larger map; the second, stopped later, saves beside it
        (name.<session>.yaml) instead of over it."""
        folder = os.path.join(os.environ["ROS_HOME"], "twins")
        target = os.path.join(folder, "twin.yaml")
        args = ["__ns:=/twins", "_preset:=known_poses", "_save_path:=" + target, "scan:=laser",
                "/diagnostics:=/twins/diagnostics", "/map:=/twins/map", "/map_metadata:=/twins/map_metadata",
                "/dynamic_map:=/twins/dynamic_map", "/initialpose:=/twins/initialpose"]
        laser = rospy.Publisher("/twins/laser", LaserScan, queue_size=100)
        first, _, first_err = start_data_handle("twin", *args)
        second = None
        try:
            self.wait_subscribers(laser, timeout=60)
            for k in range(30):                        # the first: a 3 m room, seen from many places
                laser.publish(scan(ranges=square_room_ranges(0.05 * (k % 10), 0.0)))
                time.sleep(0.05)
            time.sleep(2.0)
            second, _, second_err = start_data_handle("twin", *args)    # the same name: the first is shut down
            self.assertEqual(first.wait(60), 0, open(first_err, errors="replace").read()[-2000:])
            old = load_map(target)
            deadline = time.time() + 60
            while time.time() < deadline and not node_registered("/twins/twin"):
                time.sleep(0.2)
            time.sleep(2.0)                            # its subscriptions connected
            for k in range(10):                        # the second: a smaller room
                laser.publish(scan(ranges=square_room_ranges(0.0, 0.0, half=1.5)))
                time.sleep(0.05)
            time.sleep(2.0)
            second.send_signal(signal.SIGINT)
            self.assertEqual(second.wait(60), 0, open(second_err, errors="replace").read()[-2000:])
        finally:
            for process in (first, second):
                if process is not None and process.poll() is None:
                    process.kill()
        kept = load_map(target)
        self.assertEqual(kept.session, old.session)
        self.assertEqual(len(kept.grid), len(old.grid))
        beside = [p for p in glob.glob(os.path.join(folder, "twin.*.yaml")) if re.search(r"\.[0-9a-f]{12}\.yaml$", p)]
        self.assertEqual(len(beside), 1, os.listdir(folder))
        theirs = load_map(beside[0])
        self.assertNotEqual(theirs.session["id"], old.session["id"])
        self.assertLess(len(theirs.grid), len(old.grid))

    def test_7_the_shutdown_save_falls_back_when_save_path_cannot_be_written(self):
        """The second mapper's save_path lies inside a regular file: stopped, it saves its
        map to the fallback folder it named at start."""
        path = getattr(self, "fallback_map", None)
        self.assertIsNotNone(path, "test_3 did not run")
        self.assertTrue(path.startswith(os.path.join(os.environ["ROS_HOME"], "ndt2d_mapping")), path)
        before = os.stat(path).st_mtime_ns
        for k in range(10):
            self.second_odom.publish(odometry(0.5 + 0.05 * k))
            self.second_laser.publish(scan())
            time.sleep(0.05)
        time.sleep(1.0)
        rosnode.kill_nodes([SECOND])
        deadline = time.time() + 30
        while time.time() < deadline and os.stat(path).st_mtime_ns == before:
            time.sleep(0.2)
        self.assertNotEqual(os.stat(path).st_mtime_ns, before, "no shutdown save at {}".format(path))
        loaded = load_map(path)
        self.assertGreaterEqual(len(loaded.grid), self.fallback_cells)
        self.assertGreater(loaded.statistics["scans_used"], 20)

    def test_8_the_node_listens_on_loopback_only(self):
        """Every listening socket of data_handle (XML-RPC, TCPROS) is bound to 127.0.0.1."""
        pid, uri = node_pid(MAIN)
        self.assertIn("//127.0.0.1:", uri)
        inodes = set()
        for fd in os.listdir("/proc/{}/fd".format(pid)):
            try:
                target = os.readlink("/proc/{}/fd/{}".format(pid, fd))
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
        listening = []
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            with open(table) as stream:
                for row in stream.readlines()[1:]:
                    fields = row.split()
                    if fields[3] == "0A" and fields[9] in inodes:   # LISTEN
                        listening.append(fields[1])
        self.assertGreaterEqual(len(listening), 2, "XML-RPC and TCPROS servers")
        for address in listening:
            self.assertTrue(address.startswith("0100007F:") or address.startswith(
                "00000000000000000000000001000000:"), "listening on {}".format(address))


if __name__ == "__main__":
    rostest.rosrun("ndt2d_mapping", "hostile_integration", HostileIntegration, sys.argv)
