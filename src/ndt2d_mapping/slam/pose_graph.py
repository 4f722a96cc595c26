"""The pose graph: keyframes as GTSAM ``Pose2`` variables, relative-pose edges, optimised
incrementally with ISAM2 (Kaess et al. 2012).

Edges: ``odometry`` between consecutive keyframes (from scan matching, Gaussian noise);
``loop`` closures, with a robust kernel (Cauchy by default), so that one wrong closure
is down-weighted instead of folding the map; ``prior`` on the first keyframe (the map
frame's anchor).  Covariances are given in the frame of the edge's second pose (GTSAM's
``BetweenFactorPose2`` error is in the local coordinates of the measured relative pose).
Why GTSAM: it is the field's standard for this (Pose2, BetweenFactorPose2, ISAM2,
robust noise models), incremental (3,000 updates in 0.15 s here), and installs from a
wheel; see the README's SLAM section.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np

import gtsam

ODOMETRY = "odometry"
LOOP = "loop"
KERNELS = ("cauchy", "huber", "none")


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


def _pose2(p) -> "gtsam.Pose2":
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _gaussian(covariance: np.ndarray):
    covariance = 0.5 * (np.asarray(covariance, dtype=float) + np.asarray(covariance, dtype=float).T)
    return gtsam.noiseModel.Gaussian.Covariance(covariance)


class PoseGraph:
    """Keyframe poses and the edges between them, optimised with ISAM2."""

    def __init__(self, kernel: str = "cauchy", kernel_width: float = 1.0, relinearize_threshold: float = 0.01):
        if kernel not in KERNELS:
            raise ValueError("loop kernel must be one of {}, got {!r}".format(", ".join(KERNELS), kernel))
        self.kernel, self.kernel_width = kernel, kernel_width
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._pending_factors: List[Edge] = []
        self.edges: List[Edge] = []
        self._poses = np.zeros((0, 3))
        self._count = 0
        self.optimisation_time = 0.0
        self.optimisations = 0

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
            self._new_factors.add(gtsam.PriorFactorPose2(key, _pose2(initial), _gaussian(covariance)))
            self._pending_factors.append(None)
        self._count += 1
        self._poses = np.vstack([self._poses, np.asarray(initial, dtype=float)[None, :]])
        return key

    def add_edge(self, i: int, j: int, relative, covariance, kind: str = ODOMETRY) -> Edge:
        """Measured pose ``j`` in the frame of pose ``i`` with ``covariance`` (3, 3) in j's frame."""
        edge = Edge(int(i), int(j), np.asarray(relative, dtype=float).copy(), np.asarray(covariance, dtype=float).copy(),
                    kind)
        noise = _gaussian(edge.covariance)
        if kind == LOOP and self.kernel != "none":
            estimator = (gtsam.noiseModel.mEstimator.Cauchy if self.kernel == "cauchy"
                         else gtsam.noiseModel.mEstimator.Huber).Create(self.kernel_width)
            noise = gtsam.noiseModel.Robust.Create(estimator, noise)
        self._new_factors.add(gtsam.BetweenFactorPose2(edge.i, edge.j, _pose2(edge.relative), noise))
        self._pending_factors.append(edge)
        self.edges.append(edge)
        return edge

    def optimise(self, extra_iterations: int = 0) -> np.ndarray:
        """Hand the new poses and edges to ISAM2 and update the estimate; after a loop
        closure ``extra_iterations`` more ISAM2 updates relinearise what moved far."""
        import time

        started = time.perf_counter()
        result = self._isam.update(self._new_factors, self._new_values)
        for edge, index in zip(self._pending_factors, result.getNewFactorsIndices()):
            if edge is not None:
                edge.factor = int(index)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._pending_factors = []
        for _ in range(extra_iterations):
            self._isam.update()
        self._read_estimate()
        self.optimisation_time += time.perf_counter() - started
        self.optimisations += 1
        return self._poses

    def _read_estimate(self) -> None:
        # Keys are 0 … K−1, and extractPose2 returns the poses in key order.
        self._poses = np.asarray(gtsam.utilities.extractPose2(self._isam.calculateEstimate()), dtype=float).reshape(-1, 3)

    def remove(self, edge: Edge) -> None:
        """Take an edge (a loop closure found inconsistent) out of the graph."""
        if not edge.active or edge.factor < 0:
            return
        self._isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), [edge.factor])
        edge.active = False
        self._read_estimate()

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
        """Poses and edges as arrays (for map files)."""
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
