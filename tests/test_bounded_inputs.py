"""The second hostile-input probe: every number that enters the pose graph is bounded
first, and what the mapper can produce a map file can hold.  Each test names the finding
it covers (F1-F10 of the probe, README "Input validation").  No ROS master needed; the
node's paths through a running graph are in hostile_integration.py."""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from helpers import cast_segments, corridor, furnished_room
from ndt2d_mapping import se2
from ndt2d_mapping.errors import InputRejected, MapFileError
from ndt2d_mapping.initial_pose import FLOODED, REFUSED, InitialPoseGate
from ndt2d_mapping.laser_poses import FixedSource
from ndt2d_mapping.mapfile import (SESSION, load_map, new_session, other_session_map, read_header, save_map,
                                   session_path)
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.scan import ScanData, validate_scan
from ndt2d_mapping.session import Session
from ndt2d_mapping.validation import covariance_problem, user_pose_covariance

HERE = os.path.dirname(os.path.abspath(__file__))
EXCERPT = os.path.join(HERE, "data", "freiburg-101-excerpt.log.gz")
ANGLES = -math.pi + np.arange(720) * (2 * math.pi / 720)


def scan_at(world, pose, stamp, far=None, range_max=30.0):
    """A 720-beam scan over 360 deg from ``pose`` (one instant), ``far`` (beam, range) added."""
    ranges = cast_segments(world, pose, ANGLES)
    if far is not None:
        ranges[far[0]] = far[1]
    return ScanData(stamp=stamp, ranges=ranges, angle_min=-math.pi, angle_max=ANGLES[-1],
                    angle_increment=2 * math.pi / 720, range_min=0.1, range_max=range_max, frame_id="laser")


def route(count=120, turns=0.75):
    t = np.linspace(0, turns * 2 * math.pi, count)
    return np.column_stack([2.0 * np.cos(t), 1.3 * np.sin(t), t + math.pi / 2])


def slam_session(poses, preset="default", world=None, start=10.0):
    session = Session(load_preset(preset), "map")
    for k, pose in enumerate(poses):
        assert session.process(scan_at(world if world is not None else furnished_room(), pose, start + 0.1 * k),
                               FixedSource(pose)).reason is None
    return session


@pytest.fixture(scope="module")
def slam_map(tmp_path_factory):
    """A small SLAM map file (5 keyframes, 4 edges) of the furnished room, and its text."""
    path = str(tmp_path_factory.mktemp("slam") / "room.yaml")
    slam_session(route()[:40]).save(path, png=False, occupancy=False)
    return path, open(path).read()


def edit_row(text, table, row, column, value):
    """``text`` with ``table``'s row ``row`` (1-based) column ``column`` set to ``value`` (YAML)."""
    start = text.index("\n{}:\n".format(table)) + len(table) + 3
    lines = text[start:].split("\n")
    fields = lines[row - 1][3:-1].split(", ")
    fields[column] = value
    lines[row - 1] = "- [" + ", ".join(fields) + "]"
    return text[:start] + "\n".join(lines)


def set_correction(text, value):
    return re.sub(r"^map_to_odom: .*$", "map_to_odom: " + value, text, count=1, flags=re.M)


# Columns: keyframes stamp x y yaw odom_known odom_x odom_y odom_yaw travel points;
# edges i j x y yaw cov_xx cov_xy cov_x_yaw cov_yy cov_y_yaw cov_yaw_yaw loop.
def tiny(value):
    def change(text):
        for column in (5, 8, 10):
            text = edit_row(text, "edges", 1, column, value)
        for column in (6, 7, 9):
            text = edit_row(text, "edges", 1, column, "0.0")
        return text
    return change


def near_singular(text):
    # x and y 1 - 1e-15 correlated: positive, but its inverse is rounding noise.
    text = edit_row(text, "edges", 1, 5, "1.0e-04")
    text = edit_row(text, "edges", 1, 8, "1.0e-04")
    return edit_row(text, "edges", 1, 6, "9.99999999999999e-05")


HOSTILE_SLAM_VALUES = [
    ("F1 tiny covariance 1e-300", tiny("1.0e-300"), ["edges row 1", "covariance", "standard deviations"]),
    ("F1 denormal covariance", tiny("4.9e-324"), ["edges row 1", "covariance"]),
    ("F1 near-singular covariance", near_singular, ["edges row 1", "too near to singular"]),
    ("F1 huge covariance", tiny("1.0e+20"), ["edges row 1", "standard deviations"]),
    ("F1 relative x 1e300", lambda t: edit_row(t, "edges", 1, 2, "1.0e+300"), ["edges row 1", "beyond max_extent"]),
    ("F1 relative y 3 km", lambda t: edit_row(t, "edges", 2, 3, "3000.0"), ["edges row 2", "beyond max_extent"]),
    ("F4 relative yaw 1e300", lambda t: edit_row(t, "edges", 1, 4, "1.0e+300"), ["edges row 1", "yaw"]),
    ("F4 relative yaw 7 rad", lambda t: edit_row(t, "edges", 3, 4, "7.0"), ["edges row 3", "yaw"]),
    ("F2 keyframe 3 km away", lambda t: edit_row(t, "keyframes", 2, 1, "3000.0"), ["keyframes row 2", "max_extent"]),
    ("F2 keyframe yaw 1e300", lambda t: edit_row(t, "keyframes", 3, 3, "1.0e+300"), ["keyframes row 3", "yaw"]),
    ("F2 odometry pose 100 km", lambda t: edit_row(t, "keyframes", 1, 6, "100000.0"), ["keyframes row 1", "odometry"]),
    ("F2 odometry yaw 1e300", lambda t: edit_row(t, "keyframes", 1, 7, "1.0e+300"), ["keyframes row 1", "yaw"]),
    ("travel negative", lambda t: edit_row(t, "keyframes", 2, 8, "-1.0"), ["keyframes row 2", "travel"]),
    ("F2 map_to_odom 100 km", lambda t: set_correction(t, "[100000, 0, 0]"), ["map_to_odom", "max_extent"]),
    ("F2 map_to_odom 1e12", lambda t: set_correction(t, "[0.0, 1.0e+12, 0.0]"), ["map_to_odom"]),
    ("F4 map_to_odom yaw 1e300", lambda t: set_correction(t, "[0.0, 0.0, 1.0e+300]"), ["map_to_odom", "yaw"]),
    ("loop flag 2", lambda t: edit_row(t, "edges", 2, 11, "2.0"), ["edges row 2", "loop"]),
]


@pytest.mark.parametrize("name, change, words", HOSTILE_SLAM_VALUES, ids=[c[0] for c in HOSTILE_SLAM_VALUES])
def test_hostile_pose_graph_values_are_refused_naming_file_and_row(tmp_path, slam_map, name, change, words):
    """F1, F2, F4: a map file whose pose graph holds values no map this program writes has
    is refused on loading - by load_map and by continuing it (Session.open, what the node
    and build_map do) - with the file and row in the message; nothing reaches GTSAM."""
    _, text = slam_map
    path = str(tmp_path / "hostile.yaml")
    changed = change(text)
    assert changed != text
    with open(path, "w") as stream:
        stream.write(changed)
    for load in (lambda: load_map(path), lambda: Session.open(load_preset("default"), path, frame_id="map")):
        with pytest.raises(MapFileError) as info:
            load()
        message = str(info.value)
        assert message.startswith(path + ": ")
        for word in words:
            assert word in message, message
        assert len(message) < 400


def test_what_the_mapper_writes_always_reads_back_with_unwrapped_odometry(tmp_path):
    """Odometry headings that are never wrapped (two turns: up to 4 pi + pi/2) and loop
    closures: saved, the file loads and continues; the pose graph's yaws are written
    wrapped, the odometry's as given (within MAX_YAW)."""
    poses = route(160, turns=2.0)
    session = slam_session(poses)
    path = str(tmp_path / "turns.yaml")
    session.save(path, png=False, occupancy=False)
    loaded = load_map(path)
    state = loaded.slam_state
    assert np.abs(state["poses"][:, 2]).max() <= math.pi and np.abs(state["edges"][:, 4]).max() <= math.pi
    assert np.nanmax(np.abs(state["odom_poses"][:, 2])) > 2 * math.pi
    assert state["map_to_odom"][2] == pytest.approx(0.0, abs=0.05)
    Session.open(load_preset("default"), path, frame_id="map")


def test_edge_covariances_the_mapper_makes_pass_the_condition_bound():
    """The bound's margin: the mapper's own edges (a real log's, F1) are far inside it."""
    from ndt2d_mapping.offline import build
    from ndt2d_mapping.sources import open_records

    records, _ = open_records(EXCERPT)
    session, _ = build(load_preset("default"), records, EXCERPT)
    edges = session.backend.state()["edges"]
    assert len(edges) > 50
    worst = 1.0
    for row in edges:
        covariance = np.zeros((3, 3))
        covariance[np.triu_indices(3)] = row[5:11]
        covariance = covariance + np.triu(covariance, 1).T
        assert covariance_problem(covariance) is None
        stddev = np.sqrt(np.diag(covariance))
        worst = min(worst, np.linalg.eigvalsh(covariance / np.outer(stddev, stddev))[0])
    # Six orders of magnitude from MIN_CORRELATION_EIGENVALUE (1e-12) at least; the most
    # correlated edges are degenerate matches' (a corridor: its axis taken from the motion
    # prior, whose heading and lateral errors go together), about 1e-4.
    assert worst > 1e-6


@pytest.mark.parametrize("covariance, words", [
    (np.diag([1e-300] * 3), "standard deviations"),
    (np.diag([1.0, 1.0, -1.0]), "variance"),
    (np.array([[1.0, 1.0, 0], [1.0, 1.0, 0], [0, 0, 1.0]]), "singular"),
    (np.array([[1.0, 0.5, 0], [0.4, 1.0, 0], [0, 0, 1.0]]), "symmetric"),
    (np.diag([1.0, np.nan, 1.0]), "finite"),
])
def test_covariance_problems(covariance, words):
    assert words in covariance_problem(covariance)


# ------------------------------------------------------------------ F2: nothing beyond max_extent enters the graph
def test_a_map_to_odom_far_away_maps_nothing_beyond_max_extent_and_the_map_still_saves(tmp_path, slam_map):
    """F2: a map file whose correction puts the robot 4 km away (within what a file may
    hold: (1 + sqrt 2) x max_extent) - the scans are skipped as bad_pose, no keyframe is
    added beyond max_extent, and every save reads back; an /initialpose brings it home."""
    _, text = slam_map
    path = str(tmp_path / "far.yaml")
    with open(path, "w") as stream:
        stream.write(set_correction(text, "[4000.0, 0.0, 0.0]"))
    session = Session.open(load_preset("default"), path, frame_id="map")
    keyframes = len(session.backend.estimator.keyframes)
    poses = route()[40:60]
    reasons = [session.process(scan_at(furnished_room(), p, 20.0 + 0.1 * k), FixedSource(p)).reason
               for k, p in enumerate(poses)]
    assert reasons == ["bad_pose"] * len(poses)
    assert len(session.backend.estimator.keyframes) == keyframes
    session.save(path, png=False, occupancy=False)
    assert session.backend.set_pose(poses[-1], None) is None
    later = route()[60:70]
    reasons = [session.process(scan_at(furnished_room(), p, 30.0 + 0.1 * k), FixedSource(p)).reason
               for k, p in enumerate(later)]
    assert reasons.count(None) == len(later)
    session.save(path, png=False, occupancy=False)
    loaded = load_map(path)
    assert len(loaded.slam_state["poses"]) > keyframes
    assert np.abs(loaded.slam_state["poses"][:, :2]).max() < 5.0


def test_the_slam_back_end_adds_no_keyframe_beyond_max_extent(tmp_path):
    """F2: odometry that runs off to 1,999 m (within the front end's max_extent): scans
    whose pose a match could carry beyond max_extent are bad_pose, never keyframes."""
    session = Session(load_preset("default"), "map")
    world = corridor(length=40.0, width=3.0)
    limit = session.backend.pose_limit
    assert limit == pytest.approx(2000.0 - 2.5)
    reasons = []
    for k, x in enumerate(np.linspace(1990.0, 1999.9, 60)):
        odom = np.array([x, 0.0, 0.0])
        scan = scan_at(world + np.array([x, 0, x, 0]), odom, 10.0 + 0.1 * k)   # the corridor travels along
        reasons.append(session.process(scan, FixedSource(odom)).reason)
    assert "bad_pose" in reasons and None in reasons
    poses = session.backend.estimator.keyframe_poses
    assert np.abs(poses[:, :2]).max() <= 2000.0
    path = str(tmp_path / "edge.yaml")
    session.save(path, png=False, occupancy=False)
    assert len(load_map(path).slam_state["poses"]) == len(poses)


def test_a_return_beyond_max_extent_does_not_make_the_map_unsaveable(tmp_path):
    """One return 3 km away (range_max 10 km) in every scan: its point is refused
    (counted), the keyframes hold only what a map file can, and the map saves."""
    session = Session(load_preset("default"), "map")
    for k in range(6):
        pose = (0.1 * k, 0.0, 0.0)
        outcome = session.process(scan_at(furnished_room(), pose, 10.0 + 0.1 * k, far=(100, 3000.0), range_max=1e4),
                                  FixedSource(pose))
        assert outcome.reason is None
    path = str(tmp_path / "far.yaml")
    session.save(path, png=False, occupancy=False)
    assert len(load_map(path).grid) > 20 and session.statistics()["points_refused"] >= 6


@pytest.mark.parametrize("preset", ["default", "localization"])
def test_set_pose_beyond_max_extent_is_refused(tmp_path, slam_map, preset):
    """F2: a pose 3 km or 1e12 m away is refused by the back end, with a reason (the node
    logs it); localization's map -> odom stays where it was."""
    path, _ = slam_map
    if preset == "localization":
        session = Session.open(load_preset("default"), path, mode="localization", frame_id="map")
    else:
        session = slam_session(route()[:20])
    before = session.backend.map_to_odom
    for far in ([3000.0, 0.0, 0.0], [0.0, 1e12, 0.0], [0.0, 0.0, float("nan")]):
        reason = session.backend.set_pose(np.array(far), None)
        assert reason and "beyond" in reason
    np.testing.assert_allclose(session.backend.map_to_odom, before)


# ------------------------------------------------------------------ F3: the user's covariance
def test_a_user_covariance_of_1e300_is_floored_and_mapping_goes_on():
    """F3 (offline): backend.set_pose with a covariance of 1e-300 then 40 scans: every one
    used (before: 199 of 200 skipped as LinAlgError 'singular 3x3 matrix')."""
    poses = route()
    session = slam_session(poses[:40])
    assert session.backend.set_pose(poses[40], np.diag([1e-300] * 3)) is None
    outcomes = [session.process(scan_at(furnished_room(), p, 20.0 + 0.1 * k), FixedSource(p))
                for k, p in enumerate(poses[40:80])]
    assert [o.reason for o in outcomes] == [None] * 40
    _, trajectory = session.backend.trajectory()
    assert se2.distance(trajectory[-40:], poses[40:80]).max() < 0.05


def test_user_pose_covariance_bounds():
    c = user_pose_covariance(np.diag([1e-300] * 3), 2000.0)
    assert np.sqrt(np.diag(c)) == pytest.approx([0.01, 0.01, math.radians(0.5)])
    c = user_pose_covariance(np.diag([1e12, 1e12, 1e6]), 2000.0)
    assert np.sqrt(np.diag(c)) == pytest.approx([2000.0, 2000.0, math.pi])
    c = user_pose_covariance(np.array([[0.25, 0.25, 0], [0.25, 0.25, 0], [0, 0, 0.01]]), 2000.0)   # singular
    assert np.linalg.eigvalsh(c)[0] > 0 and np.isfinite(np.linalg.inv(c)).all()
    assert user_pose_covariance(np.zeros((3, 3)), 2000.0) is None       # unset: the back end's default
    assert user_pose_covariance(np.diag([np.inf, 1, 1]), 2000.0) is None
    assert user_pose_covariance(None, 2000.0) is None
    good = np.diag([0.04, 0.04, 0.01])
    np.testing.assert_allclose(user_pose_covariance(good, 2000.0), good)


# ------------------------------------------------------------------ F8: /initialpose, at most one a second, at its scan
def test_the_initial_pose_gate_bounds_rates_and_waits_for_its_scan():
    gate = InitialPoseGate(2000.0)
    assert gate.offer(100.0, [3000.0, 0, 0], None, 100.5, 1.0)[0] == REFUSED        # F2: 3 km
    assert gate.offer(100.0, [0, 1e12, 0], None, 100.5, 1.0)[0] == REFUSED
    assert gate.offer(50.0, [1, 2, 0], None, 100.5, 1.0)[0] == REFUSED              # older than tf's cache
    assert gate.offer(200.0, [1, 2, 0], None, 100.5, 1.0)[0] == REFUSED             # far ahead of the clock
    assert gate.offer(100.0, [1.0, 2.0, 0.3], None, 100.5, 1.0) is None
    for k in range(99):                                                             # 100 Hz for a second
        assert gate.offer(100.0 + 0.01 * k, [1.0, 2.0, 0.3], None, 100.5, 1.0 + 0.01 * k)[0] == FLOODED
    # The mapper lags: scans older than the pose are not its scan.
    assert gate.due(99.0) is None and gate.due(99.94) is None
    stamp, pose, _ = gate.due(99.96)                # within half a scan period of it: its scan
    assert stamp == 100.0 and pose.tolist() == [1.0, 2.0, 0.3]
    assert gate.due(100.1) is None                  # applied once
    assert gate.offer(0.0, [1.0, 2.0, 0.3], None, 100.5, 2.1) is None               # stamp 0: now
    assert gate.due(10.0) is not None
    counters = gate.counters()
    assert counters == {"received": 105, "applied": 2, "refused": 4, "flooded": 99, "replaced": 0}


def test_an_initial_pose_is_applied_to_the_scan_its_stamp_belongs_to():
    """F8: the mapper 20 scans behind its queue when the (true) pose arrives, then a flood
    of the same pose at 100 Hz: applied once, at the scan stamped with it, one keyframe
    more than without it, the trajectory right (before: applied to the next scan
    processed, an older one, 58 % of the map within 10 cm)."""
    poses = route(120)
    stamps = 10.0 + 0.1 * np.arange(len(poses))
    plain = slam_session(poses)
    session = Session(load_preset("default"), "map")
    gate = InitialPoseGate(2000.0)
    arrived = 60                                     # the pose of scan 80 arrives while scan 60 is mapped
    wall = 0.0
    for k, pose in enumerate(poses):
        if arrived <= k < arrived + 30:             # 3 s of poses at 100 Hz (10 per scan)
            for _ in range(10):
                wall += 0.01
                gate.offer(stamps[80], poses[80], np.diag([1e-4, 1e-4, 1e-4]), stamps[k] + 2.0, wall)
        due = gate.due(stamps[k])
        if due is not None:
            assert k == 80
            assert session.backend.set_pose(due[1], due[2]) is None
        assert session.process(scan_at(furnished_room(), pose, stamps[k]), FixedSource(pose)).reason is None
    assert gate.applied == 1 and gate.flooded >= 290 - 3
    extra = len(session.backend.estimator.keyframes) - len(plain.backend.estimator.keyframes)
    assert 0 <= extra <= 2
    _, trajectory = session.backend.trajectory()
    assert se2.distance(trajectory, poses).max() < 0.05


# ------------------------------------------------------------------ F6: sessions
def test_map_files_carry_their_session_and_older_ones_still_load(tmp_path):
    session = slam_session(route()[:20])
    path = str(tmp_path / "m.yaml")
    session.save(path, png=False, occupancy=False)
    loaded = load_map(path)
    assert loaded.session == SESSION and re.fullmatch(r"[0-9a-f]{12}", SESSION["id"])
    assert read_header(path)["session"] == SESSION and read_header(path)["rows"]["keyframes"] >= 2
    text = open(path).read()
    old = re.sub(r"^session: .*\n", "", text, flags=re.M)
    with open(path, "w") as stream:
        stream.write(old)
    assert load_map(path).session is None
    with open(path, "w") as stream:
        stream.write(text.replace("session: {id: " + SESSION["id"], "session: {id: '../../x'", 1))
    with pytest.raises(MapFileError, match="'session' must be"):
        load_map(path)


def test_a_smaller_map_of_another_session_is_saved_beside_it(tmp_path):
    """F6: another session's map with more keyframes (or cells) is not replaced: the
    caller (the node's save) writes beside it, name.<session>.yaml; its own file, a
    larger map or a file without a map are replaced as before."""
    path = str(tmp_path / "lab.yaml")
    longer, shorter = slam_session(route()[:60]), slam_session(route()[:20])
    first, second = new_session(), new_session()

    def save(session, identity, target=path):
        session.update_map()
        save_map(target, session.grid, session.settings, "map", session.statistics(), session.path,
                 slam_state=session.backend.state(), session=identity)

    def keyframes(session):
        return session.statistics()["slam"]["keyframes"]

    save(longer, first)
    reason = other_session_map(path, keyframes(shorter), len(shorter.grid), session=second)
    assert "session {}".format(first["id"]) in reason and "keyframes" in reason
    assert other_session_map(path, keyframes(shorter), len(shorter.grid), session=first) is None   # its own
    assert other_session_map(path, keyframes(longer) + 1, 0, session=second) is None              # larger
    beside = session_path(path, second)
    assert beside == str(tmp_path / "lab.{}.yaml".format(second["id"]))
    save(shorter, second, beside)
    assert load_map(path).session == first and load_map(beside).session == second
    # Known poses: cells decide.
    known = Session(load_preset("known_poses"), "map")
    known.process(scan_at(furnished_room(), (0.0, 0.0, 0.0), 1.0), FixedSource((0.0, 0.0, 0.0)))
    known.save(str(tmp_path / "k.yaml"), png=False, occupancy=False)
    assert "cells" in other_session_map(str(tmp_path / "k.yaml"), None, 3, session=second)
    assert other_session_map(str(tmp_path / "nothing.yaml"), None, 3) is None
    (tmp_path / "notes.yaml").write_text("shopping: [milk]\n")
    assert other_session_map(str(tmp_path / "notes.yaml"), None, 3) is None   # refuse_replacing_map's case


def test_fallback_paths_are_unique_per_session(tmp_path, monkeypatch):
    """F6: two sessions' fallbacks no longer replace each other."""
    pytest.importorskip("rospy", reason="the node's fallback folders need ROS")
    from ndt2d_mapping import mapfile
    from ndt2d_mapping.nodes import data_handle_node as node

    monkeypatch.setenv("ROS_HOME", str(tmp_path / "ros_home"))
    bad = str(tmp_path / "a_file" / "maps" / "m.yaml")
    (tmp_path / "a_file").write_text("x")
    mine = node.fallback_save_path(bad)
    assert mine == str(tmp_path / "ros_home" / "ndt2d_mapping" / "m.{}.yaml".format(SESSION["id"]))
    monkeypatch.setattr(mapfile, "SESSION", new_session())          # another process
    assert node.fallback_save_path(bad) not in (mine, None)


# ------------------------------------------------------------------ F9: the thesis's presets on a real log
@pytest.mark.parametrize("preset", ["thesis_constrained", "thesis_unconstrained", "thesis_stationary"])
def test_each_thesis_preset_saves_a_map_of_a_real_log_that_loads_back(tmp_path, preset):
    """F9: cells not fitted yet (fewer than min_points since the last fit) hold no mean;
    the loader refused their zeros as 'the mean lies outside cell'."""
    from ndt2d_mapping.offline import build
    from ndt2d_mapping.sources import open_records

    records, _ = open_records(EXCERPT)
    session, _ = build(load_preset(preset), records, EXCERPT)
    state = session.grid.state()
    assert (state["fits"] == 0).any() and (state["fits"] > 0).any()
    path = str(tmp_path / "m.yaml")
    session.save(path, png=False, occupancy=False)
    loaded = load_map(path)
    assert len(loaded.grid) == len(session.grid)
    a, b = session.grid.parameters(), loaded.grid.parameters()
    np.testing.assert_allclose(a.mean, b.mean, atol=1e-9)


def test_a_fitted_thesis_mean_outside_its_cell_or_a_pending_point_elsewhere_is_refused(tmp_path):
    from ndt2d_mapping.offline import build
    from ndt2d_mapping.sources import open_records
    import yaml

    records, _ = open_records(EXCERPT)
    session, _ = build(load_preset("thesis_unconstrained"), records, EXCERPT)
    path = str(tmp_path / "m.yaml")
    session.save(path, png=False, occupancy=False)
    doc = yaml.safe_load(open(path))
    fitted = next(i for i, row in enumerate(doc["cells"]) if row[3] > 0)
    doc["cells"][fitted][4] += 0.75                       # 1.5 cells away
    with open(path, "w") as stream:
        yaml.safe_dump(doc, stream)
    with pytest.raises(MapFileError, match="cells row {}: the mean lies outside cell".format(fitted + 1)):
        load_map(path)
    doc["cells"][fitted][4] -= 0.75
    assert doc["pending"]
    doc["pending"][0][2] += 10.0
    with open(path, "w") as stream:
        yaml.safe_dump(doc, stream)
    with pytest.raises(MapFileError, match="pending row 1: the point lies outside cell"):
        load_map(path)


# ------------------------------------------------------------------ F10: degenerate input cannot crash build_map
def corridor_log(path, count=200):
    """A CARMEN log of a featureless corridor (two parallel walls, 180 beams) driven
    straight along: laser only, nothing constrains the motion along it."""
    from test_carmen import flaser_line, write_log

    world = corridor(length=400.0, width=2.0)
    angles = np.radians(np.arange(-90, 90))
    lines = []
    for k in range(count):
        pose = (0.3 * k - 30.0, 0.0, 0.0)
        ranges = cast_segments(world, pose, angles, max_range=80.0)
        ranges = np.where(np.isfinite(ranges), ranges, 81.9)
        lines.append(flaser_line(ranges, pose, pose, 100.0 + 0.1 * k))
    return write_log(path, ["PARAM robot_front_laser_max 81.9"] + lines)


def test_build_map_survives_a_featureless_corridor_laser_only_and_says_how_many_optimisations_failed(tmp_path):
    """F10: --pose none on a corridor: no traceback; the summary counts the failed
    optimisations (GTSAM's errors become GraphError, the edge weakened)."""
    log = corridor_log(tmp_path / "corridor.log")
    out = tmp_path / "c.yaml"
    process = subprocess.run([sys.executable, "-m", "ndt2d_mapping.commands.build_map", log, "--pose", "none", "-o",
                              str(out), "--no-png", "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             timeout=600)
    err = process.stderr.decode(errors="replace")
    assert process.returncode == 0 and "Traceback" not in err, err[-3000:]
    summary = json.loads(process.stdout.decode())
    assert "graph_errors" in summary["map"]["slam"], summary["map"]["slam"]
    assert summary["map"]["slam"]["closures_dropped"] >= 0
    assert load_map(str(out)).slam_state is not None


def test_a_forced_gtsam_error_does_not_stop_build_map(tmp_path, monkeypatch, capsys):
    """F10: every tenth ISAM2 update raises GTSAM's indeterminate-system error (a singular
    edge): build_map still maps, exits 0, and its summary says how many failed."""
    import gtsam
    from ndt2d_mapping.commands import build_map
    from ndt2d_mapping.slam import pose_graph
    from test_build_map import room_log

    real = gtsam.ISAM2
    calls = {"n": 0}

    class Failing:
        def __init__(self, *args):
            self._isam = real(*args)

        def update(self, *args):
            calls["n"] += 1
            if calls["n"] % 10 == 0 and args:
                raise RuntimeError("\nIndeterminate linear system detected while working near variable 7")
            return self._isam.update(*args)

        def __getattr__(self, name):
            return getattr(self._isam, name)

    monkeypatch.setattr(pose_graph.gtsam, "ISAM2", Failing)
    code = build_map.main([room_log(tmp_path / "room.log"), "-o", str(tmp_path / "m.yaml"), "--no-png", "--json"])
    out, err = capsys.readouterr()
    assert code == 0 and calls["n"] >= 10, err[-2000:]
    summary = json.loads(out)
    assert summary["map"]["slam"].get("graph_errors", 0) > 0, summary["map"]["slam"]


# ------------------------------------------------------------------ smaller findings
def test_a_negative_time_increment_is_a_bad_header_and_a_huge_one_bad_time():
    scan = scan_at(furnished_room(), (0, 0, 0), 5.0)
    for increment, reason in ((-1e-4, "bad_header"), (-1e9, "bad_time"), (1e9, "bad_time")):
        scan.time_increment = increment
        with pytest.raises(InputRejected) as info:
            validate_scan(scan)
        assert info.value.reason == reason
    scan.time_increment = 1e-5
    assert validate_scan(scan).any()


def test_a_scan_stamped_0_is_refused_by_the_node_conversion():
    import rospy
    from sensor_msgs.msg import LaserScan
    from ndt2d_mapping.nodes import conversions

    msg = LaserScan()
    msg.header.frame_id = "laser"
    msg.angle_min, msg.angle_increment, msg.angle_max = -1.0, 0.01, 1.0
    msg.ranges = [1.0] * 201
    msg.range_min, msg.range_max = 0.1, 10.0
    with pytest.raises(InputRejected) as info:
        conversions.scan_from_msg(msg)
    assert info.value.reason == "bad_time" and "stamp 0" in str(info.value)
    msg.header.stamp = rospy.Time(0, 1)
    assert conversions.scan_from_msg(msg).stamp > 0


def test_the_bad_connection_filter_throttles_and_drops_tracebacks():
    import logging
    from ndt2d_mapping.nodes.log_filters import BadConnectionFilter

    clock = [0.0]
    flt = BadConnectionFilter(10.0, clock=lambda: clock[0])
    lines = []

    class Keep(logging.Handler):
        def emit(self, record):
            lines.append(self.format(record))

    loggers = [logging.getLogger("test_rosout"), logging.getLogger("rospy.internal")]
    handler = Keep()
    for logger in loggers:
        logger.addFilter(flt)
        logger.addHandler(handler)
        logger.propagate = False
    try:
        for k in range(100):
            clock[0] = 0.05 * k
            loggers[0].warning("Inbound TCP/IP connection failed: %s", "connection from sender terminated before "
                               "handshake header received. 200 bytes were received.")
            loggers[1].error("Inbound TCP/IP connection failed:\n%s", "Traceback (most recent call last):\n  ...")
            loggers[0].warning("[/data_handle/save_map] error deserializing incoming request: x")
        loggers[0].warning("something else")
    finally:
        for logger in loggers:
            logger.removeFilter(flt)
            logger.removeHandler(handler)
            logger.propagate = True
    assert flt.count == 200
    assert len(lines) == 2 and lines[-1] == "something else"       # 5 s: one line, then the unrelated one
    assert "refusing connections that are not ROS" in lines[0] and "1 so far" in lines[0]
    assert "\n" not in lines[0]


def test_a_graph_that_cannot_be_rebuilt_with_its_closures_drops_them_and_goes_on(monkeypatch):
    """F10: seen on a laser-only outdoor log: the update fails, and so does the rebuild
    from the current estimate with the closures: the priors and the chain (a tree) are
    rebuilt alone, the closures dropped and counted, and the graph goes on."""
    from ndt2d_mapping.slam import pose_graph
    from ndt2d_mapping.slam.pose_graph import LOOP, GraphError, PoseGraph

    graph = PoseGraph()
    for k in range(6):
        graph.add_pose([0.5 * k, 0.0, 0.0])
        if k:
            graph.add_edge(k - 1, k, [0.5, 0.0, 0.0], np.diag([1e-4, 1e-4, 1e-5]))
    graph.optimise()
    loop = graph.add_edge(0, 5, [2.5, 0.0, 0.0], np.diag([1e-4, 1e-4, 1e-5]), LOOP)
    assert graph.close_loops([loop]) == {id(loop): True} and loop.active
    real = pose_graph.gtsam.ISAM2
    failures = {"left": 0}

    class Failing:
        def __init__(self, *args):
            self._isam = real(*args)

        def update(self, *args):
            if args and failures["left"]:
                failures["left"] -= 1
                raise RuntimeError("\nIndeterminate linear system detected while working near variable 6")
            return self._isam.update(*args)

        def __getattr__(self, name):
            return getattr(self._isam, name)

    monkeypatch.setattr(pose_graph.gtsam, "ISAM2", Failing)
    graph._rebuild(graph._values_of(graph.poses))       # the graph as it was, in a failing ISAM2
    failures["left"] = 2                                # the next update and the rebuild with the closure
    graph.add_pose([3.0, 0.0, 0.0])
    graph.add_edge(5, 6, [0.5, 0.0, 0.0], np.diag([1e-4, 1e-4, 1e-5]))
    with pytest.raises(GraphError, match="Indeterminate"):
        graph.optimise()
    assert not loop.active and graph.closures_dropped == 1 and len(graph.poses) == 7
    graph.add_pose([3.5, 0.0, 0.0])
    graph.add_edge(6, 7, [0.5, 0.0, 0.0], np.diag([1e-4, 1e-4, 1e-5]))
    poses = graph.optimise()                            # and it goes on
    np.testing.assert_allclose(poses[:6, 0], 0.5 * np.arange(6), atol=1e-6)
    assert len(poses) == 8
