"""The vectorised NDT grid (numpy): cells exist only where a point fell; a scan's points
are grouped by cell in one pass over runs of equal cell keys and summed with
``np.add.reduceat``, never one point at a time.  See :mod:`ndt2d_mapping.ndt.cells` for
the cell models it implements (``exact``, ``thesis``, ``window``)."""
from __future__ import annotations

import math
from typing import Dict, Optional

import numpy as np

from . import keys as cell_keys_module
from .cells import (MAX_CELL_INDEX, CellArrays, GridCell, NDTConfig, covariance_from_axes, least_squares_angle,
                    stddevs_along, sym2_eig)

# Cell keys: ndt.keys (max_extent / cell_size must stay below its OFFSET, MAX_CELL_INDEX).
assert cell_keys_module.OFFSET == MAX_CELL_INDEX
# split_mixed_cells: a cell is mixed when its mean lies farther than 3 sigma (squared
# Mahalanobis distance 9) from every quarter's distribution (separate objects), or when
# it is over 3 times as thick across as its quarters on average and thicker than 3
# min_stddev (a corner: two straight pieces that one Gaussian draws as a wide blob).
MIXED_MAHALANOBIS2 = 9.0
MIXED_THICKNESS_RATIO = 3.0


def _index_of(keys: np.ndarray) -> np.ndarray:
    """(K, 2) integer cell indices (ix, iy) of cell ``keys``."""
    return cell_keys_module.unpack(keys)


def _sample_moments(n, sx, sy, sxx, sxy, syy):
    """(μx, μy, cxx, cxy, cyy) of points from their count and sums (arrays): the mean
    and the sample covariance, n − 1 in the denominator."""
    mx, my = sx / n, sy / n
    return mx, my, (sxx - n * mx * mx) / (n - 1), (sxy - n * mx * my) / (n - 1), (syy - n * my * my) / (n - 1)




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
            if config.split_mixed_cells:                       # n and the sums of quarter q at row 4·slot + q
                self._quarters = np.zeros((4 * capacity, 6))
                self._drawn_quarters = (-1, -1, 0)             # (points seen, cells, quarters drawn) when counted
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
        return _index_of(self._keys[:self._count])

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
        if hasattr(self, "_quarters"):
            quarters = np.zeros((4 * new, 6))
            quarters[:len(self._quarters)] = self._quarters
            self._quarters = quarters

    def _quarter_view(self) -> np.ndarray:
        """The quarter sums as (capacity, 4, 6): [slot, quarter] -> n, Σx, Σy, Σx², Σxy, Σy²."""
        return self._quarters.reshape(-1, 4, 6)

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
        key = int(cell_keys_module.pack(np.array([[ix, iy]]))[0])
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
        keys = cell_keys_module.pack_floored(floored)
        count = len(keys)
        split = self.config.split_mixed_cells
        exact = self.config.cell_update == "exact"
        rel = scaled - floored if exact else None     # within the cell, in cell units (0..1)
        if split:   # runs of (cell, quarter): key * 4 + quarter
            keys *= 4
            keys += rel[:, 0] >= 0.5      # twice: quarter 2 · (x in the upper half) + (y in the upper half)
            keys += rel[:, 0] >= 0.5
            keys += rel[:, 1] >= 0.5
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
        merged = len(cell_starts) < len(run_keys)
        if split:   # the (cell, quarter) groups, then the cells they belong to
            group_keys = sorted_run_keys[cell_starts]
            cell_keys = group_keys >> 2
            new_cell = np.empty(len(cell_keys), dtype=bool)
            new_cell[0] = True
            np.not_equal(cell_keys[1:], cell_keys[:-1], out=new_cell[1:])
            quarter_starts = np.flatnonzero(new_cell)
            slots = self._slots_for(cell_keys[quarter_starts])
        else:
            slots = self._slots_for(sorted_run_keys[cell_starts])
        if exact:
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
            if split:
                cell_of_group = np.cumsum(new_cell) - 1
                self._quarters[slots[cell_of_group] * 4 + (group_keys & 3)] += sums
                if len(quarter_starts) < len(group_keys):
                    sums = np.add.reduceat(sums, quarter_starts, axis=0)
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
        return _index_of(keys).astype(float) * self.config.cell_size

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
        mx, my, cxx, cxy, cyy = _sample_moments(n, sx, sy, sxx, sxy, syy)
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

    def parameters(self, slots: Optional[np.ndarray] = None, split: bool = True) -> CellArrays:
        """The parameters of ``slots`` (default: every parametrised cell); with
        split_mixed_cells a mixed cell's quarters instead of it, unless ``split`` is False."""
        every = slots is None
        if every:
            slots = self.parametrised_slots()
        slots = np.asarray(slots, dtype=np.int64)
        cfg = self.config
        index = _index_of(self._keys[slots])
        if cfg.cell_update == "exact":
            n = self._n_seen[slots].astype(float)
            sx, sy, sxx, sxy, syy = self._sums[slots].T
            mx, my, cxx, cxy, cyy = _sample_moments(n, sx, sy, sxx, sxy, syy)
            beta = least_squares_angle(n, sx, sy, sxx, sxy) if cfg.line_fit == "least_squares" \
                else sym2_eig(cxx, cxy, cyy)[2]
            along, across = stddevs_along(cxx, cxy, cyy, beta)
            mean = index * cfg.cell_size + np.column_stack([mx, my])
            sigma = np.column_stack([along, across])
        else:
            mean, sigma, beta = self._mean[slots], self._sigma[slots].copy(), self._beta[slots]
        sigma = np.maximum(sigma, cfg.min_stddev)
        cells = CellArrays(index, self._n_seen[slots].copy(), mean, sigma, beta,
                           covariance_from_axes(sigma[:, 0], sigma[:, 1], beta), slots)
        if not (split and cfg.split_mixed_cells and len(cells)):
            return cells
        cells = self._split_mixed(cells)
        if every:
            self._drawn_quarters = (self.points_seen, self._count, int(np.count_nonzero(cells.part >= 0)))
        return cells

    def quarter_parameters(self, slots: np.ndarray):
        """(n (S, 4), mean (S, 4, 2), sigma (S, 4, 2) floored, beta (S, 4)) of the quarters
        of ``slots`` (split_mixed_cells; NaN where a quarter holds fewer than 2 points)."""
        cfg = self.config
        q = self._quarter_view()[slots]
        n = q[..., 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            mx, my, cxx, cxy, cyy = _sample_moments(n, *np.moveaxis(q[..., 1:], -1, 0))
        beta = sym2_eig(cxx, cxy, cyy)[2]
        along, across = stddevs_along(cxx, cxy, cyy, beta)
        origin = self._origins(self._keys[slots])
        mean = origin[:, None, :] + np.stack([mx, my], axis=-1)
        sigma = np.maximum(np.stack([along, across], axis=-1), cfg.min_stddev)
        return n, mean, sigma, beta

    def _split_mixed(self, cells: CellArrays) -> CellArrays:
        """``cells`` with every mixed cell (its mean outside the 3σ ellipse of each of its
        quarters holding ``min_points``, or a corner: see :data:`MIXED_THICKNESS_RATIO`
        and :mod:`ndt2d_mapping.ndt.cells`) replaced by those quarters.  A cell whose
        quarters do not hold all its points (continued from a map file without them)
        stays whole."""
        n, mean, sigma, beta = self.quarter_parameters(cells.slots)
        drawable = n >= self.config.min_points
        d = cells.mean[:, None, :] - mean
        c, s = np.cos(beta), np.sin(beta)
        with np.errstate(invalid="ignore"):
            m2 = ((c * d[..., 0] + s * d[..., 1]) / sigma[..., 0]) ** 2 + \
                ((-s * d[..., 0] + c * d[..., 1]) / sigma[..., 1]) ** 2
        m2 = np.where(drawable, m2, np.inf)
        weight = np.where(drawable, n, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            parts_across = (np.where(drawable, sigma[..., 1], 0.0) * weight).sum(axis=1) / weight.sum(axis=1)
        across = cells.sigma[:, 1]
        thick = (across > MIXED_THICKNESS_RATIO * parts_across) & (across > 3 * self.config.min_stddev)
        complete = n.sum(axis=1) == cells.n
        mixed = complete & (drawable.sum(axis=1) >= 2) & ((m2.min(axis=1) > MIXED_MAHALANOBIS2) | thick)
        if not mixed.any():
            return cells
        whole = ~mixed
        row, part = np.nonzero(drawable & mixed[:, None])
        qsigma = sigma[row, part]
        qbeta = beta[row, part]

        def joined(a, b):
            return np.concatenate([a[whole], b])

        return CellArrays(joined(cells.index, cells.index[row]), joined(cells.n, n[row, part].astype(np.int64)),
                          joined(cells.mean, mean[row, part]), joined(cells.sigma, qsigma), joined(cells.beta, qbeta),
                          joined(cells.covariance, covariance_from_axes(qsigma[:, 0], qsigma[:, 1], qbeta)),
                          joined(cells.slots, cells.slots[row]), joined(cells.part, part.astype(np.int8)))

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
            p = self.parameters(np.array([slot]), split=False)      # the cell's own Gaussian
            view.mean, view.sigma, view.beta = p.mean[0], p.sigma[0], float(p.beta[0])
        return view

    def nbytes(self) -> int:
        """Bytes of the map's state for its cells (what a compact file stores): the key,
        n and the mode's parameters per cell, plus pending points; a mixed cell adds n
        and the sums of each quarter it is drawn as (48 bytes).  The quarter sums every
        cell keeps to decide whether it is mixed (192 bytes a cell, see
        :meth:`bookkeeping_nbytes`) are not counted: like a SLAM map's keyframes, they
        are what continuing the map needs, not the map."""
        c = self._count
        total = self._keys[:c].nbytes + self._n_seen[:c].nbytes
        if self.config.cell_update == "exact":
            total += self._sums[:c].nbytes
            if self.config.split_mixed_cells and c:
                key = (self.points_seen, c)
                if self._drawn_quarters[:2] != key:
                    self.parameters()
                total += 48 * self._drawn_quarters[2]
        else:
            total += self._mean[:c].nbytes + self._sigma[:c].nbytes + self._beta[:c].nbytes
            total += self._fits[:c].nbytes + self._pending.nbytes + self._pending_slot.nbytes
            if self.config.cell_update == "window":
                total += self._history[:c].nbytes
        return int(total)

    def bookkeeping_nbytes(self) -> int:
        """Bytes of the quarter sums kept to find mixed cells (0 without split_mixed_cells)."""
        return int(self._quarter_view()[:self._count].nbytes) if self.config.split_mixed_cells else 0

    # ------------------------------------------------------------------ state (map files)
    def state(self) -> Dict[str, np.ndarray]:
        """Arrays that fully describe the map (for map files), by slot."""
        c = self._count
        out = {"index": self.cell_indices(), "n_seen": self._n_seen[:c].copy(), "fits": self._fits[:c].copy()}
        if self.config.cell_update == "exact":
            out["sums"] = self._sums[:c].copy()
            if self.config.split_mixed_cells:
                out["quarters"] = self._quarter_view()[:c].copy()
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
        keys = cell_keys_module.pack(index)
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
            if config.split_mixed_cells and "quarters" in state:
                grid._quarter_view()[:c] = state["quarters"]
        else:
            grid._mean[:c], grid._sigma[:c], grid._beta[:c] = state["mean"], state["sigma"], state["beta"]
            grid._pending = np.asarray(state["pending"], dtype=float).reshape(-1, 2)
            grid._pending_slot = np.asarray(state["pending_slot"], dtype=np.int64)
            if config.cell_update == "window":
                grid._history[:c] = state["history"]
        grid._changed[:c] = True
        return grid

