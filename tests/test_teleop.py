"""Unit tests of the keyboard teleop core: no ROS master and no real terminal needed."""
from __future__ import annotations

import io
import math
import os
import pty
import termios

import pytest

from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.teleop import (HELP_TEXT, KeyboardTeleop, check_non_negative, print_help,
                                  raw_terminal, read_key, run)

SPEED, TURN = 0.5, 1.0


class FakeKeyboard:
    """A scripted keyboard on a fake clock: ``keys`` is a list of (arrival time s, key).

    ``read_key(timeout)`` advances the clock to the next key's arrival if it comes within
    ``timeout`` (None = wait for it), else by ``timeout`` and returns ''.  Once the script
    is used up and the clock has reached ``end_time`` it raises ``error`` (default: Ctrl-C
    is typed, i.e. returns '\\x03').  It fails the test instead of spinning forever.
    """

    def __init__(self, keys, end_time=None, error=None):
        self.keys = list(keys)
        self.time = 0.0
        self.end_time = end_time
        self.error = error
        self.timeouts = []

    def now(self):
        return self.time

    def read_key(self, timeout):
        self.timeouts.append(timeout)
        if len(self.timeouts) > 10000:
            raise AssertionError("loop does not make progress")
        if self.keys:
            arrival, key = self.keys[0]
            if timeout is None or arrival <= self.time + timeout:
                self.keys.pop(0)
                self.time = max(self.time, arrival)
                return key
        elif self.end_time is None or self.time >= self.end_time:
            if self.error is not None:
                raise self.error
            return "\x03"
        if timeout is None:
            raise AssertionError("would wait forever")
        self.time += timeout
        return ""


def drive(keys, end_time=None, error=None, teleop=None, **run_kwargs):
    """Run the loop on a FakeKeyboard; returns [(time s, linear, angular)] published."""
    keyboard = FakeKeyboard(keys, end_time, error)
    published = []
    run(lambda linear, angular: published.append((keyboard.time, linear, angular)),
        keyboard.read_key, teleop or KeyboardTeleop(SPEED, TURN), now=keyboard.now,
        stream=io.StringIO(), **run_kwargs)
    return published


# --- key bindings -------------------------------------------------------------------

@pytest.mark.parametrize("key, linear, angular", [
    ("i", 0.5, 0.0), ("o", 0.5, -1.0), ("j", 0.0, 1.0), ("l", 0.0, -1.0),
    ("u", 0.5, 1.0), (",", -0.5, 0.0), (".", -0.5, 1.0), ("m", -0.5, -1.0),
])
def test_move_keys_give_teleop_twist_keyboard_commands(key, linear, angular):
    result = KeyboardTeleop(speed=0.5, turn=1.0).handle_key(key)
    assert (result.linear, result.angular) == (linear, angular)
    assert not result.quit and not result.show_status


def test_move_keys_scale_with_given_speed_and_turn():
    teleop = KeyboardTeleop(speed=0.2, turn=0.75)
    result = teleop.handle_key("m")
    assert (result.linear, result.angular) == (-0.2, -0.75)
    assert teleop.command == (-0.2, -0.75)


@pytest.mark.parametrize("key", ["k", "a", " ", "I", "t", "\r", "\x1b"])
def test_other_keys_stop(key):
    teleop = KeyboardTeleop(SPEED, TURN)
    teleop.handle_key("u")
    result = teleop.handle_key(key)
    assert (result.linear, result.angular) == (0.0, 0.0)
    assert not teleop.is_moving and not result.quit


def test_ctrl_c_stops_and_quits():
    teleop = KeyboardTeleop(SPEED, TURN)
    teleop.handle_key("i")
    result = teleop.handle_key("\x03")
    assert result.quit and (result.linear, result.angular) == (0.0, 0.0)


# --- speed keys ---------------------------------------------------------------------

@pytest.mark.parametrize("key, speed, turn", [
    ("q", 0.55, 1.1), ("z", 0.45, 0.9), ("w", 0.55, 1.0),
    ("x", 0.45, 1.0), ("e", 0.5, 1.1), ("c", 0.5, 0.9),
])
def test_speed_keys_scale_speed_and_turn(key, speed, turn):
    teleop = KeyboardTeleop(speed=0.5, turn=1.0)
    result = teleop.handle_key(key)
    assert teleop.speed == pytest.approx(speed, abs=1e-12)
    assert teleop.turn == pytest.approx(turn, abs=1e-12)
    assert result.show_status and (result.linear, result.angular) == (0.0, 0.0)


def test_speed_keys_multiply_exactly_like_teleop_twist_keyboard():
    teleop = KeyboardTeleop(speed=0.5, turn=1.0)
    for key in "qqwz":
        teleop.handle_key(key)
    assert teleop.speed == 0.5 * 1.1 * 1.1 * 1.1 * 0.9  # same float operations, same result
    assert teleop.turn == 1.0 * 1.1 * 1.1 * 1 * 0.9
    assert teleop.speed == pytest.approx(0.59895, abs=1e-12)
    assert teleop.turn == pytest.approx(1.089, abs=1e-12)


def test_speed_key_keeps_direction_and_rescales_command():
    teleop = KeyboardTeleop(SPEED, TURN)
    teleop.handle_key("u")
    result = teleop.handle_key("q")
    assert result.linear == pytest.approx(0.55) and result.angular == pytest.approx(1.1)


def test_speed_limits_cap_and_report():
    teleop = KeyboardTeleop(speed=0.5, turn=1.0, max_speed=0.6, max_turn=1.05)
    teleop.handle_key("q")
    teleop.handle_key("q")
    assert (teleop.speed, teleop.turn) == (0.6, 1.05)
    assert teleop.status_lines() == ["Linear speed limit reached!", "Angular speed limit reached!",
                                     "currently:\tspeed 0.6\tturn 1.05 "]


def test_help_is_shown_every_15th_speed_change():
    teleop = KeyboardTeleop(SPEED, TURN)
    shown = [teleop.handle_key("e" if n % 2 else "c").show_help for n in range(30)]
    assert [n for n, show in enumerate(shown) if show] == [14, 29]


def test_status_line_and_help_text():
    teleop = KeyboardTeleop(SPEED, TURN)
    teleop.handle_key("q")
    assert teleop.status_lines() == ["currently:\tspeed 0.55\tturn 1.1 "]
    stream = io.StringIO()
    print_help(stream)
    assert "   u    i    o\n   j    k    l\n   m    ,    .\n" in stream.getvalue()
    assert "CTRL-C to quit" in HELP_TEXT


@pytest.mark.parametrize("value", [-0.1, float("nan"), float("inf"), "fast", True, None])
def test_invalid_parameters_are_rejected_by_name(value):
    with pytest.raises(ConfigError, match="~speed"):
        check_non_negative("~speed", value)


def test_valid_parameters_become_floats():
    assert check_non_negative("~key_timeout", 0) == 0.0
    assert check_non_negative("~turn", 2) == 2.0


# --- the loop -----------------------------------------------------------------------

def test_loop_publishes_each_key_and_zero_on_quit():
    published = drive([(1.0, "i"), (2.0, "q"), (3.0, "j"), (4.0, "\x03")])
    assert [(t, lin, ang) for t, lin, ang in published] == [
        (0.0, 0.0, 0.0), (1.0, 0.5, 0.0), (2.0, pytest.approx(0.55), 0.0),
        (3.0, 0.0, pytest.approx(1.1)), (4.0, 0.0, 0.0)]


def test_key_timeout_stops_after_timeout():
    published = drive([(1.0, "i"), (1.3, "i"), (5.0, "\x03")], key_timeout=0.5, poll_period=None)
    assert published == [(0.0, 0.0, 0.0), (1.0, 0.5, 0.0), (1.3, 0.5, 0.0),
                         (pytest.approx(1.8), 0.0, 0.0), (5.0, 0.0, 0.0)]


def test_key_timeout_not_published_again_while_stopped():
    published = drive([(1.0, "l")], end_time=10.0, key_timeout=0.5)
    stops_while_idle = [p for p in published if 1.0 < p[0] < 10.0]
    assert stops_while_idle == [(pytest.approx(1.5), 0.0, 0.0)]


def test_zero_key_timeout_keeps_moving():
    published = drive([(1.0, "i")], end_time=10.0, key_timeout=0.0)
    assert published[:2] == [(0.0, 0.0, 0.0), (1.0, 0.5, 0.0)]
    assert len(published) == 3 and published[2][0] >= 10.0 and published[2][1:] == (0.0, 0.0)


def test_repeat_rate_republishes_current_command():
    published = drive([(1.0, "u")], end_time=2.0, repeat_rate=4.0, poll_period=None)
    times = [t for t, _, _ in published]
    assert times == pytest.approx([0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.0])
    assert [cmd for t, *cmd in published[4:-1]] == [[0.5, 1.0]] * 5
    assert published[-1] == (2.0, 0.0, 0.0)


def test_repeat_rate_with_key_timeout_repeats_the_stop():
    published = drive([(1.0, "i")], end_time=2.0, repeat_rate=10.0, key_timeout=0.5)
    moving = [t for t, lin, _ in published if lin == 0.5]
    assert moving == pytest.approx([1.0, 1.1, 1.2, 1.3, 1.4])
    assert all(lin == 0.0 for t, lin, _ in published if t >= 1.45)


@pytest.mark.parametrize("error", [OSError("terminal gone"), KeyboardInterrupt()])
def test_zero_published_when_reader_raises(error):
    keyboard = FakeKeyboard([(1.0, "i")], error=error)
    published = []
    with pytest.raises(type(error)):
        run(lambda lin, ang: published.append((lin, ang)), keyboard.read_key,
            KeyboardTeleop(SPEED, TURN), now=keyboard.now, stream=io.StringIO())
    assert published == [(0.0, 0.0), (0.5, 0.0), (0.0, 0.0)]


def test_should_stop_ends_loop_with_zero_and_polls():
    keyboard = FakeKeyboard([(0.5, "i")], end_time=math.inf)
    published = []
    run(lambda lin, ang: published.append((lin, ang)), keyboard.read_key,
        KeyboardTeleop(SPEED, TURN), now=keyboard.now, should_stop=lambda: keyboard.time >= 3.0,
        stream=io.StringIO(), poll_period=0.1)
    assert published == [(0.0, 0.0), (0.5, 0.0), (0.0, 0.0)]
    assert max(keyboard.timeouts) == pytest.approx(0.1)
    assert keyboard.time == pytest.approx(3.0)


def test_loop_prints_help_status_and_help_again():
    keyboard = FakeKeyboard([(1.0 + n, "w") for n in range(15)])
    stream = io.StringIO()
    run(lambda lin, ang: None, keyboard.read_key, KeyboardTeleop(SPEED, TURN), now=keyboard.now,
        stream=stream)
    text = stream.getvalue()
    assert text.count("Moving around:") == 2
    assert text.count("currently:") == 16
    assert text.startswith(HELP_TEXT)


# --- terminal -----------------------------------------------------------------------

@pytest.fixture
def pty_pair():
    master, slave = pty.openpty()
    yield master, slave
    os.close(master)
    os.close(slave)


def test_raw_terminal_sets_raw_input_and_restores(pty_pair):
    master, slave = pty_pair
    before = termios.tcgetattr(slave)
    with raw_terminal(slave):
        inside = termios.tcgetattr(slave)
        assert inside[3] & (termios.ICANON | termios.ECHO | termios.ISIG) == 0
        assert inside[1] & termios.OPOST  # output still processed
        os.write(master, b"i")
        assert read_key(slave, 1.0) == "i"  # no Enter needed
        os.write(master, b"\x03")
        assert read_key(slave, 1.0) == "\x03"  # Ctrl-C is a key, not SIGINT
        assert read_key(slave, 0.01) == ""
    assert termios.tcgetattr(slave) == before
    assert before[3] & termios.ICANON


def test_raw_terminal_restores_after_exception(pty_pair):
    _, slave = pty_pair
    before = termios.tcgetattr(slave)
    with pytest.raises(RuntimeError):
        with raw_terminal(slave):
            assert termios.tcgetattr(slave) != before
            raise RuntimeError("boom")
    assert termios.tcgetattr(slave) == before


def test_read_key_from_pipe_and_eof():
    read_end, write_end = os.pipe()
    try:
        with raw_terminal(read_end):  # not a TTY: left alone
            assert read_key(read_end, 0.01) == ""
            os.write(write_end, b"ik")
            assert [read_key(read_end, 0.1), read_key(read_end, 0.1)] == ["i", "k"]
            os.close(write_end)
            write_end = None
            with pytest.raises(EOFError):
                read_key(read_end, 0.1)
    finally:
        os.close(read_end)
        if write_end is not None:
            os.close(write_end)
