"""ROS messages ↔ plain values: the only place where message types meet numpy."""
from __future__ import annotations

import math
from typing import Iterable, Sequence, Tuple

import numpy as np
import rospy
from geometry_msgs.msg import Quaternion, TransformStamped
from nav_msgs.msg import Odometry as OdometryMsg
from sensor_msgs.msg import JointState, LaserScan

from ..scan import ScanData


def yaw_to_quaternion(yaw: float) -> Quaternion:
    return Quaternion(0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_to_yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def stamp(seconds: float) -> rospy.Time:
    return rospy.Time.from_sec(seconds)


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


def ground_truth_msg(truth, frame_id: str, child_frame_id: str) -> OdometryMsg:
    """``ndt2d_mapping.sim.simulation.GroundTruth`` → nav_msgs/Odometry: the full 3D pose
    (pitch and roll included) and twist in the child frame; covariances zero (exact)."""
    msg = OdometryMsg()
    msg.header.stamp = stamp(truth.stamp)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    pose, twist = msg.pose.pose, msg.twist.twist
    pose.position.x, pose.position.y, pose.position.z = truth.position
    pose.orientation = Quaternion(*truth.orientation)
    twist.linear.x, twist.linear.y, twist.linear.z = truth.linear
    twist.angular.x, twist.angular.y, twist.angular.z = truth.angular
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
    """sensor_msgs/LaserScan → :class:`ndt2d_mapping.scan.ScanData` (validated later)."""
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
        frame_id=msg.header.frame_id,
    )


def odometry_from_msg(msg: OdometryMsg) -> Tuple[float, Tuple[float, float, float], Tuple[float, float]]:
    """nav_msgs/Odometry → (stamp s, (x, y, yaw) in its frame, (v, ω) in the child frame)."""
    p = msg.pose.pose
    return (msg.header.stamp.to_sec(), (p.position.x, p.position.y, quaternion_to_yaw(p.orientation)),
            (msg.twist.twist.linear.x, msg.twist.twist.angular.z))
