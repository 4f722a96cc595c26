"""The route driver's timing (no ROS master): commands from pose stamps at a fixed
rate in the poses' own time, after a start delay."""
import math

import pytest

from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.route import PoseDrivenControl, RouteFollower


class Recorder:
    """A follower that records when it was asked and answers (t, 0)."""

    def __init__(self, done_after=math.inf):
        self.calls = []
        self.done_after = done_after
        self.done = False

    def command(self, t, pose):
        self.calls.append((t, tuple(pose)))
        self.done = len(self.calls) >= self.done_after
        return t, 0.0


def test_commands_follow_the_pose_stamps_at_the_rate_after_the_delay():
    follower = Recorder()
    control = PoseDrivenControl(follower, rate=20.0, start_delay=1.0)
    stamps = [10.0 + 0.02 * i for i in range(151)]            # 50 Hz poses for 3 s
    commands = [control.on_pose(t, (t, 0.0, 0.0)) for t in stamps]
    sent = [c for c in commands if c is not None]
    times = [t for t, _ in follower.calls]
    assert times[0] == pytest.approx(11.0)                     # 1 s after the first pose
    assert len(sent) == control.commands == 41                 # 11.0 to 13.0 s at 20 Hz, on the 0.05 s schedule
    assert all(0.04 - 1e-9 <= b - a <= 0.06 + 1e-9 for a, b in zip(times, times[1:]))
    assert [c[0] for c in sent] == times                       # each from its own pose's stamp
    assert follower.calls[5][1] == (times[5], 0.0, 0.0)


def test_a_late_pose_does_not_bring_a_burst_of_commands():
    follower = Recorder()
    control = PoseDrivenControl(follower, rate=20.0, start_delay=0.0)
    for t in (0.0, 0.02, 0.04, 0.06, 0.5, 0.52, 0.54, 0.56, 0.58):    # 0.44 s without poses
        control.on_pose(t, (0.0, 0.0, 0.0))
    assert [round(t, 2) for t, _ in follower.calls] == [0.0, 0.06, 0.5, 0.56]


def test_no_commands_once_the_follower_is_done_and_bad_parameters_are_named():
    follower = Recorder(done_after=2)
    control = PoseDrivenControl(follower, rate=10.0, start_delay=0.0)
    for i in range(20):
        control.on_pose(0.1 * i, (0.0, 0.0, 0.0))
    assert len(follower.calls) == 2 and control.done
    with pytest.raises(ConfigError, match="rate"):
        PoseDrivenControl(follower, rate=0.0)
    with pytest.raises(ConfigError, match="start_delay"):
        PoseDrivenControl(follower, start_delay=-1.0)


def test_the_route_follower_reports_its_progress():
    follower = RouteFollower([[0.0, 0.0], [1.0, 0.0]])
    assert follower.progress == 0.0
    follower.command(0.0, (0.0, 0.0, 0.0))                    # at the first waypoint already
    assert follower.progress == pytest.approx(0.5)
