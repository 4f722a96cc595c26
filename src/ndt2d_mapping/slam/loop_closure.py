"""Loop closure: find old keyframes the robot is back at, verify the match, and hand the
pose graph a robust edge.

1. **Candidates**: keyframes outside the local map (at least ``min_travel`` m of path
   back) whose estimated position lies within the chain's uncertainty: a radius of
   ``search_radius`` + 3σ of the drift the chain may have accumulated between the two
   (drift.py), at most ``max_search_radius``.
2. **Correlative search** (Olson 2009; slam_toolbox, Cartographer): the query (the
   current keyframe and the few before it, in its frame) is scored exhaustively over a
   window of translations (the radius) and headings (the chain's drift, at most
   ``search_yaw``) against the likelihood raster of the candidate's submap (its
   neighbouring keyframes), coarse to fine (correlative.py, the front end's search):
   drift of metres and tens of degrees is found without a starting guess inside any basin.
3. **Verification**: NDT registration from the best correlative pose; accepted only if
   it converges with a correlative score of at least ``min_overlap`` there, and the best
   correlative peak is unambiguous (the best peak more than
   ``ambiguity_distance`` away scores below ``max_ambiguity`` times it: a corridor or a
   row of identical rooms is not a place).
4. The closure must ask for a correction the chain could have drifted (drift.py);
   the pose graph then decides (GNC over the whole graph, pose_graph.py): a closure is
   kept when it agrees with the chain and the other closures.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

from .. import se2
from ..settings import check, knob
from .correlative import CorrelativeGrid, score, search
from .matcher import LocalMap, MatcherConfig, MatchResult, match, voxel_filter
from .registration import subsample, yaw_step_for


KERNELS = ("cauchy", "huber", "none")


@dataclass(frozen=True)
class LoopConfig:
    """Loop closure (preset section ``loop_closure``; units m, rad)."""

    enabled: bool = knob(True, "search for loop closures (old keyframes the robot is back at)")
    min_travel: float = knob(10.0, "only keyframes at least this far back along the path are candidates", "m", ge=0)
    search_radius: float = knob(1.5, "candidates lie within this radius of the current estimate ...", "m", gt=0)
    drift_rate: float = knob(0.05, "... plus this times the path travelled since the robot last closed a loop ...",
                             "m/m", ge=0)
    max_search_radius: float = knob(8.0, "... at most this; the correlative search covers the same window", "m", gt=0)
    search_yaw: float = knob(math.radians(25.0), "headings searched around the estimate", "rad", gt=0)
    yaw_step: float = knob(math.radians(2.0), "heading step of the correlative search", "rad", gt=0)
    submap_keyframes: int = knob(10, "keyframes around a candidate that form its submap ...", ge=1)
    query_keyframes: int = knob(5, "... and the current keyframes matched against it", ge=1)
    search_interval: int = knob(3, "keyframes between two searches", ge=1)
    closed_interval: int = knob(10, "keyframes after an accepted closure before the next search", ge=0)
    max_candidates: int = knob(2, "candidates verified per search", ge=1)
    min_overlap: float = knob(0.55, "a closure needs its refined pose's correlative score (the likelihood of the "
                              "query's points near the submap) to reach this ...", ge=0, le=1)
    min_correlative_score: float = knob(0.35, "... a best correlative peak scoring at least this (mean raster "
                                        "likelihood per point) ...", ge=0, le=1)
    max_ambiguity: float = knob(0.9, "... and no other place (ambiguity_distance or 10 deg away) scoring above "
                                "this fraction of the best: a corridor or a row of identical rooms is not a place",
                                ge=0, le=1)
    ambiguity_distance: float = knob(1.0, "peaks closer than this are the same place", "m", gt=0)
    kernel: str = knob("cauchy", "kept for older presets: closures are decided by GNC over the whole graph "
                       "(pose_graph.py)", choices=KERNELS)
    # How far the chain may drift between two keyframes (drift.py): the heading window of
    # a search and the consistency test of a closure.  Each edge adds sigma_xy = drift_xy +
    # drift_xy_per_metre * distance + drift_xy_per_radian * turn, and likewise for the heading.
    drift_xy: float = knob(0.01, "the chain's drift per edge: translation floor ...", "m", ge=0)
    drift_xy_per_metre: float = knob(0.02, "... plus this times the edge's distance ...", "m/m", ge=0)
    drift_xy_per_radian: float = knob(0.01, "... plus this times its turn", "m/rad", ge=0)
    drift_yaw: float = knob(0.002, "the chain's drift per edge: heading floor ...", "rad", ge=0)
    drift_yaw_per_radian: float = knob(0.01, "... plus this times the edge's turn ...", "rad/rad", ge=0)
    drift_yaw_per_metre: float = knob(0.004, "... plus this times its distance", "rad/m", ge=0)
    max_correction: float = knob(16.27, "a closure whose correction, against the chain's drift between its "
                                 "keyframes, has a chi-square (3 dof) above this is refused (99.9 %: 16.27)", gt=0)

    def validate(self) -> "LoopConfig":
        return check(self, "loop_closure.")


@dataclass
class LoopCandidate:
    """A verified closure: keyframe ``j`` (now) seen from old keyframe ``i``."""

    i: int
    j: int
    pose: np.ndarray            # (3,) j's pose in the map consistent with i's submap
    covariance: np.ndarray      # (3, 3) in the map frame
    match: MatchResult
    correlative_score: float
    ambiguity: float


class LoopCloser:
    """Searches for and verifies loop closures for a keyframe (see the module docstring)."""

    def __init__(self, config: LoopConfig, matcher: MatcherConfig):
        self.config = config
        self.matcher = matcher
        self.last_search = -10 ** 9
        self.last_closure = -10 ** 9
        self.last_closure_travel: Optional[float] = None   # travel at the last accepted closure
        self.searches = 0
        self.verified = 0
        self.rejected = 0

    def candidates(self, poses: np.ndarray, travel: np.ndarray, j: int, local_window: int,
                   drift=None) -> List[Tuple[int, float]]:
        """[(keyframe i, search radius)] for keyframe ``j``, nearest first.  ``drift``:
        σ_xy (m) the chain may have drifted between keyframe i and ``j`` (a function of
        i; the radius is ``search_radius`` + 3σ), else ``drift_rate`` × the path since
        the last closure."""
        cfg = self.config
        old = np.arange(max(0, j - local_window))
        old = old[travel[j] - travel[old] >= cfg.min_travel]
        if not len(old):
            return []
        if drift is not None:
            radius = np.minimum(cfg.max_search_radius, cfg.search_radius + 3.0 * np.array([drift(i) for i in old]))
        else:
            since = travel[j] - travel[old]
            if self.last_closure_travel is not None:
                since = np.minimum(since, travel[j] - self.last_closure_travel)
            radius = np.minimum(cfg.max_search_radius, cfg.search_radius + cfg.drift_rate * since)
        distance = se2.distance(poses[old], poses[j])
        near = distance <= radius
        chosen: List[Tuple[int, float]] = []
        for k in np.argsort(distance):
            if not near[k]:
                continue
            i = int(old[k])
            # One candidate per stretch of path (candidates a submap apart).
            if all(abs(i - c) >= cfg.submap_keyframes for c, _ in chosen):
                chosen.append((i, float(radius[k])))
            if len(chosen) >= cfg.max_candidates:
                break
        return chosen

    def due(self, j: int) -> bool:
        """Whether to search at keyframe ``j``: every ``search_interval`` keyframes, and
        only ``closed_interval`` keyframes after an accepted closure (the robot is then
        consistent with the old map; closing again a metre later adds little)."""
        if not self.config.enabled:
            return False
        if j - self.last_closure < self.config.closed_interval:
            return False
        return j - self.last_search >= self.config.search_interval

    def verify(self, keyframes, poses: np.ndarray, i: int, j: int, radius: float,
               yaw_window: Optional[float] = None) -> Optional[LoopCandidate]:
        """Match keyframe ``j`` (with the ``query_keyframes`` before it) against the submap
        around old keyframe ``i`` within ``radius`` and ``yaw_window`` (default
        ``search_yaw``); a :class:`LoopCandidate` if accepted, else None."""
        cfg = self.config
        half = cfg.submap_keyframes // 2
        submap_indices = range(max(0, i - half), min(len(keyframes), i + half + 1))
        submap_indices = [k for k in submap_indices if k < j - cfg.query_keyframes]
        query_indices = range(max(0, j - cfg.query_keyframes + 1), j + 1)
        submap = LocalMap(voxel_filter(keyframes.points_in_map(poses, submap_indices), 0.05), self.matcher)
        query = voxel_filter(keyframes.points_in_frame(poses, query_indices, j), self.matcher.query_resolution)
        if len(submap) < 50 or len(query) < self.matcher.min_points:
            return None
        found = find_place(submap, query, poses[j], radius, cfg.search_yaw if yaw_window is None else yaw_window,
                           self.matcher, cfg)
        if found is None:
            self.rejected += 1
            return None
        result, best_score, ambiguity = found
        self.verified += 1
        return LoopCandidate(i, j, result.pose, result.covariance, result, best_score, ambiguity)



def find_place(submap: LocalMap, query: np.ndarray, centre, radius: float, yaw_window: float,
               matcher: MatcherConfig, config: LoopConfig) -> Optional[Tuple[MatchResult, float, float]]:
    """Where ``query`` (points in its own frame) lies in ``submap``, searched within
    ±``radius`` m and ±``yaw_window`` of ``centre``: the correlative search of the front
    end (correlative.py) with no prior, the NDT refinement of its best peak, and the
    ambiguity test against the best peak elsewhere (see the module docstring).  (match,
    correlative score, ambiguity), or None if not found or not unambiguous."""
    points = subsample(query, matcher.search_points)
    levels = max(matcher.search_levels, int(math.ceil(math.log2(max(1.0, radius / (4 * matcher.search_resolution))))))
    levels = min(levels, 4)
    reach = float(np.hypot(points[:, 0], points[:, 1]).max()) if len(points) else 0.0
    grid = CorrelativeGrid(submap.points, matcher.search_resolution, matcher.search_sigma, levels,
                           around=(np.asarray(centre, dtype=float)[:2], radius + reach + 1.0))
    pixel = matcher.search_resolution * (1 << levels)
    peaks = search(grid, points, centre, radius, yaw_window, min(config.yaw_step, yaw_step_for(points, pixel)),
                   candidates=2, distinct=(config.ambiguity_distance, math.radians(10.0)))
    if not peaks or peaks[0].raw < config.min_correlative_score:
        return None
    best = peaks[0]
    result = match(submap, query, best.pose, config=matcher, levels=[submap.level_count - 1])
    # The refined pose must explain the query where the submap has something (the query's
    # keyframes may see more than the submap's): its correlative score there.
    # A degenerate match (a corridor's axis unconstrained) is no closure: its pose along
    # that axis is the search's guess, and a wrong one bends the map.
    if not result.success or result.degenerate or score(grid, points, result.pose) < config.min_overlap:
        return None
    # Ambiguity: the best peak that is another place (another heading, or more than
    # ambiguity_distance away), refined too.  If it converges to the same pose it was the
    # same basin; if it converges elsewhere, or not at all, the ratio of the two scores
    # says how much more the best place explains the query (a corridor, identical rooms).
    ambiguity = 0.0
    if len(peaks) > 1 and peaks[1].raw > config.max_ambiguity * config.min_correlative_score:
        rival = match(submap, query, peaks[1].pose, config=matcher, levels=[submap.level_count - 1])
        elsewhere = se2.distance(rival.pose, result.pose) > config.ambiguity_distance or \
            se2.angle_difference(rival.pose, result.pose) > math.radians(10)
        if not rival.success:
            ambiguity = peaks[1].raw / best.raw
        elif elsewhere:
            ambiguity = score(grid, points, rival.pose) / max(1e-9, score(grid, points, result.pose))
    if ambiguity > config.max_ambiguity:
        return None
    return result, best.raw, ambiguity
