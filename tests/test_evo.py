"""Our ATE and relation error against evo's ``evo_ape`` and ``evo_rpe`` (the field's
reference tools) on the same TUM files.  No ROS master needed; evo is a test dependency
(requirements.txt) on Python >= 3.11.

evo aligns in SE(3) (Umeyama); for a planar trajectory whose best fit is a rotation about
z that is our SE(2) alignment.  (When drift is so large that the trajectory's mirror
image fits better, evo's 3D rotation may flip the plane over — a reflection in 2D — and
report a smaller ATE than any SE(2) alignment; such data are not used here.)
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from ndt2d_mapping import se2
from ndt2d_mapping.trajectory import evaluate, read_tum, write_tum

BIN = os.path.dirname(sys.executable)

if sys.version_info < (3, 11):
    pytest.skip("evo 1.38 needs Python >= 3.11 (not installed on this Python)", allow_module_level=True)


def evo(tool, args, tmp_path):
    """Run an evo command; its statistics (full precision) from --save_results."""
    results = str(tmp_path / "{}-{}.zip".format(tool, len(os.listdir(str(tmp_path)))))
    env = dict(os.environ, HOME=str(tmp_path), MPLBACKEND="Agg")   # evo keeps its settings in ~/.evo
    completed = subprocess.run([os.path.join(BIN, tool)] + [str(a) for a in args] + ["--save_results", results,
                                                                                    "--no_warnings"],
                               env=env, capture_output=True, text=True, timeout=120)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    with zipfile.ZipFile(results) as archive:
        return json.loads(archive.read("stats.json"))


@pytest.fixture
def files(tmp_path):
    rng = np.random.default_rng(11)
    n = 400
    yaw = np.cumsum(rng.normal(0, 0.15, n))
    truth = np.column_stack([np.cumsum(0.25 * np.cos(yaw)), np.cumsum(0.25 * np.sin(yaw)), se2.wrap(yaw)])
    # A drifting estimate in another frame, with some poses missing and a 4 ms clock offset.
    drift = np.column_stack([np.cumsum(rng.normal(0.002, 0.01, (n, 2)), axis=0), np.cumsum(rng.normal(0, 0.004, n))])
    estimate = se2.compose(np.array([3.0, -2.0, 0.8]), truth + drift)
    stamps = 1000.0 + 0.1 * np.arange(n)
    keep = np.setdiff1d(np.arange(n), [7, 8, 9, 100, 250])
    truth_path, estimate_path = tmp_path / "truth.tum", tmp_path / "est.tum"
    write_tum(str(truth_path), stamps, truth)
    write_tum(str(estimate_path), stamps[keep] + 0.004, estimate[keep])
    results = tmp_path / "results"
    results.mkdir()
    return str(truth_path), str(estimate_path), results


def test_ate_matches_evo_ape(files):
    truth_path, estimate_path, results = files
    ours = evaluate(read_tum(truth_path), read_tum(estimate_path)).absolute
    stats = evo("evo_ape", ["tum", truth_path, estimate_path, "--align"], results)
    assert ours.count == 395 and ours.rmse > 0.05
    for key in ("rmse", "mean", "median", "max", "std"):
        assert getattr(ours, key) == pytest.approx(stats[key], rel=1e-6), key
    rotation = evo("evo_ape", ["tum", truth_path, estimate_path, "--align", "--pose_relation", "angle_deg"], results)
    assert ours.rotation_rmse_deg == pytest.approx(rotation["rmse"], rel=1e-5)
    assert ours.rotation_mean_deg == pytest.approx(rotation["mean"], rel=1e-5)


@pytest.mark.parametrize("step", [1, 2, 5, 10])
def test_relation_error_matches_evo_rpe_all_pairs(files, step):
    truth_path, estimate_path, results = files
    ours = evaluate(read_tum(truth_path), read_tum(estimate_path), steps=(step,)).relations[0]
    common = ["tum", truth_path, estimate_path, "--delta", step, "--delta_unit", "f", "--all_pairs"]
    translation = evo("evo_rpe", common + ["--pose_relation", "trans_part"], results)
    rotation = evo("evo_rpe", common + ["--pose_relation", "angle_deg"], results)
    assert ours.pairs == 395 - step
    assert ours.translation_mean == pytest.approx(translation["mean"], rel=1e-6)
    assert ours.translation_rmse == pytest.approx(translation["rmse"], rel=1e-6)
    assert ours.translation_max == pytest.approx(translation["max"], rel=1e-6)
    assert ours.rotation_mean_deg == pytest.approx(rotation["mean"], rel=1e-5)
    assert ours.rotation_rmse_deg == pytest.approx(rotation["rmse"], rel=1e-5)
