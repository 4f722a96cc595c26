"""ROS messages ↔ plain values: the only place where message types meet numpy.

Every incoming message is untrusted: the ``*_from_msg`` functions apply the rules of
:mod:`ndt2d_mapping.validation` and raise :class:`~ndt2d_mapping.errors.InputRejected`
(with the reason it is counted under) rather than hand on a value that is not finite, a
frame id tf2 would refuse, or a time tf2 would abort on.  Times go to ``rospy.Time``
only through :func:`ros_time`."""
from __future__ import annotations

import math
from typing import Iterable, Sequence, Tuple

import numpy as np
import rospy
from geometry_msgs.msg import Quaternion, TransformStamped
from nav_msgs.msg import Odometry as OdometryMsg
from sensor_msgs.msg import JointState, LaserScan

from ..errors import InputRejected
from ..scan import ScanData
from ..validation import (BAD_POSE, MAX_BEAMS, TOO_MANY_BEAMS, check_frame_id, is_finite, ros_time_parts,
                          yaw_of_quaternion)


def yaw_to_quaternion(yaw: float) -> Quaternion:
    return Quaternion(0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_to_yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def ros_time(seconds: float, what: str = "stamp") -> rospy.Time:
    """``rospy.Time`` of a time checked to be a valid ROS time (else InputRejected)."""
    return rospy.Time(*ros_time_parts(seconds, what))


def stamp(seconds: float) -> rospy.Time:
    return ros_time(seconds)


def odometry_msg(odom, frame_id: str, child_frame_id: str) -> OdometryMsg:
    """``ndt2d_mapping.sim.simulation.Odometry`` → nav_msgs/Odometry (twist in the child frame)."""
    msg = OdometryMsg()
    msg.header.stamp = stamp(odom.stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    x, y, yaw = odom.pose
    msg.pose.pose.position.x = x
    msg.pose.pose.position.y = y
    msg.pose.pose.orientation = yaw_to_quaternion(yaw)
    msg.pose.covariance = np.asarray(odom.pose_covariance, dtype=float).reshape(36).tolist()
    msg.twist.twist.linear.x = odom.linear
    msg.twist.twist.angular.z = odom.angular
    msg.twist.covariance = np.asarray(odom.twist_covariance, dtype=float).reshape(36).tolist()
    return msg


def transform_msg(seconds: float, frame_id: str, child_frame_id: str,
                  pose: Tuple[float, float, float], z: float = 0.0) -> TransformStamped:
    msg = TransformStamped()
    msg.header.stamp = stamp(seconds)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.transform.translation.x = pose[0]
    msg.transform.translation.y = pose[1]
    msg.transform.translation.z = z
    msg.transform.rotation = yaw_to_quaternion(pose[2])
    return msg


def laser_scan_msg(scan, frame_id: str) -> LaserScan:
    """``ndt2d_mapping.sim.simulation.LaserScanData`` → sensor_msgs/LaserScan."""
    msg = LaserScan()
    msg.header.stamp = stamp(scan.stamp)
    msg.header.frame_id = frame_id
    msg.angle_min = scan.angle_min
    msg.angle_increment = scan.angle_increment
    msg.angle_max = scan.angle_min + scan.angle_increment * (len(scan.ranges) - 1)
    msg.time_increment = scan.time_increment
    msg.scan_time = scan.scan_time
    msg.range_min = scan.range_min
    msg.range_max = scan.range_max
    msg.ranges = scan.ranges.tolist()
    return msg


def joint_state_msg(seconds: float, names: Sequence[str], positions: Iterable[float],
                    velocities: Iterable[float]) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp(seconds)
    msg.name = list(names)
    msg.position = [float(v) for v in positions]
    msg.velocity = [float(v) for v in velocities]
    return msg


def scan_from_msg(msg: LaserScan) -> ScanData:
    """sensor_msgs/LaserScan → :class:`ndt2d_mapping.scan.ScanData`.  The beam count and
    frame id are checked here (before the ranges are copied; the frame id without tf1's
    leading '/'), the header's numbers by :func:`ndt2d_mapping.scan.validate_scan`."""
    if len(msg.ranges) > MAX_BEAMS:
        raise InputRejected(TOO_MANY_BEAMS, "{} beams (at most {})".format(len(msg.ranges), MAX_BEAMS))
    frame_id = check_frame_id(msg.header.frame_id, "header.frame_id")
    return ScanData(
        stamp=msg.header.stamp.to_sec(),
        ranges=np.asarray(msg.ranges, dtype=float),
        angle_min=msg.angle_min,
        angle_max=msg.angle_max,
        angle_increment=msg.angle_increment,
        time_increment=msg.time_increment,
        scan_time=msg.scan_time,
        range_min=msg.range_min,
        range_max=msg.range_max,
        frame_id=frame_id,
    )


def odometry_from_msg(msg: OdometryMsg) -> Tuple[float, Tuple[float, float, float], Tuple[float, float]]:
    """nav_msgs/Odometry → (stamp s, (x, y, yaw) in its frame, (v, ω) in the child frame).
    Raises InputRejected (``bad_pose``) for a position, twist or orientation that is not
    finite, or an orientation that is not a unit quaternion."""
    p = msg.pose.pose
    q = p.orientation
    yaw = yaw_of_quaternion(q.x, q.y, q.z, q.w, "pose.orientation")
    pose = (p.position.x, p.position.y, yaw)
    twist = (msg.twist.twist.linear.x, msg.twist.twist.angular.z)
    if not is_finite(*pose, *twist):
        raise InputRejected(BAD_POSE, "odometry pose {} or twist {} is not finite".format(pose, twist))
    return msg.header.stamp.to_sec(), pose, twist


def checked_transform(msg) -> TransformStamped:
    """A geometry_msgs/TransformStamped copy of ``msg`` (any class with its fields, e.g.
    one read from a bag) that tf2 accepts without complaint: frame ids valid (tf1's
    leading '/' removed) and different, translation finite, rotation a unit quaternion.
    Raises InputRejected otherwise (tf2 itself would log an error for each one)."""
    parent = check_frame_id(msg.header.frame_id, "transform header.frame_id")
    child = check_frame_id(msg.child_frame_id, "transform child_frame_id")
    if parent == child:
        raise InputRejected("bad_frame_id", "transform from {!r} to itself".format(parent))
    t, r = msg.transform.translation, msg.transform.rotation
    if not is_finite(t.x, t.y, t.z):
        raise InputRejected(BAD_POSE, "transform {} -> {}: translation not finite".format(parent, child))
    yaw_of_quaternion(r.x, r.y, r.z, r.w, "transform {} -> {}: rotation".format(parent, child))
    out = TransformStamped()
    out.header.stamp = rospy.Time(msg.header.stamp.secs, msg.header.stamp.nsecs)
    out.header.frame_id = parent
    out.child_frame_id = child
    out.transform.translation.x, out.transform.translation.y, out.transform.translation.z = t.x, t.y, t.z
    out.transform.rotation.x, out.transform.rotation.y, out.transform.rotation.z, out.transform.rotation.w = \
        r.x, r.y, r.z, r.w
    return out
