"""The NDT map: a sparse grid of square cells, each a 2D normal distribution.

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
"""
from __future__ import annotations

import math
import numbers
from collections import deque
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import numpy as np

from .errors import ConfigError

CELL_UPDATES = ("exact", "thesis", "window")
LINE_FITS = ("pca", "least_squares", "extreme_points")

# Cell indices are stored as one int64 key, (ix + _OFFSET) << _SHIFT | (iy + _OFFSET).
# Keys stay below 2^42, so they can be computed exactly in float64 (one matrix-vector
# product per scan) before conversion; max_extent / cell_size must stay below _OFFSET.
_OFFSET = 1 << 20
_SHIFT = 21
_MASK = (1 << _SHIFT) - 1
_KEY_WEIGHTS = np.array([float(1 << _SHIFT), 1.0])
_KEY_BASE = float((_OFFSET << _SHIFT) + _OFFSET)


@dataclass(frozen=True)
class NDTConfig:
    """How cells are built; see the module docstring for the variants."""

    cell_size: float = 0.5          # m, side of the square cells
    line_fit: str = "pca"
    cell_update: str = "exact"
    window_size: int = 5            # fits averaged by cell_update: window
    min_points: int = 5             # points a cell needs before it is parametrised
    min_stddev: float = 0.01        # m, covariance floor on every σ
    max_extent: float = 2000.0      # m; points with |x| or |y| beyond it are refused

    def validate(self) -> "NDTConfig":
        for name in ("cell_size", "min_stddev", "max_extent"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ConfigError("parameter {!r} must be a number, got {!r}".format(name, value))
        if not (self.cell_size > 0 and math.isfinite(self.cell_size)):
            raise ConfigError("parameter 'cell_size' must be a positive number of metres, got {!r}".format(self.cell_size))
        if self.line_fit not in LINE_FITS:
            raise ConfigError("parameter 'line_fit' must be one of {}, got {!r}".format(", ".join(LINE_FITS), self.line_fit))
        if self.cell_update not in CELL_UPDATES:
            raise ConfigError("parameter 'cell_update' must be one of {}, got {!r}".format(
                ", ".join(CELL_UPDATES), self.cell_update))
        if self.cell_update == "exact" and self.line_fit == "extreme_points":
            raise ConfigError("parameter 'line_fit: extreme_points' needs the cell's points, which "
                              "'cell_update: exact' does not keep; use thesis or window, or line_fit pca")
        if isinstance(self.min_points, bool) or not isinstance(self.min_points, int) or self.min_points < 2:
            raise ConfigError("parameter 'min_points' must be an integer >= 2 (a line needs two points), "
                              "got {!r}".format(self.min_points))
        if isinstance(self.window_size, bool) or not isinstance(self.window_size, int) or self.window_size < 1:
            raise ConfigError("parameter 'window_size' must be an integer >= 1, got {!r}".format(self.window_size))
        if not (self.min_stddev > 0 and math.isfinite(self.min_stddev)):
            raise ConfigError("parameter 'min_stddev' must be > 0 m (the floor keeps every cell's covariance "
                              "invertible, e.g. for collinear points), got {!r}".format(self.min_stddev))
        if not (self.max_extent > 0):
            raise ConfigError("parameter 'max_extent' must be positive, got {!r}".format(self.max_extent))
        if self.max_extent / self.cell_size >= _OFFSET:
            raise ConfigError("parameter 'max_extent' is too large for cell_size {}".format(self.cell_size))
        return self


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
    ``covariance`` (M, 2, 2) m², floored; ``slots`` (M,) internal slot numbers."""

    index: np.ndarray
    n: np.ndarray
    mean: np.ndarray
    sigma: np.ndarray
    beta: np.ndarray
    covariance: np.ndarray
    slots: np.ndarray

    def __len__(self) -> int:
        return len(self.n)

    def ellipses(self, k: float = 3.0):
        """(offsets (M, 2), widths (M,), heights (M,), angles (M,) degrees) of the k·σ
        ellipses (width along β)."""
        return self.mean, 2 * k * self.sigma[:, 0], 2 * k * self.sigma[:, 1], np.degrees(self.beta)


class NDTGrid:
    """The NDT map, vectorised.  Cells exist only where a point fell (sparse); cell
    state lives in arrays indexed by a slot number, found from the cell's index through
    a sorted key array.  See the module docstring for the variants."""

    def __init__(self, config: NDTConfig = NDTConfig()):
        self.config = config.validate()
        self._count = 0
        capacity = 256
        self._keys = np.empty(capacity, dtype=np.int64)       # by slot
        self._index_keys = np.empty(0, dtype=np.int64)        # sorted
        self._index_slots = np.empty(0, dtype=np.int64)
        self._n_seen = np.zeros(capacity, dtype=np.int64)
        self._changed = np.zeros(capacity, dtype=bool)
        self._fits = np.zeros(capacity, dtype=np.int64)
        if config.cell_update == "exact":
            self._sums = np.zeros((capacity, 5))               # Σx, Σy, Σx², Σxy, Σy² (rel. origin)
            self._terms = np.ones((0, 6))                      # per-point terms, reused scan to scan
            size = config.cell_size
            self._unscale = np.array([1.0, size, size, size * size, size * size, size * size])
        else:
            self._mean = np.zeros((capacity, 2))
            self._sigma = np.zeros((capacity, 2))
            self._beta = np.zeros(capacity)
            if config.cell_update == "window":
                k = config.window_size
                self._history = np.zeros((capacity, k, 5))     # μx, μy, σ_along, σ_across, β
            self._pending = np.empty((0, 2))
            self._pending_slot = np.empty(0, dtype=np.int64)
        self.points_refused = 0

    # ------------------------------------------------------------------ cells
    def __len__(self) -> int:
        """Number of cells created (a point fell in each)."""
        return self._count

    @property
    def points_seen(self) -> int:
        return int(self._n_seen[:self._count].sum())

    def cell_indices(self) -> np.ndarray:
        """(C, 2) integer indices (ix, iy) of every created cell, by slot."""
        keys = self._keys[:self._count]
        return np.column_stack([(keys >> _SHIFT) - _OFFSET, (keys & _MASK) - _OFFSET])

    def _grow(self, needed: int) -> None:
        capacity = len(self._keys)
        if needed <= capacity:
            return
        new = max(needed, 2 * capacity)

        def grown(a):
            out = np.zeros((new,) + a.shape[1:], dtype=a.dtype)
            out[:capacity] = a
            return out

        for name in ("_keys", "_n_seen", "_changed", "_fits", "_sums", "_mean", "_sigma", "_beta", "_history"):
            if hasattr(self, name):
                setattr(self, name, grown(getattr(self, name)))

    def _slots_for(self, keys: np.ndarray) -> np.ndarray:
        """Slots of the (unique, sorted) ``keys``, creating cells that do not exist yet."""
        index_keys = self._index_keys
        known = len(index_keys)
        pos = np.searchsorted(index_keys, keys)
        if known:
            found = index_keys[np.minimum(pos, known - 1)] == keys
            if found.all():                          # the usual case: every cell exists
                return self._index_slots[pos]
        else:
            found = np.zeros(len(keys), dtype=bool)
        slots = np.empty(len(keys), dtype=np.int64)
        slots[found] = self._index_slots[pos[found]]
        new = ~found
        count_new = int(np.count_nonzero(new))
        first = self._count
        self._grow(first + count_new)
        created = np.arange(first, first + count_new)
        slots[new] = created
        self._keys[created] = keys[new]
        self._count += count_new
        # Merge the new keys into the sorted index: they go to pos + (how many new ones
        # come before them); one mask serves both arrays.
        destination = pos[new] + np.arange(count_new)
        is_new = np.zeros(known + count_new, dtype=bool)
        is_new[destination] = True
        merged_keys = np.empty(known + count_new, dtype=np.int64)
        merged_slots = np.empty(known + count_new, dtype=np.int64)
        merged_keys[is_new] = keys[new]
        merged_slots[is_new] = created
        old = ~is_new
        merged_keys[old] = index_keys
        merged_slots[old] = self._index_slots
        self._index_keys, self._index_slots = merged_keys, merged_slots
        return slots

    def slot_of(self, ix: int, iy: int) -> Optional[int]:
        key = ((ix + _OFFSET) << _SHIFT) | (iy + _OFFSET)
        pos = int(np.searchsorted(self._index_keys, key))
        if pos < len(self._index_keys) and self._index_keys[pos] == key:
            return int(self._index_slots[pos])
        return None

    # ------------------------------------------------------------------ adding
    def add_points(self, points: np.ndarray) -> int:
        """Bin (N, 2) map-frame points (m) into their cells; returns how many were taken.

        Points beyond ``max_extent`` or not finite are refused (counted in
        ``points_refused``), so garbage cannot exhaust memory.  ``exact`` cells are
        updated at once; ``thesis``/``window`` cells keep the points until :meth:`update`.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        limit = self.config.max_extent
        if not np.abs(points).max(initial=0.0) <= limit:   # NaN fails this test too
            ok = (np.abs(points) <= limit).all(axis=1)
            self.points_refused += int((~ok).sum())
            points = points[ok]
        if not len(points):
            return 0
        # floor(p / cell_size), exactly as ReferenceGrid bins (p · (1 / cell_size) rounds
        # differently on some boundaries, e.g. 0.3 m with 0.1 m cells).
        size = self.config.cell_size
        scaled = points / size                   # floor(p / size), exactly as ReferenceGrid bins
        floored = np.floor(scaled)
        keys = (floored @ _KEY_WEIGHTS + _KEY_BASE).astype(np.int64)
        count = len(keys)
        # A scan visits cells in runs (neighbouring beams hit the same cell): sum over each
        # run in scan order, then merge the runs of one cell - less work than sorting points.
        change = np.empty(count, dtype=bool)
        change[0] = True
        np.not_equal(keys[1:], keys[:-1], out=change[1:])
        starts = np.flatnonzero(change)
        run_keys = keys[starts]
        run_order = np.argsort(run_keys, kind="stable")
        sorted_run_keys = run_keys[run_order]
        first = np.empty(len(run_keys), dtype=bool)
        first[0] = True
        np.not_equal(sorted_run_keys[1:], sorted_run_keys[:-1], out=first[1:])
        cell_starts = np.flatnonzero(first)
        slots = self._slots_for(sorted_run_keys[cell_starts])
        merged = len(cell_starts) < len(run_keys)
        if self.config.cell_update == "exact":
            rel = scaled - floored               # within the cell, in cell units (0..1)
            if len(self._terms) < count:         # a reusable buffer whose first column is 1
                self._terms = np.ones((max(count, 2 * len(self._terms)), 6))
            terms = self._terms[:count]
            terms[:, 1:3] = rel
            np.multiply(rel[:, 0], rel[:, 0], out=terms[:, 3])
            np.multiply(rel[:, 0], rel[:, 1], out=terms[:, 4])
            np.multiply(rel[:, 1], rel[:, 1], out=terms[:, 5])
            sums = np.add.reduceat(terms, starts, axis=0)[run_order]
            if merged:
                sums = np.add.reduceat(sums, cell_starts, axis=0)
            sums *= self._unscale                # back to m, m²
            self._n_seen[slots] += sums[:, 0].astype(np.int64)
            self._sums[slots] += sums[:, 1:]
            self._changed[slots] = True          # (readers skip cells below min_points)
        else:
            run_counts = np.diff(starts, append=count)
            counts = run_counts[run_order]
            cell_of_run = np.cumsum(first) - 1            # per sorted run
            if merged:
                counts = np.add.reduceat(counts, cell_starts)
            self._n_seen[slots] += counts
            run_slot = np.empty(len(run_keys), dtype=np.int64)
            run_slot[run_order] = slots[cell_of_run]
            self._pending = np.concatenate([self._pending, points])
            self._pending_slot = np.concatenate([self._pending_slot, np.repeat(run_slot, run_counts)])
        return len(points)

    def _origins(self, keys: np.ndarray) -> np.ndarray:
        """(K, 2) lower-left corners (m) of the cells with ``keys``."""
        ix = (keys >> _SHIFT) - _OFFSET
        iy = (keys & _MASK) - _OFFSET
        return np.column_stack([ix, iy]).astype(float) * self.config.cell_size

    def update(self) -> int:
        """Parametrise, the thesis's way, every cell holding at least ``min_points``
        points gathered since its last fit, then forget those points (thesis/window
        modes; a no-op for exact).  Returns the number of cells fitted."""
        if self.config.cell_update == "exact" or not len(self._pending_slot):
            return 0
        cfg = self.config
        slot = self._pending_slot
        counts = np.bincount(slot, minlength=self._count)
        eligible = counts >= cfg.min_points
        take = eligible[slot]
        if not take.any():
            return 0
        fit_slots = np.flatnonzero(eligible)
        pts = self._pending[take]
        group = np.searchsorted(fit_slots, slot[take])
        self._pending = self._pending[~take]
        self._pending_slot = slot[~take]
        mean, sigma, beta = self._fit_groups(pts, group, fit_slots)
        if cfg.cell_update == "thesis":
            before = self._fits[fit_slots] > 0
            sigma = np.where(before[:, None], (self._sigma[fit_slots] + sigma) / 2.0, sigma)
            self._mean[fit_slots], self._sigma[fit_slots], self._beta[fit_slots] = mean, sigma, beta
        else:
            k = cfg.window_size
            position = self._fits[fit_slots] % k
            self._history[fit_slots, position] = np.column_stack([mean, sigma, beta])
            filled = np.minimum(self._fits[fit_slots] + 1, k)
            mask = (np.arange(k)[None, :] < filled[:, None]).astype(float)
            average = (self._history[fit_slots] * mask[..., None]).sum(axis=1) / filled[:, None]
            self._mean[fit_slots] = average[:, 0:2]
            self._sigma[fit_slots] = average[:, 2:4]
            self._beta[fit_slots] = average[:, 4]
        self._fits[fit_slots] += 1
        self._changed[fit_slots] = True
        return len(fit_slots)

    def _fit_groups(self, pts: np.ndarray, group: np.ndarray, slots: np.ndarray):
        """μ, σ (along, across β), β of each group of points (G groups)."""
        cfg = self.config
        count = len(slots)
        origin = self._origins(self._keys[slots])
        rel = pts - origin[group]
        x, y = rel[:, 0], rel[:, 1]
        n = np.bincount(group, minlength=count).astype(float)
        sx, sy = np.bincount(group, x, count), np.bincount(group, y, count)
        sxx, sxy, syy = np.bincount(group, x * x, count), np.bincount(group, x * y, count), np.bincount(group, y * y, count)
        mx, my = sx / n, sy / n
        cxx = (sxx - n * mx * mx) / (n - 1)
        cxy = (sxy - n * mx * my) / (n - 1)
        cyy = (syy - n * my * my) / (n - 1)
        if cfg.line_fit == "pca":
            beta = sym2_eig(cxx, cxy, cyy)[2]
        elif cfg.line_fit == "least_squares":
            beta = least_squares_angle(n, sx, sy, sxx, sxy)
        else:
            order = np.lexsort((x, group))
            starts = np.searchsorted(group[order], np.arange(count))
            ends = np.append(starts[1:], len(order)) - 1
            low, high = order[starts], order[ends]
            dx, dy = x[high] - x[low], y[high] - y[low]
            with np.errstate(divide="ignore", invalid="ignore"):
                beta = np.where(dx == 0, math.pi / 2, np.arctan(dy / np.where(dx == 0, 1.0, dx)))
        along, across = stddevs_along(cxx, cxy, cyy, beta)
        return origin + np.column_stack([mx, my]), np.column_stack([along, across]), beta

    # ------------------------------------------------------------------ reading
    def parametrised_slots(self) -> np.ndarray:
        if self.config.cell_update == "exact":
            return np.flatnonzero(self._n_seen[:self._count] >= self.config.min_points)
        return np.flatnonzero(self._fits[:self._count] > 0)

    def parameters(self, slots: Optional[np.ndarray] = None) -> CellArrays:
        """The parameters of ``slots`` (default: every parametrised cell)."""
        if slots is None:
            slots = self.parametrised_slots()
        slots = np.asarray(slots, dtype=np.int64)
        cfg = self.config
        keys = self._keys[slots]
        index = np.column_stack([(keys >> _SHIFT) - _OFFSET, (keys & _MASK) - _OFFSET])
        if cfg.cell_update == "exact":
            n = self._n_seen[slots].astype(float)
            sx, sy, sxx, sxy, syy = self._sums[slots].T
            mx, my = sx / n, sy / n
            cxx = (sxx - n * mx * mx) / (n - 1)
            cxy = (sxy - n * mx * my) / (n - 1)
            cyy = (syy - n * my * my) / (n - 1)
            beta = least_squares_angle(n, sx, sy, sxx, sxy) if cfg.line_fit == "least_squares" \
                else sym2_eig(cxx, cxy, cyy)[2]
            along, across = stddevs_along(cxx, cxy, cyy, beta)
            mean = index * cfg.cell_size + np.column_stack([mx, my])
            sigma = np.column_stack([along, across])
        else:
            mean, sigma, beta = self._mean[slots], self._sigma[slots].copy(), self._beta[slots]
        sigma = np.maximum(sigma, cfg.min_stddev)
        return CellArrays(index, self._n_seen[slots].copy(), mean, sigma, beta,
                          covariance_from_axes(sigma[:, 0], sigma[:, 1], beta), slots)

    def pop_changed(self) -> np.ndarray:
        """Slots whose drawn parameters changed since the last call."""
        changed = np.flatnonzero(self._changed[:self._count])
        self._changed[:self._count] = False
        if self.config.cell_update == "exact":   # cells below min_points are not drawn yet
            changed = changed[self._n_seen[changed] >= self.config.min_points]
        return changed

    def cell(self, ix: int, iy: int) -> Optional[GridCell]:
        """A :class:`GridCell` view of one cell (None if no point fell in it)."""
        slot = self.slot_of(ix, iy)
        if slot is None:
            return None
        view = GridCell(ix, iy, self.config)
        view.n_seen = int(self._n_seen[slot])
        view.fits = int(self._fits[slot])
        if self.config.cell_update != "exact":
            view.points = list(self._pending[self._pending_slot == slot])
        if slot in set(self.parametrised_slots().tolist()):
            p = self.parameters(np.array([slot]))
            view.mean, view.sigma, view.beta = p.mean[0], p.sigma[0], float(p.beta[0])
        return view

    def nbytes(self) -> int:
        """Bytes of the map's state for its cells (what a compact file stores): the key,
        n and the mode's parameters per cell, plus pending points."""
        c = self._count
        total = self._keys[:c].nbytes + self._n_seen[:c].nbytes
        if self.config.cell_update == "exact":
            total += self._sums[:c].nbytes
        else:
            total += self._mean[:c].nbytes + self._sigma[:c].nbytes + self._beta[:c].nbytes
            total += self._fits[:c].nbytes + self._pending.nbytes + self._pending_slot.nbytes
            if self.config.cell_update == "window":
                total += self._history[:c].nbytes
        return int(total)

    # ------------------------------------------------------------------ state (map files)
    def state(self) -> Dict[str, np.ndarray]:
        """Arrays that fully describe the map (for map files), by slot."""
        c = self._count
        out = {"index": self.cell_indices(), "n_seen": self._n_seen[:c].copy(), "fits": self._fits[:c].copy()}
        if self.config.cell_update == "exact":
            out["sums"] = self._sums[:c].copy()
        else:
            out.update(mean=self._mean[:c].copy(), sigma=self._sigma[:c].copy(), beta=self._beta[:c].copy(),
                       pending=self._pending.copy(), pending_slot=self._pending_slot.copy())
            if self.config.cell_update == "window":
                out["history"] = self._history[:c].copy()
        return out

    @classmethod
    def from_state(cls, config: NDTConfig, state: Dict[str, np.ndarray]) -> "NDTGrid":
        grid = cls(config)
        index = np.asarray(state["index"], dtype=np.int64).reshape(-1, 2)
        c = len(index)
        grid._grow(c)
        keys = ((index[:, 0] + _OFFSET) << _SHIFT) | (index[:, 1] + _OFFSET)
        if len(np.unique(keys)) != c:
            raise ValueError("duplicate cell indices")
        grid._keys[:c] = keys
        order = np.argsort(keys)
        grid._index_keys, grid._index_slots = keys[order], order.astype(np.int64)
        grid._count = c
        grid._n_seen[:c] = state["n_seen"]
        grid._fits[:c] = state["fits"]
        if config.cell_update == "exact":
            grid._sums[:c] = state["sums"]
        else:
            grid._mean[:c], grid._sigma[:c], grid._beta[:c] = state["mean"], state["sigma"], state["beta"]
            grid._pending = np.asarray(state["pending"], dtype=float).reshape(-1, 2)
            grid._pending_slot = np.asarray(state["pending_slot"], dtype=np.int64)
            if config.cell_update == "window":
                grid._history[:c] = state["history"]
        grid._changed[:c] = True
        return grid
