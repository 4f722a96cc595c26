#!/usr/bin/env python3
"""rostest node (window.test, run under xvfb-run by tests/test_rostests.py): the mapper
with its map window open on a TkAgg display survives ~save_map called from its service
thread, again and again (issue: "main thread is not in main loop", Tcl_AsyncDelete, exit
-6 some 30-60 s after a save).  This test feeds the node scans of a square room (as
services_integration does) and watches it for ~watch_time s after the saves."""
import os
import sys
import time
import unittest

import rosnode
import rospy
import rostest
from std_srvs.srv import Trigger

from ndt2d_mapping.nodes.diagnostics_monitor import DiagnosticsMonitor

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from services_integration import Robot  # noqa: E402  (the scans, odometry and tf of a swaying robot)

NODE = "/data_handle"


class WindowIntegration(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("window_integration_test")
        cls.monitor = DiagnosticsMonitor()
        cls.robot = Robot()
        cls.robot.start()

    def diagnostics(self):
        return self.monitor.snapshot()

    def test_saves_with_the_window_open(self):
        if not os.environ.get("DISPLAY"):
            self.skipTest("no display: run it under xvfb-run (tests/test_rostests.py does)")
        deadline = time.time() + 120
        while time.time() < deadline and int(self.diagnostics()[0].get("scans_used", 0)) < 20:
            time.sleep(0.5)
        values, _ = self.diagnostics()
        self.assertEqual(values.get("window"), "TkAgg", "the window is not on a Tk display: {}".format(values))
        rospy.wait_for_service(NODE + "/save_map", timeout=60)
        save = rospy.ServiceProxy(NODE + "/save_map", Trigger)
        for _ in range(rospy.get_param("~saves")):
            response = save()
            self.assertTrue(response.success, response.message)
            self.assertTrue(os.path.isfile(os.path.splitext(response.message)[0] + ".png"))
            time.sleep(1.0)
        watch = rospy.get_param("~watch_time")
        started = time.time()
        while time.time() - started < watch:
            _, before = self.diagnostics()
            time.sleep(5.0)
            values, after = self.diagnostics()
            self.assertGreater(after, before, "no /diagnostics for 5 s, {:.0f} s after the saves".format(
                time.time() - started))
            self.assertIn(NODE, rosnode.get_node_names())
        self.assertTrue(save().success)            # and it still saves
        self.assertGreater(int(self.diagnostics()[0]["scans_used"]), int(values["scans_used"]) - 1)


if __name__ == "__main__":
    rostest.rosrun("ndt2d_mapping", "window_integration", WindowIntegration, sys.argv)
