"""/tf and /tf_static into a tf2 buffer, each transform checked first.

``tf2_ros.TransformListener`` hands every transform to tf2, whose C++ code logs an
error for each one it refuses (NaN, an empty or self-referencing frame id, an
unnormalised quaternion): anyone on the network can flood the log that way.  tf2 also
keeps a cache per frame (a flood of new frame names grows it without bound) and prunes
a frame's cache relative to its newest transform (one stamped far in the future wipes
the real ones).  This listener applies
:func:`~ndt2d_mapping.nodes.conversions.checked_transform`, refuses frames beyond
MAX_TF_FRAMES and /tf transforms stamped more than MAX_TF_AHEAD s ahead of the clock,
and counts what it drops, with one throttled warning.
"""
from __future__ import annotations

import threading

import rospy
from tf2_msgs.msg import TFMessage

from ..errors import InputRejected
from ..reasons import Reason
from ..validation import MAX_TF_AHEAD, MAX_TF_FRAMES
from . import conversions


class CheckedTransformListener:
    """Subscribes /tf and /tf_static and forwards the valid transforms to ``buffer``."""

    def __init__(self, buffer, max_per_message: int = 1000, max_frames: int = MAX_TF_FRAMES,
                 max_ahead: float = MAX_TF_AHEAD):
        self.buffer = buffer
        self.max_per_message = max_per_message
        self.max_frames = max_frames
        self.max_ahead = max_ahead
        self.frames = set()
        self.rejected = 0
        self.clock_jumps = 0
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
                self.clock_jumps += 1
                rospy.logwarn_throttle(5.0, "the clock jumped back {:.3f} s: clearing the tf buffer ({} times so "
                                            "far)".format((self._last_update - now).to_sec(), self.clock_jumps))
                self.buffer.clear()
            self._last_update = now

    def _on_tf(self, msg: TFMessage, static: bool):
        self._check_for_reset()
        who = msg._connection_header.get("callerid", "default_authority") if msg._connection_header else "unknown"
        now = rospy.Time.now().to_sec()
        for item in msg.transforms[:self.max_per_message]:
            try:
                transform = conversions.checked_transform(item)
                if not static and now > 0 and transform.header.stamp.to_sec() > now + self.max_ahead:
                    raise InputRejected(Reason.BAD_TIME, "a transform {} -> {} stamped {:.0f} s ahead of the clock".format(
                        transform.header.frame_id, transform.child_frame_id, transform.header.stamp.to_sec() - now))
                new = {transform.header.frame_id, transform.child_frame_id} - self.frames
                if new:
                    if len(self.frames) + len(new) > self.max_frames:
                        raise InputRejected(Reason.BAD_FRAME_ID, "more than {} tf frames".format(self.max_frames))
                    self.frames |= new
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
