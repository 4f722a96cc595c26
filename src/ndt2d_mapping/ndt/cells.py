"""NDT cells: the configuration, 2×2 maths, and the cell models (one cell at a time, the
thesis's way, as the readable reference; :class:`CellArrays`, what readers of a grid get).

The NDT map is a sparse grid of square cells, each a 2D normal distribution.

Two implementations of one model:

* :class:`NDTGrid`, vectorised (numpy), what the node and the tools use: points are
  binned into cells with one ``np.unique`` and ``np.bincount`` per scan, never one point
  at a time;
* :class:`GridCell` and :class:`ReferenceGrid`, the thesis's algorithm written out cell
  by cell in plain Python, kept as the readable reference that the tests compare
  :class:`NDTGrid` against, and to measure what refitting every cell after every scan
  costs.

Cell parametrisation (every variant of the thesis is selectable):

``line_fit`` - how the cell's direction β is found:
  ``extreme_points`` the line through the points of smallest and largest x (thesis v1);
  ``least_squares``  the regression line y = a·x + b, (3.5), β = atan(a) (thesis v2;
                     cannot represent a vertical wall);
  ``pca``            the major eigenvector of the covariance (default; no singularity).
``cell_update`` - what a cell remembers:
  ``thesis``  fit the points gathered since the last fit, delete them; μ and β from
              that fit, σ = mean of the previous σ and the new one;
  ``window``  fit as ``thesis``; μ, σ, β = mean of the last ``window_size`` fits;
  ``exact``   (default) running n, Σp, Σppᵀ of every point ever seen: the exact mean
              and covariance of all of them, at constant memory per cell.

σ is the standard deviation along β and across it, (3.4), with m − 1 in the
denominator.  Covariance floor: every σ used for drawing and matching is at least
``min_stddev`` (default 0.01 m, the laser's range noise), so collinear points (a
perfectly straight wall) still give a drawable, invertible distribution.

Mixed cells (``split_mixed_cells``, exact only; on in the default preset): one Gaussian
cannot draw a cell whose points lie on separate objects - two chair legs - or on a
corner: its mean falls in the empty space between them, its ellipse is a wide blob.
The grid also keeps the running sums of each cell's four quarters (cell_size / 2); a
cell whose mean lies outside every quarter's 3σ ellipse (no quarter's points are near
where one Gaussian puts the cell), or that is over 3 times as thick across as its
quarters on average (and thicker than 3·min_stddev: a corner), is drawn as its
quarters that hold at least ``min_points`` points.  A
straight surface through a cell passes through its mean, so it stays one ellipse; a
tightly curved one (a pillar of 0.2 m radius) may be split, its quarters then following
the curve more closely than one Gaussian can.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..errors import ConfigError
from ..settings import check, knob


CELL_UPDATES = ("exact", "thesis", "window")
LINE_FITS = ("pca", "least_squares", "extreme_points")

# Cell indices must stay below this in magnitude (see ndt.grid, which packs them in keys).
MAX_CELL_INDEX = 1 << 20


@dataclass(frozen=True)
class NDTConfig:
    """How cells are built (preset section ``cells``); see the module docstring for the
    variants."""

    cell_size: float = knob(0.5, "side of the square cells (thesis: 0.5)", "m", gt=0)
    line_fit: str = knob("pca", "how a cell's direction is found: the major eigenvector of the covariance, the "
                         "regression line y = a x + b (eq. 3.5), or the line through the points of smallest and "
                         "largest x (needs cell_update thesis or window)", choices=LINE_FITS)
    cell_update: str = knob("exact", "what a cell keeps: the running sums of every point (exact mean and "
                            "covariance) | the thesis's fit of the points since the last fit, sigma averaged with "
                            "the previous one | the mean of the last window_size fits", choices=CELL_UPDATES)
    window_size: int = knob(5, "fits averaged by cell_update window (thesis: 5)", ge=1)
    min_points: int = knob(5, "points a cell needs before it is parametrised and drawn (thesis: 2, then 10)", ge=2)
    min_stddev: float = knob(0.01, "covariance floor: every standard deviation used for drawing and matching is "
                             "at least this (the laser's range noise), so collinear points stay drawable", "m", gt=0)
    max_extent: float = knob(2000.0, "points with |x| or |y| beyond this are refused, so garbage cannot exhaust "
                             "memory", "m", gt=0)
    split_mixed_cells: bool = knob(True, "a cell whose points lie on separate objects (two chair legs) or on a "
                                   "corner is drawn as its four quarters (needs cell_update exact)")
    ellipse_sigma: float = knob(3.0, "ellipses are drawn with semi-axes k sigma (thesis: 3)", gt=0, le=10)

    def check(self) -> None:
        if self.cell_update == "exact" and self.line_fit == "extreme_points":
            raise ConfigError("parameter '@line_fit: extreme_points' needs the cell's points, which "
                              "'cell_update: exact' does not keep; use thesis or window, or line_fit pca")
        if self.split_mixed_cells and self.cell_update != "exact":
            raise ConfigError("parameter '@split_mixed_cells: true' needs the running sums of 'cell_update: exact' "
                              "(got cell_update {!r}); set split_mixed_cells false".format(self.cell_update))
        if self.min_stddev > self.cell_size:
            raise ConfigError("parameter '@min_stddev' ({} m) must not exceed '@cell_size' ({} m)".format(
                self.min_stddev, self.cell_size))
        if self.max_extent / self.cell_size >= MAX_CELL_INDEX:
            raise ConfigError("parameter '@max_extent' is too large for cell_size {}".format(self.cell_size))

    def validate(self) -> "NDTConfig":
        """Check every parameter (see :func:`ndt2d_mapping.settings.check`)."""
        return check(self, "cells.")


# ---------------------------------------------------------------------- 2×2 maths
def sym2_eig(cxx, cxy, cyy):
    """Eigen-decomposition of symmetric 2×2 matrices [[cxx, cxy], [cxy, cyy]] (arrays).

    Returns (λ_major, λ_minor, angle of the major eigenvector in (−π/2, π/2])."""
    half_trace = (cxx + cyy) / 2.0
    radius = np.hypot((cxx - cyy) / 2.0, cxy)
    angle = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
    angle = np.where(angle <= -math.pi / 2, angle + math.pi, angle)
    return half_trace + radius, np.maximum(half_trace - radius, 0.0), angle


def stddevs_along(cxx, cxy, cyy, beta):
    """σ of points with covariance C along direction β and across it: (3.4) on the
    points rotated by −β."""
    c, s = np.cos(beta), np.sin(beta)
    along = c * c * cxx + 2 * c * s * cxy + s * s * cyy
    across = s * s * cxx - 2 * c * s * cxy + c * c * cyy
    return np.sqrt(np.maximum(along, 0.0)), np.sqrt(np.maximum(across, 0.0))


def covariance_from_axes(sigma_along, sigma_across, beta) -> np.ndarray:
    """(…, 2, 2) covariance R(β)·diag(σ_along², σ_across²)·R(β)ᵀ."""
    c, s = np.cos(beta), np.sin(beta)
    a, b = np.asarray(sigma_along) ** 2, np.asarray(sigma_across) ** 2
    cxx = c * c * a + s * s * b
    cyy = s * s * a + c * c * b
    cxy = c * s * (a - b)
    return np.stack([np.stack([cxx, cxy], -1), np.stack([cxy, cyy], -1)], -2)


def least_squares_angle(n, sx, sy, sxx, sxy):
    """β = atan(a) of the regression line y = a·x + b, (3.5), from sums (arrays).

    (b, a)ᵀ = (XᵀX)⁻¹Xᵀy gives a = (nΣxy − ΣxΣy) / (nΣx² − (Σx)²).  When all x are
    equal the matrix is singular (a vertical wall): β = π/2 is returned."""
    denominator = n * sxx - sx * sx
    numerator = n * sxy - sx * sy
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = numerator / denominator
    singular = np.abs(denominator) <= 1e-12 * np.maximum(n * sxx, 1e-300)
    return np.where(singular, math.pi / 2, np.arctan(np.where(singular, 0.0, slope)))


# ---------------------------------------------------------------------- reference cell
class GridCell:
    """One cell, the thesis's way: it holds its points until they are parametrised.

    ``mean`` (2,), ``sigma`` (σ along β, σ across β), ``beta`` (rad) are the drawn
    parameters; ``n_seen`` counts every point ever added.  With ``cell_update: exact``
    it keeps running sums instead of points.
    """

    def __init__(self, ix: int, iy: int, config: NDTConfig):
        self.ix, self.iy = ix, iy
        self.config = config
        self.origin = np.array([ix, iy], dtype=float) * config.cell_size
        self.points: List[np.ndarray] = []
        self.n_seen = 0
        self.fits = 0
        self.mean: Optional[np.ndarray] = None
        self.sigma: Optional[np.ndarray] = None
        self.beta: Optional[float] = None
        self.history = deque(maxlen=config.window_size)
        self._sums = np.zeros(6)  # n, Σx, Σy, Σx², Σxy, Σy² relative to the cell origin

    def add(self, points: np.ndarray) -> None:
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        self.n_seen += len(points)
        if self.config.cell_update == "exact":
            rel = points - self.origin
            self._sums += [len(rel), rel[:, 0].sum(), rel[:, 1].sum(), (rel[:, 0] ** 2).sum(),
                           (rel[:, 0] * rel[:, 1]).sum(), (rel[:, 1] ** 2).sum()]
        else:
            self.points.extend(points)

    @property
    def parametrised(self) -> bool:
        return self.mean is not None

    def _fit(self, points: np.ndarray) -> Tuple[np.ndarray, np.ndarray, float]:
        """μ (3.3), β by the configured line fit, σ (3.4) of the points rotated by −β."""
        mean = points.mean(axis=0)
        centred = points - mean
        if self.config.line_fit == "extreme_points":
            low, high = points[np.argmin(points[:, 0])], points[np.argmax(points[:, 0])]
            dx, dy = high - low
            beta = math.pi / 2 if dx == 0 else math.atan(dy / dx)
        elif self.config.line_fit == "least_squares":
            design = np.column_stack([np.ones(len(points)), points[:, 0]])
            gram = design.T @ design
            if abs(np.linalg.det(gram)) <= 1e-12 * max(gram[1, 1] * len(points), 1e-300):
                beta = math.pi / 2
            else:
                _, slope = np.linalg.solve(gram, design.T @ points[:, 1])
                beta = math.atan(slope)
        else:
            cov = np.cov(points.T)
            values, vectors = np.linalg.eigh(cov)
            major = vectors[:, 1]
            beta = math.atan2(major[1], major[0])
            if beta <= -math.pi / 2:
                beta += math.pi
            elif beta > math.pi / 2:
                beta -= math.pi
        c, s = math.cos(beta), math.sin(beta)
        rotated = centred @ np.array([[c, -s], [s, c]])  # rotate by −β
        sigma = np.sqrt((rotated ** 2).sum(axis=0) / (len(points) - 1))
        return mean, sigma, beta

    def parametrise(self) -> bool:
        """Parametrise the cell if it holds at least ``min_points``; True if it changed."""
        cfg = self.config
        if cfg.cell_update == "exact":
            n = self._sums[0]
            if n < cfg.min_points:
                return False
            _, sx, sy, sxx, sxy, syy = self._sums
            mean_rel = np.array([sx, sy]) / n
            cxx = (sxx - n * mean_rel[0] ** 2) / (n - 1)
            cxy = (sxy - n * mean_rel[0] * mean_rel[1]) / (n - 1)
            cyy = (syy - n * mean_rel[1] ** 2) / (n - 1)
            if cfg.line_fit == "least_squares":
                beta = float(least_squares_angle(n, sx, sy, sxx, sxy))
            else:
                beta = float(sym2_eig(cxx, cxy, cyy)[2])
            self.mean = self.origin + mean_rel
            self.sigma = np.array(stddevs_along(cxx, cxy, cyy, beta))
            self.beta = beta
            self.fits += 1
            return True
        if len(self.points) < cfg.min_points:
            return False
        mean, sigma, beta = self._fit(np.array(self.points))
        self.points = []
        if cfg.cell_update == "thesis":
            self.sigma = sigma if self.sigma is None else (self.sigma + sigma) / 2.0
            self.mean, self.beta = mean, beta
        else:  # window: the arithmetic mean of the last window_size fits
            self.history.append((mean, sigma, beta))
            self.mean = np.mean([h[0] for h in self.history], axis=0)
            self.sigma = np.mean([h[1] for h in self.history], axis=0)
            self.beta = float(np.mean([h[2] for h in self.history]))
        self.fits += 1
        return True

    def covariance(self) -> np.ndarray:
        """2×2 covariance of the drawn distribution, with the σ floor applied."""
        floor = self.config.min_stddev
        return covariance_from_axes(max(self.sigma[0], floor), max(self.sigma[1], floor), self.beta)

    def ellipse(self, k: float = 3.0) -> Tuple[float, float, float, float, float]:
        """(centre x, centre y, width, height, angle in degrees) of the k·σ ellipse,
        as matplotlib's ``Ellipse`` takes them (width along β)."""
        floor = self.config.min_stddev
        return (float(self.mean[0]), float(self.mean[1]), 2 * k * max(self.sigma[0], floor),
                2 * k * max(self.sigma[1], floor), math.degrees(self.beta))


class ReferenceGrid:
    """The thesis's map, cell objects in a dict: bin every point into its cell, then
    loop over every cell and parametrise it after each scan (Fig. 3.3 and 3.5)."""

    def __init__(self, config: NDTConfig):
        self.config = config.validate()
        self.cells: Dict[Tuple[int, int], GridCell] = {}

    def add_scan(self, points: np.ndarray) -> None:
        size = self.config.cell_size
        for x, y in np.asarray(points, dtype=float).reshape(-1, 2):
            key = (int(math.floor(x / size)), int(math.floor(y / size)))
            cell = self.cells.get(key)
            if cell is None:
                cell = self.cells[key] = GridCell(key[0], key[1], self.config)
            cell.add(np.array([[x, y]]))
        for cell in self.cells.values():
            cell.parametrise()




# ---------------------------------------------------------------------- vectorised grid
@dataclass
class CellArrays:
    """Parameters of the drawable cells (those parametrised at least once).

    ``index`` (M, 2) int cell indices (ix, iy); ``n`` (M,) points seen; ``mean`` (M, 2)
    m; ``sigma`` (M, 2) σ along and across β, floored; ``beta`` (M,) rad in (−π/2, π/2];
    ``covariance`` (M, 2, 2) m², floored; ``slots`` (M,) internal slot numbers;
    ``part`` (M,) −1 for a whole cell, 0–3 for one quarter of a mixed cell
    (``split_mixed_cells``: quarter 2·(x in the upper half) + (y in the upper half); a
    quarter keeps its cell's ``index`` and slot, so a cell may have up to four rows)."""

    index: np.ndarray
    n: np.ndarray
    mean: np.ndarray
    sigma: np.ndarray
    beta: np.ndarray
    covariance: np.ndarray
    slots: np.ndarray
    part: Optional[np.ndarray] = None

    def __post_init__(self):
        if self.part is None:
            self.part = np.full(len(self.n), -1, dtype=np.int8)

    @property
    def split(self) -> int:
        """Number of cells drawn as their quarters."""
        return len(np.unique(self.slots[self.part >= 0])) if len(self.part) else 0

    def __len__(self) -> int:
        return len(self.n)

    def ellipses(self, k: float = 3.0):
        """(offsets (M, 2), widths (M,), heights (M,), angles (M,) degrees) of the k·σ
        ellipses (width along β)."""
        return self.mean, 2 * k * self.sigma[:, 0], 2 * k * self.sigma[:, 1], np.degrees(self.beta)
