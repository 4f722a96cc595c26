"""``data_handle`` node: the NDT map (and SLAM) from ``scan``, ``/odom`` and tf.

Thin where it touches ROS: messages become numpy values (``conversions``) and go
through the rospy-free :class:`~ndt2d_mapping.session.Session` (the one front end and
its back end), as tf2_ros's listener only feeds ``BufferCore``.  The thesis's parts:

* :class:`OdometryHandler` - ``/odom`` into the odometry history (gating, the thesis's
  "latest odometry"), odometry jumps reported;
* :class:`LaserHandler` - ``scan`` (``~scan_topic``; remap it, e.g. to ``/laser``): a
  bounded queue a worker drains, so callbacks never block and a fast laser costs dropped
  (counted, with a warning that says what to do) scans, never a growing queue;
* :class:`Robot` - the node: subscriptions, the worker and the timers; its outputs are
  ``publishers.Publishers``, its services ``services.MapServices`` (save, serialize,
  deserialize, pause, reset, /dynamic_map), its window ``map_window.MapWindow``;
* ``GridCell`` - in ``ndt2d_mapping.ndt``.

Every message is untrusted (README, "Security"): scans, odometry and transforms pass
the rules of :mod:`ndt2d_mapping.validation` (through ``conversions``) or are skipped
and counted; warnings are throttled; ``save_path`` is checked at start, and a map that
cannot be written there goes to a fallback folder named in the log.
"""
from __future__ import annotations

import collections
import math
import os
import sys
import threading
import time
from typing import Optional

import numpy as np
import rospkg
import rospy
import tf2_ros
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry as OdometryMsg
from rospy.numpy_msg import numpy_msg
from sensor_msgs.msg import LaserScan

from .. import se2
from ..errors import ConfigError, InputRejected, MapFileError
from ..initial_pose import FLOODED, InitialPoseGate
from ..laser_poses import LookupSource
from ..mapfile import other_session_map, refuse_replacing_map, session_path
from ..poses import OdometryTracker, PoseOutOfRange
from ..reasons import Reason
from ..safe_write import fallback_path, target_problem
from ..session import Session
from ..validation import MAX_BEAMS, MAX_QUEUED_SCANS, check_stamp_window, printable
from . import conversions
from .cli import answer_help
from .config import LOCALIZATION, NodeConfig
from .log_filters import throttle_bad_connections
from .params import read_settings
from .publishers import Publishers, every
from .services import MapServices
from .tf_input import CheckedTransformListener

TF_CACHE_TIME = 30.0        # s of transforms the tf buffer keeps


class OdometryHandler:
    """/odom → the odometry tracker (validated; jumps and rejects counted)."""

    def __init__(self, tracker: OdometryTracker, topic: str = "odom"):
        self.tracker = tracker
        self.rejected = 0
        rospy.Subscriber(topic, OdometryMsg, self._on_odom, queue_size=200)

    def _on_odom(self, msg: OdometryMsg):
        try:
            t, pose, twist = conversions.odometry_from_msg(msg)
        except InputRejected as rejected:
            self.rejected += 1
            rospy.logwarn_throttle(5.0, "ignoring /odom messages: {} ({} so far)".format(rejected, self.rejected))
            return
        jumped = self.tracker.add(t, pose, twist)
        if jumped is not None:
            rospy.logwarn_throttle(5.0, "odometry jumped {:.2f} m / {:.2f} rad in {:.3f} s (at t={:.2f}); "
                                        "map points around it may be misplaced".format(*jumped, t))


class LaserHandler:
    """``scan``: queues scans for the worker (at most ``max_queue`` of them: when the
    mapper falls behind, the oldest is dropped and counted - :meth:`Robot.count_dropped`
    warns); learns the beam geometry and the rate (wall time) from the messages.  Ranges
    arrive as numpy arrays (numpy_msg: 4 bytes a beam)."""

    def __init__(self, topic: str = "scan", max_queue: int = MAX_QUEUED_SCANS):
        self.queue = collections.deque()
        self.capacity = max_queue
        self.event = threading.Event()
        self.max_queue = 0
        self.dropped = 0
        self.too_large = 0
        self.received = 0
        self.beams = None
        self.arrivals = collections.deque(maxlen=50)      # wall times of the latest scans (their rate)
        self._lock = threading.Lock()
        rospy.Subscriber(topic, numpy_msg(LaserScan), self._on_scan, queue_size=100, buff_size=1 << 24)

    def _on_scan(self, msg: LaserScan):
        if len(msg.ranges) > MAX_BEAMS:   # not queued: memory stays bounded
            self.too_large += 1
            rospy.logwarn_throttle(5.0, "ignoring scans of more than {} beams ({}; {} so far)".format(
                MAX_BEAMS, len(msg.ranges), self.too_large))
            return
        if self.beams != len(msg.ranges):
            self.beams = len(msg.ranges)
            rospy.loginfo_throttle(10.0, "laser {}: {} beams, {:.1f} deg from {:.1f} deg, {} s per ray".format(
                printable(msg.header.frame_id, 60), self.beams, math.degrees(msg.angle_increment * self.beams),
                math.degrees(msg.angle_min), msg.time_increment))
        with self._lock:
            self.received += 1
            self.arrivals.append(time.monotonic())
            if len(self.queue) >= self.capacity:
                self.queue.popleft()
                self.dropped += 1
            self.queue.append(msg)
            self.max_queue = max(self.max_queue, len(self.queue))
        self.event.set()

    def pop(self):
        """The oldest queued scan, or None."""
        with self._lock:
            return self.queue.popleft() if self.queue else None

    def rate(self) -> float:
        """Scans a second over the latest ones (wall time; 0 when unknown)."""
        with self._lock:
            times = list(self.arrivals)
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 and times[-1] > times[0] else 0.0


class Robot:
    """The node: tf lookups for the pose source, its inputs, the worker; its outputs and
    services.  :attr:`session` may be replaced (``~reset``, ``~deserialize_map``:
    :meth:`replace_session`) - read it under :attr:`lock`."""

    def __init__(self, session: Session, config, lock: threading.Lock):
        self.session = session
        self.config = config
        node = config.node
        self.lock = lock              # the session's back end: the worker writes (session.process), the outputs read
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(TF_CACHE_TIME))
        self.tf_listener = CheckedTransformListener(self.tf_buffer)
        self.tracker = OdometryTracker(config.frontend.max_odom_jump, node.transform_timeout)
        pose_frame = node.odom_frame if node.publish_map_to_odom else node.map_frame
        self.source = LookupSource(self._lookup, pose_frame, node.base_frame, self.tracker)
        self.map_to_odom = tuple(float(v) for v in session.backend.map_to_odom)   # replaced as one tuple
        self.pose: Optional[np.ndarray] = None       # the latest laser pose in the map frame
        self.laser_frame: Optional[str] = None
        self._dropped_counted = 0
        self._dropped_warned = 0
        self.throttled = 0            # scans left out by ~throttle_scans
        self._scans_seen = 0
        self.paused = False           # ~pause: new scans counted (paused), not used
        self.generation = 0           # sessions replaced (~reset, ~deserialize_map)
        self.map_file = node.map_file
        self.window_backend = "none"
        self._cpu_started = (time.process_time(), time.monotonic())
        self.initial_poses = InitialPoseGate(config.cells.max_extent)     # /initialpose -> the worker
        self.odometry = OdometryHandler(self.tracker)
        self.laser = LaserHandler(node.scan_topic)
        self.outputs = Publishers(self)
        for topic in ("~initialpose", "/initialpose"):
            rospy.Subscriber(topic, PoseWithCovarianceStamped, self._on_initial_pose, queue_size=2)
        self.save_path = ""
        self._set_save_path(node.map_file if node.map_file and node.mode != LOCALIZATION else node.save_path)
        self.services = MapServices(self)

    def _set_save_path(self, path: str) -> None:
        """Where ~save_map and the shutdown write: ``path``, or a fallback when it cannot be
        written there (said in the log)."""
        self.save_path = path
        problem = save_path_problem(self.save_path)
        if problem and self.config.node.save_on_shutdown:
            fallback = fallback_save_path(self.save_path)
            if fallback is None:
                rospy.logerr("the map cannot be saved to {}: {}; nor to a fallback folder ({}): ~save_map and the "
                             "save on shutdown will fail".format(self.save_path, problem, ", ".join(fallback_folders())))
            else:
                rospy.logwarn("the map cannot be saved to {}: {}; it will be saved to {} instead".format(
                    self.save_path, problem, fallback))
                self.save_path = fallback

    def replace_session(self, session: Session, save_path: Optional[str], map_file: str) -> None:
        """Map with ``session`` from the next scan on (``~reset``, ``~deserialize_map``):
        ``save_path`` the new save target (None: unchanged), ``map_file`` the map it
        continues (empty: a new one)."""
        with self.lock:
            self.session = session
            self.generation += 1
            self.pose = None
            self.map_to_odom = tuple(float(v) for v in session.backend.map_to_odom)
            self.map_file = map_file
            self._dropped_counted = self.laser.dropped      # the new session counts its own
        if save_path is not None:
            self._set_save_path(save_path)

    def map_version(self):
        """Changes whenever the map may have: the session's own version, or a new session."""
        with self.lock:
            return (self.generation,) + tuple(self.session.map_version())

    def map_counts(self):
        """(keyframes, cells) of the map now."""
        with self.lock:
            stats = self.session.statistics()
        return int(stats.get("slam", {}).get("keyframes", 0)), int(stats["cells"])

    # ------------------------------------------------------------------ tf for the pose source
    def _lookup(self, fixed: str, frame: str, seconds: float):
        """(x, y, yaw, tilt) of ``frame`` in ``fixed`` at ``seconds`` (0: the latest)."""
        for name in (frame, fixed):                 # no wait for a frame tf never heard of
            if not self.tf_buffer._frameExists(name):
                raise PoseOutOfRange("tf knows no frame {}".format(printable(name, 60)))
        timeout = rospy.Duration(self.config.node.transform_timeout if seconds else 1.0)
        if seconds:
            # No transform can come for a time long gone from tf's cache, or far ahead of the clock.
            check_stamp_window(seconds, seconds, rospy.Time.now().to_sec(), TF_CACHE_TIME,
                               10.0 + self.config.node.transform_timeout)
            when = conversions.ros_time(seconds)
        else:
            when = rospy.Time(0)
        try:
            tr = self.tf_buffer.lookup_transform(fixed, frame, when, timeout).transform
        except tf2_ros.TransformException as error:
            raise PoseOutOfRange(str(error)) from None
        q = tr.rotation
        return (tr.translation.x, tr.translation.y, conversions.quaternion_to_yaw(q),
                se2.quaternion_tilt(q.x, q.y, q.z, q.w))

    def _mounting(self) -> np.ndarray:
        """The laser's pose in the base frame (zero when unknown)."""
        if self.laser_frame is None:
            return np.zeros(3)
        try:
            return np.asarray(self.source.mounting(self.laser_frame))
        except (LookupError, PoseOutOfRange):
            return np.zeros(3)

    def mounting(self) -> np.ndarray:
        """The laser's pose in the base frame (3,) (zero when unknown)."""
        return self._mounting()

    def mounting_problem(self) -> Optional[str]:
        return self.source.mounting_problem(self.laser_frame)

    # ------------------------------------------------------------------ the worker
    def count_dropped(self) -> None:
        """Count the scans the queue dropped (the mapper was behind) as skipped scans, so
        the summary, the map file and ``scans used X of Y`` include them; warn (every
        30 s at most) with what to do about it."""
        while self._dropped_counted < self.laser.dropped:
            with self.lock:
                self.session.skip(Reason.QUEUE_FULL)
            self._dropped_counted += 1
        if self.laser.dropped > self._dropped_warned:
            rospy.logwarn_throttle(30.0, self.dropped_warning())
            self._dropped_warned = self.laser.dropped

    def dropped_warning(self) -> str:
        """The warning when scans are dropped: how many, why, and the remedies."""
        laser = self.laser
        with self.lock:
            counters = self.session.backend.counters
            mean = counters.processing_time / counters.used if counters.used else counters.last_processing_time
        rate = laser.rate()
        share = 100.0 * laser.dropped / max(1, laser.received)
        speed = ""
        if rate > 0 and mean > 0:
            speed = ": a scan takes {:.0f} ms to map and one arrives every {:.0f} ms ({:.1f} Hz)".format(
                1000 * mean, 1000 / rate, rate)
        return ("the mapper cannot keep up: {:,} of {:,} scans dropped so far ({:.1f} %; the queue holds {}){}. This "
                "machine is too slow for the laser's rate at preset {!r}. Remedies: a slower simulation "
                "(sim.launch real_time_factor:=...), ~throttle_scans:=N (use one scan in N; now {}), or a lighter "
                "preset / fewer points (keyframes/max_points, matcher knobs: docs/parameters.md)".format(
                    laser.dropped, laser.received, share, laser.capacity, speed, self.config.preset,
                    self.config.node.throttle_scans))

    def _skip(self, session, reason) -> None:
        with self.lock:
            session.skip(reason)

    def work(self):
        """Drain the laser queue until shutdown (runs in its own thread)."""
        while not rospy.is_shutdown():
            self.count_dropped()
            msg = self.laser.pop()
            if msg is None:
                self.laser.event.wait(0.1)
                self.laser.event.clear()
                continue
            session = self.session        # (replaced by ~reset or ~deserialize_map: this scan goes to this one)
            if self.paused:
                self._skip(session, Reason.PAUSED)
                continue
            self._scans_seen += 1
            if (self._scans_seen - 1) % self.config.node.throttle_scans:
                self.throttled += 1
                continue
            try:
                scan = conversions.scan_from_msg(msg)
                self.laser_frame = scan.frame_id
                self._apply_initial_pose(scan)
                outcome = session.process(scan, self.source)       # takes the lock for the back end
                with self.lock:
                    if outcome.pose is not None and session is self.session:
                        self.pose = outcome.pose
                        self.map_to_odom = tuple(float(v) for v in session.backend.map_to_odom)
            except rospy.ROSInterruptException:       # a tf wait cut short by the shutdown
                return
            except InputRejected as rejected:
                self._skip(session, rejected.reason)
                rospy.logwarn_throttle(5.0, "skipping a scan at t={:.2f}: {}".format(msg.header.stamp.to_sec(),
                                                                                    rejected))
                continue
            except Exception as error:  # noqa: BLE001 - a bad scan must not kill the mapper
                rospy.logerr_throttle(5.0, "error while mapping a scan (it is skipped): {}".format(
                    printable(repr(error), 300)))
                self._skip(session, Reason.ERROR)
                continue
            if session is not self.session:
                continue
            if outcome.reason is not None:
                rospy.logwarn_throttle(10.0, "skipping scans of {}: {} (see /diagnostics for counts)".format(
                    printable(scan.frame_id, 60), outcome.reason))
                if outcome.pose is None:
                    continue
            if outcome.loops_closed:
                rospy.loginfo("loop closed ({} so far)".format(self.loops_closed()))
            try:
                self.outputs.publish_pose(msg.header.stamp)
            except rospy.ROSException:      # the node is shutting down
                return

    def loops_closed(self) -> int:
        with self.lock:
            return self.session.statistics().get("slam", {}).get("loops_closed", 0)

    # ------------------------------------------------------------------ for the outputs
    def robot_pose(self) -> Optional[np.ndarray]:
        """The base frame's pose in the map frame (the laser pose moved back by its mounting)."""
        pose = self.pose
        if pose is None:
            return None
        return se2.compose(pose, se2.inverse(self._mounting()))

    def robot_trajectory(self):
        """(stamps (S,), base-frame poses (S, 3) in the map frame) of every scan used."""
        with self.lock:
            stamps, poses = self.session.backend.trajectory()
        if len(poses):
            poses = se2.compose(poses, se2.inverse(self._mounting()))
        return stamps, poses

    def diagnostics(self) -> dict:
        """Flat key → value of what the node has done (also for tests and the window)."""
        with self.lock:
            stats = self.session.statistics()
            last = self.session.backend.counters.last_processing_time
            generation = self.generation
            extra = self.session.backend.statistics()      # (the same session as stats)
            free_space = self.session.free_space
        cpu, wall = time.process_time() - self._cpu_started[0], time.monotonic() - self._cpu_started[1]
        values = {
            "mode": self.config.node.mode, "preset": self.config.preset,
            "cells": stats["cells"], "cells_drawn": stats["cells_drawn"], "points": stats["points"],
            "scans_received": self.laser.received, "scans_used": stats["scans_used"],
            "mean_processing_ms": round(stats["mean_processing_ms"], 4), "last_processing_ms": round(1000 * last, 3),
            "cpu_percent": round(100.0 * cpu / wall, 1) if wall > 0 else 0.0,
            "queue_length": len(self.laser.queue), "max_queue_length": self.laser.max_queue,
            "scans_dropped": self.laser.dropped, "scans_too_large": self.laser.too_large,
            "odometry_jumps": self.tracker.jumps, "odometry_rejected": self.odometry.rejected,
            "transforms_rejected": self.tf_listener.rejected, "points_refused": stats["points_refused"],
            "map_bytes": stats["map_bytes"],
            "map_to_odom": " ".join("{:.4f}".format(v) for v in self.map_to_odom),
            "paused": self.paused, "scans_throttled": self.throttled, "maps_replaced": generation,
            "window": self.window_backend,
        }
        for reason, count in stats["scans_skipped"].items():
            values["scans_skipped/" + reason] = count
        for key, value in free_space.statistics().items():     # /map's free space (its own lock)
            values["free_space/" + key] = value
        values.update(("initial_poses/" + k, v) for k, v in self.initial_poses.counters().items())
        slam = extra.get("slam")
        if slam:
            for key in ("keyframes", "matched", "predicted", "degenerate", "loops_closed", "loops_removed",
                        "loop_searches", "mean_score", "last_score", "mean_iterations", "keyframe_bytes",
                        "graph_errors", "closures_dropped"):
                value = slam.get(key)
                values["slam/" + key] = round(value, 4) if isinstance(value, float) else value
            values["slam/failed_matches"] = sum(slam["failed"].values())
            values["slam/optimisation_ms"] = round(1000.0 * slam["optimisation_time"], 1)
            values["slam/matching_ms"] = round(1000.0 * slam["matching_time"] / max(1, slam["matched"]), 3)
        for key, value in (extra.get("localization") or {}).items():
            values["localization/" + key] = value
        return values

    # ------------------------------------------------------------------ the user
    def _on_initial_pose(self, msg: PoseWithCovarianceStamped):
        """/initialpose: checked and bounded (InitialPoseGate: within max_extent, at most one
        a second), then applied by the worker to the scan its stamp belongs to.  Every
        warning throttled: a flood of bad poses writes a line every few seconds."""
        gate = self.initial_poses
        try:
            pose, covariance = conversions.pose_from_pose_with_covariance(msg)
        except InputRejected as rejected:
            gate.refuse()
            rospy.logwarn_throttle(5.0, "ignoring initial poses: {} ({} refused so far)".format(rejected, gate.refused))
            return
        frame = msg.header.frame_id.lstrip("/") if isinstance(msg.header.frame_id, str) else "?"
        if frame and frame != self.config.node.map_frame:
            gate.refuse()
            rospy.logwarn_throttle(5.0, "ignoring initial poses in frame {} (give them in {}; {} refused so far)".format(
                printable(frame, 60), self.config.node.map_frame, gate.refused))
            return
        stamp = msg.header.stamp.to_sec()
        refused = gate.offer(stamp, pose, covariance, rospy.Time.now().to_sec(), time.monotonic())
        if refused is not None:
            kind, why = refused
            if kind == FLOODED:      # counted, not obeyed: each one would relocalize and make a keyframe
                rospy.logwarn_throttle(10.0, "ignoring initial poses beyond one a second: {}".format(why))
            else:
                rospy.logwarn_throttle(5.0, "ignoring an initial pose: {} ({} refused so far)".format(why, gate.refused))

    def _apply_initial_pose(self, scan) -> None:
        """Give the back end the user's pose waiting for ``scan`` (the first scan stamped at
        or after the pose, less half a scan period), as the laser's pose."""
        period = scan.scan_time if math.isfinite(scan.scan_time) and 0 < scan.scan_time <= 1.0 else 0.1
        due = self.initial_poses.due(scan.stamp, period / 2)
        if due is None:
            return
        _, pose, covariance = due
        laser = se2.compose(pose, self._mounting())
        with self.lock:
            ignored = self.session.backend.set_pose(laser, covariance)
        if ignored:
            rospy.logwarn_throttle(30.0, "initial pose ignored: " + ignored)
            return
        rospy.loginfo("initial pose set for the scan at t={:.3f}: x {:.2f} m, y {:.2f} m, yaw {:.1f} deg".format(
            scan.stamp, pose[0], pose[1], math.degrees(pose[2])))

    def save(self, path: Optional[str] = None, **options):
        """Save the map to ``path`` (default save_path) - or beside it, as
        ``<name>.<session>.yaml``, when it holds another session's larger map (two mappers
        given one save_path: the one shut down first keeps its map)."""
        path = path or self.save_path
        with self.lock:
            self.session.update_map()
            stats = self.session.statistics()
            keyframes = stats["slam"]["keyframes"] if "slam" in stats else None
            other = other_session_map(path, keyframes, stats["cells"])
            if other:
                beside = session_path(path)
                rospy.logwarn("not saving over {}: {}; this session's map goes beside it: {}".format(path, other, beside))
                path = beside
            written = self.session.save(path, **options)
            notes = list(self.session.save_notes)
        for note in notes:
            rospy.logwarn(note)
        return written

    def save_or_fall_back(self):
        """Save to ``save_path``; if that fails, to this session's fallback path.  Returns
        (written, the error at save_path or None); raises when neither could be written."""
        try:
            return self.save(), None
        except (OSError, ValueError) as error:
            fallback = fallback_save_path(self.save_path)
            if fallback is None:
                raise
            return self.save(fallback), error


def fallback_folders():
    """Where a map goes when save_path cannot be written: $ROS_HOME/ndt2d_mapping, then
    the temporary folder."""
    import tempfile

    return [os.path.join(rospkg.get_ros_home(), "ndt2d_mapping"),
            os.path.join(tempfile.gettempdir(), "ndt2d_mapping-{}".format(os.getuid()))]


def save_path_problem(path: str) -> Optional[str]:
    """Why a map cannot be saved to ``path`` (None if it can): the folder or file cannot
    be written, or the file there is not one a map may replace."""
    problem = target_problem(path)
    if problem is None and os.path.lexists(path):
        reason = refuse_replacing_map(path, None)
        if reason:
            problem = "{} is there and {}".format(path, reason)
    return problem


def fallback_save_path(path: str) -> Optional[str]:
    """A path in :func:`fallback_folders` that a map can be saved to: ``path``'s name with
    this session's id (``<name>.<session>.yaml``), so that the fallbacks of two sessions
    never replace each other."""
    name = session_path(os.path.basename(path))
    for folder in fallback_folders():
        candidate = fallback_path(name, [folder])
        if candidate is not None and save_path_problem(candidate) is None:
            return candidate
    return None


def _guarded(publish) -> None:
    """Run one of the main loop's publishers: an error in it is logged (with where it
    happened), never allowed to end the node and with it the mapping session."""
    try:
        publish()
    except rospy.ROSInterruptException:
        raise
    except Exception as error:  # noqa: BLE001 - the map and the worker must outlive a publisher's bug
        import traceback

        rospy.logerr_throttle(10.0, "error while publishing ({}): {}\n{}".format(
            getattr(publish, "__name__", "?"), printable(repr(error), 300), traceback.format_exc(limit=4)))


def write_trajectory(robot: Robot, path: str) -> None:
    """The robot's trajectory (base frame in the map frame, every scan used) as TUM."""
    from ..trajectory import write_tum

    stamps, poses = robot.robot_trajectory()
    if len(stamps) < 1:
        return
    keep = np.concatenate([[True], np.diff(stamps) > 0])   # TUM stamps must increase
    try:
        write_tum(path, stamps[keep], poses[keep], ["data_handle: the {} frame in {}, every scan used".format(
            robot.config.node.base_frame, robot.config.node.map_frame)])
        print("[data_handle] trajectory of {} scans written to {}".format(int(keep.sum()), path), flush=True)
    except (OSError, ValueError) as error:
        print("[data_handle] could not write the trajectory to {}: {}".format(path, error), file=sys.stderr)


def main():
    answer_help("data_handle", __doc__, NodeConfig, sections=True)
    rospy.init_node("data_handle")
    throttle_bad_connections()        # garbage on the TCPROS port: a line every 10 s, no traceback per connection
    try:
        config = read_settings()
        node = config.node
        lock = threading.Lock()
        session = Session.open(config, node.map_file, node.mode, node.map_frame, lock)
        if node.map_file:
            rospy.loginfo("{} the map {} ({} cells{})".format(
                "localizing in" if node.mode == LOCALIZATION else "continuing", node.map_file, len(session.grid),
                ", {} keyframes".format(session.statistics().get("slam", {}).get("keyframes", 0))
                if node.mode != LOCALIZATION else ""))
        robot = Robot(session, config, lock)
    except (ConfigError, MapFileError) as error:
        rospy.logfatal(str(error))
        sys.exit(2)
    window = None
    if node.show_window:
        from .map_window import MapWindow

        window = MapWindow(robot)
        robot.window_backend = window.backend
    rospy.loginfo("data_handle: {} with preset {!r} (backend {}, {} / {} / min_points {}, pose_source {}, gating {}), "
                  "map frame {!r}, odometry frame {!r}".format(
                      node.mode, config.preset, config.backend, config.cells.line_fit, config.cells.cell_update,
                      config.cells.min_points, config.frontend.pose_source, config.frontend.gating,
                      node.map_frame, node.odom_frame))
    worker = threading.Thread(target=robot.work, name="mapping", daemon=True)
    worker.start()
    broadcaster = threading.Thread(target=robot.outputs.transform_loop, name="map_to_odom", daemon=True)
    broadcaster.start()
    # /map in a thread of its own: tracing the free space anew after a loop closure takes
    # seconds, which must hold up neither the window nor the markers.
    mapper = threading.Thread(target=robot.outputs.map_loop, name="map", daemon=True)
    mapper.start()
    outputs = robot.outputs
    timers = [(every(1.0 / node.marker_rate), outputs.publish_markers),
              (every(1.0 / node.pose_graph_rate), outputs.publish_pose_graph),
              (every(1.0 / node.diagnostics_rate), outputs.publish_diagnostics)]
    try:
        while not rospy.is_shutdown():
            for due, publish in timers:
                if due():
                    _guarded(publish)
            if window is not None:
                window.step()
            if window is None or not window.interactive:
                time.sleep(0.05)
    except rospy.ROSInterruptException:
        pass
    finally:
        worker.join(timeout=2.0)
        robot.count_dropped()
        if node.trajectory_file:
            write_trajectory(robot, node.trajectory_file)
        with robot.lock:
            session = robot.session
            session.update_map()
        if node.save_on_shutdown and session.backend.adds_to_map and len(session.grid):
            try:
                written, error = robot.save_or_fall_back()
                if error is not None:
                    print("[data_handle] could not save the map to {}: {}".format(robot.save_path, error),
                          file=sys.stderr, flush=True)
                print("[data_handle] map saved on shutdown: {}".format(", ".join(written.values())), flush=True)
                print("[data_handle] " + session.summary().replace("\n", "\n[data_handle] "), flush=True)
            except (OSError, ValueError) as error:
                print("[data_handle] could not save the map on shutdown: {}".format(error), file=sys.stderr)
                sys.exit(1)
