"""Raster views of an NDT map: an occupancy grid (for /map, map_saver and navigation)
and the map_server PGM + YAML export.

A pixel is occupied (100) when its centre lies inside some cell's k·σ ellipse, the
same ellipses the map window draws; every other pixel is unknown (−1): an NDT map
models surfaces, not free space.  (costmap_2d's static layer treats unknown as free
unless ``track_unknown_space`` is set.)
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Optional, Tuple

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
