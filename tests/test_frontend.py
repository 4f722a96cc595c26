"""The node's path of a scan without ROS - the session's one front end with tf lookups
faked from known poses (a LookupSource), scans from a synthetic room: map -> odom, tilt,
a missing transform, localization, the initial pose, the node's parameters."""
import math
import os

import numpy as np
import pytest

from helpers import cast_segments, furnished_room
from ndt2d_mapping import se2
from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.laser_poses import LookupSource
from ndt2d_mapping.mapfile import load_map
from ndt2d_mapping.nodes.params import parameter_tree, settings_from_params
from ndt2d_mapping.poses import PoseHistory, PoseOutOfRange
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.scan import ScanData
from ndt2d_mapping.session import Session

MOUNT = (0.1, 0.0, 0.0)        # the laser in base_footprint
ANGLES = -math.pi + np.arange(720) * (2 * math.pi / 720)


class FakeTf:
    """odom -> laser from a history of odometry laser poses; base_footprint -> laser fixed;
    a tilt for times in ``tilted`` (s, s) intervals."""

    def __init__(self, odometry_times, odometry_laser_poses, tilted=()):
        self.history = PoseHistory(max_age=1e9, capacity=1 << 14)
        for t, pose in zip(odometry_times, odometry_laser_poses):
            self.history.append(t, tuple(pose))
        self.tilted = tilted

    def __call__(self, fixed, frame, t):
        if (fixed, frame) == ("base_footprint", "laser"):
            return (*MOUNT, 0.0)
        if (fixed, frame) != ("odom", "laser"):
            raise PoseOutOfRange("no transform {} -> {}".format(fixed, frame))
        x, y, yaw = self.history.interpolate([t])[0]
        tilt = 0.2 if any(a <= t <= b for a, b in self.tilted) else 0.0
        return x, y, yaw, tilt


def scan_at(world, pose, stamp, rng):
    ranges = cast_segments(world, pose, ANGLES) + rng.normal(0, 0.01, len(ANGLES))
    return ScanData(stamp=stamp, ranges=ranges, angle_min=-math.pi, angle_max=ANGLES[-1],
                    angle_increment=2 * math.pi / 720, range_min=0.1, range_max=30.0, frame_id="laser")


@pytest.fixture(scope="module")
def drive():
    t = np.linspace(0, 2 * math.pi, 150)
    truth = np.column_stack([2.0 * np.cos(t), 1.3 * np.sin(t), t + math.pi / 2])       # laser poses
    # Odometry with a 3 % scale error and 2 deg/m of yaw drift, starting at the truth.
    steps = se2.between(truth[:-1], truth[1:])
    odometry = [truth[0]]
    for step in steps:
        d = math.hypot(step[0], step[1])
        odometry.append(se2.compose(odometry[-1], (1.03 * step[0], 1.03 * step[1], step[2] + math.radians(2) * d)))
    return 10.0 + 0.1 * np.arange(len(truth)), truth, np.array(odometry)


def run(session, source, stamps, truth, rng, world=None):
    world = furnished_room() if world is None else world
    return [session.process(scan_at(world, pose, stamp, rng), source) for stamp, pose in zip(stamps, truth)]


def test_slam_through_the_front_end_publishes_the_correction(drive):
    stamps, truth, odometry = drive
    session = Session(load_preset("default"), "map")
    outcomes = run(session, LookupSource(FakeTf(stamps, odometry), "odom", "base_footprint"), stamps, truth,
                   np.random.default_rng(1))
    assert all(o.reason is None for o in outcomes)
    poses = np.array([o.pose for o in outcomes])
    assert se2.distance(poses, truth).max() < 0.05           # the map frame holds the truth ...
    assert se2.distance(odometry[-1], truth[-1]) > 0.3       # ... the odometry drifted
    # map -> odom turns the odometry into the estimate: map pose = (map -> odom) ⊕ odometry pose.
    np.testing.assert_allclose(se2.compose(session.backend.map_to_odom, odometry[-1]), outcomes[-1].pose, atol=1e-6)
    np.testing.assert_allclose(outcomes[-1].odom_pose, odometry[-1], atol=1e-9)
    graph = session.backend.pose_graph()
    assert graph is not None and len(graph[0]) >= 5 and all(kind in ("odometry", "loop") for _, _, kind in graph[1])
    changes = session.backend.take_changes()
    assert changes.reset and len(changes.slots) == len(session.grid.parametrised_slots()) > 0
    assert not len(session.backend.take_changes().slots)           # taken once
    # Read while the worker is between a keyframe's pose and its edge (the demo's node died
    # of that: an edge to a pose the copied array did not hold yet), the graph is consistent.
    estimator = session.backend.estimator
    count = len(estimator.graph.poses)
    estimator.graph.add_edge(count - 1, count, (0.5, 0.0, 0.0), np.eye(3) * 1e-4)
    poses, edges = session.backend.pose_graph()
    assert len(poses) == count and len(edges) == len(graph[1])
    assert all(i < count and j < count for i, j, _ in edges)


def test_tilted_scans_are_skipped_and_counted(drive):
    stamps, truth, odometry = drive
    session = Session(load_preset("known_poses", {"frontend.max_tilt": 0.1}), "map")
    source = LookupSource(FakeTf(stamps, truth, tilted=[(12.0, 13.0)]), "odom", "base_footprint")
    outcomes = run(session, source, stamps[:60], truth[:60], np.random.default_rng(2))
    tilted = [o for o in outcomes if o.reason == "tilted"]
    assert len(tilted) == sum(1 for t in stamps[:60] if 12.0 <= t <= 13.0) > 5
    assert session.statistics()["scans_skipped"] == {"tilted": len(tilted)}
    # Presets that trust their poses: map -> odom is the identity.
    assert tuple(session.backend.map_to_odom) == (0.0, 0.0, 0.0)


def test_no_transform_is_a_counted_skip(drive):
    stamps, truth, _ = drive
    session = Session(load_preset("known_poses"), "map")
    source = LookupSource(FakeTf(stamps, truth), "elsewhere", "base_footprint")
    outcome = session.process(scan_at(furnished_room(), truth[0], stamps[0], np.random.default_rng(0)), source)
    assert outcome.reason == "no_pose" and session.statistics()["scans_skipped"] == {"no_pose": 1}


def test_localization_from_an_offset_initial_pose(drive, tmp_path):
    stamps, truth, odometry = drive
    mapped = Session(load_preset("default"), "map")
    run(mapped, LookupSource(FakeTf(stamps, truth), "odom", "base_footprint"), stamps, truth, np.random.default_rng(3))
    path = str(tmp_path / "map.yaml")
    mapped.save(path, png=False, occupancy=False)
    session = Session(load_preset("default"), "map", load_map(path), mode="localization")
    cells = len(session.grid)
    # "2D Pose Estimate" of the laser, 0.4 m and 12 deg off.
    assert session.backend.set_pose(se2.compose(truth[0], (0.4, -0.2, math.radians(12))),
                                    np.diag([0.25, 0.25, 0.07])) is None
    outcomes = run(session, LookupSource(FakeTf(stamps, odometry), "odom", "base_footprint"), stamps[:80], truth[:80],
                   np.random.default_rng(4))
    errors = se2.distance(np.array([o.pose for o in outcomes]), truth[:80])
    assert errors[3:].max() < 0.05 and session.statistics()["localization"]["status"] == "tracking"
    assert len(session.grid) == cells and not session.backend.adds_to_map        # localization adds nothing
    np.testing.assert_allclose(se2.compose(session.backend.map_to_odom, odometry[79]), outcomes[-1].pose, atol=1e-6)


def test_node_parameters_are_checked_and_named_as_ros_parameters():
    config = settings_from_params({"mode": "mapping", "max_tilt": 0.1, "show_window": False,
                                   "matcher": {"min_overlap": 0.4}, "loop_min_travel": 12.0})
    assert config.frontend.max_tilt == 0.1 and config.node.map_frame == "map"
    assert config.node.transform_publish_period == 0.05 and not config.node.show_window
    assert config.matcher.min_overlap == 0.4 and config.loop_closure.min_travel == 12.0
    tree = parameter_tree(config)            # what the node writes back to the parameter server
    assert tree["map_frame"] == "map" and tree["matcher"]["min_overlap"] == 0.4 and "node" not in tree
    assert settings_from_params(tree) == config
    for bad, message in [({"mode": "explore"}, "'~mode'"), ({"max_tilt": -1}, "'~frontend/max_tilt'"),
                         ({"show_window": "yes"}, "'~show_window'"), ({"mode": "localization"}, "'~map_file'"),
                         ({"colour": 3}, "unknown.*'~colour'"), ({"transform_publish_period": float("nan")}, "period"),
                         ({"matcher": {"min_overlap": 2}}, "'~matcher/min_overlap'"),
                         ({"preset": "nowhere"}, "nowhere"),
                         ({"publish_map_to_odom": False}, "publish_map_to_odom")]:
        with pytest.raises(ConfigError, match=message):
            settings_from_params(bad)


def test_relative_paths_resolve_against_the_launch_directory(tmp_path):
    config = settings_from_params({"working_directory": str(tmp_path), "map_file": "maps/rooms.yaml",
                                   "save_path": "~/x.yaml", "trajectory_file": "/abs/t.tum"})
    assert config.node.map_file == str(tmp_path / "maps" / "rooms.yaml")
    assert config.node.save_path == os.path.expanduser("~/x.yaml")
    assert config.node.trajectory_file == "/abs/t.tum"


def test_a_missing_base_frame_costs_one_lookup_not_one_per_scan(drive):
    """The laser's mounting (base frame -> laser) missing from tf: the pose source says why
    (the node's outputs then give the laser's own pose), and the lookup (a tf wait in the
    node) is not repeated every scan."""
    stamps, truth, odometry = drive
    tf = FakeTf(stamps, odometry)
    calls = []

    def lookup(fixed, frame, t):
        calls.append((fixed, frame))
        if fixed == "base_footprint":
            raise PoseOutOfRange("tf knows no frame base_footprint")
        return tf(fixed, frame, t)

    source = LookupSource(lookup, "odom", "base_footprint")
    session = Session(load_preset("default"), "map")
    for outcome in run(session, source, stamps[:20], truth[:20], np.random.default_rng(3)):
        assert outcome.reason is None
        with pytest.raises(PoseOutOfRange):
            source.mounting("laser")
    assert calls.count(("base_footprint", "laser")) == 1
    assert "base_footprint" in source.mounting_problem("laser")
    assert session.backend.trajectory()[1].shape == (20, 3)
