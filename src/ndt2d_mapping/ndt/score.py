"""Scoring points against NDT cells: lookups of the cells around points, and the NDT
score with its analytic gradient and Hessian for registration.

* :class:`CellLookup` - the cells of a map (:class:`~ndt2d_mapping.ndt.cells.CellArrays`)
  around points, and the smallest Mahalanobis distance (map scores, held-out scores);
* :class:`NDTTarget` - the NDT of a point set as dense arrays, ``grids`` overlapping grids
  offset by half a cell (PCL's ndt_2d, Biber & Straßer 2003), and :meth:`NDTTarget.evaluate`:
  the score of points moved by a pose (x, y, θ) with its gradient and Hessian.

The score of a point is bounded (Magnusson 2009, eq. 6.8–6.10): a Gaussian plus a
uniform outlier term, ``−d1·exp(−d2/2 · qᵀΣ⁻¹q)`` with (d1, d2) from the outlier ratio,
so a point far from every cell (a person, glass, the floor) adds nothing and cannot
drag the match.  :meth:`NDTTarget.evaluate` returns the quantity to *minimise*,
E = −w·Σ exp(−d2/2 · m) with w = −d1 > 0 and m the squared Mahalanobis distance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from . import keys as cell_keys
from .cells import CellArrays


class CellLookup:
    """Finds, for points, the cells around them (3×3 neighbourhood) and their Mahalanobis
    distances, with one sorted-key search per neighbour offset (vectorised).  A mixed
    cell's quarters share its index: rows with the same index go to separate layers
    (the first row of each index, the second, ...), each searched the same way."""

    def __init__(self, cells: CellArrays, cell_size: float):
        self.cells = cells
        self.cell_size = cell_size
        keys = self._keys(cells.index)
        order = np.argsort(keys, kind="stable")
        keys = keys[order]
        first = np.ones(len(keys), dtype=bool)
        first[1:] = keys[1:] != keys[:-1]
        rank = np.arange(len(keys)) - np.maximum.accumulate(np.where(first, np.arange(len(keys)), 0))
        self.layers = [(keys[rank == r], order[rank == r]) for r in range(int(rank.max(initial=0)) + 1)]
        self.inverse = np.linalg.inv(cells.covariance) if len(cells) else np.zeros((0, 2, 2))

    @staticmethod
    def _keys(index: np.ndarray) -> np.ndarray:
        return cell_keys.pack(index)

    def min_mahalanobis2(self, points: np.ndarray) -> np.ndarray:
        """(N,) the smallest squared Mahalanobis distance from each point to the cells of
        its 3×3 neighbourhood (inf where there is none)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        best = np.full(len(points), np.inf)
        if not len(self.cells) or not len(points):
            return best
        base = np.floor(points / self.cell_size).astype(np.int64)
        for layer_keys, layer_order in self.layers:
            for ox in (-1, 0, 1):
                for oy in (-1, 0, 1):
                    keys = self._keys(base + (ox, oy))
                    pos = np.minimum(np.searchsorted(layer_keys, keys), len(layer_keys) - 1)
                    found = layer_keys[pos] == keys
                    if not found.any():
                        continue
                    slot = layer_order[pos[found]]
                    d = points[found] - self.cells.mean[slot]
                    inv = self.inverse[slot]
                    m2 = inv[:, 0, 0] * d[:, 0] ** 2 + 2 * inv[:, 0, 1] * d[:, 0] * d[:, 1] + inv[:, 1, 1] * d[:, 1] ** 2
                    best[found] = np.minimum(best[found], m2)
        return best


# Cells of one dense grid of an NDTTarget at most (4 grids × 1,000,000 × 64 bytes: 256 MB):
# 500 × 500 m at 0.5 m.  Points beyond are not part of the target (see _bounded).
MAX_TARGET_CELLS = 1_000_000


def _bounded(points: np.ndarray, cell_size: float) -> np.ndarray:
    """``points`` inside a square of at most :data:`MAX_TARGET_CELLS` cells centred on
    their median, so that a few returns kilometres away cannot make the dense arrays
    huge."""
    if not len(points):
        return points
    side = math.sqrt(MAX_TARGET_CELLS) * cell_size - 4 * cell_size
    extent = points.max(axis=0) - points.min(axis=0)
    if (extent <= side).all():
        return points
    centre = np.median(points, axis=0)
    keep = (np.abs(points - centre) <= side / 2).all(axis=1)
    return points[keep]


def score_constants(cell_size: float, outlier_ratio: float) -> Tuple[float, float]:
    """(w, d2) of the bounded point score w·exp(−d2/2·m) (Magnusson 2009, eq. 6.8; PCL's
    ``ndt`` with the 2D uniform density 1/cell_size²): w = −d1 > 0."""
    c1 = 10.0 * (1.0 - outlier_ratio)
    c2 = outlier_ratio / (cell_size * cell_size)
    d3 = -math.log(c2)
    d1 = -math.log(c1 + c2) - d3
    d2 = -2.0 * math.log((-math.log(c1 * math.exp(-0.5) + c2) - d3) / d1)
    return -d1, d2


@dataclass
class Evaluation:
    """The score of a point set at one pose.  ``score``: E to minimise (≤ 0);
    ``gradient`` (3,), ``hessian`` (3, 3) with respect to (x, y, θ) when asked for;
    ``matched``: points with at least one cell; ``inliers``: points within 3σ of some
    cell; ``cells``: distinct cells hit; ``normal_information`` (3, 3): Σ Jᵀ n nᵀ J over
    matched points (n the cell's minor axis; each point once per cell it falls in), the
    information the geometry gives
    regardless of how far along a surface the cell ends (for degeneracy); ``lever``: the
    matched points' RMS distance from the scan's origin, score-weighted (≥ 1 m), the
    length that makes their rotation comparable with a translation."""

    score: float
    gradient: Optional[np.ndarray] = None
    hessian: Optional[np.ndarray] = None
    matched: int = 0
    inliers: int = 0
    cells: int = 0
    normal_information: Optional[np.ndarray] = None
    lever: float = 1.0


class NDTTarget:
    """The NDT of a point set (N, 2) as dense arrays, for registration.

    ``grids`` (1, 2 or 4) overlapping grids of ``cell_size`` cells offset by half a cell
    (4: offsets (0, 0), (½, 0), (0, ½), (½, ½), PCL's ndt_2d); a cell with at least
    ``min_points`` points gets its mean and covariance, whose eigenvalues are floored at
    ``min_stddev``² and at ``min_eigen_ratio`` times the largest (PCL: 0.001), so a
    straight wall's cell stays invertible.  The arrays cover the points' bounding box;
    memory is grids · cells of that box · 48 bytes.
    """

    def __init__(self, points: np.ndarray, cell_size: float, *, grids: int = 4, min_points: int = 3,
                 min_stddev: float = 0.02, min_eigen_ratio: float = 0.001, outlier_ratio: float = 0.55):
        if grids not in (1, 2, 4):
            raise ValueError("grids must be 1, 2 or 4, got {!r}".format(grids))
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        points = points[np.isfinite(points).all(axis=1)]
        points = _bounded(points, cell_size)
        self.cell_size = float(cell_size)
        self.grid_count = grids
        self.weight, self.d2 = score_constants(cell_size, outlier_ratio)
        half = cell_size / 2.0
        offsets = [(0.0, 0.0), (half, 0.0), (0.0, half), (half, half)][:grids]
        self.offsets = np.array(offsets)
        if len(points):
            low = np.floor(points.min(axis=0) / cell_size) * cell_size - cell_size
            high = points.max(axis=0) + 2 * cell_size
        else:
            low, high = np.zeros(2), np.full(2, cell_size)
        self.origin = low                                 # grid g's cell (0, 0) starts at origin + offsets[g] - half... see below
        self.shape = tuple(int(v) for v in np.ceil((high - low) / cell_size) + 1)
        width, height = self.shape
        per_grid = width * height
        self.per_grid = per_grid
        size = grids * per_grid
        # Per cell: valid, mean (2), inverse covariance (a, b, c) = [[a, b], [b, c]], minor axis (2).
        self.valid = np.zeros(size, dtype=bool)
        self._params = np.zeros((size, 5))                 # mean x, y; inverse a, b, c (one gather)
        self.mean = self._params[:, 0:2]
        self.inverse = self._params[:, 2:5]
        self.normal = np.zeros((size, 2))
        self.flatness = np.ones(size)                      # smallest / largest eigenvalue (0: a line)
        self.count = np.zeros(size, dtype=np.int64)
        for g, offset in enumerate(self.offsets):
            flat, ok = self._cells_of(points, g)
            if not ok.any():
                continue
            flat, p = flat[ok], points[ok]
            n = np.bincount(flat, minlength=size)
            used = np.flatnonzero(n >= min_points)
            if not len(used):
                continue
            # Sums relative to each cell's corner, for precision.
            corner = self._corners(used)
            local = np.zeros((size, 2))
            local[used] = corner
            rel = p - local[flat]
            sx = np.bincount(flat, rel[:, 0], size)[used]
            sy = np.bincount(flat, rel[:, 1], size)[used]
            sxx = np.bincount(flat, rel[:, 0] * rel[:, 0], size)[used]
            sxy = np.bincount(flat, rel[:, 0] * rel[:, 1], size)[used]
            syy = np.bincount(flat, rel[:, 1] * rel[:, 1], size)[used]
            k = n[used].astype(float)
            mx, my = sx / k, sy / k
            cxx = (sxx - k * mx * mx) / (k - 1)
            cxy = (sxy - k * mx * my) / (k - 1)
            cyy = (syy - k * my * my) / (k - 1)
            covariance = np.stack([np.stack([cxx, cxy], -1), np.stack([cxy, cyy], -1)], -2)
            values, vectors = np.linalg.eigh(covariance)
            floor = np.maximum(min_stddev ** 2, min_eigen_ratio * values[:, 1])
            values = np.maximum(values, floor[:, None])
            inverse = (vectors / values[:, None, :]) @ np.swapaxes(vectors, -1, -2)
            self.valid[used] = True
            self.count[used] = n[used]
            self.mean[used] = corner + np.column_stack([mx, my])
            self.inverse[used] = np.column_stack([inverse[:, 0, 0], inverse[:, 0, 1], inverse[:, 1, 1]])
            self.normal[used] = vectors[:, :, 0]          # the minor axis: the surface's normal
            self.flatness[used] = values[:, 0] / values[:, 1]
        self.cells = int(self.valid.sum())

    def _cells_of(self, points: np.ndarray, g: int) -> Tuple[np.ndarray, np.ndarray]:
        """Flat cell numbers of ``points`` in grid ``g`` and whether they lie inside it."""
        scaled = (points - (self.origin + self.offsets[g])) / self.cell_size
        ij = np.floor(scaled).astype(np.int64)
        width, height = self.shape
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < width) & (ij[:, 1] >= 0) & (ij[:, 1] < height)
        return g * self.per_grid + ij[:, 0] * height + ij[:, 1], ok

    def _corners(self, flat: np.ndarray) -> np.ndarray:
        g, rest = np.divmod(flat, self.per_grid)
        i, j = np.divmod(rest, self.shape[1])
        return self.origin + self.offsets[g] + np.column_stack([i, j]) * self.cell_size

    def __len__(self) -> int:
        return self.cells

    def lookup(self, points: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(point index (K,), flat cell (K,)) of every (point, valid cell) pair over the grids."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        count = len(points)
        corners = self.origin + self.offsets                      # (G, 2)
        ij = np.floor((points[None, :, :] - corners[:, None, :]) * (1.0 / self.cell_size)).astype(np.int64)
        width, height = self.shape
        i, j = ij[..., 0], ij[..., 1]
        inside = (i >= 0) & (i < width) & (j >= 0) & (j < height)
        flat = (np.arange(self.grid_count)[:, None] * self.per_grid + i * height + j).reshape(-1)
        inside = inside.reshape(-1)
        flat = np.where(inside, flat, 0)
        hit = np.flatnonzero(inside & self.valid[flat])
        return hit % count, flat[hit]

    def evaluate(self, points: np.ndarray, pose, derivatives: int = 2, statistics: bool = True) -> Evaluation:
        """E (to minimise) of ``points`` (N, 2, in their own frame) moved by ``pose``
        (x, y, θ); with ``derivatives`` 1 its gradient, 2 also its Hessian and the
        normal information; ``statistics``: count matched points, inliers and cells."""
        x0, y0, theta = (float(v) for v in pose)
        c, s = math.cos(theta), math.sin(theta)
        px, py = points[:, 0], points[:, 1]
        qx = c * px - s * py + x0
        qy = s * px + c * py + y0
        moved = np.column_stack([qx, qy])
        which, flat = self.lookup(moved)
        if not len(which):
            zero = np.zeros(3)
            return Evaluation(0.0, zero if derivatives else None, np.zeros((3, 3)) if derivatives > 1 else None,
                              0, 0, 0, np.zeros((3, 3)) if derivatives > 1 else None)
        cell = self._params[flat]
        dx = qx[which] - cell[:, 0]
        dy = qy[which] - cell[:, 1]
        a, b, cc = cell[:, 2], cell[:, 3], cell[:, 4]
        cx = a * dx + b * dy                      # C·x
        cy = b * dx + cc * dy
        m = dx * cx + dy * cy
        e = np.exp(-0.5 * self.d2 * m)
        w = self.weight
        score = -w * float(e.sum())
        result = Evaluation(score)
        if statistics:
            seen = np.zeros(len(points), dtype=bool)
            seen[which] = True
            result.matched = int(seen.sum())
            seen[:] = False
            seen[which[m <= 9.0]] = True
            result.inliers = int(seen.sum())
            result.cells = len(np.unique(flat))
        if not derivatives:
            return result
        # d(R p)/dθ for each contribution's point.
        jx = -(s * px + c * py)[which]
        jy = (c * px - s * py)[which]
        u_theta = cx * jx + cy * jy              # (C x) · J_θ
        k = w * self.d2 * e
        result.gradient = np.array([(k * cx).sum(), (k * cy).sum(), (k * u_theta).sum()])
        if derivatives < 2:
            return result
        d2 = self.d2
        # Hessian: w d2 Σ e [Jᵀ C J + δθθ (C x)·(∂²q/∂θ²) − d2 u uᵀ], ∂²q/∂θ² = −(R p).
        cj_x = a * jx + b * jy                   # C J_θ
        cj_y = b * jx + cc * jy
        rx, ry = jy, -jx                          # R p (rotated point without translation)
        h = np.empty((3, 3))
        h[0, 0] = (k * (a - d2 * cx * cx)).sum()
        h[0, 1] = h[1, 0] = (k * (b - d2 * cx * cy)).sum()
        h[1, 1] = (k * (cc - d2 * cy * cy)).sum()
        h[0, 2] = h[2, 0] = (k * (cj_x - d2 * cx * u_theta)).sum()
        h[1, 2] = h[2, 1] = (k * (cj_y - d2 * cy * u_theta)).sum()
        h[2, 2] = (k * (jx * cj_x + jy * cj_y - (cx * rx + cy * ry) - d2 * u_theta * u_theta)).sum()
        result.hessian = h
        # Information along each cell's normal, from every point that falls in a cell however
        # well it fits (weighting by the fit would make a direction that is still misaligned
        # look unconstrained).
        n = self.normal[flat]
        nj = np.column_stack([n[:, 0], n[:, 1], n[:, 0] * jx + n[:, 1] * jy])
        result.normal_information = nj.T @ nj
        total = float(e.sum())
        if total > 0:
            result.lever = max(1.0, math.sqrt(float((e * (jx * jx + jy * jy)).sum()) / total))
        return result
