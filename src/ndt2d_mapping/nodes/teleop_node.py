"""``teleop_keyboard`` node: drive the robot from the keyboard (teleop_twist_keyboard keys).

Publishes ``geometry_msgs/Twist`` on ``cmd_vel`` (relative: /cmd_vel unless remapped).

Private parameters (all finite and >= 0, else the node logs an error and exits 1):

* ``~speed`` (m/s, 0.5) and ``~turn`` (rad/s, 1.0): initial linear and angular speed.
* ``~repeat_rate`` (Hz, 10.0): re-publish the current command this often while no key
  arrives; 0 publishes on key presses only.  teleop_twist_keyboard defaults to 0, but
  our simulator (like a real base's watchdog) stops the robot 0.5 s after the last
  command, so a single key press would only move it for half a second.
* ``~key_timeout`` (s, 0.0): stop (publish zero) when no key came for this long;
  0 = never (as in teleop_twist_keyboard: the robot keeps the last command until
  another key is pressed).

Timeouts use the wall clock, not ROS time: they are about a person at the keyboard.
Stdin need not be a TTY: keys are then read from the pipe or file as they come, and
end of input stops the node (zero command, exit 0).
"""
from __future__ import annotations

import functools
import os
import sys
import time

import rospy
from geometry_msgs.msg import Twist

from ..errors import ConfigError
from ..teleop import KeyboardTeleop, check_non_negative, raw_terminal, read_key, run
from .cli import answer_help

PARAM_DEFAULTS = (("~speed", 0.5), ("~turn", 1.0), ("~repeat_rate", 10.0), ("~key_timeout", 0.0))


def main() -> None:
    answer_help("teleop_keyboard", __doc__, whole_doc=True)
    rospy.init_node("teleop_keyboard")
    try:
        speed, turn, repeat_rate, key_timeout = (
            check_non_negative(rospy.resolve_name(name), rospy.get_param(name, default))
            for name, default in PARAM_DEFAULTS)
    except ConfigError as error:
        rospy.logerr(str(error))
        sys.exit(1)
    publisher = rospy.Publisher("cmd_vel", Twist, queue_size=1)

    def publish(linear: float, angular: float) -> None:
        twist = Twist()
        twist.linear.x = linear
        twist.angular.z = angular
        publisher.publish(twist)

    stdin_fd = sys.stdin.fileno()
    if not os.isatty(stdin_fd):
        rospy.logwarn("stdin is not a terminal: reading keys from the stream as they come")
    try:
        with raw_terminal(stdin_fd):
            run(publish, functools.partial(read_key, stdin_fd), KeyboardTeleop(speed, turn),
                now=time.monotonic, should_stop=rospy.is_shutdown,
                repeat_rate=repeat_rate, key_timeout=key_timeout, stream=sys.stdout)
    except EOFError:
        rospy.loginfo("end of keyboard input: stopped")
    except KeyboardInterrupt:  # SIGINT (roslaunch, rosnode kill): run() has sent zero, but
        pass  # rospy drops it once shut down; the simulator stops after 0.5 s anyway
