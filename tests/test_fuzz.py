"""Property-based fuzzing (hypothesis) of the three readers of untrusted files - the
CARMEN reader, the bag reader, the map-file loader - and of what follows them (mapping,
saving, rasterising).  The properties, whatever the input:

* a reader raises only its own error (LogFormatError, MapFileError), never anything
  else, and never takes the process down (tf2's abort, a segfault);
* what it yields is finite: poses, stamps, cells;
* a map built from it is either refused (nothing to map) or saves and loads back;
* rasters stay within their pixel limit.

No ROS master needed (rosbag's Python API works without one)."""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
import rosbag
import rospy
import yaml
from geometry_msgs.msg import TransformStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import Odometry
from sensor_msgs.msg import LaserScan
from tf2_msgs.msg import TFMessage

from ndt2d_mapping.carmen import CarmenLog, CarmenOdom, CarmenScan, read_carmen
from ndt2d_mapping.errors import LogFormatError, MapFileError
from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.nodes.bag_io import BagLog, bag_records
from ndt2d_mapping.occupancy import occupancy_grid_size, raster_bounds
from ndt2d_mapping.carmen import carmen_scans
from ndt2d_mapping.offline import build
from ndt2d_mapping.mapfile import save_map
from ndt2d_mapping.ndt import NDTGrid
from ndt2d_mapping.session import Session
from ndt2d_mapping.validation import ROS_TIME_MAX

FUZZ = settings(max_examples=int(os.environ.get("FUZZ_EXAMPLES", "40")), deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                       HealthCheck.data_too_large])

# Numbers as a hostile writer would type them.
WILD_TEXT = st.sampled_from(["nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e999", "-0", "0", "4294967296",
                             "1e-320", "0x10", "1_000", "", "x", "9" * 400, "+", "-", ".", "1e", "∞"])
WILD_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                       st.sampled_from([0.0, -0.0, 1e9, -1e9, 1e300, 4294967296.0, 2000.0, 1999.9]))
WILD_FLOAT32 = WILD_FLOAT.map(lambda v: float(np.float32(v)) if not math.isfinite(v) or abs(v) < 3.4e38
                              else math.copysign(3.4e38, v))   # (LaserScan's fields are float32)
NUMBER_TOKEN = st.one_of(WILD_TEXT, st.floats(allow_nan=True, allow_infinity=True).map(repr),
                         st.integers(-10 ** 12, 10 ** 12).map(str), st.floats(-50, 50).map("{:.3f}".format))


def _assert_finite_records(records):
    for record in records:
        if isinstance(record, CarmenScan):
            assert np.isfinite(record.pose).all() and np.isfinite(record.odom_pose).all()
            assert math.isfinite(record.scan.stamp)
        elif isinstance(record, CarmenOdom):
            assert np.isfinite(record.pose).all() and math.isfinite(record.stamp)


def _build_save_load(tmp_path, records, name):
    """Build a map from records; it saves and loads back, or there was nothing to map."""
    session, report = build(load_preset("known_poses"), records, name)
    path = tmp_path / (name + ".yaml")
    if os.path.exists(str(path)):
        os.unlink(str(path))
    if not len(session.grid):
        return session
    session.save(str(path), png=False, occupancy=False)
    loaded = load_map(str(path))
    assert len(loaded.grid) == len(session.grid)
    assert np.isfinite(loaded.trajectory).all()
    cells = loaded.grid.parameters()
    assert np.isfinite(cells.mean).all() and np.isfinite(cells.covariance).all()
    bounds, _ = raster_bounds(cells, 0.05, 3.0, 1_000_000, loaded.trajectory[:, :2] if len(loaded.trajectory) else None)
    if bounds is not None:
        width, height = occupancy_grid_size(bounds, 0.05)
        assert width * height <= 1_000_000 + 2 * (width + height)
    return session


# ------------------------------------------------------------------ CARMEN
@st.composite
def carmen_line(draw):
    kind = draw(st.sampled_from(["FLASER", "FLASER", "FLASER", "ODOM", "PARAM", "NEFF", "text", "binary", "comment"]))
    if kind == "FLASER":
        beams = draw(st.one_of(st.integers(1, 40), st.sampled_from([0, -3, 10 ** 9])))
        declared = draw(st.one_of(st.just(str(beams)), WILD_TEXT))
        count = min(max(beams, 0), 40) + draw(st.integers(-2, 2))
        ranges = draw(st.lists(st.one_of(st.floats(0.0, 30.0).map("{:.3f}".format), NUMBER_TOKEN),
                               min_size=max(0, count), max_size=max(0, count)))
        tail = draw(st.lists(NUMBER_TOKEN, min_size=0, max_size=9))
        return " ".join(["FLASER", declared] + ranges + tail)
    if kind == "ODOM":
        return " ".join(["ODOM"] + draw(st.lists(NUMBER_TOKEN, min_size=0, max_size=10)))
    if kind == "PARAM":
        name = draw(st.sampled_from(["laser_front_laser_fov", "robot_front_laser_max", "robot_frontlaser_offset",
                                     "x"]))
        return "PARAM {} {} h 0".format(name, draw(NUMBER_TOKEN) or "0")
    if kind == "NEFF":
        return "NEFF 1 2 3 4 h 0"
    if kind == "comment":
        return "# " + draw(st.text(max_size=30))
    if kind == "binary":
        return draw(st.binary(max_size=60)).decode("latin-1")
    return draw(st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=60))


@FUZZ
@given(lines=st.lists(carmen_line(), max_size=40), keep_partial=st.booleans())
def test_carmen_reader_on_anything(tmp_path, lines, keep_partial):
    path = tmp_path / "fuzz.log"
    with open(str(path), "w", encoding="utf-8", errors="surrogateescape") as stream:
        stream.write("\n".join(lines))
    log = CarmenLog()
    try:
        records = list(read_carmen(str(path), keep_partial=keep_partial, log=log))
    except LogFormatError as error:
        assert not keep_partial and str(path) in str(error)
        return
    _assert_finite_records(records)
    assert all(len(k) <= 40 for k in log.skipped) and len(log.skipped) <= 101
    _build_save_load(tmp_path, carmen_scans(str(path), keep_partial=True), "carmen")


# ------------------------------------------------------------------ bags
FRAME = st.one_of(st.sampled_from(["laser", "odom", "/laser", "", "/", " ", "base_link", "laser\n", "odom"]),
                  st.text(max_size=10), st.text(min_size=250, max_size=300))


@st.composite
def bag_message(draw, t):
    kind = draw(st.sampled_from(["scan", "scan", "scan", "tf", "tf", "odom"]))
    stamp = rospy.Time.from_sec(t)
    if kind == "scan":
        msg = LaserScan()
        msg.header.stamp = stamp
        msg.header.frame_id = draw(FRAME)
        beams = draw(st.integers(0, 60))
        ok = draw(st.booleans())
        msg.angle_min = -1.0 if ok else draw(WILD_FLOAT32)
        msg.angle_increment = 0.05 if ok else draw(WILD_FLOAT32)
        msg.angle_max = msg.angle_min + msg.angle_increment * (beams - 1) if ok else draw(WILD_FLOAT32)
        msg.time_increment = draw(st.one_of(st.just(1e-4), WILD_FLOAT32))
        msg.range_min, msg.range_max = (0.1, 30.0) if draw(st.booleans()) else (draw(WILD_FLOAT32),
                                                                              draw(WILD_FLOAT32))
        msg.ranges = draw(st.lists(st.one_of(st.floats(0.25, 20.0, width=32), WILD_FLOAT32),
                                   min_size=beams, max_size=beams))
        return "/scan", msg
    if kind == "tf":
        tf = TransformStamped()
        tf.header.stamp = stamp
        tf.header.frame_id, tf.child_frame_id = draw(FRAME), draw(FRAME)
        tf.transform.translation.x = draw(st.one_of(st.floats(-5, 5), WILD_FLOAT))
        tf.transform.translation.y = draw(st.one_of(st.floats(-5, 5), WILD_FLOAT))
        q = draw(st.one_of(st.just((0.0, 0.0, 0.0, 1.0)), st.tuples(WILD_FLOAT, WILD_FLOAT, WILD_FLOAT, WILD_FLOAT)))
        (tf.transform.rotation.x, tf.transform.rotation.y, tf.transform.rotation.z, tf.transform.rotation.w) = q
        return draw(st.sampled_from(["/tf", "/tf_static"])), TFMessage([tf])
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id, msg.child_frame_id = "odom", draw(FRAME)
    msg.pose.pose.position.x = draw(st.one_of(st.floats(-5, 5), WILD_FLOAT))
    msg.pose.pose.orientation.w = draw(st.one_of(st.just(1.0), WILD_FLOAT))
    msg.twist.twist.linear.x = draw(st.one_of(st.just(0.1), WILD_FLOAT))
    return "/odom", msg


@st.composite
def bag_contents(draw):
    t0 = draw(st.one_of(st.just(1000.0), st.floats(0.0, ROS_TIME_MAX - 100.0)))
    count = draw(st.integers(0, 25))
    return [draw(bag_message(t0 + 0.05 * k)) + (t0 + 0.05 * k,) for k in range(count)]


@FUZZ
@given(messages=bag_contents(), fixed_frame=st.sampled_from(["odom", "laser", "map"]), keep_partial=st.booleans())
def test_bag_reader_on_anything(tmp_path, messages, fixed_frame, keep_partial):
    path = tmp_path / "fuzz.bag"
    with rosbag.Bag(str(path), "w") as bag:
        for topic, msg, t in messages:
            bag.write(topic, msg, rospy.Time.from_sec(t))
    log = BagLog()
    try:
        records = list(bag_records(str(path), fixed_frame=fixed_frame, keep_partial=keep_partial, log=log))
    except LogFormatError as error:
        assert str(path) in str(error)
        return
    for scan, _ in records:
        assert math.isfinite(scan.stamp)
    session = _build_save_load(tmp_path, iter(records), "bag")
    assert np.isfinite(session.backend.trajectory()[1]).all()      # every scan mapped had a finite pose


@FUZZ
@given(data=st.binary(max_size=3000), cut=st.integers(0, 4000))
def test_bag_reader_on_damaged_bags(tmp_path, data, cut):
    """A real bag, cut and overwritten with random bytes at a random place."""
    path = tmp_path / "damaged.bag"
    with rosbag.Bag(str(path), "w", chunk_threshold=1500) as bag:
        for k in range(10):
            t = rospy.Time.from_sec(100.0 + 0.1 * k)
            tf = TransformStamped()
            tf.header.stamp, tf.header.frame_id, tf.child_frame_id = t, "odom", "laser"
            tf.transform.rotation.w = 1.0
            bag.write("/tf", TFMessage([tf]), t)
            scan = LaserScan()
            scan.header.stamp, scan.header.frame_id = t, "laser"
            scan.angle_min, scan.angle_increment, scan.angle_max = -1.0, 0.1, 1.0
            scan.range_min, scan.range_max, scan.ranges = 0.1, 30.0, [2.0] * 21
            bag.write("/scan", scan, t)
    raw = bytearray(path.read_bytes())
    at = min(cut, len(raw))
    raw[at:at + len(data)] = data
    path.write_bytes(bytes(raw))
    for keep_partial in (False, True):
        try:
            records = list(bag_records(str(path), keep_partial=keep_partial, log=BagLog()))
        except LogFormatError:
            continue
        session = _build_save_load(tmp_path, iter(records), "damaged")
        assert np.isfinite(session.backend.trajectory()[1]).all()


# ------------------------------------------------------------------ map files
def _valid_map_text(tmp_path, mode="exact") -> str:
    config = load_preset("known_poses", None if mode == "exact" else
                         {"cells": {"cell_update": mode, "split_mixed_cells": False}})
    grid = NDTGrid(config.cells)
    rng = np.random.default_rng(3)
    grid.add_points(np.column_stack([rng.uniform(0, 3, 300), rng.uniform(0, 0.4, 300)]))
    grid.update()
    path = tmp_path / "valid_{}.yaml".format(mode)
    trajectory = np.column_stack([np.linspace(0, 1, 5), np.full(5, 0.5), np.full(5, 0.1)])
    save_map(str(path), grid, config, trajectory=trajectory, force=True)
    return path.read_text()


YAML_JUNK = st.sampled_from(["nan", ".nan", ".inf", "-.inf", "1e999", "-1", "0", "1e12", '"x"', "[]", "{}", "~",
                             "!!python/object:os.system {}", "*a", "&a 1", "[[[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]]",
                             "!!binary aGVsbG8=", "2020-01-01", "yes", "0x7fffffffffffffff", "'" + "a" * 300 + "'",
                             "[1, 2, 3, 4, 5, 6, 7, 8, 9]", "{a: b}", "? [1]\n: 2", "|\n  text"])


@st.composite
def mutated_map(draw, base):
    lines = base.splitlines()
    for _ in range(draw(st.integers(1, 4))):
        operation = draw(st.sampled_from(["replace-value", "replace-line", "truncate", "insert", "duplicate"]))
        if not lines:
            break
        index = draw(st.integers(0, len(lines) - 1))
        if operation == "replace-value":
            tokens = lines[index].replace("[", "[ ").replace(",", " ,").replace("]", " ]").split(" ")
            slots = [i for i, tok in enumerate(tokens) if tok and tok not in "[],-:"]
            if slots:
                tokens[draw(st.sampled_from(slots))] = draw(YAML_JUNK)
            lines[index] = " ".join(tokens).replace("[ ", "[").replace(" ,", ",").replace(" ]", "]")
        elif operation == "replace-line":
            lines[index] = draw(st.one_of(YAML_JUNK, st.text(max_size=40)))
        elif operation == "truncate":
            lines = lines[:index]
        elif operation == "insert":
            lines.insert(index, draw(st.one_of(YAML_JUNK.map(lambda j: "key: " + j), st.text(max_size=40))))
        else:
            lines.insert(index, lines[index])
    return "\n".join(lines) + "\n"


def _load_or_refuse(tmp_path, text, name="fuzz.yaml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    try:
        loaded = load_map(str(path))
    except MapFileError as error:
        assert str(path) in str(error) and len(str(error)) < 2000
        return None
    cells = loaded.grid.parameters()
    assert np.isfinite(cells.mean).all() and np.isfinite(cells.covariance).all()
    assert np.isfinite(loaded.trajectory).all()
    bounds, _ = raster_bounds(cells, 0.05, loaded.config.cells.ellipse_sigma, 1_000_000,
                              loaded.trajectory[:, :2] if len(loaded.trajectory) else None)
    if bounds is not None:
        width, height = occupancy_grid_size(bounds, 0.05)
        assert width * height <= 1_000_000 + 2 * (width + height)
    # What loads can be saved again, and loads back the same.
    again = tmp_path / ("again_" + name)
    Session.open(loaded.config, str(path)).save(str(again), png=False, occupancy=False, force=True)
    assert len(load_map(str(again)).grid) == len(loaded.grid)
    return loaded


@pytest.fixture(scope="module")
def valid_maps(tmp_path_factory):
    folder = tmp_path_factory.mktemp("maps")
    return {mode: _valid_map_text(folder, mode) for mode in ("exact", "thesis", "window")}


@FUZZ
@given(data=st.data(), mode=st.sampled_from(["exact", "thesis", "window"]))
def test_map_loader_on_mutated_maps(tmp_path, valid_maps, data, mode):
    _load_or_refuse(tmp_path, data.draw(mutated_map(valid_maps[mode])))


YAML_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10 ** 20, 10 ** 20), st.floats(), st.text(max_size=20)),
    lambda children: st.one_of(st.lists(children, max_size=6),
                               st.dictionaries(st.text(max_size=10), children, max_size=6)),
    max_leaves=40)


@FUZZ
@given(doc=st.dictionaries(st.sampled_from(["format", "version", "config", "cell_size", "columns", "rows", "cells",
                                            "pending", "history", "trajectory", "statistics", "frame_id", "x"]),
                           YAML_VALUES, max_size=12),
       real=st.booleans())
def test_map_loader_on_random_documents(tmp_path, doc, real):
    if real:
        doc.update({"format": "ndt2d_map", "version": 1})
    _load_or_refuse(tmp_path, yaml.safe_dump(doc))


@FUZZ
@given(data=st.binary(max_size=2000))
def test_map_loader_on_random_bytes(tmp_path, data):
    path = tmp_path / "bytes.yaml"
    path.write_bytes(data)
    with pytest.raises(MapFileError):
        load_map(str(path))


@FUZZ
@given(depth=st.integers(1, 100_000), kind=st.sampled_from(["[", "{a: ", "- "]))
def test_map_loader_on_deep_nesting(tmp_path, depth, kind):
    closing = {"[": "]", "{a: ": "}", "- ": ""}[kind]
    text = (kind * depth + "1" + closing * depth) if kind != "- " else "".join(
        "  " * i + "- " for i in range(min(depth, 5000))) + "1\n"
    path = tmp_path / "deep.yaml"
    path.write_text(text)
    with pytest.raises(MapFileError):
        load_map(str(path))


# ------------------------------------------------------------------ the pose graph of SLAM maps (second probe)
@pytest.fixture(scope="module")
def slam_map_text(tmp_path_factory):
    """A small SLAM map file of the furnished room (keyframes, edges, map_to_odom)."""
    from helpers import cast_segments, furnished_room
    from ndt2d_mapping.laser_poses import FixedSource
    from ndt2d_mapping.scan import ScanData

    angles = -math.pi + np.arange(720) * (2 * math.pi / 720)
    session = Session(load_preset("default"), "map")
    for k in range(30):
        pose = (0.05 * k, 0.02 * k, 0.01 * k)
        ranges = cast_segments(furnished_room(), pose, angles)
        session.process(ScanData(10.0 + 0.1 * k, ranges, -math.pi, angles[-1], 2 * math.pi / 720, range_min=0.1,
                                 range_max=30.0, frame_id="laser"), FixedSource(pose))
    path = tmp_path_factory.mktemp("slam") / "slam.yaml"
    session.save(str(path), png=False, occupancy=False)
    return MapText(path.read_text())


class MapText(str):
    """A map file's text that hypothesis reports by its length, not in full."""

    def __repr__(self) -> str:
        return "<map file text, {} characters>".format(len(self))


def _yaml_float(value: float) -> str:
    text = repr(float(value))
    if "e" in text and "." not in text:
        mantissa, exponent = text.split("e")
        text = mantissa + ".0e" + exponent
    return text.replace("e", "e+") if "e" in text and "e-" not in text and "e+" not in text else text


@FUZZ
@given(data=st.data())
def test_slam_maps_with_wild_pose_graph_values_load_refused_or_continue(tmp_path, slam_map_text, data):
    """F1-F4: any finite number (1e300, 4.9e-324, ...) anywhere in the keyframes, edges
    or map_to_odom: the map is refused (MapFileError naming file and row) or it loads,
    continues (GTSAM never raises) and its next save reads back."""
    from helpers import cast_segments, furnished_room
    from ndt2d_mapping.laser_poses import FixedSource
    from ndt2d_mapping.scan import ScanData

    lines = slam_map_text.split("\n")
    tables = {}
    current = None
    for i, line in enumerate(lines):
        if line in ("keyframes:", "edges:"):
            current = line[:-1]
        elif current and line.startswith("- ["):
            tables.setdefault(current, []).append(i)
        else:
            current = None
    correction = next(i for i, line in enumerate(lines) if line.startswith("map_to_odom: "))
    for _ in range(data.draw(st.integers(1, 3))):
        value = _yaml_float(data.draw(WILD_FLOAT.filter(math.isfinite)))
        where = data.draw(st.sampled_from(["keyframes", "edges", "map_to_odom"]))
        if where == "map_to_odom":
            fields = lines[correction][len("map_to_odom: ["):-1].split(", ")
            fields[data.draw(st.integers(0, 2))] = value
            lines[correction] = "map_to_odom: [" + ", ".join(fields) + "]"
            continue
        row = data.draw(st.sampled_from(tables[where]))
        fields = lines[row][3:-1].split(", ")
        column = data.draw(st.integers(1, 8) if where == "keyframes" else st.integers(2, 10))
        fields[column] = value
        lines[row] = "- [" + ", ".join(fields) + "]"
    path = tmp_path / "wild.yaml"
    path.write_text("\n".join(lines))
    try:
        session = Session.open(load_preset("default"), str(path), frame_id="map")
    except MapFileError as error:
        assert str(error).startswith(str(path) + ": ") and len(str(error)) < 600
        return
    angles = -math.pi + np.arange(720) * (2 * math.pi / 720)
    for k in range(4):
        pose = (1.5 + 0.05 * k, 0.6, 0.3)
        ranges = cast_segments(furnished_room(), pose, angles)
        outcome = session.process(ScanData(20.0 + 0.1 * k, ranges, -math.pi, angles[-1], 2 * math.pi / 720,
                                           range_min=0.1, range_max=30.0, frame_id="laser"), FixedSource(pose))
        assert outcome.reason in (None, "bad_pose")
    again = tmp_path / "again.yaml"
    session.save(str(again), png=False, occupancy=False)
    load_map(str(again))


@FUZZ
@given(values=st.lists(WILD_FLOAT, min_size=9, max_size=9))
def test_a_users_covariance_becomes_one_the_matcher_can_use(values):
    """F3: whatever the /initialpose covariance holds: None (the default uncertainty) or a
    symmetric positive-definite matrix with standard deviations 1 cm - 2 km, 0.5 deg - pi."""
    from ndt2d_mapping.validation import user_pose_covariance

    c = user_pose_covariance(np.array(values).reshape(3, 3), 2000.0)
    if c is None:
        return
    assert np.isfinite(c).all() and np.allclose(c, c.T)
    stddev = np.sqrt(np.diag(c))
    assert (stddev >= np.array([0.01, 0.01, math.radians(0.5)]) * (1 - 1e-9)).all()
    assert (stddev <= np.array([2000.0, 2000.0, math.pi]) * (1 + 1e-9)).all()
    assert np.linalg.eigvalsh(c)[0] > 0


@FUZZ
@given(offers=st.lists(st.tuples(WILD_FLOAT, WILD_FLOAT, WILD_FLOAT, st.floats(0, 0.5)), max_size=50),
       scans=st.lists(st.floats(0, 200), max_size=20))
def test_the_initial_pose_gate_takes_only_bounded_poses(offers, scans):
    """F2, F8: whatever arrives, what the worker is given lies within max_extent, at most
    one a second of wall time."""
    from ndt2d_mapping.initial_pose import InitialPoseGate

    gate = InitialPoseGate(2000.0)
    wall, taken = 0.0, []
    for (x, y, stamp, step) in offers:
        wall += step
        if gate.offer(abs(stamp) if math.isfinite(stamp) else stamp, [x, y, 0.0], None, 100.0, wall) is None:
            taken.append(wall)
        for t in scans[:2]:
            due = gate.due(t)
            if due is not None:
                assert np.isfinite(due[1]).all() and np.abs(due[1][:2]).max() <= 2000.0
    assert all(b - a >= 1.0 for a, b in zip(taken, taken[1:]))
