"""``data_handle`` node: builds the NDT map from ``/laser`` and ``/odom``.

The thesis's classes, thin where they touch ROS:

* :class:`OdometryHandler` - ``/odom``: the current pose and twist, a short history
  (for gating and the thesis's "latest odometry"), odometry jumps reported;
* :class:`LaserHandler` - ``/laser``: beam count and angles from the messages, a queue
  that a worker drains, so callbacks never block;
* :class:`Robot` - the pipeline: laser pose per ray (tf, or the latest odometry),
  gating, scan → points → cells (``ndt2d_mapping.mapping.Mapper``), outputs;
* ``GridCell`` - in ``ndt2d_mapping.ndt``.

Publishes ``~markers`` (visualization_msgs/MarkerArray: an ellipse per cell, only
changed cells re-sent), ``/map`` (nav_msgs/OccupancyGrid from the NDT map) and
``/diagnostics`` (cells, points, scans used and skipped by reason, processing time).
Service ``~save_map`` (std_srvs/Trigger).  The map is saved on shutdown.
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
import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import OccupancyGrid as OccupancyGridMsg
from nav_msgs.msg import Odometry as OdometryMsg
from sensor_msgs.msg import LaserScan
from std_srvs.srv import Trigger, TriggerResponse
from visualization_msgs.msg import Marker, MarkerArray

from ..errors import ConfigError, MapFileError
from ..mapping import DEFAULT_PRESET, NO_POSE, load_preset, ray_poses
from ..ndt import NDTConfig
from ..poses import PoseHistory, PoseOutOfRange
from ..scan import ScanRejected, validate_scan
from ..session import MappingSession
from ..occupancy import render_occupancy
from . import conversions
from .conversions import quaternion_to_yaw

_MAPPING_KEYS = set(NDTConfig.__dataclass_fields__) | {
    "pose_source", "gating", "gating_linear_speed", "gating_angular_speed", "ellipse_sigma", "max_range"}
NODE_DEFAULTS = {
    "preset": DEFAULT_PRESET,       # a preset of config/presets, or a preset YAML path
    "map_frame": "odom",            # fixed frame the map is built in (tf lookups, /map, markers)
    "map_file": "",                 # a saved map to continue; empty = start empty
    "save_path": "ndt_map.yaml",    # where ~save_map and shutdown write (default: map_file if set)
    "save_on_shutdown": True,
    "show_window": True,            # matplotlib map window (Agg + PNG snapshots without a display)
    "window_rate": 2.0,             # Hz, map window refresh
    "snapshot_period": 10.0,        # s between PNG snapshots when there is no display (0: none)
    "marker_rate": 2.0,             # Hz, ~markers (changed cells only)
    "map_rate": 0.5,                # Hz, /map
    "map_resolution": 0.05,         # m per /map pixel
    "diagnostics_rate": 1.0,        # Hz, /diagnostics
    "transform_timeout": 0.3,       # s to wait for tf at a scan's times before skipping it
    "max_odom_jump": 0.5,           # m (or rad) between consecutive /odom messages reported as a jump
    "base_frame": "base_footprint", # the robot frame /odom reports (pose_source: odom)
}


class OdometryHandler:
    """/odom: the current pose and twist, and a short history of both."""

    def __init__(self, max_jump: float, topic: str = "odom"):
        self.history = PoseHistory(max_age=10.0)
        self.max_jump = max_jump
        self.jumps = 0
        self.frame_id = None
        self._lock = threading.Lock()
        self._last = None
        rospy.Subscriber(topic, OdometryMsg, self._on_odom, queue_size=200)

    def _on_odom(self, msg: OdometryMsg):
        t, pose, twist = conversions.odometry_from_msg(msg)
        with self._lock:
            self.frame_id = msg.header.frame_id
            if self._last is not None:
                last_t, last_pose = self._last
                jump = math.hypot(pose[0] - last_pose[0], pose[1] - last_pose[1])
                turn = abs(math.remainder(pose[2] - last_pose[2], 2 * math.pi))
                if t >= last_t and (jump > self.max_jump or turn > self.max_jump):
                    self.jumps += 1
                    rospy.logwarn_throttle(5.0, "odometry jumped {:.2f} m / {:.2f} rad in {:.3f} s (at t={:.2f}); "
                                                "map points around it may be misplaced".format(jump, turn, t - last_t, t))
            self._last = (t, pose)
            self.history.append(t, pose, twist)

    def latest(self):
        with self._lock:
            return self.history.latest()

    def max_speeds(self, t0: float, t1: float):
        with self._lock:
            return self.history.max_speeds(t0, t1)


class LaserHandler:
    """/laser: queues every scan for the worker; learns the beam geometry from the messages."""

    def __init__(self, topic: str = "laser"):
        self.queue = collections.deque()
        self.event = threading.Event()
        self.max_queue = 0
        self.beams = None
        self.angle_span = None
        rospy.Subscriber(topic, LaserScan, self._on_scan, queue_size=1000, buff_size=1 << 24)

    def _on_scan(self, msg: LaserScan):
        if self.beams != len(msg.ranges):
            self.beams = len(msg.ranges)
            self.angle_span = msg.angle_increment * self.beams
            rospy.loginfo("laser {!r}: {} beams, {:.1f} deg from {:.1f} deg, {} s per ray".format(
                msg.header.frame_id, self.beams, math.degrees(self.angle_span), math.degrees(msg.angle_min),
                msg.time_increment))
        self.queue.append(msg)
        self.max_queue = max(self.max_queue, len(self.queue))
        self.event.set()


class Robot:
    """The pipeline: poses for each scan, gating, mapping, and every output."""

    def __init__(self, session: MappingSession, params: dict):
        self.session = session
        self.params = params
        self.config = session.config
        self.map_frame = params["map_frame"]
        self.lock = threading.Lock()     # guards the session's grid against the readers
        self.tf_buffer = tf2_ros.Buffer(cache_time=rospy.Duration(30.0))
        self.tf_listener = tf2_ros.TransformListener(self.tf_buffer)
        self.odometry = OdometryHandler(params["max_odom_jump"])
        self.laser = LaserHandler()
        self.markers_pub = rospy.Publisher("~markers", MarkerArray, queue_size=2, latch=True)
        self.map_pub = rospy.Publisher("/map", OccupancyGridMsg, queue_size=1, latch=True)
        self.diag_pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=5)
        rospy.Service("~save_map", Trigger, self._on_save)
        self._static_offsets = {}
        self._map_dirty = True
        self._pending_markers = set()
        self.last_pose = None
        self.save_path = params["map_file"] or params["save_path"]

    # ------------------------------------------------------------------ poses
    def _laser_offset(self, scan_frame: str, base_frame: str):
        """The laser's fixed pose in the robot's base frame (from tf, cached)."""
        key = (scan_frame, base_frame)
        if key not in self._static_offsets:
            t = self.tf_buffer.lookup_transform(base_frame, scan_frame, rospy.Time(0), rospy.Duration(1.0))
            tr = t.transform
            self._static_offsets[key] = (tr.translation.x, tr.translation.y, quaternion_to_yaw(tr.rotation))
        return self._static_offsets[key]

    def _poses_from_tf(self, scan) -> np.ndarray:
        """Laser pose per ray from tf at the first, middle and last ray's times,
        interpolated between them (the sweep lasts a tenth of a second)."""
        timeout = rospy.Duration(self.params["transform_timeout"])
        last = scan.stamp + scan.time_increment * (len(scan.ranges) - 1)
        times = [scan.stamp] if scan.time_increment == 0 else [scan.stamp, (scan.stamp + last) / 2, last]
        history = PoseHistory()
        for t in times:
            tf = self.tf_buffer.lookup_transform(self.map_frame, scan.frame_id, rospy.Time.from_sec(t), timeout)
            tr = tf.transform
            history.append(t, (tr.translation.x, tr.translation.y, quaternion_to_yaw(tr.rotation)))
        return ray_poses(scan, history)

    def _pose_from_odometry(self, scan) -> np.ndarray:
        """The thesis: the latest odometry when the scan is processed, for every ray."""
        latest = self.odometry.latest()
        if latest is None:
            raise PoseOutOfRange("no /odom received yet")
        _, pose, _ = latest
        ox, oy, oyaw = self._laser_offset(scan.frame_id, self.params["base_frame"])
        c, s = math.cos(pose[2]), math.sin(pose[2])
        return np.array([pose[0] + c * ox - s * oy, pose[1] + s * ox + c * oy, pose[2] + oyaw])

    # ------------------------------------------------------------------ the pipeline
    def process(self, msg: LaserScan) -> Optional[str]:
        scan = conversions.scan_from_msg(msg)
        mapper = self.session.mapper
        try:
            validate_scan(scan)
        except ScanRejected as rejected:
            with self.lock:
                mapper.skip(rejected.reason)
            rospy.logwarn_throttle(5.0, "skipping a scan at t={:.2f}: {}".format(scan.stamp, rejected))
            return rejected.reason
        try:
            if self.config.pose_source == "tf":
                poses = self._poses_from_tf(scan)
            else:
                poses = self._pose_from_odometry(scan)
        except (tf2_ros.TransformException, PoseOutOfRange) as error:
            with self.lock:
                mapper.skip(NO_POSE)
            rospy.logwarn_throttle(5.0, "skipping a scan at t={:.2f}: no pose of {!r} in {!r}: {}".format(
                scan.stamp, scan.frame_id, self.map_frame, error))
            return NO_POSE
        last_time = scan.stamp + scan.time_increment * (len(scan.ranges) - 1)
        motion = self.odometry.max_speeds(scan.stamp, max(last_time, scan.stamp)) if self.config.gating != "none" else None
        if motion is not None and not all(math.isfinite(v) for v in motion):
            with self.lock:
                mapper.skip(NO_POSE)
            rospy.logwarn_throttle(5.0, "skipping a scan: no odometry covers t={:.2f} for gating".format(scan.stamp))
            return NO_POSE
        with self.lock:
            reason = mapper.integrate(scan, poses, motion)
            if reason is None:
                self._map_dirty = True
                self._pending_markers.update(mapper.grid.pop_changed().tolist())
            pose = poses if np.ndim(poses) == 1 else poses[-1]
            self.last_pose = tuple(pose)
            self.session.record_pose(pose)
        return reason

    def work(self):
        """Drain the laser queue until shutdown (runs in its own thread)."""
        queue = self.laser.queue
        while not rospy.is_shutdown():
            if not queue:
                self.laser.event.wait(0.1)
                self.laser.event.clear()
                continue
            msg = queue.popleft()
            try:
                self.process(msg)
            except Exception as error:  # noqa: BLE001 - a bad scan must not kill the mapper
                rospy.logerr("error while mapping a scan (it is skipped): {!r}".format(error))
                with self.lock:
                    self.session.mapper.skip("error")

    # ------------------------------------------------------------------ outputs
    def publish_markers(self):
        with self.lock:
            slots = np.array(sorted(self._pending_markers), dtype=np.int64)
            self._pending_markers.clear()
            if not len(slots):
                return
            drawn = slots[np.isin(slots, self.session.grid.parametrised_slots())]
            cells = self.session.grid.parameters(drawn)
        k = self.config.ellipse_sigma
        stamp = rospy.Time.now()
        array = MarkerArray()
        offsets, widths, heights, angles = cells.ellipses(k)
        for i in range(len(cells)):
            m = Marker()
            m.header.frame_id = self.map_frame
            m.header.stamp = stamp
            m.ns = "ndt_cells"
            m.id = int(cells.slots[i])
            m.type = Marker.CYLINDER
            m.action = Marker.ADD
            m.pose.position.x, m.pose.position.y = float(offsets[i, 0]), float(offsets[i, 1])
            m.pose.orientation = conversions.yaw_to_quaternion(math.radians(float(angles[i])))
            m.scale.x, m.scale.y, m.scale.z = float(widths[i]), float(heights[i]), 0.02
            m.color.r, m.color.g, m.color.b, m.color.a = 0.12, 0.35, 0.75, 0.6
            array.markers.append(m)
        self.markers_pub.publish(array)

    def publish_map(self):
        with self.lock:
            if not self._map_dirty:
                return
            self._map_dirty = False
            cells = self.session.grid.parameters()
        if not len(cells):
            return
        grid = render_occupancy(cells, self.params["map_resolution"], self.config.ellipse_sigma)
        msg = OccupancyGridMsg()
        msg.header.stamp = rospy.Time.now()
        msg.header.frame_id = self.map_frame
        msg.info.map_load_time = msg.header.stamp
        msg.info.resolution = grid.resolution
        msg.info.width, msg.info.height = grid.width, grid.height
        msg.info.origin.position.x, msg.info.origin.position.y = grid.origin
        msg.info.origin.orientation.w = 1.0
        msg.data = grid.data.reshape(-1).tolist()
        self.map_pub.publish(msg)

    def publish_diagnostics(self):
        with self.lock:
            stats = self.session.statistics()
        status = DiagnosticStatus(level=DiagnosticStatus.OK, name="data_handle: NDT map", hardware_id="ndt2d_mapping",
                                  message="{} cells, {} scans used".format(stats["cells"], stats["scans_used"]))
        values = {
            "cells": stats["cells"], "cells_drawn": stats["cells_drawn"], "points": stats["points"],
            "scans_received": stats["scans_received"], "scans_used": stats["scans_used"],
            "mean_processing_ms": round(stats["mean_processing_ms"], 4), "queue_length": len(self.laser.queue),
            "max_queue_length": self.laser.max_queue, "odometry_jumps": self.odometry.jumps,
            "points_refused": stats["points_refused"], "map_bytes": stats["map_bytes"],
        }
        for reason, count in stats["scans_skipped"].items():
            values["scans_skipped/" + reason] = count
        status.values = [KeyValue(key, str(value)) for key, value in values.items()]
        array = DiagnosticArray()
        array.header.stamp = rospy.Time.now()
        array.status = [status]
        self.diag_pub.publish(array)

    def save(self, path: Optional[str] = None):
        path = path or self.save_path
        with self.lock:
            written = self.session.save(path)
        return written

    def _on_save(self, _req):
        try:
            written = self.save()
        except (OSError, ValueError) as error:
            return TriggerResponse(success=False, message="could not save the map: {}".format(error))
        rospy.loginfo("map saved: {}".format(", ".join(written.values())))
        return TriggerResponse(success=True, message=written["map"])


def read_params():
    """(MappingConfig, node params) from the private parameters."""
    params = rospy.get_param("~", {})
    node = dict(NODE_DEFAULTS)
    for key in list(params):
        if key in NODE_DEFAULTS:
            node[key] = params.pop(key)
    overrides = {k: params.pop(k) for k in list(params) if k in _MAPPING_KEYS}
    if params:
        raise ConfigError("unknown parameter(s) {} (mapping: {}; node: {})".format(
            ", ".join("~" + k for k in sorted(params)), ", ".join(sorted(_MAPPING_KEYS)), ", ".join(sorted(NODE_DEFAULTS))))
    for key in ("window_rate", "marker_rate", "map_rate", "map_resolution", "diagnostics_rate", "transform_timeout",
                "max_odom_jump"):
        value = node[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or not math.isfinite(value):
            raise ConfigError("parameter '~{}' must be a positive number, got {!r}".format(key, value))
        node[key] = float(value)
    if not isinstance(node["snapshot_period"], (int, float)) or node["snapshot_period"] < 0:
        raise ConfigError("parameter '~snapshot_period' must be >= 0, got {!r}".format(node["snapshot_period"]))
    for key in ("show_window", "save_on_shutdown"):
        if not isinstance(node[key], bool):
            raise ConfigError("parameter '~{}' must be true or false, got {!r}".format(key, node[key]))
    config = load_preset(str(node["preset"]), overrides)
    for key in ("map_file", "save_path"):
        node[key] = os.path.abspath(os.path.expanduser(str(node[key]))) if node[key] else ""
    return config, node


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


def main():
    rospy.init_node("data_handle")
    try:
        config, params = read_params()
        if params["map_file"]:
            session = MappingSession.continue_from(params["map_file"], config, params["map_frame"])
            rospy.loginfo("continuing the map {} ({} cells)".format(params["map_file"], len(session.grid)))
        else:
            session = MappingSession(config, params["map_frame"])
    except (ConfigError, MapFileError) as error:
        rospy.logfatal(str(error))
        sys.exit(2)
    from ..viz import use_backend

    backend = use_backend(params["show_window"])
    if params["show_window"] and backend == "Agg":
        rospy.logwarn("no display for the map window: writing PNG snapshots to {} every {} s instead".format(
            os.path.splitext(params["map_file"] or params["save_path"])[0] + "_live.png", params["snapshot_period"]))
    robot = Robot(session, params)
    rospy.loginfo("data_handle: preset {!r} ({} / {} / min_points {}, pose_source {}, gating {}), map frame {!r}".format(
        config.preset, config.ndt.line_fit, config.ndt.cell_update, config.ndt.min_points, config.pose_source,
        config.gating, params["map_frame"]))
    worker = threading.Thread(target=robot.work, name="mapping", daemon=True)
    worker.start()
    window = None
    if params["show_window"]:
        from ..viz import MapFigure

        def save_from_window():   # the key s and the window's button: the map as ~save_map does
            written = robot.save()
            rospy.loginfo("map saved from the window: {}".format(", ".join(written.values())))
            return list(written.values())

        saving = {} if backend == "Agg" else dict(
            on_save=save_from_window, window_png=os.path.splitext(robot.save_path)[0] + "_window.png")
        window = MapFigure(k=config.ellipse_sigma, title="NDT map ({})".format(config.preset), **saving)
        if backend != "Agg":
            import matplotlib.pyplot as plt

            plt.ion()
            plt.show(block=False)
    snapshot_path = os.path.splitext(robot.save_path)[0] + "_live.png"
    due = {"markers": _every(1.0 / params["marker_rate"]), "map": _every(1.0 / params["map_rate"]),
           "diag": _every(1.0 / params["diagnostics_rate"]), "window": _every(1.0 / params["window_rate"]),
           "snapshot": _every(params["snapshot_period"] or 1e9)}
    due["snapshot"]()  # the first snapshot after one period
    try:
        while not rospy.is_shutdown():
            if due["markers"]():
                robot.publish_markers()
            if due["map"]():
                robot.publish_map()
            if due["diag"]():
                robot.publish_diagnostics()
            if window is not None and due["window"]():
                with robot.lock:
                    cells = session.grid.parameters()
                    path = session.path
                stats = session.statistics()
                window.update(cells, path[-1] if len(path) else None, path[:, :2] if len(path) else None,
                              "{} cells, {} scans used".format(stats["cells_drawn"], stats["scans_used"]))
                if backend != "Agg":
                    window.draw()
                elif params["snapshot_period"] and due["snapshot"]():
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
        if params["save_on_shutdown"] and len(session.grid):
            try:
                written = robot.save()
                print("[data_handle] map saved on shutdown: {}".format(", ".join(written.values())), flush=True)
                print("[data_handle] " + session.summary().replace("\n", "\n[data_handle] "), flush=True)
            except (OSError, ValueError) as error:
                print("[data_handle] could not save the map on shutdown: {}".format(error), file=sys.stderr)
