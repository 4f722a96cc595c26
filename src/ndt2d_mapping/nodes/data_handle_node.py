"""``data_handle`` node: the NDT map (and SLAM) from ``/laser``, ``/odom`` and tf.

The thesis's classes, thin where they touch ROS; the logic is the rospy-free
:class:`~ndt2d_mapping.pipeline.ScanPipeline` (as tf2_ros's listener only feeds
``BufferCore``):

* :class:`OdometryHandler` - ``/odom`` into the pipeline's odometry history (gating, the
  thesis's "latest odometry"), odometry jumps reported;
* :class:`LaserHandler` - ``/laser``: a bounded queue a worker drains, so callbacks
  never block and a fast laser costs dropped (counted) scans, never a growing queue;
* :class:`Robot` - the node: tf lookups for the pipeline, the outputs, the services;
* ``GridCell`` - in ``ndt2d_mapping.ndt``.

Publishes tf ``map → odom`` (20 Hz, future-dated by ``~transform_tolerance``),
``~markers`` (an ellipse per cell), ``~pose_graph`` (keyframes, odometry and loop edges),
``~pose`` (PoseWithCovarianceStamped), ``~trajectory`` (nav_msgs/Path), ``/map``
(OccupancyGrid) and ``/diagnostics``.  Subscribes ``~initialpose`` and ``/initialpose``
(RViz's "2D Pose Estimate").  Service ``~save_map``.  The map is saved on shutdown.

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
from dataclasses import replace
from typing import Optional

import numpy as np
import rospkg
import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid as OccupancyGridMsg
from nav_msgs.msg import Odometry as OdometryMsg
from nav_msgs.msg import Path as PathMsg
from rospy.numpy_msg import numpy_msg
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger, TriggerResponse
from visualization_msgs.msg import MarkerArray

from .. import se2
from ..errors import ConfigError, InputRejected, MapFileError
from ..mapfile import load_map, refuse_replacing_map
from ..mapping import MAPPING_KEYS, QUEUE_FULL, load_preset
from ..occupancy import raster_bounds, render_occupancy
from ..pipeline import LOCALIZATION, NODE_KEYS, NodeConfig, OdometryTracker, ScanPipeline, node_config_from_dict
from ..poses import PoseOutOfRange
from ..safe_write import fallback_path, target_problem
from ..session import MappingSession
from ..validation import MAX_BEAMS, MAX_MAP_MESSAGE_PIXELS, MAX_QUEUED_SCANS, check_stamp_window, printable
from . import conversions
from .tf_input import CheckedTransformListener

TF_CACHE_TIME = 30.0        # s of transforms the tf buffer keeps
MAX_MARKERS_PER_MESSAGE = 10_000
MAX_PATH_POSES = 10_000     # poses of one ~trajectory message (thinned beyond)


class OdometryHandler:
    """/odom → the pipeline's odometry tracker (validated; jumps and rejects counted)."""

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
    """/laser: queues scans for the worker (at most ``max_queue`` of them: when the
    mapper falls behind, the oldest is dropped and counted); learns the beam geometry
    from the messages.  Ranges arrive as numpy arrays (numpy_msg: 4 bytes a beam)."""

    def __init__(self, topic: str = "laser", max_queue: int = MAX_QUEUED_SCANS):
        self.queue = collections.deque()
        self.capacity = max_queue
        self.event = threading.Event()
        self.max_queue = 0
        self.dropped = 0
        self.too_large = 0
        self.received = 0
        self.beams = None
        self.frame_id = None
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
            if len(self.queue) >= self.capacity:
                self.queue.popleft()
                self.dropped += 1
                rospy.logwarn_throttle(5.0, "the mapper is {} scans behind: dropping the oldest ({} so far)".format(
                    self.capacity, self.dropped))
            self.queue.append(msg)
            self.max_queue = max(self.max_queue, len(self.queue))
        self.event.set()

    def pop(self):
        """The oldest queued scan, or None."""
        with self._lock:
            return self.queue.popleft() if self.queue else None


class Robot:
    """The node: the pipeline's tf lookups, its inputs, every output."""

    def __init__(self, session: MappingSession, params: NodeConfig, localizer=None):
        self.session = session
        self.params = params
        self.config = session.config
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(TF_CACHE_TIME))
        self.tf_listener = CheckedTransformListener(self.tf_buffer)
        self.tf_broadcaster = tf2_ros.TransformBroadcaster()
        self.pipeline = ScanPipeline(session, params.pipeline(), self._lookup, localizer=localizer)
        self.lock = self.pipeline.lock
        self._dropped_counted = 0
        self.odometry = OdometryHandler(self.pipeline.odometry)
        self.laser = LaserHandler()
        self.markers_pub = rospy.Publisher("~markers", MarkerArray, queue_size=2, latch=True)
        self.graph_pub = rospy.Publisher("~pose_graph", MarkerArray, queue_size=2, latch=True)
        self.pose_pub = rospy.Publisher("~pose", PoseWithCovarianceStamped, queue_size=5)
        self.path_pub = rospy.Publisher("~trajectory", PathMsg, queue_size=1, latch=True)
        self.map_pub = rospy.Publisher("/map", OccupancyGridMsg, queue_size=1, latch=True)
        self.diag_pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=5)
        rospy.Service("~save_map", Trigger, self._on_save)
        for topic in ("~initialpose", "/initialpose"):
            rospy.Subscriber(topic, PoseWithCovarianceStamped, self._on_initial_pose, queue_size=2)
        self._graph_version = None
        self._cpu_started = (time.process_time(), time.monotonic())
        self.save_path = params.map_file if params.map_file and params.mode != LOCALIZATION else params.save_path
        problem = save_path_problem(self.save_path)
        if problem and params.save_on_shutdown:
            fallback = fallback_save_path(self.save_path)
            if fallback is None:
                rospy.logerr("the map cannot be saved to {}: {}; nor to a fallback folder ({}): ~save_map and the "
                             "save on shutdown will fail".format(self.save_path, problem, ", ".join(fallback_folders())))
            else:
                rospy.logwarn("the map cannot be saved to {}: {}; it will be saved to {} instead".format(
                    self.save_path, problem, fallback))
                self.save_path = fallback

    # ------------------------------------------------------------------ tf for the pipeline
    def _lookup(self, fixed: str, frame: str, seconds: float):
        """(x, y, yaw, tilt) of ``frame`` in ``fixed`` at ``seconds`` (0: the latest)."""
        for name in (frame, fixed):                 # no wait for a frame tf never heard of
            if not self.tf_buffer._frameExists(name):
                raise PoseOutOfRange("tf knows no frame {}".format(printable(name, 60)))
        timeout = rospy.Duration(self.params.transform_timeout if seconds else 1.0)
        if seconds:
            # No transform can come for a time long gone from tf's cache, or far ahead of the clock.
            check_stamp_window(seconds, seconds, rospy.Time.now().to_sec(), TF_CACHE_TIME,
                               10.0 + self.params.transform_timeout)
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

    # ------------------------------------------------------------------ the worker
    def count_dropped(self) -> None:
        """Count the scans the queue dropped (the mapper was behind) as skipped scans, so
        the summary, the map file and ``scans used X of Y`` include them."""
        while self._dropped_counted < self.laser.dropped:
            self.pipeline._skip(QUEUE_FULL)
            self._dropped_counted += 1

    def work(self):
        """Drain the laser queue until shutdown (runs in its own thread)."""
        while not rospy.is_shutdown():
            self.count_dropped()
            msg = self.laser.pop()
            if msg is None:
                self.laser.event.wait(0.1)
                self.laser.event.clear()
                continue
            try:
                scan = conversions.scan_from_msg(msg)
                outcome = self.pipeline.process(scan)
            except rospy.ROSInterruptException:       # a tf wait cut short by the shutdown
                return
            except InputRejected as rejected:
                self.pipeline._skip(rejected.reason)
                rospy.logwarn_throttle(5.0, "skipping a scan at t={:.2f}: {}".format(msg.header.stamp.to_sec(),
                                                                                    rejected))
                continue
            except Exception as error:  # noqa: BLE001 - a bad scan must not kill the mapper
                rospy.logerr_throttle(5.0, "error while mapping a scan (it is skipped): {}".format(
                    printable(repr(error), 300)))
                self.pipeline._skip("error")
                continue
            if outcome.reason is not None:
                rospy.logwarn_throttle(10.0, "skipping scans of {}: {} (see /diagnostics for counts)".format(
                    printable(scan.frame_id, 60), outcome.reason))
                if outcome.pose is None:
                    continue
            if outcome.loop_closed:
                rospy.loginfo("loop closed ({} so far)".format(self.session.mapper.estimator.stats.loops_closed))
            try:
                self.publish_pose(msg.header.stamp)
            except rospy.ROSException:      # the node is shutting down
                return

    def publish_transform_loop(self):
        """tf map → odom at a steady rate, future-dated (runs in its own thread; it never
        waits for the mapper: the correction is read as one tuple)."""
        if not self.params.publish_map_to_odom:
            return
        period = self.params.transform_publish_period
        rate = rospy.Rate(1.0 / period)
        last = None
        while not rospy.is_shutdown():
            now = rospy.Time.now()
            if not now.is_zero() and now != last:     # (tf2 refuses a second transform at the same time)
                last = now
                stamp = (now + rospy.Duration(self.params.transform_tolerance)).to_sec()
                try:
                    msg = conversions.transform_msg(stamp, self.params.map_frame, self.params.odom_frame,
                                                    self.pipeline.map_to_odom)
                    self.tf_broadcaster.sendTransform(msg)
                except InputRejected:
                    pass
                except rospy.ROSException:     # the node is shutting down
                    return
            try:
                rate.sleep()
            except rospy.ROSInterruptException:
                return
            except rospy.ROSTimeMovedBackwardsException:
                continue

    # ------------------------------------------------------------------ outputs
    def publish_pose(self, stamp):
        pose = self.pipeline.robot_pose()
        if pose is None:
            return
        problem = self.pipeline.mounting_problem
        if problem:
            rospy.logwarn_throttle(30.0, "{}; ~pose, ~trajectory and ~initialpose use the laser's pose (set "
                                         "~base_frame)".format(printable(problem, 200)))
        msg = conversions.pose_with_covariance_msg(stamp, self.params.map_frame, pose, self.pipeline.pose_covariance)
        self.pose_pub.publish(msg)

    def publish_markers(self):
        pipeline = self.pipeline
        with self.lock:
            reset = pipeline.markers_reset
            pipeline.markers_reset = False
            # (a mixed cell draws up to four ellipses)
            per_cell = 4 if self.config.ndt.split_mixed_cells else 1
            slots = np.array(sorted(pipeline.changed_cells), dtype=np.int64)[:MAX_MARKERS_PER_MESSAGE // per_cell]
            pipeline.changed_cells.difference_update(slots.tolist())   # the rest in the next message
            if not len(slots) and not reset:
                return
            grid = self.session.grid
            drawn = slots[np.isin(slots, grid.parametrised_slots())]
            cells = grid.parameters(drawn)
            ids, stale = pipeline.marker_ids(slots, cells, reset)
        array = conversions.ellipse_markers(cells, self.config.ellipse_sigma, self.params.map_frame, rospy.Time.now(),
                                            ids, stale, delete_all=reset)
        self.markers_pub.publish(array)

    def publish_pose_graph(self):
        with self.lock:      # not while the worker adds a keyframe (its pose, then its edge)
            graph = self.pipeline.pose_graph()
            version = self.session.mapper.estimator.version if graph is not None else None
        stamp = rospy.Time.now()
        if graph is not None:
            if version != self._graph_version:
                self._graph_version = version
                poses, edges = graph
                self.graph_pub.publish(conversions.pose_graph_markers(poses, edges, self.params.map_frame, stamp))
        with self.lock:
            path = self.session.path
        if len(path):
            step = max(1, int(math.ceil(len(path) / MAX_PATH_POSES)))
            self.path_pub.publish(conversions.path_msg(path[::step], self.params.map_frame, stamp))

    def publish_map(self):
        with self.lock:
            if not self.pipeline.map_dirty:
                return
            self.pipeline.map_dirty = False
            cells = self.session.grid.parameters()
            path = self.session.path
        if not len(cells):
            return
        resolution = self.params.map_resolution
        bounds, note = raster_bounds(cells, resolution, self.config.ellipse_sigma, MAX_MAP_MESSAGE_PIXELS,
                                     path[:, :2] if len(path) else None)
        if note:
            rospy.logwarn_throttle(60.0, "/map: " + note)
        grid = render_occupancy(cells, resolution, self.config.ellipse_sigma, bounds)
        self.map_pub.publish(conversions.occupancy_grid_msg(grid, self.params.map_frame, rospy.Time.now()))

    def diagnostics(self) -> dict:
        """Flat key → value of what the node has done (also for tests and the window)."""
        with self.lock:
            stats = self.pipeline.statistics()
        cpu, wall = time.process_time() - self._cpu_started[0], time.monotonic() - self._cpu_started[1]
        values = {
            "mode": self.params.mode, "preset": self.config.preset,
            "cells": stats["cells"], "cells_drawn": stats["cells_drawn"], "points": stats["points"],
            "scans_received": self.laser.received, "scans_used": stats["scans_used"],
            "mean_processing_ms": round(stats["mean_processing_ms"], 4), "last_processing_ms": stats["processing_ms"],
            "cpu_percent": round(100.0 * cpu / wall, 1) if wall > 0 else 0.0,
            "queue_length": len(self.laser.queue), "max_queue_length": self.laser.max_queue,
            "scans_dropped": self.laser.dropped, "scans_too_large": self.laser.too_large,
            "odometry_jumps": self.pipeline.odometry.jumps, "odometry_rejected": self.odometry.rejected,
            "transforms_rejected": self.tf_listener.rejected, "points_refused": stats["points_refused"],
            "map_bytes": stats["map_bytes"],
            "map_to_odom": " ".join("{:.4f}".format(v) for v in self.pipeline.map_to_odom),
        }
        for reason, count in stats["scans_skipped"].items():
            values["scans_skipped/" + reason] = count
        slam = stats.get("slam")
        if slam:
            for key in ("keyframes", "matched", "predicted", "degenerate", "loops_closed", "loops_removed",
                        "loop_searches", "mean_score", "last_score", "mean_iterations", "keyframe_bytes"):
                value = slam.get(key)
                values["slam/" + key] = round(value, 4) if isinstance(value, float) else value
            values["slam/failed_matches"] = sum(slam["failed"].values())
            values["slam/optimisation_ms"] = round(1000.0 * slam["optimisation_time"], 1)
            values["slam/matching_ms"] = round(1000.0 * slam["matching_time"] / max(1, slam["matched"]), 3)
        for key, value in (stats.get("localization") or {}).items():
            values["localization/" + key] = value
        return values

    def publish_diagnostics(self):
        values = self.diagnostics()
        lost = values.get("localization/status") == "lost"
        status = DiagnosticStatus(level=DiagnosticStatus.WARN if lost else DiagnosticStatus.OK,
                                  name="data_handle: NDT map", hardware_id="ndt2d_mapping",
                                  message="{}: {} cells, {} scans used{}".format(
                                      values["mode"], values["cells"], values["scans_used"],
                                      "; the robot is lost" if lost else ""))
        status.values = [KeyValue(key, str(value)) for key, value in values.items()]
        array = DiagnosticArray()
        array.header.stamp = rospy.Time.now()
        array.status = [status]
        self.diag_pub.publish(array)

    # ------------------------------------------------------------------ the user
    def _on_initial_pose(self, msg: PoseWithCovarianceStamped):
        try:
            pose, covariance = conversions.pose_from_pose_with_covariance(msg)
        except InputRejected as rejected:
            rospy.logwarn_throttle(5.0, "ignoring an initial pose: {}".format(rejected))
            return
        frame = msg.header.frame_id.lstrip("/")
        if frame and frame != self.params.map_frame:
            rospy.logwarn("ignoring an initial pose in frame {} (give it in {})".format(
                printable(frame, 60), self.params.map_frame))
            return
        self.pipeline.set_initial_pose(pose, covariance)
        rospy.loginfo("initial pose set: x {:.2f} m, y {:.2f} m, yaw {:.1f} deg".format(
            pose[0], pose[1], math.degrees(pose[2])))

    def save(self, path: Optional[str] = None):
        path = path or self.save_path
        with self.lock:
            written = self.session.save(path)
            notes = list(self.session.save_notes)
        for note in notes:
            rospy.logwarn(note)
        return written

    def save_or_fall_back(self):
        """Save to ``save_path``; if that fails, to a fallback folder.  Returns (written,
        the error at save_path or None); raises when neither could be written."""
        try:
            return self.save(), None
        except (OSError, ValueError) as error:
            fallback = fallback_save_path(self.save_path)
            if fallback is None:
                raise
            return self.save(fallback), error

    def _on_save(self, _req):
        if self.params.mode == LOCALIZATION:
            return TriggerResponse(success=False, message="localization adds nothing to the map: nothing to save "
                                                          "(the map is {})".format(self.params.map_file))
        try:
            written, error = self.save_or_fall_back()
        except (OSError, ValueError) as error:
            return TriggerResponse(success=False, message="could not save the map: {}".format(error))
        rospy.loginfo("map saved: {}".format(", ".join(written.values())))
        if error is not None:
            return TriggerResponse(success=False, message="could not save the map to {}: {}; saved it to {} "
                                                          "instead".format(self.save_path, error, written["map"]))
        return TriggerResponse(success=True, message=written["map"])


def read_params():
    """(MappingConfig, NodeConfig) from the private parameters: the mapping keys override
    the preset's, the rest are the node's; unknown keys are an error."""
    params = rospy.get_param("~", {})
    node = {k: params.pop(k) for k in list(params) if k in NODE_KEYS}
    overrides = {k: params.pop(k) for k in list(params) if k in MAPPING_KEYS}
    if params:
        raise ConfigError("unknown parameter(s) {} (mapping: {}; node: {})".format(
            ", ".join("~" + k for k in sorted(params)), ", ".join(sorted(MAPPING_KEYS)), ", ".join(sorted(NODE_KEYS))))
    config = node_config_from_dict(node)
    for key in ("map_file", "save_path", "trajectory_file"):
        value = getattr(config, key)
        if value:
            config = replace(config, **{key: os.path.abspath(os.path.expanduser(value))})
    return load_preset(config.preset, overrides), config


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
    """A path in :func:`fallback_folders` with ``path``'s name that a map can be saved to."""
    for folder in fallback_folders():
        candidate = fallback_path(path, [folder])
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


def _every(period: float):
    """A function that says True at most once per ``period`` s of wall time."""
    state = {"next": 0.0}

    def due() -> bool:
        now = time.monotonic()
        if now >= state["next"]:
            state["next"] = now + period
            return True
        return False

    return due


def write_trajectory(robot: Robot, path: str) -> None:
    """The robot's trajectory (base frame in the map frame, every scan used) as TUM."""
    from ..trajectory import write_tum

    with robot.lock:
        stamps, poses = robot.pipeline.robot_trajectory()
    if len(stamps) < 1:
        return
    keep = np.concatenate([[True], np.diff(stamps) > 0])   # TUM stamps must increase
    try:
        write_tum(path, stamps[keep], poses[keep], ["data_handle: the {} frame in {}, every scan used".format(
            robot.params.base_frame, robot.params.map_frame)])
        print("[data_handle] trajectory of {} scans written to {}".format(int(keep.sum()), path), flush=True)
    except (OSError, ValueError) as error:
        print("[data_handle] could not write the trajectory to {}: {}".format(path, error), file=sys.stderr)


def make_session(config, params: NodeConfig):
    """(session, localizer, the loaded map) for the node's mode and map file."""
    from ..slam.localizer import Localizer

    if params.mode == LOCALIZATION:
        loaded = load_map(params.map_file)
        if loaded.slam_state is None:
            raise MapFileError("{}: localization needs a map with keyframes (built with SLAM, the default preset); "
                               "this one has none".format(params.map_file))
        # The session only holds the map's cells (for /map, the markers and the window):
        # localization adds nothing to it.
        display = replace(loaded.config, slam=replace(loaded.config.slam, scan_matching=False))
        session = MappingSession(display, params.map_frame, loaded)
        return session, Localizer(loaded.keyframe_points(), config.slam.matcher()), loaded
    if params.map_file:
        return MappingSession.continue_from(params.map_file, config, params.map_frame), None, None
    return MappingSession(config, params.map_frame), None, None


def main():
    rospy.init_node("data_handle")
    try:
        config, params = read_params()
        session, localizer, loaded = make_session(config, params)
        if params.map_file:
            rospy.loginfo("{} the map {} ({} cells{})".format(
                "localizing in" if localizer is not None else "continuing", params.map_file, len(session.grid),
                ", {} keyframes".format(len(loaded.slam_state["stamps"])) if loaded is not None and loaded.slam_state
                else ""))
        robot = Robot(session, params, localizer)
        if localizer is not None and loaded is not None:
            robot.pipeline.map_to_odom = tuple(float(v) for v in loaded.slam_state["map_to_odom"])
    except (ConfigError, MapFileError) as error:
        rospy.logfatal(str(error))
        sys.exit(2)
    from ..viz import use_backend

    backend = use_backend(params.show_window)
    if params.show_window and backend == "Agg":
        rospy.logwarn("no display for the map window: writing PNG snapshots to {} every {} s instead".format(
            os.path.splitext(robot.save_path)[0] + "_live.png", params.snapshot_period))
    rospy.loginfo("data_handle: {} with preset {!r} ({} / {} / min_points {}, pose_source {}, gating {}, SLAM {}), "
                  "map frame {!r}, odometry frame {!r}".format(
                      params.mode, config.preset, config.ndt.line_fit, config.ndt.cell_update, config.ndt.min_points,
                      config.pose_source, config.gating, "on" if config.slam.scan_matching else "off",
                      params.map_frame, params.odom_frame))
    worker = threading.Thread(target=robot.work, name="mapping", daemon=True)
    worker.start()
    broadcaster = threading.Thread(target=robot.publish_transform_loop, name="map_to_odom", daemon=True)
    broadcaster.start()
    window = None
    if params.show_window:
        from ..viz import MapFigure

        def save_from_window():   # the key s and the window's button: the map as ~save_map does
            written = robot.save()
            rospy.loginfo("map saved from the window: {}".format(", ".join(written.values())))
            return list(written.values())

        saving = {} if backend == "Agg" else dict(
            on_save=save_from_window, window_png=os.path.splitext(robot.save_path)[0] + "_window.png")
        window = MapFigure(k=config.ellipse_sigma, title="NDT map ({}, {})".format(config.preset, params.mode), **saving)
        if backend != "Agg":
            import matplotlib.pyplot as plt

            plt.ion()
            plt.show(block=False)
    snapshot_path = os.path.splitext(robot.save_path)[0] + "_live.png"
    due = {"markers": _every(1.0 / params.marker_rate), "map": _every(1.0 / params.map_rate),
           "graph": _every(1.0 / params.pose_graph_rate), "diag": _every(1.0 / params.diagnostics_rate),
           "window": _every(1.0 / params.window_rate), "snapshot": _every(params.snapshot_period or 1e9)}
    due["snapshot"]()  # the first snapshot after one period
    try:
        while not rospy.is_shutdown():
            for name, publish in (("markers", robot.publish_markers), ("map", robot.publish_map),
                                  ("graph", robot.publish_pose_graph), ("diag", robot.publish_diagnostics)):
                if due[name]():
                    _guarded(publish)
            if window is not None and due["window"]():
                with robot.lock:
                    cells = session.grid.parameters()
                    path = session.path
                    graph = robot.pipeline.pose_graph()
                    stats = session.statistics()
                loops = None
                if graph is not None:
                    poses, edges = graph
                    loops = [(poses[i, :2], poses[j, :2]) for i, j, kind in edges if kind == "loop"]
                window.update(cells, path[-1] if len(path) else None, path[:, :2] if len(path) else None,
                              "{} cells, {} scans used{}".format(stats["cells_drawn"], stats["scans_used"],
                                                                 ", {} loop closures".format(len(loops)) if loops
                                                                 is not None else ""), loops=loops)
                if backend != "Agg":
                    window.draw()
                elif params.snapshot_period and due["snapshot"]():
                    window.save(snapshot_path)
            if window is not None and backend != "Agg":
                # Let the GUI handle its events; unlike plt.pause this does not force a
                # full redraw, so the window keeps redrawing only the map over its background.
                window.figure.canvas.start_event_loop(0.05)
            else:
                time.sleep(0.05)
    except rospy.ROSInterruptException:
        pass
    finally:
        worker.join(timeout=2.0)
        robot.count_dropped()
        if params.trajectory_file:
            write_trajectory(robot, params.trajectory_file)
        if params.save_on_shutdown and params.mode != LOCALIZATION and len(session.grid):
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
