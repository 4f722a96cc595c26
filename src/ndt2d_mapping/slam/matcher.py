"""NDT scan-to-map registration (Biber & Straßer 2003; Magnusson 2009): Newton's method on
(x, y, θ) with the analytic gradient and Hessian of :class:`~ndt2d_mapping.ndt.score.NDTTarget`.

What it does, and why:

* **coarse to fine** over the local map's NDT at several cell sizes (default 1.0 then
  0.5 m), each with four grids offset by half a cell, the coarse levels blurred (σ at
  least a tenth of the cell): a wide basin at the coarse level, precision at the fine
  one;
* the **bounded per-point score** (a Gaussian plus a uniform outlier term), so points
  far from every cell (people, glass, floor hits) cannot drag the match;
* an optional **prior** (the odometry's prediction with its information): a weak pull
  that only matters where the scan says little, and a consistency gate (a match that
  moved further from the prediction than the prior allows is not trusted);
* the Hessian **regularised** when not positive definite (shifted), **step limits** per
  iteration, a backtracking **line search**, and convergence when a step is below
  ``translation_tolerance`` and ``rotation_tolerance`` (both must be positive: PCL's
  default tolerances of 0 never stop early);
* **degeneracy**: the information the geometry gives along each cell's surface normal
  (:attr:`~ndt2d_mapping.ndt.score.Evaluation.normal_information`) is decomposed; a
  direction with less than ``degeneracy_ratio`` of the strongest one (a corridor's
  axis) is not updated, so the match keeps the prediction along it instead of sliding,
  and the reported covariance there is the prior's;
* the **covariance** of the result from the Hessian (scaled to an information of
  independent cells) plus a floor for NDT's own bias.

Rotation is scaled by the points' RMS range wherever translation and rotation are
compared (eigenvalues, step limits), so "degenerate" means the same for a 5 m and a 50 m
scan.  Everything is vectorised over points.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..errors import ConfigError
from ..settings import check, knob
from ..ndt import keys as cell_keys
from ..ndt.score import Evaluation, NDTTarget

# Chi-square 99.9 % quantile with 3 degrees of freedom: the prior's consistency gate.
CHI2_3DOF_999 = 16.266
# A refinement that moves its start further than this left the start's basin: diverged.
MAX_REFINEMENT = (0.5, math.radians(10.0))

# Why a match was not trusted.
OK = "ok"
FEW_POINTS = "few_points"
LOW_OVERLAP = "low_overlap"
INCONSISTENT = "inconsistent_with_prior"
NOT_CONVERGED = "not_converged"
DIVERGED = "diverged_from_search"
IMPLAUSIBLE = "implausible_correction"     # far from the prediction and not a good enough fit


@dataclass(frozen=True)
class MatcherConfig:
    """Scan matching (preset section ``matcher``; units m, rad)."""

    cell_sizes: Tuple[float, ...] = knob((1.0, 0.5), "NDT levels of the local map, coarse to fine: cell sizes "
                                         "(each with `grids` grids offset by half a cell)", "m", gt=0, min_length=1)
    grids: int = knob(4, "overlapping grids per level (1, 2 or 4)", ge=1, le=4)
    min_cell_points: int = knob(3, "points a local-map cell needs", ge=2)
    min_stddev: float = knob(0.02, "floor on a local-map cell's sigma at the finest level", "m", gt=0)
    coarse_stddev_ratio: float = knob(0.1, "floor on sigma at the coarser levels, times their cell size", ge=0, lt=1)
    outlier_ratio: float = knob(0.55, "share of the uniform outlier term in a point's score (PCL's)", gt=0, lt=1)
    max_iterations: int = knob(30, "Newton iterations per level", ge=1)
    translation_tolerance: float = knob(5e-4, "a step that moves less than this ...", "m", gt=0)
    rotation_tolerance: float = knob(5e-4, "... and turns less than this ends the iterations", "rad", gt=0)
    max_translation_step: float = knob(0.3, "largest translation of one iteration", "m", gt=0)
    max_rotation_step: float = knob(0.15, "largest rotation of one iteration", "rad", gt=0)
    degeneracy_ratio: float = knob(0.04, "a direction constrained less than this fraction of the best-constrained "
                                   "one (a corridor's axis) is degenerate: the prediction is kept along it", ge=0, lt=1)
    min_points: int = knob(20, "fewer scan points than this: no match", ge=3)
    min_overlap: float = knob(0.35, "a match needs this share of its points within 3 sigma of a cell, else the "
                              "prediction is kept and the scan counted as failed", ge=0, le=1)
    covariance_floor: Tuple[float, ...] = knob((0.01, 0.004), "sigma added to a match's covariance for NDT's own "
                                               "bias [m, rad]", ge=0, length=2)
    yaw_search_step: float = knob(math.radians(5.0), "heading step of a rotation search", "rad", gt=0)
    line_iterations: int = knob(5, "point-to-line refinement iterations after NDT (0: none)", ge=0)
    line_flatness: float = knob(0.1, "cells whose eigenvalue ratio is below this are lines", gt=0, le=1)
    line_scale: float = knob(0.05, "Cauchy scale of a point's distance to its line", "m", gt=0)
    line_max_correction: Tuple[float, ...] = knob((0.05, math.radians(1.0)), "refinements larger than this are "
                                                  "not trusted [m, rad]", gt=0, length=2)
    query_resolution: float = knob(0.1, "scan points are thinned to one per this square before matching", "m", gt=0)
    query_max_points: int = knob(400, "... and to at most this many points", ge=20)
    min_distance: float = knob(0.1, "scans after less motion than this since the last matched one (by odometry) "
                               "...", "m", gt=0)
    min_angle: float = knob(math.radians(2.0), "... and less turn than this are not matched: the odometry carries "
                            "the pose", "rad", gt=0)
    skew_correction: bool = knob(False, "a sweeping laser's keyframes: also estimate a yaw-rate error of the motion "
                                 "the scan was de-skewed with and remove it before the points join the map")
    # The correlative search that finds each scan's pose before NDT refines it (correlative.py).
    search_resolution: float = knob(0.1, "correlative search: the likelihood raster's pixel (the finest "
                                    "translation step)", "m", gt=0)
    search_levels: int = knob(2, "... its coarse levels (the coarsest step is 2^levels pixels)", ge=0, le=4)
    search_sigma: float = knob(0.1, "... the likelihood's standard deviation around a map point", "m", gt=0)
    search_radius: float = knob(30.0, "... the raster covers the local map this far around the robot", "m", gt=0)
    search_points: int = knob(150, "... scan points scored (a subset of the matched ones)", ge=20)
    search_window_xy: Tuple[float, ...] = knob((0.5, 2.0), "... translation window around the prediction: at "
                                               "least, at most [m]",
                                               gt=0, length=2)
    search_window_yaw: Tuple[float, ...] = knob((math.radians(25.0), math.pi), "... heading window: at least, "
                                                "at most [rad]", gt=0, le=math.pi, length=2)
    partial_overlap_with_odometry: bool = knob(False, "a scan seeing new ground is registered on the points where "
                                               "the map is known (min_overlap of them) with odometry too, not only "
                                               "without (where a failed match leaves only a guess)")
    search_window_sigmas: Tuple[float, ...] = knob((3.0, 3.0), "... between them, this many standard deviations "
                                                   "of the motion prior (translation, heading)", gt=0, length=2)
    search_refine: int = knob(3, "... its best distinct poses refined by NDT (the best refined one wins) ...", ge=1)
    search_distinct: Tuple[float, ...] = knob((0.5, math.radians(5.0)), "... poses this far apart in translation "
                                              "or heading being distinct (other hypotheses) [m, rad] ...",
                                              gt=0, length=2)
    search_refine_within: float = knob(0.0, "... those scoring at least this fraction of the best", ge=0, le=1)
    search_refine_prior: float = knob(2.0, "NDT refines a searched pose under the motion prior this many times "
                                      "wider in standard deviation (the search has bounded the pose already)",
                                      gt=0)
    search_widen_below: float = knob(0.6, "a best score below this fraction of the recent good matches' widens "
                                     "the window (twice as large, up to its maximum) and searches again",
                                     ge=0, le=1)
    search_min_posterior: float = knob(0.3, "a match is accepted only if its correlative score weighed by the "
                                       "prior reaches this fraction of the recent good matches' scores", ge=0, le=1)
    search_prior_softness: float = knob(3.0, "scores are weighed by the heavy-tailed (1 + m^2 / 3)^(-3 / k^2), m "
                                        "the Mahalanobis distance to the prediction under the motion prior: this k "
                                        "(larger: a weaker prior)", gt=0)

    def check(self) -> None:
        if self.grids not in (1, 2, 4):
            raise ConfigError("parameter '@grids' must be 1, 2 or 4, got {!r}".format(self.grids))
        for name in ("search_window_xy", "search_window_yaw"):
            low, high = getattr(self, name)
            if low > high:
                raise ConfigError("parameter '@{}' must be [at least, at most], got {!r}".format(name, [low, high]))

    def validate(self) -> "MatcherConfig":
        return check(self, "matcher.")


@dataclass
class Prior:
    """A prediction of the pose (3,) with its covariance (3, 3)."""

    pose: np.ndarray
    covariance: np.ndarray

    def __post_init__(self):
        self.pose = np.asarray(self.pose, dtype=float)
        self.covariance = np.asarray(self.covariance, dtype=float)
        self.information = inverse3(self.covariance)

    @classmethod
    def diagonal(cls, pose, stddev_xy: float, stddev_yaw: float) -> "Prior":
        return cls(np.asarray(pose, dtype=float), np.diag([stddev_xy ** 2, stddev_xy ** 2, stddev_yaw ** 2]))


@dataclass
class MatchResult:
    """The outcome of one registration.

    ``pose``: the estimate (the prediction/initial guess when ``success`` is False);
    ``covariance`` (3, 3); ``reason``: :data:`OK` or why it failed; ``iterations`` over
    all levels; ``score``: mean bounded score per point at the end, in [0, 1];
    ``overlap``: share of points within 3σ of a cell; ``degenerate``: some direction
    was not constrained (``degenerate_directions`` (k, 3), unit vectors in (x, y, θ·L)
    coordinates with L = ``scale``)."""

    pose: np.ndarray
    covariance: np.ndarray
    success: bool
    reason: str = OK
    iterations: int = 0
    score: float = 0.0
    overlap: float = 0.0
    degenerate: bool = False
    degenerate_directions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    scale: float = 1.0
    correction: float = 0.0       # Mahalanobis² of the move from the prior (0 without one)
    converged_pose: Optional[np.ndarray] = None   # where it converged, when not trusted ...
    converged_covariance: Optional[Tuple[np.ndarray, np.ndarray]] = None   # ... its (covariance, model's)
    skew: float = 0.0             # rad/s, the de-skewing's yaw-rate error found (match(times=...))
    model_covariance: Optional[np.ndarray] = None   # ``covariance`` without the floor for NDT's bias
    search_score: float = 0.0     # the correlative score of the start (registration.register)


def inverse3(m: np.ndarray) -> np.ndarray:
    """Inverse of a 3×3 matrix by cofactors: for the small matrices of every match, much
    cheaper than a LAPACK call (which may also wake BLAS threads on a busy machine)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    co = np.array([[e * i - f * h, c * h - b * i, b * f - c * e],
                   [f * g - d * i, a * i - c * g, c * d - a * f],
                   [d * h - e * g, b * g - a * h, a * e - b * d]])
    det = a * co[0, 0] + b * co[1, 0] + c * co[2, 0]
    if det == 0.0 or not math.isfinite(det):
        raise np.linalg.LinAlgError("singular 3x3 matrix")
    return co / det


def rms_range(points: np.ndarray) -> float:
    """RMS distance of points from their frame's origin (≥ 1 m): the length that makes
    a rotation comparable with a translation."""
    if not len(points):
        return 1.0
    return max(1.0, float(np.sqrt(np.mean(np.einsum("ij,ij->i", points, points)))))


class LocalMap:
    """The registration target of a point set: its NDT at every level of a
    :class:`MatcherConfig` and its correlative-search raster, each built when first
    used.  ``points``: (N, 2) in the map frame."""

    def __init__(self, points: np.ndarray, config: MatcherConfig, around: Optional[np.ndarray] = None):
        """``around``: (2,) where the scans to match will be (the raster covers
        ``search_radius`` around it; default: all the points)."""
        self.config = config
        self.points = np.asarray(points, dtype=float).reshape(-1, 2)
        self.around = None if around is None else np.asarray(around, dtype=float)[:2]
        self._levels: Optional[List[Optional[NDTTarget]]] = None
        self._raster = None

    def __len__(self) -> int:
        return len(self.points)

    @property
    def level_count(self) -> int:
        return len(self.config.cell_sizes)

    def level(self, number: int) -> NDTTarget:
        """The NDT of level ``number`` (0: the coarsest), built when first asked for."""
        if self._levels is None:
            self._levels = [None] * self.level_count
        if self._levels[number] is None:
            config = self.config
            size = config.cell_sizes[number]
            # Coarse levels are blurred (σ ≥ coarse_stddev_ratio · cell size): a wall's cell is as
            # thin at 1 m as at 0.5 m, so without it a coarse level would not widen the basin
            # across walls, only along them.
            floor = config.min_stddev if number == self.level_count - 1 else \
                max(config.min_stddev, config.coarse_stddev_ratio * size)
            self._levels[number] = NDTTarget(self.points, size, grids=config.grids, min_points=config.min_cell_points,
                                             min_stddev=floor, outlier_ratio=config.outlier_ratio)
        return self._levels[number]

    @property
    def levels(self) -> List[NDTTarget]:
        return [self.level(k) for k in range(self.level_count)]

    @property
    def fine(self) -> NDTTarget:
        return self.level(self.level_count - 1)

    @property
    def raster(self):
        """The :class:`~ndt2d_mapping.slam.correlative.CorrelativeGrid` of the points."""
        if self._raster is None:
            from .correlative import CorrelativeGrid

            config = self.config
            around = None if self.around is None else (self.around, config.search_radius)
            self._raster = CorrelativeGrid(self.points, config.search_resolution, config.search_sigma,
                                           config.search_levels, around)
        return self._raster


class _Objective:
    """The NDT score of one level plus the prior's quadratic term.  The prior's weight
    is set from the first evaluation (:meth:`start`), which needs the points per cell."""

    def __init__(self, target: NDTTarget, points: np.ndarray, prior: Optional[Prior]):
        self.target, self.points, self.prior = target, points, prior
        self.prior_information = None

    def start(self, pose) -> Tuple[Evaluation, float, np.ndarray, np.ndarray]:
        """The first evaluation, which also weights the prior: E ≈ w·d2·(grids)·(points per
        cell)·NLL of independent cells (see _covariance), so the prior's information is
        weighted by the same factor and the result is the MAP estimate of the model that
        gives the covariance."""
        ev = self.target.evaluate(self.points, pose, 2, statistics=True)
        if self.prior is not None:
            t = self.target
            self.prior_information = self.prior.information * (t.weight * t.d2 * t.grid_count *
                                                                _points_per_cell(ev, t))
        return self._with_prior(ev, pose, 2)

    def value(self, pose, derivatives: int) -> Tuple[Evaluation, float, Optional[np.ndarray], Optional[np.ndarray]]:
        ev = self.target.evaluate(self.points, pose, derivatives, statistics=derivatives > 1)
        return self._with_prior(ev, pose, derivatives)

    def _with_prior(self, ev: Evaluation, pose, derivatives: int):
        value, gradient, hessian = ev.score, ev.gradient, ev.hessian
        if self.prior_information is not None:
            d = np.asarray(pose, dtype=float) - self.prior.pose
            d[2] = math.remainder(d[2], 2 * math.pi)
            pd = self.prior_information @ d
            value = value + 0.5 * float(d @ pd)
            if derivatives:
                gradient = gradient + pd
            if derivatives > 1:
                hessian = hessian + self.prior_information
        return ev, value, gradient, hessian


def _regularised_step(hessian: np.ndarray, gradient: np.ndarray, scale: float,
                      frozen: np.ndarray) -> np.ndarray:
    """Newton step −H⁻¹g in scaled coordinates, with H shifted to be positive definite and
    the ``frozen`` directions (k, 3; scaled coordinates) removed."""
    d = np.array([1.0, 1.0, 1.0 / scale])
    h = hessian * d[:, None] * d[None, :]
    g = gradient * d
    values, vectors = np.linalg.eigh(h)
    largest = max(abs(values[-1]), 1e-12)
    floor = 1e-6 * largest
    values = np.where(values < floor, np.maximum(np.abs(values), floor), values)
    step = -(vectors / values) @ (vectors.T @ g)
    if len(frozen):
        step -= frozen.T @ (frozen @ step)
    return step * d


def _descent_step(gradient: np.ndarray, scale: float, frozen: np.ndarray, config: MatcherConfig) -> np.ndarray:
    """−g in scaled coordinates, as long as the translation step limit."""
    d = np.array([1.0, 1.0, 1.0 / scale])
    g = gradient * d
    if len(frozen):
        g = g - frozen.T @ (frozen @ g)
    norm = float(np.linalg.norm(g))
    if norm == 0.0:
        return np.zeros(3)
    return -g / norm * config.max_translation_step * d


def _limit(step: np.ndarray, config: MatcherConfig) -> np.ndarray:
    """``step`` shortened to the translation and rotation step limits."""
    length = math.hypot(step[0], step[1])
    if length > config.max_translation_step:
        step = step * (config.max_translation_step / length)
    if abs(step[2]) > config.max_rotation_step:
        step = step * (config.max_rotation_step / abs(step[2]))
    return step


def _line_search(objective, pose: np.ndarray, value: float, gradient: np.ndarray, step: np.ndarray):
    """(α·``step``, the objective's value and derivatives there) for the first α, from 1,
    that decreases the objective enough (Armijo), or None once α < 1/32.  The full step,
    usually taken, is evaluated with its derivatives at once; after a failed try the next
    α minimises the quadratic through the value, the slope and the failed value (Nocedal
    & Wright 3.5), kept within [0.1, 0.5] of the last."""
    slope = float(gradient @ step)
    if not slope < 0:
        return None
    alpha = 1.0
    while alpha >= 1.0 / 32:
        evaluated = objective.value(pose + alpha * step, 2 if alpha == 1.0 else 0)
        if evaluated[1] <= value + 1e-4 * alpha * slope:
            if alpha != 1.0:
                evaluated = objective.value(pose + alpha * step, 2)
            return alpha * step, evaluated
        curvature = evaluated[1] - value - slope * alpha
        guess = -slope * alpha * alpha / (2.0 * curvature) if curvature > 0 else 0.5 * alpha
        alpha = min(0.5 * alpha, max(0.1 * alpha, guess))
    return None


def _degenerate_directions(information: np.ndarray, lever: float, ratio: float, scale: float) -> np.ndarray:
    """Unit vectors (k, 3), in the step's coordinates (x, y, ``scale``·θ), along which
    ``information`` is weaker than ``ratio`` times its strongest direction, judged with
    rotation measured at the matched points' ``lever`` arm."""
    if ratio <= 0:
        return np.zeros((0, 3))
    d = np.array([1.0, 1.0, 1.0 / lever])
    values, vectors = np.linalg.eigh(information * d[:, None] * d[None, :])
    weak = values < ratio * max(values[-1], 1e-12)
    if not weak.any():
        return np.zeros((0, 3))
    # From (x, y, lever·θ) to (x, y, scale·θ) coordinates, renormalised.
    directions = vectors[:, weak].T * np.array([1.0, 1.0, scale / lever])
    return directions / np.linalg.norm(directions, axis=1, keepdims=True)


def _rotation_search(target: NDTTarget, points: np.ndarray, pose: np.ndarray, span: float, step: float) -> np.ndarray:
    """The best of the poses turned by 0, ±step, ±2·step, … up to ±span about the scan's
    origin, by score alone: widens the basin in rotation, where Newton's is narrowest."""
    count = int(math.floor(span / step))
    best, best_score = pose, target.evaluate(points, pose, 0).score
    for k in range(1, count + 1):
        for sign in (1.0, -1.0):
            candidate = pose + np.array([0.0, 0.0, sign * k * step])
            score = target.evaluate(points, candidate, 0).score
            if score < best_score:
                best, best_score = candidate, score
    return best.copy()


def _newton(objective: "_Objective", pose: np.ndarray, ev, value, gradient, hessian, scale: float,
            frozen: np.ndarray, config: MatcherConfig):
    """Newton iterations from ``pose`` (with its evaluation) until a step is below the
    tolerances, no step decreases the objective, or ``max_iterations``; ``frozen``
    directions are not moved along.  Returns the pose, its evaluation and the number of
    iterations."""
    used = 0
    for _ in range(config.max_iterations):
        used += 1
        found = None
        # Newton's step; if the line search finds no decrease along it (an indefinite
        # Hessian far from the minimum), the steepest descent direction.
        for step in (_regularised_step(hessian, gradient, scale, frozen),
                     _descent_step(gradient, scale, frozen, config)):
            found = _line_search(objective, pose, value, gradient, _limit(step, config))
            if found is not None:
                break
        if found is None:
            break
        moved, (ev, value, gradient, hessian) = found
        pose = pose + moved
        if math.hypot(moved[0], moved[1]) < config.translation_tolerance and \
                abs(moved[2]) < config.rotation_tolerance:
            break
    return pose, ev, value, gradient, hessian, used


def match(local_map: LocalMap, points: np.ndarray, initial, prior: Optional[Prior] = None,
          config: Optional[MatcherConfig] = None, levels: Optional[Sequence[int]] = None,
          search_yaw: float = 0.0, times: Optional[np.ndarray] = None, gate: bool = True) -> MatchResult:
    """Register ``points`` (N, 2, in the scan's frame) to ``local_map``, starting at
    ``initial`` (x, y, θ), the scan frame's pose in the map frame.

    ``prior``: the prediction and its covariance (a weak quadratic pull, the consistency
    gate, and the covariance along degenerate directions); ``levels``: which of the
    local map's levels to use (default: all, coarse to fine); ``search_yaw`` (rad): first
    try headings within ±search_yaw of the initial one (steps of ``yaw_search_step``) at
    the coarsest level, for starts further off in rotation than Newton's basin;
    ``gate``: refuse a result further from the prior than it allows (off: the start came
    from a search that bounded it already);
    ``times`` (N,): each point's ray time after the scan's stamp (s), to estimate the
    de-skewing's yaw-rate error too (``result.skew``, rad/s; the result's pose then
    belongs to ``unskew(points, times, result.skew)``)."""
    config = config or local_map.config
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    start = np.asarray(initial, dtype=float).copy()
    fallback_covariance = prior.covariance.copy() if prior is not None else np.diag([1.0, 1.0, 0.25])
    if len(points) < config.min_points or not len(local_map.fine):
        return MatchResult(start, fallback_covariance, False, FEW_POINTS)
    scale = rms_range(points)
    pose = start.copy()
    iterations = 0
    frozen = np.zeros((0, 3))
    chosen = list(range(local_map.level_count)) if levels is None else list(levels)
    if search_yaw > config.yaw_search_step / 2:
        pose = _rotation_search(local_map.level(chosen[0]), points, pose, search_yaw, config.yaw_search_step)
    for number, level in enumerate(chosen):
        target = local_map.level(level)
        objective = _Objective(target, points, prior)
        ev, value, gradient, hessian = objective.start(pose)
        pose, ev, value, gradient, hessian, used = _newton(objective, pose, ev, value, gradient, hessian, scale,
                                                           frozen, config)
        iterations += used
        if number == len(chosen) - 1 and ev.matched >= config.min_points:
            # Degeneracy, judged where the match converged (at the start a direction that
            # is still misaligned looks unconstrained): along a degenerate direction the
            # prediction (the prior's pose, else the start) is kept - the correction's
            # component along it is removed - and the rest converges again with that
            # direction frozen.  (A correlative start is anywhere along a corridor.)
            frozen = _degenerate_directions(ev.normal_information, ev.lever, config.degeneracy_ratio, scale)
            if len(frozen):
                anchor = prior.pose if prior is not None else start
                u = (pose - anchor) * np.array([1.0, 1.0, scale])
                u[2] = math.remainder(u[2] / scale, 2 * math.pi) * scale
                u -= frozen.T @ (frozen @ u)
                pose = anchor + u * np.array([1.0, 1.0, 1.0 / scale])
                ev, value, gradient, hessian = objective.value(pose, 2)
                pose, ev, value, gradient, hessian, used = _newton(objective, pose, ev, value, gradient, hessian,
                                                                   scale, frozen, config)
                iterations += used
    skew = 0.0
    if config.line_iterations and ev.matched >= config.min_points:
        target = local_map.level(chosen[-1])
        refined = _refine_point_to_line(target, points, pose, scale, frozen, config, times)
        if refined is None and times is not None:
            refined = _refine_point_to_line(target, points, pose, scale, frozen, config)
        if refined is not None:
            pose, skew = refined
            if skew:
                points = unskew(points, times, skew)
            ev = target.evaluate(points, pose, 2)
    pose[2] = math.remainder(pose[2], 2 * math.pi)
    # The result at the finest level used: its last evaluation is at the final pose.
    n = len(points)
    overlap = ev.inliers / n
    score = -ev.score / (target.weight * n * target.grid_count)
    model_covariance = _covariance(ev, target, prior, scale, frozen, config)
    degenerate = len(frozen) > 0
    result = MatchResult(pose, with_floor(model_covariance, config), True, OK, iterations, score, overlap, degenerate,
                         frozen, scale)
    result.skew = skew
    result.model_covariance = model_covariance
    if prior is not None:
        d = pose - prior.pose
        d[2] = math.remainder(d[2], 2 * math.pi)
        result.correction = float(d @ prior.information @ d)
    if overlap < config.min_overlap:
        result.success, result.reason = False, LOW_OVERLAP
    elif gate and prior is not None and result.correction > CHI2_3DOF_999:
        result.success, result.reason = False, INCONSISTENT
    if not result.success:
        result.converged_pose, result.converged_covariance = result.pose, (result.covariance, result.model_covariance)
        result.pose = (prior.pose if prior is not None else start).copy()
        result.covariance = result.model_covariance = fallback_covariance
    return result


def _refine_point_to_line(target: NDTTarget, points: np.ndarray, pose: np.ndarray, scale: float,
                          frozen: np.ndarray, config: MatcherConfig,
                          times: Optional[np.ndarray] = None) -> Optional[Tuple[np.ndarray, float]]:
    """Gauss-Newton on the distances of the points to the lines of the elongated cells
    they fall in (the line through the cell's mean along its major axis), with Cauchy
    weights: NDT's score also pulls points along a wall towards the cell's mean, which
    biases the match by a centimetre or two and a few tenths of a degree; the distance
    across the wall alone does not.  Directions the lines constrain less than
    ``degeneracy_ratio`` of the best (and the frozen ones) are not moved along.

    With ``times`` (s of each point's ray after the scan's stamp) a fourth unknown, the
    **skew**: a yaw-rate error of the motion the scan was de-skewed with (odometry whose
    heading wobbles by a few tenths of a degree within one sweep bends the scan by as
    much), each point turned by rate × its time (:func:`unskew`).  Returns (pose, rate),
    or None if too few points lie on lines or the correction is implausibly large."""
    skewed = times is not None and len(times) == len(points) and float(np.ptp(times)) > 0
    if skewed:
        times = np.asarray(times, dtype=float)
        mean_time = float(times.mean())
        centred = times - mean_time               # decorrelates the rate from the heading
        spread = max(float(np.sqrt(np.mean(centred ** 2))), 1e-9)
        d = np.array([1.0, 1.0, 1.0 / scale, 1.0 / (scale * spread)])
        if len(frozen):
            frozen = np.column_stack([frozen, np.zeros(len(frozen))])
    else:
        d = np.array([1.0, 1.0, 1.0 / scale])
    c_scale = config.line_scale
    current = np.append(pose.copy(), 0.0) if skewed else pose.copy()
    for _ in range(config.line_iterations):
        c, s = math.cos(current[2]), math.sin(current[2])
        px, py = points[:, 0], points[:, 1]
        if skewed and current[3] != 0.0:
            turned = unskew(points, centred, current[3])
            px, py = turned[:, 0], turned[:, 1]
        qx, qy = c * px - s * py + current[0], s * px + c * py + current[1]
        which, flat = target.lookup(np.column_stack([qx, qy]))
        line = target.flatness[flat] < config.line_flatness
        which, flat = which[line], flat[line]
        if len(which) < config.min_points:
            return None
        n = target.normal[flat]
        r = (qx[which] - target.mean[flat, 0]) * n[:, 0] + (qy[which] - target.mean[flat, 1]) * n[:, 1]
        w = 1.0 / (1.0 + (r / c_scale) ** 2)
        w[np.abs(r) > 3 * c_scale] = 0.0
        jx, jy = -(s * px + c * py)[which], (c * px - s * py)[which]
        rotation = n[:, 0] * jx + n[:, 1] * jy
        columns = [n[:, 0], n[:, 1], rotation] + ([rotation * centred[which]] if skewed else [])
        J = np.column_stack(columns) * d   # scaled coordinates
        H = (J * w[:, None]).T @ J
        g = (J * w[:, None]).T @ r
        values, vectors = np.linalg.eigh(H)
        if not values[-1] > 0:
            return None
        strong = values > config.degeneracy_ratio * values[-1]
        step = -(vectors[:, strong] / values[strong]) @ (vectors[:, strong].T @ g)
        if len(frozen):
            step -= frozen.T @ (frozen @ step)
        step = step * d
        step[:3] = _limit(step[:3], config)
        current = current + step
        if math.hypot(step[0], step[1]) < config.translation_tolerance and abs(step[2]) < config.rotation_tolerance \
                and (not skewed or abs(step[3]) * spread < config.rotation_tolerance):
            break
    rate = 0.0
    if skewed:
        rate = float(current[3])
        if abs(rate) * float(np.abs(centred).max()) > config.line_max_correction[1]:
            return None
        # The fit turned each point by rate × (t − mean t); the same as the frame turned
        # by −rate × mean t and each point by rate × t (:func:`unskew` of the stamp's frame).
        current = np.array([current[0], current[1], current[2] - rate * mean_time])
    # A refinement is a correction of millimetres: a large one means the lines disagree
    # with the NDT match (a cell assignment gone wrong) - keep the NDT result then.
    if math.hypot(*(current[:2] - pose[:2])) > config.line_max_correction[0] or \
            abs(math.remainder(current[2] - pose[2], 2 * math.pi)) > config.line_max_correction[1]:
        return None
    return current, rate


def _points_per_cell(ev: Evaluation, target: NDTTarget) -> float:
    """Matched points per distinct cell of one grid (≥ 1): how many points share one
    cell's error, so are not independent measurements."""
    return max(1.0, ev.matched / max(1.0, ev.cells / target.grid_count))


def _covariance(ev: Evaluation, target: NDTTarget, prior: Optional[Prior], scale: float, frozen: np.ndarray,
                config: MatcherConfig) -> np.ndarray:
    """The match's covariance: the NDT Hessian as the information of independent cells
    (a point counts once, not once per grid; points of one cell are not independent),
    without the degenerate directions, plus the prior's information (the floor for NDT's
    bias is added by :func:`with_floor`)."""
    hessian = ev.hessian
    values = np.linalg.eigvalsh(hessian)
    if values[0] <= 0:   # away from a clean minimum: use the normal information's shape
        hessian = ev.normal_information * (target.weight * target.d2) * (1.0 / config.min_stddev ** 2)
    information = hessian / (target.weight * target.d2 * target.grid_count * _points_per_cell(ev, target))
    if len(frozen):
        d = np.array([1.0, 1.0, 1.0 / scale])
        dinv = 1.0 / d
        # Remove the degenerate directions (given in scaled coordinates).
        scaled = information * dinv[:, None] * dinv[None, :]
        keep = np.eye(3) - frozen.T @ frozen
        scaled = keep @ scaled @ keep
        information = scaled * d[:, None] * d[None, :]
    if prior is not None:
        information = information + prior.information
    else:
        information = information + np.diag([1e-4, 1e-4, 1e-4])   # an uninformative 100 m / 100 rad prior
    covariance = inverse3(information)
    return 0.5 * (covariance + covariance.T)


def with_floor(covariance: np.ndarray, config: MatcherConfig) -> np.ndarray:
    """``covariance`` plus the floor for NDT's own bias (``covariance_floor``)."""
    sx, sy = config.covariance_floor
    return covariance + np.diag([sx * sx, sx * sx, sy * sy])


def voxel_indices(points: np.ndarray, size: float, max_points: Optional[int] = None) -> np.ndarray:
    """Indices of the points :func:`voxel_filter` keeps, in order."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    index = np.arange(len(points))
    if len(points) and size > 0:
        _, first = np.unique(cell_keys.point_keys(points, size), return_index=True)
        index = np.sort(first)
    if max_points is not None and len(index) > max_points:
        index = index[np.linspace(0, len(index) - 1, max_points).astype(np.int64)]
    return index


def voxel_filter(points: np.ndarray, size: float, max_points: Optional[int] = None) -> np.ndarray:
    """One point per ``size`` × ``size`` square (the first of each, in order), then at most
    ``max_points`` of them evenly spaced: (M, 2)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    return points[voxel_indices(points, size, max_points)]


def unskew(points: np.ndarray, times: np.ndarray, rate: float) -> np.ndarray:
    """``points`` (N, 2, the laser frame at the scan's stamp) with each turned about the
    laser by ``rate`` × its ray's ``times`` (s after the stamp): the correction of a
    yaw-rate error ``rate`` (rad/s) in the motion the scan was de-skewed with."""
    if rate == 0.0:
        return points
    angle = rate * np.asarray(times, dtype=float)
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * points[:, 0] - s * points[:, 1], s * points[:, 0] + c * points[:, 1]])
