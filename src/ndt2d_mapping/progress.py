"""A small progress bar for long work (stderr; plain lines when not a terminal)."""
from __future__ import annotations

import sys
import time
from typing import Optional


class Progress:
    """``Progress("building", total)``; call :meth:`update` with the count done so far."""

    def __init__(self, label: str, total: Optional[float] = None, stream=None, unit: str = "", every: float = 0.2):
        self.label = label
        self.total = total
        self.stream = stream or sys.stderr
        self.unit = unit
        self.every = every
        self.started = time.monotonic()
        self._last = 0.0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._line_every = 5.0  # s between lines when not a terminal

    def update(self, done: float, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last < (self.every if self._tty else self._line_every):
            return
        self._last = now
        elapsed = now - self.started
        rate = done / elapsed if elapsed > 0 else 0.0
        if self.total:
            share = min(1.0, done / self.total)
            bar = "#" * int(30 * share) + "-" * (30 - int(30 * share))
            eta = (self.total - done) / rate if rate > 0 else 0.0
            text = "{} [{}] {:5.1f}% {:,.0f}/{:,.0f}{} {:,.0f}{}/s eta {:.0f}s".format(
                self.label, bar, 100 * share, done, self.total, self.unit, rate, self.unit, eta)
        else:
            text = "{} {:,.0f}{} {:,.0f}{}/s".format(self.label, done, self.unit, rate, self.unit)
        if self._tty:
            self.stream.write("\r" + text + "\x1b[K")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self, done: Optional[float] = None) -> None:
        if done is not None:
            self.update(done, force=True)
        if self._tty:
            self.stream.write("\n")
            self.stream.flush()
