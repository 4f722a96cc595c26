#!/usr/bin/env python3
"""rostest node (mapping.test): the whole ROS pipeline on `obstacles`, scored."""
import math
import os
import sys
import threading
import time
import unittest

import numpy as np
import rospy
import rostest
from nav_msgs.msg import OccupancyGrid, Odometry
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ndt2d_mapping.experiments import run_mapping, score_world
from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.sim.robot_description import process_xacro, read_drive_geometry
from ndt2d_mapping.sim.worlds import resolve_world


class MappingIntegration(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        rospy.init_node("mapping_integration_test")
        cls.lock = threading.Lock()
        cls.markers = {}
        cls.grid = None
        cls.finished = False
        cls.true_path = []
        rospy.Subscriber("/data_handle/markers", MarkerArray, cls._on_markers, queue_size=50)
        rospy.Subscriber("/map", OccupancyGrid, cls._on_map, queue_size=2)
        rospy.Subscriber("/drive_route/finished", Bool, cls._on_finished, queue_size=2)
        rospy.Subscriber("/ground_truth/odom", Odometry, cls._on_truth, queue_size=100)
        deadline = time.time() + 480
        while not cls.finished and time.time() < deadline and not rospy.is_shutdown():
            time.sleep(0.2)
        assert cls.finished, "the route did not finish within 480 s"
        time.sleep(3.0)   # let the mapper drain its queue and publish

    @classmethod
    def _on_markers(cls, msg):
        with cls.lock:
            for marker in msg.markers:
                if marker.action == marker.DELETEALL:    # the map was rebuilt (SLAM): new ids follow
                    cls.markers.clear()
                else:
                    cls.markers[marker.id] = marker

    @classmethod
    def _on_map(cls, msg):
        with cls.lock:
            cls.grid = msg

    @classmethod
    def _on_finished(cls, msg):
        cls.finished = cls.finished or msg.data

    @classmethod
    def _on_truth(cls, msg):
        p = msg.pose.pose
        yaw = 2 * math.atan2(p.orientation.z, p.orientation.w)
        with cls.lock:
            cls.true_path.append((p.position.x, p.position.y, yaw))

    def test_markers_and_map_are_published(self):
        with self.lock:
            markers, grid = dict(self.markers), self.grid
        self.assertGreater(len(markers), 100)
        for marker in list(markers.values())[:20]:
            self.assertEqual(marker.header.frame_id, "map")
            self.assertGreater(marker.scale.x, 0.0)
        self.assertIsNotNone(grid, "no /map received")
        data = np.array(grid.data)
        self.assertAlmostEqual(grid.info.resolution, 0.05)
        self.assertEqual(len(data), grid.info.width * grid.info.height)
        self.assertGreater(np.sum(data == 100), 500)

    def test_saved_map_lies_along_the_walls_and_matches_the_in_process_run(self):
        response = rospy.ServiceProxy("/data_handle/save_map", Trigger)()
        self.assertTrue(response.success, response.message)
        self.assertTrue(os.path.isfile(response.message))
        loaded = load_map(response.message)
        self.assertGreater(len(loaded.grid), 100)
        world, _ = resolve_world(rospy.get_param("~world"))
        height = read_drive_geometry(process_xacro()).laser_offset[2]
        with self.lock:
            path = np.array(self.true_path)
        ros = score_world(loaded.grid, loaded.config, world, path, height)
        rospy.loginfo("ROS pipeline scores: {}".format(ros.as_dict()))
        self.assertGreaterEqual(ros.precision_10cm, rospy.get_param("~min_precision_10cm"))
        self.assertLessEqual(ros.p95_distance, rospy.get_param("~max_p95_distance"))
        self.assertGreaterEqual(ros.coverage, rospy.get_param("~min_coverage"))
        self.assertLessEqual(ros.ghosts, rospy.get_param("~max_ghosts"))
        local = run_mapping(rospy.get_param("~world"), rospy.get_param("~preset"),
                            odometry=rospy.get_param("~odometry")).scores
        rospy.loginfo("in-process scores: {}".format(local.as_dict()))
        share = rospy.get_param("~tolerance_share")
        for name in ("precision_5cm", "precision_10cm", "coverage", "ghosts"):
            self.assertAlmostEqual(getattr(ros, name), getattr(local, name), delta=share, msg=name)
        self.assertAlmostEqual(ros.cells, local.cells, delta=rospy.get_param("~tolerance_cells") * local.cells)


if __name__ == "__main__":
    rostest.rosrun("ndt2d_mapping", "mapping_integration", MappingIntegration, sys.argv)
