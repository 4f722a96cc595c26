"""Loop closure: find old keyframes the robot is back at, verify the match, and hand the
pose graph a robust edge.

1. **Candidates**: keyframes outside the local map (at least ``min_travel`` m of path
   back) whose estimated position lies within the current pose uncertainty: a radius of
   ``search_radius`` + ``drift_rate`` × the path travelled since the robot was last
   known to be consistent with the old map (the last accepted closure, or the
   candidate itself), at most ``max_search_radius``.
2. **Correlative search** (Olson 2009; slam_toolbox, Cartographer): the query (the
   current keyframe and the few before it, in its frame) is scored exhaustively over a
   window of translations (the radius) and headings (± ``search_yaw``) against a
   likelihood raster of the candidate's submap (its neighbouring keyframes), max-pooled
   to ``raster_resolution``: drift of metres and tens of degrees is found without a
   starting guess inside any basin.
3. **Verification**: NDT registration from the best correlative pose; accepted only if
   it converges with ``min_overlap`` of the query within 3σ of the submap's cells, is not
   degenerate, and the best correlative peak is unambiguous (the best peak more than
   ``ambiguity_distance`` away scores below ``max_ambiguity`` times it: a corridor or a
   row of identical rooms is not a place).
4. The edge gets a **robust kernel** (pose_graph.py); after optimising, a closure whose
   residual stays above the chi-square gate is taken out again.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .. import se2
from ..settings import check, knob
from .matcher import LocalMap, MatcherConfig, MatchResult, match, voxel_filter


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
    raster_resolution: float = knob(0.3, "translation step of the correlative search", "m", gt=0)
    submap_keyframes: int = knob(10, "keyframes around a candidate that form its submap ...", ge=1)
    query_keyframes: int = knob(5, "... and the current keyframes matched against it", ge=1)
    search_interval: int = knob(3, "keyframes between two searches", ge=1)
    closed_interval: int = knob(10, "keyframes after an accepted closure before the next search", ge=0)
    max_candidates: int = knob(2, "candidates verified per search", ge=1)
    min_overlap: float = knob(0.55, "a closure needs this share of the query within 3 sigma of the submap ...",
                              ge=0, le=1)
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


class LikelihoodRaster:
    """The best bounded NDT score exp(−d2/2·m) over cells at every pixel of a grid covering
    a local map, then max-pooled to ``resolution``: a point within a pixel of a
    surface scores as if on it (the NDT refinement takes it from there)."""

    def __init__(self, local_map: LocalMap, resolution: float, fine_resolution: float = 0.1,
                 around: Optional[Tuple[np.ndarray, float]] = None):
        """``around``: (centre (2,), half width) to cover only that square of the map."""
        target = local_map.fine
        pool = max(1, int(round(resolution / fine_resolution)))
        fine = resolution / pool
        points = local_map.points
        if around is not None:
            centre, half = around
            points = points[(np.abs(points - np.asarray(centre)[:2]) <= half).all(axis=1)]
        if not len(points):
            self.origin, self.resolution, self.image = np.zeros(2), resolution, np.zeros((1, 1))
            return
        low = points.min(axis=0) - 1.0
        high = points.max(axis=0) + 1.0
        shape = np.ceil((high - low) / resolution).astype(int) + 1
        width, height = shape * pool
        ix, iy = np.meshgrid(np.arange(width), np.arange(height), indexing="ij")
        centres = low + (np.column_stack([ix.ravel(), iy.ravel()]) + 0.5) * fine
        which, flat = target.lookup(centres)
        d = centres[which] - target.mean[flat]
        inv = target.inverse[flat]
        m = inv[:, 0] * d[:, 0] ** 2 + 2 * inv[:, 1] * d[:, 0] * d[:, 1] + inv[:, 2] * d[:, 1] ** 2
        best = np.zeros(len(centres))
        np.maximum.at(best, which, np.exp(-0.5 * target.d2 * m))
        image = best.reshape(width, height)
        self.image = image.reshape(shape[0], pool, shape[1], pool).max(axis=(1, 3))
        self.origin, self.resolution = low, resolution


def correlative_search(raster: LikelihoodRaster, points: np.ndarray, centre, window: float, yaw_window: float,
                       yaw_step: float) -> List[Tuple[float, np.ndarray]]:
    """Score ``points`` (N, 2, own frame) at every pose within ±``window`` m and
    ±``yaw_window`` of ``centre`` (steps: the raster's resolution, ``yaw_step``).
    Returns [(mean likelihood per point, pose (3,))] of the best pose at each heading."""
    r = raster.resolution
    half = int(math.ceil(window / r))
    size = 2 * half + 1
    padded = np.pad(raster.image, half + 1)
    windows = sliding_window_view(padded, (size, size))
    limit = np.array(windows.shape[:2]) - 1
    steps = int(math.floor(yaw_window / yaw_step)) if yaw_step > 0 else 0
    results = []
    count = max(1, len(points))
    for k in range(-steps, steps + 1):
        yaw = centre[2] + k * yaw_step
        moved = se2.transform_points((centre[0], centre[1], yaw), points)
        base = np.floor((moved - raster.origin) / r).astype(np.int64) + 1     # +1: the pad
        # Shift (a, b) ∈ [−half, half]² puts the point in pixel base + (a, b); in the
        # padded image that is window (base) at offset (a + half, b + half).
        ok = (base >= 0).all(axis=1) & (base <= limit).all(axis=1)
        if not ok.any():
            continue
        cells, counts = np.unique(base[ok], axis=0, return_counts=True)
        scores = np.tensordot(counts.astype(float), windows[cells[:, 0], cells[:, 1]], axes=(0, 0))
        a, b = np.unravel_index(int(np.argmax(scores)), scores.shape)
        pose = np.array([centre[0] + (a - half) * r, centre[1] + (b - half) * r, yaw])
        results.append((float(scores[a, b]) / count, pose, scores))
    return results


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
    ±``radius`` m and ±``yaw_window`` of ``centre``: a correlative search, the NDT
    refinement of its best peak, and the ambiguity test (see the module docstring).
    (match, correlative score, ambiguity), or None if not found or not unambiguous."""
    reach = float(np.hypot(query[:, 0], query[:, 1]).max()) if len(query) else 0.0
    raster = LikelihoodRaster(submap, config.raster_resolution, around=(centre, radius + reach + 1.0))
    peaks = correlative_search(raster, query, centre, radius, yaw_window, config.yaw_step)
    if not peaks:
        return None
    best_score, best_pose, best_scores = max(peaks, key=lambda p: p[0])
    if best_score < config.min_correlative_score:
        return None
    result = match(submap, query, best_pose, config=matcher)
    if not result.success or result.overlap < config.min_overlap or result.degenerate:
        return None
    # Ambiguity: the best correlative peak that is another place (another heading, or the
    # same heading more than ambiguity_distance away), refined too.  If it converges to the
    # same pose it was the same basin; if it converges elsewhere with nearly the same
    # score, the place is ambiguous (a corridor, identical rooms).
    rival_score, rival_pose = -1.0, None
    for score, pose, _ in peaks:
        if abs(math.remainder(pose[2] - best_pose[2], 2 * math.pi)) > math.radians(10) and score > rival_score:
            rival_score, rival_pose = score, pose
    far_score, far_pose = _far_peak(best_scores, centre, best_pose, raster.resolution, config.ambiguity_distance)
    if far_pose is not None and far_score / len(query) > rival_score:
        rival_score, rival_pose = far_score / len(query), far_pose
    ambiguity = 0.0
    if rival_pose is not None and rival_score > config.max_ambiguity * config.min_correlative_score:
        rival = match(submap, query, rival_pose, config=matcher)
        elsewhere = se2.distance(rival.pose, result.pose) > config.ambiguity_distance or \
            se2.angle_difference(rival.pose, result.pose) > math.radians(10)
        if rival.success and elsewhere:
            ambiguity = rival.score / result.score if result.score > 0 else 1.0
    if ambiguity > config.max_ambiguity:
        return None
    return result, best_score, ambiguity


def _far_peak(scores: np.ndarray, centre, best: np.ndarray, resolution: float, distance: float):
    """(score, pose) of the best cell of a translation grid ``scores`` (around the search
    ``centre``) farther than ``distance`` from ``best``; (−1, None) if none is."""
    half = scores.shape[0] // 2
    steps = (np.arange(scores.shape[0]) - half) * resolution
    x, y = centre[0] + steps, centre[1] + steps
    far = np.hypot(x[:, None] - best[0], y[None, :] - best[1]) > distance
    if not far.any():
        return -1.0, None
    masked = np.where(far, scores, -np.inf)
    a, b = np.unravel_index(int(np.argmax(masked)), scores.shape)
    return float(masked[a, b]), np.array([x[a], y[b], best[2]])
