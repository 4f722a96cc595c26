"""``simulator`` node: the PyBullet simulation on ROS topics, in place of Gazebo.

Subscribes ``/cmd_vel`` (geometry_msgs/Twist).  Publishes, all messages of one physics
tick with one stamp: ``/clock``, ``/odom`` (nav_msgs/Odometry) with tf
``odom → base_footprint``, ``/joint_states`` (the wheels, at ``~joint_states_rate``, 20 Hz), ``scan``
(sensor_msgs/LaserScan; stamp = first ray; ``sim.launch scan_topic:=laser`` remaps it to /laser) and ``/ground_truth/odom`` (the true 3D pose of
``base_footprint`` in the ``world`` frame, pitch and roll included).  Services
``~pause_physics``, ``~unpause_physics`` and ``~reset`` (std_srvs/Empty).  Parameters:
``config/simulator.yaml`` (every key commented there).  The publishers write to their
subscribers directly (see :func:`_direct_publisher`).
"""
from __future__ import annotations

import math
import socket
import sys
import threading
import time
import warnings

import rospy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry as OdometryMsg
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, LaserScan
from std_srvs.srv import Empty, EmptyResponse
from tf2_msgs.msg import TFMessage

from ..errors import ConfigError, WorldError
from ..sim.config import simulator_config_from_dict
from ..sim.gui import HELP as GUI_HELP
from ..sim.robot_description import read_drive_geometry
from ..sim.simulation import Odometry, Simulation
from ..sim.worlds import DEFAULT_WORLD, resolve_world
from . import conversions
from .cli import answer_help

# s a subscriber may leave a message unread before it is disconnected (wall time).
SEND_TIMEOUT = 2.0

# Private parameters that are not part of SimulatorConfig.
NODE_PARAMS = {"world": DEFAULT_WORLD, "odom_frame": "odom", "world_frame": "world",
               "robot_description_param": "robot_description", "spawn_x": None, "spawn_y": None,
               "spawn_yaw": None, "joint_states_rate": 20.0}


class SimulatorNode:
    """Thin ROS layer: owns a :class:`Simulation`, steps it and publishes what it reports."""

    def __init__(self, sim: Simulation, odom_frame: str, world_frame: str, joint_states_rate: float = 20.0):
        self.sim = sim
        self._joint_period = 1.0 / joint_states_rate
        self._next_joint_time = 0.0
        self.odom_frame = odom_frame
        self.world_frame = world_frame
        g = sim.geometry
        self.base_frame = g.base_frame
        self.laser_frame = g.laser_frame
        self._lock = threading.Lock()
        self._paused = False
        self._reset_requested = False
        self._pending_command = None
        self.clock_pub = _direct_publisher("/clock", Clock)
        self.odom_pub = _direct_publisher("odom", OdometryMsg)
        self.truth_pub = _direct_publisher("ground_truth/odom", OdometryMsg)
        self.joint_pub = _direct_publisher("joint_states", JointState)
        self.laser_pub = _direct_publisher("scan", LaserScan)
        self.tf_pub = _direct_publisher("/tf", TFMessage)     # what tf2_ros.TransformBroadcaster sends
        self._publishers = (self.clock_pub, self.odom_pub, self.truth_pub, self.joint_pub, self.laser_pub,
                            self.tf_pub)
        self._guarded = set()
        # tcp_nodelay: a command must not wait for the previous one's delayed ACK (40 ms).
        rospy.Subscriber("cmd_vel", Twist, self._on_cmd_vel, queue_size=10, tcp_nodelay=True)
        rospy.Service("~pause_physics", Empty, self._on_pause)
        rospy.Service("~unpause_physics", Empty, self._on_unpause)
        rospy.Service("~reset", Empty, self._on_reset)

    # ------------------------------------------------------------- callbacks
    def _on_cmd_vel(self, msg: Twist):
        linear, angular = msg.linear.x, msg.angular.z
        if not (math.isfinite(linear) and math.isfinite(angular)):
            rospy.logwarn_throttle(5.0, non_finite_warning(linear, angular))
            return
        with self._lock:
            self._pending_command = (linear, angular)

    def _on_pause(self, _req):
        self._paused = True
        return EmptyResponse()

    def _on_unpause(self, _req):
        self._paused = False
        return EmptyResponse()

    def _on_reset(self, _req):
        with self._lock:
            self._reset_requested = True
        return EmptyResponse()

    # ------------------------------------------------------------- publishing
    def _publish_odometry(self, odom: Odometry):
        self.odom_pub.publish(conversions.odometry_msg(odom, self.odom_frame, self.base_frame))
        self.tf_pub.publish(TFMessage([conversions.transform_msg(odom.stamp, self.odom_frame, self.base_frame,
                                                                 odom.pose)]))
        if odom.stamp + 1e-9 >= self._next_joint_time:   # the wheels only turn in RViz: a lower rate will do
            self._next_joint_time = odom.stamp + self._joint_period
            positions, velocities = self.sim.wheel_states()
            g = self.sim.geometry
            self.joint_pub.publish(conversions.joint_state_msg(odom.stamp, [g.left_wheel_joint, g.right_wheel_joint],
                                                               positions, velocities))
        if self.truth_pub.get_num_connections():
            self.truth_pub.publish(conversions.ground_truth_msg(self.sim.ground_truth(), self.world_frame,
                                                                self.base_frame))

    @staticmethod
    def _own_clock() -> bool:
        """With use_sim_time, rospy subscribes every node to /clock - this one too, which
        would send each of its own clock messages back to itself.  Drop that subscription
        and set rospy's time directly from the simulation instead (rospy internals, guarded:
        if they are not there the subscription simply stays)."""
        try:
            import rospy.impl.simtime as simtime
            import rospy.rostime as rostime

            if getattr(simtime, "_clock_sub", None) is None:
                return False
            simtime._clock_sub.unregister()
            simtime._clock_sub = None
            return callable(getattr(rostime, "_set_rostime", None))
        except Exception:  # noqa: BLE001 - an optimisation only
            return False

    def spin(self):
        sim = self.sim
        own_clock = self._own_clock()
        if own_clock:
            import rospy.rostime as rostime
        rtf = sim.config.real_time_factor
        anchor_wall, anchor_sim = time.monotonic(), sim.time
        warned = warned_timeout = 0.0
        timeouts = 0
        while not rospy.is_shutdown():
            with self._lock:
                command, self._pending_command = self._pending_command, None
                reset, self._reset_requested = self._reset_requested, False
            if reset:
                sim.reset()
                timeouts = 0
                rospy.loginfo("simulation reset: robot back at its spawn pose")
            if command is not None:
                requested = command
                applied = sim.set_command(*command)
                if applied != tuple(requested) and time.monotonic() - warned > 5.0:
                    warned = time.monotonic()
                    rospy.logwarn(clamp_warning(requested, applied))
            if self._paused:
                time.sleep(0.01)
                anchor_wall, anchor_sim = time.monotonic(), sim.time
                continue
            out = sim.step()
            if out.clock:
                configure_connections(self._publishers, self._guarded)
                stamp = conversions.stamp(out.time)
                if own_clock:
                    rostime._set_rostime(stamp)
                self.clock_pub.publish(Clock(clock=stamp))
            if out.odometry is not None:
                self._publish_odometry(out.odometry)
                if sim.command_timeouts > timeouts:
                    timeouts = sim.command_timeouts
                    if time.monotonic() - warned_timeout > 5.0:
                        warned_timeout = time.monotonic()
                        rospy.logwarn("no /cmd_vel for {} s of sim time: the robot stops (drive/cmd_timeout; {} "
                                      "time(s) since the start or reset)".format(
                                          compact(sim.config.drive.cmd_timeout), timeouts))
            if out.scan is not None:
                self.laser_pub.publish(conversions.laser_scan_msg(out.scan, self.laser_frame))
            if rtf > 0 and out.clock:
                ahead = (sim.time - anchor_sim) / rtf - (time.monotonic() - anchor_wall)
                if ahead > 0:
                    time.sleep(ahead)
                elif ahead < -0.5:  # cannot keep up: do not try to catch up later
                    anchor_wall, anchor_sim = time.monotonic(), sim.time


def compact(value, digits: int = 3) -> str:
    """A value for a log message, short whatever it is: numbers with ``digits`` significant
    digits (1e308 is ``1e+308``, not 309 digits), anything else as its repr, cut at 60
    characters."""
    if isinstance(value, float) or (isinstance(value, int) and not isinstance(value, bool)):
        try:
            return "{:.{}g}".format(value, digits)
        except OverflowError:       # an integer beyond any float
            return "{}{}e+{}".format("-" if value < 0 else "", str(abs(value))[0], len(str(abs(value))) - 1)
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def non_finite_warning(linear: float, angular: float) -> str:
    """The warning for a /cmd_vel that is ignored as not finite."""
    return "ignoring a non-finite /cmd_vel (linear.x={}, angular.z={})".format(compact(linear), compact(angular))


def clamp_warning(requested, applied) -> str:
    """The warning for a /cmd_vel (m/s, rad/s) clamped to the robot's limits."""
    return "/cmd_vel ({} m/s, {} rad/s) exceeds the robot's limits; clamped to ({}, {})".format(
        *(compact(float(v)) for v in tuple(requested) + tuple(applied)))


def _direct_publisher(topic: str, data_class) -> rospy.Publisher:
    """A publisher that writes to its subscribers' sockets in the publishing thread
    (rospy's ``queue_size=None``).  rospy's queued publishers hand every message to a
    sender thread per subscriber and yield the GIL after each one: at 30x real time,
    thousands of thread switches a second, which cost the node as much as its physics.
    Writing directly costs less than half as much and delivers at once; a subscriber that reads too
    slowly now slows the simulation (as a lockstep would) instead of losing messages, and
    one that stops reading is disconnected after SEND_TIMEOUT (see
    :func:`configure_connections`)."""
    with warnings.catch_warnings():   # rospy warns about queue_size=None, which is meant here
        warnings.simplefilter("ignore")
        return rospy.Publisher(topic, data_class, queue_size=None)


def configure_connections(publishers, guarded: set, timeout: float = SEND_TIMEOUT) -> None:
    """Set up each new subscriber connection of ``publishers`` (rospy.Publisher; rospy
    internals, guarded; ``guarded`` remembers the connections seen): a send timeout of
    ``timeout`` s - the publishers write in the simulation's thread, so a subscriber that
    stops reading would stop the simulation once its socket buffers are full; with the
    timeout rospy drops that connection instead - and TCP_NODELAY, whatever the
    subscriber asked for."""
    for publisher in publishers:
        for connection in getattr(getattr(publisher, "impl", None), "connections", ()):
            if connection in guarded:
                continue
            guarded.add(connection)
            sock = getattr(connection, "socket", None)
            try:
                if sock is not None and sock.gettimeout() is None:
                    sock.settimeout(timeout)
                    # No Nagle: a small message (/clock, /odom, tf) goes out at once, instead of
                    # waiting up to the receiver's delayed ACK (40 ms, 0.5 s of sim time at 13x).
                    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError:   # closed meanwhile: rospy drops it
                pass
    if len(guarded) > 1000:   # forget connections that are gone
        live = {c for p in publishers for c in getattr(getattr(p, "impl", None), "connections", ())}
        guarded &= live


def read_params():
    """All private parameters: (SimulatorConfig, node settings)."""
    params = rospy.get_param("~", {})
    node = {key: params.pop(key, default) for key, default in NODE_PARAMS.items()}
    config = simulator_config_from_dict(params)
    return config, node


def main():
    answer_help("simulator", __doc__, parameters=[(key, value, "") for key, value in NODE_PARAMS.items()] + [
        ("...", "", "the simulation's own: config/simulator.yaml (every key commented), e.g. ~real_time_factor, "
                    "~odometry_level, ~laser/beams")], whole_doc=True)
    rospy.init_node("simulator")
    try:
        config, node = read_params()
        world, spawn = resolve_world(str(node["world"]), config.map_wall_height)
        for warning in world.warnings:
            rospy.logwarn(warning)
        spawn = list(spawn if spawn is not None else config.spawn)
        for index, key in enumerate(("spawn_x", "spawn_y", "spawn_yaw")):
            value = node[key]
            if value is not None and value != "":
                try:
                    spawn[index] = float(value)
                except (TypeError, ValueError):
                    raise ConfigError("parameter {!r} must be a number, got {}".format(
                        "~" + key, compact(value))) from None
                if not math.isfinite(spawn[index]):
                    raise ConfigError("parameter {!r} must be finite, got {}".format("~" + key, compact(value)))
        rate = node["joint_states_rate"]
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0 < rate < math.inf:
            raise ConfigError("parameter '~joint_states_rate' must be a positive number, got {}".format(
                compact(rate)))
        description_param = node["robot_description_param"]
        if not rospy.has_param(description_param):
            raise ConfigError("no robot description: parameter {!r} is not set (sim.launch sets it with "
                              "xacro from urdf/myrobot.xacro)".format(rospy.resolve_name(description_param)))
        urdf = rospy.get_param(description_param)
        sim = Simulation(world, urdf, config, spawn=tuple(spawn), geometry=read_drive_geometry(urdf))
    except (ConfigError, WorldError) as error:
        rospy.logfatal(str(error))
        sys.exit(2)
    for warning in sim.spawn_warnings:
        rospy.logwarn(warning)
    rospy.loginfo("simulating world {!r} ({} shapes), spawn ({}, {}, {}), laser {} rays at {} Hz{}, "
                  "real_time_factor {}".format(world.name, len(world.primitives), *(compact(v, 6) for v in spawn),
                                                config.laser.beams, compact(config.laser.rate),
                                                " (rolling)" if config.laser.rolling_scan else "",
                                                compact(config.real_time_factor) if config.real_time_factor else "max"))
    if sim.view is not None:
        rospy.loginfo(GUI_HELP)
    try:
        SimulatorNode(sim, str(node["odom_frame"]), str(node["world_frame"]), rate).spin()
    except rospy.ROSException:
        if not rospy.is_shutdown():  # publishing to a closed topic is how a shutdown ends the loop
            raise
    finally:
        if sim.command_timeouts:
            print("[simulator] the cmd_timeout watchdog stopped the robot {} time(s) since the start or last "
                  "reset".format(sim.command_timeouts), flush=True)
        sim.close()
