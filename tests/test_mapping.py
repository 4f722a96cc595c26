"""Unit tests of the presets and settings (nested sections, old flat keys, errors that
name the key), the one front end (gating, what is counted, max_range, per-ray poses) with
the known-poses back end, and the session (statistics, saved files, summary).  No ROS
master needed."""
from __future__ import annotations

import glob
import math
import os

os.environ.setdefault("MPLBACKEND", "Agg")   # session.save draws a PNG: no display needed

import numpy as np
import pytest
import yaml

from ndt2d_mapping import settings as schema
from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.frontend import FrontEnd, FrontEndConfig
from ndt2d_mapping.laser_poses import FixedSource, ray_poses
from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.occupancy import render_occupancy
from ndt2d_mapping.poses import PoseHistory
from ndt2d_mapping.presets import (FLAT_KEYS, PRESETS_DIR, Settings, available_presets, generated_files, load_preset,
                                   settings_as_dict, settings_from_dict)
from ndt2d_mapping.reasons import Reason
from ndt2d_mapping.scan import ScanData, scan_points
from ndt2d_mapping.session import Session
from ndt2d_mapping.sim.map_image import read_map_yaml

MOVING, NO_POSE, ROTATING = Reason.MOVING.value, Reason.NO_POSE.value, Reason.ROTATING.value
LENGTH_MISMATCH, NO_VALID_RANGES = Reason.LENGTH_MISMATCH.value, Reason.NO_VALID_RANGES.value
ZERO_INCREMENT = Reason.ZERO_INCREMENT.value


def known_poses(**sections) -> Settings:
    """The known_poses preset with nested overrides, e.g. cells={"min_points": 2}."""
    return load_preset("known_poses", sections)


def moving(pose, linear: float = 0.0, angular: float = 0.0) -> FixedSource:
    """A scan's source: ``pose`` for every ray, the robot moving at (linear, angular)."""
    history = PoseHistory()
    history.append(0.0, tuple(pose), (linear, angular))
    return FixedSource(pose, history)

PACKAGE = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def make_scan(ranges, angle_min=0.0, angle_increment=math.radians(0.5), stamp=1.0, **kwargs) -> ScanData:
    ranges = np.asarray(ranges, dtype=float)
    return ScanData(stamp, ranges, angle_min, angle_min + angle_increment * (len(ranges) - 1), angle_increment,
                    **kwargs)


# ---------------------------------------------------------------- presets
# What the thesis summary documents for each variant (and the default that improves on them).
DOCUMENTED = {
    "thesis_unconstrained": {"cells.line_fit": "extreme_points", "cells.cell_update": "thesis", "cells.min_points": 2,
                             "frontend.pose_source": "odom", "frontend.gating": "none", "cells.ellipse_sigma": 3.0,
                             "cells.cell_size": 0.5, "backend": "known_poses"},
    "thesis_constrained": {"cells.line_fit": "least_squares", "cells.cell_update": "thesis", "cells.min_points": 10,
                           "frontend.pose_source": "odom", "frontend.gating": "no_rotation",
                           "cells.ellipse_sigma": 3.0, "cells.cell_size": 0.5, "backend": "known_poses"},
    "thesis_stationary": {"cells.line_fit": "least_squares", "cells.cell_update": "window", "cells.window_size": 5,
                          "cells.min_points": 10, "frontend.pose_source": "odom", "frontend.gating": "stationary_only",
                          "cells.ellipse_sigma": 3.0, "cells.cell_size": 0.5, "backend": "known_poses"},
    "known_poses": {"cells.line_fit": "pca", "cells.cell_update": "exact", "frontend.pose_source": "tf",
                    "frontend.gating": "none", "cells.cell_size": 0.5, "backend": "known_poses"},
    "default": {"cells.line_fit": "pca", "cells.cell_update": "exact", "frontend.pose_source": "tf",
                "frontend.gating": "none", "cells.cell_size": 0.5, "backend": "slam", "loop_closure.enabled": True},
}


def test_the_presets_exist():
    files = sorted(glob.glob(os.path.join(PACKAGE, "config", "presets", "*.yaml")))
    names = {os.path.splitext(os.path.basename(f))[0] for f in files}
    assert names == set(DOCUMENTED)
    assert set(available_presets()) == names
    assert os.path.samefile(PRESETS_DIR, os.path.join(PACKAGE, "config", "presets"))


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_load_preset_gives_the_file_values(name):
    path = os.path.join(PACKAGE, "config", "presets", name + ".yaml")
    with open(path) as stream:
        values = schema.flatten(yaml.safe_load(stream))
    config = load_preset(name)
    flat = schema.flatten(settings_as_dict(config, node=True))
    for key, value in values.items():
        assert flat[key] == value, key
    assert config.preset == name
    for key, value in DOCUMENTED[name].items():
        assert flat[key] == value, key
    # Keys a preset leaves out keep the built-in defaults: a preset is overrides of the defaults.
    defaults = schema.flatten(settings_as_dict(Settings(), node=True))
    for key in set(flat) - set(values) - {"preset"}:
        assert flat[key] == defaults[key], key
    # By path, the same configuration.
    assert load_preset(path) == config


def test_default_yaml_and_the_parameters_page_are_generated_from_the_code():
    for path, expected in generated_files().items():   # python -m ndt2d_mapping.presets --write
        with open(path) as stream:
            assert stream.read() == expected, "{} is stale: run python -m ndt2d_mapping.presets --write".format(path)
    with open(os.path.join(PRESETS_DIR, "default.yaml")) as stream:
        text = stream.read()
    assert load_preset("default") == Settings()
    # Every parameter is preceded by its comment, a line of meaning (and unit where it has one).
    words = " ".join(text.replace("#", " ").split())
    for row_key, _, unit, doc in schema.rows(Settings):
        assert " ".join(doc.replace("\\|", "|").split(" (")[0].split()[:6]) in words, row_key
        if unit:
            assert "[{}]".format(unit) in text


def test_preset_overrides():
    config = load_preset("thesis_constrained", {"cells": {"min_points": 7}, "frontend.max_range": 12,
                                                "gating": "none"})
    assert config.cells.min_points == 7 and config.frontend.gating == "none"      # nested, dotted and flat keys
    assert config.frontend.max_range == 12.0 and isinstance(config.frontend.max_range, float)
    assert config.cells.line_fit == "least_squares"      # the rest of the preset is kept
    with pytest.raises(ConfigError, match="colour"):
        load_preset("default", {"colour": "blue"})
    with pytest.raises(ConfigError, match="cells.min_points"):
        load_preset("default", {"min_points": 1})
    with pytest.raises(ConfigError, match="matcher.colour.*known here: matcher.cell_sizes"):
        load_preset("default", {"matcher.colour": 1})


def test_old_flat_keys_still_load_in_their_sections():
    old = {"cell_size": 0.4, "match_cell_sizes": [2, 1], "loop_kernel": "huber", "scan_matching": False,
           "loop_closure": False, "keyframe_distance": 0.7, "prediction_stddev_xy": 0.05, "match_resolution": 0.2,
           "gating_angular_speed": 0.03, "map_frame": "world"}
    config = settings_from_dict(old)
    assert config.cells.cell_size == 0.4 and config.matcher.cell_sizes == (2.0, 1.0)
    assert config.loop_closure.kernel == "huber" and not config.loop_closure.enabled
    assert config.backend == "known_poses" and config.keyframes.distance == 0.7
    assert config.motion.stddev_xy == 0.05 and config.matcher.query_resolution == 0.2
    assert config.frontend.gating_angular_speed == 0.03 and config.node.map_frame == "world"
    # Every flat key of earlier versions has a place, and that place exists.
    known = set(schema.keys(Settings))
    assert all(target in known for target in FLAT_KEYS.values()), sorted(set(FLAT_KEYS.values()) - known)


def test_unknown_preset_names_the_choices():
    with pytest.raises(ConfigError) as info:
        load_preset("thesis_fastest")
    message = str(info.value)
    assert "thesis_fastest" in message
    for name in DOCUMENTED:
        assert name in message


@pytest.mark.parametrize("text, words", [
    ("cells: {cell_size: 0.5, colour: red}\n", ["cells.colour"]),
    ("colour: red\n", ["colour"]),
    ("cells: {line_fit: ransac}\n", ["cells.line_fit", "ransac"]),
    ("cells: {min_points: 1}\n", ["cells.min_points"]),
    ("cell_size: big\n", ["cells.cell_size"]),
    ("frontend: {gating: sometimes}\n", ["frontend.gating"]),
    ("pose_source: gps\n", ["frontend.pose_source"]),
    ("max_range: -3\n", ["frontend.max_range"]),
    ("ellipse_sigma: 0\n", ["cells.ellipse_sigma"]),
    ("gating_angular_speed: fast\n", ["frontend.gating_angular_speed"]),
    ("cells: {cell_update: exact, line_fit: extreme_points}\n", ["extreme_points"]),
    ("matcher: 3\n", ["matcher", "section"]),
    ("matcher: {cell_sizes: [1, -1]}\n", ["matcher.cell_sizes"]),
    ("backend: slam\ncells: {cell_update: thesis, split_mixed_cells: false}\n", ["cell_update", "known_poses"]),
    ("cell_size: [0.5\n", ["not valid YAML"]),
    ("- 1\n- 2\n", ["mapping of parameters"]),
])
def test_bad_preset_files_name_file_and_parameter(tmp_path, text, words):
    path = tmp_path / "mine.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_preset(str(path))
    assert str(path) in str(info.value)
    for word in words:
        assert word in str(info.value)


def test_config_values_converted_or_refused():
    config = settings_from_dict({"cells": {"cell_size": 1, "max_extent": 100}, "frontend": {"max_range": "inf"},
                                 "matcher": {"translation_tolerance": "1e-4"}})
    assert config.cells.cell_size == 1.0 and isinstance(config.cells.cell_size, float)
    assert config.cells.max_extent == 100.0 and isinstance(config.cells.max_extent, float)
    assert config.frontend.max_range == math.inf
    assert config.matcher.translation_tolerance == 1e-4      # YAML 1.1 reads 1e-4 (no dot) as a string
    for section, key, value in [("cells", "min_points", "ten"), ("cells", "window_size", 2.5),
                                ("frontend", "gating_linear_speed", True), ("frontend", "max_range", float("nan")),
                                ("cells", "cell_size", None), ("cells", "max_extent", "far"),
                                ("keyframes", "distance", float("inf"))]:
        with pytest.raises(ConfigError) as info:
            settings_from_dict({section: {key: value}})
        assert "{}.{}".format(section, key) in str(info.value)


# ---------------------------------------------------------------- gating
def test_gate_reasons_for_each_mode():
    def front(gating):
        return FrontEnd(FrontEndConfig(gating=gating, gating_angular_speed=0.05, gating_linear_speed=0.01), None)

    none = front("none")
    assert none.gate(5.0, 5.0) is None
    no_rotation = front("no_rotation")
    assert no_rotation.gate(0.0, 0.3) == ROTATING
    assert no_rotation.gate(1.0, 0.0) is None           # driving straight is allowed
    assert no_rotation.gate(1.0, 0.05) is None          # at the threshold: not rotating
    assert no_rotation.gate(0.0, 0.0501) == ROTATING
    assert no_rotation.gate(math.inf, math.inf) == NO_POSE    # no odometry to judge by
    stationary = front("stationary_only")
    assert stationary.gate(0.0, 0.3) == ROTATING
    assert stationary.gate(0.2, 0.0) == MOVING
    assert stationary.gate(0.5, 0.5) == ROTATING        # rotation is reported first
    assert stationary.gate(0.01, 0.05) is None
    assert stationary.gate(0.0, 0.0) is None


def test_the_front_end_counts_used_and_skipped_scans():
    session = Session(known_poses(frontend={"gating": "no_rotation"}, cells={"min_points": 2}))
    good = make_scan([1.0, 1.1, np.nan, 1.2, np.inf, 1.3, 1.4, 1.5, 1.6, 1.7])   # 8 valid ranges
    pose = (0.5, -0.5, 0.3)
    assert session.process(good, moving(pose)).reason is None
    assert session.process(good, moving(pose, 1.0, 0.01)).reason is None            # driving straight
    assert session.process(ScanData(1.0, np.ones(5), 0.0, 1.0, 0.5), moving(pose)).reason == LENGTH_MISMATCH
    assert session.process(ScanData(1.0, np.ones(5), 0.0, 0.0, 0.0), moving(pose)).reason == ZERO_INCREMENT
    assert session.process(make_scan([np.nan] * 4), moving(pose)).reason == NO_VALID_RANGES
    assert session.process(good, moving(pose, 0.0, 0.3)).reason == ROTATING
    assert session.process(good, moving(pose, 0.0, 0.4)).reason == ROTATING
    assert session.process(good, None).reason == NO_POSE             # no pose: known poses cannot map it
    session.skip(Reason.QUEUE_FULL)                                  # the node's queue dropped one
    stats = session.statistics()
    assert stats["scans_received"] == 9
    assert stats["scans_used"] == 2
    assert stats["scans_skipped"] == {LENGTH_MISMATCH: 1, ZERO_INCREMENT: 1, NO_VALID_RANGES: 1, ROTATING: 2,
                                      NO_POSE: 1, "queue_full": 1}
    assert stats["points"] == 16 and session.grid.points_seen == 16
    assert stats["points_refused"] == 0
    assert stats["scans_used"] + sum(stats["scans_skipped"].values()) == stats["scans_received"]


def test_max_range_and_refused_points():
    session = Session(known_poses(frontend={"max_range": 3.0}, cells={"max_extent": 100.0, "min_points": 2}))
    assert session.process(make_scan([1.0, 2.0, 3.0, 5.0, 10.0]), moving((0.0, 0.0, 0.0))).reason is None
    assert session.grid.points_seen == 3               # 1, 2 and 3 m; 5 and 10 m are beyond max_range
    # Every valid range beyond max_range: nothing to map, counted as skipped.
    assert session.process(make_scan([4.0, 6.0]), moving((0.0, 0.0, 0.0))).reason == NO_VALID_RANGES
    stats = session.statistics()
    assert stats["scans_used"] == 1 and stats["scans_skipped"] == {NO_VALID_RANGES: 1}
    # From (99.5, 0): a 1 m beam along x lands at 100.5 > max_extent; along y at (99.5, 1) is kept.
    assert session.process(make_scan([1.0, 1.0], 0.0, math.pi / 2), moving((99.5, 0.0, 0.0))).reason is None
    assert session.grid.points_seen == 4
    assert session.statistics()["points_refused"] == 1
    # A pose beyond max_extent is refused before it reaches the map.
    assert session.process(make_scan([1.0, 1.0]), moving((150.0, 0.0, 0.0))).reason == "bad_pose"


def test_per_beam_poses():
    session = Session(known_poses(cells={"min_points": 2}))
    scan = make_scan([1.0, 1.0, 1.0], 0.0, math.pi / 2)
    # Beam i seen from (i, 0) facing 0: points (1, 0), (1, 1), (1, 0)... written out:
    # beam 0: (0, 0) + 1·(cos 0, sin 0) = (1, 0); beam 1: (1, 0) + (cos 90°, sin 90°) = (1, 1);
    # beam 2: (2, 0) + (cos 180°, sin 180°) = (1, 0).
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    assert session.process(scan, FixedSource(poses)).reason is None
    cells = {tuple(v) for v in session.grid.cell_indices().tolist()}
    assert cells == {(2, 0), (2, 2)}
    assert session.grid.cell(2, 0).n_seen == 2


# ---------------------------------------------------------------- deskewing
WALL_X = 2.2
OMEGA, VY, STAMP, BEAMS, SWEEP = 1.0, 0.3, 5.0, 720, 0.1


def true_pose(t):
    """The robot turns at 1 rad/s and drives along the wall at 0.3 m/s (x, y, yaw linear in t)."""
    d = np.asarray(t, dtype=float) - STAMP
    return np.stack(np.broadcast_arrays(0.1, -0.2 + VY * d, 0.3 + OMEGA * d), -1)


def rotating_scan():
    """A 360° scan over 0.1 s of the wall x = 2.2 m, every ray's range computed from the
    pose at its own time."""
    increment = 2 * math.pi / BEAMS
    dt = SWEEP / BEAMS
    ranges = np.full(BEAMS, np.inf)
    for i in range(BEAMS):
        x, y, yaw = true_pose(STAMP + i * dt)
        c = math.cos(yaw - math.pi + i * increment)
        if c > 1e-9 and (WALL_X - x) / c <= 8.0:
            ranges[i] = (WALL_X - x) / c
    return ScanData(STAMP, ranges, -math.pi, -math.pi + increment * (BEAMS - 1), increment, dt, SWEEP, 0.1, 8.0)


def test_per_ray_poses_remove_doubled_walls():
    scan = rotating_scan()
    history = PoseHistory()
    for t in np.arange(STAMP - 0.5, STAMP + 0.6, 0.02):   # odometry at 50 Hz
        history.append(float(t), true_pose(t), (VY, OMEGA))
    poses = ray_poses(scan, history)
    assert poses.shape == (BEAMS, 3)
    np.testing.assert_allclose(poses, true_pose(STAMP + scan.time_increment * np.arange(BEAMS)), atol=1e-9)
    deskewed, index = scan_points(scan, poses)
    assert len(index) > 200
    assert np.abs(deskewed[:, 0] - WALL_X).max() < 0.01
    # The thesis: one pose (the latest odometry) for the whole 0.1 s sweep.
    skewed, _ = scan_points(scan, poses[-1])
    assert np.abs(skewed[:, 0] - WALL_X).max() > 0.10
    # In the map: deskewed, every cell is in the wall's column (ix = floor(2.2 / 0.5) = 4) and
    # its mean on the wall; with the single pose the wall spreads over neighbouring columns.
    good, bad = Session(known_poses()), Session(known_poses())
    assert good.process(scan, FixedSource(poses)).reason is None
    assert bad.process(scan, FixedSource(poses[-1])).reason is None
    assert set(good.grid.cell_indices()[:, 0].tolist()) == {4}
    assert np.abs(good.grid.parameters().mean[:, 0] - WALL_X).max() < 0.01
    assert len(set(bad.grid.cell_indices()[:, 0].tolist())) > 1
    assert np.abs(bad.grid.parameters().mean[:, 0] - WALL_X).max() > 0.10


def test_ray_poses_single_instant_scan():
    history = PoseHistory()
    history.append(0.0, (0.0, 0.0, 0.0))
    history.append(2.0, (2.0, 4.0, 1.0))
    scan = make_scan([1.0, 2.0], stamp=1.5, time_increment=0.0)
    # At t = 1.5: three quarters of the way: (1.5, 3.0, 0.75).
    np.testing.assert_allclose(ray_poses(scan, history), [1.5, 3.0, 0.75], atol=1e-12)
    with pytest.raises(LookupError):
        ray_poses(make_scan([1.0], stamp=3.0), history)


# ---------------------------------------------------------------- session
def room_scan(pose, stamp, half=2.6, beams=360):
    """A 360° scan from ``pose`` of a square room with walls at x, y = ±half (analytic ranges)."""
    x, y, yaw = pose
    angles = yaw + np.radians(np.arange(beams))
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (half - x) / c, np.where(c < 0, (-half - x) / c, np.inf))
        ty = np.where(s > 0, (half - y) / s, np.where(s < 0, (-half - y) / s, np.inf))
    ranges = np.minimum(tx, ty)
    return make_scan(ranges, 0.0, math.radians(1.0), stamp=stamp, range_max=30.0), ranges, angles


def mapped_session():
    session = Session(known_poses(cells={"min_points": 5, "split_mixed_cells": False}), frame_id="odom")
    points = []
    for i, pose in enumerate([(0.0, 0.0, 0.0), (0.4, 0.1, 0.5), (-0.3, 0.5, 1.0)]):
        scan, ranges, angles = room_scan(pose, float(i))
        assert session.process(scan, FixedSource(pose)).reason is None
        points.append(np.column_stack([pose[0] + ranges * np.cos(angles), pose[1] + ranges * np.sin(angles)]))
    session.process(scan, None)          # no pose: skipped
    return session, np.vstack(points)


def test_session_statistics():
    session, points = mapped_session()
    stats = session.statistics()
    counts = {}
    for x, y in points:
        key = (math.floor(x / 0.5), math.floor(y / 0.5))
        counts[key] = counts.get(key, 0) + 1
    assert stats["cells"] == len(counts)
    assert stats["cells_drawn"] == sum(1 for n in counts.values() if n >= 5)
    assert stats["points"] == len(points) == 3 * 360
    assert stats["scans_received"] == 4 and stats["scans_used"] == 3
    assert stats["scans_skipped"] == {NO_POSE: 1}
    assert stats["points_refused"] == 0
    assert stats["map_bytes"] == session.grid.nbytes() > 0
    # The walls at ±2.6 m and the 3σ ellipses: a bit more than 5.2 m square.
    assert 5.2 <= stats["extent_m"][0] <= 6.0 and 5.2 <= stats["extent_m"][1] <= 6.0
    assert stats["occupancy_grid_bytes_0.05m"] > (5.2 / 0.05) ** 2
    assert session.path.shape == (3, 3)


def test_session_save_writes_the_files_it_reports(tmp_path):
    session, _ = mapped_session()
    path = str(tmp_path / "room.yaml")
    written = session.save(path, title="room")
    assert written == {"map": path, "png": str(tmp_path / "room.png"),
                       "occupancy_pgm": str(tmp_path / "room_occupancy.pgm"),
                       "occupancy_yaml": str(tmp_path / "room_occupancy.yaml")}
    assert sorted(os.listdir(tmp_path)) == ["room.png", "room.yaml", "room_occupancy.pgm", "room_occupancy.yaml"]
    loaded = load_map(path)
    assert len(loaded.grid) == len(session.grid)
    np.testing.assert_allclose(loaded.grid.parameters().mean, session.grid.parameters().mean, atol=1e-12)
    assert loaded.statistics["cells"] == len(session.grid)
    assert loaded.frame_id == "odom"
    with open(written["png"], "rb") as stream:
        assert stream.read(8) == b"\x89PNG\r\n\x1a\n"
    image = read_map_yaml(written["occupancy_yaml"])
    ellipses = render_occupancy(session.grid.parameters(), 0.05, 3.0)
    assert (image.occupied[(ellipses.data == 100)[::-1]]).all()         # every ellipse, and the rays' ends
    expected, _ = session.occupancy(0.05)
    assert np.array_equal(image.occupied, (expected.data == 100)[::-1])
    # Continue the saved map: the same cells.
    again = Session.open(session.settings, path)
    assert again.loaded_from == path and len(again.grid) == len(session.grid)


def test_session_save_without_extras_and_empty_map(tmp_path):
    session, _ = mapped_session()
    assert session.save(str(tmp_path / "only.yaml"), png=False, occupancy=False) == {"map": str(tmp_path / "only.yaml")}
    assert os.listdir(tmp_path) == ["only.yaml"]
    empty = Session(known_poses())
    assert empty.save(str(tmp_path / "empty.yaml"), png=False) == {"map": str(tmp_path / "empty.yaml")}
    assert len(load_map(str(tmp_path / "empty.yaml")).grid) == 0
    assert "cells: 0" in empty.summary()


def test_summary_mentions_cells_and_bytes():
    session, _ = mapped_session()
    stats = session.statistics()
    text = session.summary()
    assert "cells: {} ({} drawn)".format(stats["cells"], stats["cells_drawn"]) in text
    assert "{:,} bytes".format(stats["map_bytes"]) in text
    assert "{:,} bytes".format(stats["occupancy_grid_bytes_0.05m"]) in text
    assert "scans used: 3 of 4" in text and "1 no_pose" in text
