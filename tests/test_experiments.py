"""Tests of experiments.run_mapping (the in-process simulator + route + mapper) on a short
route of the obstacles world, and of the evaluate_map command on the map it saves and
on a generated CARMEN log.  No ROS master needed; each run takes about a second."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ndt2d_mapping.commands import evaluate_map
from ndt2d_mapping.experiments import CommandScript, run_commands, run_mapping
from ndt2d_mapping.mapfile import save_map

from test_build_map import room_log


@pytest.fixture(scope="module")
def runs():
    """One short run per preset (the route's first segment: 8.2 m along the south wall),
    and a second default run with the same seed."""
    return {
        "default": run_mapping("obstacles", "default", max_waypoints=2),
        "default_again": run_mapping("obstacles", "default", max_waypoints=2),
        "thesis_unconstrained": run_mapping("obstacles", "thesis_unconstrained", max_waypoints=2),
    }


def check_scores_are_shares(s):
    for name in ("precision_5cm", "precision_10cm", "coverage", "ghosts"):
        assert 0.0 <= getattr(s, name) <= 1.0, name
    assert s.precision_5cm <= s.precision_10cm
    assert 0.0 <= s.mean_distance and 0.0 <= s.p95_distance
    assert s.map_bytes > 0 and s.occupancy_bytes > 0


def test_default_preset_on_a_short_route(runs):
    r = runs["default"]
    assert r.finished and r.preset == "default" and not r.stop_and_scan
    # 8.2 m at 0.4 m/s, plus turning and the start-up second: about 20-25 s.
    assert 15.0 < r.route_time < 40.0
    assert r.true_path.shape[1] == 3 and len(r.true_path) > 100
    # The robot drove from (-4.1, -4.1) east along the south wall to about (4.1, -4.1).
    assert r.true_path[0, :2] == pytest.approx([-4.1, -4.1], abs=0.05)
    assert r.true_path[-1, :2] == pytest.approx([4.1, -4.1], abs=0.15)
    assert r.stats["scans_used"] > 150
    s = r.scores
    check_scores_are_shares(s)
    assert s.cells > 100
    # Measured: precision 97.6 % / 100 %, coverage 99.3 %, no ghosts, mean distance
    # 8.5 mm, orientation error 0.07 deg.  Bounds with margin, that a broken pipeline
    # (poses off by a laser offset, a late scan time, a wrong beam layout) fails.
    assert s.precision_10cm > 0.95 and s.precision_5cm > 0.9
    assert s.mean_distance < 0.03 and s.p95_distance < 0.08
    assert s.coverage > 0.9
    assert s.ghosts < 0.03
    assert s.orientation_error_deg < 2.0
    assert s.memory_ratio > 1.0          # the NDT map is smaller than the occupancy grid


def test_thesis_unconstrained_preset_on_a_short_route(runs):
    r = runs["thesis_unconstrained"]
    assert r.finished and r.preset == "thesis_unconstrained" and not r.stop_and_scan
    assert 15.0 < r.route_time < 40.0
    s = r.scores
    check_scores_are_shares(s)
    assert s.cells > 100
    # Measured: precision 99 % / 99 %, coverage 87.5 %, no ghosts on this straight
    # stretch (the doubled walls come from turning while scanning).
    assert s.precision_10cm > 0.9
    assert s.coverage > 0.7
    assert s.ghosts < 0.1
    assert s.mean_distance < 0.05


def test_runs_are_deterministic(runs):
    a, b = runs["default"], runs["default_again"]
    assert a.scores == b.scores
    assert a.stats["cells"] == b.stats["cells"] and a.stats["points"] == b.stats["points"]
    assert np.array_equal(a.true_path, b.true_path)
    ca, cb = a.session.grid.parameters(), b.session.grid.parameters()
    assert np.array_equal(ca.index, cb.index) and np.array_equal(ca.mean, cb.mean)


# --------------------------------------------------------------------- a teleop-like drive
# From the obstacles world's spawn (-4.1, -4.1) facing east, keys as a person presses
# them: 0.5 and 1.0 m/s with abrupt stops, reversing at -0.5 and -1.0 m/s, turns on the
# spot at 1 and 2 rad/s (each stop is a released key: the next command is (0, 0) at once).
TELEOP_DRIVE = [(0.5, 0.0, 3.0), (0.0, 0.0, 1.5), (1.0, 0.0, 2.0), (0.0, 0.0, 1.5), (-0.5, 0.0, 2.0),
                (0.0, 0.0, 1.5), (0.0, 1.0, math.pi / 2), (0.0, 0.0, 1.0), (0.3, 0.0, 3.0), (0.0, 0.0, 1.5),
                (0.0, -2.0, 0.8), (0.0, 0.0, 1.0), (0.5, 0.0, 2.0), (0.0, 0.0, 1.5), (-1.0, 0.0, 1.0),
                (0.0, 0.0, 1.5), (0.0, 2.0, 1.5), (0.0, 0.0, 1.0)]


def test_command_script_holds_each_command_for_its_duration():
    script = CommandScript([(0.5, 0.0, 2.0), (0.0, 1.0, 1.0)])
    assert script.command(10.0) == (0.5, 0.0)          # the script starts at the first call
    assert script.command(11.99) == (0.5, 0.0)
    assert script.command(12.0) == (0.0, 1.0)
    assert script.progress == pytest.approx(2.0 / 3.0)
    assert not script.done
    assert script.command(13.0) == (0.0, 0.0) and script.done
    with pytest.raises(ValueError, match="segment 1"):
        CommandScript([(0.5, 0.0, 1.0), (0.5, float("nan"), 1.0)])


def test_a_teleop_drive_with_perfect_poses_leaves_no_ghosts():
    """Issue 9: braking used to pitch the robot forward by up to 7.8 deg, and the laser,
    0.20 m above the floor, hit the floor 1.5-2.5 m ahead: with perfect poses (the true
    pose as odometry, the default preset) 124 of 322 cells (38.5 %) were ghosts."""
    r = run_commands("obstacles", "default", TELEOP_DRIVE)
    assert r.finished
    # The script is 28.9 s, after the start-up second and before 2 s at rest.
    assert r.route_time == pytest.approx(1.0 + sum(d for _, _, d in TELEOP_DRIVE) + 2.0, abs=0.1)
    # It drove where the script says: 1.5 + 2.0 m east, 1.0 m back, 0.9 m north ...
    assert r.true_path[:, 0].max() == pytest.approx(-0.6, abs=0.1)
    assert r.true_path[:, 1].max() == pytest.approx(-3.2, abs=0.1)
    assert r.stats["max_tilt_deg"] < 0.5
    s = r.scores
    assert s.cells > 150 and s.coverage > 0.9
    assert s.ghosts == 0.0
    assert s.precision_10cm > 0.95


@pytest.mark.parametrize("odometry", ["realistic", "bad"])
def test_slam_keeps_a_teleop_drive_on_drifting_odometry_free_of_ghosts(odometry):
    """The same keyboard-like drive (abrupt stops, reversing, turns on the spot) with the
    simulator's wheel odometry: trusted as it is (known_poses) it doubles walls; SLAM
    (the default preset) corrects it."""
    trusted = run_commands("obstacles", "known_poses", TELEOP_DRIVE, odometry=odometry)
    slam = run_commands("obstacles", "default", TELEOP_DRIVE, odometry=odometry)
    assert trusted.scores.ghosts > 0.03 and trusted.ate > 0.05          # the odometry drifts ...
    assert slam.scores.ghosts <= 0.01 and slam.scores.precision_10cm >= 0.97 and slam.ate < 0.02
    assert slam.scores.coverage > 0.95


# --------------------------------------------------------------------- evaluate_map
def run(argv, capsys):
    code = evaluate_map.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_evaluate_a_saved_map_against_its_world(runs, tmp_path, capsys):
    r = runs["default"]
    path = tmp_path / "obstacles.yaml"
    r.session.save(str(path), png=False, occupancy=False)
    code, out, err = run([path, "--world", "obstacles"], capsys)
    assert code == 0, err
    for _, label, _ in evaluate_map.TRUTH_ROWS:
        assert label in out
    assert "n/a" not in out
    code, out, err = run([path, "--world", "obstacles", "--json"], capsys)
    assert code == 0, err
    values = json.loads(out)
    assert set(values) == {key for key, _, _ in evaluate_map.TRUTH_ROWS}
    # The same cells as the run scored; coverage differs a little, as the saved
    # trajectory (laser poses every 5 cm) replaces the true path.
    s = r.scores
    assert values["cells"] == s.cells and values["map_bytes"] == s.map_bytes
    assert values["precision_5cm"] == pytest.approx(s.precision_5cm)
    assert values["precision_10cm"] == pytest.approx(s.precision_10cm)
    assert values["mean_distance"] == pytest.approx(s.mean_distance, rel=1e-6)
    assert values["ghosts"] == pytest.approx(s.ghosts)
    assert values["coverage"] == pytest.approx(s.coverage, abs=0.05)
    assert values["memory_ratio"] == pytest.approx(values["occupancy_bytes"] / values["map_bytes"])


def test_evaluate_map_errors(runs, tmp_path, capsys):
    r = runs["default"]
    bare = tmp_path / "bare.yaml"
    save_map(str(bare), r.session.grid, r.session.settings)        # no trajectory
    code, out, err = run([bare, "--world", "obstacles"], capsys)
    assert code == 2 and "bare.yaml" in err and "no trajectory" in err and out == ""
    code, _, err = run([tmp_path / "missing.yaml", "--world", "obstacles"], capsys)
    assert code == 2 and "missing.yaml" in err
    path = tmp_path / "obstacles.yaml"
    r.session.save(str(path), png=False, occupancy=False)
    code, _, err = run([path, "--world", "no_such_world"], capsys)
    assert code == 2 and "no_such_world" in err
    code, out, _ = run([path], capsys)                              # a map without --world: its own facts
    assert code == 0 and "no --world" in out and "cells" in out
    with pytest.raises(SystemExit) as caught:                       # nothing to evaluate
        evaluate_map.main([])
    assert caught.value.code == 2
    capsys.readouterr()


def test_evaluate_a_log_by_held_out_scans(tmp_path, capsys):
    log_path = room_log(tmp_path / "room.log")
    code, out, err = run(["--log", log_path], capsys)
    assert code == 0, err
    for _, label, _ in evaluate_map.HELD_OUT_ROWS:
        assert label in out
    code, out, err = run(["--log", log_path, "--json"], capsys)
    assert code == 0, err
    values = json.loads(out)
    assert set(values) == {"points", "inside_share", "mean_score"}
    assert values["points"] == 15 * 181 and values["inside_share"] > 0.97
    code, _, err = run(["--log", tmp_path / "missing.log"], capsys)
    assert code == 2 and "missing.log" in err
    bad = room_log(tmp_path / "bad.log", bad_line=9)
    code, _, err = run(["--log", bad], capsys)
    assert code == 2 and "line 9" in err
    assert math.isfinite(values["mean_score"])


def test_run_experiments_writes_its_sections_of_the_document(runs, tmp_path):
    """The simulated worlds' section and the logs' section are each replaced in place."""
    import argparse

    from ndt2d_mapping.commands import run_experiments as rx

    r = runs["default"]
    row = dict(r.scores.as_dict())
    row.update(world="obstacles", preset="default", odometry="ideal", route_time=r.route_time, finished=True,
               stop_and_scan=False, wall_time=r.wall_time, real_time_factor=r.real_time_factor, ate=r.ate,
               loops_closed=r.loops_closed, _panel=(r.session.grid.parameters(), r.session.path[:, :2]))
    doc = tmp_path / "experiments.md"
    doc.write_text("# Experiments\n\n" + rx.LOGS_BEGIN + "\nthe logs' table\n" + rx.LOGS_END + "\n")
    args = argparse.Namespace(output=str(doc), worlds=["obstacles"], seed=0)
    table = rx.markdown_table([row])
    rx.write_document(args, [row], table, ["- a note"])
    text = doc.read_text()
    assert text.count(rx.SIM_BEGIN) == 1 and "| obstacles | default | ideal |" in text
    assert "the logs' table" in text                                    # the other section is kept
    assert (tmp_path / "figures" / "experiments_obstacles.png").stat().st_size > 10000
    rx.write_document(args, [row], table, ["- another note"])            # replaced, not appended
    text = doc.read_text()
    assert text.count(rx.SIM_BEGIN) == 1 and "- another note" in text and "- a note\n" not in text
