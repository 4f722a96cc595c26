"""Unit tests of ndt2d_mapping.trajectory: TUM files, association, SE(2) alignment, ATE
and relation error, checked against independent computations with 3×3 homogeneous
matrices and an SVD (Umeyama) fit.  No ROS master needed."""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from ndt2d_mapping import se2
from ndt2d_mapping.commands import evaluate_map
from ndt2d_mapping.errors import TrajectoryError
from ndt2d_mapping.trajectory import (Trajectory, absolute_trajectory_error, align_se2, associate, evaluate,
                                      read_tum, relation_errors, write_tum)


# ------------------------------------------------------------- independent maths
def matrix(pose):
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def angle_of(m):
    return math.atan2(m[1, 0], m[0, 0])


def umeyama_svd(source, target):
    """Rigid 2D fit target ≈ R·source + t by the SVD of the cross-covariance (Umeyama
    1991), reflection excluded: (3×3 matrix of the transform)."""
    ps, qs = source - source.mean(0), target - target.mean(0)
    u, _, vt = np.linalg.svd(qs.T @ ps)
    d = np.diag([1.0, np.sign(np.linalg.det(u @ vt))])
    r = u @ d @ vt
    m = np.eye(3)
    m[:2, :2] = r
    m[:2, 2] = target.mean(0) - r @ source.mean(0)
    return m


def random_walk(n, seed=0, step=0.3):
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.3, n))
    x = np.cumsum(step * np.cos(yaw))
    y = np.cumsum(step * np.sin(yaw))
    return np.column_stack([x, y, se2.wrap(yaw)])


# --------------------------------------------------------------------- TUM files
def test_tum_round_trip_to_the_printed_precision(tmp_path):
    rng = np.random.default_rng(1)
    n = 40
    stamps = np.round(1134860000.0 + 0.05 * np.arange(n), 6)     # CSAIL-like synthetic clock
    stamps[:3] = [1134859999.5, 1134859999.75, 1134859999.999999]
    poses = np.column_stack([rng.uniform(-80, 80, n), rng.uniform(-80, 80, n), rng.uniform(-math.pi, math.pi, n)])
    poses[:6, 2] = [math.pi - 1e-12, -math.pi, -math.pi + 1e-12, math.pi - 1e-7, -math.pi + 1e-7, 0.0]
    path = str(tmp_path / "t.tum")
    write_tum(path, stamps, poses, ["a comment"])
    back = read_tum(path)
    assert back.source == path and len(back) == n
    assert np.array_equal(back.stamps, stamps)                 # shortest exact form: bit for bit
    assert np.abs(back.poses[:, :2] - poses[:, :2]).max() <= 5e-10   # 9 decimals
    assert np.abs(se2.wrap(back.poses[:, 2] - poses[:, 2])).max() < 3e-9
    assert np.all(back.poses[:, 2] >= -math.pi) and np.all(back.poses[:, 2] < math.pi)
    lines = open(path).read().splitlines()
    assert lines[0].startswith("#") and lines[1] == "# a comment"
    fields = [line.split() for line in lines[2:]]
    assert all(len(f) == 8 and f[3] == f[4] == f[5] == "0.0" for f in fields)
    # The quaternion is the yaw's, (0, 0, sin(yaw/2), cos(yaw/2)), with yaw in [-pi, pi): w >= 0.
    q = np.array([[float(v) for v in f[6:]] for f in fields])
    half = se2.wrap(poses[:, 2]) / 2
    assert np.allclose(q, np.column_stack([np.sin(half), np.cos(half)]), atol=6e-10) and np.all(q[:, 1] >= 0)


def test_read_tum_takes_other_writers_files(tmp_path):
    yaw = 2.5
    text = ("# timestamp x y z qx qy qz qw\n\n"
            "1.5\t1.0 2.0 0.7 0 0 {} {}   # z ignored, trailing comment\n"
            "1.6e0 -1 -2 0 0 0 {} {}\n"                      # q and -q: the same rotation
            "2 3 4 0 0 0 0.70710 0.70711\n").format(math.sin(yaw / 2), math.cos(yaw / 2),
                                                     -math.sin(yaw / 2), -math.cos(yaw / 2))
    path = tmp_path / "other.tum"
    path.write_text(text)
    t = read_tum(str(path))
    assert np.array_equal(t.stamps, [1.5, 1.6, 2.0])
    assert t.poses[0] == pytest.approx([1.0, 2.0, yaw]) and t.poses[1] == pytest.approx([-1, -2, yaw])
    assert t.poses[2, 2] == pytest.approx(math.pi / 2, abs=1e-4)


@pytest.mark.parametrize("content, line, words", [
    ("1 2 3 0 0 0 0 1\n2 1 1 0 0 0 1\n", 2, "8 numbers"),
    ("1 2 3 0 0 0 0 1\n# c\n2 1 x 0 0 0 0 1\n", 3, "'x' is not a number"),
    ("1 2 nan 0 0 0 0 1\n", 1, "finite"),
    ("1 2 3 0 0 0 0 0.5\n", 1, "not a unit quaternion"),
    ("1 2 3 0 {} 0 0 {}\n".format(math.sin(math.radians(5)), math.cos(math.radians(5))), 1, "tilts the plane"),
    ("1 2 3 0 0 0 0 1\n1 2 3 0 0 0 0 1\n", 2, "is not after line 1"),
    ("2 2 3 0 0 0 0 1\n\n1 2 3 0 0 0 0 1\n", 3, "timestamps must increase"),
])
def test_read_tum_errors_name_the_file_and_line(tmp_path, content, line, words):
    path = tmp_path / "bad.tum"
    path.write_text(content)
    with pytest.raises(TrajectoryError) as error:
        read_tum(str(path))
    assert "{}: line {}:".format(path, line) in str(error.value) and words in str(error.value)


def test_read_tum_empty_and_missing_files(tmp_path):
    (tmp_path / "empty.tum").write_text("# only a comment\n\n")
    with pytest.raises(TrajectoryError, match="empty.tum: no poses"):
        read_tum(str(tmp_path / "empty.tum"))
    with pytest.raises(TrajectoryError, match="missing.tum: cannot open"):
        read_tum(str(tmp_path / "missing.tum"))


def test_write_tum_refuses_what_it_could_not_read_back_and_keeps_the_old_file(tmp_path):
    path = str(tmp_path / "t.tum")
    write_tum(path, [1.0, 2.0], [[0, 0, 0], [1, 0, 0]])
    before = open(path).read()
    with pytest.raises(TrajectoryError, match="pose 1 at t=1.0 is not after pose 0"):
        write_tum(path, [1.0, 1.0], [[0, 0, 0], [1, 0, 0]])
    with pytest.raises(TrajectoryError, match="not finite"):
        write_tum(path, [1.0, 2.0], [[0, 0, 0], [1, np.nan, 0]])
    with pytest.raises(TrajectoryError, match="shape"):
        write_tum(path, [1.0, 2.0, 3.0], [[0, 0, 0], [1, 0, 0]])
    assert open(path).read() == before
    assert sorted(os.listdir(str(tmp_path))) == ["t.tum"]      # no temporary left behind


# -------------------------------------------------------------------- association
def test_association_nearest_within_the_tolerance_both_ways():
    reference = np.arange(10.0)
    estimate = np.array([0.004, 1.0099, 2.5, 3.0, 4.011, 5.0, 5.006, 7.0 - 0.01, 9.0, 11.0])
    a = associate(reference, estimate, 0.01)
    # 4.011 is 11 ms off; 5.0 and 5.006 both reach 5: the nearer (5.0) keeps it.
    assert list(a.reference_indices) == [0, 1, 3, 5, 7, 9] and list(a.estimate_indices) == [0, 1, 3, 5, 7, 8]
    assert a.matched == 6 and a.reference_count == 10 and a.estimate_count == 10
    assert a.largest_difference == pytest.approx(0.01)
    assert "6 of 10 reference and 10 estimated poses matched" in a.describe()
    # The shorter side is the one searched from; the pairs are the same.
    b = associate(estimate[:4], reference, 0.01)
    assert list(b.reference_indices) == [0, 1, 3] and list(b.estimate_indices) == [0, 1, 3]
    c = associate(reference, estimate[:4] + 100, 0.01)
    assert c.matched == 0 and math.isnan(c.largest_difference)
    with pytest.raises(TrajectoryError, match="max_diff"):
        associate(reference, estimate, -1)


# ------------------------------------------------------------------ ATE
def test_alignment_recovers_a_known_transform():
    rng = np.random.default_rng(2)
    points = rng.uniform(-30, 30, (200, 2))
    for transform in ([3.0, -7.0, 2.9], [-0.5, 0.25, -3.1], [100.0, 50.0, 0.0], [0, 0, math.pi / 2]):
        moved = se2.transform_points(np.array(transform), points)
        assert align_se2(points, moved) == pytest.approx(np.array(transform), abs=1e-9)
    # With noise: the same fit as an SVD of the cross-covariance.
    moved = se2.transform_points(np.array([1.0, 2.0, 0.7]), points) + rng.normal(0, 0.5, points.shape)
    fit = align_se2(points, moved)
    m = umeyama_svd(points, moved)
    assert fit == pytest.approx([m[0, 2], m[1, 2], angle_of(m)], abs=1e-9)


def test_ate_of_a_moved_copy_is_zero_and_its_alignment_undoes_the_move():
    truth = random_walk(300, seed=3)
    transform = np.array([12.0, -4.0, 2.2])
    estimate = se2.compose(transform, truth)          # the same path in another frame
    ate = absolute_trajectory_error(truth, estimate)
    assert ate.rmse < 1e-9 and ate.max < 1e-9 and ate.rotation_max_deg < 1e-7 and ate.count == 300
    assert ate.alignment == pytest.approx(se2.inverse(transform), abs=1e-9)
    unaligned = absolute_trajectory_error(truth, estimate, align=False)
    assert unaligned.rmse > 10 and np.array_equal(unaligned.alignment, np.zeros(3))


def test_ate_with_added_noise_equals_an_independent_computation():
    rng = np.random.default_rng(4)
    truth = random_walk(500, seed=5)
    noise = np.column_stack([rng.normal(0, 0.2, (500, 2)), rng.normal(0, 0.05, 500)])
    estimate = se2.compose(np.array([-3.0, 8.0, -1.0]), truth + noise)
    ate = absolute_trajectory_error(truth, estimate)
    # Independently: the SVD fit, then residuals and yaw errors with matrices.
    m = umeyama_svd(estimate[:, :2], truth[:, :2])
    residual = truth[:, :2] - (estimate[:, :2] @ m[:2, :2].T + m[:2, 2])
    distance = np.linalg.norm(residual, axis=1)
    yaw = np.array([angle_of(m @ matrix(e) @ np.linalg.inv(matrix(t))) for e, t in zip(estimate, truth)])
    assert ate.rmse == pytest.approx(math.sqrt(np.mean(distance ** 2)), rel=1e-9)
    assert ate.mean == pytest.approx(distance.mean(), rel=1e-9)
    assert ate.median == pytest.approx(np.median(distance), rel=1e-9)
    assert ate.max == pytest.approx(distance.max(), rel=1e-9)
    assert ate.std == pytest.approx(distance.std(), rel=1e-9)
    assert ate.rotation_rmse_deg == pytest.approx(math.degrees(math.sqrt(np.mean(yaw ** 2))), rel=1e-9)
    assert ate.rotation_mean_deg == pytest.approx(math.degrees(np.mean(np.abs(yaw))), rel=1e-9)
    assert np.allclose(ate.translation_errors, distance, atol=1e-12)
    # The optimum beats the true transform, whose residual is the added noise itself
    # (σ 0.2 m per axis: RMSE ≈ 0.28 m).
    assert ate.rmse <= math.sqrt(np.mean(np.sum(noise[:, :2] ** 2, axis=1))) and 0.25 < ate.rmse < 0.31


# ---------------------------------------------------------------- relation error
def test_relation_errors_match_homogeneous_matrices():
    rng = np.random.default_rng(6)
    truth = random_walk(120, seed=7)
    estimate = se2.compose(np.array([5.0, 1.0, 0.4]), truth + np.column_stack([rng.normal(0, 0.05, (120, 2)),
                                                                               rng.normal(0, 0.02, 120)]))
    results = relation_errors(truth, estimate, steps=(1, 3, 10))
    assert [r.label for r in results] == ["1", "3", "10", "all"]
    pooled_t, pooled_r = [], []
    for k, r in zip((1, 3, 10), results):
        t_err, r_err = [], []
        for i in range(120 - k):
            delta_truth = np.linalg.inv(matrix(truth[i])) @ matrix(truth[i + k])
            delta_est = np.linalg.inv(matrix(estimate[i])) @ matrix(estimate[i + k])
            e = np.linalg.inv(delta_truth) @ delta_est
            t_err.append(np.hypot(e[0, 2], e[1, 2]))
            r_err.append(abs(math.degrees(angle_of(e))))
        t_err, r_err = np.array(t_err), np.array(r_err)
        pooled_t.append(t_err)
        pooled_r.append(r_err)
        assert r.pairs == 120 - k
        assert r.translation_mean == pytest.approx(t_err.mean(), rel=1e-9)
        assert r.translation_rmse == pytest.approx(math.sqrt(np.mean(t_err ** 2)), rel=1e-9)
        assert r.translation_max == pytest.approx(t_err.max(), rel=1e-9)
        assert r.rotation_mean_deg == pytest.approx(r_err.mean(), rel=1e-9)
        assert r.rotation_rmse_deg == pytest.approx(math.sqrt(np.mean(r_err ** 2)), rel=1e-9)
    pooled_t, pooled_r = np.concatenate(pooled_t), np.concatenate(pooled_r)
    assert results[-1].pairs == len(pooled_t) == 119 + 117 + 110
    assert results[-1].translation_mean == pytest.approx(pooled_t.mean(), rel=1e-9)
    assert results[-1].rotation_mean_deg == pytest.approx(pooled_r.mean(), rel=1e-9)
    # The error grows with k (the noise is independent per pose; the relative motion of
    # the random walk, not its noise, grows) but is bounded by the noise: σ 0.05 m per
    # axis per pose, so |Δ| ≈ 0.05·√2·√2 ≈ 0.09 m on average.
    assert 0.06 < results[0].translation_mean < 0.12


def test_relation_error_of_a_perfect_estimate_and_too_few_poses():
    truth = random_walk(8)
    results = relation_errors(truth, se2.compose(np.array([1.0, 2.0, 3.0]), truth), steps=(1, 5, 10))
    assert results[0].translation_max < 1e-9 and results[0].rotation_max_deg < 1e-7
    assert results[1].pairs == 3 and results[2].pairs == 0 and math.isnan(results[2].translation_mean)
    assert results[3].pairs == 7 + 3
    with pytest.raises(TrajectoryError, match="positive integers"):
        relation_errors(truth, truth, steps=(0, 1))


# --------------------------------------------------------------------- evaluation
def write_pair(tmp_path, seed=8, n=200, skip=()):
    rng = np.random.default_rng(seed)
    truth = random_walk(n, seed=seed)
    stamps = 50.0 + 0.2 * np.arange(n)
    estimate = se2.compose(np.array([2.0, -1.0, 0.3]), truth + rng.normal(0, 0.03, (n, 3)))
    keep = np.array([i for i in range(n) if i not in set(skip)])
    truth_path, estimate_path = str(tmp_path / "truth.tum"), str(tmp_path / "est.tum")
    write_tum(truth_path, stamps, truth)
    write_tum(estimate_path, stamps[keep] + 0.003, estimate[keep])
    return truth_path, estimate_path, truth, estimate, keep


def test_evaluate_associates_then_scores(tmp_path):
    truth_path, estimate_path, truth, estimate, keep = write_pair(tmp_path, skip=(10, 11, 50))
    result = evaluate(read_tum(truth_path), read_tum(estimate_path))
    assert result.association.matched == len(keep) == 197
    assert np.array_equal(result.association.reference_indices, keep)
    direct = absolute_trajectory_error(truth[keep], estimate[keep])
    assert result.absolute.rmse == pytest.approx(direct.rmse, abs=1e-8)
    assert result.relations[0].pairs == 196
    values = result.as_dict()
    assert values["association"]["matched"] == 197 and values["ate"]["rmse"] == result.absolute.rmse
    assert [r["step"] for r in values["relation_error"]] == ["1", "2", "5", "10", "all"]


def test_evaluate_says_when_the_clocks_differ(tmp_path):
    truth_path, _, truth, _, _ = write_pair(tmp_path)
    write_tum(str(tmp_path / "late.tum"), 1e6 + np.arange(len(truth)), truth)
    with pytest.raises(TrajectoryError, match="truth.tum and .*late.tum: only 0 poses match by timestamp within .* s .*do not overlap"):
        evaluate(read_tum(truth_path), read_tum(str(tmp_path / "late.tum")))


def test_from_records():
    t = Trajectory.from_records([(1.0, np.array([1, 2, 3])), (2.0, (4.0, 5.0, 6.0))], "x")
    assert np.array_equal(t.stamps, [1.0, 2.0]) and np.array_equal(t.poses, [[1, 2, 3], [4, 5, 6]])
    assert Trajectory.from_records([]).poses.shape == (0, 3)


# ------------------------------------------------------------- evaluate_map command
def run(argv, capsys):
    code = evaluate_map.main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_evaluate_map_trajectory_table_json_and_plot(tmp_path, capsys):
    truth_path, estimate_path, truth, estimate, _ = write_pair(tmp_path)
    expected = evaluate(read_tum(truth_path), read_tum(estimate_path), steps=(1, 4))
    code, out, err = run(["--trajectory", truth_path, estimate_path, "--steps", "1", "4", "--json"], capsys)
    assert code == 0, err
    values = json.loads(out)
    assert values["ate"]["rmse"] == pytest.approx(expected.absolute.rmse, rel=1e-12)
    assert values["relation_error"][1]["step"] == "4"
    assert values["relation_error"][1]["translation_mean"] == pytest.approx(expected.relations[1].translation_mean)
    assert values["association"]["matched"] == 200
    png = tmp_path / "ate.png"
    code, out, err = run(["--trajectory", truth_path, estimate_path, "--plot", png], capsys)
    assert code == 0, err
    assert "RMSE {:.4f}".format(expected.absolute.rmse) in out and "200 of 200 reference" in out
    assert "{:.4f}".format(expected.relations[0].translation_mean) in out and "wrote " + str(png) in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000


def test_evaluate_map_trajectory_errors_exit_2_naming_the_file(tmp_path, capsys):
    truth_path, _, _, _, _ = write_pair(tmp_path)
    bad = tmp_path / "bad.tum"
    bad.write_text("1 2 3 0 0 0 0 1\n2 3 4 0 0 0\n")
    code, _, err = run(["--trajectory", truth_path, bad], capsys)
    assert code == 2 and "{}: line 2: a TUM pose is 8 numbers".format(bad) in err
    with pytest.raises(SystemExit):      # a map and --trajectory do not mix
        run(["some.yaml", "--trajectory", truth_path, truth_path], capsys)
