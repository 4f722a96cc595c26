"""NDT registration: the score's derivatives, recovery of known offsets, honest failure,
degeneracy in a corridor, 180° scans."""
import math

import numpy as np
import pytest

from helpers import corridor, furnished_room, scan_points_at
from ndt2d_mapping import se2
from ndt2d_mapping.ndt.score import NDTTarget
from ndt2d_mapping.slam.matcher import (INCONSISTENT, LocalMap, MatcherConfig, Prior, match, unskew, voxel_filter,
                                       voxel_indices)


def map_points(segments, poses, **scan):
    """The union of scans from ``poses``, in the map frame (a local map from known poses)."""
    return np.vstack([se2.transform_points(p, scan_points_at(segments, p, **scan)) for p in poses])


@pytest.fixture(scope="module")
def room_map():
    segments = furnished_room()
    poses = [(0.0, 0.0, 0.0), (1.0, -1.0, 0.3), (-1.5, 0.5, -0.4), (2.5, 1.5, 1.0)]
    return segments, LocalMap(map_points(segments, poses, noise=0.01), MatcherConfig())


def test_gradient_and_hessian_match_finite_differences(room_map):
    segments, local = room_map
    rng = np.random.default_rng(1)
    points = voxel_filter(scan_points_at(segments, (0.3, 0.2, 0.1), noise=0.01, rng=rng), 0.1)
    target = local.fine
    pose = np.array([0.33, 0.17, 0.12])
    ev = target.evaluate(points, pose, 2)
    h = np.array([1e-6, 1e-6, 1e-7])
    for k in range(3):
        step = np.zeros(3)
        step[k] = h[k]
        up, down = target.evaluate(points, pose + step, 1), target.evaluate(points, pose - step, 1)
        # The cell assignment is constant within such small steps: central differences are exact to O(h²).
        assert ev.gradient[k] == pytest.approx((up.score - down.score) / (2 * h[k]), rel=1e-4, abs=1e-3)
        np.testing.assert_allclose(ev.hessian[:, k], (up.gradient - down.gradient) / (2 * h[k]), rtol=1e-3, atol=0.5)


def test_target_cells_are_the_sample_statistics():
    rng = np.random.default_rng(2)
    points = np.column_stack([rng.uniform(0.1, 0.4, 50), 0.2 + 0.05 * rng.standard_normal(50)])
    target = NDTTarget(points, 0.5, grids=1, min_points=3, min_stddev=1e-4, min_eigen_ratio=0.0)
    cell = np.flatnonzero(target.valid)
    assert len(cell) >= 1
    inside = target.lookup(points)
    for c in np.unique(inside[1]):
        members = points[inside[0][inside[1] == c]]
        np.testing.assert_allclose(target.mean[c], members.mean(axis=0), atol=1e-12)
        a, b, d = target.inverse[c]
        np.testing.assert_allclose(np.array([[a, b], [b, d]]), np.linalg.inv(np.cov(members.T)), rtol=1e-9)


@pytest.mark.parametrize("offset", [(0.5, 0.0, 0.0), (0.0, -0.5, 0.0), (0.35, 0.35, 0.0), (0.0, 0.0, math.radians(20)),
                                    (0.0, 0.0, math.radians(-20)), (-0.4, 0.3, math.radians(15)),
                                    (0.3, -0.4, math.radians(-18))])
def test_recovers_known_offsets_in_a_room(room_map, offset):
    segments, local = room_map
    truth = np.array([0.4, -0.3, 0.2])
    points = voxel_filter(scan_points_at(segments, truth, noise=0.01, rng=np.random.default_rng(5)), 0.1)
    start = se2.compose(truth, offset)
    result = match(local, points, start, search_yaw=math.radians(25))
    assert result.success, result.reason
    assert se2.distance(result.pose, truth) < 0.03
    assert abs(math.remainder(result.pose[2] - truth[2], 2 * math.pi)) < math.radians(0.5)
    assert result.overlap > 0.8 and not result.degenerate


@pytest.mark.parametrize("rate", [0.1, -0.1, 0.2])
def test_skew_of_a_wobbling_deskew_is_found_and_removed(room_map, rate):
    """A standing robot's 720-ray sweep (0.1 s) de-skewed with odometry that claims a turn
    of ``rate`` rad/s (0.6-1.1 deg over the sweep): each ray turned by rate x its time.
    Matched with the rays' times, the yaw-rate error is found (to the 0.03 rad/s this
    room's local map allows) and the heading is the true one; without them the heading
    takes the bend's average, rate x 0.05 s."""
    segments, local = room_map
    truth = np.array([0.4, -0.3, 0.2])
    clean = scan_points_at(segments, truth, noise=0.005, rng=np.random.default_rng(8))
    assert len(clean) == 720                      # a closed room: every ray returns
    times = np.arange(720) * (0.1 / 720)
    bent = unskew(clean, times, rate)             # what the wrong de-skewing made of it
    index = voxel_indices(bent, 0.1)
    start = se2.compose(truth, (0.05, -0.04, math.radians(1.0)))
    plain = match(local, bent[index], start)
    skewed = match(local, bent[index], start, times=times[index])
    assert plain.success and skewed.success and plain.skew == 0.0
    assert skewed.skew == pytest.approx(-rate, abs=0.03)
    heading = abs(math.remainder(skewed.pose[2] - truth[2], 2 * math.pi))
    bend = abs(rate) * 0.05
    assert heading < 0.25 * bend
    assert abs(math.remainder(plain.pose[2] - truth[2], 2 * math.pi)) > 0.6 * bend
    assert se2.distance(skewed.pose, truth) < 0.01
    # The corrected points: the clean scan again, to 0.03 rad/s x 0.1 s at the room's 6 m.
    fixed = unskew(bent, times, skewed.skew)
    assert np.abs(fixed - clean).max() < 0.03 * 0.1 * 6.5


def test_voxel_indices_are_the_points_voxel_filter_keeps():
    rng = np.random.default_rng(3)
    points = rng.uniform(-5, 5, (2000, 2))
    for size, most in [(0.1, None), (0.5, None), (0.2, 150)]:
        np.testing.assert_array_equal(points[voxel_indices(points, size, most)], voxel_filter(points, size, most))


def test_recovers_offsets_with_180_degree_scans(room_map):
    segments, local = room_map
    truth = np.array([-0.5, 0.4, 0.6])
    points = voxel_filter(scan_points_at(segments, truth, beams=180, fov=math.pi, noise=0.01), 0.1)
    for offset in [(0.4, -0.3, 0.0), (-0.3, 0.0, math.radians(15)), (0.0, 0.3, math.radians(-15))]:
        result = match(local, points, se2.compose(truth, offset), search_yaw=math.radians(25))
        assert result.success, result.reason
        assert se2.distance(result.pose, truth) < 0.05
        assert abs(math.remainder(result.pose[2] - truth[2], 2 * math.pi)) < math.radians(1.0)


def test_fails_honestly_beyond_the_basin(room_map):
    segments, local = room_map
    truth = np.array([0.4, -0.3, 0.2])
    points = voxel_filter(scan_points_at(segments, truth, noise=0.01), 0.1)
    start = se2.compose(truth, (0.0, 0.0, math.radians(120)))
    prior = Prior.diagonal(start, 0.2, math.radians(10))
    result = match(local, points, start, prior)
    # Either it does not find the truth and says so, or it finds it: never a wrong "success".
    close = se2.distance(result.pose, truth) < 0.05 and abs(math.remainder(result.pose[2] - truth[2], 2 * math.pi)) < 0.02
    assert result.success == close or not result.success
    if not result.success:
        np.testing.assert_allclose(result.pose, start)          # the prediction is kept
        np.testing.assert_allclose(result.covariance, prior.covariance)


def test_a_tight_prior_is_not_silently_overruled(room_map):
    """The scan says 0.4 m off, the prior (σ 5 cm) says no: the result is the MAP estimate
    near the prior, or the match is reported inconsistent with the prediction kept; never
    a silent jump to the scan's answer."""
    segments, local = room_map
    truth = np.array([0.4, -0.3, 0.2])
    points = voxel_filter(scan_points_at(segments, truth, noise=0.01), 0.1)
    start = se2.compose(truth, (0.4, 0.0, 0.0))
    prior = Prior.diagonal(start, 0.05, math.radians(2))
    result = match(local, points, start, prior)
    if result.success:
        assert se2.distance(result.pose, start) < 3 * 0.05
        assert result.correction < 9.0
    else:
        assert result.reason == INCONSISTENT
        np.testing.assert_allclose(result.pose, start)
    # Without the prior the same scan is matched to the truth: the prior made the difference.
    free = match(local, points, start)
    assert free.success and se2.distance(free.pose, truth) < 0.03


def test_corridor_is_degenerate_and_does_not_slide():
    segments = corridor()
    poses = [(x, 0.0, 0.0) for x in np.arange(-4.0, 4.5, 1.0)]
    local = LocalMap(map_points(segments, poses, noise=0.01), MatcherConfig())
    truth = np.array([0.3, 0.1, 0.02])
    points = voxel_filter(scan_points_at(segments, truth, noise=0.01, rng=np.random.default_rng(7)), 0.1)
    start = np.array([0.8, 0.25, 0.0])       # 0.5 m off along the corridor, 0.15 m across, 1° off
    prior = Prior.diagonal(start, 0.3, math.radians(5))
    result = match(local, points, start, prior)
    assert result.degenerate
    axis = result.degenerate_directions[0]
    assert abs(axis[0]) > 0.99                # the corridor's axis, x
    assert result.pose[0] == pytest.approx(start[0], abs=0.02)     # kept the prediction along the axis
    assert result.pose[1] == pytest.approx(truth[1], abs=0.02)     # corrected across it
    assert result.pose[2] == pytest.approx(truth[2], abs=math.radians(0.3))
    # The covariance along the axis is the prior's, across it far smaller.
    assert math.sqrt(result.covariance[0, 0]) == pytest.approx(0.3, rel=0.1)
    assert math.sqrt(result.covariance[1, 1]) < 0.05


def test_outliers_do_not_drag_the_match(room_map):
    segments, local = room_map
    truth = np.array([0.0, 0.5, -0.3])
    rng = np.random.default_rng(9)
    points = voxel_filter(scan_points_at(segments, truth, noise=0.01, rng=rng), 0.1)
    # A crowd: 40 % of the points replaced by a blob 1 m ahead of the laser.
    crowd = rng.normal((1.0, 0.0), 0.15, (int(0.4 * len(points)), 2))
    points = np.vstack([points[len(crowd):], crowd])
    result = match(local, points, se2.compose(truth, (0.2, -0.2, 0.1)))
    assert se2.distance(result.pose, truth) < 0.03
