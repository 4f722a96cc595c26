"""Registration, loop closure and SLAM on real scans, and real logs' laser conventions.

The scans are ``tests/data/freiburg-101-excerpt.log.gz``: the first 150 FLASER lines
(360 beams, SICK LMS at 0.5 deg, 98 m of path that returns to its start twice) of the
corrected Freiburg building 101 log of the Radish / University of Freiburg SLAM
benchmark (Kümmerle et al. 2009, http://ais.informatik.uni-freiburg.de/slamevaluation/,
free for research use).  Its corrected poses are the reference every result is measured
against; they are good to about 3 cm (the same SLAM given them as odometry moves them by
that much: docs/robustness.md, "floor")."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest

from ndt2d_mapping import se2
from ndt2d_mapping.carmen import CarmenScan, read_carmen, saturation_range
from ndt2d_mapping.robustness import Job, run_job
from ndt2d_mapping.scan import scan_points
from ndt2d_mapping.slam.loop_closure import LoopConfig, find_place
from ndt2d_mapping.slam.matcher import LocalMap, MatcherConfig, Prior
from ndt2d_mapping.slam.registration import register

from test_carmen import flaser_line, param_line, write_log

HERE = os.path.dirname(os.path.abspath(__file__))
EXCERPT = os.path.join(HERE, "data", "freiburg-101-excerpt.log.gz")


@pytest.fixture(scope="module")
def log():
    records = [r for r in read_carmen(EXCERPT) if isinstance(r, CarmenScan)]
    return records, np.array([r.pose for r in records])


def in_map(records, poses, indices):
    return np.vstack([scan_points(records[k].scan, poses[k])[0] for k in indices])


def own_frame(record):
    return scan_points(record.scan, np.zeros(3))[0]


def test_the_excerpt_is_what_its_docstring_says(log):
    records, poses = log
    assert len(records) == 150 and {len(r.scan.ranges) for r in records} == {360}
    assert records[0].scan.angle_increment == pytest.approx(math.radians(0.5))
    assert np.hypot(*np.diff(poses[:, :2], axis=0).T).sum() == pytest.approx(98.2, abs=0.5)


def test_registration_of_real_scans_from_half_a_metre_and_twenty_degrees_off(log):
    """Each of 20 scans against the 10 before it (at their corrected poses), the prior up
    to 0.4 m and 20 deg off in each coordinate: the wide-basin search and NDT find the
    corrected pose."""
    records, poses = log
    config = MatcherConfig()
    rng = np.random.default_rng(0)
    errors, offsets = [], []
    for k in range(10, 150, 7):
        local = LocalMap(in_map(records, poses, range(k - 10, k)), config, around=poses[k])
        offset = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), math.radians(rng.uniform(-20, 20))])
        prior = Prior(se2.compose(poses[k], offset), np.diag([0.15 ** 2, 0.15 ** 2, math.radians(8) ** 2]))
        result = register(local, own_frame(records[k]), prior, config)
        assert result.success
        errors.append((se2.distance(result.pose, poses[k]), math.degrees(se2.angle_difference(result.pose, poses[k]))))
        offsets.append((math.hypot(*offset[:2]), math.degrees(abs(offset[2]))))
    errors, offsets = np.array(errors), np.array(offsets)
    assert np.median(offsets[:, 0]) > 0.25 and np.median(offsets[:, 1]) > 7      # the priors were far off
    assert np.median(errors[:, 0]) < 0.035 and np.median(errors[:, 1]) < 0.3
    assert (errors[:, 0] < 0.05).sum() >= 18 and errors[:, 0].max() < 0.3 and errors[:, 1].max() < 1.0


@pytest.mark.parametrize("query", [108, 124, 130, 140, 149])
def test_loop_closure_finds_a_revisited_place_from_a_metre_off(log, query):
    """A scan of the way back, searched for in a submap of the first 60 scans near it
    (at their corrected poses) from 1.2 m and 12-15 deg off: found within 0.15 m / 1.5 deg
    of its corrected pose, whichever side the error is on."""
    records, poses = log
    near = [i for i in range(60) if se2.distance(poses[i], poses[query]) < 4.0]
    submap = LocalMap(in_map(records, poses, near), MatcherConfig())
    for offset in ((0.8, -0.5, math.radians(12)), (-1.0, 0.6, math.radians(-15))):
        found = find_place(submap, own_frame(records[query]), se2.compose(poses[query], np.array(offset)),
                           1.5, math.radians(20), MatcherConfig(), LoopConfig())
        assert found is not None
        result, score, ambiguity = found
        assert se2.distance(result.pose, poses[query]) < 0.15
        assert math.degrees(se2.angle_difference(result.pose, poses[query])) < 1.5
        assert score >= LoopConfig().min_correlative_score and ambiguity <= LoopConfig().max_ambiguity


@pytest.mark.parametrize("query", [70, 80, 90])
def test_loop_closure_finds_nothing_where_the_scan_was_not_taken(log, query):
    """Scans taken 8-13 m away, searched for around scan 5 in a submap of the first 20:
    no closure (the place is not in the submap)."""
    records, poses = log
    assert se2.distance(poses[query], poses[5]) > 8.0
    submap = LocalMap(in_map(records, poses, range(20)), MatcherConfig())
    assert find_place(submap, own_frame(records[query]), poses[5], 1.5, math.radians(20), MatcherConfig(),
                      LoopConfig()) is None


@pytest.mark.parametrize("model, seed", [("pr_moderate", 0), ("pr_bad", 1), ("bad", 2)])
def test_slam_on_real_scans_with_drifting_odometry(model, seed):
    """The excerpt's odometry corrupted (Probabilistic Robotics' model, the package's bad
    level): metres of odometry error, SLAM within 8 cm ATE of the corrected poses, its
    relation error near the floor's 3 cm, loops closed at the two returns."""
    row = run_job(Job(EXCERPT, model, seed))
    assert row["error"] is None and row["scans"] == 150
    assert row["odometry_ate"] > 3.0
    assert row["ate"] < 0.08 and row["relation_m"] < 0.04 and row["relation_deg"] < 0.5
    assert row["loops"] >= 5


def test_laser_only_slam_on_real_scans():
    """No odometry at all (build_map --pose none): the excerpt's 0.65 m steps, turns of up
    to 30 deg between scans, mapped from the laser alone within 5 cm ATE of the corrected
    poses (the constant velocity, the last step again and standing still searched; the
    first version, constant velocity only, gave 8 cm, 0.57 m at worst)."""
    row = run_job(Job(EXCERPT, "laser", 0))
    assert row["error"] is None and row["scans"] == 150
    assert row["ate"] < 0.05 and row["ate_max"] < 0.2 and row["relation_m"] < 0.04
    assert row["loops"] >= 5


def test_a_scan_seeing_new_ground_is_registered_on_its_known_part(log):
    """A scan whose points fall mostly where the map has nothing (a room entered: here
    twice its points again, pushed 6 and 9 m out) overlaps the map less than min_overlap: with partial_overlap
    (without odometry) it is registered on the points where the map is known; without it
    the match is refused (the odometry keeps the pose)."""
    records, poses = log
    config = MatcherConfig()
    checked = 0
    for k in range(12, 150, 23):
        local = LocalMap(in_map(records, poses, range(k - 10, k)), config, around=poses[k])
        points = own_frame(records[k])
        out = points / np.hypot(points[:, 0], points[:, 1])[:, None]
        query = np.vstack([points, points + 6.0 * out, points + 9.0 * out])
        offset = np.array([0.2, -0.15, math.radians(6)])
        prior = Prior(se2.compose(poses[k], offset), np.diag([0.15 ** 2, 0.15 ** 2, math.radians(8) ** 2]))
        refused = register(local, query, prior, config)
        accepted = register(local, query, prior, config, partial_overlap=True)
        if accepted.overlap >= config.min_overlap:
            continue                            # enough overlap anyway: not the case tested
        checked += 1
        assert not refused.success and refused.reason == "low_overlap"
        assert accepted.success
        assert se2.distance(accepted.pose, poses[k]) < 0.06
        assert se2.angle_difference(accepted.pose, poses[k]) < math.radians(0.6)
    assert checked >= 4


# ---------------------------------------------------------------- laser conventions
def arc(beams, fov):
    """Ranges of a 3 m circle around the laser with a 1 m radius wall ahead: distinct values."""
    angles = -fov / 2 + np.arange(beams) * fov / (beams - (beams % 2 == 1))
    return 3.0 - 0.8 * np.exp(-angles ** 2), angles


@pytest.mark.parametrize("beams, step", [(180, 1.0), (181, 1.0), (360, 0.5), (361, 0.5)])
def test_carmen_beam_layouts(tmp_path, beams, step):
    """CARMEN's resolutions: an odd count spans the field, 180 and 360 beams leave out the
    last one (the SICK's 1 and 0.5 deg modes): beam i at -90 deg + i * step."""
    ranges, _ = arc(beams, math.pi)
    path = write_log(tmp_path / "a.log", [flaser_line(ranges, (0, 0, 0), (0, 0, 0), 1.0)])
    (record,) = [r for r in read_carmen(path) if isinstance(r, CarmenScan)]
    assert record.scan.angle_min == pytest.approx(-math.pi / 2)
    assert record.scan.angle_increment == pytest.approx(math.radians(step))
    points = scan_points(record.scan, np.zeros(3))[0]
    bearing = np.degrees(np.arctan2(points[:, 1], points[:, 0]))
    np.testing.assert_allclose(bearing, -90 + step * np.arange(beams), atol=1e-6)


@pytest.mark.parametrize("saturation", [50.0, 32.767, 81.91])
def test_no_return_readings_are_found_and_not_mapped(tmp_path, saturation):
    """ACES reports no return as 50.0 m, Orebro as 32.767 m, a SICK as 81.91 m, with no
    PARAM saying so: the value, repeated where nothing was hit, is found in the readings
    and those beams are no returns (REP 117), the rest hits."""
    rng = np.random.default_rng(1)
    lines = []
    for k in range(30):
        ranges = np.round(rng.uniform(0.5, saturation - 5.0, 181), 3)
        ranges[rng.random(181) < 0.2] = saturation
        lines.append(flaser_line(ranges, (0.1 * k, 0, 0), (0.1 * k, 0, 0), 1.0 + k))
    path = write_log(tmp_path / "a.log", lines)
    scans = [r.scan for r in read_carmen(path) if isinstance(r, CarmenScan)]
    ranges = np.concatenate([s.ranges for s in scans])
    assert np.isinf(ranges).mean() == pytest.approx(0.2, abs=0.03)
    assert ranges[np.isfinite(ranges)].max() < saturation - 4.9


def test_ordinary_readings_have_no_saturation_value():
    """Readings of real walls (spread at the millimetre, the longest a few times each)
    and a scan repeated while standing still show no no-return value."""
    rng = np.random.default_rng(2)
    assert saturation_range(np.round(rng.uniform(0.2, 30.0, 50_000), 3)) is None
    angles = np.radians(np.arange(-90, 91))
    assert saturation_range(np.tile(np.round(2.0 + 0.1 * np.cos(angles), 3), 10)) is None


def test_a_param_no_return_range_below_the_readings_wins(tmp_path):
    lines = [param_line("robot_front_laser_max", "20.0")]
    ranges, _ = arc(181, math.pi)
    ranges[:10] = 25.0
    lines.append(flaser_line(ranges, (0, 0, 0), (0, 0, 0), 1.0))
    path = write_log(tmp_path / "a.log", lines)
    (scan,) = [r.scan for r in read_carmen(path) if isinstance(r, CarmenScan)]
    assert np.isinf(scan.ranges[:10]).all() and np.isfinite(scan.ranges[10:]).all()
