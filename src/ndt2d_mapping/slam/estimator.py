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
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from .. import se2
from .keyframes import Keyframe, KeyframeConfig, KeyframeStore
from .drift import ChainDrift, consistency, edge_variance
from .loop_closure import LoopCandidate, LoopCloser, LoopConfig
from .matcher import LocalMap, MatcherConfig, MatchResult, Prior, match, unskew, voxel_filter, voxel_indices
from .correlative import prior_weight
from .motion import MotionConfig, MotionPrior, no_odometry_hypotheses
from .registration import register
from .pose_graph import LOOP, ODOMETRY, Edge, GraphError, PoseGraph, covariance_to_local

# How a scan's pose was found.
MATCHED = "matched"
PREDICTED = "predicted"             # moved too little since the last match: odometry carries it
FIRST = "first"
FAILED = "match_failed"             # the prediction is kept


@dataclass
class ScanEstimate:
    """What the estimator made of one scan."""

    pose: np.ndarray                 # (3,) laser pose in the map frame at the scan's stamp
    status: str                      # MATCHED, PREDICTED, FIRST or FAILED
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
    loops_inconsistent: int = 0      # verified closures refused: more correction than the chain could drift
    graph_errors: int = 0            # optimisations GTSAM could not do (recovered: the edge weakened)
    closures_dropped: int = 0        # ... and loop closures dropped when even the rebuild could not be solved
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
    """Scan matching + keyframes + pose graph with loop closure (see the module docstring).

    ``settings``: the sections ``matcher``, ``keyframes``, ``loop_closure`` and ``motion``
    of :class:`~ndt2d_mapping.presets.Settings` (any object with those attributes)."""

    def __init__(self, settings):
        self.matcher: MatcherConfig = settings.matcher.validate()
        self.keyframe_config: KeyframeConfig = settings.keyframes.validate()
        self.loop_config: LoopConfig = settings.loop_closure.validate()
        self.motion: MotionConfig = settings.motion.validate()
        self.motion_prior = MotionPrior(self.motion)
        self._floor = (self.motion.stddev_xy, self.motion.stddev_yaw)
        self._alternatives: List[Tuple[Prior, float]] = []   # without odometry: other motion hypotheses, weights
        self._odometry = False                 # the last prediction was the odometry's
        self._typical_score = 0.5              # running mean of good matches' correlative scores
        self.settings = settings
        self.keyframes = KeyframeStore(self.keyframe_config.resolution, self.keyframe_config.max_points)
        self.graph = PoseGraph(kernel=self.loop_config.kernel)
        self.loops = LoopCloser(self.loop_config, self.matcher)
        self.drift = ChainDrift()                  # the chain's drift between keyframes (loop closure)
        self.stats = SlamStatistics()
        self.last_error: Optional[str] = None     # the last optimisation GTSAM could not do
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
        kf = self.keyframe_config
        odom = None if odom_pose is None else np.asarray(odom_pose, dtype=float)
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if times is not None:
            times = np.asarray(times, dtype=float).reshape(-1)
            if len(times) != len(points) or not self.matcher.skew_correction or not np.isfinite(times).all():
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
            keyframe_due = se2.distance(anchor_pose, prediction) >= 0.8 * kf.distance or \
                se2.angle_difference(anchor_pose, prediction) >= 0.8 * kf.angle
            estimate = self._estimate(points, odom, prediction, prior, always=keyframe_due,
                                      times=times if keyframe_due else None)
            if stamp >= self._last_stamp and (odom is not None or estimate.status == MATCHED):
                # for the constant-velocity prediction (no odometry; not from a failed match's guess)
                self._velocity = (se2.between(self._last_pose, estimate.pose), stamp - self._last_stamp)
            anchor = len(self.keyframes) - 1
            anchor_pose = self.graph.poses[anchor]
            if se2.distance(anchor_pose, estimate.pose) >= kf.distance or \
                    se2.angle_difference(anchor_pose, estimate.pose) >= kf.angle:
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
        elapsed = stamp - self._last_stamp if self._last_stamp is not None else 0.0
        prediction, sxy, syaw, floor = self.motion_prior.predict(self._last_pose, self._last_odom, odom,
                                                                 self._velocity, elapsed)
        self._floor = floor
        self._alternatives = []
        self._odometry = odom is not None and self._last_odom is not None
        if not self._odometry:
            weight = self.motion.no_odometry_alternative_weight
            self._alternatives = [(Prior.diagonal(pose, sxy, syaw), weight) for pose in
                                  no_odometry_hypotheses(self._last_pose, prediction, self._velocity, sxy, syaw)]
        return prediction, Prior.diagonal(prediction, sxy, syaw)

    def _estimate(self, points: np.ndarray, odom, prediction: np.ndarray, prior: Prior,
                  always: bool = False, times: Optional[np.ndarray] = None) -> ScanEstimate:
        cfg = self.matcher
        if odom is not None and self._matched_odom is not None and self._last_status != FAILED and not always:
            # Moved less than match_min_distance / match_min_angle since the last matched
            # scan (by odometry): the odometry carries the pose from there (as
            # slam_toolbox and gmapping process only scans after some travel).
            delta = se2.between(self._matched_odom, odom)
            if math.hypot(delta[0], delta[1]) < cfg.min_distance and abs(delta[2]) < cfg.min_angle:
                self.stats.predicted += 1
                return ScanEstimate(prediction, PREDICTED)
        started = time.perf_counter()
        index = self._query_index(points)
        query = points[index]
        query_times = None if times is None else times[index]
        result = register(self.local_map, query, prior, cfg, self._typical_score, query_times,
                          alternatives=self._alternatives,
                          least_window_yaw=0.0 if self._odometry else self.motion.no_odometry_window_yaw,
                          partial_overlap=not self._odometry or cfg.partial_overlap_with_odometry)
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
            self._typical_score += 0.1 * (result.search_score - self._typical_score)
            # The innovation from the hypothesis that explains the match best.
            nearest, _ = max([(prior, 1.0)] + self._alternatives, key=lambda p: p[1] * float(prior_weight(
                result.pose.copy(), p[0].pose, p[0].information, cfg.search_prior_softness)))
            self.motion_prior.learn(nearest.pose, result.pose, self._floor, self._odometry)
            return ScanEstimate(result.pose, MATCHED, result)
        self.stats.failed[result.reason] = self.stats.failed.get(result.reason, 0) + 1
        self._last_status = FAILED
        return ScanEstimate(prediction, FAILED, result)

    def _graph_failed(self, error: GraphError) -> None:
        """A GraphError caught (the graph recovered, see PoseGraph): counted, remembered."""
        self.stats.graph_errors += 1
        self.stats.closures_dropped = self.graph.closures_dropped
        self.last_error = str(error)

    def _query(self, points: np.ndarray) -> np.ndarray:
        """A scan's points for matching: within local_map_radius, thinned."""
        return points[self._query_index(points)]

    def _query_index(self, points: np.ndarray) -> np.ndarray:
        """Indices of :meth:`_query`'s points in ``points``."""
        near = np.flatnonzero(np.hypot(points[:, 0], points[:, 1]) <= self.keyframe_config.local_map_radius)
        return near[voxel_indices(points[near], self.matcher.query_resolution, self.matcher.query_max_points)]

    # ------------------------------------------------------------------ keyframes and loops
    def _add_keyframe(self, stamp: float, points: np.ndarray, odom, pose: np.ndarray, prior: Optional[Prior],
                      estimate: ScanEstimate) -> None:
        kf = self.keyframe_config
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
                sxy, syaw = kf.edge_stddev_xy, kf.edge_stddev_yaw
                covariance = estimate.match.model_covariance + np.diag([sxy * sxy, sxy * sxy, syaw * syaw])
            else:
                covariance = prior.covariance
            relative = se2.between(self.graph.poses[previous], pose)
            edge = self.graph.add_edge(previous, key, relative, covariance_to_local(covariance, pose[2]), ODOMETRY)
            self.drift.add(edge.covariance + edge_variance(relative, self.loop_config))
        started = time.perf_counter()
        try:
            self.graph.optimise()
        except GraphError as error:     # the new edge was weakened and the graph rebuilt: mapping goes on
            self._graph_failed(error)
        self.stats.optimisation_time += time.perf_counter() - started
        self.stats.keyframes = len(self.keyframes)
        estimate.keyframe = True
        if self.loop_config.enabled and self.loops.due(key):
            estimate.loops_closed = self._close_loops(key)
        self.version += 1
        estimate.pose = self.graph.poses[key].copy()
        self._rebuild_local_map()

    def _close_loops(self, j: int) -> int:
        """Search for closures of keyframe ``j``, verify them, and let the pose graph decide
        (GNC over the whole graph: a closure is kept when it agrees with the chain and the
        other closures).  Returns how many of the new ones were kept."""
        started = time.perf_counter()
        loops = self.loops
        loops.last_search = j
        poses = self.graph.poses
        self.drift.refresh(poses)
        candidates = loops.candidates(poses, self.keyframes.travel, j, self.keyframe_config.local_map_keyframes,
                                      drift=lambda i: math.sqrt(self.drift.between(i, j, poses)[0]))
        if candidates:
            self.stats.loop_searches += 1
        found: List[Edge] = []
        for i, radius in candidates:
            path = self.drift.between(i, j, poses)
            yaw_window = min(self.loop_config.search_yaw, 3.0 * math.sqrt(path[1]) + math.radians(2.0))
            verified: Optional[LoopCandidate] = loops.verify(self.keyframes, poses, i, j, radius, yaw_window)
            if verified is None:
                continue
            relative = se2.between(poses[i], verified.pose)
            covariance = covariance_to_local(verified.covariance, verified.pose[2])
            # The correction must be a drift the path between i and j could have (drift.py).
            if consistency(se2.between(poses[i], poses[j]), relative, path, covariance) > \
                    self.loop_config.max_correction:
                self.stats.loops_inconsistent += 1
                continue
            found.append(self.graph.add_edge(i, j, relative, covariance, LOOP))
        closed = 0
        if found:
            before = {id(e) for e in self.graph.loops()}
            optimised = time.perf_counter()
            try:
                kept = self.graph.close_loops(found)
            except GraphError as error:
                self._graph_failed(error)
                kept = {}
            self.stats.optimisation_time += time.perf_counter() - optimised
            closed = sum(1 for e in found if kept.get(id(e)))
            # Closures kept before and now found inconsistent, and new ones refused.
            self.stats.loops_removed += sum(1 for e in found if not kept.get(id(e))) + \
                sum(1 for key in before if not kept.get(key, True))
            self.stats.loops_closed = len(self.graph.loops())
            if closed:
                loops.last_closure_travel = self.keyframes[j].travel
                loops.last_closure = j
        self.stats.loop_time += time.perf_counter() - started
        return closed

    def _rebuild_local_map(self, around: Optional[np.ndarray] = None) -> None:
        """The local map: the last ``local_map_keyframes`` keyframes of the current segment
        (since the map was started or continued), filled up, while the segment is shorter,
        with the older keyframes nearest to ``around`` (default: the latest keyframe)."""
        count, wanted = len(self.keyframes), self.keyframe_config.local_map_keyframes
        window = list(range(max(self._segment_start, count - wanted), count))
        if len(window) < wanted and self._segment_start > 0:
            centre = self.graph.poses[count - 1] if around is None else around
            older = np.arange(self._segment_start)
            nearest = older[np.argsort(se2.distance(self.graph.poses[older], centre))][:wanted - len(window)]
            window = sorted(nearest.tolist()) + window
        points = self.keyframes.points_in_map(self.graph.poses, window)
        centre = self.graph.poses[count - 1] if around is None else around
        points = points[np.hypot(points[:, 0] - centre[0], points[:, 1] - centre[1]) <= self.keyframe_config.local_map_radius]
        self.local_map = LocalMap(voxel_filter(points, self.matcher.query_resolution), self.matcher, around=centre)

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
    def from_state(cls, settings, state: Dict[str, object]) -> "SlamEstimator":
        """An estimator holding a saved map; the next scan continues it (see :meth:`_continue`)."""
        estimator = cls(settings)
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
        into: Dict[int, np.ndarray] = {}
        for row, kind in zip(np.asarray(state["edges"], dtype=float).reshape(-1, 11), state["edge_kinds"]):
            covariance = np.zeros((3, 3))
            covariance[np.triu_indices(3)] = row[5:11]
            covariance = covariance + np.triu(covariance, 1).T
            edge = estimator.graph.add_edge(int(row[0]), int(row[1]), row[2:5], covariance, kind, kept=True)
            if kind != LOOP:
                into[edge.j] = edge.covariance + edge_variance(edge.relative, estimator.loop_config)
        for k in range(1, len(poses)):      # the chain's drift: the edge into each keyframe (else a wide one)
            estimator.drift.add(into.get(k, np.diag([1.0, 1.0, 1.0])))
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
            relative = se2.between(self.graph.poses[nearest], pose)
            edge = self.graph.add_edge(nearest, key, relative, covariance_to_local(result.covariance, pose[2]), ODOMETRY)
            self.drift.add(edge.covariance + edge_variance(relative, self.loop_config))
            self.stats.matched += 1
        else:
            self.drift.add(prior.covariance)
            self.stats.failed[result.reason] = self.stats.failed.get(result.reason, 0) + 1
        try:
            self.graph.optimise()
        except GraphError as error:
            self._graph_failed(error)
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
