"""Feedback on long and failing work: ``evaluate_map MAP`` alone prints the map's own
facts, ``run_experiments`` says how long it has left, and the mapper's warning when it
drops scans says how many, why and what to do.  No ROS master needed."""
import json
import math
import threading
import time
import types

import numpy as np
import pytest

from ndt2d_mapping.commands import evaluate_map
from ndt2d_mapping.commands.run_experiments import Eta
from ndt2d_mapping.laser_poses import FixedSource
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.scan import ScanData
from ndt2d_mapping.session import Session


def room_session(preset="known_poses", scans=6):
    angles = -math.pi + np.arange(360) * (2 * math.pi / 360)
    session = Session(load_preset(preset), "map")
    for k in range(scans):
        x = 0.1 * k
        c, s = np.cos(angles), np.sin(angles)
        with np.errstate(divide="ignore"):
            tx = np.where(c > 0, (3.0 - x) / c, np.where(c < 0, (-3.0 - x) / c, np.inf))
            ty = np.where(s > 0, 2.0 / s, np.where(s < 0, -2.0 / s, np.inf))
        session.process(ScanData(1.0 + 0.1 * k, np.minimum(tx, ty), angles[0], angles[-1], angles[1] - angles[0],
                                 range_min=0.1, range_max=30.0, frame_id="laser"), FixedSource((x, 0.0, 0.0)))
    return session


def test_evaluate_map_alone_prints_the_maps_facts(tmp_path, capsys):
    session = room_session()
    path = str(tmp_path / "room.yaml")
    session.save(path, png=False, occupancy=False)
    assert evaluate_map.main([path]) == 0
    out = capsys.readouterr().out
    assert "no --world" in out
    for text in ("cells      {:,}".format(len(session.grid)), "frame      map", "preset     known_poses",
                 "keyframes  none", "extent     6.", "created    20", "scans      6 used of 6 received"):
        assert text in out, out
    assert evaluate_map.main([path, "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["cells"] == len(session.grid) and facts["keyframes"] is None and facts["frame"] == "map"
    assert facts["extent_m"][0] == pytest.approx(6.0, abs=0.4) and facts["extent_m"][1] == pytest.approx(4.0, abs=0.4)
    assert facts["file_bytes"] > 0 and facts["statistics"]["scans_used"] == 6


def test_evaluate_map_alone_counts_a_slam_maps_keyframes(tmp_path, capsys):
    pytest.importorskip("gtsam")
    session = room_session("default", 12)
    path = str(tmp_path / "slam.yaml")
    session.save(path, png=False, occupancy=False)
    assert evaluate_map.main([path, "--json"]) == 0
    facts = json.loads(capsys.readouterr().out)
    assert facts["keyframes"] == len(session.keyframe_scans()[0]) >= 2 and facts["loop_closures"] == 0


def test_evaluate_map_of_a_missing_map_is_an_error(tmp_path, capsys):
    assert evaluate_map.main([str(tmp_path / "none.yaml")]) == 2
    assert "error" in capsys.readouterr().err


def test_eta_from_weighted_jobs():
    eta = Eta([1.0, 3.0])
    time.sleep(0.2)
    first = eta.step(0)              # a quarter of the work in 0.2 s: about 0.6 s left
    assert "elapsed, about" in first and "left (eta " in first
    assert eta.step(1).endswith("done")


def test_the_dropped_scans_warning_says_how_many_why_and_what_to_do():
    pytest.importorskip("rospy")
    from ndt2d_mapping.nodes.data_handle_node import Robot

    session = room_session()
    laser = types.SimpleNamespace(dropped=120, received=1000, capacity=50, rate=lambda: 40.0)
    robot = types.SimpleNamespace(laser=laser, lock=threading.Lock(), session=session, config=session.settings)
    text = Robot.dropped_warning(robot)
    assert "120 of 1,000 scans dropped" in text and "12.0 %" in text and "queue holds 50" in text
    assert "one arrives every 25 ms (40.0 Hz)" in text and "too slow" in text and "known_poses" in text
    assert "real_time_factor" in text and "throttle_scans" in text and "preset" in text
