"""evaluate_map --trajectory on a real-time run: the default tolerance follows the
reference's spacing, and when nothing matches the message says why (both files' stamp
ranges and spacing, the tolerance used, how far apart the nearest stamps are, what to pass)."""
import math

import numpy as np
import pytest

from ndt2d_mapping.commands import evaluate_map
from ndt2d_mapping.errors import TrajectoryError
from ndt2d_mapping.trajectory import Trajectory, auto_max_diff, evaluate, write_tum


def circle(stamps):
    return np.column_stack([np.cos(stamps / 5), np.sin(stamps / 5), np.mod(stamps / 5 + math.pi, 2 * math.pi) - math.pi])


@pytest.fixture
def real_time_run(tmp_path):
    """A truth recorded at 48 Hz and scans at 10 Hz whose stamps fall between its own
    (1/96 s after them): evo's 0.01 s matched none."""
    truth_t = 1000.0 + np.arange(0, 20, 1 / 48.0)
    scan_t = 1000.0 + np.arange(0, 20, 0.1) + 1 / 96.0
    write_tum(str(tmp_path / "truth.tum"), truth_t, circle(truth_t))
    write_tum(str(tmp_path / "est.tum"), scan_t, circle(scan_t))
    return str(tmp_path / "truth.tum"), str(tmp_path / "est.tum")


def test_the_default_tolerance_is_half_the_references_spacing(real_time_run, capsys):
    truth, estimate = real_time_run
    assert evaluate_map.main(["--trajectory", truth, estimate]) == 0
    out = capsys.readouterr().out
    assert "200 of 960 reference and 200 estimated poses matched" in out and "within 0.0104167 s" in out
    assert auto_max_diff(np.arange(0, 10, 1 / 48.0)) == pytest.approx(1 / 96.0)
    assert auto_max_diff(np.arange(0, 100, 10.0)) == 0.5              # bounded
    assert auto_max_diff(np.arange(0, 1, 1e-4)) == 0.001
    assert auto_max_diff([5.0]) == 0.01


def test_nothing_matched_says_why_and_what_to_pass(real_time_run, capsys):
    truth, estimate = real_time_run
    assert evaluate_map.main(["--trajectory", truth, estimate, "--max-diff", "0.001"]) == 2
    err = capsys.readouterr().err
    for words in ("only 0 poses match", "960 poses, t = 1000.000000 ... 1019.979167, one every 0.02083 s",
                  "200 poses", "one every 0.1 s", "within 0.001 s (--max-diff): the reference", "nearest reference stamp lies",
                  "pass --max-diff 0.0094"):
        assert words in err, err


def test_stamps_of_two_clocks_are_named(tmp_path):
    t = 1000.0 + np.arange(0, 10, 0.1)
    reference = Trajectory(t, circle(t), "truth.tum")
    estimate = Trajectory(t + 500.0, circle(t), "est.tum")
    with pytest.raises(TrajectoryError) as info:
        evaluate(reference, estimate)
    message = str(info.value)
    assert "within 0.05 s (the default: half the reference's median spacing)" in message
    assert "do not overlap (490.1 s apart)" in message and "same clock" in message


def test_a_partial_match_is_reported(tmp_path, capsys):
    t = 1000.0 + np.arange(0, 20, 0.1)
    late = np.where(np.arange(len(t)) < 150, t + 0.05, t)     # three quarters of the estimate's stamps half way
    write_tum(str(tmp_path / "truth.tum"), t, circle(t))
    write_tum(str(tmp_path / "est.tum"), late, circle(late))
    evaluate_map.main(["--trajectory", str(tmp_path / "truth.tum"), str(tmp_path / "est.tum"), "--max-diff", "0.01"])
    assert "(few matched:" in capsys.readouterr().out
