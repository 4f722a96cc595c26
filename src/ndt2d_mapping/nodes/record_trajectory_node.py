"""``record_trajectory`` node: the poses of a nav_msgs/Odometry topic (default
``/ground_truth/odom``), written as a TUM trajectory file when the node stops, e.g. to
score a SLAM run against the simulator's truth (``tools/demo.py``).  Parameters:
``~topic``, ``~output`` (the TUM path; a relative one is taken from ``~working_directory``, else the
node's own folder), ``~min_step`` (s between poses kept, 0.02)."""
from __future__ import annotations

import os
import sys
import threading

import rospy
from nav_msgs.msg import Odometry as OdometryMsg

from ..errors import InputRejected
from ..trajectory import write_tum
from .cli import answer_help
from .conversions import odometry_from_msg


def main():
    answer_help("record_trajectory", __doc__, whole_doc=True)
    rospy.init_node("record_trajectory")
    topic = str(rospy.get_param("~topic", "/ground_truth/odom"))
    output = str(rospy.get_param("~output", "ground_truth.tum"))
    # relative to the folder roslaunch was started in (~working_directory), as data_handle's files
    output = os.path.join(str(rospy.get_param("~working_directory", "") or os.getcwd()), os.path.expanduser(output))
    min_step = float(rospy.get_param("~min_step", 0.02))
    stamps, poses, lock = [], [], threading.Lock()

    def on_odom(msg):
        try:
            t, pose, _ = odometry_from_msg(msg)
        except InputRejected:
            return
        with lock:
            if not stamps or t >= stamps[-1] + min_step:
                stamps.append(t)
                poses.append(pose)

    rospy.Subscriber(topic, OdometryMsg, on_odom, queue_size=100)
    rospy.spin()
    with lock:
        if len(stamps) >= 2:
            write_tum(output, stamps, poses, ["poses of {} (record_trajectory)".format(topic)])
            print("[record_trajectory] {} poses of {} written to {}".format(len(stamps), topic, output), flush=True)
        else:
            print("[record_trajectory] no poses received on {}".format(topic), file=sys.stderr, flush=True)
