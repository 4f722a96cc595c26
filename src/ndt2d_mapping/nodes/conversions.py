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
from ..reasons import Reason
from ..validation import MAX_BEAMS, check_frame_id, is_finite, ros_time_parts, yaw_of_quaternion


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


def laser_scan_msg(scan: ScanData, frame_id: str) -> LaserScan:
    """:class:`ndt2d_mapping.scan.ScanData` (the simulator's) → sensor_msgs/LaserScan in
    ``frame_id``."""
    msg = LaserScan()
    msg.header.stamp = stamp(scan.stamp)
    msg.header.frame_id = frame_id
    msg.angle_min = scan.angle_min
    msg.angle_increment = scan.angle_increment
    msg.angle_max = scan.angle_max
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
    """sensor_msgs/LaserScan → :class:`ndt2d_mapping.scan.ScanData`.  The beam count, the
    frame id (without tf1's leading '/') and the stamp (0 is no time: ``bad_time``) are
    checked here, before the ranges are copied; the header's numbers by
    :func:`ndt2d_mapping.scan.validate_scan`."""
    if len(msg.ranges) > MAX_BEAMS:
        raise InputRejected(Reason.TOO_MANY_BEAMS, "{} beams (at most {})".format(len(msg.ranges), MAX_BEAMS))
    frame_id = check_frame_id(msg.header.frame_id, "header.frame_id")
    if msg.header.stamp.is_zero():
        # A stamp of 0 is "no time" (a driver that does not stamp): tf's latest transform
        # would be taken for it, whenever the scan was measured.
        raise InputRejected(Reason.BAD_TIME, "stamp 0 (no time: the scan's driver does not stamp it)")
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
        raise InputRejected(Reason.BAD_POSE, "odometry pose {} or twist {} is not finite".format(pose, twist))
    return msg.header.stamp.to_sec(), pose, twist


def checked_transform(msg) -> TransformStamped:
    """A geometry_msgs/TransformStamped copy of ``msg`` (any class with its fields, e.g.
    one read from a bag) that tf2 accepts without complaint: frame ids valid (tf1's
    leading '/' removed) and different, translation finite, rotation a unit quaternion.
    Raises InputRejected otherwise (tf2 itself would log an error for each one)."""
    parent = check_frame_id(msg.header.frame_id, "transform header.frame_id")
    child = check_frame_id(msg.child_frame_id, "transform child_frame_id")
    if parent == child:
        raise InputRejected(Reason.BAD_FRAME_ID, "transform from {!r} to itself".format(parent))
    t, r = msg.transform.translation, msg.transform.rotation
    if not is_finite(t.x, t.y, t.z):
        raise InputRejected(Reason.BAD_POSE, "transform {} -> {}: translation not finite".format(parent, child))
    yaw_of_quaternion(r.x, r.y, r.z, r.w, "transform {} -> {}: rotation".format(parent, child))
    out = TransformStamped()
    out.header.stamp = rospy.Time(msg.header.stamp.secs, msg.header.stamp.nsecs)
    out.header.frame_id = parent
    out.child_frame_id = child
    out.transform.translation.x, out.transform.translation.y, out.transform.translation.z = t.x, t.y, t.z
    out.transform.rotation.x, out.transform.rotation.y, out.transform.rotation.z, out.transform.rotation.w = \
        r.x, r.y, r.z, r.w
    return out


# ---------------------------------------------------------------------- the data_handle node's outputs
def pose_msg_fields(pose_msg, pose) -> None:
    """Fill a geometry_msgs/Pose from (x, y, yaw)."""
    pose_msg.position.x, pose_msg.position.y = float(pose[0]), float(pose[1])
    pose_msg.orientation = yaw_to_quaternion(float(pose[2]))


def pose_with_covariance_msg(stamp_time, frame_id: str, pose, covariance):
    """(x, y, yaw) and its 3×3 covariance → geometry_msgs/PoseWithCovarianceStamped (6×6:
    z, roll and pitch unknown, 1e6)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp_time
    msg.header.frame_id = frame_id
    pose_msg_fields(msg.pose.pose, pose)
    full = np.diag([0.0, 0.0, 1e6, 1e6, 1e6, 0.0])
    index = [0, 1, 5]
    full[np.ix_(index, index)] = np.asarray(covariance, dtype=float)
    msg.pose.covariance = full.reshape(36).tolist()
    return msg


def pose_from_pose_with_covariance(msg) -> Tuple[np.ndarray, np.ndarray]:
    """geometry_msgs/PoseWithCovarianceStamped → ((x, y, yaw), 3×3 covariance of x, y,
    yaw), checked (InputRejected if not finite or not a rotation)."""
    p = msg.pose.pose
    q = p.orientation
    yaw = yaw_of_quaternion(q.x, q.y, q.z, q.w, "initial pose orientation")
    pose = np.array([p.position.x, p.position.y, yaw], dtype=float)
    covariance = np.asarray(msg.pose.covariance, dtype=float)
    if not is_finite(*pose) or len(covariance) != 36 or not np.isfinite(covariance).all():
        raise InputRejected(Reason.BAD_POSE, "initial pose or covariance not finite")
    covariance = covariance.reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
    return pose, covariance


def ellipse_markers(cells, k: float, frame_id: str, stamp_time, ids, stale=(), delete_all: bool = False):
    """visualization_msgs/MarkerArray: a flat cylinder per row of ``cells`` (its k·σ
    ellipse, marker ``ids[i]``: see :class:`~ndt2d_mapping.nodes.markers.MarkerBook`); first a DELETEALL when
    the map was rebuilt (the slots changed), and a DELETE for each id in ``stale``."""
    from visualization_msgs.msg import Marker, MarkerArray

    array = MarkerArray()

    def removal(action, marker_id=0):
        m = Marker()
        m.header.frame_id = frame_id
        m.header.stamp = stamp_time
        m.ns = "ndt_cells"
        m.id = int(marker_id)
        m.action = action
        return m

    if delete_all:
        array.markers.append(removal(Marker.DELETEALL))
    array.markers.extend(removal(Marker.DELETE, marker_id) for marker_id in stale)
    offsets, widths, heights, angles = cells.ellipses(k)
    for i in range(len(cells)):
        m = Marker()
        m.header.frame_id = frame_id
        m.header.stamp = stamp_time
        m.ns = "ndt_cells"
        m.id = int(ids[i])
        m.type = Marker.CYLINDER
        m.action = Marker.ADD
        m.pose.position.x, m.pose.position.y = float(offsets[i, 0]), float(offsets[i, 1])
        m.pose.orientation = yaw_to_quaternion(math.radians(float(angles[i])))
        m.scale.x, m.scale.y, m.scale.z = float(widths[i]), float(heights[i]), 0.02
        m.color.r, m.color.g, m.color.b, m.color.a = 0.12, 0.35, 0.75, 0.6
        array.markers.append(m)
    return array


def pose_graph_markers(poses: np.ndarray, edges, frame_id: str, stamp_time):
    """The pose graph as a MarkerArray: keyframes (points), odometry edges (grey lines),
    loop closures (red lines)."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    def marker(ns: str, kind: int, scale: float, rgba) -> Marker:
        m = Marker()
        m.header.frame_id = frame_id
        m.header.stamp = stamp_time
        m.ns, m.id, m.type, m.action = ns, 0, kind, Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = scale
        m.color.r, m.color.g, m.color.b, m.color.a = rgba
        return m

    points = [Point(float(x), float(y), 0.05) for x, y, _ in poses]
    keyframes = marker("keyframes", Marker.SPHERE_LIST, 0.08, (0.1, 0.6, 0.2, 0.9))
    keyframes.points = points
    odometry = marker("odometry_edges", Marker.LINE_LIST, 0.02, (0.4, 0.4, 0.4, 0.8))
    loops = marker("loop_edges", Marker.LINE_LIST, 0.04, (0.9, 0.1, 0.1, 0.9))
    for i, j, kind in edges:
        (loops if kind == "loop" else odometry).points.extend([points[i], points[j]])
    return MarkerArray([keyframes, odometry, loops])


def path_msg(poses: np.ndarray, frame_id: str, stamp_time):
    """(P, 3) poses → nav_msgs/Path."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path

    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp_time
    for pose in poses:
        item = PoseStamped()
        item.header.frame_id = frame_id
        item.header.stamp = stamp_time
        pose_msg_fields(item.pose, pose)
        msg.poses.append(item)
    return msg


def occupancy_grid_msg(grid, frame_id: str, stamp_time):
    """``ndt2d_mapping.occupancy.OccupancyGrid`` → nav_msgs/OccupancyGrid."""
    from nav_msgs.msg import OccupancyGrid

    msg = OccupancyGrid()
    msg.header.stamp = stamp_time
    msg.header.frame_id = frame_id
    msg.info.map_load_time = stamp_time
    msg.info.resolution = grid.resolution
    msg.info.width, msg.info.height = grid.width, grid.height
    msg.info.origin.position.x, msg.info.origin.position.y = grid.origin
    msg.info.origin.orientation.w = 1.0
    msg.data = grid.data.reshape(-1).tolist()
    return msg
