"""Keyboard teleoperation, a re-implementation of ROS 1 ``teleop_twist_keyboard``.

Plain Python with no ROS in it: the node in ``nodes/teleop_node.py`` wires it up to rospy.
It has the same keys, speed scaling and ``repeat_rate``/``key_timeout`` behaviour as
``teleop_twist_keyboard``, minus the holonomic (shift) and ``t``/``b`` (z) keys, which
mean nothing to a differential-drive robot (they act as "any other key": stop).

* :class:`KeyboardTeleop` turns keys into ``(linear m/s, angular rad/s)`` commands.
* :func:`run` is the loop.  The clock, key reader and publisher are passed in, so tests
  need neither ROS nor a terminal.
* :func:`raw_terminal` and :func:`read_key` do the terminal side.  A stdin that is not a
  TTY (a pipe or file) also works: keys are read from the stream one byte at a time
  and end of input raises ``EOFError``, so ``printf 'iiik' | teleop_keyboard`` drives
  a script.
"""
from __future__ import annotations

import math
import os
import select
import sys
import termios
import time
from contextlib import contextmanager
from typing import Callable, Iterator, List, Mapping, NamedTuple, Optional, TextIO, Tuple

from .errors import ConfigError

HELP_TEXT = """
Reading from the keyboard and Publishing to Twist!
---------------------------
Moving around:
   u    i    o
   j    k    l
   m    ,    .

anything else : stop

q/z : increase/decrease max speeds by 10%
w/x : increase/decrease only linear speed by 10%
e/c : increase/decrease only angular speed by 10%

CTRL-C to quit
"""

# key -> (linear x factor, angular z factor), as teleop_twist_keyboard's moveBindings.
MOVE_BINDINGS = {
    "i": (1, 0),
    "o": (1, -1),
    "j": (0, 1),
    "l": (0, -1),
    "u": (1, 1),
    ",": (-1, 0),
    ".": (-1, 1),
    "m": (-1, -1),
}

# key -> (speed multiplier, turn multiplier), as teleop_twist_keyboard's speedBindings.
SPEED_BINDINGS = {
    "q": (1.1, 1.1),
    "z": (0.9, 0.9),
    "w": (1.1, 1),
    "x": (0.9, 1),
    "e": (1, 1.1),
    "c": (1, 0.9),
}

QUIT_KEY = "\x03"  # Ctrl-C: the terminal is in raw mode, so it arrives as a character
SPEED_CHANGES_PER_HELP = 15  # teleop_twist_keyboard reprints the help every 15 changes


def check_non_negative(name: str, value: object) -> float:
    """``value`` as a float if it is a finite number >= 0, else ConfigError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError("parameter {} must be a number, got {!r}".format(name, value))
    if not math.isfinite(value) or value < 0:
        raise ConfigError("parameter {} must be finite and >= 0, got {!r}".format(name, value))
    return float(value)


class KeyResult(NamedTuple):
    """What one key press asks for: the command to publish (m/s, rad/s) and what to print."""

    linear: float
    angular: float
    show_status: bool  # speed or turn changed: print status_lines()
    show_help: bool  # every 15th speed change: reprint the help
    quit: bool


class KeyboardTeleop:
    """Speed, turn and the current direction of travel of the keyboard teleop.

    The command is ``(x * speed, th * turn)``: ``x`` and ``th`` are the direction factors
    (-1, 0 or 1) of the last movement key, ``speed`` is in m/s and ``turn`` in rad/s.
    ``max_speed``/``max_turn`` (m/s, rad/s; None = no limit) cap the speed keys.
    The key tables default to teleop_twist_keyboard's (MOVE_BINDINGS, SPEED_BINDINGS).
    """

    def __init__(self, speed: float = 0.5, turn: float = 1.0,
                 max_speed: Optional[float] = None, max_turn: Optional[float] = None,
                 move_bindings: Mapping[str, Tuple[int, int]] = MOVE_BINDINGS,
                 speed_bindings: Mapping[str, Tuple[float, float]] = SPEED_BINDINGS) -> None:
        self.speed = float(speed)
        self.turn = float(turn)
        self.max_speed = max_speed
        self.max_turn = max_turn
        self.move_bindings = dict(move_bindings)
        self.speed_bindings = dict(speed_bindings)
        self.x = 0
        self.th = 0
        self._speed_changes = 0  # teleop_twist_keyboard's `status`, counts modulo 15

    @property
    def command(self) -> Tuple[float, float]:
        """Current command: (linear x in m/s, angular z in rad/s)."""
        return (self.x * self.speed, self.th * self.turn)

    @property
    def is_moving(self) -> bool:
        return self.x != 0 or self.th != 0

    def stop(self) -> Tuple[float, float]:
        """Clear the direction of travel; returns the (zero) command."""
        self.x, self.th = 0, 0
        return self.command

    def handle_key(self, key: str) -> KeyResult:
        """Apply one key as teleop_twist_keyboard does and return what to publish and print."""
        show_status = show_help = False
        if key in self.move_bindings:
            self.x, self.th = self.move_bindings[key]
        elif key in self.speed_bindings:
            speed_factor, turn_factor = self.speed_bindings[key]
            self.speed = _capped(self.speed * speed_factor, self.max_speed)
            self.turn = _capped(self.turn * turn_factor, self.max_turn)
            show_status = True
            show_help = self._speed_changes == SPEED_CHANGES_PER_HELP - 1
            self._speed_changes = (self._speed_changes + 1) % SPEED_CHANGES_PER_HELP
        else:
            self.stop()
        linear, angular = self.command
        return KeyResult(linear, angular, show_status, show_help, key == QUIT_KEY)

    def status_lines(self) -> List[str]:
        """The status teleop_twist_keyboard prints after a speed change (speed m/s, turn rad/s)."""
        lines = []
        if self.max_speed is not None and self.speed == self.max_speed:
            lines.append("Linear speed limit reached!")
        if self.max_turn is not None and self.turn == self.max_turn:
            lines.append("Angular speed limit reached!")
        lines.append("currently:\tspeed {}\tturn {} ".format(self.speed, self.turn))
        return lines


def _capped(value: float, limit: Optional[float]) -> float:
    return value if limit is None else min(limit, value)


def print_help(stream: TextIO = sys.stdout) -> None:
    """Print the key grid to ``stream``."""
    stream.write(HELP_TEXT + "\n")
    stream.flush()


def run(publish: Callable[[float, float], None],
        read_key: Callable[[Optional[float]], str],
        teleop: KeyboardTeleop,
        now: Callable[[], float] = time.monotonic,
        should_stop: Callable[[], bool] = lambda: False,
        repeat_rate: float = 0.0,
        key_timeout: float = 0.0,
        stream: TextIO = sys.stdout,
        poll_period: Optional[float] = 0.1) -> None:
    """Read keys and publish commands until Ctrl-C, ``should_stop()`` or an exception.

    ``publish(linear m/s, angular rad/s)`` sends a command; ``read_key(timeout s or None)``
    returns one key or '' on timeout; ``now()`` is a clock in seconds.  A command is
    published at start (zero), on every key, and, while no key arrives:

    * ``repeat_rate`` (Hz, 0 = never): the current command again every 1/repeat_rate s;
    * ``key_timeout`` (s, 0 = never): a zero command once the robot has moved and no key
      came for key_timeout s.

    ``poll_period`` (s, None = no limit) caps each wait so that ``should_stop`` is seen.
    A zero command is always published on the way out; exceptions propagate.
    """
    repeat_period = 1.0 / repeat_rate if repeat_rate > 0 else None
    print_help(stream)
    _print_lines(stream, teleop.status_lines())
    try:
        publish(*teleop.command)
        last_key_time = last_publish_time = now()
        while not should_stop():
            deadlines = []
            if repeat_period is not None:
                deadlines.append(last_publish_time + repeat_period)
            if key_timeout > 0 and teleop.is_moving:
                deadlines.append(last_key_time + key_timeout)
            wait = max(0.0, min(deadlines) - now()) if deadlines else None
            if poll_period is not None:
                wait = poll_period if wait is None else min(wait, poll_period)
            key = read_key(wait)
            current_time = now()
            if key:
                last_key_time = current_time
                result = teleop.handle_key(key)
                if result.quit:
                    break
                publish(result.linear, result.angular)
                last_publish_time = current_time
                if result.show_status:
                    _print_lines(stream, teleop.status_lines())
                if result.show_help:
                    print_help(stream)
            elif key_timeout > 0 and teleop.is_moving and current_time >= last_key_time + key_timeout:
                publish(*teleop.stop())
                last_publish_time = current_time
            elif repeat_period is not None and current_time >= last_publish_time + repeat_period:
                publish(*teleop.command)
                last_publish_time = current_time
    finally:
        publish(0.0, 0.0)


def _print_lines(stream: TextIO, lines: List[str]) -> None:
    stream.write("".join(line + "\n" for line in lines))
    stream.flush()


@contextmanager
def raw_terminal(fd: int) -> Iterator[None]:
    """Put terminal ``fd`` in raw input mode; always restore its settings on exit.

    Raw input: no line buffering, no echo, no signal keys (Ctrl-C arrives as '\\x03'),
    no flow control or CR->NL mapping.  Output processing stays on, so ``print`` still
    starts new lines at the left margin.  A non-TTY ``fd`` (pipe, file) is left alone.
    """
    if not os.isatty(fd):
        yield
        return
    saved = termios.tcgetattr(fd)
    mode = termios.tcgetattr(fd)
    mode[0] &= ~(termios.BRKINT | termios.ICRNL | termios.INPCK | termios.ISTRIP | termios.IXON)
    mode[3] &= ~(termios.ECHO | termios.ICANON | termios.IEXTEN | termios.ISIG)
    mode[6][termios.VMIN] = 1
    mode[6][termios.VTIME] = 0
    try:
        termios.tcsetattr(fd, termios.TCSADRAIN, mode)
        yield
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def read_key(fd: int, timeout: Optional[float]) -> str:
    """One character from ``fd``, or '' if none arrives within ``timeout`` s (None = wait).

    Reads the file descriptor directly (no Python buffering, which would hide pending
    keys from ``select``), one byte per call; a non-ASCII byte comes back as U+FFFD,
    i.e. "any other key".  Works on a TTY (in :func:`raw_terminal`) and on a pipe or
    file; raises ``EOFError`` at end of input.
    """
    readable, _, _ = select.select([fd], [], [], timeout)
    if not readable:
        return ""
    data = os.read(fd, 1)
    if not data:
        raise EOFError("end of keyboard input")
    return data.decode("ascii", errors="replace")
