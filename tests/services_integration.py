#!/usr/bin/env python3
"""rostest node (services.test): the services a slam_toolbox or gmapping user reaches
for, against a running data_handle node (SLAM) fed by this test: a robot swaying in a
square room (odometry, tf and scans published here, wall time).

In order: /map holds free space, /map_metadata and /dynamic_map give the /map grid; a
paused node's map does not grow while scans arrive (they are counted as paused);
~serialize_map writes the keyframes, ~save_map_as the map and its pictures; ~reset
empties the map; ~deserialize_map gives back the keyframes saved, and mapping goes on.
"""
import math
import os
import sys
import threading
import time
import unittest

import numpy as np
import rospy
import rostest
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import MapMetaData, OccupancyGrid, Odometry
from nav_msgs.srv import GetMap
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage

from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.nodes.diagnostics_monitor import DiagnosticsMonitor
from ndt2d_mapping.srv import DeserializeMap, SaveMap, SerializeMap

NODE = "/data_handle"
BEAMS = 360
HALF = 3.0


def pose_at(t):
    """The robot's pose (x, y, yaw) at wall time t (s): swaying along x, turning a little."""
    return 1.2 * math.sin(0.3 * t), 0.3 * math.sin(0.17 * t), 0.25 * math.sin(0.11 * t)


def room_ranges(x, y, yaw):
    out = []
    for i in range(BEAMS):
        a = yaw - math.pi + 2 * math.pi * i / BEAMS
        c, s = math.cos(a), math.sin(a)
        tx = (HALF - x) / c if c > 1e-9 else (-HALF - x) / c if c < -1e-9 else 1e9
        ty = (HALF - y) / s if s > 1e-9 else (-HALF - y) / s if s < -1e-9 else 1e9
        out.append(min(tx, ty))
    return out


def transform(stamp, parent, child, pose):
    tf = TransformStamped()
    tf.header.stamp = stamp
    tf.header.frame_id, tf.child_frame_id = parent, child
    tf.transform.translation.x, tf.transform.translation.y = pose[0], pose[1]
    tf.transform.rotation.z, tf.transform.rotation.w = math.sin(pose[2] / 2), math.cos(pose[2] / 2)
    return tf


class Robot(threading.Thread):
    """/odom and tf odom -> base_footprint at 50 Hz, a scan at 10 Hz, tf_static base_footprint -> laser."""

    def __init__(self):
        super().__init__(daemon=True)
        self.start_time = time.time()
        self.scans = 0
        self.tf_pub = rospy.Publisher("/tf", TFMessage, queue_size=100)
        static = rospy.Publisher("/tf_static", TFMessage, queue_size=1, latch=True)
        static.publish(TFMessage([transform(rospy.Time.now(), "base_footprint", "laser", (0.0, 0.0, 0.0))]))
        self.odom_pub = rospy.Publisher("/odom", Odometry, queue_size=100)
        self.scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=20)

    def run(self):
        rate = rospy.Rate(50)
        tick = 0
        while not rospy.is_shutdown():
            try:
                self.step(tick)
                rate.sleep()
            except rospy.ROSException:       # (ROSInterruptException too) shutting down
                return
            tick += 1

    def step(self, tick):
        now = rospy.Time.now()
        pose = pose_at(now.to_sec() - self.start_time)
        self.tf_pub.publish(TFMessage([transform(now, "odom", "base_footprint", pose)]))
        odom = Odometry()
        odom.header.stamp, odom.header.frame_id, odom.child_frame_id = now, "odom", "base_footprint"
        odom.pose.pose.position.x, odom.pose.pose.position.y = pose[0], pose[1]
        odom.pose.pose.orientation.z, odom.pose.pose.orientation.w = math.sin(pose[2] / 2), math.cos(pose[2] / 2)
        self.odom_pub.publish(odom)
        if tick % 5 == 0:
            scan = LaserScan()
            scan.header.stamp, scan.header.frame_id = now, "laser"
            scan.angle_min, scan.angle_increment = -math.pi, 2 * math.pi / BEAMS
            scan.angle_max = scan.angle_min + scan.angle_increment * (BEAMS - 1)
            scan.scan_time, scan.range_min, scan.range_max = 0.1, 0.1, 30.0
            scan.ranges = room_ranges(*pose)
            self.scan_pub.publish(scan)
            self.scans += 1


def call(name, kind, *args, **kwargs):
    rospy.wait_for_service(NODE + "/" + name if not name.startswith("/") else name, timeout=60)
    return rospy.ServiceProxy(NODE + "/" + name if not name.startswith("/") else name, kind)(*args, **kwargs)


class ServicesIntegration(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("services_integration_test")
        cls.folder = rospy.get_param("~folder")
        cls.lock = threading.Lock()
        cls.map, cls.metadata = None, None
        cls.monitor = DiagnosticsMonitor()
        rospy.Subscriber("/map", OccupancyGrid, cls._on_map, queue_size=2)
        rospy.Subscriber("/map_metadata", MapMetaData, cls._on_metadata, queue_size=2)
        cls.robot = Robot()
        cls.robot.start()
        cls.wait_for(lambda v: int(v.get("slam/keyframes", 0)) >= 4, 120, "4 keyframes")

    @classmethod
    def _on_map(cls, msg):
        with cls.lock:
            cls.map = msg

    @classmethod
    def _on_metadata(cls, msg):
        with cls.lock:
            cls.metadata = msg

    @classmethod
    def diagnostics(cls):
        return dict(cls.monitor)

    @classmethod
    def wait_for(cls, condition, timeout, what):
        return cls.monitor.wait_for(condition, timeout, what)

    @classmethod
    def settled(cls):
        """Diagnostics from after the scan being mapped when the node was paused."""
        return cls.monitor.settled()

    def wait_for_scans(self, count):
        """Wait until the node has received ``count`` more scans (from its own counter)."""
        start = int(self.diagnostics()["scans_received"])
        return self.wait_for(lambda v: int(v["scans_received"]) >= start + count, 60, "{} more scans".format(count))

    def test_services(self):
        values = self.diagnostics()           # a square room mapped: the graph solved every time
        self.assertEqual((values.get("slam/graph_errors"), values.get("slam/closures_dropped")), ("0", "0"), values)
        self.check_map_topics()
        keyframes = self.check_pause()
        saved = self.check_saving(keyframes)
        self.check_reset()
        self.check_deserialize(saved, keyframes)

    def check_map_topics(self):
        self.assertTrue(call("pause", Trigger).success)          # the map stays put while it is compared
        self.settled()
        got = call("/dynamic_map", GetMap).map
        deadline = time.time() + 30
        while time.time() < deadline:
            with self.lock:
                latest, metadata = self.map, self.metadata
            if latest is not None and metadata is not None and latest.info == got.info:
                break
            time.sleep(0.2)
        self.assertIsNotNone(latest, "no /map")
        self.assertEqual(got.info, latest.info)
        self.assertEqual(metadata, latest.info)                   # /map_metadata: /map's info, latched
        self.assertEqual(list(got.data), list(latest.data))
        self.assertEqual(got.header.frame_id, "map")
        data = np.array(got.data).reshape(got.info.height, got.info.width)
        self.assertEqual(set(np.unique(data).tolist()), {-1, 0, 100})
        # Where the robot sways is free; nothing beyond the walls is.
        res, ox, oy = got.info.resolution, got.info.origin.position.x, got.info.origin.position.y
        def value(x, y):
            return data[int(math.floor((y - oy) / res)), int(math.floor((x - ox) / res))]
        self.assertEqual(value(0.0, 0.0), 0)
        self.assertGreater((data == 0).sum() * res * res, 0.7 * (2 * HALF - 0.5) ** 2)   # most of the room free
        rows, cols = np.indices(data.shape)
        beyond = np.maximum(np.abs(ox + (cols + 0.5) * res), np.abs(oy + (rows + 0.5) * res)) > HALF + 0.1
        self.assertTrue(beyond.any())
        self.assertFalse((data[beyond] == 0).any())               # no free space behind the walls
        self.assertTrue(call("resume", Trigger).success)

    def check_pause(self):
        self.assertTrue(call("pause", Trigger).success)
        before = self.settled()
        after = self.wait_for_scans(30)
        self.assertEqual(after["paused"], "True")
        for key in ("cells", "scans_used", "slam/keyframes"):
            self.assertEqual(after[key], before[key], key)        # the map did not grow
        paused = int(after.get("scans_skipped/paused", 0)) - int(before.get("scans_skipped/paused", 0))
        received = int(after["scans_received"]) - int(before["scans_received"])
        self.assertGreaterEqual(paused, received - 2)
        self.assertGreaterEqual(paused, 28)
        self.assertTrue(call("resume", Trigger).success)
        used = int(after["scans_used"])
        resumed = self.wait_for(lambda v: int(v["scans_used"]) >= used + 10, 60, "scans used after resume")
        self.assertEqual(resumed["paused"], "False")
        self.assertTrue(call("pause", Trigger).success)           # paused from here on: nothing changes under us
        return int(self.settled()["slam/keyframes"])

    def check_saving(self, keyframes):
        response = call("serialize_map", SerializeMap, "graph")
        self.assertTrue(response.success, response.message)
        self.assertEqual(response.message, os.path.join(self.folder, "graph.yaml"))   # relative to working_directory
        self.assertEqual(response.keyframes, keyframes)
        loaded = load_map(response.message)
        self.assertEqual(len(loaded.slam_state["poses"]), keyframes)
        self.assertEqual(len(loaded.grid), response.cells)
        self.assertFalse(os.path.exists(os.path.join(self.folder, "graph.png")))      # the map file only
        named = call("save_map_as", SaveMap, "named")
        self.assertTrue(named.success, named.message)
        self.assertEqual(sorted(os.path.basename(f) for f in named.files),
                         ["named.png", "named.yaml", "named_occupancy.pgm", "named_occupancy.yaml"])
        raw = open(os.path.join(self.folder, "named_occupancy.pgm"), "rb").read()
        self.assertIn(bytes([254]), raw)                          # free space in the export
        refused = call("save_map_as", SaveMap, "picture.png")
        self.assertFalse(refused.success)
        self.assertIn(".yaml", refused.message)
        self.assertTrue(call("save_map", Trigger).success)        # the Trigger one still works
        return response.message

    def check_reset(self):
        response = call("reset", Trigger)
        self.assertTrue(response.success, response.message)
        values = self.wait_for(lambda v: v["maps_replaced"] != "0", 30, "the reset in diagnostics")
        self.assertEqual(values["cells"], "0")
        self.assertEqual(values.get("slam/keyframes"), "0")
        deadline = time.time() + 30
        while time.time() < deadline:
            with self.lock:
                latest = self.map
            if latest is not None and latest.info.width * latest.info.height == 1:
                break
            time.sleep(0.2)
        self.assertEqual(list(latest.data), [-1])                 # /map emptied too

    def check_deserialize(self, saved, keyframes):
        missing = call("deserialize_map", DeserializeMap, "no_such_map", False, 0.0, 0.0, 0.0)
        self.assertFalse(missing.success)
        self.assertEqual(self.diagnostics()["cells"], "0")        # left as it was
        response = call("deserialize_map", DeserializeMap, os.path.basename(saved), False, 0.0, 0.0, 0.0)
        self.assertTrue(response.success, response.message)
        self.assertEqual(response.keyframes, keyframes)
        values = self.wait_for(lambda v: v["maps_replaced"] == "2", 30, "the deserialized map in diagnostics")
        self.assertEqual(int(values["slam/keyframes"]), keyframes)
        self.assertGreater(int(values["cells"]), 0)
        self.assertTrue(call("resume", Trigger).success)          # mapping goes on in it
        self.wait_for(lambda v: int(v["slam/keyframes"]) > keyframes, 90, "a new keyframe in the loaded map")


if __name__ == "__main__":
    rostest.rosrun("ndt2d_mapping", "services_integration", ServicesIntegration, sys.argv)
