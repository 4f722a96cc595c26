"""``drive_route`` node: drives the robot along a route of waypoints (config/routes),
so demos and tests need no keyboard.

Follows the pose on ``~pose_topic`` (default ``/ground_truth/odom``: like a person at
the keyboard, it sees where the robot really is, so odometry noise cannot steer it into
a wall; it falls back to ``/odom`` when no ground truth arrives within 2 s of sim time) and
publishes ``/cmd_vel`` at ``~rate`` Hz of the poses' own time (sim time): each command
is computed as a pose arrives, from its stamp (:class:`~ndt2d_mapping.route.PoseDrivenControl`),
so the driver keeps up with a simulation many times faster than real time.
Parameters: ``~route`` (a name in config/routes or a YAML path), ``~linear_speed``,
``~angular_speed``, ``~goal_tolerance``, ``~heading_tolerance``, ``~stop_and_scan``,
``~stop_duration``, ``~scan_spacing`` (see ``ndt2d_mapping.route.RouteConfig``),
``~rate`` (20 Hz), ``~start_delay`` (s of sim time before moving, 1.0), ``~wait_for`` (a topic
whose first message must come before the robot moves, e.g. ``/data_handle/pose``; empty:
none), ``~exit_when_done``
(true: exit 0 when the last waypoint is reached, so a launch file can end with it;
false: stay, e.g. for tests).  Latched ``~finished`` (std_msgs/Bool) turns true at the
end; the log then says how late the commands were (sim time from the pose to the
command, measured on /clock).
"""
from __future__ import annotations

import sys
import threading
import time
from dataclasses import fields, replace

import numpy as np
import rospy
from geometry_msgs.msg import Twist
from std_msgs.msg import Bool
from nav_msgs.msg import Odometry as OdometryMsg

from ..errors import ConfigError, InputRejected
from ..route import PoseDrivenControl, RouteConfig, RouteFollower, load_route, route_length
from .cli import answer_help
from .conversions import odometry_from_msg


def main():
    answer_help("drive_route", __doc__, whole_doc=True)
    rospy.init_node("drive_route")
    try:
        route_name = str(rospy.get_param("~route", "willow_garage"))
        world, waypoints = load_route(route_name)
        values = {}
        for f in fields(RouteConfig):
            if rospy.has_param("~" + f.name):
                values[f.name] = rospy.get_param("~" + f.name)
        config = replace(RouteConfig(), **values).validate()
        rate_hz = rospy.get_param("~rate", 20.0)
        start_delay = rospy.get_param("~start_delay", 1.0)
        exit_when_done = bool(rospy.get_param("~exit_when_done", True))
        for name, value in (("~rate", rate_hz), ("~start_delay", start_delay)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError("parameter {!r} must be a number, got {!r}".format(name, value))
        control = PoseDrivenControl(RouteFollower(waypoints, config), float(rate_hz), float(start_delay))
    except ConfigError as error:
        rospy.logfatal(str(error))
        sys.exit(2)
    pub = rospy.Publisher("cmd_vel", Twist, queue_size=1)
    finished_pub = rospy.Publisher("~finished", Bool, queue_size=1, latch=True)
    finished_pub.publish(Bool(False))
    lock = threading.Lock()
    received = threading.Event()
    lateness = []       # s of sim time from a pose's stamp to its command
    # ~wait_for: a topic whose first message means "go" (e.g. the mapper's ~pose, so that
    # the map starts where the robot stands still: a map frame that starts at the odometry
    # frame before the robot has moved is the world's).
    wait_for = str(rospy.get_param("~wait_for", ""))
    ready = threading.Event()
    if wait_for:
        waiter = rospy.Subscriber(wait_for, rospy.AnyMsg, lambda _msg: ready.set(), queue_size=1)
    else:
        ready.set()

    def on_pose(msg):
        try:
            stamp, pose, _ = odometry_from_msg(msg)
        except InputRejected as rejected:   # untrusted input: skipped, the last good pose kept
            rospy.logwarn_throttle(5.0, "ignoring a pose message: {}".format(rejected))
            return
        received.set()
        if not ready.is_set():
            return
        with lock:
            command = control.on_pose(stamp, pose)
        if command is None:
            return
        twist = Twist()
        twist.linear.x, twist.angular.z = command
        pub.publish(twist)
        lateness.append(rospy.get_time() - stamp)

    pose_topic = str(rospy.get_param("~pose_topic", "/ground_truth/odom"))
    # tcp_nodelay: without it each small message may wait for the previous one's delayed
    # ACK (40 ms, half a second of sim time at 13x real time).
    subscriber = rospy.Subscriber(pose_topic, OdometryMsg, on_pose, queue_size=1, tcp_nodelay=True)
    while not rospy.is_shutdown() and rospy.get_time() == 0.0 and not received.is_set():
        time.sleep(0.01)     # the simulation has not started yet (loading a large world takes a while)
    started = rospy.get_time()
    while not rospy.is_shutdown() and not received.is_set() and rospy.get_time() < started + 2.0:
        time.sleep(0.01)
    if not received.is_set() and pose_topic != "odom" and not rospy.is_shutdown():
        rospy.logwarn("no pose on {} within 2 s of sim time: following /odom instead".format(pose_topic))
        subscriber.unregister()
        rospy.Subscriber("odom", OdometryMsg, on_pose, queue_size=1, tcp_nodelay=True)
    if wait_for:
        while not rospy.is_shutdown() and not ready.is_set():
            time.sleep(0.01)
        waiter.unregister()
    rospy.loginfo("driving route {!r} ({} waypoints, {:.1f} m{})".format(
        route_name, len(waypoints), route_length(waypoints),
        ", stop and scan every {} m for {} s".format(config.scan_spacing, config.stop_duration)
        if config.stop_and_scan else ""))
    while not rospy.is_shutdown() and not control.done:
        time.sleep(0.02)
    if rospy.is_shutdown():
        return
    pub.publish(Twist())
    finished_pub.publish(Bool(True))
    late = np.array(lateness[1:]) if len(lateness) > 1 else np.zeros(1)
    rospy.loginfo("route {!r} finished at t={:.1f} s ({} stops); {} commands, {:.3f} s late at the median, {:.3f} s "
                  "at most (sim time from pose to command)".format(
                      route_name, rospy.Time.now().to_sec(), control.follower.stops, control.commands,
                      float(np.median(late)), float(late.max())))
    if not exit_when_done:
        rospy.spin()
