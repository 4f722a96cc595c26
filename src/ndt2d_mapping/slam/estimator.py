"""The SLAM estimator: every scan matched against a local map of recent keyframes, with
the odometry (or, without odometry, constant velocity) as the motion prior; a keyframe
every ``keyframe_distance`` / ``keyframe_angle``; keyframes in a pose graph with loop
closures.  Numpy and GTSAM only, no ROS.

Frames: scans arrive with their points in the laser frame at the scan's stamp
(de-skewed by the caller) and the odometry's laser pose at that stamp (``odom``
frame).  The estimate is the laser pose in the ``map`` frame, which starts equal to the
odometry frame (the first scan's pose is its odometry pose), so a map of a simulated
world stays in the world's coordinates.  ``map_to_odom`` is the correction a node
publishes as tf map → odom.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import se2
from ..errors import ConfigError
from .keyframes import Keyframe, KeyframeStore
from .loop_closure import LoopCandidate, LoopCloser, LoopConfig
from .matcher import LocalMap, MatcherConfig, MatchResult, Prior, match, unskew, voxel_filter, voxel_indices
from .pose_graph import LOOP, ODOMETRY, PoseGraph, covariance_to_local

# How a scan's pose was found.
MATCHED = "matched"
PREDICTED = "predicted"             # moved too little since the last match: odometry carries it
UNMATCHED = "unmatched"             # scan matching is off (odometry only)
FIRST = "first"
FAILED = "match_failed"             # the prediction is kept


@dataclass(frozen=True)
class SlamConfig:
    """The SLAM parameters (the preset keys of the same names; units m, rad, s)."""

    scan_matching: bool = True
    loop_closure: bool = True
    keyframe_distance: float = 0.5
    keyframe_angle: float = 0.35
    keyframe_resolution: float = 0.05
    keyframe_max_points: int = 1000
    # σ added to the edge between consecutive keyframes (m, rad); loop edges get the
    # matcher's larger floor (see _add_keyframe)
    keyframe_edge_stddev_xy: float = 0.003
    keyframe_edge_stddev_yaw: float = 0.001
    local_map_keyframes: int = 15
    local_map_radius: float = 50.0                # m: local-map and scan points farther away are not matched
    match_min_distance: float = 0.1               # scans after less motion than this (by odometry) ...
    match_min_angle: float = math.radians(2.0)    # ... and less turn than this are not matched
    match_resolution: float = 0.1
    match_max_points: int = 400
    match_cell_sizes: Tuple[float, ...] = (1.0, 0.5)
    match_min_overlap: float = 0.35
    degeneracy_ratio: float = 0.04
    prediction_stddev_xy: float = 0.03
    prediction_stddev_yaw: float = math.radians(1.0)
    odometry_error_distance: float = 0.1          # σ_xy grows by this × distance moved
    odometry_error_rotation: float = 0.1          # σ_yaw grows by this × rotation
    odometry_error_yaw_per_metre: float = math.radians(2.0)   # σ_yaw grows by this × distance
    no_odometry_stddev_xy: float = 0.3            # without odometry: constant velocity ± this
    no_odometry_stddev_yaw: float = math.radians(10.0)
    loop_min_travel: float = 10.0
    loop_search_radius: float = 1.5
    loop_drift_rate: float = 0.05
    loop_max_search_radius: float = 8.0
    loop_search_yaw: float = math.radians(25.0)
    loop_search_interval: int = 3
    loop_submap_keyframes: int = 10
    loop_query_keyframes: int = 5
    loop_min_overlap: float = 0.55
    loop_max_ambiguity: float = 0.9
    loop_kernel: str = "cauchy"
    skew_correction: bool = False                 # keyframes: estimate the de-skewing's yaw-rate error

    def matcher(self) -> MatcherConfig:
        return replace(MatcherConfig(), cell_sizes=tuple(float(s) for s in self.match_cell_sizes),
                       min_overlap=self.match_min_overlap, degeneracy_ratio=self.degeneracy_ratio).validate()

    def loops(self) -> LoopConfig:
        return LoopConfig(enabled=self.loop_closure, min_travel=self.loop_min_travel,
                          search_radius=self.loop_search_radius, drift_rate=self.loop_drift_rate,
                          max_search_radius=self.loop_max_search_radius, search_yaw=self.loop_search_yaw,
                          search_interval=self.loop_search_interval, submap_keyframes=self.loop_submap_keyframes,
                          query_keyframes=self.loop_query_keyframes, min_overlap=self.loop_min_overlap,
                          max_ambiguity=self.loop_max_ambiguity)

    def validate(self) -> "SlamConfig":
        for name in ("degeneracy_ratio",):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1:
                raise ConfigError("parameter {!r} must lie in [0, 1), got {!r}".format(name, value))
        positive = ("keyframe_distance", "keyframe_angle", "keyframe_resolution", "match_resolution",
                    "local_map_radius",
                    "match_min_distance", "match_min_angle",
                    "prediction_stddev_xy", "prediction_stddev_yaw", "no_odometry_stddev_xy", "no_odometry_stddev_yaw",
                    "loop_search_radius", "loop_max_search_radius", "loop_search_yaw")
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 or not math.isfinite(value):
                raise ConfigError("parameter {!r} must be a positive number, got {!r}".format(name, value))
        for name in ("odometry_error_distance", "odometry_error_rotation", "odometry_error_yaw_per_metre",
                     "loop_min_travel", "loop_drift_rate", "keyframe_edge_stddev_xy", "keyframe_edge_stddev_yaw"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0 or not math.isfinite(value):
                raise ConfigError("parameter {!r} must be a number >= 0, got {!r}".format(name, value))
        for name, low in (("keyframe_max_points", 10), ("local_map_keyframes", 1), ("match_max_points", 20),
                          ("loop_search_interval", 1), ("loop_submap_keyframes", 1), ("loop_query_keyframes", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError("parameter {!r} must be an integer >= {}, got {!r}".format(name, low, value))
        for name in ("scan_matching", "loop_closure", "skew_correction"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError("parameter {!r} must be true or false, got {!r}".format(name, getattr(self, name)))
        for name in ("match_min_overlap", "loop_min_overlap", "loop_max_ambiguity"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value <= 1:
                raise ConfigError("parameter {!r} must lie in [0, 1], got {!r}".format(name, value))
        if self.loop_kernel not in ("cauchy", "huber", "none"):
            raise ConfigError("parameter 'loop_kernel' must be cauchy, huber or none, got {!r}".format(self.loop_kernel))
        self.matcher()
        return self


@dataclass
class ScanEstimate:
    """What the estimator made of one scan."""

    pose: np.ndarray                 # (3,) laser pose in the map frame at the scan's stamp
    status: str                      # MATCHED, PREDICTED, UNMATCHED, FIRST or FAILED
    match: Optional[MatchResult] = None
    keyframe: bool = False
    loops_closed: int = 0
    seconds: float = 0.0


@dataclass
class SlamStatistics:
    scans: int = 0
    matched: int = 0
    predicted: int = 0
    failed: Dict[str, int] = field(default_factory=dict)
    degenerate: int = 0
    skew_corrected: int = 0          # keyframes whose de-skewing's yaw-rate error was removed
    iterations: int = 0
    score_sum: float = 0.0
    keyframes: int = 0
    loop_searches: int = 0
    loops_closed: int = 0
    loops_removed: int = 0
    matching_time: float = 0.0
    loop_time: float = 0.0
    optimisation_time: float = 0.0
    last_score: float = 0.0

    def as_dict(self) -> Dict[str, object]:
        out = dict(self.__dict__)
        out["mean_score"] = self.score_sum / self.matched if self.matched else 0.0
        out["mean_iterations"] = self.iterations / self.matched if self.matched else 0.0
        del out["score_sum"]
        return out


class SlamEstimator:
    """Scan matching + keyframes + pose graph with loop closure (see the module docstring)."""

    def __init__(self, config: SlamConfig = SlamConfig()):
        self.config = config.validate()
        self.matcher = config.matcher()
        self.keyframes = KeyframeStore(config.keyframe_resolution, config.keyframe_max_points)
        self.graph = PoseGraph(kernel=config.loop_kernel)
        self.loops = LoopCloser(config.loops(), self.matcher)
        self.loops.matcher_resolution = config.match_resolution
        self.stats = SlamStatistics()
        self.local_map: Optional[LocalMap] = None
        self.version = 0                         # changes whenever keyframe poses change
        self._last_pose: Optional[np.ndarray] = None
        self._last_odom: Optional[np.ndarray] = None
        self._last_stamp: Optional[float] = None
        self._velocity: Optional[Tuple[np.ndarray, float]] = None   # (relative motion, dt) of the last step
        self._last_status = FIRST
        self._matched_odom: Optional[np.ndarray] = None   # odometry at the last matched scan
        self._segment_start = 0                    # the first keyframe of this session (after a continue)
        self._saved_map_to_odom: Optional[np.ndarray] = None
        self._relocalize_at: Optional[np.ndarray] = None
        self._relocalize_stddev = (0.5, math.radians(15.0))
        self._stamps: List[float] = []
        self._anchor: List[int] = []              # per scan: its keyframe
        self._relative: List[np.ndarray] = []     # per scan: its pose in that keyframe's frame

    # ------------------------------------------------------------------ state
    @property
    def pose(self) -> Optional[np.ndarray]:
        """The latest laser pose in the map frame."""
        return None if self._last_pose is None else self._last_pose.copy()

    @property
    def map_to_odom(self) -> np.ndarray:
        """The map → odom correction (3,): map pose = map_to_odom ⊕ odometry pose."""
        if self._last_pose is None or self._last_odom is None:
            return np.zeros(3)
        return se2.compose(self._last_pose, se2.inverse(self._last_odom))

    @property
    def keyframe_poses(self) -> np.ndarray:
        return self.graph.poses

    def trajectory(self) -> Tuple[np.ndarray, np.ndarray]:
        """(stamps (S,), poses (S, 3)) of every scan processed, at the current (optimised)
        keyframe poses."""
        if not self._stamps:
            return np.zeros(0), np.zeros((0, 3))
        poses = se2.compose(self.graph.poses[np.array(self._anchor)], np.array(self._relative))
        return np.array(self._stamps), poses

    # ------------------------------------------------------------------ processing
    def process(self, stamp: float, points: np.ndarray, odom_pose=None, times=None) -> ScanEstimate:
        """One scan: ``points`` (N, 2) in the laser frame at ``stamp``; ``odom_pose`` the
        odometry's laser pose then (None without odometry); ``times`` (N,) each point's ray
        time after ``stamp`` (s), for a sweeping laser: a scan that becomes a keyframe then
        has the yaw-rate error of its de-skewing estimated and removed (``skew_correction``)
        before its points join the map."""
        started = time.perf_counter()
        cfg = self.config
        odom = None if odom_pose is None else np.asarray(odom_pose, dtype=float)
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if times is not None:
            times = np.asarray(times, dtype=float).reshape(-1)
            if len(times) != len(points) or not cfg.skew_correction or not np.isfinite(times).all():
                times = None
        self.stats.scans += 1
        if not len(self.keyframes):
            pose = odom.copy() if odom is not None else np.zeros(3)
            estimate = ScanEstimate(pose, FIRST)
            self._add_keyframe(stamp, points, odom, pose, None, estimate)
            self._matched_odom = odom
        elif self._last_pose is None:
            estimate = self._continue(stamp, points, odom)
        else:
            prediction, prior = self._predict(stamp, odom)
            anchor_pose = self.graph.poses[len(self.keyframes) - 1]
            # A scan that will be a keyframe is always matched: its points become the map.
            keyframe_due = se2.distance(anchor_pose, prediction) >= 0.8 * cfg.keyframe_distance or \
                se2.angle_difference(anchor_pose, prediction) >= 0.8 * cfg.keyframe_angle
            estimate = self._estimate(points, odom, prediction, prior, always=keyframe_due,
                                      times=times if keyframe_due else None)
            if stamp > self._last_stamp:      # for the constant-velocity prediction (no odometry)
                self._velocity = (se2.between(self._last_pose, estimate.pose), stamp - self._last_stamp)
            anchor = len(self.keyframes) - 1
            anchor_pose = self.graph.poses[anchor]
            if se2.distance(anchor_pose, estimate.pose) >= cfg.keyframe_distance or \
                    se2.angle_difference(anchor_pose, estimate.pose) >= cfg.keyframe_angle:
                if estimate.match is not None and estimate.status == MATCHED and estimate.match.skew:
                    points = unskew(points, times, estimate.match.skew)
                    self.stats.skew_corrected += 1
                self._add_keyframe(stamp, points, odom, estimate.pose, prior, estimate)
        self._last_pose, self._last_odom, self._last_stamp = estimate.pose.copy(), odom, float(stamp)
        anchor = len(self.keyframes) - 1
        self._stamps.append(float(stamp))
        self._anchor.append(anchor)
        self._relative.append(se2.between(self.graph.poses[anchor], estimate.pose))
        estimate.seconds = time.perf_counter() - started
        return estimate

    def _predict(self, stamp: float, odom: Optional[np.ndarray]) -> Tuple[np.ndarray, Prior]:
        cfg = self.config
        if odom is not None and self._last_odom is not None:
            delta = se2.between(self._last_odom, odom)
            distance, turn = math.hypot(delta[0], delta[1]), abs(delta[2])
            sxy = cfg.prediction_stddev_xy + cfg.odometry_error_distance * distance
            syaw = cfg.prediction_stddev_yaw + cfg.odometry_error_rotation * turn + \
                cfg.odometry_error_yaw_per_metre * distance
        else:
            delta = np.zeros(3)
            if self._velocity is not None and self._last_stamp is not None:
                motion, dt = self._velocity
                delta = motion * ((stamp - self._last_stamp) / dt) if dt > 0 else motion
            sxy, syaw = cfg.no_odometry_stddev_xy, cfg.no_odometry_stddev_yaw
        prediction = se2.compose(self._last_pose, delta)
        return prediction, Prior.diagonal(prediction, sxy, syaw)

    def _estimate(self, points: np.ndarray, odom, prediction: np.ndarray, prior: Prior,
                  always: bool = False, times: Optional[np.ndarray] = None) -> ScanEstimate:
        cfg = self.config
        if not cfg.scan_matching:
            return ScanEstimate(prediction, UNMATCHED)
        if odom is not None and self._matched_odom is not None and self._last_status != FAILED and not always:
            # Moved less than match_min_distance / match_min_angle since the last matched
            # scan (by odometry): the odometry carries the pose from there (as
            # slam_toolbox and gmapping process only scans after some travel).
            delta = se2.between(self._matched_odom, odom)
            if math.hypot(delta[0], delta[1]) < cfg.match_min_distance and abs(delta[2]) < cfg.match_min_angle:
                self.stats.predicted += 1
                return ScanEstimate(prediction, PREDICTED)
        started = time.perf_counter()
        index = self._query_index(points)
        query = points[index]
        query_times = None if times is None else times[index]
        sxy = math.sqrt(prior.covariance[0, 0])
        syaw = math.sqrt(prior.covariance[2, 2])
        confident = sxy <= 0.1 and syaw <= math.radians(3.0)
        fine = [len(self.local_map.levels) - 1]
        # Odometry first: from the prediction (the fine level alone when it is close).
        result = match(self.local_map, query, prediction, prior, self.matcher, levels=fine if confident else None,
                       times=query_times)
        if not result.success:
            # Then the whole basin: every level and headings around the prediction; the
            # better of the two by the final score (a heading search alone can prefer a
            # wrong heading, so it never replaces a good match from the prediction).
            searched = match(self.local_map, query, prediction, prior, self.matcher,
                             search_yaw=max(3 * syaw, math.radians(10.0)), times=query_times)
            if searched.success and (not result.success or searched.score > result.score):
                result = searched
        self.stats.matching_time += time.perf_counter() - started
        self.stats.iterations += result.iterations
        if result.degenerate:
            self.stats.degenerate += 1
        self._matched_odom = odom
        if result.success:
            self.stats.matched += 1
            self.stats.score_sum += result.score
            self.stats.last_score = result.score
            self._last_status = MATCHED
            return ScanEstimate(result.pose, MATCHED, result)
        self.stats.failed[result.reason] = self.stats.failed.get(result.reason, 0) + 1
        self._last_status = FAILED
        return ScanEstimate(prediction, FAILED, result)

    def _query(self, points: np.ndarray) -> np.ndarray:
        """A scan's points for matching: within local_map_radius, thinned."""
        return points[self._query_index(points)]

    def _query_index(self, points: np.ndarray) -> np.ndarray:
        """Indices of :meth:`_query`'s points in ``points``."""
        cfg = self.config
        near = np.flatnonzero(np.hypot(points[:, 0], points[:, 1]) <= cfg.local_map_radius)
        return near[voxel_indices(points[near], cfg.match_resolution, cfg.match_max_points)]

    # ------------------------------------------------------------------ keyframes and loops
    def _add_keyframe(self, stamp: float, points: np.ndarray, odom, pose: np.ndarray, prior: Optional[Prior],
                      estimate: ScanEstimate) -> None:
        cfg = self.config
        previous = len(self.keyframes) - 1
        travel = 0.0
        if previous >= 0:
            travel = self.keyframes[previous].travel + float(se2.distance(self.graph.poses[previous], pose))
        self.keyframes.add(stamp, points, odom, travel)
        key = self.graph.add_pose(pose)
        if previous >= 0:
            if estimate.match is not None and estimate.status == MATCHED:
                # Both keyframes were matched against much the same local map from much the
                # same place, so most of NDT's bias (the matcher's covariance floor, 1 cm /
                # 0.23 deg, right for a loop closure's different view) is common to them and
                # cancels in their relative pose; with the full floor the chain of keyframes
                # is several times softer than it is (measured on replayed demos: 3 mm per
                # edge), and every loop closure's own error bends it.
                sxy, syaw = cfg.keyframe_edge_stddev_xy, cfg.keyframe_edge_stddev_yaw
                covariance = estimate.match.model_covariance + np.diag([sxy * sxy, sxy * sxy, syaw * syaw])
            else:
                covariance = prior.covariance
            relative = se2.between(self.graph.poses[previous], pose)
            self.graph.add_edge(previous, key, relative, covariance_to_local(covariance, pose[2]), ODOMETRY)
        started = time.perf_counter()
        self.graph.optimise()
        self.stats.optimisation_time += time.perf_counter() - started
        self.stats.keyframes = len(self.keyframes)
        estimate.keyframe = True
        if cfg.loop_closure and self.loops.due(key):
            estimate.loops_closed = self._close_loops(key)
        self.version += 1
        estimate.pose = self.graph.poses[key].copy()
        self._rebuild_local_map()

    def _close_loops(self, j: int) -> int:
        started = time.perf_counter()
        loops = self.loops
        loops.last_search = j
        candidates = loops.candidates(self.graph.poses, self.keyframes.travel, j, self.config.local_map_keyframes)
        closed = 0
        if candidates:
            self.stats.loop_searches += 1
        for i, radius in candidates:
            found: Optional[LoopCandidate] = loops.verify(self.keyframes, self.graph.poses, i, j, radius)
            if found is None:
                continue
            relative = se2.between(self.graph.poses[i], found.pose)
            edge = self.graph.add_edge(i, j, relative, covariance_to_local(found.covariance, found.pose[2]), LOOP)
            optimised = time.perf_counter()
            self.graph.optimise(extra_iterations=3)
            self.stats.optimisation_time += time.perf_counter() - optimised
            if self.graph.residual(edge) > loops.config.max_residual:
                self.graph.remove(edge)
                self.stats.loops_removed += 1
                continue
            closed += 1
            loops.last_closure_travel = self.keyframes[j].travel
            loops.last_closure = j
        self.stats.loops_closed += closed
        self.stats.loop_time += time.perf_counter() - started
        return closed

    def _rebuild_local_map(self, around: Optional[np.ndarray] = None) -> None:
        """The local map: the last ``local_map_keyframes`` keyframes of the current segment
        (since the map was started or continued), filled up, while the segment is shorter,
        with the older keyframes nearest to ``around`` (default: the latest keyframe)."""
        count, wanted = len(self.keyframes), self.config.local_map_keyframes
        window = list(range(max(self._segment_start, count - wanted), count))
        if len(window) < wanted and self._segment_start > 0:
            centre = self.graph.poses[count - 1] if around is None else around
            older = np.arange(self._segment_start)
            nearest = older[np.argsort(se2.distance(self.graph.poses[older], centre))][:wanted - len(window)]
            window = sorted(nearest.tolist()) + window
        points = self.keyframes.points_in_map(self.graph.poses, window)
        centre = self.graph.poses[count - 1] if around is None else around
        points = points[np.hypot(points[:, 0] - centre[0], points[:, 1] - centre[1]) <= self.config.local_map_radius]
        self.local_map = LocalMap(voxel_filter(points, self.config.match_resolution), self.matcher)

    # ------------------------------------------------------------------ saving and continuing
    def state(self) -> Dict[str, object]:
        """Everything needed to continue this map later (keyframes, pose graph, the last
        map → odom correction), as arrays."""
        frames = self.keyframes.frames
        counts = np.array([len(f.points) for f in frames], dtype=np.int64)
        graph = self.graph.state()
        return {
            "stamps": np.array([f.stamp for f in frames]),
            "poses": graph["poses"],
            "odom_poses": np.array([f.odom_pose if f.odom_pose is not None else (np.nan,) * 3 for f in frames]
                                   ).reshape(-1, 3),
            "travel": np.array([f.travel for f in frames]),
            "point_counts": counts,
            "points": np.vstack([f.points for f in frames]) if frames else np.zeros((0, 2), np.float32),
            "edges": graph["edges"],
            "edge_kinds": graph["kinds"],
            "map_to_odom": self.map_to_odom,
        }

    @classmethod
    def from_state(cls, config: SlamConfig, state: Dict[str, object]) -> "SlamEstimator":
        """An estimator holding a saved map; the next scan continues it (see :meth:`_continue`)."""
        estimator = cls(config)
        poses = np.asarray(state["poses"], dtype=float).reshape(-1, 3)
        counts = np.asarray(state["point_counts"], dtype=np.int64)
        points = np.asarray(state["points"], dtype=np.float32).reshape(-1, 2)
        ends = np.cumsum(counts)
        odom = np.asarray(state["odom_poses"], dtype=float).reshape(-1, 3)
        for k in range(len(poses)):
            frame_points = points[ends[k] - counts[k]:ends[k]]
            estimator.keyframes.frames.append(Keyframe(float(state["stamps"][k]), frame_points,
                                                       None if np.isnan(odom[k]).any() else odom[k],
                                                       float(state["travel"][k])))
            estimator.graph.add_pose(poses[k])
        for row, kind in zip(np.asarray(state["edges"], dtype=float).reshape(-1, 11), state["edge_kinds"]):
            covariance = np.zeros((3, 3))
            covariance[np.triu_indices(3)] = row[5:11]
            covariance = covariance + np.triu(covariance, 1).T
            estimator.graph.add_edge(int(row[0]), int(row[1]), row[2:5], covariance, kind)
        if len(poses):
            estimator.graph.optimise()
        estimator.stats.keyframes = len(poses)
        estimator.stats.loops_closed = sum(1 for k in state["edge_kinds"] if k == LOOP)
        estimator._saved_map_to_odom = np.asarray(state.get("map_to_odom", np.zeros(3)), dtype=float)
        estimator._segment_start = len(poses)
        estimator.loops.last_closure_travel = None
        estimator.version += 1
        return estimator

    def _continue(self, stamp: float, points: np.ndarray, odom) -> ScanEstimate:
        """The first scan after a saved map was loaded: predicted with the saved map → odom
        correction (the same odometry frame: the mapping node restarted while the robot's
        odometry went on; after a reboot give the pose with :meth:`relocalize`), matched with
        a wide prior against the saved keyframes nearest to it, and joined to the nearest
        one by an edge, so the new keyframes and the old map form one graph."""
        guess = self._relocalize_at
        if guess is None:
            correction = self._saved_map_to_odom if self._saved_map_to_odom is not None else np.zeros(3)
            guess = se2.compose(correction, odom) if odom is not None else self.graph.poses[-1].copy()
        prior = Prior.diagonal(guess, self._relocalize_stddev[0], self._relocalize_stddev[1])
        self._rebuild_local_map(around=guess)
        query = self._query(points)
        result = match(self.local_map, query, guess, prior, self.matcher,
                       search_yaw=min(math.pi, 3 * self._relocalize_stddev[1]))
        pose = result.pose if result.success else guess
        nearest = int(np.argmin(se2.distance(self.graph.poses, pose)))
        travel = self.keyframes[nearest].travel + float(se2.distance(self.graph.poses[nearest], pose))
        self.keyframes.add(stamp, points, odom, travel)
        key = self.graph.add_pose(pose, prior_covariance=None if result.success else prior.covariance)
        if result.success:
            self.graph.add_edge(nearest, key, se2.between(self.graph.poses[nearest], pose),
                                covariance_to_local(result.covariance, pose[2]), ODOMETRY)
            self.stats.matched += 1
        else:
            self.stats.failed[result.reason] = self.stats.failed.get(result.reason, 0) + 1
        self.graph.optimise()
        self.stats.keyframes = len(self.keyframes)
        self.version += 1
        self._matched_odom = odom
        self._relocalize_at = None
        pose = self.graph.poses[key].copy()
        self._rebuild_local_map()
        estimate = ScanEstimate(pose, MATCHED if result.success else FAILED, result, keyframe=True)
        return estimate

    def relocalize(self, pose, stddev_xy: float = 0.5, stddev_yaw: float = math.radians(15.0)) -> None:
        """Continue the map from ``pose`` (map frame) ± the given uncertainty at the next
        scan, instead of the saved map → odom correction (the robot was moved, or rebooted
        and its odometry restarted)."""
        self._relocalize_at = np.asarray(pose, dtype=float).copy()
        self._relocalize_stddev = (stddev_xy, stddev_yaw)
        self._last_pose = None

    def map_points(self) -> np.ndarray:
        """(P, 2) every keyframe's points at its current pose, in the map frame."""
        return self.keyframes.points_in_map(self.graph.poses, range(len(self.keyframes)))
