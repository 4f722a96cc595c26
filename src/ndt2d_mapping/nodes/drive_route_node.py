"""``drive_route`` node: drives the robot along a route of waypoints (config/routes),
so demos and tests need no keyboard.

Follows the pose on ``~pose_topic`` (default ``/ground_truth/odom``: like a person at
the keyboard, it sees where the robot really is, so odometry noise cannot steer it into
a wall; it falls back to ``/odom`` when no ground truth arrives within 2 s) and
publishes ``/cmd_vel`` at ``~rate`` Hz (sim time).  Parameters:
``~route`` (a name in config/routes or a YAML path), ``~linear_speed``,
``~angular_speed``, ``~goal_tolerance``, ``~heading_tolerance``, ``~stop_and_scan``,
``~stop_duration``, ``~scan_spacing`` (see ``ndt2d_mapping.route.RouteConfig``),
``~rate`` (20 Hz), ``~start_delay`` (s of sim time before moving, 1.0), ``~exit_when_done``
(true: exit 0 when the last waypoint is reached, so a launch file can end with it;
false: stay, e.g. for tests).  Latched ``~finished`` (std_msgs/Bool) turns true at the end.
"""
from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import fields, replace

import rospy
from geometry_msgs.msg import Twist
from std_msgs.msg import Bool
from nav_msgs.msg import Odometry as OdometryMsg

from ..errors import ConfigError, InputRejected
from ..route import RouteConfig, RouteFollower, load_route, route_length
from .conversions import odometry_from_msg


def main():
    rospy.init_node("drive_route")
    try:
        route_name = str(rospy.get_param("~route", "willow_garage"))
        world, waypoints = load_route(route_name)
        values = {}
        for f in fields(RouteConfig):
            if rospy.has_param("~" + f.name):
                values[f.name] = rospy.get_param("~" + f.name)
        config = replace(RouteConfig(), **values).validate()
        rate_hz = float(rospy.get_param("~rate", 20.0))
        start_delay = float(rospy.get_param("~start_delay", 1.0))
        exit_when_done = bool(rospy.get_param("~exit_when_done", True))
        if not rate_hz > 0 or not math.isfinite(rate_hz):
            raise ConfigError("parameter '~rate' must be a positive number, got {!r}".format(rate_hz))
    except ConfigError as error:
        rospy.logfatal(str(error))
        sys.exit(2)
    follower = RouteFollower(waypoints, config)
    pub = rospy.Publisher("cmd_vel", Twist, queue_size=1)
    finished_pub = rospy.Publisher("~finished", Bool, queue_size=1, latch=True)
    finished_pub.publish(Bool(False))
    lock = threading.Lock()
    latest = {}

    def on_odom(msg):
        try:
            odom = odometry_from_msg(msg)
        except InputRejected as rejected:   # untrusted input: skipped, the last good pose kept
            rospy.logwarn_throttle(5.0, "ignoring a pose message: {}".format(rejected))
            return
        with lock:
            latest["odom"] = odom

    pose_topic = str(rospy.get_param("~pose_topic", "/ground_truth/odom"))
    subscriber = rospy.Subscriber(pose_topic, OdometryMsg, on_odom, queue_size=1)
    waited = time.time() + 2.0
    while not rospy.is_shutdown() and "odom" not in latest and time.time() < waited:
        time.sleep(0.05)
    if "odom" not in latest and pose_topic != "odom":
        rospy.logwarn("no pose on {} within 2 s: following /odom instead".format(pose_topic))
        subscriber.unregister()
        rospy.Subscriber("odom", OdometryMsg, on_odom, queue_size=1)
    rospy.loginfo("driving route {!r} ({} waypoints, {:.1f} m{})".format(
        route_name, len(waypoints), route_length(waypoints),
        ", stop and scan every {} m for {} s".format(config.scan_spacing, config.stop_duration)
        if config.stop_and_scan else ""))
    while not rospy.is_shutdown() and rospy.Time.now().to_sec() == 0.0:
        rospy.sleep(0.01)
    rate = rospy.Rate(rate_hz)
    first_odom = None
    try:
        while not rospy.is_shutdown() and not follower.done:
            with lock:
                odom = latest.get("odom")
            now = rospy.Time.now().to_sec()
            if odom is not None and first_odom is None:
                first_odom = now
            if odom is None or now - first_odom < start_delay:
                rate.sleep()   # wait for odometry, then give the mapper a moment to start
                continue
            v, w = follower.command(now, odom[1])
            twist = Twist()
            twist.linear.x, twist.angular.z = v, w
            pub.publish(twist)
            rate.sleep()
    except rospy.ROSInterruptException:
        return
    pub.publish(Twist())
    finished_pub.publish(Bool(True))
    rospy.loginfo("route {!r} finished at t={:.1f} s ({} stops)".format(route_name, rospy.Time.now().to_sec(), follower.stops))
    if not exit_when_done:
        rospy.spin()
