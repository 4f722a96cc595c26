"""The front end's registration of one scan against the local map: a correlative
search over a window around the prediction (wide enough for the odometry's errors, wider
when nothing in it matches well), then NDT refinement from its best pose.  No basin of
attraction is needed from the odometry; the prediction's covariance (the motion prior)
sets the window and, heavy-tailed, breaks ties between look-alike places."""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import numpy as np

from .correlative import known_share, prior_weight, score, search
from .. import se2
from .matcher import DIVERGED, IMPLAUSIBLE, LOW_OVERLAP, MAX_REFINEMENT, OK, LocalMap, MatcherConfig, MatchResult, Prior, match


def yaw_step_for(points: np.ndarray, pixel: float) -> float:
    """A heading step at which most of ``points`` (their own frame) move by at most a
    coarse ``pixel``: pixel / the 75th percentile of their ranges, within 0.5 to 3 deg."""
    if not len(points):
        return math.radians(2.0)
    reach = float(np.percentile(np.hypot(points[:, 0], points[:, 1]), 75))
    return min(math.radians(3.0), max(math.radians(0.5), pixel / max(reach, 1e-6)))


def subsample(points: np.ndarray, count: int) -> np.ndarray:
    """At most ``count`` of ``points``, evenly spaced in their order."""
    if len(points) <= count:
        return points
    return points[np.linspace(0, len(points) - 1, count).astype(np.int64)]


def mixture_weight(pose: np.ndarray, priors: Sequence[Tuple[Prior, float]], softness: float) -> float:
    """The max-mixture (Olson and Agarwal) of the heavy-tailed prior weights of ``pose``
    under ``priors`` ((prior, its weight) each): the best-explaining hypothesis of the
    motion decides."""
    return max(weight * float(prior_weight(pose.copy(), p.pose, p.information, softness)) for p, weight in priors)


def register(local_map: LocalMap, query: np.ndarray, prior: Prior, config: MatcherConfig,
             typical_score: float = 0.5, times: Optional[np.ndarray] = None,
             alternatives: Sequence[Tuple[Prior, float]] = (), least_window_yaw: float = 0.0,
             partial_overlap: bool = False) -> MatchResult:
    """``query`` (N, 2, the scan's frame) registered to ``local_map`` around
    ``prior.pose``.  The window: ``search_window_sigmas`` σ of ``prior`` clipped to the configured least and most;
    the search's best ``search_refine`` distinct poses (``search_distinct`` apart, scoring at
    least ``search_refine_within`` of the best) are refined by NDT under the prior widened
    ``search_refine_prior`` times, and the refined
    match with the best correlative score there weighed by the prior wins; while that fails, or its
    correlative score is below ``search_widen_below`` × ``typical_score`` (the recent good
    matches'), the search is done again twice as wide with the prior's deviations doubled.
    A refined match is accepted only if its correlative score weighed by the motion prior
    reaches ``search_min_posterior`` × ``typical_score``: with the heavy-tailed prior, a fit
    as good as usual may correct the odometry by about twelve of its deviations, a poorer
    one by less (a look-alike a quarter turn away is refused).  The result's
    ``search_score`` is the correlative score of its start.

    ``alternatives``: other hypotheses of the motion ((prior, weight) each, ``prior``'s
    weight 1; without odometry: standing still, besides moving on as before); each is
    searched around likewise, and the prior is their weighted max-mixture with ``prior``
    (a tie - a corridor, where every step fits alike - goes to ``prior``).
    ``least_window_yaw``: the heading window at least (rad), if wider than the configured.
    ``partial_overlap``: a refinement refused for low overlap is accepted when the points
    that fall where the map is known overlap enough (``min_overlap`` of them: a scan seeing
    new ground) - for a scan without odometry, whose failed match leaves only a guess."""
    priors = [(prior, 1.0)] + list(alternatives)
    best = None            # (posterior, result) of the best refined match so far
    for hypothesis, _ in priors:
        best = _register_around(local_map, query, hypothesis, priors, config, typical_score, times, best,
                                least_window_yaw, partial_overlap)
    if best is None:
        result = match(local_map, query, prior.pose, prior, config, levels=[local_map.level_count - 1], times=times)
        result.search_score = 0.0
        return result
    return best[1]


def _register_around(local_map: LocalMap, query: np.ndarray, prior: Prior, priors: Sequence[Tuple[Prior, float]],
                     config: MatcherConfig, typical_score: float, times: Optional[np.ndarray], best,
                     least_window_yaw: float = 0.0, partial_overlap: bool = False):
    """:func:`register`'s search and refinement around one hypothesis ``prior``, the
    posteriors under the mixture of ``priors``; returns the better of ``best`` and its own
    (posterior, result)."""
    prediction = prior.pose
    sxy = math.sqrt(max(prior.covariance[0, 0], prior.covariance[1, 1]))
    syaw = math.sqrt(prior.covariance[2, 2])
    low_xy, high_xy = config.search_window_xy
    low_yaw, high_yaw = config.search_window_yaw
    low_yaw = min(high_yaw, max(low_yaw, least_window_yaw))
    sigmas_xy, sigmas_yaw = config.search_window_sigmas
    window_xy = min(high_xy, max(low_xy, sigmas_xy * sxy))
    window_yaw = min(high_yaw, max(low_yaw, sigmas_yaw * syaw))
    raster = local_map.raster
    points = subsample(query, config.search_points)
    pixel = config.search_resolution * (1 << config.search_levels)
    yaw_step = yaw_step_for(points, pixel)
    widened = 1.0
    while True:
        information = prior.information / (widened * widened)
        found = search(raster, points, prediction, window_xy, window_yaw, yaw_step, prior=(prediction, information),
                       prior_softness=config.search_prior_softness, candidates=config.search_refine,
                       distinct=tuple(config.search_distinct))
        # The NDT pull: the motion prior as the search weighed it (the search bounded the
        # result already: no consistency gate, but no wandering off its start).
        pull = Prior(prediction, prior.covariance * (widened * config.search_refine_prior) ** 2)
        refined = []
        for candidate in found:
            if refined and candidate.score < config.search_refine_within * found[0].score:
                break                       # too poor to win after refinement
            result = match(local_map, query, candidate.pose, pull, config, levels=[local_map.level_count - 1],
                           times=times, gate=False)
            if partial_overlap and result.reason == LOW_OVERLAP and \
                    result.overlap >= config.min_overlap * known_share(raster, query, result.converged_pose):
                result.success, result.reason = True, OK
                result.pose = result.converged_pose
                result.covariance, result.model_covariance = result.converged_covariance
            fit = score(raster, points, result.pose) if result.success else 0.0
            # A refinement that left its start's basin diverged - unless it fits better than
            # its start did (it found the basin the search's coarse step missed: the
            # posterior below decides between it and the others).
            if result.success and fit < candidate.raw and (
                    se2.distance(result.pose, candidate.pose) > MAX_REFINEMENT[0] or
                    se2.angle_difference(result.pose, candidate.pose) > MAX_REFINEMENT[1]):
                result.success, result.reason = False, DIVERGED
                result.pose = prediction.copy()
            result.search_score = candidate.raw
            refined.append((candidate, result, fit))
        for candidate, result, fit in refined:
            # The refined poses' correlative scores weighed by the prior (the motion prior
            # itself, not the weakened one of a wider search) decide; a match far from the
            # prediction must fit well to be believed (a confident wrong edge folds the map;
            # a failed match keeps the odometry with its uncertainty).
            if result.success:
                posterior = fit * mixture_weight(result.pose, priors, config.search_prior_softness)
                if posterior < config.search_min_posterior * typical_score:
                    result.success, result.reason = False, IMPLAUSIBLE
                    result.pose = prediction.copy()
            else:
                posterior = -1.0
            if best is None or (result.success, posterior) > (best[1].success, best[0]):
                best = (posterior, result)
        if best is not None and best[1].success and best[1].search_score >= config.search_widen_below * typical_score:
            break
        if window_xy >= high_xy and window_yaw >= high_yaw:
            break
        # Nothing fits near the prediction: the odometry is off by more than its prior
        # says (a wheel slipped while turning on the spot): a wider window, a weaker prior.
        window_xy, window_yaw = min(high_xy, 2.0 * window_xy), min(high_yaw, 2.0 * window_yaw)
        widened *= 2.0
    return best
