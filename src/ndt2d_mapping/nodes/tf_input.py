"""/tf and /tf_static into a tf2 buffer, each transform checked first.

``tf2_ros.TransformListener`` hands every transform to tf2, whose C++ code logs an
error for each one it refuses (NaN, an empty or self-referencing frame id, an
unnormalised quaternion): anyone on the network can flood the log that way.  This
listener applies :func:`~ndt2d_mapping.nodes.conversions.checked_transform` and counts
what it drops, with one throttled warning.
"""
from __future__ import annotations

import threading

import rospy
from tf2_msgs.msg import TFMessage

from ..errors import InputRejected
from . import conversions


class CheckedTransformListener:
    """Subscribes /tf and /tf_static and forwards the valid transforms to ``buffer``."""

    def __init__(self, buffer, max_per_message: int = 1000):
        self.buffer = buffer
        self.max_per_message = max_per_message
        self.rejected = 0
        self._lock = threading.Lock()
        self._last_update = rospy.Time.now()
        # (queue_size None as tf2_ros's listener: the callback is quick and no transform is lost)
        self._subscribers = [
            rospy.Subscriber("/tf", TFMessage, self._on_tf, callback_args=False, queue_size=None),
            rospy.Subscriber("/tf_static", TFMessage, self._on_tf, callback_args=True, queue_size=None),
        ]

    def _check_for_reset(self):
        """As tf2_ros: the clock went back (a bag replayed again): forget the old transforms."""
        with self._lock:
            now = rospy.Time.now()
            if now < self._last_update:
                rospy.logwarn("the clock jumped back {:.3f} s: clearing the tf buffer".format(
                    (self._last_update - now).to_sec()))
                self.buffer.clear()
            self._last_update = now

    def _on_tf(self, msg: TFMessage, static: bool):
        self._check_for_reset()
        who = msg._connection_header.get("callerid", "default_authority") if msg._connection_header else "unknown"
        for item in msg.transforms[:self.max_per_message]:
            try:
                transform = conversions.checked_transform(item)
            except InputRejected as rejected:
                with self._lock:
                    self.rejected += 1
                rospy.logwarn_throttle(10.0, "ignoring transforms from {}: {} ({} so far)".format(
                    who, rejected, self.rejected))
                continue
            if static:
                self.buffer.set_transform_static(transform, who)
            else:
                self.buffer.set_transform(transform, who)
