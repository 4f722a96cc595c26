#!/usr/bin/env python3
"""rostest node (slam.test): SLAM through ROS on `rooms` with realistic wheel odometry -
map a first room, check tf map -> odom, /map and the scores; restart the mapper with the
saved map and map the second room; then localize in the saved map from an offset start.

The test drives the robot itself (drive_route instances started here with routes it
writes), so each phase covers what it needs."""
import math
import os
import sys
import threading
import time
import unittest

import numpy as np
import rosnode
import rospy
import rostest
import roslaunch
import tf2_ros
import yaml
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid, Odometry
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage

from ndt2d_mapping import se2
from ndt2d_mapping.experiments import score_world
from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.poses import PoseHistory
from ndt2d_mapping.sim.robot_description import process_xacro, read_drive_geometry
from ndt2d_mapping.sim.worlds import resolve_world

ROOM_A = [[1.3, 1.7], [5.3, 1.7], [5.3, 3.0], [5.3, 4.1], [1.3, 4.1], [1.3, 1.7]]
INTO_ROOM_B = [[1.3, 1.7], [5.3, 1.7], [5.3, 3.0], [8.0, 3.0], [8.0, 4.2], [11.3, 4.2], [12.7, 3.0], [11.3, 1.3],
               [8.0, 1.3], [8.0, 3.0], [5.3, 3.0]]
BACK_IN_ROOM_A = [[5.3, 3.0], [5.3, 1.7], [3.0, 1.7]]


def yaw_of(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class SlamIntegration(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("slam_integration_test")
        cls.lock = threading.Lock()
        cls.folder = rospy.get_param("~save_folder")
        os.makedirs(cls.folder, exist_ok=True)
        cls.truth = PoseHistory(max_age=1e9, capacity=1 << 16)
        cls.estimates = []            # (stamp, base pose in map) from ~pose
        cls.grid = None
        cls.map_to_odom_times = []
        cls.finished = {}
        cls.tf_buffer = tf2_ros.Buffer(rospy.Duration(30.0))
        cls.tf_listener = tf2_ros.TransformListener(cls.tf_buffer)
        rospy.Subscriber("/ground_truth/odom", Odometry, cls._on_truth, queue_size=200)
        rospy.Subscriber("/data_handle/pose", PoseWithCovarianceStamped, cls._on_pose, queue_size=50)
        rospy.Subscriber("/map", OccupancyGrid, cls._on_map, queue_size=2)
        rospy.Subscriber("/tf", TFMessage, cls._on_tf, queue_size=200)
        cls.launch = roslaunch.scriptapi.ROSLaunch()
        cls.launch.start()
        cls.drive(ROOM_A, "room_a")

    @classmethod
    def tearDownClass(cls):
        cls.launch.stop()

    # ------------------------------------------------------------------ inputs
    @classmethod
    def _on_truth(cls, msg):
        p = msg.pose.pose
        with cls.lock:
            cls.truth.append(msg.header.stamp.to_sec(), (p.position.x, p.position.y, yaw_of(p.orientation)))

    @classmethod
    def _on_pose(cls, msg):
        p = msg.pose.pose
        with cls.lock:
            cls.estimates.append((msg.header.stamp.to_sec(), (p.position.x, p.position.y, yaw_of(p.orientation))))

    @classmethod
    def _on_map(cls, msg):
        with cls.lock:
            cls.grid = msg

    @classmethod
    def _on_tf(cls, msg):
        for t in msg.transforms:
            if t.header.frame_id == "map" and t.child_frame_id == "odom":
                with cls.lock:
                    cls.map_to_odom_times.append(rospy.Time.now().to_sec())

    # ------------------------------------------------------------------ helpers
    @classmethod
    def drive(cls, waypoints, name, timeout=400.0):
        """Drive ``waypoints`` with a drive_route node of our own; wait until it finishes."""
        path = os.path.join(cls.folder, name + ".yaml")
        with open(path, "w") as stream:
            yaml.safe_dump({"world": "rooms", "waypoints": waypoints}, stream)
        cls.finished[name] = False
        topic = "/drive_{}/finished".format(name)
        rospy.Subscriber(topic, Bool, lambda msg, n=name: cls.finished.__setitem__(n, cls.finished[n] or msg.data))
        rospy.set_param("/drive_{}/route".format(name), path)
        rospy.set_param("/drive_{}/exit_when_done".format(name), True)
        cls.launch.launch(roslaunch.core.Node("ndt2d_mapping", "drive_route", name="drive_" + name, output="screen"))
        deadline = time.time() + timeout
        while not cls.finished[name] and time.time() < deadline and not rospy.is_shutdown():
            time.sleep(0.2)
        assert cls.finished[name], "the route {} did not finish within {} s".format(name, timeout)
        time.sleep(2.0)   # the mapper drains its queue

    @classmethod
    def restart_mapper(cls, **params):
        """Stop data_handle (it saves on shutdown) and start a new one with ``params``."""
        rosnode.kill_nodes(["/data_handle"])
        deadline = time.time() + 60
        while "/data_handle" in rosnode.get_node_names() and time.time() < deadline:
            time.sleep(0.5)
        time.sleep(1.0)
        for key, value in params.items():
            rospy.set_param("/data_handle/" + key, value)
        with cls.lock:
            cls.estimates = []
        cls.launch.launch(roslaunch.core.Node("ndt2d_mapping", "data_handle", name="data_handle", output="screen"))
        rospy.wait_for_service("/data_handle/save_map", timeout=60)

    def save(self):
        response = rospy.ServiceProxy("/data_handle/save_map", Trigger)()
        self.assertTrue(response.success, response.message)
        return response.message

    def truth_at(self, stamps):
        with self.lock:
            return self.truth.interpolate(stamps, tolerance=0.05)

    # ------------------------------------------------------------------ the phases, in order
    def test_1_map_to_odom_is_published_fresh_and_the_map_is_in_map(self):
        transform = self.tf_buffer.lookup_transform("map", "odom", rospy.Time(0), rospy.Duration(2.0))
        age = rospy.Time.now().to_sec() - transform.header.stamp.to_sec()
        self.assertLessEqual(age, rospy.get_param("~max_tf_age"), "map -> odom is {:.2f} s old".format(age))
        with self.lock:
            stamps = [t for t in self.map_to_odom_times if t > rospy.Time.now().to_sec() - 4.0]
        self.assertGreaterEqual(len(stamps) / 4.0, 15.0, "map -> odom at {:.1f} Hz".format(len(stamps) / 4.0))
        with self.lock:
            grid = self.grid
        self.assertIsNotNone(grid, "no /map received")
        self.assertEqual(grid.header.frame_id, "map")

    def test_2_scores_and_trajectory_of_room_a(self):
        path = self.save()
        loaded = load_map(path)
        self.assertIsNotNone(loaded.slam_state, "the SLAM map has no keyframes")
        world, _ = resolve_world(rospy.get_param("~world"))
        height = read_drive_geometry(process_xacro()).laser_offset[2]
        with self.lock:
            true_path = self.truth.interpolate(self.truth.times)
            estimates = list(self.estimates)
        scores = score_world(loaded.grid, loaded.config, world, true_path, height)
        rospy.loginfo("room A scores: {}".format(scores.as_dict()))
        self.assertGreaterEqual(scores.precision_10cm, rospy.get_param("~min_precision_10cm"))
        self.assertLessEqual(scores.ghosts, rospy.get_param("~max_ghosts"))
        self.assertGreaterEqual(scores.coverage, rospy.get_param("~min_coverage"))
        with self.lock:
            first, last = self.truth.times[0], self.truth.times[-1]
        estimates = [(s, p) for s, p in estimates if first <= s <= last]    # (the truth came a little later)
        stamps = np.array([s for s, _ in estimates])
        poses = np.array([p for _, p in estimates])
        error = se2.distance(poses, self.truth_at(stamps))
        ate = float(np.sqrt(np.mean(error ** 2)))
        rospy.loginfo("room A: ATE {:.3f} m (max {:.3f} m) over {} poses".format(ate, error.max(), len(error)))
        self.assertGreater(len(error), 200)
        self.assertLessEqual(ate, rospy.get_param("~max_ate"))

    def test_3_the_restarted_mapper_continues_the_saved_map(self):
        first = os.path.join(self.folder, "rooms.yaml")
        self.restart_mapper(map_file=first)       # saved on shutdown; continued, and saved there again
        before = load_map(first)
        self.drive(INTO_ROOM_B, "into_room_b")
        after = load_map(self.save())
        old = {tuple(i) for i in before.grid.parameters().index}
        new = {tuple(i) for i in after.grid.parameters().index}
        rospy.loginfo("cells: {} before, {} after, {} of the old ones kept".format(len(old), len(new), len(old & new)))
        self.assertGreaterEqual(len(old & new), 0.95 * len(old))       # the old cells are still there ...
        # ... and room B's joined them (from room A the laser saw much of room B through the doorway)
        self.assertGreater(len(new - old), 10)
        self.assertGreater(len(after.slam_state["stamps"]), len(before.slam_state["stamps"]))
        with self.lock:
            estimates = list(self.estimates)
        stamps = np.array([s for s, _ in estimates])
        error = se2.distance(np.array([p for _, p in estimates]), self.truth_at(stamps))
        self.assertLessEqual(error.max(), rospy.get_param("~max_continued_error"))

    def test_4_localization_from_an_offset_start_converges(self):
        saved = os.path.join(self.folder, "rooms.yaml")
        self.restart_mapper(map_file=saved, mode="localization")
        time.sleep(2.0)
        with self.lock:
            now = self.truth.times[-1]
            truth = self.truth.interpolate([now])[0]
        offset = rospy.get_param("~localization_offset")
        start = se2.compose(truth, offset)
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = "map"
        msg.header.stamp = rospy.Time.now()
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(start[0]), float(start[1])
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(start[2] / 2), math.cos(start[2] / 2)
        msg.pose.covariance = list(np.diag([0.25, 0.25, 0, 0, 0, 0.07]).reshape(36))
        publisher = rospy.Publisher("/initialpose", PoseWithCovarianceStamped, queue_size=1, latch=True)
        time.sleep(1.0)
        publisher.publish(msg)
        started = rospy.Time.now().to_sec()
        self.drive(BACK_IN_ROOM_A, "back_in_room_a")
        with self.lock:
            estimates = [(s, p) for s, p in self.estimates if s >= started + rospy.get_param("~localization_time")]
        self.assertGreater(len(estimates), 20, "too few poses after the first {} s".format(
            rospy.get_param("~localization_time")))
        stamps = np.array([s for s, _ in estimates])
        poses = np.array([p for _, p in estimates])
        truth = self.truth_at(stamps)
        error, yaw = se2.distance(poses, truth), se2.angle_difference(poses, truth)
        rospy.loginfo("localization: error at most {:.3f} m / {:.2f} deg after {} s".format(
            error.max(), math.degrees(yaw.max()), rospy.get_param("~localization_time")))
        self.assertLessEqual(error.max(), rospy.get_param("~max_localization_error"))
        self.assertLessEqual(yaw.max(), rospy.get_param("~max_localization_yaw_error"))


if __name__ == "__main__":
    rostest.rosrun("ndt2d_mapping", "slam_integration", SlamIntegration, sys.argv)
