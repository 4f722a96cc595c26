"""Unit tests of ndt2d_mapping.carmen (and carmen_scans) on CARMEN logs written
by the tests: FLASER with 181 and 361 beams, ODOM, PARAM, skipped message types,
comments, plain and gzipped files, malformed lines, truncated and corrupt gzip streams.
No ROS master needed.

The log writers here are also used by test_bags.py and test_build_map.py."""
from __future__ import annotations

import gzip
import math
import os

import numpy as np
import pytest

from ndt2d_mapping.carmen import (CarmenLog, CarmenOdom, CarmenScan, LaserGeometry, carmen_scans, geometry_from_params,
                                  laser_pose, read_carmen)
from ndt2d_mapping.errors import LogFormatError
from ndt2d_mapping.scan import scan_points


# --------------------------------------------------------------------- log writers
def flaser_line(ranges, pose, odom, stamp, host="testhost", logger_time=0.0) -> str:
    """FLASER n r_1 … r_n x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp"""
    values = " ".join("{:.3f}".format(r) for r in ranges)
    return "FLASER {} {} {:.6f} {:.6f} {:.6f} {:.6f} {:.6f} {:.6f} {:.6f} {} {:.6f}".format(
        len(ranges), values, *pose, *odom, stamp, host, logger_time)


def odom_line(pose, tv, rv, stamp, host="testhost", logger_time=0.0) -> str:
    """ODOM x y theta tv rv accel ipc_timestamp hostname logger_timestamp"""
    return "ODOM {:.6f} {:.6f} {:.6f} {:.6f} {:.6f} 0.000000 {:.6f} {} {:.6f}".format(
        *pose, tv, rv, stamp, host, logger_time)


def param_line(name, value) -> str:
    return "PARAM {} {} testhost 0.000000".format(name, value)


def write_log(path, lines, gz=False) -> str:
    text = "\n".join(lines) + "\n"
    if gz:
        with gzip.open(str(path), "wt") as stream:
            stream.write(text)
    else:
        with open(str(path), "w") as stream:
            stream.write(text)
    return str(path)


def square_room_ranges(pose, angles, half=2.0):
    """Distances from the laser at ``pose`` along beam ``angles`` (laser frame) to the
    walls of a square room |x|, |y| <= half."""
    x, y, theta = pose
    world = theta + np.asarray(angles)
    c, s = np.cos(world), np.sin(world)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(c > 0, (half - x) / c, np.where(c < 0, (-half - x) / c, np.inf))
        ty = np.where(s > 0, (half - y) / s, np.where(s < 0, (-half - y) / s, np.inf))
    return np.minimum(tx, ty)


# --------------------------------------------------------------------- the reading
def sample_lines():
    r181 = [1.0 + 0.01 * i for i in range(181)]
    r181[10] = 50.0          # robot_front_laser_max: no return
    r181[11] = 63.2          # beyond it: no return
    r361 = [2.0 + 0.005 * i for i in range(361)]
    return r181, r361, [
        "# CARMEN Logfile",
        "# file format is one message per line",
        param_line("laser_front_laser_fov", "180"),            # degrees, as CARMEN writes it
        param_line("robot_front_laser_max", "50.0"),
        param_line("robot_frontlaser_offset", "0.25"),
        "",
        odom_line((0.5, -0.25, 0.1), 0.3, -0.05, 1000.05),
        flaser_line(r181, (1.0, 2.0, 0.5), (1.1, 2.1, 0.4), 1000.1),
        "NEFF 3 0.1 0.2 0.3 1000.15 testhost 0.1",
        "RLASER 2 1.0 1.0 0 0 0 0 0 0 1000.16 testhost 0.1",
        "ROBOTLASER1 0 -1.5 3.1 0.017 81.9 0.01 0 2 1.0 1.0 0 0 0 0 0 0 0 0 0 0 0 0 1000.17 testhost 0.1",
        "SOMETHING_NEW a b c",
        "RLASER 2 1.0 1.0 0 0 0 0 0 0 1000.18 testhost 0.1",
        flaser_line(r361, (-3.0, 4.0, -2.0), (-3.5, 4.5, -1.9), 1000.2),
        odom_line((0.6, -0.2, 0.2), 0.0, 0.0, 1000.25),
    ]


@pytest.mark.parametrize("gz", [False, True], ids=["plain", "gzipped"])
def test_reads_scans_odometry_params_and_skips_the_rest(tmp_path, gz):
    r181, r361, lines = sample_lines()
    path = write_log(tmp_path / ("sample.log" + (".gz" if gz else "")), lines, gz)
    log = CarmenLog()
    records = list(read_carmen(path, log=log))
    assert [type(r) for r in records] == [CarmenOdom, CarmenScan, CarmenScan, CarmenOdom]
    odom, first, second, last = records
    assert log.lines == len(lines)
    assert log.skipped == {"NEFF": 1, "RLASER": 2, "ROBOTLASER1": 1, "SOMETHING_NEW": 1}
    assert log.params == {"laser_front_laser_fov": "180", "robot_front_laser_max": "50.0",
                          "robot_frontlaser_offset": "0.25"}
    assert log.error is None

    # ODOM: pose, speeds, ipc timestamp, line number (1-based).
    assert odom.pose == pytest.approx((0.5, -0.25, 0.1)) and odom.linear == pytest.approx(0.3)
    assert odom.angular == pytest.approx(-0.05) and odom.stamp == pytest.approx(1000.05) and odom.line == 7
    assert last.pose == pytest.approx((0.6, -0.2, 0.2)) and last.stamp == pytest.approx(1000.25)

    # 181 beams over 180 deg: -90 deg .. +90 deg in 1 deg steps.
    s = first.scan
    assert len(s.ranges) == 181 and first.line == 8
    assert s.angle_min == pytest.approx(-math.pi / 2) and s.angle_increment == pytest.approx(math.pi / 180)
    assert s.angle_max == pytest.approx(math.pi / 2)
    assert s.stamp == pytest.approx(1000.1) and s.frame_id == "laser"
    assert s.range_max == 50.0
    expected = np.array([float("{:.3f}".format(r)) for r in r181])   # as written
    expected[[10, 11]] = np.inf                      # at or beyond robot_front_laser_max
    assert np.array_equal(s.ranges, expected)
    assert first.pose == pytest.approx((1.0, 2.0, 0.5)) and first.odom_pose == pytest.approx((1.1, 2.1, 0.4))

    # 361 beams over 180 deg: 0.5 deg steps.
    s = second.scan
    assert len(s.ranges) == 361
    assert s.angle_min == pytest.approx(-math.pi / 2) and s.angle_increment == pytest.approx(math.pi / 360)
    assert np.allclose(s.ranges, r361)
    assert second.pose == pytest.approx((-3.0, 4.0, -2.0)) and second.odom_pose == pytest.approx((-3.5, 4.5, -1.9))
    assert s.stamp == pytest.approx(1000.2)


def test_beam_layout_puts_the_first_beam_to_the_right(tmp_path):
    # Beam i of a 181-beam FLASER points at theta - 90 deg + i deg: the points of a scan
    # taken at the room's centre, facing +x, land on the walls where formula (3.1)/(3.2)
    # puts them.
    pose = (0.0, 0.0, 0.0)
    angles = np.radians(np.arange(-90, 91))
    ranges = square_room_ranges(pose, angles)
    path = write_log(tmp_path / "a.log", [flaser_line(ranges, pose, pose, 1.0)])
    (record,) = list(read_carmen(path))
    points, _ = scan_points(record.scan, np.array(pose))
    assert np.allclose(points[0], [0.0, -2.0], atol=2e-3)      # first beam: to the right (-y)
    assert np.allclose(points[90], [2.0, 0.0], atol=2e-3)      # middle beam: straight ahead
    assert np.allclose(points[-1], [0.0, 2.0], atol=2e-3)      # last beam: to the left
    assert np.allclose(np.max(np.abs(points), axis=1), 2.0, atol=2e-3)


@pytest.mark.parametrize("params, fov", [
    ({}, math.pi),                                             # no PARAM: 180 deg
    ({"laser_front_laser_fov": "180"}, math.pi),              # CARMEN: degrees
    ({"laser_front_laser_fov": "100"}, math.radians(100)),
    ({"laser_front_laser_fov": "4.18879"}, 4.18879),          # small values: radians
    ({"laser_front_laser_fov": "wide"}, math.pi),             # not a number: the default
    ({"laser_front_laser_fov": "-3"}, math.pi),
])
def test_field_of_view_from_params(params, fov):
    g = geometry_from_params(params)
    assert g.fov == pytest.approx(fov)
    angle_min, increment = g.layout(101)
    assert angle_min == pytest.approx(-fov / 2) and increment == pytest.approx(fov / 100)


def test_params_set_the_layout_and_an_explicit_geometry_wins(tmp_path):
    lines = [param_line("laser_front_laser_fov", "100"), param_line("robot_front_laser_max", "8.0"),
             flaser_line([1.0, 9.0, 8.0, 2.0, 3.0], (0, 0, 0), (0, 0, 0), 5.0)]
    path = write_log(tmp_path / "a.log", lines)
    (record,) = list(read_carmen(path))
    fov = math.radians(100)
    assert record.scan.angle_min == pytest.approx(-fov / 2)
    assert record.scan.angle_increment == pytest.approx(fov / 4)
    assert record.scan.ranges.tolist() == [1.0, math.inf, math.inf, 2.0, 3.0]
    (record,) = list(read_carmen(path, geometry=LaserGeometry(fov=2.0, range_max=100.0)))
    assert record.scan.angle_min == pytest.approx(-1.0) and record.scan.angle_increment == pytest.approx(0.5)
    assert record.scan.ranges.tolist() == [1.0, 9.0, 8.0, 2.0, 3.0]
    # range_max None: the given field of view, the log's no-return range.
    (record,) = list(read_carmen(path, geometry=LaserGeometry(fov=2.0, range_max=None)))
    assert record.scan.angle_increment == pytest.approx(0.5) and record.scan.range_max == 8.0
    assert record.scan.ranges.tolist() == [1.0, math.inf, math.inf, 2.0, 3.0]


def test_tabs_runs_of_spaces_and_crlf_line_ends(tmp_path):
    line = flaser_line([1.0, 2.0, 3.0], (1, 2, 3), (4, 5, 6), 7.0).replace(" ", "\t", 3).replace("FLASER ", "FLASER  ")
    path = tmp_path / "a.log"
    path.write_bytes(("NEFF\r\n" + line + "\r\n  # an indented comment\r\n").encode())
    log = CarmenLog()
    (record,) = list(read_carmen(str(path), log=log))
    assert record.scan.ranges.tolist() == [1.0, 2.0, 3.0]
    assert record.pose == (1.0, 2.0, 3.0) and record.scan.stamp == 7.0
    assert log.skipped == {"NEFF": 1}


# --------------------------------------------------------------------- faults
GOOD = flaser_line([1.0, 2.0, 3.0], (0, 0, 0), (0, 0, 0), 1.0)


@pytest.mark.parametrize("bad, words", [
    ("FLASER 3 1.0 2.0 3.0 0 0 0 0 0", "needs at least 10 fields"),          # cut after the odometry pose
    ("FLASER 3 1.0 2.0", "truncated"),
    ("FLASER 3 1.0 abc 3.0 0 0 0 0 0 0 1.0 h 0", "'abc' is not a number"),
    ("FLASER three 1.0 2.0 3.0 0 0 0 0 0 0 1.0 h 0", "'three' is not an integer"),
    ("FLASER 0 0 0 0 0 0 0 1.0 h 0", "must be positive"),
    ("FLASER -2 0 0 0 0 0 0 1.0 h 0", "must be positive"),
    ("FLASER", "is not an integer"),
    ("FLASER 3 1.0 2.0 3.0 0 0 x 0 0 0 1.0 h 0", "'x' is not a number"),
    ("ODOM 1 2 3 0.1", "ODOM needs 7 fields"),
    ("ODOM 1 2 3 0.1 0.2 0 nan?? h 0", "is not a number"),
])
def test_malformed_lines_name_the_file_and_line(tmp_path, bad, words):
    path = write_log(tmp_path / "bad.log", ["# header", GOOD, bad, GOOD])
    with pytest.raises(LogFormatError) as caught:
        list(read_carmen(path))
    message = str(caught.value)
    assert "line 3" in message and path in message and words in message


def test_keep_partial_stops_at_the_bad_line(tmp_path):
    lines = [GOOD, odom_line((1, 1, 1), 0, 0, 1.5), flaser_line([4.0, 5.0, 6.0], (1, 1, 0), (1, 1, 0), 2.0),
             "FLASER 3 1.0 oops 3.0 0 0 0 0 0 0 3.0 h 0", GOOD, odom_line((2, 2, 2), 0, 0, 4.0)]
    path = write_log(tmp_path / "bad.log", lines)
    log = CarmenLog()
    records = list(read_carmen(path, keep_partial=True, log=log))
    assert [type(r) for r in records] == [CarmenScan, CarmenOdom, CarmenScan]
    assert records[2].scan.ranges.tolist() == [4.0, 5.0, 6.0]
    assert "line 4" in log.error and "'oops'" in log.error
    assert log.lines == 4


def long_log_lines(count=400, seed=3):
    rng = np.random.default_rng(seed)
    lines = [param_line("robot_front_laser_max", "81.0")]
    for i in range(count):
        lines.append(flaser_line(rng.uniform(0.5, 20.0, 181), (0.01 * i, 0.0, 0.0), (0.01 * i, 0.0, 0.0), 100 + 0.1 * i))
    return lines


def test_truncated_gzip_is_reported_and_keep_partial_keeps_the_scans_before_the_cut(tmp_path):
    lines = long_log_lines()
    full = write_log(tmp_path / "full.log.gz", lines, gz=True)
    data = open(full, "rb").read()
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(data[:len(data) // 2])
    with pytest.raises(LogFormatError) as caught:
        list(read_carmen(str(cut)))
    assert str(cut) in str(caught.value) and "truncated or corrupt" in str(caught.value)
    log = CarmenLog()
    kept = list(read_carmen(str(cut), keep_partial=True, log=log))
    original = list(read_carmen(full))
    assert 50 < len(kept) < len(original) - 50              # about half, every one complete
    for a, b in zip(kept, original):
        assert np.array_equal(a.scan.ranges, b.scan.ranges) and a.pose == b.pose
    assert "truncated or corrupt" in log.error


@pytest.mark.parametrize("where", ["start", "middle"])
def test_corrupt_gzip_data_is_a_log_format_error(tmp_path, where):
    # Bytes flipped early in the deflate stream: zlib's "invalid ... " error; in the
    # middle: garbage text, then a CRC failure at the end.
    full = write_log(tmp_path / "full.log.gz", long_log_lines(), gz=True)
    data = bytearray(open(full, "rb").read())
    start = 30 if where == "start" else len(data) // 2     # (the header with the name "full.log" is 19 bytes)
    for i in range(start, start + 16):
        data[i] ^= 0xFF
    bad = tmp_path / "bad.log.gz"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogFormatError) as caught:
        list(read_carmen(str(bad)))
    assert str(bad) in str(caught.value)
    log = CarmenLog()
    kept = list(read_carmen(str(bad), keep_partial=True, log=log))
    assert log.error and len(kept) < 400


def test_missing_file(tmp_path):
    with pytest.raises(LogFormatError) as caught:
        list(read_carmen(str(tmp_path / "nope.log")))
    assert "nope.log" in str(caught.value) and "cannot open" in str(caught.value)


# --------------------------------------------------------------------- laser poses
def test_laser_pose_corrected_is_the_logged_pose_and_odometry_adds_the_mounting(tmp_path):
    lines = [param_line("robot_frontlaser_offset", "0.25"),
             flaser_line([1.0, 2.0, 3.0], (1.0, 2.0, 0.5), (3.0, -1.0, math.pi / 2), 1.0)]
    path = write_log(tmp_path / "a.log", lines)
    log = CarmenLog()
    (record,) = list(read_carmen(path, log=log))
    # FLASER's x y theta is the laser's pose already.
    assert laser_pose(record, "corrected", log.params) == pytest.approx([1.0, 2.0, 0.5])
    # odom_x … is the robot's centre: the laser is 0.25 m ahead, along theta = 90 deg.
    assert laser_pose(record, "odometry", log.params) == pytest.approx([3.0, -0.75, math.pi / 2])
    # An explicit offset applies to either.
    assert laser_pose(record, "corrected", log.params, 0.1) == pytest.approx(
        [1.0 + 0.1 * math.cos(0.5), 2.0 + 0.1 * math.sin(0.5), 0.5])
    assert laser_pose(record, "odometry", log.params, 0.0) == pytest.approx([3.0, -1.0, math.pi / 2])
    with pytest.raises(ValueError):
        laser_pose(record, "truth")
    # carmen_scans yields the same poses (a source that gives them to the front end), or none.
    (scan, source), = list(carmen_scans(path))
    assert source.laser_poses(scan, False, 0.0)[0] == pytest.approx([1.0, 2.0, 0.5])
    assert scan.ranges.tolist() == [1.0, 2.0, 3.0]
    (_, source), = list(carmen_scans(path, pose="odometry"))
    assert source.laser_poses(scan, True, 0.0)[0] == pytest.approx([3.0, -0.75, math.pi / 2])
    (_, source), = list(carmen_scans(path, pose="none"))
    assert source is None
    with pytest.raises(ValueError):
        list(carmen_scans(path, pose="truth"))
    assert os.path.isfile(path)
