"""Scores of an NDT map (numpy only): against the true surfaces of a world, or, for
real data without a ground truth, against held-out scans.

Against ground truth (a :class:`~ndt2d_mapping.sim.world.Footprint`, the world cut at
the laser's height):

* precision - share of cell means within 0.05 m and 0.10 m of a true surface; mean and
  95th percentile of that distance;
* coverage - share of the true surface the laser could see along the route (samples
  from ray casting at the recorded poses) lying inside some cell's k·σ ellipse;
* orientation error - median angle between an elongated cell's major axis and the
  true surface's direction at the nearest point;
* ghosts - share of cells with no true surface inside them (within ``ghost_margin``,
  default 0.05 m, for the laser's noise at cell borders): doubled walls;
* memory - map bytes against a 0.05 m occupancy grid of the same area.

Without ground truth: the share of held-out points inside some cell's k·σ ellipse and
their mean NDT score, exp(−d²/2) of the best cell (Biber & Straßer).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Dict, Optional

import numpy as np

from .ndt import CellArrays
from .ndt.score import CellLookup
from .occupancy import map_bounds, occupancy_grid_size


@dataclass
class GroundTruthScores:
    cells: int
    precision_5cm: float
    precision_10cm: float
    mean_distance: float
    p95_distance: float
    coverage: float
    orientation_error_deg: float
    ghosts: float
    map_bytes: int
    occupancy_bytes: int

    @property
    def memory_ratio(self) -> float:
        return self.occupancy_bytes / self.map_bytes if self.map_bytes else math.nan

    def as_dict(self) -> Dict[str, float]:
        out = asdict(self)
        out["memory_ratio"] = self.memory_ratio
        return out


@dataclass
class HeldOutScores:
    points: int
    inside_share: float
    mean_score: float

    def as_dict(self) -> Dict[str, float]:
        return asdict(self)


# --------------------------------------------------------------------- geometry helpers
def _segment_box_distance(boxes: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(B, S) distance between axis-aligned boxes (xmin, ymin, xmax, ymax) and segments
    (x0, y0, x1, y1); 0 where they intersect."""
    x0, y0, x1, y1 = (segments[None, :, i] for i in range(4))
    bx0, by0, bx1, by1 = (boxes[:, None, i] for i in range(4))
    # Liang-Barsky clipping: does the segment enter the box?
    dx, dy = x1 - x0, y1 - y0
    t0 = np.zeros(np.broadcast(bx0, x0).shape)
    t1 = np.ones_like(t0)
    hit = np.ones_like(t0, dtype=bool)
    for p, q in ((-dx, x0 - bx0), (dx, bx1 - x0), (-dy, y0 - by0), (dy, by1 - y0)):
        parallel = p == 0
        hit &= ~(parallel & (q < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(parallel, 0.0, q / np.where(parallel, 1.0, p))
        t0 = np.where(~parallel & (p < 0), np.maximum(t0, r), t0)
        t1 = np.where(~parallel & (p > 0), np.minimum(t1, r), t1)
    hit &= t0 <= t1

    def point_box(px, py):
        return np.hypot(np.maximum(np.maximum(bx0 - px, 0), px - bx1), np.maximum(np.maximum(by0 - py, 0), py - by1))

    def corner_segment(cx, cy):
        denominator = np.maximum(dx * dx + dy * dy, 1e-18)
        t = np.clip(((cx - x0) * dx + (cy - y0) * dy) / denominator, 0, 1)
        return np.hypot(cx - (x0 + t * dx), cy - (y0 + t * dy))

    distance = np.minimum(point_box(x0, y0), point_box(x1, y1))
    for cx, cy in ((bx0, by0), (bx0, by1), (bx1, by0), (bx1, by1)):
        distance = np.minimum(distance, corner_segment(cx, cy))
    return np.where(hit, 0.0, distance)


def cells_without_surface(index: np.ndarray, cell_size: float, footprint, margin: float = 0.05,
                          part: Optional[np.ndarray] = None) -> np.ndarray:
    """(C,) True for cells (integer ``index`` (C, 2)) with no true surface within ``margin``
    of their square; rows with ``part`` 0-3 (a mixed cell's quarters) of their quarter's."""
    low = index * float(cell_size)
    side = np.full((len(index), 1), float(cell_size))
    if part is not None:
        quarter = np.asarray(part) >= 0
        q = np.asarray(part)[quarter]
        low[quarter] += np.column_stack([q // 2, q % 2]) * (cell_size / 2)
        side[quarter] = cell_size / 2
    boxes = np.column_stack([low - margin, low + side + margin]).astype(float)
    empty = np.ones(len(boxes), dtype=bool)
    segments = footprint.segments()
    if len(segments):
        chunk = max(1, 2_000_000 // len(segments))
        for start in range(0, len(boxes), chunk):
            b = boxes[start:start + chunk]
            empty[start:start + chunk] &= ~(_segment_box_distance(b, segments) == 0).any(axis=1)
    if len(footprint.circles):
        c = footprint.circles
        centre = (boxes[:, 0:2] + boxes[:, 2:4]) / 2
        half = (boxes[:, 2:4] - boxes[:, 0:2]) / 2
        # Nearest and farthest point of each box from each circle's centre.
        d = np.abs(c[None, :, 0:2] - centre[:, None, :])
        near = np.hypot(*np.moveaxis(np.maximum(d - half[:, None, :], 0), -1, 0))
        far = np.hypot(*np.moveaxis(d + half[:, None, :], -1, 0))
        crosses = (near <= c[None, :, 2]) & (far >= c[None, :, 2])
        empty &= ~crosses.any(axis=1)
    return empty


# --------------------------------------------------------------------- scores
def visible_surface_samples(hits: np.ndarray, spacing: float = 0.05) -> np.ndarray:
    """Thin ray-cast hit points (N, 2) to one per ``spacing`` × ``spacing`` square, so
    that the surface is sampled about evenly, not by ray density."""
    hits = np.asarray(hits, dtype=float).reshape(-1, 2)
    hits = hits[np.isfinite(hits).all(axis=1)]
    if not len(hits):
        return hits
    _, first = np.unique(np.floor(hits / spacing).astype(np.int64), axis=0, return_index=True)
    return hits[np.sort(first)]


def score_against_truth(cells: CellArrays, cell_size: float, footprint, visible: np.ndarray,
                        map_bytes: int, k: float = 3.0, elongation: float = 3.0,
                        ghost_margin: float = 0.05) -> GroundTruthScores:
    """Scores of ``cells`` (the drawable cells) against the true ``footprint``;
    ``visible``: (V, 2) samples of the surface the laser could see (see
    :func:`visible_surface_samples`); cells with σ_along ≥ ``elongation``·σ_across
    count for the orientation error."""
    count = len(cells)
    if count == 0:
        return GroundTruthScores(0, 0.0, 0.0, math.inf, math.inf, 0.0, math.nan, 0.0, map_bytes, 0)
    distance = footprint.distance(cells.mean)
    elongated = (cells.sigma[:, 0] >= elongation * cells.sigma[:, 1]) & (distance <= 0.10)
    if elongated.any():
        true_direction = footprint.surface_direction(cells.mean[elongated])
        difference = np.abs(np.mod(cells.beta[elongated] - true_direction + math.pi / 2, math.pi) - math.pi / 2)
        orientation = float(np.degrees(np.median(difference)))
    else:
        orientation = math.nan
    lookup = CellLookup(cells, cell_size)
    coverage = float(np.mean(lookup.min_mahalanobis2(visible) <= k * k)) if len(visible) else 0.0
    ghosts = float(np.mean(cells_without_surface(cells.index, cell_size, footprint, ghost_margin, cells.part)))
    bounds = map_bounds(cells, k)
    width, height = occupancy_grid_size(bounds, 0.05)
    return GroundTruthScores(
        cells=count,
        precision_5cm=float(np.mean(distance <= 0.05)),
        precision_10cm=float(np.mean(distance <= 0.10)),
        mean_distance=float(np.mean(distance)),
        p95_distance=float(np.percentile(distance, 95)),
        coverage=coverage,
        orientation_error_deg=orientation,
        ghosts=ghosts,
        map_bytes=int(map_bytes),
        occupancy_bytes=int(width * height),
    )


def score_held_out(cells: CellArrays, cell_size: float, points: np.ndarray, k: float = 3.0) -> HeldOutScores:
    """Share of held-out ``points`` (N, 2) inside some cell's k·σ ellipse, and their
    mean NDT score exp(−d²/2) with d the Mahalanobis distance to the best cell."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if not len(points):
        return HeldOutScores(0, 0.0, 0.0)
    m2 = CellLookup(cells, cell_size).min_mahalanobis2(points)
    return HeldOutScores(len(points), float(np.mean(m2 <= k * k)), float(np.mean(np.exp(-0.5 * m2))))
