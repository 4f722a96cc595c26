"""The SLAM estimator on synthetic worlds (no simulator, no ROS): loop closure against a
known drift, a look-alike room that must not fold the map, laser-only SLAM, a corridor,
bounded keyframes, the map → odom correction."""
import math

import numpy as np

from helpers import box_segments, corridor, furnished_room, scan_points_at
from ndt2d_mapping import se2
from ndt2d_mapping.presets import Settings, settings_from_dict
from ndt2d_mapping.slam.estimator import FAILED, ScanEstimate, SlamEstimator
from ndt2d_mapping.slam.keyframes import KEYFRAME_HEADER_BYTES


def slam(base=None, **flat):
    """The SLAM settings with overrides (flat keys, as presets of earlier versions had them)."""
    return settings_from_dict(flat, base=base)


def ring_world():
    """A 20 × 20 m hall around a 14 × 14 m block: a ring corridor 3 m wide, with
    recesses and pillars along the walls so that no stretch is featureless."""
    segments = [box_segments(0, 0, 20, 20), box_segments(0, 0, 14, 14)]
    rng = np.random.default_rng(42)
    for k in range(16):
        t = rng.uniform(-8, 8)
        centre = [(t, 9.6), (9.6, t), (t, -9.6), (-9.6, t)][k % 4]
        segments.append(box_segments(*centre, rng.uniform(0.3, 0.8), rng.uniform(0.3, 0.8), rng.uniform(0, 1)))
    return np.vstack(segments)


def square_path(half, laps, step, turn_steps=6):
    """Poses around a square of side 2·half (counter-clockwise), turning on the spot at the
    corners, for ``laps`` laps."""
    corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
    poses = []
    for _ in range(int(math.ceil(laps))):
        for k in range(4):
            a, b = np.array(corners[k]), np.array(corners[(k + 1) % 4])
            yaw = math.atan2(b[1] - a[1], b[0] - a[0])
            n = int(round(np.linalg.norm(b - a) / step))
            poses += [(*(a + (b - a) * i / n), yaw) for i in range(n)]
            poses += [(*b, yaw + (math.pi / 2) * t / turn_steps) for t in range(1, turn_steps)]
    return np.array(poses[:int(len(poses) * laps / math.ceil(laps))])


def drifting_odometry(truth, scale=0.0, yaw_per_metre=0.0, seed=0, noise=0.0):
    """Odometry integrated from the true relative motions with a scale error, a yaw bias
    per metre and (optionally) noise proportional to the motion."""
    rng = np.random.default_rng(seed)
    odom = [truth[0].copy()]
    for a, b in zip(truth[:-1], truth[1:]):
        d = se2.between(a, b)
        distance = math.hypot(d[0], d[1])
        step = np.array([d[0] * (1 + scale), d[1] * (1 + scale), d[2] + yaw_per_metre * distance])
        if noise:
            step += rng.normal(0.0, noise, 3) * np.array([distance, distance, abs(d[2]) + distance])
        odom.append(se2.compose(odom[-1], step))
    return np.array(odom)


class DeadReckoning(SlamEstimator):
    """The estimator with a front end that never matches: odometry between keyframes,
    so that only the loop closures can correct anything."""

    def _estimate(self, points, odom, prediction, prior, always=False, times=None):
        return ScanEstimate(prediction, FAILED)


def run(world, truth, odometry, config, beams=360, seed=1, max_range=30.0, kind=SlamEstimator):
    estimator = kind(config)
    rng = np.random.default_rng(seed)
    for k, (pose, odom) in enumerate(zip(truth, odometry if odometry is not None else [None] * len(truth))):
        points = scan_points_at(world, pose, beams=beams, noise=0.01, rng=rng)
        points = points[np.hypot(points[:, 0], points[:, 1]) <= max_range]
        estimator.process(0.1 * k, points, odom)
    return estimator


def trajectory_error(estimator, truth):
    return se2.distance(estimator.trajectory()[1], truth)


def test_loop_closure_removes_the_drift_of_dead_reckoning():
    """A front end that cannot match (every match refused) leaves dead reckoning with a yaw
    bias; the loop closures alone must bring the trajectory back onto the truth."""
    world = ring_world()
    truth = square_path(8.5, 1.3, 0.25)
    odometry = drifting_odometry(truth, scale=0.01, yaw_per_metre=math.radians(0.12))
    config = slam(loop_min_travel=15.0)
    without = run(world, truth, odometry, slam(config, loop_closure=False), kind=DeadReckoning)
    with_loops = run(world, truth, odometry, config, kind=DeadReckoning)
    drift = trajectory_error(without, truth)
    corrected = trajectory_error(with_loops, truth)
    assert with_loops.stats.matched == 0 and with_loops.stats.loops_closed >= 3
    lap = int(len(truth) / 1.3)
    assert drift[lap] > 1.5                       # dead reckoning is off by metres after a lap ...
    assert corrected[lap:].max() < 0.25           # ... the closures bring the revisit onto the truth
    assert np.sqrt(np.mean(corrected ** 2)) < 0.5 * np.sqrt(np.mean(drift ** 2))


def test_scan_matching_and_loops_follow_a_drifting_odometry():
    world = ring_world()
    truth = square_path(8.5, 1.25, 0.1)
    odometry = drifting_odometry(truth, scale=0.03, yaw_per_metre=math.radians(1.0), noise=0.02, seed=4)
    estimator = run(world, truth, odometry, Settings())
    error = trajectory_error(estimator, truth)
    assert se2.distance(odometry[-1], truth[-1]) > 5.0
    assert error.max() < 0.08 and estimator.stats.loops_closed >= 1
    assert sum(estimator.stats.failed.values()) == 0


def two_rooms():
    """Two identical furnished rooms 12 m apart, joined by a corridor (a look-alike)."""
    room = furnished_room()
    corridor_walls = np.array([(5.0, 1.0, 7.0, 1.0), (5.0, 3.0, 7.0, 3.0)])
    other = room + np.array([12.0, 0.0, 12.0, 0.0])
    # Doorways: the rooms' walls facing the corridor are left open between y = 1 and 3.
    return np.vstack([room, other, corridor_walls])


def test_a_look_alike_room_does_not_fold_the_map():
    world = two_rooms()
    # Around room A, through the corridor, around room B (the same furniture, 12 m east).
    loop_a = [(x, y) for x, y in [(-2.5, -1.0), (2.5, -1.0), (2.5, 2.0), (-2.5, 2.0), (-2.5, -1.0), (2.5, -1.0)]]
    way = loop_a + [(4.0, 2.0), (8.0, 2.0), (12.0 - 2.5, 2.0), (12 - 2.5, -1.0), (12 + 2.5, -1.0), (12 + 2.5, 2.0),
                    (12 - 2.5, 2.0), (12 - 2.5, -1.0)]
    poses = []
    for (x0, y0), (x1, y1) in zip(way[:-1], way[1:]):
        n = max(1, int(math.hypot(x1 - x0, y1 - y0) / 0.15))
        yaw = math.atan2(y1 - y0, x1 - x0)
        poses += [(x0 + (x1 - x0) * i / n, y0 + (y1 - y0) * i / n, yaw) for i in range(n)]
    truth = np.array(poses)
    odometry = drifting_odometry(truth, scale=0.01, yaw_per_metre=math.radians(0.3), noise=0.01, seed=2)
    # A search radius that takes room A's keyframes for candidates while the robot is in room B.
    config = slam(loop_min_travel=6.0, loop_search_radius=13.0, loop_max_search_radius=13.0,
                     loop_search_interval=1)
    estimator = run(world, truth, odometry, config)
    attempted = estimator.loops.verified + estimator.loops.rejected
    assert attempted >= 3                          # room A was searched from room B
    assert trajectory_error(estimator, truth).max() < 0.15      # ... and the map was not folded onto it
    for edge in estimator.graph.loops():           # every closure kept is a true one
        true_relative = se2.between(truth[np.searchsorted(estimator.trajectory()[0],
                                                          estimator.keyframes[edge.i].stamp)],
                                    truth[np.searchsorted(estimator.trajectory()[0], estimator.keyframes[edge.j].stamp)])
        assert se2.distance(true_relative, edge.relative) < 0.3


def test_laser_only_slam_with_constant_velocity():
    world = furnished_room()
    t = np.linspace(0, 2 * math.pi, 200)
    truth = np.column_stack([1.8 * np.cos(t), 1.2 * np.sin(t), t + math.pi / 2])
    estimator = run(world, truth, None, Settings())
    assert estimator.stats.matched >= 190
    # Without odometry the map frame is the first scan's: compare in that frame.
    in_first_frame = se2.between(truth[0], truth)
    assert se2.distance(estimator.trajectory()[1], in_first_frame).max() < 0.05


def test_a_corridor_keeps_the_odometry_along_its_axis():
    world = corridor(length=80.0, width=2.0)
    x = np.arange(0.0, 20.0, 0.1)
    truth = np.column_stack([x, np.full_like(x, 0.2), np.zeros_like(x)])
    odometry = drifting_odometry(truth, scale=0.03)
    estimator = run(world, truth, odometry, slam(loop_closure=False), max_range=10.0)
    stamps, poses = estimator.trajectory()
    assert estimator.stats.degenerate >= 0.8 * estimator.stats.matched
    np.testing.assert_allclose(poses[:, 0], odometry[:, 0], atol=0.05)     # no sliding back, no jump ahead
    np.testing.assert_allclose(poses[:, 1], truth[:, 1], atol=0.03)        # across the corridor: the walls
    assert np.abs(poses[:, 2]).max() < math.radians(0.5)


def test_keyframes_are_bounded_and_map_to_odom_is_consistent():
    world = furnished_room()
    truth = np.column_stack([np.linspace(-2, 2, 60), np.linspace(-1, 1, 60), np.linspace(0, 1.5, 60)])
    odometry = drifting_odometry(truth, scale=0.02, yaw_per_metre=math.radians(2))
    config = slam(keyframe_max_points=100, keyframe_distance=0.3)
    estimator = run(world, truth, odometry, config, beams=720)
    assert len(estimator.keyframes) >= 5
    for frame in estimator.keyframes.frames:
        assert len(frame.points) <= 100 and frame.points.dtype == np.float32
        assert frame.nbytes <= 8 * 100 + KEYFRAME_HEADER_BYTES
    # map pose = (map -> odom) ⊕ odometry pose, for the latest scan.
    np.testing.assert_allclose(se2.compose(estimator.map_to_odom, odometry[-1]), estimator.pose, atol=1e-9)
    # The first scan's pose is its odometry: the map frame starts at the odometry frame.
    np.testing.assert_allclose(estimator.trajectory()[1][0], odometry[0], atol=1e-12)


def test_a_saved_map_is_continued_and_joined_to_the_old_graph():
    world = ring_world()
    truth = square_path(8.5, 1.2, 0.1)
    odometry = drifting_odometry(truth, scale=0.02, yaw_per_metre=math.radians(0.5), noise=0.01, seed=5)
    half = len(truth) // 2
    first = run(world, truth[:half], odometry[:half], Settings())
    state = first.state()
    assert len(state["stamps"]) == len(first.keyframes) and state["points"].dtype == np.float32
    # The mapping restarts (the odometry frame goes on): the saved map -> odom carries the pose over.
    second = SlamEstimator.from_state(Settings(), state)
    np.testing.assert_allclose(second.keyframe_poses, first.keyframe_poses, atol=1e-6)
    rng = np.random.default_rng(9)
    for k in range(half, len(truth)):
        second.process(0.1 * k, scan_points_at(world, truth[k], beams=360, noise=0.01, rng=rng), odometry[k])
    old = len(first.keyframes)
    assert len(second.keyframes) > old
    # The first new keyframe is joined to an old one (one graph), and the continued trajectory stays on the truth.
    assert any(e.j == old and e.i < old for e in second.graph.edges)
    stamps, poses = second.trajectory()
    assert se2.distance(poses, truth[half:]).max() < 0.1
    # The old keyframes are still there (at most nudged by the new constraints).
    assert se2.distance(second.keyframe_poses[:old], first.keyframe_poses).max() < 0.1


def test_relocalize_after_the_odometry_restarted():
    world = ring_world()
    truth = square_path(8.5, 0.6, 0.1)
    first = run(world, truth, truth, Settings())
    second = SlamEstimator.from_state(Settings(), first.state())
    # A reboot: the odometry starts again at (0, 0, 0); the user gives the pose 0.4 m / 10° off.
    start = 40
    second.relocalize(se2.compose(truth[start], (0.4, -0.3, math.radians(10))))
    rng = np.random.default_rng(2)
    odometry = se2.between(truth[start], truth[start:])
    for k, pose in enumerate(truth[start:start + 30]):
        estimate = second.process(100.0 + 0.1 * k, scan_points_at(world, pose, beams=360, noise=0.01, rng=rng),
                                  odometry[k])
    assert se2.distance(estimate.pose, truth[start + 29]) < 0.05
    assert se2.angle_difference(estimate.pose, truth[start + 29]) < math.radians(1)


def test_localization_converges_from_an_offset_start_and_recovers_when_kidnapped():
    from ndt2d_mapping.slam.localizer import LOST, TRACKING, Localizer

    world = ring_world()
    truth = square_path(8.5, 1.0, 0.1)
    mapped = run(world, truth, truth, Settings())
    localizer = Localizer(mapped.map_points(), mapped.matcher)
    rng = np.random.default_rng(6)
    route = square_path(8.5, 1.0, 0.1)[200:400]           # along two sides of the ring
    odometry = drifting_odometry(route, scale=0.02, yaw_per_metre=math.radians(1.0), seed=3)
    localizer.set_pose(se2.compose(route[0], (0.5, 0.0, math.radians(15))))
    errors = []
    for k, (pose, odom) in enumerate(zip(route, odometry)):
        estimate = localizer.process(scan_points_at(world, pose, beams=360, noise=0.01, rng=rng), odom)
        errors.append((se2.distance(estimate.pose, pose), se2.angle_difference(estimate.pose, pose)))
    errors = np.array(errors)
    assert errors[5:, 0].max() < 0.1 and errors[5:, 1].max() < math.radians(2)    # converged within 5 scans
    assert localizer.status == TRACKING and localizer.failed == 0
    # Kidnapped: turned by 40° and carried 1 m on without the odometry noticing.  The matches
    # fail, the pose is reported lost, the uncertainty grows and a recovery search finds it.
    here = route[-1]
    moved = se2.compose(here, (1.0, 0.3, math.radians(40)))
    statuses = []
    for k in range(60):
        estimate = localizer.process(scan_points_at(world, moved, beams=360, noise=0.01, rng=rng), odometry[-1])
        statuses.append(estimate.status)
    assert LOST in statuses and localizer.recoveries >= 1
    assert statuses[-1] == TRACKING
    assert se2.distance(estimate.pose, moved) < 0.1 and se2.angle_difference(estimate.pose, moved) < math.radians(2)


def test_skew_correction_straightens_a_keyframe_bent_by_wobbling_odometry():
    """A keyframe whose sweep was de-skewed with odometry that wobbled 1 deg within it
    (0.175 rad/s): with ``skew_correction`` its points join the map straightened, on the
    true walls; without, bent."""
    segments = furnished_room()
    first, second = np.array([0.0, 0.0, 0.0]), np.array([0.6, 0.1, 0.05])
    times = np.arange(720) * (0.1 / 720)
    clean = scan_points_at(segments, second, noise=0.003, rng=np.random.default_rng(4))
    assert len(clean) == 720
    angle = 0.175 * times
    bent = np.column_stack([np.cos(angle) * clean[:, 0] - np.sin(angle) * clean[:, 1],
                            np.sin(angle) * clean[:, 0] + np.cos(angle) * clean[:, 1]])
    truth_points = se2.transform_points(second, clean)
    errors = {}
    for correct in (False, True):
        estimator = SlamEstimator(slam(skew_correction=correct, loop_closure=False))
        estimator.process(0.0, scan_points_at(segments, first, noise=0.003), first, times)
        estimate = estimator.process(1.0, bent, second, times)
        assert estimate.keyframe and estimate.status == "matched"
        assert estimator.stats.skew_corrected == int(correct)
        mapped = estimator.keyframes.points_in_map(estimator.graph.poses, [1])
        nearest = np.sqrt(((mapped[:, None, :] - truth_points[None, :, :]) ** 2).sum(axis=2).min(axis=1))
        errors[correct] = (float(np.mean(nearest)), abs(math.remainder(estimator.graph.poses[1][2] - second[2], 2 * math.pi)))
    assert errors[True][0] < 0.5 * errors[False][0]
    assert errors[True][1] < math.radians(0.15) < errors[False][1]
