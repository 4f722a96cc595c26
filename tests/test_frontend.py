"""The data_handle node's pipeline without ROS: tf lookups faked from known poses,
scans from a synthetic room; map -> odom, tilt, gating, localization, the initial pose,
the node's parameters."""
import math
from dataclasses import replace

import numpy as np
import pytest

from helpers import cast_segments, furnished_room
from ndt2d_mapping import se2
from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.mapping import load_preset
from ndt2d_mapping.pipeline import LOCALIZATION, TILTED, PipelineConfig, ScanPipeline, node_config_from_dict
from ndt2d_mapping.poses import PoseHistory, PoseOutOfRange
from ndt2d_mapping.scan import ScanData
from ndt2d_mapping.session import MappingSession
from ndt2d_mapping.slam.localizer import Localizer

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


def run(pipeline, stamps, truth, rng, world=None):
    world = furnished_room() if world is None else world
    return [pipeline.process(scan_at(world, pose, stamp, rng)) for stamp, pose in zip(stamps, truth)]


def test_slam_through_the_pipeline_publishes_the_correction(drive):
    stamps, truth, odometry = drive
    session = MappingSession(load_preset("default"), "map")
    pipeline = ScanPipeline(session, PipelineConfig(), FakeTf(stamps, odometry))
    outcomes = run(pipeline, stamps, truth, np.random.default_rng(1))
    assert all(o.reason is None for o in outcomes)
    poses = np.array([o.pose for o in outcomes])
    assert se2.distance(poses, truth).max() < 0.05           # the map frame holds the truth ...
    assert se2.distance(odometry[-1], truth[-1]) > 0.3       # ... the odometry drifted
    # map -> odom turns the odometry into the estimate: map pose = (map -> odom) ⊕ odometry pose.
    np.testing.assert_allclose(se2.compose(np.array(pipeline.map_to_odom), odometry[-1]), outcomes[-1].pose,
                               atol=1e-6)
    # The robot (base frame) is the laser pose moved back by the mounting.
    np.testing.assert_allclose(se2.compose(pipeline.robot_pose(), MOUNT), outcomes[-1].pose, atol=1e-9)
    graph = pipeline.pose_graph()
    assert graph is not None and len(graph[0]) >= 5 and all(kind in ("odometry", "loop") for _, _, kind in graph[1])
    assert pipeline.changed_cells and pipeline.map_dirty
    # Read while the worker is between a keyframe's pose and its edge (the demo's node died
    # of that: an edge to a pose the copied array did not hold yet), the graph is consistent.
    estimator = session.mapper.estimator
    count = len(estimator.graph.poses)
    estimator.graph.add_edge(count - 1, count, (0.5, 0.0, 0.0), np.eye(3) * 1e-4)
    poses, edges = pipeline.pose_graph()
    assert len(poses) == count and len(edges) == len(graph[1])
    assert all(i < count and j < count for i, j, _ in edges)


def test_tilted_scans_are_skipped_and_counted(drive):
    stamps, truth, odometry = drive
    session = MappingSession(load_preset("known_poses"), "map")
    pipeline = ScanPipeline(session, PipelineConfig(max_tilt=0.1), FakeTf(stamps, truth, tilted=[(12.0, 13.0)]))
    outcomes = run(pipeline, stamps[:60], truth[:60], np.random.default_rng(2))
    tilted = [o for o in outcomes if o.reason == TILTED]
    assert len(tilted) == sum(1 for t in stamps[:60] if 12.0 <= t <= 13.0) > 5
    assert session.mapper.stats.scans_skipped[TILTED] == len(tilted)
    # Presets that trust their poses: map -> odom is the identity.
    assert pipeline.map_to_odom == (0.0, 0.0, 0.0)


def test_no_transform_is_a_counted_skip(drive):
    stamps, truth, _ = drive
    session = MappingSession(load_preset("known_poses"), "map")
    pipeline = ScanPipeline(session, replace(PipelineConfig(), odom_frame="elsewhere"), FakeTf(stamps, truth))
    outcome = pipeline.process(scan_at(furnished_room(), truth[0], stamps[0], np.random.default_rng(0)))
    assert outcome.reason == "no_pose" and pipeline.skipped == {"no_pose": 1}


def test_localization_from_an_offset_initial_pose(drive):
    stamps, truth, odometry = drive
    mapped = MappingSession(load_preset("default"), "map")
    run(ScanPipeline(mapped, PipelineConfig(), FakeTf(stamps, truth)), stamps, truth, np.random.default_rng(3))
    points = mapped.mapper.estimator.map_points()
    display = MappingSession(load_preset("known_poses"), "map")
    localizer = Localizer(points, load_preset("default").slam.matcher())
    pipeline = ScanPipeline(display, PipelineConfig(mode=LOCALIZATION), FakeTf(stamps, odometry), localizer=localizer)
    # "2D Pose Estimate" of the base frame, 0.4 m and 12 deg off.
    base = se2.compose(truth[0], se2.inverse(MOUNT))
    pipeline.laser_frame = "laser"
    pipeline.set_initial_pose(se2.compose(base, (0.4, -0.2, math.radians(12))), np.diag([0.25, 0.25, 0.07]))
    outcomes = run(pipeline, stamps[:80], truth[:80], np.random.default_rng(4))
    errors = se2.distance(np.array([o.pose for o in outcomes]), truth[:80])
    assert errors[3:].max() < 0.05 and localizer.status == "tracking"
    assert len(display.grid) == 0                                  # localization adds nothing
    np.testing.assert_allclose(se2.compose(np.array(pipeline.map_to_odom), odometry[79]), outcomes[-1].pose,
                               atol=1e-6)


def test_node_parameters_are_checked():
    config = node_config_from_dict({"mode": "mapping", "max_tilt": 0.1, "show_window": False})
    assert config.max_tilt == 0.1 and config.map_frame == "map" and config.transform_publish_period == 0.05
    for bad, message in [({"mode": "explore"}, "mode"), ({"max_tilt": -1}, "max_tilt"),
                         ({"show_window": "yes"}, "show_window"), ({"mode": "localization"}, "map_file"),
                         ({"colour": 3}, "unknown"), ({"transform_publish_period": float("nan")}, "period")]:
        with pytest.raises(ConfigError, match=message):
            node_config_from_dict(bad)
    with pytest.raises(ConfigError, match="publish_map_to_odom"):
        ScanPipeline(MappingSession(load_preset("default"), "map"), PipelineConfig(publish_map_to_odom=False),
                     lambda *a: (0, 0, 0, 0))


def test_a_missing_base_frame_costs_one_lookup_not_one_per_scan(drive):
    """The laser's mounting (base frame -> laser) missing from tf: the outputs fall back to
    the laser's pose, and the lookup (a tf wait in the node) is not repeated every scan."""
    stamps, truth, odometry = drive
    tf = FakeTf(stamps, odometry)
    calls = []

    def lookup(fixed, frame, t):
        calls.append((fixed, frame))
        if fixed == "base_footprint":
            raise PoseOutOfRange("tf knows no frame base_footprint")
        return tf(fixed, frame, t)

    pipeline = ScanPipeline(MappingSession(load_preset("default"), "map"), PipelineConfig(), lookup)
    for outcome in run(pipeline, stamps[:20], truth[:20], np.random.default_rng(3)):
        assert outcome.reason is None
        np.testing.assert_allclose(pipeline.robot_pose(), pipeline.pose)    # the laser's own pose
    assert calls.count(("base_footprint", "laser")) == 1
    assert "base_footprint" in pipeline.mounting_problem
    assert pipeline.robot_trajectory()[1].shape == (20, 3)
