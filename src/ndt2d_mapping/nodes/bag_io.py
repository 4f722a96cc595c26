"""Rosbags in and out (rosbag and message types: this is ROS-side code).

* :func:`bag_records` - (scan, laser poses) from any sensor_msgs/LaserScan topic, with
  poses from tf (any fixed frame → the scan's frame) or from nav_msgs/Odometry;
* :func:`carmen_to_bag` - a CARMEN log as a bag with LaserScan, Odometry, /tf and
  /tf_static, to replay with ``rosbag play --clock`` through the data_handle node.

A bag is untrusted input: chunks larger than MAX_CHUNK_BYTES and messages larger than
MAX_MESSAGE_BYTES are refused before they are decompressed or deserialised; the
messages used are deserialised with this program's own message classes (refused when
the bag's definition differs); a message that does not deserialise stops reading with
its number (``keep_partial``: what came before is kept); scans, transforms and
odometry that break a rule of :mod:`ndt2d_mapping.validation` are skipped and counted
in ``BagLog.invalid``.
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from typing import Dict, Iterator, Optional, Tuple

import genpy
import rosbag
import rospy
from rospy.numpy_msg import numpy_msg
from nav_msgs.msg import Odometry as OdometryMsg
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from ..carmen import (CarmenLog, CarmenOdom, CarmenScan, LaserGeometry, laser_offset_from_params, laser_pose,
                      read_carmen, timestamps_usable)
from ..errors import ConfigError, InputRejected, LogFormatError
from ..reasons import Reason
from ..safe_write import checked_path
from .. import laser_poses
from ..poses import PoseHistory, PoseOutOfRange
from ..se2 import quaternion_tilt
from ..validation import MAX_CHUNK_BYTES, MAX_MESSAGE_BYTES, MAX_POSE_SAMPLES, ROS_TIME_MAX, shorten
from . import conversions

LASER_TYPE = "sensor_msgs/LaserScan"
ODOM_TYPE = "nav_msgs/Odometry"
TF_TYPE = "tf2_msgs/TFMessage"


# The classes the messages used are deserialised with (LaserScan's ranges as a numpy
# array: 4 bytes a beam rather than a Python float's 24).
_CLASSES = {LASER_TYPE: numpy_msg(LaserScan), ODOM_TYPE: OdometryMsg, TF_TYPE: TFMessage}


@dataclass
class BagLog:
    skipped: Dict[str, int] = field(default_factory=dict)   # by message type (topics not used)
    messages: int = 0
    error: Optional[str] = None
    invalid: Dict[str, int] = field(default_factory=dict)   # scans / transforms / odometry skipped, by reason
    first_invalid: Optional[str] = None
    frames: set = field(default_factory=set)                 # tf frames seen (for messages)

    def reject(self, rejected: InputRejected, where: str) -> None:
        self.invalid[rejected.reason] = self.invalid.get(rejected.reason, 0) + 1
        if self.first_invalid is None:
            self.first_invalid = "{}: {}".format(where, rejected)


# What rosbag raises on a file that is not (quite) a bag.
_BAG_ERRORS = (rosbag.ROSBagException, OSError, ValueError, KeyError, IndexError, TypeError, struct.error,
               genpy.DeserializationError, UnicodeDecodeError, EOFError, MemoryError)


def _open(path: str, keep_partial: bool, log: BagLog) -> rosbag.Bag:
    try:
        return _checked_chunks(path, rosbag.Bag(path, "r"))
    except rosbag.ROSBagUnindexedException:
        if not keep_partial:
            raise LogFormatError("{}: the bag is not indexed (a recording that was cut off?); run `rosbag reindex "
                                 "{}`, or pass --keep-partial to map what can be read".format(path, path)) from None
    except LogFormatError:
        raise
    except _BAG_ERRORS as exc:
        raise LogFormatError("{}: not a readable rosbag: {}".format(path, shorten(str(exc), 200))) from None
    try:
        bag = rosbag.Bag(path, "r", allow_unindexed=True)
    except _BAG_ERRORS as exc:
        raise LogFormatError("{}: not a readable rosbag: {}".format(path, shorten(str(exc), 200))) from None
    try:
        chunks = _index_in_memory(bag)
        _checked_chunks(path, bag)
    except LogFormatError:
        bag.close()
        raise
    except _BAG_ERRORS as exc:
        bag.close()
        raise LogFormatError("{}: not a readable rosbag: {}".format(path, shorten(str(exc), 200))) from None
    log.error = "{}: not indexed (cut off?); read the {} complete chunk(s)".format(path, chunks)
    return bag


def _checked_chunks(path: str, bag: rosbag.Bag) -> rosbag.Bag:
    """``bag`` if none of its chunks is larger than MAX_CHUNK_BYTES once decompressed
    (rosbag decompresses a whole chunk in memory: a small bag could hold a bomb)."""
    for header in getattr(bag, "_chunk_headers", {}).values():
        size = max(getattr(header, "uncompressed_size", 0), getattr(header, "compressed_size", 0))
        if size > MAX_CHUNK_BYTES:
            bag.close()
            raise LogFormatError("{}: a chunk of {:,} bytes (at most {:,}): not read".format(path, size, MAX_CHUNK_BYTES))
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


def _messages(bag: rosbag.Bag, path: str, topics, keep_partial: bool, log: BagLog):
    """(topic, message, time) of ``topics``, each checked for size and deserialised with
    this program's class for its type."""
    number = 0
    try:
        for number, (topic, raw, t) in enumerate(bag.read_messages(topics=topics, raw=True), 1):
            datatype, data, md5sum = raw[0], raw[1], raw[2]
            cls = _CLASSES.get(datatype)
            if cls is None:
                continue
            if md5sum != cls._md5sum:
                raise LogFormatError("{}: message {} on {}: a {} of another definition (md5 {}, this program's {})"
                                     .format(path, number, topic, datatype, shorten(md5sum, 40), cls._md5sum))
            if len(data) > MAX_MESSAGE_BYTES:
                raise LogFormatError("{}: message {} on {}: {:,} bytes (at most {:,})".format(
                    path, number, topic, len(data), MAX_MESSAGE_BYTES))
            msg = cls()
            try:
                msg.deserialize(data)
            except (genpy.DeserializationError, struct.error, ValueError, TypeError, IndexError, UnicodeDecodeError,
                    MemoryError) as exc:
                raise LogFormatError("{}: message {} on {} is corrupt (it does not deserialise as {}: {})".format(
                    path, number, topic, datatype, shorten(str(exc), 120))) from None
            yield topic, msg, t
    except LogFormatError as exc:
        if not keep_partial:
            raise
        log.error = str(exc)
    except _BAG_ERRORS as exc:
        message = "{}: corrupt after message {}: {}".format(path, number, shorten(str(exc), 200))
        if not keep_partial:
            raise LogFormatError(message) from None
        log.error = message


def bag_records(path: str, topic: Optional[str] = None, odom_topic: Optional[str] = None,
                fixed_frame: str = "odom", keep_partial: bool = False,
                log: Optional[BagLog] = None) -> Iterator[Tuple[object, laser_poses.PoseSource]]:
    """(ScanData, pose source) of every scan on ``topic`` (default: the bag's only or first
    LaserScan topic), for :meth:`ndt2d_mapping.session.Session.process`.  Poses: from /tf
    and /tf_static (``fixed_frame`` → the scan's frame, with the tilt) when the bag has
    them, else from ``odom_topic`` (default: the first Odometry topic) plus the laser's
    mounting from /tf_static if present; the robot's motion (gating) and the latest
    odometry (pose_source odom) from the Odometry messages."""
    import tf2_py

    log = log if log is not None else BagLog()
    try:
        fixed_frame = conversions.check_frame_id(fixed_frame, "the fixed frame")
    except InputRejected as rejected:
        raise ConfigError(str(rejected)) from None
    bag = _open(path, keep_partial, log)
    with bag:
        try:
            info = bag.get_type_and_topic_info()
        except _BAG_ERRORS as exc:
            raise LogFormatError("{}: not a readable rosbag: {}".format(path, shorten(str(exc), 200))) from None
        by_type: Dict[str, list] = {}
        for name, topic_info in info.topics.items():
            by_type.setdefault(topic_info.msg_type, []).append(name)
            log.messages += topic_info.message_count
        lasers = sorted(by_type.get(LASER_TYPE, []))
        if topic is None:
            if not lasers:
                raise LogFormatError("{}: no sensor_msgs/LaserScan topic (topics: {}){}".format(
                    path, shorten(", ".join(sorted(info.topics)) or "none", 300), " - " + log.error if log.error else ""))
            topic = lasers[0]
        elif topic not in info.topics or info.topics[topic].msg_type != LASER_TYPE:
            what = "no topic" if topic not in info.topics else "not a LaserScan topic:"
            raise LogFormatError("{}: {} {} (LaserScan topics: {})".format(path, what, shorten(topic, 80),
                                                                           shorten(", ".join(lasers) or "none", 300)))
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
        samples = 0
        for number, (name, msg, _) in enumerate(_messages(bag, path, pose_topics, keep_partial, log)
                                                if pose_topics else (), 1):
            if samples >= MAX_POSE_SAMPLES:
                log.reject(InputRejected(Reason.TOO_MANY_POSES, "more than {:,} transforms and odometry messages: the "
                                         "rest are not used".format(MAX_POSE_SAMPLES)), "{}: {}".format(path, name))
                continue
            if name == odom_topic:
                try:
                    t, pose, twist = conversions.odometry_from_msg(msg)
                    child = conversions.check_frame_id(msg.child_frame_id, "child_frame_id") \
                        if msg.child_frame_id else base_frame
                except InputRejected as rejected:
                    log.reject(rejected, "{}: {} message {}".format(path, name, number))
                    continue
                history.append(t, pose, twist)
                samples += 1
                base_frame = child
            else:
                for item in msg.transforms[:1000]:
                    try:
                        transform = conversions.checked_transform(item)
                    except InputRejected as rejected:
                        log.reject(rejected, "{}: {} message {}".format(path, name, number))
                        continue
                    if len(log.frames) < 1000:
                        log.frames.update((transform.header.frame_id, transform.child_frame_id))
                    samples += 1
                    if name == "/tf_static":
                        buffer.set_transform_static(transform, "bag")
                    else:
                        buffer.set_transform(transform, "bag")
                        have_tf = True
        if not have_tf and not len(history):
            raise LogFormatError("{}: no /tf and no nav_msgs/Odometry: the scans have no poses".format(path))
        # Pass 2: the scans, each with where its poses come from.  (The front end checks a
        # scan before it asks for poses, so no time beyond 32 bits reaches tf2, which
        # aborts on one.)
        odometry = history if len(history) else None
        lookups = laser_poses.LookupSource(_core_lookup(buffer), fixed_frame, base_frame, odometry) if have_tf \
            else None
        sources: Dict[str, laser_poses.PoseSource] = {}
        for number, (_, msg, _) in enumerate(_messages(bag, path, [topic], keep_partial, log), 1):
            try:
                scan = conversions.scan_from_msg(msg)
            except InputRejected as rejected:
                log.reject(rejected, "{}: {} message {}".format(path, topic, number))
                continue
            if lookups is not None:
                yield scan, lookups
                continue
            source = sources.get(scan.frame_id)
            if source is None:
                source = sources[scan.frame_id] = laser_poses.HistorySource(
                    history, _static_offset(buffer, base_frame, scan.frame_id), tolerance=0.05)
            yield scan, source


def _static_offset(buffer, base: str, laser: str) -> Tuple[float, float, float]:
    import tf2_py

    try:
        tr = buffer.lookup_transform_core(base, laser, rospy.Time(0)).transform
    except tf2_py.TransformException:
        return (0.0, 0.0, 0.0)
    return tr.translation.x, tr.translation.y, conversions.quaternion_to_yaw(tr.rotation)   # (checked on the way in)


def _core_lookup(buffer) -> laser_poses.Lookup:
    """A :data:`~ndt2d_mapping.laser_poses.Lookup` on a tf2 BufferCore (times checked
    before they reach tf2)."""

    import tf2_py

    def lookup(fixed: str, frame: str, t: float):
        try:
            tr = buffer.lookup_transform_core(fixed, frame, conversions.ros_time(t)).transform
        except tf2_py.TransformException as error:
            raise PoseOutOfRange(str(error)) from None
        q = tr.rotation
        return tr.translation.x, tr.translation.y, conversions.quaternion_to_yaw(q), quaternion_tilt(q.x, q.y, q.z, q.w)

    return lookup


def carmen_to_bag(log_path: str, bag_path: str, pose: str = "corrected", geometry: Optional[LaserGeometry] = None,
                  keep_partial: bool = False, laser_topic: str = "/laser", odom_topic: str = "/odom",
                  progress=None, time_step: Optional[float] = None, force: bool = False) -> Tuple[CarmenLog, int]:
    """Write a CARMEN log as a rosbag: ``laser_topic`` (LaserScan, frame ``laser``),
    ``odom_topic`` (Odometry odom → base_footprint, from the ODOM lines), /tf
    odom → base_footprint at each scan and a latched /tf_static base_footprint → laser
    (robot_frontlaser_offset ahead).

    The laser pose the tf tree gives at each scan is the one :func:`~ndt2d_mapping.offline.carmen_records`
    maps with (see :func:`~ndt2d_mapping.carmen.laser_pose`): with ``pose='corrected'``
    FLASER's logged pose, which is the laser's (base_footprint is that pose moved back by
    the offset); with ``pose='odometry'`` the scan's odometry pose, the robot's centre,
    as base_footprint.  The bag is written beside ``bag_path``, checked (it opens and
    holds every message written) and renamed over it when complete, so a failed
    conversion leaves no partial bag; a log with no usable scan raises LogFormatError,
    and a file at ``bag_path`` that is not a rosbag is not replaced unless ``force``
    (WriteRefused).  Returns what reading found and the number of scans.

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
        if clock["t"] is None:   # the log's first time, if a clock can run from it for years
            clock["t"] = raw if 0 < raw < ROS_TIME_MAX / 2 else 1.0
        else:
            clock["t"] += time_step
        return clock["t"]

    written = {"messages": 0}

    def check(temporary: str) -> int:
        with rosbag.Bag(temporary, "r") as bag:
            count = bag.get_message_count()
        if count != written["messages"]:
            raise ValueError("the bag holds {} messages of the {} written".format(count, written["messages"]))
        return count

    def refuse(target: str, _count) -> Optional[str]:
        with open(target, "rb") as stream:
            if not stream.read(13).startswith(b"#ROSBAG V2.0"):
                return "it is not a rosbag; give another path, remove it or force"
        return None

    with checked_path(bag_path, check=check, refuse=refuse, force=force) as temporary:
        with rosbag.Bag(temporary, "w") as bag:
            static_written = False
            for record in read_carmen(log_path, geometry, keep_partial, log):
                count += 1
                if progress is not None and count % 200 == 0:
                    progress(count)
                if isinstance(record, CarmenOdom):
                    try:
                        stamp = conversions.ros_time(stamp_of(record.stamp), "ODOM timestamp")
                    except InputRejected as rejected:
                        log.reject(rejected, log_path, record.line)
                        continue
                    msg = OdometryMsg()
                    msg.header.stamp = stamp
                    msg.header.frame_id = "odom"
                    msg.child_frame_id = "base_footprint"
                    msg.pose.pose.position.x, msg.pose.pose.position.y = record.pose[0], record.pose[1]
                    msg.pose.pose.orientation = conversions.yaw_to_quaternion(record.pose[2])
                    msg.twist.twist.linear.x, msg.twist.twist.angular.z = record.linear, record.angular
                    bag.write(odom_topic, msg, stamp)
                    written["messages"] += 1
                    continue
                if not isinstance(record, CarmenScan):
                    continue
                scan = record.scan
                scan.stamp = stamp_of(scan.stamp)
                try:
                    stamp = conversions.ros_time(scan.stamp, "FLASER timestamp")
                except InputRejected as rejected:
                    log.reject(rejected, log_path, record.line)
                    continue
                mounting = laser_offset_from_params(log.params)
                if not static_written:
                    static = conversions.transform_msg(scan.stamp, "base_footprint", "laser", (mounting, 0.0, 0.0))
                    # A connection header given to write() replaces the whole default one.
                    header = {"topic": "/tf_static", "type": TFMessage._type, "md5sum": TFMessage._md5sum,
                              "message_definition": TFMessage._full_text, "latching": "1"}
                    bag.write("/tf_static", TFMessage([static]), stamp, connection_header=header)
                    written["messages"] += 1
                    static_written = True
                # base_footprint = the laser pose moved back by the mounting offset.
                robot = laser_poses.mounted(laser_pose(record, pose, log.params), (-mounting, 0.0, 0.0))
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
                written["messages"] += 2
                scans += 1
        if not scans:
            raise LogFormatError("{}: no FLASER scan could be converted ({} lines{}{}){}".format(
                log_path, log.lines, _what_was_read(log), "" if not log.first_invalid else "; " + log.first_invalid,
                "; stopped by: " + log.error if log.error else ""))
    return log, scans


def _what_was_read(log: CarmenLog) -> str:
    parts = ["{} {}".format(v, k) for k, v in sorted(log.skipped.items())]
    parts += ["{} skipped as {}".format(v, k) for k, v in sorted(log.invalid.items())]
    return ": " + ", ".join(parts) if parts else ""
