"""The CARMEN writer, corrupt_odometry (raw logs with drifting odometry and their ground
truth) and build_map --trajectory, on small logs the tests write.  No ROS master needed."""
from __future__ import annotations

import gzip
import json
import math
import os

import numpy as np
import pytest

from ndt2d_mapping import se2
from ndt2d_mapping.carmen import (CarmenLog, CarmenOdom, CarmenScan, LaserGeometry, format_flaser, format_odom,
                                  format_param, open_log, read_carmen, timestamps_usable, write_carmen)
from ndt2d_mapping.commands import corrupt_odometry
from ndt2d_mapping.errors import LogFormatError
from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.odometry_noise import BAD, MODERATE, PR_BAD, OdometryMotionModel, corrupt_log, corrupt_poses
from ndt2d_mapping.trajectory import absolute_trajectory_error, evaluate, read_tum

from test_build_map import HALF, MOUNT, SCANS, laser_poses, room_log
from test_build_map import run as run_build
from test_carmen import flaser_line, odom_line, param_line, write_log

RAW = LaserGeometry(range_max=math.inf)   # read ranges exactly as logged


# ------------------------------------------------------------------ CARMEN writer
@pytest.mark.parametrize("name", ["w.log", "w.log.gz"])
def test_the_writer_reads_back_with_the_reader(tmp_path, name):
    rng = np.random.default_rng(0)
    ranges = np.round(rng.uniform(0.1, 40, 361), 3)
    ranges[[5, 6]] = [np.inf, np.nan]            # no return
    ranges[7] = 1e-05
    lines = ["# written by a test", format_param("robot_frontlaser_offset", "0.25"),
             format_param("robot_front_laser_max", "50"),
             format_odom((1.0, -2.0, 3.0), 0.3, -0.1, 1134860000.05),
             format_flaser(ranges, (1.1234567, -2.5, -3.1415926), (0.9, -2.5, 2.9), 1134860000.1, host="robot",
                           logger_stamp=12.5),
             format_flaser(ranges[:181], (0, 0, 0), (0, 0, 0), 0.227623)]
    path = str(tmp_path / name)
    assert write_carmen(path, lines) == len(lines)
    log = CarmenLog()
    records = list(read_carmen(path, log=log))
    assert [type(r) for r in records] == [CarmenOdom, CarmenScan, CarmenScan]
    assert log.params == {"robot_frontlaser_offset": "0.25", "robot_front_laser_max": "50"} and not log.skipped
    odom, scan, short = records
    assert odom.pose == pytest.approx((1.0, -2.0, 3.0), abs=5e-7) and odom.linear == pytest.approx(0.3)
    assert odom.angular == pytest.approx(-0.1) and odom.stamp == pytest.approx(1134860000.05, abs=5e-7)
    expected = ranges.copy()
    expected[[5, 6]] = np.inf                     # written as 81.91, at or beyond range_max 50: no return
    assert np.array_equal(scan.scan.ranges, expected)      # finite ranges exactly
    assert scan.pose == pytest.approx((1.1234567, -2.5, -3.1415926), abs=5e-7)
    assert scan.odom_pose == pytest.approx((0.9, -2.5, 2.9), abs=5e-7)
    assert scan.scan.stamp == pytest.approx(1134860000.1, abs=5e-7) and short.scan.stamp == 0.227623
    assert len(short.scan.ranges) == 181 and short.scan.angle_increment == pytest.approx(math.pi / 180)
    with open_log(path) as stream:
        assert "1134860000.100000 robot 12.500000" in stream.read()
    # The same lines give the same bytes (no time in the gzip header).
    again = str(tmp_path / ("again-" + name))
    write_carmen(again, lines)
    assert open(path, "rb").read() == open(again, "rb").read()


def test_the_writer_refuses_what_a_reader_could_not_split(tmp_path):
    with pytest.raises(ValueError, match="hostname"):
        format_odom((0, 0, 0), 0, 0, 1.0, host="two words")
    with pytest.raises(ValueError, match="finite"):
        format_flaser([1.0], (0, math.nan, 0), (0, 0, 0), 1.0)
    with pytest.raises(ValueError, match="finite"):
        format_odom((0, 0, 0), 0, 0, math.inf)
    with pytest.raises(ValueError, match="PARAM value"):
        format_param("name", "a b")
    path = str(tmp_path / "x.log")
    write_carmen(path, ["# old"])
    with pytest.raises(ValueError, match="newline"):
        write_carmen(path, ["# new", "a\nb"])
    assert open(path).read() == "# old\n" and os.listdir(str(tmp_path)) == ["x.log"]


# ------------------------------------------------------------------ corrupt_log
def read_scans(path):
    log = CarmenLog()
    records = list(read_carmen(path, RAW, log=log))
    return [r for r in records if isinstance(r, CarmenScan)], [r for r in records if isinstance(r, CarmenOdom)], log


def test_corrupt_log_keeps_scans_and_clock_and_makes_the_poses_drifting_odometry(tmp_path):
    corrected = room_log(tmp_path / "room.log.gz", gz=True)
    raw, truth = str(tmp_path / "raw.log.gz"), str(tmp_path / "truth.tum")
    report = corrupt_log(corrected, raw, truth, MODERATE, seed=3)
    assert report.scans == SCANS and report.odometry_messages == SCANS and report.laser_offset == MOUNT
    assert report.synthetic_time_step is None and report.skipped == {"NEFF": SCANS}
    true_scans, true_odom, _ = read_scans(corrected)
    raw_scans, raw_odom, raw_log = read_scans(raw)
    assert raw_log.params == {"robot_frontlaser_offset": str(MOUNT), "robot_front_laser_max": "81.9"}
    assert len(raw_scans) == SCANS and len(raw_odom) == SCANS
    # Ranges and timestamps as in the corrected log.
    for a, b in zip(true_scans, raw_scans):
        assert np.array_equal(a.scan.ranges, b.scan.ranges) and a.scan.stamp == b.scan.stamp
    assert [o.stamp for o in raw_odom] == [o.stamp for o in true_odom]
    # Truth: the corrected laser poses at the scans' stamps.
    t = read_tum(truth)
    true_laser = np.array([s.pose for s in true_scans])
    assert np.array_equal(t.stamps, [s.scan.stamp for s in true_scans])
    assert np.abs(t.poses[:, :2] - true_laser[:, :2]).max() < 1e-9
    assert np.abs(se2.wrap(t.poses[:, 2] - true_laser[:, 2])).max() < 3e-9
    # The odometry: the robot's centre (MOUNT behind the laser), the model's drift from the true start.
    true_robot = se2.compose(true_laser, [-MOUNT, 0.0, 0.0])
    expected = corrupt_poses(true_robot, MODERATE, np.random.default_rng(3))
    odom_pose = np.array([s.odom_pose for s in raw_scans])
    laser = np.array([s.pose for s in raw_scans])
    assert np.abs(odom_pose - expected).max() < 1e-6 and np.abs(odom_pose[0] - true_robot[0]).max() < 1e-6
    # FLASER x y θ is the laser's pose: the odometry moved forward by the mounting.
    assert np.abs(se2.between(se2.compose(odom_pose, [MOUNT, 0, 0]), laser)).max() < 3e-6
    assert np.abs(laser - true_laser).max() > 0.01            # it does drift
    # ODOM lines keep their logged motion relative to the previous scan (the first is unchanged).
    odom = np.array([o.pose for o in raw_odom])
    assert odom[0] == pytest.approx(true_odom[0].pose, abs=1e-6)
    for j in range(1, SCANS):
        relative = se2.between(true_robot[j - 1], np.array(true_odom[j].pose))
        assert odom[j] == pytest.approx(se2.compose(odom_pose[j - 1], relative), abs=3e-6)
    # The same seed gives the same messages; another seed another log.
    corrupt_log(corrected, str(tmp_path / "again.log.gz"), str(tmp_path / "again.tum"), MODERATE, seed=3)

    def messages(path):
        with gzip.open(path, "rt") as stream:
            return [line for line in stream if not line.startswith("#")]
    assert messages(raw) == messages(str(tmp_path / "again.log.gz")) and len(messages(raw)) == 2 + 2 * SCANS
    corrupt_log(corrected, str(tmp_path / "other.log"), str(tmp_path / "other.tum"), MODERATE, seed=4)
    assert np.abs(np.array([s.pose for s in read_scans(str(tmp_path / "other.log"))[0]]) - laser).max() > 1e-4


def test_build_map_reads_the_raw_log_both_ways_and_its_trajectory_is_the_odometry(tmp_path, capsys):
    corrected = room_log(tmp_path / "room.log")
    raw, truth = str(tmp_path / "raw.log"), str(tmp_path / "truth.tum")
    corrupt_log(corrected, raw, truth, BAD, seed=1)
    for pose in ("corrected", "odometry"):
        code, out, err = run_build([raw, "-o", tmp_path / pose / "m.yaml", "--no-png", "--pose", pose,
                                    "--trajectory", tmp_path / (pose + ".tum")], capsys)
        assert code == 0, err
        assert str(tmp_path / (pose + ".tum")) in out
    by_laser, by_odometry = read_tum(str(tmp_path / "corrected.tum")), read_tum(str(tmp_path / "odometry.tum"))
    assert np.abs(by_laser.poses - by_odometry.poses).max() < 3e-6
    raw_laser = np.array([s.pose for s in read_scans(raw)[0]])
    assert np.abs(by_laser.poses[:, :2] - raw_laser[:, :2]).max() < 1e-9
    assert np.abs(se2.wrap(by_laser.poses[:, 2] - raw_laser[:, 2])).max() < 3e-9
    # Associated one to one with the truth; the ATE is the odometry's against the truth.
    result = evaluate(read_tum(truth), by_laser)
    assert result.association.matched == SCANS
    direct = absolute_trajectory_error(read_tum(truth).poses, raw_laser)
    assert result.absolute.rmse == pytest.approx(direct.rmse, rel=1e-6) and result.absolute.rmse > 0.001


def csail_like_log(path):
    """Timestamps with six significant digits, as CSAIL's: all the same."""
    angles = np.radians(np.arange(-90, 91))
    poses = laser_poses()
    lines = [param_line("robot_frontlaser_offset", "0.0")]
    for i, pose in enumerate(poses):
        lines.append(odom_line(pose, 0.2, 0.1, 1.13486e9))
        lines.append(odom_line(pose, 0.2, 0.1, 1.13486e9))
        lines.append(flaser_line(np.full(181, 3.0) + 0.01 * i + angles * 0.01, pose, pose, 1.13486e9))
    return write_log(path, lines)


def test_a_log_without_a_clock_gets_a_synthetic_one_in_both_files(tmp_path, capsys):
    corrected = csail_like_log(tmp_path / "csail.log")
    assert not timestamps_usable(corrected)
    raw, truth = str(tmp_path / "raw.log"), str(tmp_path / "truth.tum")
    report = corrupt_log(corrected, raw, truth, MODERATE, seed=1)
    assert report.synthetic_time_step == 0.05
    scans, odom, _ = read_scans(raw)
    # Message i (ODOM, ODOM, FLASER, ...) at 1.13486e9 + 0.05 i.
    stamps = np.array(sorted([s.scan.stamp for s in scans] + [o.stamp for o in odom]))
    assert np.allclose(stamps, 1.13486e9 + 0.05 * np.arange(3 * SCANS), atol=1e-6, rtol=0)
    assert timestamps_usable(raw)                      # carmen_to_bag will keep these
    t = read_tum(truth)
    assert np.array_equal(t.stamps, [s.scan.stamp for s in scans])      # the same numbers in both files
    assert np.allclose(t.stamps - 1.13486e9, 0.1 + 0.15 * np.arange(SCANS), atol=1e-6)
    code, _, err = run_build([raw, "-o", tmp_path / "m.yaml", "--no-png", "--trajectory", tmp_path / "est.tum"],
                             capsys)
    assert code == 0, err
    assert evaluate(t, read_tum(str(tmp_path / "est.tum"))).association.matched == SCANS
    # build_map --trajectory on the original: its stamps repeat, which it says.
    code, _, err = run_build([corrected, "-o", tmp_path / "o.yaml", "--no-png", "--trajectory",
                              tmp_path / "orig.tum"], capsys)
    assert code == 2 and "timestamps must increase" in err and not os.path.exists(str(tmp_path / "orig.tum"))


def test_a_synthetic_clock_can_be_asked_for_and_bad_input_is_refused(tmp_path):
    corrected = room_log(tmp_path / "room.log")
    report = corrupt_log(corrected, str(tmp_path / "raw.log"), str(tmp_path / "t.tum"), MODERATE, 0, time_step=0.5)
    assert report.synthetic_time_step == 0.5
    assert np.allclose(np.diff(read_tum(str(tmp_path / "t.tum")).stamps), 1.0)    # ODOM, FLASER, ODOM, ...
    with pytest.raises(ValueError, match="twice the association tolerance"):
        corrupt_log(corrected, str(tmp_path / "r2.log"), str(tmp_path / "t2.tum"), MODERATE, 0, time_step=0.01)
    one = write_log(tmp_path / "one.log", [flaser_line([1.0] * 181, (0, 0, 0), (0, 0, 0), 1.0)])
    with pytest.raises(LogFormatError, match="one.log: 1 FLASER scans"):
        corrupt_log(one, str(tmp_path / "r.log"), str(tmp_path / "t.tum"), MODERATE, 0)


# ------------------------------------------------------------------ the commands
def run_corrupt(argv, capsys):
    code = corrupt_odometry.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_corrupt_odometry_prints_its_numbers_and_json(tmp_path, capsys):
    corrected = room_log(tmp_path / "room.log")
    code, out, err = run_corrupt([corrected, tmp_path / "raw.log.gz", tmp_path / "truth.tum", "--level", "bad",
                                  "--seed", "2"], capsys)
    assert code == 0, err
    assert BAD.describe() + ", seed 2" in out and "+5.0%" in out and "+2.52 deg/m" in out
    assert "timestamps: the log's own" in out and "+0.300 m ahead" in out and "(dropped: NEFF x30)" in out
    code, out, err = run_corrupt([corrected, tmp_path / "raw2.log", tmp_path / "truth2.tum", "--json"], capsys)
    assert code == 0, err
    values = json.loads(out)
    assert values["noise"]["level"] == "moderate" and values["noise"]["model"] == "drift"
    assert values["noise"]["yaw_drift_deg_per_m"] == pytest.approx(math.degrees(MODERATE.yaw_drift))
    assert values["scans"] == SCANS and values["seed"] == 0 and values["synthetic_time_step"] is None
    assert values["distance"] == pytest.approx(2 * math.pi * 0.8, rel=0.1)   # the laser's circle, roughly


def raw_odometry(path):
    """The robot-centre odometry (odom_x odom_y odom_θ) of every scan of a raw log."""
    return np.array([s.odom_pose for s in read_scans(str(path))[0]])


def test_corrupt_odometry_with_the_probabilistic_robotics_model(tmp_path, capsys):
    corrected = room_log(tmp_path / "room.log")
    true_robot = se2.compose(np.array([s.pose for s in read_scans(corrected)[0]]), [-MOUNT, 0.0, 0.0])
    code, out, err = run_corrupt([corrected, tmp_path / "pr.log", tmp_path / "pr.tum", "--level", "pr_bad",
                                  "--seed", "4"], capsys)
    assert code == 0, err
    assert PR_BAD.describe() + ", seed 4" in out
    expected = corrupt_poses(true_robot, PR_BAD, np.random.default_rng(4))
    assert np.abs(raw_odometry(tmp_path / "pr.log") - expected).max() < 1e-6
    # Free alphas: the PR model with pr_moderate's bias and scale unless given.
    code, out, err = run_corrupt([corrected, tmp_path / "a.log", tmp_path / "a.tum", "--alpha", "0.2", "0", "0.1", "0",
                                  "--yaw-bias", "0.05", "--json"], capsys)
    assert code == 0, err
    noise = json.loads(out)["noise"]
    assert noise["model"] == "pr" and noise["alpha"] == [0.2, 0.0, 0.1, 0.0]
    assert noise["yaw_bias_rad_per_m"] == 0.05 and noise["distance_scale_error"] == 0.01
    custom = OdometryMotionModel("custom", (0.2, 0.0, 0.1, 0.0), 0.05, 0.01)
    assert np.abs(raw_odometry(tmp_path / "a.log") - corrupt_poses(true_robot, custom, np.random.default_rng(0))).max() \
        < 1e-6
    # A drift level's systematic numbers can be replaced too; its alphas cannot be asked for.
    code, out, err = run_corrupt([corrected, tmp_path / "s.log", tmp_path / "s.tum", "--level", "bad",
                                  "--scale-error", "0.1", "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["noise"]["distance_scale_error"] == 0.1
    with pytest.raises(SystemExit):
        corrupt_odometry.main([corrected, str(tmp_path / "x.log"), str(tmp_path / "x.tum"), "--level", "bad",
                               "--alpha", "0.1", "0", "0", "0"])
    assert "--alpha is the Probabilistic Robotics model's" in capsys.readouterr().err
    # The former simulator name is an alias, reported by the new one.
    code, out, err = run_corrupt([corrected, tmp_path / "r.log", tmp_path / "r.tum", "--level", "realistic"], capsys)
    assert code == 0 and out.startswith("odometry level 'moderate'"), err


def test_corrupt_odometry_errors_exit_2_naming_the_line(tmp_path, capsys):
    corrected = room_log(tmp_path / "room.log", bad_line=8)
    code, _, err = run_corrupt([corrected, tmp_path / "raw.log", tmp_path / "truth.tum"], capsys)
    assert code == 2 and "room.log: line 8" in err
    assert not os.path.exists(str(tmp_path / "raw.log")) and not os.path.exists(str(tmp_path / "truth.tum"))
    code, _, err = run_corrupt([tmp_path / "missing.log", tmp_path / "raw.log", tmp_path / "truth.tum"], capsys)
    assert code == 2 and "missing.log" in err


def test_build_map_trajectory_is_every_mapped_scan_at_its_stamp(tmp_path, capsys):
    log_path = room_log(tmp_path / "room.log")
    code, _, err = run_build([log_path, "-o", tmp_path / "m.yaml", "--no-png", "--trajectory", tmp_path / "t.tum"],
                             capsys)
    assert code == 0, err
    t = read_tum(str(tmp_path / "t.tum"))
    assert np.allclose(t.stamps, 1000.0 + 0.1 * np.arange(SCANS), atol=1e-9, rtol=0)
    expected = laser_poses()
    assert np.abs(t.poses[:, :2] - expected[:, :2]).max() < 1e-6
    assert np.abs(se2.wrap(t.poses[:, 2] - expected[:, 2])).max() < 1e-6
    # With --held-out only the even scans are mapped, so only they are written.
    code, out, err = run_build([log_path, "-o", tmp_path / "h.yaml", "--no-png", "--held-out", "--json",
                                "--trajectory", tmp_path / "h.tum"], capsys)
    assert code == 0, err
    assert json.loads(out)["files"]["trajectory"] == str(tmp_path / "h.tum")
    assert np.array_equal(read_tum(str(tmp_path / "h.tum")).stamps, t.stamps)


def test_build_map_trajectory_from_a_bag_with_per_ray_poses(tmp_path, capsys):
    from ndt2d_mapping.nodes.bag_io import carmen_to_bag

    log_path = room_log(tmp_path / "room.log")
    bag_path = str(tmp_path / "room.bag")
    carmen_to_bag(log_path, bag_path)
    for source, name in ((log_path, "log.tum"), (bag_path, "bag.tum")):
        code, _, err = run_build([source, "-o", tmp_path / (name + ".yaml"), "--no-png", "--trajectory",
                                  tmp_path / name], capsys)
        assert code == 0, err
    from_log, from_bag = read_tum(str(tmp_path / "log.tum")), read_tum(str(tmp_path / "bag.tum"))
    assert np.allclose(from_bag.stamps, from_log.stamps, atol=1e-6, rtol=0)
    assert np.abs(from_bag.poses - from_log.poses).max() < 1e-5


def test_build_map_with_the_default_preset_corrects_the_drifting_odometry(tmp_path, capsys):
    """SLAM (the default preset) on the raw log: its trajectory is far closer to the truth
    than the odometry it was given, and its map holds the room's walls."""
    corrected = room_log(tmp_path / "room.log")
    raw, truth = str(tmp_path / "raw.log"), str(tmp_path / "truth.tum")
    corrupt_log(corrected, raw, truth, BAD, seed=1)
    for preset in ("known_poses", "default"):
        code, out, err = run_build([raw, "-o", tmp_path / preset / "m.yaml", "--no-png", "--preset", preset,
                                    "--trajectory", tmp_path / (preset + ".tum")], capsys)
        assert code == 0, err
    reference = read_tum(truth)
    odometry = evaluate(reference, read_tum(str(tmp_path / "known_poses.tum")), align=False)
    slam = evaluate(reference, read_tum(str(tmp_path / "default.tum")), align=False)
    assert slam.association.matched == SCANS
    assert odometry.absolute.max > 0.05                       # the bad odometry drifts ...
    assert slam.absolute.max < 0.02 and slam.absolute.rmse < odometry.absolute.rmse / 5   # ... SLAM does not
    loaded = load_map(str(tmp_path / "default" / "m.yaml"))
    cells = loaded.grid.parameters()
    # The square room's walls at |x| or |y| = HALF: the cell means on them (but those of the
    # four corner cells, which hold two walls).
    on_wall = np.minimum(np.abs(np.abs(cells.mean[:, 0]) - HALF), np.abs(np.abs(cells.mean[:, 1]) - HALF))
    assert len(cells) > 20 and np.sum(on_wall > 0.01) <= 4
