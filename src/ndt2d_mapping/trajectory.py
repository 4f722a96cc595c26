"""Trajectories and their errors: TUM files, association by timestamp, the absolute
trajectory error (ATE) after SE(2) alignment and the relation error of Kümmerle et al.
2009.  numpy only, no rospy; the SE(2) maths is :mod:`ndt2d_mapping.se2`'s.

A trajectory is ``stamps`` (N,) float64 [s], strictly increasing, and ``poses`` (N, 3)
(x [m], y [m], yaw [rad]) in one fixed frame — for this package, the laser's pose.

TUM format (as evo, the TUM RGB-D tools and many SLAM systems read and write it), one
pose a line, ``#`` starts a comment::

    timestamp x y z qx qy qz qw

This is the plane: :func:`write_tum` writes z = 0 and a rotation about z; :func:`read_tum`
takes the yaw of the quaternion, ignores z, and refuses a quaternion that is not a unit
one or tilts the plane by more than ``max_tilt``.

Metrics (``reference`` is the ground truth, ``estimate`` what is measured):

- **ATE**: the estimate is moved by the SE(2) transform (rotation + translation, no
  scale) that minimises the sum of squared distances between matched positions
  (:func:`align_se2`, Umeyama/Horn in closed form), then the translation error of each
  pose is its distance to the reference: RMSE, mean, median, max, std [m]; the rotation
  error is |yaw_aligned − yaw_reference| wrapped [°].
- **Relation error** (Kümmerle et al., "On measuring the accuracy of SLAM algorithms",
  2009): for every pair of poses i and i + k (k = 1, 2, 5, 10 by default; positions in
  the associated sequence, so scan indices when every scan matched), the relative poses
  δ = x_i⁻¹ ⊕ x_{i+k} of both trajectories and their difference δ_est ⊖ δ_ref =
  δ_ref⁻¹ ⊕ δ_est; per k and over all k together (every pair pooled): the mean
  translational error [m] and the mean absolute rotational error [°] (with RMSE, std and
  max).  No alignment is needed: relative poses do not see the frame.  Every pair, not
  only non-overlapping ones: evo's ``evo_rpe --all_pairs``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from . import se2
from .errors import TrajectoryError
from .validation import is_number_text

DEFAULT_MAX_DIFF = 0.01            # s, associate()'s tolerance (evo's max_diff default)
AUTO_MAX_DIFF_BOUNDS = (0.001, 0.5)   # s, evaluate()'s own tolerance: half the reference's spacing, within these
DEFAULT_STEPS = (1, 2, 5, 10)      # k of the relation error
DEFAULT_MAX_TILT = math.radians(1.0)   # rad, a TUM quaternion may tilt the plane by this much
UNIT_QUATERNION_TOLERANCE = 1e-3   # |‖q‖ − 1| accepted (quaternions printed with few digits)

TUM_HEADER = "# TUM trajectory: timestamp [s] x y z [m] qx qy qz qw (laser pose, plane: z = 0, rotation about z)"


@dataclass(frozen=True)
class Trajectory:
    """``stamps`` (N,) [s], strictly increasing; ``poses`` (N, 3) x, y [m], yaw [rad];
    ``source``: the file it came from (for messages)."""

    stamps: np.ndarray
    poses: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return len(self.stamps)

    @classmethod
    def from_records(cls, records: Iterable[Tuple[float, Sequence[float]]], source: str = "") -> "Trajectory":
        """From (stamp, pose (3,)) pairs, e.g. :attr:`~ndt2d_mapping.offline.BuildReport.trajectory`."""
        records = list(records)
        stamps = np.array([float(t) for t, _ in records], dtype=float)
        poses = np.array([np.asarray(p, dtype=float) for _, p in records], dtype=float).reshape(-1, 3)
        return cls(stamps, poses, source)


def _check_arrays(stamps, poses, what: str) -> Tuple[np.ndarray, np.ndarray]:
    stamps = np.asarray(stamps, dtype=float).reshape(-1)
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) != len(stamps):
        raise TrajectoryError("{}: {} stamps need ({}, 3) poses, got shape {}".format(
            what, len(stamps), len(stamps), poses.shape))
    bad = np.flatnonzero(~(np.isfinite(stamps) & np.isfinite(poses).all(axis=1)))
    if len(bad):
        raise TrajectoryError("{}: pose {} is not finite: t={} pose={}".format(what, bad[0], stamps[bad[0]],
                                                                              poses[bad[0]].tolist()))
    steps = np.flatnonzero(np.diff(stamps) <= 0)
    if len(steps):
        i = steps[0] + 1
        raise TrajectoryError("{}: timestamps must increase: pose {} at t={!r} is not after pose {} at t={!r} "
                              "({} such steps)".format(what, i, stamps[i], i - 1, stamps[i - 1], len(steps)))
    return stamps, poses


# ------------------------------------------------------------------------ TUM files
def format_tum_line(stamp: float, pose: Sequence[float]) -> str:
    """One TUM line: the stamp in its shortest exact form, x y to 1 nm, z 0, the
    quaternion of the yaw to 9 decimals (the yaw to ~2e-9 rad)."""
    x, y, yaw = (float(v) for v in pose)
    qx, qy, qz, qw = se2.yaw_to_quaternion(float(se2.wrap(yaw)))
    return "{!r} {:.9f} {:.9f} 0.0 {:.1f} {:.1f} {:.9f} {:.9f}".format(float(stamp), x, y, qx, qy, qz, qw)


def write_tum(path: str, stamps, poses, comments: Sequence[str] = ()) -> None:
    """Write a trajectory as a TUM file, atomically (a crash leaves the old file or none).
    ``stamps`` (N,) [s], strictly increasing; ``poses`` (N, 3) x, y [m], yaw [rad];
    ``comments``: extra ``#`` lines after the header.  Raises TrajectoryError for
    non-finite values or timestamps that do not increase (they could not be read back
    or associated)."""
    from .safe_write import checked_write

    stamps, poses = _check_arrays(stamps, poses, path)
    lines = [TUM_HEADER] + ["# " + c for c in comments]
    lines += [format_tum_line(t, p) for t, p in zip(stamps, poses)]
    with checked_write(path) as stream:
        stream.write("\n".join(lines) + "\n")


def read_tum(path: str, max_tilt: float = DEFAULT_MAX_TILT) -> Trajectory:
    """Read a TUM file (strict): every line that is not blank or a ``#`` comment holds 8
    finite numbers, a unit quaternion (±1e-3) tilting the plane by at most ``max_tilt``
    rad, timestamps strictly increasing; z is ignored, the yaw taken from the
    quaternion.  Raises TrajectoryError naming the file and line."""
    try:
        stream = open(path, "r", errors="replace")
    except OSError as exc:
        raise TrajectoryError("{}: cannot open: {}".format(path, exc.strerror or exc)) from None
    stamps: List[float] = []
    poses: List[Tuple[float, float, float]] = []
    last_line = 0
    with stream:
        for number, line in enumerate(stream, 1):
            text = line.split("#", 1)[0].strip()
            if not text:
                continue
            parts = text.split()
            if len(parts) != 8:
                raise TrajectoryError("{}: line {}: a TUM pose is 8 numbers (timestamp x y z qx qy qz qw), got {} "
                                      "fields".format(path, number, len(parts)))
            try:
                values = [float(v) for v in parts]
            except ValueError:
                bad = next(v for v in parts if not is_number_text(v))
                raise TrajectoryError("{}: line {}: {!r} is not a number".format(path, number, bad)) from None
            if not all(math.isfinite(v) for v in values):
                raise TrajectoryError("{}: line {}: values must be finite, got {}".format(path, number, text))
            t, x, y, _z, qx, qy, qz, qw = values
            norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
                raise TrajectoryError("{}: line {}: the quaternion ({}, {}, {}, {}) is not a unit quaternion "
                                      "(norm {:.6g})".format(path, number, qx, qy, qz, qw, norm))
            tilt = se2.quaternion_tilt(qx, qy, qz, qw)
            if tilt > max_tilt:
                raise TrajectoryError("{}: line {}: the rotation tilts the plane by {:.2f} deg (at most {:.2f} "
                                      "accepted): not a 2D pose".format(path, number, math.degrees(tilt),
                                                                        math.degrees(max_tilt)))
            if stamps and not t > stamps[-1]:
                raise TrajectoryError("{}: line {}: timestamp {!r} is not after line {}'s {!r} (timestamps must "
                                      "increase)".format(path, number, t, last_line, stamps[-1]))
            stamps.append(t)
            poses.append((x, y, float(se2.wrap(se2.quaternion_to_yaw(qx, qy, qz, qw)))))
            last_line = number
    if not stamps:
        raise TrajectoryError("{}: no poses (an empty TUM file)".format(path))
    return Trajectory(np.array(stamps), np.array(poses).reshape(-1, 3), path)


# ---------------------------------------------------------------------- association
@dataclass(frozen=True)
class Association:
    """Which poses of two trajectories were taken at the same time: ``reference[i]``
    with ``estimate[j]`` for (i, j) in zip(reference_indices, estimate_indices), in time
    order."""

    reference_indices: np.ndarray
    estimate_indices: np.ndarray
    reference_count: int
    estimate_count: int
    max_diff: float
    largest_difference: float   # s, over the matched pairs (nan when none matched)

    @property
    def matched(self) -> int:
        return len(self.reference_indices)

    def describe(self) -> str:
        return ("{} of {} reference and {} estimated poses matched by timestamp (within {:g} s; largest "
                "difference {:.3g} s)".format(self.matched, self.reference_count, self.estimate_count, self.max_diff,
                                              self.largest_difference))

    def as_dict(self) -> Dict[str, float]:
        return {"matched": self.matched, "reference_poses": self.reference_count,
                "estimated_poses": self.estimate_count, "max_diff": self.max_diff,
                "largest_difference": self.largest_difference}


def associate(reference_stamps, estimate_stamps, max_diff: float = DEFAULT_MAX_DIFF) -> Association:
    """Match each stamp of the shorter sequence with the nearest of the longer one
    within ``max_diff`` s (evo's ``associate_trajectories``; ties go to the earlier one).
    Unlike evo each pose is used at most once: when two stamps find the same partner,
    the nearer keeps it (the same result whenever stamps are more than 2·max_diff
    apart).  Both sequences increasing."""
    if not (max_diff >= 0 and math.isfinite(max_diff)):
        raise TrajectoryError("max_diff must be a non-negative number of seconds, got {!r}".format(max_diff))
    ref = np.asarray(reference_stamps, dtype=float).reshape(-1)
    est = np.asarray(estimate_stamps, dtype=float).reshape(-1)
    swapped = len(est) < len(ref)
    short, long_ = (est, ref) if swapped else (ref, est)
    if len(short) == 0 or len(long_) == 0:
        empty = np.zeros(0, dtype=int)
        return Association(empty, empty, len(ref), len(est), max_diff, math.nan)
    right = np.clip(np.searchsorted(long_, short), 0, len(long_) - 1)
    left = np.clip(right - 1, 0, len(long_) - 1)
    take_left = np.abs(long_[left] - short) <= np.abs(long_[right] - short)
    partner = np.where(take_left, left, right)
    difference = np.abs(long_[partner] - short)
    keep = np.flatnonzero(difference <= max_diff)
    # One-to-one: for a partner claimed more than once keep the nearest claim.
    order = np.lexsort((difference[keep], partner[keep]))
    claims = keep[order]
    first = np.ones(len(claims), dtype=bool)
    first[1:] = partner[claims][1:] != partner[claims][:-1]
    keep = np.sort(claims[first])
    short_idx, long_idx = keep, partner[keep]
    ref_idx, est_idx = (long_idx, short_idx) if swapped else (short_idx, long_idx)
    largest = float(difference[keep].max()) if len(keep) else math.nan
    return Association(ref_idx.astype(int), est_idx.astype(int), len(ref), len(est), max_diff, largest)


# ------------------------------------------------------------------------------ ATE
def align_se2(source_xy, target_xy) -> np.ndarray:
    """The SE(2) transform T = (x, y, yaw) that minimises Σ‖target_i − T·source_i‖²
    (rotation and translation, no scale), in closed form: with both point sets centred
    on their centroids, yaw = atan2(Σ p×q, Σ p·q) (Umeyama 1991 / Horn 1987 in the
    plane), translation = q̄ − R(yaw)·p̄.  ``source_xy``, ``target_xy``: (N, 2) [m],
    N ≥ 1; for coincident points the rotation is 0."""
    p = np.asarray(source_xy, dtype=float).reshape(-1, 2)
    q = np.asarray(target_xy, dtype=float).reshape(-1, 2)
    if len(p) != len(q) or not len(p):
        raise ValueError("align_se2 needs two equally long, non-empty point sets, got {} and {}".format(len(p), len(q)))
    p_mean, q_mean = p.mean(axis=0), q.mean(axis=0)
    pc, qc = p - p_mean, q - q_mean
    yaw = math.atan2(float(np.sum(pc[:, 0] * qc[:, 1] - pc[:, 1] * qc[:, 0])), float(np.sum(pc * qc)))
    translation = q_mean - se2.rotation(yaw) @ p_mean
    return np.array([translation[0], translation[1], float(se2.wrap(yaw))])


@dataclass(frozen=True)
class AbsoluteError:
    """ATE of matched poses: translation statistics [m] and rotation statistics [°]
    after the alignment ``alignment`` (x [m], y [m], yaw [rad]; zero when not aligned).
    ``translation_errors`` (M,) [m] and ``rotation_errors`` (M,) [rad, signed] per pose;
    ``aligned`` (M, 3): the estimate after the alignment."""

    count: int
    rmse: float
    mean: float
    median: float
    max: float
    std: float
    rotation_rmse_deg: float
    rotation_mean_deg: float
    rotation_max_deg: float
    alignment: np.ndarray
    aligned: np.ndarray = field(repr=False)
    translation_errors: np.ndarray = field(repr=False)
    rotation_errors: np.ndarray = field(repr=False)

    def as_dict(self) -> Dict[str, object]:
        return {"poses": self.count, "rmse": self.rmse, "mean": self.mean, "median": self.median, "max": self.max,
                "std": self.std, "rotation_rmse_deg": self.rotation_rmse_deg,
                "rotation_mean_deg": self.rotation_mean_deg, "rotation_max_deg": self.rotation_max_deg,
                "alignment": {"x": float(self.alignment[0]), "y": float(self.alignment[1]),
                              "yaw_deg": math.degrees(float(self.alignment[2]))}}


def absolute_trajectory_error(reference_poses, estimate_poses, align: bool = True) -> AbsoluteError:
    """ATE of matched (M, 3) poses (row i of both taken at the same time): the estimate
    aligned to the reference by :func:`align_se2` (``align`` False: as it is)."""
    ref = se2.as_pose(reference_poses).reshape(-1, 3)
    est = se2.as_pose(estimate_poses).reshape(-1, 3)
    if len(ref) != len(est) or not len(ref):
        raise TrajectoryError("the ATE needs matched poses, got {} reference and {} estimated".format(len(ref), len(est)))
    transform = align_se2(est[:, :2], ref[:, :2]) if align else np.zeros(3)
    aligned = se2.compose(transform, est)
    errors = np.hypot(aligned[:, 0] - ref[:, 0], aligned[:, 1] - ref[:, 1])
    rotation = se2.wrap(aligned[:, 2] - ref[:, 2])
    rotation_deg = np.degrees(np.abs(rotation))
    return AbsoluteError(len(ref), float(np.sqrt(np.mean(errors ** 2))), float(errors.mean()),
                         float(np.median(errors)), float(errors.max()), float(errors.std()),
                         float(np.sqrt(np.mean(rotation_deg ** 2))), float(rotation_deg.mean()),
                         float(rotation_deg.max()), transform, aligned, errors, rotation)


# ------------------------------------------------------------------- relation error
@dataclass(frozen=True)
class RelationError:
    """Relation error over ``pairs`` pairs (i, i + ``step``); ``step`` None: every k
    together.  Translation [m], rotation (absolute) [°]; nan when there are no pairs."""

    step: Optional[int]
    pairs: int
    translation_mean: float
    translation_rmse: float
    translation_std: float
    translation_max: float
    rotation_mean_deg: float
    rotation_rmse_deg: float
    rotation_std_deg: float
    rotation_max_deg: float

    @property
    def label(self) -> str:
        return "all" if self.step is None else str(self.step)

    def as_dict(self) -> Dict[str, object]:
        return {"step": self.label, "pairs": self.pairs, "translation_mean": self.translation_mean,
                "translation_rmse": self.translation_rmse, "translation_std": self.translation_std,
                "translation_max": self.translation_max, "rotation_mean_deg": self.rotation_mean_deg,
                "rotation_rmse_deg": self.rotation_rmse_deg, "rotation_std_deg": self.rotation_std_deg,
                "rotation_max_deg": self.rotation_max_deg}


def _relation_statistics(step: Optional[int], translation: np.ndarray, rotation_deg: np.ndarray) -> RelationError:
    if not len(translation):
        nan = math.nan
        return RelationError(step, 0, nan, nan, nan, nan, nan, nan, nan, nan)
    return RelationError(step, len(translation), float(translation.mean()), float(np.sqrt(np.mean(translation ** 2))),
                         float(translation.std()), float(translation.max()), float(rotation_deg.mean()),
                         float(np.sqrt(np.mean(rotation_deg ** 2))), float(rotation_deg.std()),
                         float(rotation_deg.max()))


def relation_errors(reference_poses, estimate_poses, steps: Sequence[int] = DEFAULT_STEPS) -> List[RelationError]:
    """Kümmerle et al.'s relation error of matched (M, 3) poses: one
    :class:`RelationError` per k of ``steps`` (pairs (i, i + k), i = 0 … M − k − 1),
    then one over all of them pooled (``step`` None)."""
    ref = se2.as_pose(reference_poses).reshape(-1, 3)
    est = se2.as_pose(estimate_poses).reshape(-1, 3)
    if len(ref) != len(est):
        raise TrajectoryError("the relation error needs matched poses, got {} reference and {} estimated".format(
            len(ref), len(est)))
    steps = list(steps)
    if not steps or any(int(k) != k or k < 1 for k in steps) or len(set(steps)) != len(steps):
        raise TrajectoryError("relation steps must be distinct positive integers, got {}".format(steps))
    results, all_translation, all_rotation = [], [], []
    for k in (int(k) for k in steps):
        if k < len(ref):
            relative_ref = se2.between(ref[:-k], ref[k:])
            relative_est = se2.between(est[:-k], est[k:])
            error = se2.between(relative_ref, relative_est)      # δ_est ⊖ δ_ref
            translation = np.hypot(error[:, 0], error[:, 1])
            rotation = np.degrees(np.abs(error[:, 2]))
        else:
            translation = rotation = np.zeros(0)
        all_translation.append(translation)
        all_rotation.append(rotation)
        results.append(_relation_statistics(k, translation, rotation))
    results.append(_relation_statistics(None, np.concatenate(all_translation), np.concatenate(all_rotation)))
    return results


# ----------------------------------------------------------------------- evaluation
@dataclass(frozen=True)
class TrajectoryEvaluation:
    """An estimate against a reference: the association, the ATE, the relation errors."""

    reference: Trajectory
    estimate: Trajectory
    association: Association
    absolute: AbsoluteError
    relations: Tuple[RelationError, ...]

    def as_dict(self) -> Dict[str, object]:
        return {"reference": self.reference.source, "estimate": self.estimate.source,
                "association": self.association.as_dict(), "ate": self.absolute.as_dict(),
                "relation_error": [r.as_dict() for r in self.relations]}


def median_spacing(stamps) -> float:
    """The median step (s) between consecutive ``stamps`` (nan with fewer than two)."""
    stamps = np.asarray(stamps, dtype=float).reshape(-1)
    return float(np.median(np.diff(stamps))) if len(stamps) > 1 else math.nan


def auto_max_diff(reference_stamps) -> float:
    """The association tolerance when none is given: half the reference's median
    spacing (each estimated pose then pairs with the nearest reference pose whenever the
    reference is denser, and with nothing half way between two), within
    AUTO_MAX_DIFF_BOUNDS.  A trajectory recorded at 48 Hz against scans at 10 Hz: 0.0104 s
    (evo's fixed 0.01 s matched none of them: their stamps lay 1/48 s apart)."""
    low, high = AUTO_MAX_DIFF_BOUNDS
    spacing = median_spacing(reference_stamps)
    return DEFAULT_MAX_DIFF if not math.isfinite(spacing) else min(high, max(low, 0.5 * spacing))


def association_problem(reference: Trajectory, estimate: Trajectory, association: Association) -> str:
    """Why few poses matched, for the user: both files' stamp ranges and spacing, how far
    apart the nearest stamps are, and what to pass instead."""
    ref, est = reference.stamps, estimate.stamps
    lines = ["the reference: {}; the estimate: {}".format(_span(reference), _span(estimate))]
    if len(ref) and len(est):
        overlap = min(ref[-1], est[-1]) - max(ref[0], est[0])
        if overlap < 0:
            lines.append("their stamps do not overlap ({:.6g} s apart): were both written with the same clock "
                         "(a simulated /clock and wall time, a log's own stamps and a synthetic clock)?".format(-overlap))
        index = np.clip(np.searchsorted(ref, est), 1, max(1, len(ref) - 1))
        nearest = np.abs(est - ref[index - 1]) if len(ref) == 1 else np.minimum(np.abs(est - ref[index - 1]),
                                                                                 np.abs(est - ref[index]))
        typical = float(np.median(nearest))
        lines.append("an estimated pose's nearest reference stamp lies {:.3g} s away (median; least {:.3g} s)".format(
            typical, float(nearest.min())))
        if overlap >= 0 and typical > association.max_diff:
            suggestion = float("{:.2g}".format(1.5 * typical))
            lines.append("pass --max-diff {:g} to pair each with its nearest (or give both the same stamps)".format(
                suggestion))
    return "; ".join(lines)


def evaluate(reference: Trajectory, estimate: Trajectory, max_diff: Optional[float] = None,
             steps: Sequence[int] = DEFAULT_STEPS, align: bool = True) -> TrajectoryEvaluation:
    """Associate by timestamp (within ``max_diff`` s; None: :func:`auto_max_diff` of the
    reference), then the ATE (aligned unless ``align`` is False) and the relation errors
    of the matched poses.  Raises TrajectoryError, saying why (association_problem), when
    fewer than two poses match."""
    given = max_diff is not None
    if not given:
        max_diff = auto_max_diff(reference.stamps)
    association = associate(reference.stamps, estimate.stamps, max_diff)
    if association.matched < 2:
        raise TrajectoryError("{} and {}: only {} poses match by timestamp within {:g} s ({}): {}".format(
            reference.source or "reference", estimate.source or "estimate", association.matched, max_diff,
            "--max-diff" if given else "the default: half the reference's median spacing",
            association_problem(reference, estimate, association)))
    ref = reference.poses[association.reference_indices]
    est = estimate.poses[association.estimate_indices]
    return TrajectoryEvaluation(reference, estimate, association, absolute_trajectory_error(ref, est, align),
                                tuple(relation_errors(ref, est, steps)))


def _span(trajectory: Trajectory) -> str:
    if not len(trajectory):
        return "no poses"
    spacing = median_spacing(trajectory.stamps)
    return "{} poses, t = {:.6f} ... {:.6f}{}".format(
        len(trajectory), trajectory.stamps[0], trajectory.stamps[-1],
        ", one every {:.4g} s (median)".format(spacing) if math.isfinite(spacing) else "")
