"""The robustness harness (ndt2d_mapping.robustness, commands/robustness) on the small
square-room log the build_map tests write: a run's ATE and relation error against an
independent computation, SLAM and laser-only runs, the table's medians and success
shares, the comparison with an earlier run, and the command's files.  No ROS master, no
../shared."""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from ndt2d_mapping import robustness as rb
from ndt2d_mapping.carmen import CarmenScan, read_carmen
from ndt2d_mapping.commands import robustness as command
from ndt2d_mapping.odometry_noise import BAD, PR_BAD, corrupt_log, pr_model
from ndt2d_mapping.trajectory import read_tum

from ndt2d_mapping.sim.world import Footprint

from test_carmen import flaser_line, odom_line, param_line, square_room_ranges, write_log

# A square room of inner faces at x, y = ±HALF, scanned from a circle (as test_build_map's
# room, without its rosbag imports: these tests need no ROS).
HALF, MOUNT, SCANS = 2.25, 0.3, 30


def room_footprint() -> Footprint:
    h, t = HALF, 1.0
    boxes = [(-h - t, -h - t, -h, h + t), (h, -h - t, h + t, h + t), (-h - t, -h - t, h + t, -h), (-h - t, h, h + t, h + t)]
    return Footprint(polygons=[np.array([[a, b], [c, b], [c, d], [a, d]], dtype=float) for a, b, c, d in boxes],
                     circles=np.zeros((0, 3)))


def room_log(path) -> str:
    """A corrected log: FLASER x y θ the laser's pose round a 0.8 m circle, odom_x … the
    robot's centre MOUNT behind it, ranges to the room's walls."""
    k = np.arange(SCANS)
    phi = 2 * math.pi * k / SCANS
    poses = np.column_stack([0.8 * np.cos(phi), 0.8 * np.sin(phi), phi + math.pi / 2 + 0.3 * np.sin(3 * phi)])
    angles = np.radians(np.arange(-90, 91))
    lines = [param_line("robot_frontlaser_offset", MOUNT), param_line("robot_front_laser_max", "81.9")]
    for i, pose in enumerate(poses):
        robot = (pose[0] - MOUNT * math.cos(pose[2]), pose[1] - MOUNT * math.sin(pose[2]), pose[2])
        lines.append(odom_line(robot, 0.2, 0.1, 1000.0 + 0.1 * i - 0.01))
        lines.append(flaser_line(square_room_ranges(pose, angles, HALF), pose, robot, 1000.0 + 0.1 * i))
    return write_log(path, lines)


def matrix(pose):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([[c, -s, pose[0]], [s, c, pose[1]], [0.0, 0.0, 1.0]])


def independent_ate(reference_xy, estimate_xy):
    """Horn/Umeyama in the plane by SVD (not the package's closed form), then the RMSE."""
    p, q = np.asarray(estimate_xy), np.asarray(reference_xy)
    pc, qc = p - p.mean(axis=0), q - q.mean(axis=0)
    u, _, vt = np.linalg.svd(pc.T @ qc)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, d]) @ u.T
    aligned = (rotation @ pc.T).T + q.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum((aligned - q) ** 2, axis=1))))


def independent_relation_k1(reference, estimate):
    """Mean |translation| [m] and |rotation| [deg] of δ_ref⁻¹·δ_est, δ = T_i⁻¹·T_(i+1), by 3×3 matrices."""
    translation, rotation = [], []
    for i in range(len(reference) - 1):
        d_ref = np.linalg.inv(matrix(reference[i])) @ matrix(reference[i + 1])
        d_est = np.linalg.inv(matrix(estimate[i])) @ matrix(estimate[i + 1])
        error = np.linalg.inv(d_ref) @ d_est
        translation.append(math.hypot(error[0, 2], error[1, 2]))
        rotation.append(abs(math.degrees(math.atan2(error[1, 0], error[0, 0]))))
    return float(np.mean(translation)), float(np.mean(rotation))


def test_a_run_scores_as_an_independent_computation(tmp_path):
    """known_poses maps at the odometry it is given, so the run's estimate is the bad
    odometry itself: its ATE and relation error must be those of the raw log's poses."""
    log = room_log(tmp_path / "room.log")
    row = rb.run_job(rb.Job(log, "bad", 3), preset="known_poses")
    assert row["error"] is None and row["scans"] == SCANS and row["matched"] == SCANS
    raw, truth = str(tmp_path / "raw.log"), str(tmp_path / "truth.tum")
    corrupt_log(log, raw, truth, BAD, 3)
    odometry = np.array([r.pose for r in read_carmen(raw) if isinstance(r, CarmenScan)])
    reference = read_tum(truth).poses
    ate = independent_ate(reference[:, :2], odometry[:, :2])
    assert ate > 0.01                                             # the bad odometry does drift here
    assert row["ate"] == pytest.approx(ate, rel=1e-6) and row["odometry_ate"] == pytest.approx(ate, rel=1e-6)
    relation_m, relation_deg = independent_relation_k1(reference, odometry)
    assert row["relation_m"] == pytest.approx(relation_m, rel=1e-5)
    assert row["relation_deg"] == pytest.approx(relation_deg, rel=1e-5)
    assert row["odometry_relation_m"] == pytest.approx(relation_m, rel=1e-5)      # the estimate is the odometry
    assert row["class"] == "bad" and row["target"] == 0.5 and row["success"] == (ate < 0.5)
    assert row["scans_per_second"] > 0 and row["loops"] == 0


def test_slam_and_laser_only_runs_on_the_room(tmp_path):
    log = room_log(tmp_path / "room.log")
    for name in ("bad", "laser"):
        row = rb.run_job(rb.Job(log, name, 1, tile=True))
        assert row["error"] is None, row["error"]
        assert row["ate"] < 0.05 and row["success"] and row["relation_m"] < 0.02
        tile = row["_tile"]
        # The map, moved by the ATE's alignment into the truth's frame, lies on the room's walls.
        offsets = tile["ellipses"].ellipses()[0]
        distance = room_footprint().distance(offsets)
        assert len(offsets) > 20 and np.median(distance) < 0.05
        assert np.abs(np.abs(offsets).max() - HALF) < 0.3
        assert len(tile["truth_xy"]) == len(tile["estimate_xy"]) == SCANS
    assert math.isnan(row["odometry_ate"])           # laser only: there is no odometry


def test_models_jobs_and_classes():
    assert rb.default_models() == ["moderate", "pr_a0.02", "pr_a0.04", "pr_moderate", "pr_a0.06", "pr_a0.08",
                                   "pr_a0.1", "pr_bad", "bad", "none", "laser"]
    assert rb.model_spec("pr_a0.04")[0] == pr_model(0.04) and rb.model_spec("pr_bad") == (PR_BAD, "corrected")
    assert rb.model_spec("laser")[1] == "none" and rb.model_spec("realistic")[0].name == "moderate"
    assert [rb.model_class(m) for m in ("moderate", "pr_a0.04", "pr_moderate", "pr_a0.06", "bad", "laser", "none")] \
        == ["moderate", "moderate", "moderate", "bad", "bad", "bad", "moderate"]
    jobs = rb.make_jobs(["a.log"], ["moderate", "none", "laser"], [5, 6, 7, 8])
    assert [(j.model, j.seed, j.tile) for j in jobs] == [
        ("moderate", 5, True), ("moderate", 6, True), ("moderate", 7, True), ("moderate", 8, False),
        ("none", 5, True), ("laser", 5, True)]
    with pytest.raises(ValueError, match="unknown odometry level"):
        rb.make_jobs(["a.log"], ["terrible"], [0])
    assert command.parse_seeds(["3"]) == [0, 1, 2] and command.parse_seeds(["4", "9"]) == [4, 9]


def row(log, model, seed, ate, relation=0.01, error=None):
    cls = rb.model_class(model)
    return {"log": log, "model": model, "seed": seed, "ate": ate, "relation_m": relation, "relation_deg": 0.5,
            "relation_all_m": relation, "relation_all_deg": 0.6, "scans_per_second": 40.0, "odometry_ate": 9.0,
            "target": rb.TARGETS[cls], "success": error is None and ate < rb.TARGETS[cls], "error": error,
            "scans": 100}


def test_the_table_medians_success_and_comparison():
    rows = [row("a", "moderate", s, ate) for s, ate in enumerate([0.1, 0.2, 0.4, 0.25])]
    rows += [row("a", "bad", 0, 0.45), row("a", "bad", 1, math.nan, error="TrajectoryError: lost"),
             row("a", "bad", 2, 0.3)]
    rows += [row("a", "none", 0, 0.05, relation=0.004)]
    cells = rb.summarise(rows, ["none", "moderate", "bad"])
    assert [c.model for c in cells] == ["none", "moderate", "bad"]
    moderate, bad = cells[1], cells[2]
    assert moderate.runs == 4 and moderate.ate_median == pytest.approx(0.225) and moderate.ate_max == 0.4
    assert moderate.success == pytest.approx(0.75) and moderate.target == 0.30
    # A run that failed counts as infinitely bad: median of 0.3, 0.45, inf.
    assert bad.ate_median == pytest.approx(0.45) and bad.ate_max == math.inf and bad.failed == 1
    assert bad.success == pytest.approx(2 / 3)
    table = rb.markdown_table(cells)
    assert "| a | moderate | 4 | 0.225 | 0.400 | 75% (< 0.30 m) |" in table and "1 failed" in table and "∞" in table
    assert rb.floors(rows)["a"]["relation_m"] == 0.004 and "| a | 100 | 0.0040 |" in rb.floor_table(rb.floors(rows))
    old = [c.as_dict() for c in rb.summarise([row("a", "moderate", 0, 0.5)])]
    text = rb.compare(old, cells)
    assert "| a | moderate | 0.500 → 0.225 | -0.275 | 0% → 75% |" in text and "| a | bad | new: 0.450 |" in text


def test_the_command_writes_rows_grids_docs_and_compares(tmp_path, capsys):
    log = room_log(tmp_path / "room.log")
    out, docs = tmp_path / "out", tmp_path / "docs" / "robustness.md"
    argv = ["--logs", log, "--seeds", "0", "1", "--models", "moderate", "none", "--jobs", "1", "--output", str(out),
            "--preset", "known_poses", "--json", str(tmp_path / "baseline.json")]
    assert command.main(argv + ["--write-docs", "--docs", str(docs)]) == 0
    printed = capsys.readouterr().out
    assert "| room | moderate | 2 |" in printed and "| room | none | 1 |" in printed
    saved = json.load(open(str(tmp_path / "baseline.json")))
    assert [len(saved["rows"]), len(saved["cells"])] == [3, 2] and saved["meta"]["seeds"] == [0, 1]
    assert saved["floors"]["room"]["ate"] < 1e-6          # known poses at perfect odometry: the truth itself
    csv_lines = open(str(out / "results.csv")).read().splitlines()
    assert len(csv_lines) == 4 and csv_lines[0].startswith("log,model,seed")
    for name in ("moderate", "none"):
        figure = docs.parent / "figures" / "robustness_{}.png".format(name)
        assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and 0 < os.path.getsize(str(figure)) < 300_000
    text = docs.read_text()
    assert text.startswith("# Robustness") and command.BEGIN in text and "figures/robustness_moderate.png" in text
    assert "| room | moderate | 2 |" in text and "### The floor per log" in text
    # The report of the finished run, without running: the same table and a new page.
    assert command.main(["--report", str(out), "--write-docs", "--docs", str(tmp_path / "again.md")]) == 0
    assert "| room | moderate | 2 |" in capsys.readouterr().out
    assert "figures/robustness_none.png" in (tmp_path / "again.md").read_text()
    # Again, compared with the first: the same numbers, no change.
    assert command.main(argv[:-2] + ["--no-figures", "--compare", str(tmp_path / "baseline.json")]) == 0
    assert "| room | moderate | " in capsys.readouterr().out
    assert command.main(["--logs", str(tmp_path / "missing.log")]) == 2


def test_a_run_that_raises_is_a_failure_and_resume_keeps_finished_runs(tmp_path, capsys, monkeypatch):
    log = room_log(tmp_path / "room.log")

    def broken(raw_path, pose_mode, preset=rb.DEFAULT_PRESET):
        raise RuntimeError("\nIndeterminate linear system detected while working near variable\n339 (Symbol: 339).")
    monkeypatch.setattr(rb, "map_log", broken)
    row = rb.run_job(rb.Job(log, "moderate", 0))
    assert row["error"].startswith("RuntimeError in the mapping: Indeterminate linear system") and not row["success"]
    assert math.isnan(row["ate"]) and row["odometry_ate"] > 0
    monkeypatch.undo()
    out = tmp_path / "out"
    argv = ["--logs", log, "--seeds", "2", "--models", "moderate", "--jobs", "1", "--output", str(out),
            "--preset", "known_poses", "--no-figures"]
    assert command.main(["--logs", log, "--seeds", "1", "--models", "moderate", "--jobs", "1", "--output", str(out),
                         "--preset", "known_poses"]) == 0
    assert len(open(str(out / "rows.jsonl")).read().splitlines()) == 1 and (out / "tiles" / "room_moderate_0.npz").exists()
    capsys.readouterr()
    assert command.main(argv + ["--resume"]) == 0          # seeds 0, 1: seed 0 is kept, seed 1 runs
    err = capsys.readouterr().err
    assert "1 runs done before (--resume), 1 to go" in err and "seed 1" in err and "seed 0 " not in err
    saved = json.load(open(str(out / "results.json")))
    assert [r["seed"] for r in saved["rows"]] == [0, 1] and saved["cells"][0]["runs"] == 2
