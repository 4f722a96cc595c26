"""Unit tests of ndt2d_mapping.occupancy: rasterised k·σ ellipses against the ellipse
area and the Mahalanobis distance, and the map_server export read back by the
project's own map_image reader.  No ROS master needed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ndt2d_mapping.ndt import CellArrays, NDTGrid
from ndt2d_mapping.occupancy import OCCUPIED, UNKNOWN, map_bounds, render_occupancy, write_map_server
from ndt2d_mapping.sim.map_image import read_map_yaml

RES = 0.05


def cells_of(means, sigmas, betas) -> CellArrays:
    """CellArrays built by hand: covariance R(β) diag(σ_a², σ_c²) R(β)ᵀ written out here."""
    means, sigmas, betas = np.asarray(means, float), np.asarray(sigmas, float), np.asarray(betas, float)
    covariances = []
    for (sa, sc), b in zip(sigmas, betas):
        r = np.array([[math.cos(b), -math.sin(b)], [math.sin(b), math.cos(b)]])
        covariances.append(r @ np.diag([sa * sa, sc * sc]) @ r.T)
    count = len(means)
    index = np.floor(means / 0.5).astype(np.int64)
    return CellArrays(index, np.full(count, 50), means, sigmas, betas, np.array(covariances), np.arange(count))


def pixel_centres(grid):
    rows, cols = np.indices(grid.data.shape)
    return grid.origin[0] + (cols + 0.5) * grid.resolution, grid.origin[1] + (rows + 0.5) * grid.resolution


def mahalanobis(x, y, mean, covariance):
    inv = np.linalg.inv(covariance)
    dx, dy = x - mean[0], y - mean[1]
    return np.sqrt(inv[0, 0] * dx * dx + 2 * inv[0, 1] * dx * dy + inv[1, 1] * dy * dy)


@pytest.mark.parametrize("k", [2.0, 3.0])
def test_isotropic_cell_pixel_count_is_disc_area(k):
    sigma = 0.3
    mean = np.array([1.23, -0.41])
    cells = cells_of([mean], [[sigma, sigma]], [0.0])
    grid = render_occupancy(cells, RES, k)
    occupied = int((grid.data == OCCUPIED).sum())
    # π (kσ)² / res²: k = 3 → π·0.9² / 0.0025 = 1017.9 pixels; k = 2 → π·0.6² / 0.0025 = 452.4.
    expected = math.pi * (k * sigma) ** 2 / RES ** 2
    assert occupied == pytest.approx(expected, rel=0.03)
    # Exactly the pixels whose centre is within kσ of μ.
    x, y = pixel_centres(grid)
    assert occupied == int((np.hypot(x - mean[0], y - mean[1]) <= k * sigma).sum())
    assert set(np.unique(grid.data).tolist()) == {UNKNOWN, OCCUPIED}


def test_rotated_elongated_cell_pixels_lie_inside_the_ellipse():
    k, along, across, beta = 3.0, 0.3, 0.08, 0.6
    mean = np.array([-2.17, 3.04])
    cells = cells_of([mean], [[along, across]], [beta])
    grid = render_occupancy(cells, RES, k)
    occupied = grid.data == OCCUPIED
    x, y = pixel_centres(grid)
    d = mahalanobis(x, y, mean, cells.covariance[0])
    # Every occupied pixel's centre lies inside the k·σ ellipse ...
    assert d[occupied].max() <= k + 1e-9
    # ... and every pixel centre clearly inside it is occupied (no holes, nothing cut off).
    assert occupied[d <= k - 1e-9].all()
    # Area: π a b with a = 3·0.3 = 0.9 m, b = 3·0.08 = 0.24 m → π·0.216 / 0.0025 = 271.4 pixels.
    assert occupied.sum() == pytest.approx(math.pi * 0.9 * 0.24 / RES ** 2, rel=0.03)
    # The grid covers the ellipse (its bounding box: k·√C_xx, k·√C_yy around μ) plus a pixel.
    half_x = k * math.sqrt(along ** 2 * math.cos(beta) ** 2 + across ** 2 * math.sin(beta) ** 2)
    assert grid.origin[0] == pytest.approx(mean[0] - half_x - RES, abs=1e-12)
    assert grid.width * RES >= 2 * half_x + 2 * RES - 1e-9


def test_several_cells_each_rendered_where_it_is():
    k = 3.0
    means = [[0.3, 0.2], [4.1, -1.7], [-2.6, 5.2]]
    sigmas = [[0.1, 0.02], [0.25, 0.25], [0.05, 0.01]]   # very different sizes (one render window)
    betas = [1.2, 0.0, -0.4]
    cells = cells_of(means, sigmas, betas)
    grid = render_occupancy(cells, RES, k)
    occupied = grid.data == OCCUPIED
    x, y = pixel_centres(grid)
    distances = np.stack([mahalanobis(x, y, np.array(m), c) for m, c in zip(means, cells.covariance)])
    inside = distances.min(axis=0) <= k
    ambiguous = np.abs(distances.min(axis=0) - k) < 1e-9
    assert np.array_equal(occupied[~ambiguous], inside[~ambiguous])
    for m in means:   # each centre pixel is occupied
        col = int((m[0] - grid.origin[0]) / RES)
        row = int((m[1] - grid.origin[1]) / RES)
        assert occupied[row, col]


def test_map_bounds_and_empty_map():
    cells = cells_of([[1.0, 2.0]], [[0.1, 0.1]], [0.0])
    # μ ± 3·0.1, plus the margin 0.5: (1 − 0.8, 2 − 0.8, 1 + 0.8, 2 + 0.8).
    assert map_bounds(cells, 3.0, margin=0.5) == pytest.approx((0.2, 1.2, 1.8, 2.8), abs=1e-12)
    empty = NDTGrid().parameters()
    assert map_bounds(empty) is None
    grid = render_occupancy(empty, RES)
    assert (grid.data == UNKNOWN).all()


def test_write_map_server_read_back(tmp_path):
    cells = cells_of([[0.3, 0.2], [2.4, -1.1]], [[0.2, 0.05], [0.1, 0.1]], [0.7, 0.0])
    grid = render_occupancy(cells, RES, 3.0)
    yaml_path = str(tmp_path / "export.yaml")
    pgm_path = write_map_server(grid, yaml_path)
    assert pgm_path == str(tmp_path / "export.pgm")
    image = read_map_yaml(yaml_path)
    # map_image rows run top-down; the OccupancyGrid's row 0 is at the origin (bottom).
    assert image.occupied.shape == grid.data.shape
    assert np.array_equal(image.occupied, (grid.data == OCCUPIED)[::-1])
    assert image.occupied.sum() > 0
    assert image.resolution == RES
    assert image.origin == (grid.origin[0], grid.origin[1], 0.0)
    # P5 header and one byte per pixel: occupied 0, unknown 205.
    raw = open(pgm_path, "rb").read()
    header = "P5\n# ndt2d_mapping occupancy export\n{} {}\n255\n".format(grid.width, grid.height).encode()
    assert raw.startswith(header)
    pixels = np.frombuffer(raw[len(header):], dtype=np.uint8)
    assert len(pixels) == grid.width * grid.height
    assert set(np.unique(pixels).tolist()) == {0, 205}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export.pgm", "export.yaml"]
