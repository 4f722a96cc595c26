"""Raster views of an NDT map: an occupancy grid (for /map, map_saver and navigation)
and the map_server PGM + YAML export.

A pixel is occupied (100) when its centre lies inside some cell's k·σ ellipse, the
same ellipses the map window draws - the NDT cells stay the map's model - or when a
laser ray ended in it; free (0) when a ray from the laser to its point crossed it
(:class:`FreeSpace`: the keyframes' rays with SLAM, the scans' own with known poses);
unknown (−1) everywhere else, as costmap_2d's static layer expects (0 / 100 / −1).
"""
from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from .safe_write import checked_write
from .ndt import CellArrays

OCCUPIED, FREE, UNKNOWN = 100, 0, -1
_CELL_FIELDS = ("index", "n", "mean", "sigma", "beta", "covariance", "slots", "part")


@dataclass
class OccupancyGrid:
    """``data`` (H, W) int8, row 0 at ``origin`` (the lower-left corner, m), x along columns."""

    data: np.ndarray
    resolution: float
    origin: Tuple[float, float]

    @property
    def width(self) -> int:
        return self.data.shape[1]

    @property
    def height(self) -> int:
        return self.data.shape[0]

    @property
    def nbytes(self) -> int:
        return int(self.data.size)  # one byte per pixel, as nav_msgs/OccupancyGrid


def map_bounds(cells: CellArrays, k: float = 3.0, margin: float = 0.0) -> Optional[Tuple[float, float, float, float]]:
    """(xmin, ymin, xmax, ymax) covering every cell's k·σ ellipse, plus ``margin``."""
    if not len(cells):
        return None
    half_x = k * np.sqrt(cells.covariance[:, 0, 0])
    half_y = k * np.sqrt(cells.covariance[:, 1, 1])
    return (float((cells.mean[:, 0] - half_x).min() - margin), float((cells.mean[:, 1] - half_y).min() - margin),
            float((cells.mean[:, 0] + half_x).max() + margin), float((cells.mean[:, 1] + half_y).max() + margin))


def occupancy_grid_size(bounds: Tuple[float, float, float, float], resolution: float) -> Tuple[int, int]:
    """(width, height) in pixels of a grid covering ``bounds``."""
    xmin, ymin, xmax, ymax = bounds
    return int(math.ceil((xmax - xmin) / resolution)), int(math.ceil((ymax - ymin) / resolution))


def raster_bounds(cells: CellArrays, resolution: float, k: float = 3.0, max_pixels: int = 50_000_000,
                  path_xy: Optional[np.ndarray] = None,
                  reach: float = 30.0) -> Tuple[Optional[Tuple[float, float, float, float]], Optional[str]]:
    """Bounds for a raster of ``cells`` of at most ``max_pixels`` pixels, whatever the
    points: (bounds, None) covering every ellipse when that fits; else cropped, with a
    note saying so - to the robot's ``path_xy`` (P, 2) ± ``reach`` m, or, when even that
    is too large (or there is no path), to the largest square that fits, centred on the
    latest pose (or the cells' median: a few far returns do not move it).  (None, None)
    for no cells."""
    full = map_bounds(cells, k, margin=resolution)
    if full is None:
        return None, None
    width, height = occupancy_grid_size(full, resolution)
    if width * height <= max_pixels:
        return full, None
    note = "the map spans {:.0f} m x {:.0f} m, {:,} pixels at {} m: ".format(
        full[2] - full[0], full[3] - full[1], width * height, resolution)
    if path_xy is not None and len(path_xy):
        path_xy = np.asarray(path_xy, dtype=float).reshape(-1, 2)
        near = (max(full[0], path_xy[:, 0].min() - reach), max(full[1], path_xy[:, 1].min() - reach),
                min(full[2], path_xy[:, 0].max() + reach), min(full[3], path_xy[:, 1].max() + reach))
        if near[2] > near[0] and near[3] > near[1]:
            w, h = occupancy_grid_size(near, resolution)
            if w * h <= max_pixels:
                return near, note + "cropped to the robot's path +/- {:g} m ({:.0f} m x {:.0f} m)".format(
                    reach, near[2] - near[0], near[3] - near[1])
        centre = path_xy[-1]
    else:
        centre = np.median(cells.mean, axis=0)
    half = 0.5 * math.floor(math.sqrt(max_pixels)) * resolution
    box = (float(centre[0]) - half, float(centre[1]) - half, float(centre[0]) + half, float(centre[1]) + half)
    return box, note + "cropped to {:.0f} m x {:.0f} m around ({:.1f}, {:.1f})".format(
        2 * half, 2 * half, centre[0], centre[1])


def render_occupancy(cells: CellArrays, resolution: float = 0.05, k: float = 3.0,
                     bounds: Optional[Tuple[float, float, float, float]] = None) -> OccupancyGrid:
    """Rasterise the k·σ ellipses of ``cells`` at ``resolution`` m/pixel, over
    ``bounds`` (default: all of them; see :func:`raster_bounds` to keep it bounded)."""
    if bounds is None:
        bounds = map_bounds(cells, k, margin=resolution) or (0.0, 0.0, resolution, resolution)
    xmin, ymin = bounds[0], bounds[1]
    width, height = occupancy_grid_size(bounds, resolution)
    data = np.full((height, width), UNKNOWN, dtype=np.int8)
    if not len(cells):
        return OccupancyGrid(data, resolution, (xmin, ymin))
    inverse = np.linalg.inv(cells.covariance)
    half = k * np.sqrt(np.stack([cells.covariance[:, 0, 0], cells.covariance[:, 1, 1]], 1))
    window = int(math.ceil(2 * half.max() / resolution)) + 2
    window = min(window, max(width, height) + 2)   # an ellipse larger than the raster needs no more
    if len(cells) > 0:   # only the cells whose ellipse meets the raster
        near = ((cells.mean[:, 0] + half[:, 0] >= xmin) & (cells.mean[:, 0] - half[:, 0] <= xmin + width * resolution)
                & (cells.mean[:, 1] + half[:, 1] >= ymin) & (cells.mean[:, 1] - half[:, 1] <= ymin + height * resolution))
        if not near.all():
            keep = np.flatnonzero(near)
            cells = CellArrays(*(getattr(cells, name)[keep] for name in _CELL_FIELDS))
            inverse, half = inverse[keep], half[keep]
    offsets = np.arange(window)
    chunk = max(1, 4_000_000 // (window * window))
    for start in range(0, len(cells), chunk):
        mean = cells.mean[start:start + chunk]
        inv = inverse[start:start + chunk]
        # (from column / row −1 at the least: what lies further left or down is not drawn)
        col0 = np.maximum(np.floor((mean[:, 0] - half[start:start + chunk, 0] - xmin) / resolution), -1).astype(int)
        row0 = np.maximum(np.floor((mean[:, 1] - half[start:start + chunk, 1] - ymin) / resolution), -1).astype(int)
        cols = col0[:, None] + offsets[None, :]                     # (C, W)
        rows = row0[:, None] + offsets[None, :]
        dx = (xmin + (cols + 0.5) * resolution) - mean[:, 0:1]       # pixel centres
        dy = (ymin + (rows + 0.5) * resolution) - mean[:, 1:2]
        d2 = (inv[:, 0, 0, None, None] * dx[:, None, :] ** 2 + 2 * inv[:, 0, 1, None, None] * dx[:, None, :] * dy[:, :, None]
              + inv[:, 1, 1, None, None] * dy[:, :, None] ** 2)       # (C, rows, cols)
        inside = d2 <= k * k
        c_idx, r_off, c_off = np.nonzero(inside)
        r = rows[c_idx, r_off]
        c = cols[c_idx, c_off]
        ok = (r >= 0) & (r < height) & (c >= 0) & (c < width)
        data[r[ok], c[ok]] = OCCUPIED
    return OccupancyGrid(data, resolution, (xmin, ymin))


# ------------------------------------------------------------------ free space from rays
RAY_CHUNK = 2_000_000      # grid-line crossings traced at once: bounds one step's memory (about 100 MB)
KEYFRAME_BATCH = 50_000    # rays gathered before they are traced


def ray_pixels(origins: np.ndarray, ends: np.ndarray, resolution: float) -> Tuple[np.ndarray, np.ndarray]:
    """Every pixel the segments ``origins`` → ``ends`` ((R, 2), m) pass through, start and
    end pixels included (a supercover), as lattice indices (i, j): pixel (i, j) covers
    [i·r, (i+1)·r) × [j·r, (j+1)·r).  Repeats are not removed."""
    parts = list(_ray_pixel_blocks(np.asarray(origins, dtype=float).reshape(-1, 2) / resolution,
                                   np.asarray(ends, dtype=float).reshape(-1, 2) / resolution))
    if not parts:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def _ray_pixel_blocks(a: np.ndarray, b: np.ndarray, block: int = RAY_CHUNK):
    """:func:`ray_pixels` of segments a → b ((R, 2) in pixel units) as blocks (i, j) of
    at most about ``block`` pixels.

    A segment enters each pixel it passes through across a grid line, so its pixels are
    its start pixel and, for each line x = i or y = j it crosses (|Δi| + |Δj| of them),
    the pixel it enters there.  No loop over rays or steps: the crossings of rays with
    similar counts are one (rays, crossings) array (rays sorted by count, so padding
    wastes little: a ray's padding repeats its last pixel), the crossing m of a ray at line
    low + 1 + m, its other coordinate c0 + slope·m."""
    yield np.floor(a[:, 0]).astype(np.int64), np.floor(a[:, 1]).astype(np.int64)
    d = b - a
    for axis in (0, 1):
        other = 1 - axis
        low = np.floor(np.minimum(a[:, axis], b[:, axis]))
        count = (np.floor(np.maximum(a[:, axis], b[:, axis])) - low).astype(np.int64)   # lines crossed
        rays = np.flatnonzero(count)
        if not len(rays):
            continue
        rays = rays[np.argsort(count[rays], kind="stable")]
        count = count[rays]
        slope = d[rays, other] / d[rays, axis]
        first = low[rays] + 1.0                                  # the first line crossed
        c0 = a[rays, other] + slope * (first - a[rays, axis])    # the other coordinate there
        entered = first - (d[rays, axis] < 0)                    # the pixel entered (backwards: the lower one)
        last = (count - 1).astype(np.float64)
        start = 0
        while start < len(rays):
            # as many rays as fit in the block at the longest one's width (they are sorted)
            stop = start + 1
            while stop < len(rays):
                width = int(count[min(len(rays), 2 * stop - start) - 1])
                if (min(len(rays), 2 * stop - start) - start) * width > block:
                    break
                stop = min(len(rays), 2 * stop - start)
            m = np.minimum(np.arange(int(count[stop - 1]), dtype=np.float64)[None, :], last[start:stop, None])
            along = (entered[start:stop, None] + m).astype(np.int64).ravel()   # (past its count: its last again)
            across = np.floor(c0[start:stop, None] + slope[start:stop, None] * m).astype(np.int64).ravel()
            yield (along, across) if axis == 0 else (across, along)
            start = stop


class FreeSpace:
    """The free space a map's laser rays saw, on a fixed lattice of ``resolution`` m pixels
    (pixel (i, j) covers [i·r, (i+1)·r) × [j·r, (j+1)·r) of the map frame): a pixel is
    *free* when a ray from the laser to its point crossed it, *hit* when a ray ended in it.

    Two ways in: :meth:`update` with a map's keyframes (SLAM: their poses change after
    loop closures, and the layer is rebuilt when any moved by more than ``tolerance``;
    new keyframes are only added), or :meth:`add` with one scan whose pose never changes
    (known poses).  Memory: two bytes a pixel over the rays' extent (at most
    ``max_pixels``; rays beyond are clipped and counted in :attr:`clipped`).  Thread-safe
    (its own lock): the node's /map thread and a save may use it at once.
    """

    def __init__(self, resolution: float = 0.05, max_pixels: int = 50_000_000, margin: float = 10.0,
                 tolerance: Optional[Tuple[float, float]] = None, max_rays: int = 1_000_000):
        """``margin``: m the layer grows by beyond the rays when they leave it (fewer copies);
        ``tolerance``: (m, rad) a keyframe may move before the layer is rebuilt - default
        half a pixel, and the turn that moves a point 10 m away by half a pixel;
        ``max_rays``: a rebuild traces at most about this many rays (every k-th keyframe
        beyond: its cost stays bounded, about 2 s a million rays here)."""
        self.resolution = float(resolution)
        self.max_pixels = int(max_pixels)
        self.max_rays = int(max_rays)
        self.margin = int(math.ceil(margin / resolution))
        self.tolerance = tolerance or (0.5 * resolution, 0.5 * resolution / 10.0)
        self._lock = threading.Lock()
        self._origin = (0, 0)                        # lattice index of the layer's pixel [0, 0]
        self._free = np.zeros((0, 0), dtype=bool)    # (rows j, columns i)
        self._hit = np.zeros((0, 0), dtype=bool)
        self._poses = np.zeros((0, 3))               # the keyframe poses traced (update)
        self._pending: list = []                     # scans added, traced in batches (add)
        self._pending_rays = 0
        self.rebuilds = 0
        self.rays = 0                                # rays traced since the last rebuild
        self.clipped = 0                             # rays that left the layer's pixel budget
        self.last_update_seconds = 0.0

    # ------------------------------------------------------------------ in
    def update(self, poses: np.ndarray, points: Sequence[np.ndarray]) -> bool:
        """Bring the layer up to a map's keyframes: ``poses`` (K, 3) the laser poses in the
        map frame, ``points[k]`` (M_k, 2) keyframe k's points in its own frame.  Rebuilt
        (returns True) when a keyframe traced before moved beyond ``tolerance`` or there
        are fewer keyframes than before (a new map); else only the new ones are traced."""
        from . import se2

        started = time.perf_counter()
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        with self._lock:
            done = len(self._poses)
            rebuild = done > len(poses)
            if done and not rebuild:
                old, new = self._poses, poses[:done]
                rebuild = bool((se2.distance(old, new) > self.tolerance[0]).any() or
                               (se2.angle_difference(old, new) > self.tolerance[1]).any())
            if rebuild:
                self._clear()
                self.rebuilds += 1
                done = 0
            count = min(len(poses), len(points))
            stride = 1
            if done == 0:       # a (re)build: every k-th keyframe when they hold too many rays
                rays = sum(len(points[k]) for k in range(count))
                stride = max(1, int(math.ceil(rays / max(1, self.max_rays))))
            origins, ends, gathered = [], [], 0
            for k in range(done, count, stride):
                local = np.asarray(points[k], dtype=float).reshape(-1, 2)
                if not len(local):
                    continue
                ends.append(se2.transform_points(poses[k], local))
                origins.append(np.repeat(poses[k:k + 1, :2], len(local), axis=0))
                gathered += len(local)
                if gathered >= KEYFRAME_BATCH:
                    self._trace(np.vstack(origins), np.vstack(ends))
                    origins, ends, gathered = [], [], 0
            if origins:
                self._trace(np.vstack(origins), np.vstack(ends))
            self._poses = poses.copy()
            if rebuild or len(poses) > done:
                self.last_update_seconds = time.perf_counter() - started
        return rebuild

    def add(self, pose: Sequence[float], points: np.ndarray) -> None:
        """One scan's rays: ``pose`` (3,) the laser in the map frame, ``points`` (N, 2) in
        the laser frame.  For poses that never change (known poses).  Traced in batches
        (of about KEYFRAME_BATCH rays, or when the layer is read): cheaper per ray, and the
        caller (the mapper's thread) mostly just hands them over."""
        local = np.array(points, dtype=float).reshape(-1, 2)
        if not len(local):
            return
        with self._lock:
            self._pending.append((np.array(pose, dtype=float).reshape(3), local))
            self._pending_rays += len(local)
            if self._pending_rays >= KEYFRAME_BATCH:
                self._flush()

    def clear(self) -> None:
        """Forget every ray (a new map)."""
        with self._lock:
            self._clear()
            self._poses = np.zeros((0, 3))
            self._pending, self._pending_rays = [], 0

    # ------------------------------------------------------------------ out
    def sample(self, origin: Tuple[float, float], width: int, height: int,
               resolution: Optional[float] = None) -> Tuple[np.ndarray, np.ndarray]:
        """(free, hit): (height, width) bool on a raster whose lower-left corner is
        ``origin`` (m) with ``resolution`` m pixels (default the layer's).  A raster pixel
        is free / hit when a layer pixel inside it is (coarser rasters), or when the layer
        pixel under its centre is (finer ones)."""
        resolution = self.resolution if resolution is None else float(resolution)
        free = np.zeros((height, width), dtype=bool)
        hit = np.zeros((height, width), dtype=bool)
        with self._lock:
            self._flush()
            if not self._free.size or not width or not height:
                return free, hit
            i0, j0 = self._origin
            r = self.resolution
            if abs(resolution - r) <= 1e-9 * r:      # the same pixels, shifted: a slice
                shift_c = int(math.floor(i0 + 0.5 - origin[0] / r))     # raster column of layer column 0
                shift_r = int(math.floor(j0 + 0.5 - origin[1] / r))
                rows, cols = self._free.shape
                c0, c1 = max(0, shift_c), min(width, shift_c + cols)
                r0, r1 = max(0, shift_r), min(height, shift_r + rows)
                if c1 > c0 and r1 > r0:
                    free[r0:r1, c0:c1] = self._free[r0 - shift_r:r1 - shift_r, c0 - shift_c:c1 - shift_c]
                    hit[r0:r1, c0:c1] = self._hit[r0 - shift_r:r1 - shift_r, c0 - shift_c:c1 - shift_c]
            elif resolution > r:    # every layer pixel into the raster pixel its centre lies in
                cols = np.floor(((i0 + np.arange(self._free.shape[1]) + 0.5) * r - origin[0]) / resolution)
                rows = np.floor(((j0 + np.arange(self._free.shape[0]) + 0.5) * r - origin[1]) / resolution)
                cols, rows = cols.astype(np.int64), rows.astype(np.int64)
                keep_c = np.flatnonzero((cols >= 0) & (cols < width))
                keep_r = np.flatnonzero((rows >= 0) & (rows < height))
                if not len(keep_c) or not len(keep_r):
                    return free, hit
                for layer, out in ((self._free, free), (self._hit, hit)):
                    sub = layer[keep_r[0]:keep_r[-1] + 1, keep_c[0]:keep_c[-1] + 1]
                    jj, ii = np.nonzero(sub)
                    out[rows[keep_r[0] + jj], cols[keep_c[0] + ii]] = True
            else:                   # the layer pixel under each raster pixel's centre
                cols = np.floor((origin[0] + (np.arange(width) + 0.5) * resolution) / r).astype(np.int64) - i0
                rows = np.floor((origin[1] + (np.arange(height) + 0.5) * resolution) / r).astype(np.int64) - j0
                keep_c = np.flatnonzero((cols >= 0) & (cols < self._free.shape[1]))
                keep_r = np.flatnonzero((rows >= 0) & (rows < self._free.shape[0]))
                if len(keep_c) and len(keep_r):
                    index = np.ix_(rows[keep_r], cols[keep_c])
                    free[np.ix_(keep_r, keep_c)] = self._free[index]
                    hit[np.ix_(keep_r, keep_c)] = self._hit[index]
        return free, hit

    @property
    def nbytes(self) -> int:
        return int(self._free.nbytes + self._hit.nbytes)

    def statistics(self) -> dict:
        with self._lock:
            return {"pixels": int(self._free.size), "free_pixels": int(self._free.sum()),
                    "hit_pixels": int(self._hit.sum()), "keyframes": len(self._poses), "rays": self.rays,
                    "pending_rays": self._pending_rays,
                    "rebuilds": self.rebuilds, "clipped_rays": self.clipped,
                    "last_update_ms": round(1000.0 * self.last_update_seconds, 1), "bytes": self.nbytes}

    # ------------------------------------------------------------------ inside (the lock held)
    def _flush(self) -> None:
        """Trace the scans :meth:`add` handed over."""
        from . import se2

        if not self._pending:
            return
        pending, self._pending, self._pending_rays = self._pending, [], 0
        origins = np.vstack([np.repeat(pose[None, :2], len(local), axis=0) for pose, local in pending])
        ends = np.vstack([se2.transform_points(pose, local) for pose, local in pending])
        self._trace(origins, ends)

    def _clear(self) -> None:
        self._free[...] = False
        self._hit[...] = False
        self.rays = 0

    def _trace(self, origins: np.ndarray, ends: np.ndarray) -> None:
        """Mark the rays origins → ends (R, 2) in the map frame (free along, hit at the end)."""
        keep = np.isfinite(origins).all(axis=1) & np.isfinite(ends).all(axis=1)
        origins, ends = origins[keep], ends[keep]
        if not len(origins):
            return
        a, b = origins / self.resolution, ends / self.resolution
        if not self._cover(np.floor(np.minimum(a, b).min(axis=0)).astype(np.int64),
                           np.floor(np.maximum(a, b).max(axis=0)).astype(np.int64), origins[-1]):
            return
        i0, j0 = self._origin
        rows, cols = self._free.shape
        free, hit = self._free.reshape(-1), self._hit.reshape(-1)
        for i, j in _ray_pixel_blocks(a, b):
            i, j = i - i0, j - j0
            ok = (i >= 0) & (i < cols) & (j >= 0) & (j < rows)
            free[(j * cols + i)[ok]] = True
        i = np.floor(b[:, 0]).astype(np.int64) - i0
        j = np.floor(b[:, 1]).astype(np.int64) - j0
        ok = (i >= 0) & (i < cols) & (j >= 0) & (j < rows)
        hit[(j * cols + i)[ok]] = True
        self.clipped += int((~ok).sum())
        self.rays += len(origins)

    def _cover(self, low: np.ndarray, high: np.ndarray, latest: np.ndarray) -> bool:
        """Grow the layer to hold lattice pixels ``low`` .. ``high`` (inclusive), with the
        margin, within ``max_pixels`` (else a square of that many around ``latest``, m, the
        newest ray's origin).  False when nothing of it can be held."""
        i0, j0 = self._origin
        rows, cols = self._free.shape
        if self._free.size and low[0] >= i0 and low[1] >= j0 and high[0] < i0 + cols and high[1] < j0 + rows:
            return True
        want_low, want_high = low - self.margin, high + self.margin
        if self._free.size:
            want_low = np.minimum(want_low, (i0, j0))
            want_high = np.maximum(want_high, (i0 + cols - 1, j0 + rows - 1))
        size = want_high - want_low + 1
        if size[0] * size[1] > self.max_pixels:
            want_low, want_high = low - self.margin, high + self.margin
            size = want_high - want_low + 1
            if size[0] * size[1] > self.max_pixels:
                side = int(math.floor(math.sqrt(self.max_pixels)))
                centre = np.floor(np.asarray(latest, dtype=float) / self.resolution).astype(np.int64)
                want_low = np.maximum(want_low, centre - side // 2)
                want_high = np.minimum(want_high, want_low + side - 1)
                size = want_high - want_low + 1
        if (size <= 0).any():
            return False
        free = np.zeros((int(size[1]), int(size[0])), dtype=bool)
        hit = np.zeros_like(free)
        if self._free.size:     # the old layer's overlap, copied into the new one
            a_low = np.maximum(want_low, (i0, j0))
            a_high = np.minimum(want_high, (i0 + cols - 1, j0 + rows - 1))
            if (a_high >= a_low).all():
                dst = np.s_[a_low[1] - want_low[1]:a_high[1] - want_low[1] + 1,
                            a_low[0] - want_low[0]:a_high[0] - want_low[0] + 1]
                src = np.s_[a_low[1] - j0:a_high[1] - j0 + 1, a_low[0] - i0:a_high[0] - i0 + 1]
                free[dst] = self._free[src]
                hit[dst] = self._hit[src]
        self._free, self._hit = free, hit
        self._origin = (int(want_low[0]), int(want_low[1]))
        return True


def render_map(cells: CellArrays, resolution: float = 0.05, k: float = 3.0,
               bounds: Optional[Tuple[float, float, float, float]] = None,
               free_space: Optional[FreeSpace] = None) -> OccupancyGrid:
    """The map as an occupancy grid: occupied (100) inside the cells' k·σ ellipses
    (:func:`render_occupancy`) and where a ray of ``free_space`` ended, free (0) where one
    crossed, unknown (−1) elsewhere."""
    if bounds is None:
        bounds = map_bounds(cells, k, margin=resolution) or (0.0, 0.0, resolution, resolution)
    grid = render_occupancy(cells, resolution, k, bounds)
    if free_space is not None:
        free, hit = free_space.sample(grid.origin, grid.width, grid.height, resolution)
        data = grid.data
        data[free & (data == UNKNOWN)] = FREE
        data[hit] = OCCUPIED
    return grid


def write_map_server(grid: OccupancyGrid, yaml_path: str) -> str:
    """Write ``grid`` as a map_server map: ``<name>.pgm`` (P5; occupied 0 black, free
    254, unknown 205) and ``<name>.yaml``; both atomically.  Returns the PGM path."""
    base = os.path.splitext(yaml_path)[0]
    pgm_path = base + ".pgm"
    image = np.full(grid.data.shape, 205, dtype=np.uint8)
    image[grid.data == FREE] = 254
    image[grid.data == OCCUPIED] = 0
    image = image[::-1]  # image rows run top-down
    with checked_write(pgm_path, "wb") as stream:
        stream.write("P5\n# ndt2d_mapping occupancy export\n{} {}\n255\n".format(grid.width, grid.height).encode())
        stream.write(image.tobytes())
    with checked_write(yaml_path) as stream:
        stream.write("image: {}\nresolution: {}\norigin: [{}, {}, 0.0]\nnegate: 0\noccupied_thresh: 0.65\n"
                     "free_thresh: 0.196\n".format(os.path.basename(pgm_path), grid.resolution,
                                                   grid.origin[0], grid.origin[1]))
    return pgm_path
