"""Rosbags in and out (rosbag and message types: this is ROS-side code).

* :func:`bag_records` - (scan, laser poses) from any sensor_msgs/LaserScan topic, with
  poses from tf (any fixed frame → the scan's frame) or from nav_msgs/Odometry;
* :func:`carmen_to_bag` - a CARMEN log as a bag with LaserScan, Odometry, /tf and
  /tf_static, to replay with ``rosbag play --clock`` through the data_handle node.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from typing import Dict, Iterator, Optional, Tuple

import numpy as np
import rosbag
import rospy
from geometry_msgs.msg import TransformStamped
from nav_msgs.msg import Odometry as OdometryMsg
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from ..carmen import (CarmenLog, CarmenOdom, CarmenScan, LaserGeometry, laser_offset_from_params, laser_pose,
                      read_carmen, timestamps_usable)
from ..errors import LogFormatError
from ..mapfile import atomic_path
from ..mapping import compose, ray_poses
from ..poses import PoseHistory, PoseOutOfRange
from . import conversions

LASER_TYPE = "sensor_msgs/LaserScan"
ODOM_TYPE = "nav_msgs/Odometry"
TF_TYPE = "tf2_msgs/TFMessage"


@dataclass
class BagLog:
    skipped: Dict[str, int] = field(default_factory=dict)   # by message type (topics not used)
    no_pose: int = 0
    messages: int = 0
    error: Optional[str] = None


def _open(path: str, keep_partial: bool, log: BagLog) -> rosbag.Bag:
    try:
        return rosbag.Bag(path, "r")
    except rosbag.ROSBagUnindexedException:
        if not keep_partial:
            raise LogFormatError("{}: the bag is not indexed (a recording that was cut off?); run `rosbag reindex "
                                 "{}`, or pass --keep-partial to map what can be read".format(path, path)) from None
    except (rosbag.ROSBagException, OSError, ValueError, KeyError, struct.error) as exc:
        raise LogFormatError("{}: not a readable rosbag: {}".format(path, exc)) from None
    try:
        bag = rosbag.Bag(path, "r", allow_unindexed=True)
    except (rosbag.ROSBagException, OSError, ValueError, KeyError, struct.error) as exc:
        raise LogFormatError("{}: not a readable rosbag: {}".format(path, exc)) from None
    try:
        chunks = _index_in_memory(bag)
    except (rosbag.ROSBagException, OSError, ValueError, KeyError, struct.error) as exc:
        bag.close()
        raise LogFormatError("{}: not a readable rosbag: {}".format(path, exc)) from None
    log.error = "{}: not indexed (cut off?); read the {} complete chunk(s)".format(path, chunks)
    return bag


def _index_in_memory(bag: rosbag.Bag) -> int:
    """Index the complete chunks of an unindexed bag in memory, leaving the file alone;
    returns how many were indexed.  (``Bag.reindex`` ends by truncating the file after
    the last good chunk, which a bag opened for reading refuses, and gives up before
    reading any chunk when the cut fell in the trailing connection records.)"""
    try:
        reader, stream = bag._reader, bag._file
        stream.seek(0, os.SEEK_END)
        total = stream.tell()
        stream.seek(bag._file_header_pos)
        reader.read_file_header_record()
        while stream.tell() < total:
            try:
                reader._reindex_read_chunk(stream, stream.tell(), total)
            except Exception:   # the cut (or garbage): what came before is indexed
                break
        # Drop the entries of a chunk that was cut off half way.
        complete = set(bag._chunk_headers)
        for connection, entries in bag._connection_indexes.items():
            bag._connection_indexes[connection] = [e for e in entries if e.chunk_pos in complete]
        bag._connection_indexes_read = True   # else reading would add the per-chunk index records again
        return len(bag._chunks)
    except AttributeError:   # another rosbag version: its own reindex, whatever it manages
        try:
            for _ in bag.reindex():
                pass
        except Exception:
            pass
        return len(getattr(bag, "_chunks", []))


def _transform(msg) -> TransformStamped:
    """A geometry_msgs/TransformStamped copy of one read from a bag (rosbag returns its own
    generated classes, which tf2 accepts with a warning per field)."""
    out = TransformStamped()
    out.header.stamp = rospy.Time(msg.header.stamp.secs, msg.header.stamp.nsecs)
    out.header.frame_id = msg.header.frame_id
    out.child_frame_id = msg.child_frame_id
    t, r = msg.transform.translation, msg.transform.rotation
    out.transform.translation.x, out.transform.translation.y, out.transform.translation.z = t.x, t.y, t.z
    out.transform.rotation.x, out.transform.rotation.y, out.transform.rotation.z, out.transform.rotation.w = \
        r.x, r.y, r.z, r.w
    return out


def _messages(bag: rosbag.Bag, path: str, topics, keep_partial: bool, log: BagLog):
    number = 0
    try:
        for number, (topic, msg, t) in enumerate(bag.read_messages(topics=topics), 1):
            yield topic, msg, t
    except (rosbag.ROSBagException, EOFError, OSError, ValueError, struct.error) as exc:
        message = "{}: corrupt after message {}: {}".format(path, number, exc)
        if not keep_partial:
            raise LogFormatError(message) from None
        log.error = message


def bag_records(path: str, topic: Optional[str] = None, odom_topic: Optional[str] = None,
                fixed_frame: str = "odom", keep_partial: bool = False,
                log: Optional[BagLog] = None) -> Iterator[Tuple[object, np.ndarray]]:
    """(ScanData, laser poses per beam) of every scan on ``topic`` (default: the bag's
    only or first LaserScan topic).  Poses: from /tf and /tf_static (``fixed_frame`` →
    the scan's frame) when the bag has them, else from ``odom_topic`` (default: the
    first Odometry topic) plus the laser's mounting from /tf_static if present."""
    import tf2_py

    log = log if log is not None else BagLog()
    bag = _open(path, keep_partial, log)
    with bag:
        info = bag.get_type_and_topic_info()
        by_type: Dict[str, list] = {}
        for name, topic_info in info.topics.items():
            by_type.setdefault(topic_info.msg_type, []).append(name)
            log.messages += topic_info.message_count
        lasers = sorted(by_type.get(LASER_TYPE, []))
        if topic is None:
            if not lasers:
                raise LogFormatError("{}: no sensor_msgs/LaserScan topic (topics: {}){}".format(
                    path, ", ".join(sorted(info.topics)) or "none", " - " + log.error if log.error else ""))
            topic = lasers[0]
        elif topic not in info.topics or info.topics[topic].msg_type != LASER_TYPE:
            what = "no topic" if topic not in info.topics else "not a LaserScan topic:"
            raise LogFormatError("{}: {} {!r} (LaserScan topics: {})".format(path, what, topic,
                                                                             ", ".join(lasers) or "none"))
        odoms = sorted(by_type.get(ODOM_TYPE, []))
        odom_topic = odom_topic or (odoms[0] if odoms else None)
        tf_topics = [t for t in by_type.get(TF_TYPE, []) if t in ("/tf", "/tf_static")]
        used = {topic, odom_topic} | set(tf_topics)
        for name, topic_info in info.topics.items():
            if name not in used:
                log.skipped[topic_info.msg_type] = log.skipped.get(topic_info.msg_type, 0) + topic_info.message_count
        # Pass 1: every transform and odometry message.
        buffer = tf2_py.BufferCore(rospy.Duration(1e6))
        history = PoseHistory(max_age=1e12)
        have_tf = False
        base_frame = "base_link"
        pose_topics = [t for t in [odom_topic] + tf_topics if t]
        # (read_messages(topics=[]) would read every topic)
        for name, msg, _ in _messages(bag, path, pose_topics, keep_partial, log) if pose_topics else ():
            if name == odom_topic:
                t, pose, twist = conversions.odometry_from_msg(msg)
                history.append(t, pose, twist)
                base_frame = msg.child_frame_id or base_frame
            else:
                for transform in map(_transform, msg.transforms):
                    if name == "/tf_static":
                        buffer.set_transform_static(transform, "bag")
                    else:
                        buffer.set_transform(transform, "bag")
                        have_tf = True
        # Pass 2: the scans.
        offsets: Dict[Tuple[str, str], Tuple[float, float, float]] = {}
        for _, msg, _ in _messages(bag, path, [topic], keep_partial, log):
            scan = conversions.scan_from_msg(msg)
            try:
                if have_tf:
                    poses = _tf_poses(buffer, fixed_frame, scan)
                elif len(history):
                    key = (base_frame, scan.frame_id)
                    if key not in offsets:
                        offsets[key] = _static_offset(buffer, base_frame, scan.frame_id)
                    poses = compose(ray_poses(scan, history, tolerance=0.05), offsets[key])
                else:
                    raise LogFormatError("{}: no /tf and no nav_msgs/Odometry: the scans have no poses".format(path))
            except (PoseOutOfRange, tf2_py.TransformException):
                log.no_pose += 1
                continue
            yield scan, poses


def _static_offset(buffer, base: str, laser: str) -> Tuple[float, float, float]:
    import tf2_py

    try:
        tr = buffer.lookup_transform_core(base, laser, rospy.Time(0)).transform
    except tf2_py.TransformException:
        return (0.0, 0.0, 0.0)
    return tr.translation.x, tr.translation.y, conversions.quaternion_to_yaw(tr.rotation)


def _tf_poses(buffer, fixed_frame: str, scan) -> np.ndarray:
    last = scan.stamp + scan.time_increment * (len(scan.ranges) - 1)
    times = [scan.stamp] if scan.time_increment == 0 else [scan.stamp, (scan.stamp + last) / 2, last]
    history = PoseHistory()
    for t in times:
        tr = buffer.lookup_transform_core(fixed_frame, scan.frame_id, rospy.Time.from_sec(t)).transform
        history.append(t, (tr.translation.x, tr.translation.y, conversions.quaternion_to_yaw(tr.rotation)))
    return ray_poses(scan, history)


def carmen_to_bag(log_path: str, bag_path: str, pose: str = "corrected", geometry: Optional[LaserGeometry] = None,
                  keep_partial: bool = False, laser_topic: str = "/laser", odom_topic: str = "/odom",
                  progress=None, time_step: Optional[float] = None) -> Tuple[CarmenLog, int]:
    """Write a CARMEN log as a rosbag: ``laser_topic`` (LaserScan, frame ``laser``),
    ``odom_topic`` (Odometry odom → base_footprint, from the ODOM lines), /tf
    odom → base_footprint at each scan and a latched /tf_static base_footprint → laser
    (robot_frontlaser_offset ahead).

    The laser pose the tf tree gives at each scan is the one :func:`~ndt2d_mapping.offline.carmen_records`
    maps with (see :func:`~ndt2d_mapping.carmen.laser_pose`): with ``pose='corrected'``
    FLASER's logged pose, which is the laser's (base_footprint is that pose moved back by
    the offset); with ``pose='odometry'`` the scan's odometry pose, the robot's centre,
    as base_footprint.  The bag is written beside ``bag_path`` and renamed over it when
    complete, so a failed conversion leaves no partial bag.  Returns what reading found
    and the number of scans.

    Message times: the log's timestamps, unless they cannot serve as a clock (see
    :func:`~ndt2d_mapping.carmen.timestamps_usable`) or ``time_step`` is given: then
    message i of the log (ODOM or FLASER) is stamped ``time_step`` s after message i − 1
    (default 0.05 s), and ``log.synthetic_clock`` is set."""
    if pose not in ("corrected", "odometry"):
        raise ValueError("pose must be 'corrected' or 'odometry', got {!r}".format(pose))
    log = CarmenLog()
    count = 0
    scans = 0
    if time_step is None and not timestamps_usable(log_path):
        time_step = 0.05
    log.synthetic_clock = time_step
    clock = {"t": None}

    def stamp_of(raw: float) -> float:
        if time_step is None:
            return raw
        clock["t"] = (raw if raw > 0 else 1.0) if clock["t"] is None else clock["t"] + time_step
        return clock["t"]

    with atomic_path(bag_path) as temporary:
        with rosbag.Bag(temporary, "w") as bag:
            static_written = False
            for record in read_carmen(log_path, geometry, keep_partial, log):
                count += 1
                if progress is not None and count % 200 == 0:
                    progress(count)
                if isinstance(record, CarmenOdom):
                    stamp = rospy.Time.from_sec(stamp_of(record.stamp))
                    msg = OdometryMsg()
                    msg.header.stamp = stamp
                    msg.header.frame_id = "odom"
                    msg.child_frame_id = "base_footprint"
                    msg.pose.pose.position.x, msg.pose.pose.position.y = record.pose[0], record.pose[1]
                    msg.pose.pose.orientation = conversions.yaw_to_quaternion(record.pose[2])
                    msg.twist.twist.linear.x, msg.twist.twist.angular.z = record.linear, record.angular
                    bag.write(odom_topic, msg, stamp)
                    continue
                if not isinstance(record, CarmenScan):
                    continue
                scan = record.scan
                scan.stamp = stamp_of(scan.stamp)
                stamp = rospy.Time.from_sec(scan.stamp)
                mounting = laser_offset_from_params(log.params)
                if not static_written:
                    static = conversions.transform_msg(scan.stamp, "base_footprint", "laser", (mounting, 0.0, 0.0))
                    # A connection header given to write() replaces the whole default one.
                    header = {"topic": "/tf_static", "type": TFMessage._type, "md5sum": TFMessage._md5sum,
                              "message_definition": TFMessage._full_text, "latching": "1"}
                    bag.write("/tf_static", TFMessage([static]), stamp, connection_header=header)
                    static_written = True
                # base_footprint = the laser pose moved back by the mounting offset.
                robot = compose(laser_pose(record, pose, log.params), (-mounting, 0.0, 0.0))
                bag.write("/tf", TFMessage([conversions.transform_msg(scan.stamp, "odom", "base_footprint",
                                                                      tuple(float(v) for v in robot))]), stamp)
                msg = LaserScan()
                msg.header.stamp = stamp
                msg.header.frame_id = "laser"
                msg.angle_min, msg.angle_increment = scan.angle_min, scan.angle_increment
                msg.angle_max = scan.angle_max
                msg.range_min, msg.range_max = scan.range_min, scan.range_max
                msg.ranges = [float(r) for r in scan.ranges]
                bag.write(laser_topic, msg, stamp)
                scans += 1
    return log, scans
