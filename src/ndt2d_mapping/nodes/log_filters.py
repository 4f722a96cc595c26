"""rospy's log of connections that are not ROS, throttled.

Anyone who can reach a node's TCPROS port (its topics' and services' one) can send it
bytes that are not a ROS handshake; rospy then logs a warning and, in the node's log
file, a full traceback for each connection (a port scanner, or a loop of ``nc``, fills
the log).  :func:`throttle_bad_connections` puts a filter on rospy's loggers that turns
them into one line every ``period`` seconds with the count so far and the last reason,
without the traceback.  No rospy import: the filter works on :mod:`logging` records.
"""
from __future__ import annotations

import logging
import threading
import time

from ..validation import printable

# How rospy (tcpros_base, tcpros_service) begins these messages.
BAD_CONNECTION_MESSAGES = ("Inbound TCP/IP connection failed", "Could not process inbound connection",
                           "incoming connection failed", "error deserializing incoming request",
                           "Failed to handle inbound connection")
# rospy's loggers: 'rosout' (logwarn, logerr: the console, /rosout and the log file) and
# 'rospy.internal' (rospyerr: the tracebacks, in the log file only).
ROSPY_LOGGERS = ("rosout", "rospy.internal")


def _is_bad_connection(text: str) -> bool:
    if text.startswith("["):      # "[/node/service] error deserializing incoming request: ..."
        return "error deserializing incoming request" in text.split("\n", 1)[0]
    return text.startswith(BAD_CONNECTION_MESSAGES)


class BadConnectionFilter(logging.Filter):
    """Passes one record about a bad inbound connection every ``period`` s, rewritten to
    one line (the count and the last reason), and drops the others and every traceback."""

    def __init__(self, period: float = 10.0, clock=time.monotonic):
        super().__init__()
        self.period = period
        self.clock = clock
        self.count = 0
        self._last = None
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:   # noqa: BLE001 - a record that does not format is not ours to judge
            return True
        if not _is_bad_connection(text):
            return True
        if record.name == "rospy.internal" or record.exc_info:
            return False           # the traceback twin of a line counted below
        with self._lock:
            self.count += 1
            now = self.clock()
            if self._last is not None and now - self._last < self.period:
                return False
            self._last = now
            count = self.count
        first = text.split("\n", 1)[0]
        record.msg = "refusing connections that are not ROS on this node's TCPROS port ({} so far; the last: {})".format(
            count, printable(first, 160))
        record.args = ()
        record.exc_info = record.exc_text = None
        record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


def throttle_bad_connections(period: float = 10.0) -> BadConnectionFilter:
    """Install one :class:`BadConnectionFilter` on rospy's loggers (after init_node);
    returns it (its ``count`` is the number of bad connections seen)."""
    shared = BadConnectionFilter(period)
    for name in ROSPY_LOGGERS:
        logger = logging.getLogger(name)
        for old in [f for f in logger.filters if isinstance(f, BadConnectionFilter)]:
            logger.removeFilter(old)
        logger.addFilter(shared)
    return shared
