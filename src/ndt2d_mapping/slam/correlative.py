"""Correlative scan matching (Olson, ICRA 2009; Cartographer's real-time correlative
matcher): a scan scored exhaustively over a window of poses against a likelihood raster
of the map, coarse to fine, so that a start metres and tens of degrees off lies inside
the search - no basin of attraction needed.  The front end refines its best pose with NDT;
loop closure and the localizer's recovery use the same search.

The raster: the likelihood exp(−d² / 2σ²) of a point at distance d from the nearest map
point, on a grid of ``resolution``.  Its coarse levels hold, at every pixel, the largest
value of the next 2^L × 2^L fine pixels (a sliding maximum, not a decimation), so that a
coarse score bounds the fine scores of every translation it stands for (Olson's
multi-resolution property): the coarse level is searched exhaustively, its best
candidates refined at the fine level.

Scores are the mean likelihood per point over the points that fall where the map has
something within ``known_radius`` (at least ``min_known`` of all the points), in [0, 1]:
a scan that sees new ground (the far end of a corridor, a room entered) is not pulled back
into known ground, where more of its points would find something to score on - the
reason scan matchers make hallways too short.  A pose prior (the odometry's
prediction with its covariance) may weigh them by (1 + m²/3)^(−1/k²), m² the squared
Mahalanobis distance: a heavy-tailed prior (Student's t with 3 degrees of freedom in 3
dimensions, raised to the power 2/k², k² about the number of independent points a scan
is worth), which decides between look-alike places - a corridor turned by 180°, a scan
slid back into known ground while the robot explores - but costs a large, well-matched
correction (odometry that slipped) little (k = ``prior_softness``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

# A raster covers at most this many pixels (beyond: the points are cropped around the
# centre given): 4 MB of float32 a level.
MAX_RASTER_PIXELS = 1_000_000


@dataclass
class Candidate:
    """One searched pose: its score (mean likelihood per point, prior-weighted if a
    prior was given), the score without the prior, and the pose (3,)."""

    score: float
    raw: float
    pose: np.ndarray


class CorrelativeGrid:
    """The likelihood raster of ``points`` (N, 2, map frame) and its coarse levels.

    ``sigma``: the likelihood's standard deviation [m] (scan noise plus the map's spread);
    ``levels``: coarse levels 1 … levels (2, 4, 8 … pixels); ``around``: (centre (2,),
    half width [m]) to rasterise only that square of the map."""

    def __init__(self, points: np.ndarray, resolution: float = 0.1, sigma: float = 0.1, levels: int = 2,
                 around: Optional[Tuple[np.ndarray, float]] = None, known_radius: float = 1.0):
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        points = points[np.isfinite(points).all(axis=1)]
        if around is not None:
            centre, half = around
            points = points[(np.abs(points - np.asarray(centre, dtype=float)[:2]) <= half).all(axis=1)]
        self.resolution = float(resolution)
        self.levels = int(levels)
        margin = 3 * sigma + resolution * (1 << self.levels)
        if not len(points):
            self.origin = np.zeros(2)
            self.images = [np.zeros((1, 1), np.float32) for _ in range(self.levels + 1)]
            self.known = np.zeros((1, 1), np.float32)
            self.points = 0
            return
        low = points.min(axis=0) - margin
        high = points.max(axis=0) + margin
        shape = np.ceil((high - low) / resolution).astype(np.int64) + 1
        if shape[0] * shape[1] > MAX_RASTER_PIXELS:       # crop around the points' median
            centre = np.median(points, axis=0)
            half = 0.5 * math.sqrt(MAX_RASTER_PIXELS) * resolution - margin
            points = points[(np.abs(points - centre) <= half).all(axis=1)]
            low = np.maximum(low, centre - half - margin)
            high = np.minimum(high, centre + half + margin)
            shape = np.ceil((high - low) / resolution).astype(np.int64) + 1
        self.origin = low
        self.points = len(points)
        occupied = np.zeros(tuple(shape), np.float32)
        ij = np.floor((points - low) / resolution).astype(np.int64)
        occupied[ij[:, 0], ij[:, 1]] = 1.0
        # exp(−d²/2σ²) with d to the nearest point is a max over points of a product
        # kernel w(dx)·w(dy): separable, one pass per axis.
        radius = max(1, int(math.ceil(2.5 * sigma / resolution)))
        weights = np.exp(-0.5 * (np.arange(-radius, radius + 1) * resolution / sigma) ** 2).astype(np.float32)
        fine = _max_filter(_max_filter(occupied, weights, 0), weights, 1)
        self.images = [fine]
        for level in range(1, self.levels + 1):     # pixel (i, j): the max of fine (i..i+w-1, j..j+w-1)
            previous, half = self.images[-1], 1 << (level - 1)
            image = np.maximum(previous, _shifted(previous, half, 0))
            self.images.append(np.maximum(image, _shifted(image, half, 1)))
        for image in self.images:     # a zero border: pixels outside are clipped onto it
            image[0, :] = image[-1, :] = 0.0
            image[:, 0] = image[:, -1] = 0.0
        # Where the map has something within known_radius, in blocks of the coarsest level.
        block = 1 << self.levels
        rows, columns = -(-occupied.shape[0] // block), -(-occupied.shape[1] // block)
        blocks = np.zeros((rows, columns), np.float32)
        blocks[ij[:, 0] // block, ij[:, 1] // block] = 1.0
        reach = int(math.ceil(known_radius / (resolution * block)))
        ones = np.ones(2 * reach + 1, np.float32)
        self.known = _max_filter(_max_filter(blocks, ones, 0), ones, 1)
        self.known[0, :] = self.known[-1, :] = 0.0
        self.known[:, 0] = self.known[:, -1] = 0.0

    def __len__(self) -> int:
        return self.points

    def pixels(self, points: np.ndarray) -> np.ndarray:
        """Fine pixel indices (…, 2) of map-frame points (…, 2) (may lie outside)."""
        return np.floor((points - self.origin) / self.resolution).astype(np.int64)

    def known_values(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """1 where fine pixels ``i``, ``j`` (broadcast) are near the map, else 0."""
        shift = self.levels
        image = self.known
        return image[np.clip(i >> shift, 0, image.shape[0] - 1), np.clip(j >> shift, 0, image.shape[1] - 1)]

    def values(self, level: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """The level's raster at fine pixel indices ``i``, ``j`` (broadcast); 0 outside
        (indices are clipped onto the raster's zero border)."""
        image = self.images[level]
        return image[np.clip(i, 0, image.shape[0] - 1), np.clip(j, 0, image.shape[1] - 1)]


def _max_filter(image: np.ndarray, weights: np.ndarray, axis: int) -> np.ndarray:
    """max over k of weights[k] · image shifted by k − radius along ``axis``."""
    radius = len(weights) // 2
    out = image * weights[radius]
    for k, weight in enumerate(weights):
        shift = k - radius
        if shift:
            np.maximum(out, _shifted(image, shift, axis) * weight, out=out)
    return out


def _shifted(image: np.ndarray, shift: int, axis: int) -> np.ndarray:
    """``image`` moved so that out[i] = image[i + shift] along ``axis`` (0 beyond)."""
    out = np.zeros_like(image)
    n = image.shape[axis]
    if abs(shift) >= n:
        return out
    source = [slice(None)] * 2
    target = [slice(None)] * 2
    if shift > 0:
        source[axis], target[axis] = slice(shift, n), slice(0, n - shift)
    else:
        source[axis], target[axis] = slice(0, n + shift), slice(-shift, n)
    out[tuple(target)] = image[tuple(source)]
    return out


def _rotated(points: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(H, N, 2) ``points`` (N, 2) rotated by each of ``yaws`` (H,)."""
    c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
    x, y = points[None, :, 0], points[None, :, 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def prior_weight(poses: np.ndarray, prior_pose, prior_information, softness: float) -> np.ndarray:
    """(1 + m²/3)^(−1/k²) of poses (…, 3) under the prior (module docstring)."""
    d = poses - prior_pose
    d[..., 2] = np.remainder(d[..., 2] + math.pi, 2 * math.pi) - math.pi
    m2 = np.einsum("...i,ij,...j->...", d, prior_information, d)
    return np.power(1.0 + m2 / 3.0, -3.0 / (softness * softness))


def _normalised(values: np.ndarray, known: np.ndarray, min_known: float) -> np.ndarray:
    """Σ values / max(Σ known, min_known · N) over the points (axis 1)."""
    count = values.shape[1]
    return values.sum(axis=1) / np.maximum(known.sum(axis=1), min_known * count)


def score(grid: CorrelativeGrid, points: np.ndarray, pose, min_known: float = 0.4) -> float:
    """The fine raster's normalised score of ``points`` (N, 2, own frame) at ``pose`` (3,)."""
    ij = grid.pixels(_rotated(np.asarray(points, dtype=float).reshape(-1, 2), np.array([pose[2]]))[0] +
                     np.asarray(pose, dtype=float)[:2])
    values = grid.values(0, ij[None, :, 0], ij[None, :, 1])
    known = grid.known_values(ij[None, :, 0], ij[None, :, 1])
    return float(_normalised(values, known, min_known)[0])


def known_share(grid: CorrelativeGrid, points: np.ndarray, pose) -> float:
    """The share of ``points`` (N, 2, own frame) at ``pose`` (3,) that fall where the map
    has something within the grid's ``known_radius``."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if not len(points):
        return 0.0
    ij = grid.pixels(_rotated(points, np.array([pose[2]]))[0] + np.asarray(pose, dtype=float)[:2])
    return float(grid.known_values(ij[:, 0], ij[:, 1]).mean())


def search(grid: CorrelativeGrid, points: np.ndarray, centre, window: float, yaw_window: float,
           yaw_step: float, prior: Optional[Tuple[np.ndarray, np.ndarray]] = None, prior_softness: float = 3.0,
           candidates: int = 4, fine_yaw_step: Optional[float] = None, min_known: float = 0.4,
           distinct: Optional[Tuple[float, float]] = None) -> List[Candidate]:
    """The best poses of ``points`` (N, 2, their own frame) within ±``window`` m and
    ±``yaw_window`` rad of ``centre`` (3,), best first: the coarsest level searched at
    every heading (``yaw_step``) and translation (its pixel size), the best
    ``candidates`` refined at the fine level (pixel steps, headings ``fine_yaw_step``
    around each).  ``prior``: (pose (3,), information (3, 3)) weighing the scores;
    ``distinct``: (m, rad): candidates at least this far apart in translation or heading
    (other hypotheses, not neighbours of one peak)."""
    centre = np.asarray(centre, dtype=float)
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if not len(points) or not len(grid):
        return []
    r = grid.resolution
    level = grid.levels
    width = 1 << level                                   # fine pixels per coarse step
    steps = int(math.ceil(window / (r * width)))
    offsets = np.arange(-steps, steps + 1) * width       # fine pixel offsets of the coarse translations
    count = int(math.floor(yaw_window / yaw_step)) if yaw_step > 0 else 0
    yaws = centre[2] + np.arange(-count, count + 1) * yaw_step
    coarse = np.empty((len(yaws), len(offsets), len(offsets)))
    for start in range(0, len(yaws), 32):                               # headings in blocks (memory)
        block = slice(start, start + 32)
        base = grid.pixels(_rotated(points, yaws[block]) + centre[:2])  # (H, N, 2)
        i = base[:, :, None, None, 0] + offsets[None, None, :, None]
        j = base[:, :, None, None, 1] + offsets[None, None, None, :]
        coarse[block] = _normalised(grid.values(level, i, j), grid.known_values(i, j), min_known)   # (H, Tx, Ty)
    # The poses the coarse cells stand for: their lower corner (the max covers the next width pixels).
    tx = centre[0] + offsets * r
    ty = centre[1] + offsets * r
    poses = np.stack(np.broadcast_arrays(tx[None, :, None], ty[None, None, :], yaws[:, None, None]), axis=-1)
    weighted = coarse if prior is None else \
        coarse * prior_weight(poses + np.array([0.5, 0.5, 0.0]) * (width * r), prior[0], prior[1], prior_softness)
    order = np.argsort(weighted, axis=None)[::-1]
    if distinct is None:
        order = order[:candidates]
    else:
        flat_poses = poses.reshape(-1, 3)
        chosen: List[int] = []
        for flat in order[:max(candidates * 400, 2000)]:
            pose = flat_poses[flat]
            if all(math.hypot(pose[0] - flat_poses[other][0], pose[1] - flat_poses[other][1]) >= distinct[0] or
                   abs(math.remainder(pose[2] - flat_poses[other][2], 2 * math.pi)) >= distinct[1]
                   for other in chosen):
                chosen.append(int(flat))
                if len(chosen) == candidates:
                    break
        order = chosen
    fine_step = fine_yaw_step if fine_yaw_step is not None else yaw_step / 4
    fine_count = int(math.floor(0.5 * yaw_step / fine_step + 1e-9)) if fine_step > 0 else 0
    sub = np.arange(width)
    found: List[Candidate] = []
    for flat in order:
        h, a, b = np.unravel_index(int(flat), coarse.shape)
        f_yaws = yaws[h] + np.arange(-fine_count, fine_count + 1) * fine_step
        f_base = grid.pixels(_rotated(points, f_yaws) + centre[:2])   # (F, N, 2)
        i = f_base[:, :, None, None, 0] + (offsets[a] + sub)[None, None, :, None]
        j = f_base[:, :, None, None, 1] + (offsets[b] + sub)[None, None, None, :]
        fine = _normalised(grid.values(0, i, j), grid.known_values(i, j), min_known)   # (F, W, W)
        fx = centre[0] + (offsets[a] + sub) * r
        fy = centre[1] + (offsets[b] + sub) * r
        f_poses = np.stack(np.broadcast_arrays(fx[None, :, None], fy[None, None, :], f_yaws[:, None, None]), axis=-1)
        f_weighted = fine if prior is None else fine * prior_weight(f_poses, prior[0], prior[1], prior_softness)
        k = np.unravel_index(int(np.argmax(f_weighted)), fine.shape)
        found.append(Candidate(float(f_weighted[k]), float(fine[k]), f_poses[k].copy()))
    found.sort(key=lambda c: -c.score)
    return found
