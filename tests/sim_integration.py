#!/usr/bin/env python3
"""rostest node (sim.test): the simulator driven through ROS - /cmd_vel, bad input,
pause/unpause/reset, and invalid parameters, a spawn inside a wall and a map image past
its budget stopping the node with a clear message (exit code 2, no traceback)."""
import math
import os
import subprocess
import sys
import threading
import time
import unittest

import rospy
import rostest
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from roslib.packages import find_node
from std_srvs.srv import Empty


def yaw_of(q):
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class SimulatorIntegration(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("sim_integration_test")
        cls.lock = threading.Lock()
        cls.truth = None
        cls.odom = None
        cls.clock = None
        rospy.Subscriber("/ground_truth/odom", Odometry, cls._on_truth, queue_size=10)
        rospy.Subscriber("/odom", Odometry, cls._on_odom, queue_size=10)
        rospy.Subscriber("/clock", Clock, cls._on_clock, queue_size=10)
        cls.cmd = rospy.Publisher("/cmd_vel", Twist, queue_size=10)
        deadline = time.time() + 60
        while (cls.truth is None or cls.odom is None) and time.time() < deadline:
            time.sleep(0.05)
        assert cls.truth is not None, "no /ground_truth/odom within 60 s"
        rospy.wait_for_service("/simulator/reset", 30)

    @classmethod
    def _on_truth(cls, msg):
        with cls.lock:
            cls.truth = msg

    @classmethod
    def _on_odom(cls, msg):
        with cls.lock:
            cls.odom = msg

    @classmethod
    def _on_clock(cls, msg):
        with cls.lock:
            cls.clock = msg.clock.to_sec()

    def pose(self, which="truth"):
        with self.lock:
            msg = self.truth if which == "truth" else self.odom
        p = msg.pose.pose
        return p.position.x, p.position.y, yaw_of(p.orientation)

    def wait_sim(self, seconds):
        """Wait ``seconds`` of simulated time (the simulator may run faster than real time)."""
        end = rospy.get_time() + seconds
        while rospy.get_time() < end and not rospy.is_shutdown():
            time.sleep(0.01)

    def send_for(self, linear, angular, seconds, rate=10.0):
        twist = Twist()
        twist.linear.x, twist.angular.z = linear, angular
        end = rospy.get_time() + seconds
        while rospy.get_time() < end:
            self.cmd.publish(twist)
            self.wait_sim(1.0 / rate)

    def reset(self):
        rospy.ServiceProxy("/simulator/reset", Empty)()
        self.wait_sim(0.5)

    def test_1_clock_runs_in_sim_time(self):
        with self.lock:
            first = self.clock
        self.assertIsNotNone(first)
        self.wait_sim(1.0)
        with self.lock:
            second = self.clock
        # Our /clock callback and rospy's own may see a tick in either order: allow one
        # clock period (50 Hz) less.
        self.assertGreaterEqual(second - first, 1.0 - 0.02 - 1e-9)

    def test_2_drive_through_cmd_vel(self):
        self.reset()
        x0, y0, _ = self.pose()
        self.send_for(0.5, 0.0, 2.0)
        self.send_for(0.0, 0.0, 1.0)
        x1, y1, _ = self.pose()
        distance = math.hypot(x1 - x0, y1 - y0)
        expected = rospy.get_param("~drive_distance")
        self.assertAlmostEqual(distance, expected, delta=rospy.get_param("~drive_tolerance"))
        ox, oy, _ = self.pose("odom")
        self.assertLess(math.hypot(ox - x1, oy - y1), 0.02, "ideal odometry should match the ground truth")

    def test_3_non_finite_commands_are_ignored(self):
        self.reset()
        x0, y0, _ = self.pose()
        self.send_for(float("nan"), 0.0, 1.0)
        self.send_for(0.3, float("inf"), 1.0)
        x1, y1, _ = self.pose()
        self.assertLess(math.hypot(x1 - x0, y1 - y0), 0.005)

    def test_4_too_fast_commands_are_clamped(self):
        self.reset()
        self.send_for(5.0, 0.0, 2.0)
        with self.lock:
            speed = self.truth.twist.twist.linear.x
        self.send_for(0.0, 0.0, 1.5)
        self.assertAlmostEqual(speed, rospy.get_param("~max_linear_speed"), delta=0.03)

    def test_5_pause_and_unpause(self):
        rospy.ServiceProxy("/simulator/pause_physics", Empty)()
        with self.lock:
            before = self.clock
        time.sleep(1.0)
        with self.lock:
            paused = self.clock
        rospy.ServiceProxy("/simulator/unpause_physics", Empty)()
        time.sleep(1.0)
        with self.lock:
            after = self.clock
        self.assertLess(paused - before, 0.05, "the clock must stop while paused")
        self.assertGreater(after - paused, 0.2, "the clock must run again after unpause")

    def test_6_reset_returns_to_spawn(self):
        self.send_for(0.5, 0.8, 1.5)
        self.reset()
        x, y, _ = self.pose()
        self.assertAlmostEqual(x, rospy.get_param("~spawn_x"), delta=0.01)
        self.assertAlmostEqual(y, rospy.get_param("~spawn_y"), delta=0.01)

    def run_simulator(self, *args, name="bad_simulator"):
        """Start another simulator with bad parameters; (exit code, output).  Its private
        parameters stay on the master: each test names its own node."""
        executable = find_node("ndt2d_mapping", "simulator")[0]
        process = subprocess.run([sys.executable, executable, "__name:=" + name] + list(args),
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=60,
                                 env=dict(os.environ))
        return process.returncode, process.stdout.decode(errors="replace")

    def test_7_unknown_world_lists_the_worlds(self):
        code, output = self.run_simulator("_world:=atlantis")
        self.assertNotEqual(code, 0)
        self.assertIn("unknown world 'atlantis'", output)
        for name in ("obstacles", "rooms", "willow_garage"):
            self.assertIn(name, output)

    def test_8_invalid_parameter_is_named(self):
        code, output = self.run_simulator("_world:=obstacles", "_physics_rate:=-5")
        self.assertNotEqual(code, 0)
        self.assertIn("physics_rate", output)

    def test_9_spawn_inside_a_wall_is_refused(self):
        code, output = self.run_simulator("_world:=obstacles", "_spawn_x:=5.05", "_spawn_y:=0.0",
                                          name="simulator_in_a_wall")
        self.assertEqual(code, 2)
        self.assertIn("spawn (5.05, 0) in world obstacles", output)
        self.assertIn("would start inside a wall", output)
        self.assertIn("the nearest free spot is (", output)
        self.assertNotIn("Traceback", output)

    def test_10_a_map_image_past_its_budget_is_refused(self):
        import tempfile
        folder = tempfile.mkdtemp(prefix="ndt2d_huge_map_")
        with open(os.path.join(folder, "huge.pgm"), "wb") as stream:
            stream.write(b"P5\n20000 20000\n255\n" + bytes(1000))        # the header is enough
        path = os.path.join(folder, "huge.yaml")
        with open(path, "w") as stream:
            stream.write("image: huge.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
        code, output = self.run_simulator("_world:=" + path, name="simulator_of_a_huge_map")
        self.assertEqual(code, 2)
        self.assertIn(path + ": image", output)
        self.assertIn("more than the 64,000,000 pixels a map image may have", output)
        self.assertNotIn("Traceback", output)


if __name__ == "__main__":
    rostest.rosrun("ndt2d_mapping", "simulator_integration", SimulatorIntegration, sys.argv)
