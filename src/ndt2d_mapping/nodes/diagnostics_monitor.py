"""The data_handle node's /diagnostics as another node sees them: the latest values
(key -> text) kept up to date by a subscriber, for the rostests and the benchmark."""
from __future__ import annotations

import threading
import time
from collections.abc import Mapping

import rospy
from diagnostic_msgs.msg import DiagnosticArray

STATUS_PREFIX = "data_handle"      # publishers.publish_diagnostics names its status "data_handle: NDT map"


class DiagnosticsMonitor(Mapping):
    """The latest data_handle status's values on ``topic`` (a read-only mapping), and how
    many messages came (``messages``)."""

    def __init__(self, topic: str = "/diagnostics"):
        self._lock = threading.Lock()
        self._values: dict = {}
        self._messages = 0
        self._subscriber = rospy.Subscriber(topic, DiagnosticArray, self._on_message, queue_size=10)

    def _on_message(self, msg) -> None:
        for status in msg.status:
            if status.name.startswith(STATUS_PREFIX):
                with self._lock:
                    self._values = {kv.key: kv.value for kv in status.values}
                    self._messages += 1

    def __getitem__(self, key):
        with self._lock:
            return self._values[key]

    def __iter__(self):
        with self._lock:
            return iter(list(self._values))

    def __len__(self) -> int:
        with self._lock:
            return len(self._values)

    @property
    def messages(self) -> int:
        with self._lock:
            return self._messages

    def snapshot(self):
        """(a copy of the values, the message count), taken together."""
        with self._lock:
            return dict(self._values), self._messages

    def wait_for(self, condition, timeout: float, what: str) -> dict:
        """The values once ``condition(values)`` holds; AssertionError naming ``what`` and the
        last values after ``timeout`` s."""
        deadline = time.time() + timeout
        while time.time() < deadline and not rospy.is_shutdown():
            values = dict(self)
            if values and condition(values):
                return values
            time.sleep(0.2)
        raise AssertionError("waited {} s for {}; diagnostics: {}".format(timeout, what, dict(self)))

    def settled(self, timeout: float = 10.0) -> dict:
        """The values of the second message from now (each is built when it is sent, at
        1 Hz: so from after whatever the caller just did reached the node)."""
        time.sleep(0.5)
        seen = self.messages
        deadline = time.time() + timeout
        while time.time() < deadline:
            values, count = self.snapshot()
            if count >= seen + 2:
                return values
            time.sleep(0.05)
        raise AssertionError("no /diagnostics for {:.0f} s".format(timeout))
