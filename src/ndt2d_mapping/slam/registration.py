"""The front end's registration of one scan against the local map: a correlative
search over a window around the prediction (wide enough for the odometry's errors, wider
when nothing in it matches well), then NDT refinement from its best pose.  No basin of
attraction is needed from the odometry; the prediction's covariance (the motion prior)
sets the window and, heavy-tailed, breaks ties between look-alike places."""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .correlative import search
from .matcher import LocalMap, MatcherConfig, MatchResult, Prior, match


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


def register(local_map: LocalMap, query: np.ndarray, prior: Prior, config: MatcherConfig,
             typical_score: float = 0.5, times: Optional[np.ndarray] = None) -> MatchResult:
    """``query`` (N, 2, the scan's frame) registered to ``local_map`` around
    ``prior.pose``.  The window: 3σ of ``prior`` clipped to the configured least and most;
    while the best correlative score is below ``search_widen_below`` × ``typical_score``
    (the recent good matches'), searched again twice as wide with the prior's deviations
    doubled, and the search whose best fits best wins.  The result's ``search_score`` is
    the correlative score of its start."""
    prediction = prior.pose
    sxy = math.sqrt(max(prior.covariance[0, 0], prior.covariance[1, 1]))
    syaw = math.sqrt(prior.covariance[2, 2])
    low_xy, high_xy = config.search_window_xy
    low_yaw, high_yaw = config.search_window_yaw
    window_xy = min(high_xy, max(low_xy, 3.0 * sxy))
    window_yaw = min(high_yaw, max(low_yaw, 3.0 * syaw))
    raster = local_map.raster
    points = subsample(query, config.search_points)
    pixel = config.search_resolution * (1 << config.search_levels)
    yaw_step = yaw_step_for(points, pixel)
    best = None
    information = prior.information
    widened = 1.0
    while True:
        gate = Prior.diagonal(prediction, max(sxy, window_xy / 3.0), max(syaw, window_yaw / 3.0))
        found = search(raster, points, prediction, window_xy, window_yaw, yaw_step,
                       prior=(prediction, information / (widened * widened)),
                       prior_softness=config.search_prior_softness)
        if found and (best is None or found[0].raw > best[0].raw):
            best = (found[0], gate)
        good = best is not None and best[0].raw >= config.search_widen_below * typical_score
        if good or (window_xy >= high_xy and window_yaw >= high_yaw):
            break
        # Nothing fits near the prediction: the odometry is off by more than its prior
        # says (a wheel slipped while turning on the spot): a wider window, a weaker prior.
        window_xy, window_yaw = min(high_xy, 2.0 * window_xy), min(high_yaw, 2.0 * window_yaw)
        widened *= 2.0
    if best is None:
        gate = Prior.diagonal(prediction, max(sxy, window_xy / 3.0), max(syaw, window_yaw / 3.0))
        result = match(local_map, query, prediction, gate, config, levels=[local_map.level_count - 1], times=times)
        result.search_score = 0.0
        return result
    candidate, gate = best
    result = match(local_map, query, candidate.pose, gate, config, levels=[local_map.level_count - 1], times=times)
    result.search_score = candidate.raw
    return result
