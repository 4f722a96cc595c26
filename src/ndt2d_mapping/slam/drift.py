"""How far the chain of keyframes may have drifted between two keyframes.

Each edge of the chain adds variance: its match's covariance, plus a drift floor
proportional to the motion it spans (a match's covariance is that of its noise; the
systematic errors of matching - the map it matched, the cells' bias - make a chain
drift more).  Between keyframes i < j the heading variance is the sum of the edges'
heading variances, and a heading error at keyframe k moves keyframe j by its lever arm
|p_j − p_k|, so

    σ²_yaw(i, j) = Σ_k v_yaw,k
    σ²_xy(i, j)  = Σ_k (v_xy,k + v_yaw,k · |p_j − p_k|²),      k = i+1 … j

(first order, along the chain; closures that would shorten the path are ignored, which
errs on the wide side).  Prefix sums over the chain make each query O(1).

Loop closure uses it three times: the radius of the candidates around a keyframe (3σ_xy),
the heading window of the search (3σ_yaw), and the consistency test of a verified
closure - the correction it asks for must be a drift the chain between its keyframes
could have (Mahalanobis² under that drift plus the closure's own covariance below the
chi-square gate) - so that a closure 12° off after 28 m of travel is refused before the
graph sees it, while one that corrects the metres a long excursion drifted is taken."""
from __future__ import annotations

import math
from typing import List, Tuple

import numpy as np


def edge_variance(relative: np.ndarray, config) -> np.ndarray:
    """(3, 3) the drift floor an edge spanning the motion ``relative`` (3,) adds
    (``config``: a :class:`~ndt2d_mapping.slam.loop_closure.LoopConfig`)."""
    distance, turn = math.hypot(relative[0], relative[1]), abs(math.remainder(relative[2], 2 * math.pi))
    sxy = config.drift_xy + config.drift_xy_per_metre * distance + config.drift_xy_per_radian * turn
    syaw = config.drift_yaw + config.drift_yaw_per_radian * turn + config.drift_yaw_per_metre * distance
    return np.diag([sxy * sxy, sxy * sxy, syaw * syaw])


class ChainDrift:
    """The variances of the chain's edges (edge k joins keyframe k − 1 to k) and the
    prefix sums that answer :meth:`between` for the current keyframe poses."""

    def __init__(self):
        self._xy: List[float] = [0.0]       # per keyframe k: v_xy of the edge into it (0 for the first)
        self._yaw: List[float] = [0.0]
        self._sums = None

    def add(self, covariance: np.ndarray) -> None:
        """The edge into the next keyframe, its covariance (3, 3) (match + drift floor)."""
        covariance = np.asarray(covariance, dtype=float)
        self._xy.append(float(max(covariance[0, 0], covariance[1, 1])))
        self._yaw.append(float(covariance[2, 2]))
        self._sums = None

    def __len__(self) -> int:
        return len(self._xy)

    def refresh(self, poses: np.ndarray) -> None:
        """Prefix sums at the current keyframe ``poses`` (K, 3)."""
        count = min(len(self._xy), len(poses))
        vxy = np.asarray(self._xy[:count])
        vyaw = np.asarray(self._yaw[:count])
        p = np.asarray(poses[:count, :2], dtype=float)
        self._sums = (np.cumsum(vxy), np.cumsum(vyaw), np.cumsum(vyaw[:, None] * p, axis=0),
                      np.cumsum(vyaw * np.einsum("ij,ij->i", p, p)), p)

    def between(self, i: int, j: int, poses: np.ndarray) -> Tuple[float, float]:
        """(σ²_xy, σ²_yaw) of keyframe ``j`` relative to ``i`` (module docstring)."""
        if self._sums is None or len(self._sums[0]) < min(len(self._xy), len(poses)):
            self.refresh(poses)
        sxy, syaw, sp, spp, p = self._sums
        a, b = sorted((int(i), int(j)))
        if b >= len(sxy):
            return math.inf, math.inf

        def window(sums):
            return sums[b] - sums[a]

        pj = p[b]
        lever = window(spp) - 2.0 * float(pj @ window(sp)) + float(pj @ pj) * window(syaw)
        return float(window(sxy) + max(0.0, lever)), float(window(syaw))


def consistency(predicted: np.ndarray, measured: np.ndarray, drift: Tuple[float, float],
                covariance: np.ndarray) -> float:
    """Mahalanobis² of the correction a closure asks for: ``measured`` (3,) against the
    chain's ``predicted`` relative pose, under the ``drift`` (σ²_xy, σ²_yaw) between its
    keyframes plus the closure's ``covariance`` (3, 3, in the second keyframe's frame)."""
    c, s = math.cos(predicted[2]), math.sin(predicted[2])
    dx, dy = measured[0] - predicted[0], measured[1] - predicted[1]
    local = np.array([c * dx + s * dy, -s * dx + c * dy, math.remainder(measured[2] - predicted[2], 2 * math.pi)])
    total = np.diag([drift[0], drift[0], drift[1]]) + np.asarray(covariance, dtype=float)
    return float(local @ np.linalg.solve(total, local))
