"""Unit tests of the build_map command, called in-process with argument lists, on a tiny
CARMEN log of a square room (ranges computed analytically from known poses) and on the
same log converted to a bag.  No ROS master needed."""
from __future__ import annotations

import json
import math
import os

import numpy as np

from ndt2d_mapping.commands import build_map, common
from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.nodes.bag_io import carmen_to_bag
from ndt2d_mapping.sim.world import Footprint

from test_carmen import flaser_line, odom_line, param_line, square_room_ranges, write_log

HALF = 2.25          # the room's inner faces at x, y = ±2.25 m: through the middle of cells
MOUNT = 0.3          # robot_frontlaser_offset of the log
SCANS = 30


def room_footprint() -> Footprint:
    h, t = HALF, 1.0
    boxes = [(-h - t, -h - t, -h, h + t), (h, -h - t, h + t, h + t), (-h - t, -h - t, h + t, -h), (-h - t, h, h + t, h + t)]
    return Footprint(polygons=[np.array([[a, b], [c, b], [c, d], [a, d]], dtype=float) for a, b, c, d in boxes],
                     circles=np.zeros((0, 3)))


def laser_poses():
    """The laser's poses: round a circle of 0.8 m, looking along it, then turning."""
    k = np.arange(SCANS)
    phi = 2 * math.pi * k / SCANS
    return np.column_stack([0.8 * np.cos(phi), 0.8 * np.sin(phi), phi + math.pi / 2 + 0.3 * np.sin(3 * phi)])


def room_log(path, bad_line=None, gz=False) -> str:
    """FLASER x y θ = the laser's pose; odom_x … = the robot's centre, MOUNT behind it."""
    angles = np.radians(np.arange(-90, 91))
    lines = ["# a square room", param_line("robot_frontlaser_offset", MOUNT), param_line("robot_front_laser_max", "81.9")]
    for i, pose in enumerate(laser_poses()):
        robot = (pose[0] - MOUNT * math.cos(pose[2]), pose[1] - MOUNT * math.sin(pose[2]), pose[2])
        stamp = 1000.0 + 0.1 * i
        lines.append(odom_line(robot, 0.2, 0.1, stamp - 0.01))
        lines.append(flaser_line(square_room_ranges(pose, angles, HALF), pose, robot, stamp))
        lines.append("NEFF 0 0 0 {} h 0".format(stamp))
    if bad_line is not None:
        lines.insert(bad_line - 1, "FLASER 181 1.0 2.0 broken")
    return write_log(path, lines, gz)


def run(argv, capsys):
    argv = [str(a) for a in argv]
    if "--preset" not in argv:     # these tests check the poses are used as given
        argv += ["--preset", "known_poses"]
    code = build_map.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def map_cells(path):
    loaded = load_map(str(path))
    return loaded, loaded.grid.parameters()


def assert_cells_on_the_walls(cells):
    distance = room_footprint().distance(cells.mean)
    corner = np.all(np.abs(cells.mean) > HALF - 0.5, axis=1)
    assert len(cells) >= 30 and corner.sum() <= 4
    # Straight walls: the means lie on them (the ranges are printed with 3 decimals).
    assert distance[~corner].max() < 0.002
    # A corner cell holds two walls: its mean lies inside the corner, off both.
    assert distance[corner].max() < 0.2


def test_build_map_from_a_carmen_log(tmp_path, capsys):
    log_path = room_log(tmp_path / "room.log.gz", gz=True)
    output = tmp_path / "out" / "room.yaml"
    code, out, err = run([log_path, "-o", output], capsys)
    assert code == 0, err
    for name in ("room.yaml", "room.png", "room_occupancy.pgm", "room_occupancy.yaml"):
        assert os.path.getsize(str(tmp_path / "out" / name)) > 0
    assert "read {} scans".format(SCANS) in out and "NEFF x{}".format(SCANS) in out
    loaded, cells = map_cells(output)
    assert loaded.config.preset == "known_poses"
    assert loaded.statistics["scans_used"] == SCANS
    assert len(loaded.trajectory) > 10
    # The trajectory is the laser's path: on the 0.8 m circle.
    assert np.allclose(np.hypot(loaded.trajectory[:, 0], loaded.trajectory[:, 1]), 0.8, atol=1e-6)
    assert_cells_on_the_walls(cells)


def test_build_map_from_a_bag_matches_the_log(tmp_path, capsys):
    log_path = room_log(tmp_path / "room.log")
    bag_path = str(tmp_path / "room.bag")
    carmen_to_bag(log_path, bag_path)
    code, _, err = run([bag_path, "-o", tmp_path / "bag.yaml", "--no-png"], capsys)
    assert code == 0, err
    assert not os.path.exists(str(tmp_path / "bag.png"))
    code, _, err = run([log_path, "-o", tmp_path / "log.yaml", "--no-png"], capsys)
    assert code == 0, err
    _, from_bag = map_cells(tmp_path / "bag.yaml")
    _, from_log = map_cells(tmp_path / "log.yaml")
    assert_cells_on_the_walls(from_bag)
    # The same cells and points; the means equal up to the bag's float32 ranges (which
    # can move a point next to a cell border into the neighbour cell).
    order_bag, order_log = np.lexsort(from_bag.index.T), np.lexsort(from_log.index.T)
    assert np.array_equal(from_bag.index[order_bag], from_log.index[order_log])
    assert from_bag.n.sum() == from_log.n.sum() == SCANS * 181
    assert np.abs(from_bag.n[order_bag] - from_log.n[order_log]).max() <= 2
    difference = np.abs(from_bag.mean[order_bag] - from_log.mean[order_log]).max(axis=1)
    assert difference.max() < 0.005 and np.median(difference) < 1e-5


def test_odometry_poses_get_the_laser_mounting(tmp_path, capsys):
    # The odometry pose is the robot's centre; with --pose odometry the laser is put
    # robot_frontlaser_offset ahead of it, which gives the true laser poses again.
    log_path = room_log(tmp_path / "room.log")
    code, _, err = run([log_path, "-o", tmp_path / "odom.yaml", "--no-png", "--pose", "odometry"], capsys)
    assert code == 0, err
    assert_cells_on_the_walls(map_cells(tmp_path / "odom.yaml")[1])
    # Without the mounting (--laser-offset 0) the walls are smeared off.
    code, _, err = run([log_path, "-o", tmp_path / "bad.yaml", "--no-png", "--pose", "odometry",
                        "--laser-offset", "0"], capsys)
    assert code == 0, err
    distance = room_footprint().distance(map_cells(tmp_path / "bad.yaml")[1].mean)
    assert np.median(distance) > 0.05


def test_held_out_json(tmp_path, capsys):
    log_path = room_log(tmp_path / "room.log")
    code, out, err = run([log_path, "-o", tmp_path / "m.yaml", "--held-out", "--json", "--no-png"], capsys)
    assert code == 0, err
    summary = json.loads(out)
    assert set(summary) == {"input", "preset", "scans_read", "seconds", "scans_per_second", "skipped_messages",
                            "stopped_by", "scans_without_pose", "files", "map", "held_out", "invalid_records", "notes"}
    assert summary["scans_read"] == SCANS and summary["preset"] == "known_poses" and summary["stopped_by"] is None
    assert summary["skipped_messages"] == {"NEFF": SCANS}
    assert summary["map"]["scans_used"] == SCANS                      # the map holds every scan ...
    assert set(summary["files"]) == {"map", "occupancy_pgm", "occupancy_yaml"}       # (--no-png)
    assert summary["files"]["map"] == str(tmp_path / "m.yaml")
    held = summary["held_out"]
    assert set(held) == {"points", "inside_share", "mean_score"}
    assert held["points"] == (SCANS // 2) * 181                       # ... the odd scans, every beam a wall hit,
                                                                      # are scored against a map of the even ones
    assert held["inside_share"] > 0.97                                # noise free: (nearly) all inside
    assert 0.3 < held["mean_score"] <= 1.0


def test_errors_exit_2_naming_the_file(tmp_path, capsys):
    missing = tmp_path / "nothing.log"
    code, out, err = run([missing, "-o", tmp_path / "x.yaml"], capsys)
    assert code == 2 and "nothing.log" in err and "no such file" in err and out == ""
    bad = room_log(tmp_path / "bad.log", bad_line=9)
    code, out, err = run([bad, "-o", tmp_path / "bad.yaml"], capsys)
    assert code == 2 and "bad.log" in err and "line 9" in err
    assert not os.path.exists(str(tmp_path / "bad.yaml"))
    # --keep-partial maps what came before the bad line (two scans).
    code, out, err = run([bad, "-o", tmp_path / "bad.yaml", "--keep-partial", "--no-png"], capsys)
    assert code == 0, err
    assert "stopped early" in out and "line 9" in out
    assert load_map(str(tmp_path / "bad.yaml")).statistics["scans_used"] == 2
    # A bag cut short.
    good = room_log(tmp_path / "room.log")
    carmen_to_bag(good, str(tmp_path / "room.bag"))
    data = (tmp_path / "room.bag").read_bytes()
    (tmp_path / "cut.bag").write_bytes(data[:len(data) // 2])
    code, _, err = run([tmp_path / "cut.bag", "-o", tmp_path / "x.yaml"], capsys)
    assert code == 2 and "cut.bag" in err and "not indexed" in err
    code, _, err = run([good, "-o", tmp_path / "x.yaml", "--preset", "no_such_preset"], capsys)
    assert code == 2 and "no_such_preset" in err
    code, _, err = run([good, "-o", tmp_path / "x.yaml", "--set", "min_points"], capsys)
    assert code == 2 and "key=value" in err
    code, _, err = run([good, "-o", tmp_path / "x.yaml", "--set", "min_points=1"], capsys)
    assert code == 2 and "min_points" in err
    code, _, err = run([good, "-o", tmp_path / "x.yaml", "--fov", "0"], capsys)
    assert code == 2 and "--fov" in err
    assert not os.path.exists(str(tmp_path / "x.yaml"))


def test_default_output():
    assert build_map.default_output("data/freiburg-079.log.gz") == os.path.join("maps", "freiburg-079.yaml")
    assert build_map.default_output("/x/run.bag") == os.path.join("maps", "run.yaml")
    assert build_map.default_output("csail.clf") == os.path.join("maps", "csail.yaml")


def test_json_safe():
    out = common.json_safe({"a": np.float64(1.5), "b": [np.int64(3), float("nan")], "c": math.inf, "d": "x"})
    assert out == {"a": 1.5, "b": [3, None], "c": None, "d": "x"}
    assert type(out["b"][0]) is int
