"""The pose graph: keyframes as GTSAM ``Pose2`` variables, relative-pose edges; the chain
of keyframes optimised incrementally with ISAM2 (Kaess et al. 2012), loop closures
decided by graduated non-convexity (GNC, Yang et al. 2020) over the whole graph.

Edges: ``odometry`` between consecutive keyframes (from scan matching: trusted, Gaussian);
``loop`` closures, each a candidate until :meth:`PoseGraph.close_loops` has decided it:
GNC with a truncated-least-squares loss starts from a convex surrogate - every closure
pulls, however far the chain has drifted, so a true closure can correct metres of drift -
and grows non-convex until each closure either agrees with the chain and the other
closures (weight 1, kept) or is an outlier (weight 0, taken out), so one wrong closure
cannot fold the map and a right one is not lost for being large.  (A robust kernel on
the closures in ISAM2 instead cannot tell the two apart: it down-weights every large
residual, true or false.)  After each decision ISAM2 is rebuilt from the GNC estimate
with the kept closures as Gaussian edges.  ``prior`` on the first keyframe anchors the
map frame.  Covariances are given in the frame of the edge's second pose (GTSAM's
``BetweenFactorPose2`` error is in the local coordinates of the measured relative pose).

Every optimisation is guarded: GTSAM's errors on a degenerate system (an indeterminate
linear system, a non-positive-definite covariance) are caught and reported as
:class:`GraphError`, the graph as it was before the update.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np

import gtsam

ODOMETRY = "odometry"
LOOP = "loop"
KERNELS = ("cauchy", "huber", "none")
GNC_WEIGHT_KEPT = 0.5       # a closure whose GNC weight ends above this is an inlier


class GraphError(RuntimeError):
    """An optimisation GTSAM could not do (the update was not applied)."""


@dataclass
class Edge:
    """One relative-pose measurement: pose ``j`` in the frame of pose ``i``."""

    i: int
    j: int
    relative: np.ndarray          # (3,) x, y, yaw
    covariance: np.ndarray        # (3, 3)
    kind: str = ODOMETRY
    factor: int = -1              # ISAM2's factor index (for removal)
    active: bool = True
    noise: object = None          # its GTSAM noise model (built once)


@dataclass
class Prior:
    """An absolute prior on one pose (the anchor, or a pose given by the user)."""

    key: int
    pose: np.ndarray
    covariance: np.ndarray


def _pose2(p) -> "gtsam.Pose2":
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


# Every covariance entering the graph is conditioned: its standard deviations within
# [1 mm, 1 km] and [0.001 deg, 1e3 rad] (eigenvalues clipped), so that no measurement - a
# map file's, a user's, a degenerate match's - can make the system indeterminate.
MIN_STDDEV = (1e-3, math.radians(1e-3))
MAX_STDDEV = (1e3, 1e3)


def conditioned(covariance: np.ndarray) -> np.ndarray:
    """``covariance`` (3, 3) symmetric, finite, its eigenvalues clipped to the bounds above
    (translation and rotation scaled alike by their bounds)."""
    c = np.asarray(covariance, dtype=float).reshape(3, 3)
    if not np.isfinite(c).all():
        c = np.diag([MAX_STDDEV[0] ** 2] * 2 + [MAX_STDDEV[1] ** 2])
    c = 0.5 * (c + c.T)
    scale = np.array([MIN_STDDEV[0], MIN_STDDEV[0], MIN_STDDEV[1]])
    unit = c / np.outer(scale, scale)                     # in units of the floor
    values, vectors = np.linalg.eigh(unit)
    limit = (MAX_STDDEV[0] / MIN_STDDEV[0]) ** 2
    values = np.clip(values, 1.0, limit)
    unit = (vectors * values) @ vectors.T
    return 0.5 * (unit + unit.T) * np.outer(scale, scale)


def _gaussian(covariance: np.ndarray):
    return gtsam.noiseModel.Gaussian.Covariance(conditioned(covariance))


def _between(edge: Edge):
    if edge.noise is None:
        edge.noise = _gaussian(edge.covariance)
    return gtsam.BetweenFactorPose2(edge.i, edge.j, _pose2(edge.relative), edge.noise)


class PoseGraph:
    """Keyframe poses and the edges between them (see the module docstring)."""

    def __init__(self, kernel: str = "cauchy", kernel_width: float = 1.0, relinearize_threshold: float = 0.01):
        """``kernel``: the robust loss of closures *between* GNC decisions (while ISAM2
        adds the chain; kept closures are Gaussian); kept for the configuration's sake:
        'none' makes GNC's decisions the only check."""
        if kernel not in KERNELS:
            raise ValueError("loop kernel must be one of {}, got {!r}".format(", ".join(KERNELS), kernel))
        self.kernel, self.kernel_width = kernel, kernel_width
        self.relinearize_threshold = relinearize_threshold
        self._isam = self._new_isam()
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._pending_factors: List[Optional[Edge]] = []
        self.edges: List[Edge] = []
        self.priors: List[Prior] = []
        self._poses = np.zeros((0, 3))
        self._count = 0
        self.optimisation_time = 0.0
        self.optimisations = 0
        self.gnc_runs = 0
        self.errors = 0
        self.closures_dropped = 0
        self.last_error: Optional[str] = None

    def _new_isam(self):
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.relinearize_threshold)
        params.relinearizeSkip = 1
        return gtsam.ISAM2(params)

    def __len__(self) -> int:
        return self._count

    @property
    def poses(self) -> np.ndarray:
        """(K, 3) the latest estimate of every pose (x, y, yaw)."""
        return self._poses

    def add_pose(self, initial, prior_covariance: Optional[np.ndarray] = None) -> int:
        """A new pose variable with the initial estimate ``initial``; the first gets a prior
        (``prior_covariance``, default 1 mm / 0.06°) that anchors the map frame."""
        key = self._count
        self._new_values.insert(key, _pose2(initial))
        if key == 0 or prior_covariance is not None:
            covariance = prior_covariance if prior_covariance is not None else np.diag([1e-6, 1e-6, 1e-6])
            prior = Prior(key, np.asarray(initial, dtype=float).copy(), np.asarray(covariance, dtype=float).copy())
            self.priors.append(prior)
            self._new_factors.add(gtsam.PriorFactorPose2(key, _pose2(initial), _gaussian(covariance)))
            self._pending_factors.append(None)
        self._count += 1
        self._poses = np.vstack([self._poses, np.asarray(initial, dtype=float)[None, :]])
        return key

    def add_edge(self, i: int, j: int, relative, covariance, kind: str = ODOMETRY, kept: bool = False) -> Edge:
        """Measured pose ``j`` in the frame of pose ``i`` with ``covariance`` (3, 3) in j's
        frame.  A ``loop`` edge is a candidate: it joins the graph with
        :meth:`close_loops` (``kept``: one decided before, e.g. in a saved map)."""
        edge = Edge(int(i), int(j), np.asarray(relative, dtype=float).copy(), np.asarray(covariance, dtype=float).copy(),
                    kind)
        self.edges.append(edge)
        if kind == LOOP and not kept:
            edge.active = False          # decided by close_loops
            return edge
        self._new_factors.add(_between(edge))
        self._pending_factors.append(edge)
        return edge

    def optimise(self, extra_iterations: int = 0) -> np.ndarray:
        """Hand the new poses and edges to ISAM2 and update the estimate; raises
        :class:`GraphError` (nothing added) if GTSAM cannot solve it."""
        started = time.perf_counter()
        try:
            result = self._isam.update(self._new_factors, self._new_values)
            for _ in range(extra_iterations):
                self._isam.update()
            estimate = self._isam.calculateEstimate()
        except RuntimeError as error:       # GTSAM's IndeterminateLinearSystem and kin
            # The new edges say almost nothing then: weakened to 1 m / 1 rad, the graph is
            # rebuilt from the current estimate (every pose stays connected).
            for edge in self._pending_factors:
                if edge is not None:
                    edge.covariance, edge.noise = np.diag([1.0, 1.0, 1.0]), None
            self._new_factors, self._new_values, self._pending_factors = (gtsam.NonlinearFactorGraph(), gtsam.Values(),
                                                                          [])
            self._fail(error)
            self._rebuild_safely(self._values_of(self._poses))
            raise GraphError(self.last_error) from None
        for edge, index in zip(self._pending_factors, result.getNewFactorsIndices()):
            if edge is not None:
                edge.factor = int(index)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._pending_factors = []
        self._poses = self._extract(estimate)
        self.optimisation_time += time.perf_counter() - started
        self.optimisations += 1
        return self._poses

    def _fail(self, error) -> None:
        self.errors += 1
        self.last_error = "the pose graph could not be optimised ({}): {}".format(
            type(error).__name__, str(error).strip().splitlines()[0] if str(error).strip() else "no detail")

    @staticmethod
    def _extract(values) -> np.ndarray:
        # Keys are 0 … K−1, and extractPose2 returns the poses in key order.
        return np.asarray(gtsam.utilities.extractPose2(values), dtype=float).reshape(-1, 3)

    @staticmethod
    def _values_of(poses: np.ndarray):
        values = gtsam.Values()
        for key, pose in enumerate(poses):
            values.insert(key, _pose2(pose))
        return values

    def _graph(self, loops: List[Edge]):
        """The priors, the chain and ``loops`` as one NonlinearFactorGraph; returns it and
        the factor index of each loop."""
        graph = gtsam.NonlinearFactorGraph()
        for prior in self.priors:
            graph.add(gtsam.PriorFactorPose2(prior.key, _pose2(prior.pose), _gaussian(prior.covariance)))
        for edge in self.edges:
            if edge.kind != LOOP:
                graph.add(_between(edge))
        indices = []
        for edge in loops:
            indices.append(graph.size())
            graph.add(_between(edge))
        return graph, indices

    def _rebuild(self, values) -> None:
        """A new ISAM2 holding the priors, the chain and the kept closures, from ``values``."""
        graph, indices = self._graph([e for e in self.edges if e.kind == LOOP and e.active])
        isam = self._new_isam()
        result = isam.update(graph, values)
        new = list(result.getNewFactorsIndices())
        for edge in self.edges:
            edge.factor = -1
        chain = [e for e in self.edges if e.kind != LOOP]
        for edge, index in zip(chain, new[len(self.priors):len(self.priors) + len(chain)]):
            edge.factor = int(index)
        for edge, index in zip([e for e in self.edges if e.kind == LOOP and e.active], new[len(new) - len(indices):]):
            edge.factor = int(index)
        self._isam = isam
        self._poses = self._extract(isam.calculateEstimate())

    def _rebuild_safely(self, values) -> None:
        """:meth:`_rebuild` after a failure; if GTSAM cannot solve even that (seen on a
        laser-only outdoor log: hundreds of chain edges weakened, stiff closures across
        them), the closures are dropped (counted in ``closures_dropped``) and the priors and
        the chain - a tree, always solvable - are rebuilt alone."""
        try:
            self._rebuild(values)
        except RuntimeError:
            for edge in self.edges:
                if edge.kind == LOOP and edge.active:
                    edge.active = False
                    self.closures_dropped += 1
            self._rebuild(values)

    def close_loops(self, candidates: List[Edge]) -> Dict[int, bool]:
        """Decide the candidate closures (and re-decide the kept ones) by GNC over the whole
        graph, the chain and priors known inliers; then rebuild ISAM2 with the kept ones
        (module docstring).  Returns {id(edge): kept} for every closure judged."""
        self.optimise()                  # the chain up to date first
        loops = [e for e in self.edges if e.kind == LOOP and (e.active or any(e is c for c in candidates))]
        if not loops:
            return {}
        started = time.perf_counter()
        graph, indices = self._graph(loops)
        initial = self._values_of(self._poses)
        try:
            params = gtsam.GncLMParams()
            params.setLossType(gtsam.GncLossType.TLS)
            params.setKnownInliers([i for i in range(graph.size()) if i not in set(indices)])
            optimizer = gtsam.GncLMOptimizer(graph, initial, params)
            optimizer.setInlierCostThresholdsAtProbability(0.99)
            values = optimizer.optimize()
            weights = np.asarray(optimizer.getWeights(), dtype=float)
            kept = {id(edge): bool(weights[index] > GNC_WEIGHT_KEPT) for edge, index in zip(loops, indices)}
            for edge in loops:
                edge.active = kept[id(edge)]
            self._rebuild(values)
        except RuntimeError as error:
            self._fail(error)
            for edge in candidates:
                edge.active = False
            self._rebuild_safely(initial)
            raise GraphError(self.last_error) from None
        finally:
            self.optimisation_time += time.perf_counter() - started
        self.gnc_runs += 1
        return kept

    def residual(self, edge: Edge) -> float:
        """Mahalanobis² of an edge's measurement against the current estimate (its
        chi-square, 3 degrees of freedom)."""
        a, b = self._poses[edge.i], self._poses[edge.j]
        predicted = _pose2(a).between(_pose2(b))
        error = predicted.between(_pose2(edge.relative))
        e = np.array([error.x(), error.y(), error.theta()])
        return float(e @ np.linalg.solve(edge.covariance, e))

    def marginal_covariance(self, key: int) -> np.ndarray:
        """(3, 3) marginal covariance of pose ``key`` (in its own frame)."""
        return np.asarray(self._isam.marginalCovariance(int(key)))

    def loops(self, active_only: bool = True) -> List[Edge]:
        return [e for e in self.edges if e.kind == LOOP and (e.active or not active_only)]

    def state(self) -> Dict[str, object]:
        """Poses and edges as arrays (for map files: the chain and the kept closures)."""
        edges = [e for e in self.edges if e.active]
        return {
            "poses": self._poses.copy(),
            "edges": np.array([[e.i, e.j, *e.relative, *e.covariance[np.triu_indices(3)]] for e in edges]).reshape(-1, 11),
            "kinds": [e.kind for e in edges],
        }


def covariance_to_local(covariance: np.ndarray, yaw: float) -> np.ndarray:
    """A pose covariance whose translation is expressed in the parent (map) frame, given in
    the pose's own frame instead (rotation by −yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    r = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return r @ covariance @ r.T
