"""What the ``data_handle`` node publishes: the cells as RViz markers (changed cells
only), the pose graph, the trajectory, ``/map`` (free space included) and
``/map_metadata``, the pose, ``/diagnostics`` and tf map → odom.  Each publisher reads
the session under the node's lock and builds its message outside it."""
from __future__ import annotations

import math
import threading
import time
from typing import Optional

import numpy as np
import rospy
import tf2_ros
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import MapMetaData
from nav_msgs.msg import OccupancyGrid as OccupancyGridMsg
from nav_msgs.msg import Path as PathMsg
from visualization_msgs.msg import MarkerArray

from ..errors import InputRejected
from ..occupancy import OccupancyGrid
from ..validation import MAX_MAP_MESSAGE_PIXELS, printable
from . import conversions
from .markers import MarkerBook

MAX_MARKERS_PER_MESSAGE = 10_000
MAX_PATH_POSES = 10_000     # poses of one ~trajectory message (thinned beyond)


class Publishers:
    """The node's outputs (see the module docstring).  ``robot``: the node's
    :class:`~ndt2d_mapping.nodes.data_handle_node.Robot` (session, lock, frames)."""

    def __init__(self, robot):
        self.robot = robot
        self.node = robot.config.node
        self.markers_pub = rospy.Publisher("~markers", MarkerArray, queue_size=2, latch=True)
        self.graph_pub = rospy.Publisher("~pose_graph", MarkerArray, queue_size=2, latch=True)
        self.pose_pub = rospy.Publisher("~pose", PoseWithCovarianceStamped, queue_size=5)
        self.path_pub = rospy.Publisher("~trajectory", PathMsg, queue_size=1, latch=True)
        self.map_pub = rospy.Publisher("/map", OccupancyGridMsg, queue_size=1, latch=True)
        self.metadata_pub = rospy.Publisher("/map_metadata", MapMetaData, queue_size=1, latch=True)
        self.diag_pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=5)
        self.tf_broadcaster = tf2_ros.TransformBroadcaster()
        self.book = MarkerBook()
        self._pending: set = set()           # changed slots not sent yet (a message holds at most so many)
        self._reset = False
        self._graph_version = None
        self._map_lock = threading.Lock()     # one /map build at a time (the map thread, /dynamic_map)
        self._map_version = None
        self._map_msg: Optional[OccupancyGridMsg] = None

    # ------------------------------------------------------------------ cells
    def publish_markers(self) -> None:
        robot = self.robot
        with robot.lock:
            changes = robot.session.backend.take_changes()
            if changes.reset:
                self._reset, self._pending = True, set()
            self._pending.update(changes.slots.tolist())
            reset, self._reset = self._reset, False
            per_cell = 4 if robot.config.cells.split_mixed_cells else 1    # a mixed cell draws up to four
            slots = np.array(sorted(self._pending), dtype=np.int64)[:MAX_MARKERS_PER_MESSAGE // per_cell]
            self._pending.difference_update(slots.tolist())      # the rest in the next message
            if not len(slots) and not reset:
                return
            grid = robot.session.grid
            drawn = slots[np.isin(slots, grid.parametrised_slots())]
            cells = grid.parameters(drawn)
            ids, stale = self.book.ids(slots, cells, reset)
        array = conversions.ellipse_markers(cells, robot.config.cells.ellipse_sigma, self.node.map_frame,
                                            rospy.Time.now(), ids, stale, delete_all=reset)
        self.markers_pub.publish(array)

    def current_map(self) -> Optional[OccupancyGridMsg]:
        """The map as nav_msgs/OccupancyGrid, built anew when it changed since the last
        build (and then also published on /map and /map_metadata); None before the first
        scan.  Occupied inside the cells' ellipses and where a ray ended, free where one
        crossed, unknown elsewhere (0 / 100 / -1); at most MAX_MAP_MESSAGE_PIXELS pixels."""
        robot = self.robot
        with self._map_lock:
            version = robot.map_version()
            if version == self._map_version:
                return self._map_msg
            with robot.lock:
                session = robot.session
                snapshot = session.snapshot()
            grid, note = session.occupancy(self.node.map_resolution, MAX_MAP_MESSAGE_PIXELS, snapshot)
            if note:
                rospy.logwarn_throttle(60.0, "/map: " + note)
            if grid is None:
                if self._map_msg is None:
                    self._map_version = version
                    return None
                # A new empty map (~reset): one unknown pixel, so that /map no longer shows the old one.
                grid = OccupancyGrid(np.full((1, 1), -1, dtype=np.int8), self.node.map_resolution, (0.0, 0.0))
            msg = conversions.occupancy_grid_msg(grid, self.node.map_frame, rospy.Time.now())
            self._map_version, self._map_msg = version, msg
        self.map_pub.publish(msg)
        self.metadata_pub.publish(msg.info)
        return msg

    def publish_map(self) -> None:
        self.current_map()

    def map_loop(self) -> None:
        """/map at ``map_rate`` when it changed (runs in its own thread: rebuilding the free
        space after a loop closure takes seconds)."""
        period = 1.0 / self.node.map_rate
        while not rospy.is_shutdown():
            started = time.monotonic()
            try:
                self.current_map()
            except rospy.ROSException:       # shutting down
                return
            except Exception as error:  # noqa: BLE001 - the map must outlive a publisher's bug
                import traceback

                rospy.logerr_throttle(10.0, "error while publishing /map: {}\n{}".format(
                    printable(repr(error), 300), traceback.format_exc(limit=4)))
            time.sleep(max(0.05, period - (time.monotonic() - started)))

    # ------------------------------------------------------------------ poses
    def publish_pose_graph(self) -> None:
        robot = self.robot
        with robot.lock:      # not while the worker adds a keyframe (its pose, then its edge)
            graph = robot.session.backend.pose_graph()
            version = (robot.generation,) + tuple(robot.session.map_version())
            path = robot.session.path
        stamp = rospy.Time.now()
        if graph is not None and version != self._graph_version:
            self._graph_version = version
            poses, edges = graph
            self.graph_pub.publish(conversions.pose_graph_markers(poses, edges, self.node.map_frame, stamp))
        if len(path):
            step = max(1, int(math.ceil(len(path) / MAX_PATH_POSES)))
            self.path_pub.publish(conversions.path_msg(path[::step], self.node.map_frame, stamp))

    def publish_pose(self, stamp) -> None:
        robot = self.robot
        pose = robot.robot_pose()
        if pose is None:
            return
        problem = robot.mounting_problem()
        if problem:
            rospy.logwarn_throttle(30.0, "{}; ~pose, ~trajectory and ~initialpose use the laser's pose (set "
                                         "~base_frame)".format(printable(problem, 200)))
        with robot.lock:
            covariance = robot.session.backend.covariance
        self.pose_pub.publish(conversions.pose_with_covariance_msg(stamp, self.node.map_frame, pose, covariance))

    def transform_loop(self) -> None:
        """tf map → odom at a steady rate, future-dated by transform_tolerance (runs in its
        own thread; it never waits for the mapper: the correction is read as one tuple)."""
        if not self.node.publish_map_to_odom:
            return
        rate = rospy.Rate(1.0 / self.node.transform_publish_period)
        last = None
        while not rospy.is_shutdown():
            now = rospy.Time.now()
            if not now.is_zero() and now != last:     # (tf2 refuses a second transform at the same time)
                last = now
                stamp = (now + rospy.Duration(self.node.transform_tolerance)).to_sec()
                try:
                    msg = conversions.transform_msg(stamp, self.node.map_frame, self.node.odom_frame,
                                                    self.robot.map_to_odom)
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

    # ------------------------------------------------------------------ diagnostics
    def publish_diagnostics(self) -> None:
        values = self.robot.diagnostics()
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


def every(period: float):
    """A function that says True at most once per ``period`` s of wall time."""
    state = {"next": 0.0}

    def due() -> bool:
        now = time.monotonic()
        if now >= state["next"]:
            state["next"] = now + period
            return True
        return False

    return due
