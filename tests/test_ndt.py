"""Unit tests of ndt2d_mapping.ndt: cell statistics of every variant against independent
numpy computations, binning, the line fits, NDTGrid against the plain-Python
ReferenceGrid, and configuration errors.  No ROS master needed."""
from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest

from ndt2d_mapping.errors import ConfigError
from ndt2d_mapping.ndt import NDTConfig as _NDTConfig
from ndt2d_mapping.ndt import NDTGrid, ReferenceGrid


def NDTConfig(**values) -> _NDTConfig:
    """The cell configuration with one Gaussian per cell (the model these tests compare
    against the thesis's reference; mixed cells are tested in test_mixed_cells)."""
    values.setdefault("split_mixed_cells", False)
    return _NDTConfig(**values)

VALID_PAIRS = [("exact", "pca"), ("exact", "least_squares"),
               ("thesis", "pca"), ("thesis", "least_squares"), ("thesis", "extreme_points"),
               ("window", "pca"), ("window", "least_squares"), ("window", "extreme_points")]


# ---------------------------------------------------------------- independent helpers
def group_by_cell(points, size=0.5):
    """{(ix, iy): (m, 2) array} with ix = floor(x / size), one point at a time."""
    groups = defaultdict(list)
    for x, y in points:
        groups[(math.floor(x / size), math.floor(y / size))].append((x, y))
    return {k: np.array(v) for k, v in groups.items()}


def line_angle_error_deg(beta, target_deg):
    """Smallest difference in degrees between the line at β (rad) and the line at target
    (lines: modulo 180°)."""
    return abs((math.degrees(beta) - target_deg + 90.0) % 180.0 - 90.0)


def fit(points, line_fit):
    """μ, β and σ (along, across β) of one batch, written out independently of ndt.py."""
    points = np.asarray(points, dtype=float)
    mean = points.mean(axis=0)
    x, y = points[:, 0], points[:, 1]
    if line_fit == "pca":
        values, vectors = np.linalg.eigh(np.cov(points.T))
        major = vectors[:, np.argmax(values)]
        beta = math.atan(major[1] / major[0])
    elif line_fit == "least_squares":
        beta = math.atan(np.polyfit(x, y, 1)[0])
    else:
        low, high = np.argmin(x), np.argmax(x)
        beta = math.atan((y[high] - y[low]) / (x[high] - x[low]))
    dx, dy = x - mean[0], y - mean[1]
    c, s = math.cos(beta), math.sin(beta)
    along = c * dx + s * dy        # the points rotated by −β
    across = -s * dx + c * dy
    return mean, np.array([np.std(along, ddof=1), np.std(across, ddof=1)]), beta


def params_by_index(grid):
    cells = grid.parameters()
    return {tuple(int(v) for v in ix): i for i, ix in enumerate(cells.index)}, cells


# ---------------------------------------------------------------- exact statistics
def test_exact_cells_equal_numpy_mean_and_covariance_over_batches():
    rng = np.random.default_rng(11)
    grid = NDTGrid(NDTConfig(min_points=5))
    batches = [rng.uniform(-1.5, 1.0, (400, 2)) for _ in range(3)]
    batches.append(rng.normal([-0.6, 0.3], 0.1, (150, 2)))   # a denser cluster
    for batch in batches:
        assert grid.add_points(batch) == len(batch)
    everything = np.vstack(batches)
    groups = group_by_cell(everything)
    lookup, cells = params_by_index(grid)
    assert set(lookup) == {k for k, v in groups.items() if len(v) >= 5}
    assert any(k[0] < 0 and k[1] < 0 for k in lookup)      # negative cells are covered
    for key, pts in groups.items():
        if len(pts) < 5:
            continue
        i = lookup[key]
        assert cells.n[i] == len(pts)
        np.testing.assert_allclose(cells.mean[i], np.mean(pts, axis=0), atol=1e-12, rtol=0)
        cov = np.cov(pts.T)
        values, vectors = np.linalg.eigh(cov)
        assert values.min() > 0.01 ** 2          # the floor does not interfere
        np.testing.assert_allclose(cells.covariance[i], cov, atol=1e-12, rtol=0)
        np.testing.assert_allclose(cells.sigma[i], np.sqrt(values[::-1]), atol=1e-10, rtol=0)
        major = vectors[:, 1]
        assert line_angle_error_deg(cells.beta[i], math.degrees(math.atan(major[1] / major[0]))) < 1e-6
        assert -math.pi / 2 < cells.beta[i] <= math.pi / 2
    assert grid.points_seen == len(everything)


@pytest.mark.parametrize("point, cell", [
    ((0.5, 0.1), (1, 0)),           # x = 0.5 is the lower edge of cell 1
    ((-0.5, 0.1), (-1, 0)),         # x = −0.5 is the lower edge of cell −1
    ((-1e-12, 0.1), (-1, 0)),       # just below 0 is cell −1, not 0
    ((0.0, 0.0), (0, 0)),
    ((0.2, -0.5), (0, -1)),
    ((0.49999999, 1.0), (0, 2)),
    ((-3.25, -1e-9), (-7, -1)),     # floor(−6.5) = −7, floor(−2e−9) = −1
])
def test_points_on_cell_boundaries(point, cell):
    for update, fit_name in (("exact", "pca"), ("thesis", "pca")):
        grid = NDTGrid(NDTConfig(cell_update=update, line_fit=fit_name, min_points=2))
        grid.add_points(np.array([point, point]))
        assert grid.cell_indices().tolist() == [list(cell)]
        grid.update()
        cells = grid.parameters()
        assert cells.index.tolist() == [list(cell)]
        np.testing.assert_allclose(cells.mean[0], point, atol=1e-12)


def test_no_cell_without_a_point_and_cell_count():
    rng = np.random.default_rng(5)
    grid = NDTGrid()
    points = np.vstack([rng.uniform(-3, 3, (300, 2)), rng.normal([4.1, -2.2], 0.05, (50, 2))])
    grid.add_points(points[:100])
    grid.add_points(points[100:])
    distinct = {(math.floor(x / 0.5), math.floor(y / 0.5)) for x, y in points}
    assert len(grid) == len(distinct)
    assert {tuple(v) for v in grid.cell_indices().tolist()} == distinct
    # A cell that no point fell in does not exist.
    empty = next((ix, iy) for ix in range(-20, 20) for iy in range(-20, 20) if (ix, iy) not in distinct)
    assert grid.cell(*empty) is None
    assert grid.slot_of(*empty) is None
    assert NDTGrid().cell_indices().shape == (0, 2)
    assert len(NDTGrid()) == 0


# ---------------------------------------------------------------- line fits
def vertical_wall(rng, n=2000):
    # x = 0.25 m + 2 cm noise, y spread over the whole 0.5 m cell.
    return np.column_stack([np.clip(0.25 + rng.normal(0, 0.02, n), 0.01, 0.49), rng.uniform(0.0, 0.5, n)])


@pytest.mark.parametrize("update", ["exact", "thesis"])
def test_vertical_wall_pca_is_right_least_squares_is_not(update):
    rng = np.random.default_rng(21)
    points = vertical_wall(rng)
    betas = {}
    for line_fit in ("pca", "least_squares"):
        grid = NDTGrid(NDTConfig(cell_update=update, line_fit=line_fit))
        grid.add_points(points)
        grid.update()
        cells = grid.parameters()
        assert len(cells) == 1
        betas[line_fit] = float(cells.beta[0])
    assert line_angle_error_deg(betas["pca"], 90.0) <= 1.0
    # y regressed on x: slope = cov(x, y) / var(x), which says nothing about the wall.
    slope = np.polyfit(points[:, 0], points[:, 1], 1)[0]
    assert betas["least_squares"] == pytest.approx(math.atan(slope), abs=1e-9)
    assert line_angle_error_deg(betas["least_squares"], 90.0) > 30.0


def test_exactly_vertical_points_least_squares_reports_vertical():
    # All x equal: XᵀX is singular, the documented answer is β = 90°.
    points = np.column_stack([np.full(6, 0.3), np.linspace(0.05, 0.45, 6)])
    for update in ("exact", "thesis"):
        grid = NDTGrid(NDTConfig(cell_update=update, line_fit="least_squares"))
        grid.add_points(points)
        grid.update()
        assert line_angle_error_deg(grid.parameters().beta[0], 90.0) < 1e-9


@pytest.mark.parametrize("update, line_fit", VALID_PAIRS)
def test_horizontal_wall_gives_beta_zero(update, line_fit):
    rng = np.random.default_rng(8)
    n = 200
    points = np.column_stack([rng.uniform(0.0, 0.5, n), 0.25 + rng.normal(0, 0.003, n)])
    grid = NDTGrid(NDTConfig(cell_update=update, line_fit=line_fit))
    grid.add_points(points)
    grid.update()
    cells = grid.parameters()
    assert len(cells) == 1
    assert abs(math.degrees(cells.beta[0])) < 2.0
    # σ along ≈ the spread of x; σ across, the 3 mm noise, is below the 1 cm floor.
    assert cells.sigma[0, 0] == pytest.approx(np.std(points[:, 0], ddof=1), rel=0.01)
    assert np.std(points[:, 1], ddof=1) < 0.005
    assert cells.sigma[0, 1] == 0.01


# ---------------------------------------------------------------- thesis and window modes
THESIS_BATCH_1 = np.array([[0.1, 0.1], [0.2, 0.25], [0.35, 0.3]])
THESIS_BATCH_2 = np.array([[0.1, 0.4], [0.3, 0.2], [0.4, 0.15]])


@pytest.mark.parametrize("line_fit", ["pca", "least_squares", "extreme_points"])
def test_thesis_mode_hand_example(line_fit):
    # A floor far below every σ of the example (≥ 0.02 m), so that it does not interfere.
    grid = NDTGrid(NDTConfig(cell_update="thesis", line_fit=line_fit, min_points=3, min_stddev=1e-6))
    grid.add_points(THESIS_BATCH_1)
    assert grid.update() == 1
    mean1, sigma1, beta1 = fit(THESIS_BATCH_1, line_fit)
    first = grid.parameters()
    np.testing.assert_allclose(first.sigma[0], sigma1, atol=1e-12)      # the first time: σ as is
    assert first.beta[0] == pytest.approx(beta1, abs=1e-12)
    grid.add_points(THESIS_BATCH_2)
    assert grid.update() == 1
    mean2, sigma2, beta2 = fit(THESIS_BATCH_2, line_fit)
    assert min(sigma1.min(), sigma2.min()) > 1e-3
    cells = grid.parameters()
    # μ from the second batch only: ((0.1 + 0.3 + 0.4) / 3, (0.4 + 0.2 + 0.15) / 3) = (0.2667, 0.25).
    np.testing.assert_allclose(cells.mean[0], [0.8 / 3, 0.25], atol=1e-12)
    np.testing.assert_allclose(cells.mean[0], mean2, atol=1e-12)
    assert cells.beta[0] == pytest.approx(beta2, abs=1e-12)
    np.testing.assert_allclose(cells.sigma[0], (sigma1 + sigma2) / 2.0, atol=1e-12)
    assert cells.n[0] == 6
    # The fitted points were deleted: nothing pending.
    assert grid.cell(0, 0).points == []


def test_window_mode_is_mean_of_last_fits():
    rng = np.random.default_rng(4)
    window = 5
    grid = NDTGrid(NDTConfig(cell_update="window", line_fit="pca", window_size=window, min_points=4))
    origin = np.array([-0.5, 1.0])   # cell (−1, 2): negative x
    fits = []
    for batch_number in range(7):
        t = rng.uniform(-0.15, 0.15, 6)
        batch = origin + 0.25 + np.column_stack([t * math.cos(0.4), t * math.sin(0.4)]) + rng.normal(0, 0.02, (6, 2))
        grid.add_points(batch)
        assert grid.update() == 1
        fits.append(fit(batch, "pca"))
        last = fits[-window:]
        cells = grid.parameters()
        assert cells.index.tolist() == [[-1, 2]]
        np.testing.assert_allclose(cells.mean[0], np.mean([f[0] for f in last], axis=0), atol=1e-12)
        np.testing.assert_allclose(cells.sigma[0], np.maximum(np.mean([f[1] for f in last], axis=0), 0.01), atol=1e-12)
        assert cells.beta[0] == pytest.approx(np.mean([f[2] for f in last]), abs=1e-12)
    assert len(fits) == 7 and grid.cell(-1, 2).fits == 7


def test_extreme_points_tiny_example():
    # Smallest x: (0.1, 0.1); largest x: (0.4, 0.2).  β = atan((0.2 − 0.1) / (0.4 − 0.1)) = atan(1/3) = 18.435°.
    points = np.array([[0.1, 0.1], [0.2, 0.4], [0.4, 0.2], [0.3, 0.3]])
    for grid in (NDTGrid(NDTConfig(cell_update="thesis", line_fit="extreme_points", min_points=2)),):
        grid.add_points(points)
        grid.update()
        cells = grid.parameters()
        assert math.degrees(cells.beta[0]) == pytest.approx(18.43494882, abs=1e-6)
        # μ = ((0.1 + 0.2 + 0.4 + 0.3) / 4, (0.1 + 0.4 + 0.2 + 0.3) / 4) = (0.25, 0.25).
        np.testing.assert_allclose(cells.mean[0], [0.25, 0.25], atol=1e-12)
        _, sigma, _ = fit(points, "extreme_points")
        np.testing.assert_allclose(cells.sigma[0], sigma, atol=1e-12)
    reference = ReferenceGrid(NDTConfig(cell_update="thesis", line_fit="extreme_points", min_points=2))
    reference.add_scan(points)
    assert math.degrees(reference.cells[(0, 0)].beta) == pytest.approx(18.43494882, abs=1e-6)
    # Equal smallest and largest x (all points on x = 0.2): a vertical line, β = 90°.
    vertical = np.array([[0.2, 0.1], [0.2, 0.3], [0.2, 0.45]])
    grid = NDTGrid(NDTConfig(cell_update="window", line_fit="extreme_points", min_points=2))
    grid.add_points(vertical)
    grid.update()
    assert math.degrees(grid.parameters().beta[0]) == pytest.approx(90.0, abs=1e-9)


# ---------------------------------------------------------------- NDTGrid == ReferenceGrid
def wall_scans(rng, scans=6):
    """Points along four wall segments (well separated, directions away from ±90°), noisy."""
    segments = [((-2.1, -1.3), 0.3), ((1.2, 2.3), -0.7), ((3.4, -0.9), 1.2), ((-0.6, 3.7), 0.0)]
    out = []
    for _ in range(scans):
        parts = []
        for (cx, cy), angle in segments:
            t = rng.uniform(-0.8, 0.8, 30)
            noise = rng.normal(0, 0.02, 30)
            parts.append(np.column_stack([cx + t * math.cos(angle) - noise * math.sin(angle),
                                          cy + t * math.sin(angle) + noise * math.cos(angle)]))
        out.append(rng.permutation(np.vstack(parts)))
    return out


@pytest.mark.parametrize("update, line_fit", VALID_PAIRS)
@pytest.mark.parametrize("min_points", [2, 5])
def test_ndtgrid_equals_reference_grid(update, line_fit, min_points):
    rng = np.random.default_rng(100 * VALID_PAIRS.index((update, line_fit)) + min_points)
    config = NDTConfig(cell_update=update, line_fit=line_fit, min_points=min_points, window_size=3)
    grid, reference = NDTGrid(config), ReferenceGrid(config)
    for scan in wall_scans(rng):
        grid.add_points(scan)
        grid.update()
        reference.add_scan(scan)
        lookup, cells = params_by_index(grid)
        drawn = {k for k, c in reference.cells.items() if c.parametrised}
        assert set(lookup) == drawn
        assert len(grid) == len(reference.cells)
        for key in drawn:
            ref, i = reference.cells[key], lookup[key]
            assert cells.n[i] == ref.n_seen
            np.testing.assert_allclose(cells.mean[i], ref.mean, atol=1e-10, rtol=0)
            # NDTGrid takes σ from sums, the reference from centred points: for a batch of
            # nearly collinear points σ_across = √(variance ≈ 1e−17) magnifies the rounding
            # to ~1e−9 m, which the thesis's σ averaging then carries above the floor.
            np.testing.assert_allclose(cells.sigma[i], np.maximum(ref.sigma, config.min_stddev), atol=1e-7, rtol=0)
            assert cells.beta[i] == pytest.approx(ref.beta, abs=1e-8)
            np.testing.assert_allclose(cells.covariance[i], ref.covariance(), atol=1e-8, rtol=0)
        for key, ref in reference.cells.items():
            view = grid.cell(*key)
            assert view.n_seen == ref.n_seen
            assert len(view.points) == len(ref.points)


def test_ndtgrid_bins_like_reference_grid_for_other_cell_sizes():
    # 0.3 / 0.1 = 2.9999999999999996 in floating point (cell 2), but 0.3 · (1 / 0.1) =
    # 3.0000000000000004 (cell 3): both grids must use floor(p / cell_size).
    xs = np.round(np.arange(-1.0, 1.0, 0.1), 10)
    points = np.column_stack([xs, xs[::-1]])
    for size in (0.1, 0.3, 0.7):
        config = NDTConfig(cell_size=size, min_points=2)
        grid, reference = NDTGrid(config), ReferenceGrid(config)
        grid.add_points(points)
        reference.add_scan(points)
        expected = {(math.floor(x / size), math.floor(y / size)) for x, y in points}
        assert {tuple(v) for v in grid.cell_indices().tolist()} == expected == set(reference.cells)


# ---------------------------------------------------------------- min_points, floor, refusals
@pytest.mark.parametrize("update", ["exact", "thesis", "window"])
def test_min_points_honoured(update):
    grid = NDTGrid(NDTConfig(cell_update=update, min_points=5))
    first = np.array([[0.1, 0.1], [0.2, 0.15], [0.3, 0.22], [0.4, 0.31]])
    grid.add_points(first)
    grid.update()
    assert len(grid) == 1 and len(grid.parameters()) == 0       # created, not drawn
    assert grid.cell(0, 0).parametrised is False
    fifth = np.array([[0.45, 0.4]])
    grid.add_points(fifth)
    grid.update()
    cells = grid.parameters()
    assert len(cells) == 1
    # μ of the five points: x (0.1 + 0.2 + 0.3 + 0.4 + 0.45) / 5 = 0.29, y (0.1 + 0.15 + 0.22 + 0.31 + 0.4) / 5 = 0.236.
    np.testing.assert_allclose(cells.mean[0], [0.29, 0.236], atol=1e-12)
    if update != "exact":
        # Three more points are fewer than min_points since the last fit: no refit.
        grid.add_points(np.array([[0.05, 0.45], [0.06, 0.46], [0.07, 0.47]]))
        assert grid.update() == 0
        np.testing.assert_allclose(grid.parameters().mean[0], [0.29, 0.236], atol=1e-12)
        assert len(grid.cell(0, 0).points) == 3


@pytest.mark.parametrize("update", ["exact", "thesis", "window"])
@pytest.mark.parametrize("angle", [0.0, math.pi / 4, -1.0])
def test_covariance_floor_for_collinear_points(update, angle):
    t = np.linspace(-0.15, 0.15, 12)
    points = np.array([0.25, 0.25]) + np.column_stack([t * math.cos(angle), t * math.sin(angle)])
    grid = NDTGrid(NDTConfig(cell_update=update, min_stddev=0.01))
    grid.add_points(points)
    grid.update()
    cells = grid.parameters()
    assert line_angle_error_deg(cells.beta[0], math.degrees(angle)) < 1e-6
    assert cells.sigma[0, 1] == 0.01
    # σ along: the spread of t, std with m − 1.
    assert cells.sigma[0, 0] == pytest.approx(np.std(t, ddof=1), abs=1e-12)
    cov = cells.covariance[0]
    # R diag(σ², 0.01²) Rᵀ, written out: invertible, det = σ_along² · 0.01².
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    expected = rotation @ np.diag([np.var(t, ddof=1), 0.01 ** 2]) @ rotation.T
    np.testing.assert_allclose(cov, expected, atol=1e-12)
    assert np.linalg.det(cov) == pytest.approx(np.var(t, ddof=1) * 1e-4, rel=1e-6)
    np.testing.assert_allclose(np.linalg.inv(cov) @ cov, np.eye(2), atol=1e-9)


def test_max_extent_and_nan_points_refused():
    grid = NDTGrid(NDTConfig(max_extent=10.0, min_points=2))
    points = np.array([[5.0, 5.0], [11.0, 0.0], [0.0, -10.5], [np.nan, 1.0], [1.0, np.inf],
                       [10.0, -10.0], [-np.inf, np.nan]])
    # Taken: (5, 5) and (10, −10) (the limit itself is allowed); refused: the other 5.
    assert grid.add_points(points) == 2
    assert grid.points_refused == 5
    assert {tuple(v) for v in grid.cell_indices().tolist()} == {(10, 10), (20, -20)}
    assert grid.add_points(np.array([[1e9, 0.0], [1.0, 1.0]])) == 1
    assert grid.points_refused == 6
    assert grid.points_seen == 3
    assert grid.add_points(np.empty((0, 2))) == 0


def test_pop_changed_reports_cells_once():
    grid = NDTGrid(NDTConfig(min_points=2))
    grid.add_points(np.array([[0.1, 0.1], [0.2, 0.2], [1.1, 1.1]]))
    changed = grid.pop_changed()
    assert grid.cell_indices()[changed].tolist() == [[0, 0]]   # (2, 2) holds one point only
    assert grid.pop_changed().tolist() == []


# ---------------------------------------------------------------- configuration errors
@pytest.mark.parametrize("kwargs, names", [
    (dict(line_fit="ransac"), ["line_fit"]),
    (dict(cell_update="kalman"), ["cell_update"]),
    (dict(min_points=1), ["min_points"]),
    (dict(min_points=2.5), ["min_points"]),
    (dict(min_points=True), ["min_points"]),
    (dict(cell_update="exact", line_fit="extreme_points"), ["extreme_points", "exact"]),
    (dict(cell_size=0.0), ["cell_size"]),
    (dict(cell_size=-0.5), ["cell_size"]),
    (dict(cell_size=float("nan")), ["cell_size"]),
    (dict(cell_size="big"), ["cell_size"]),
    (dict(cell_size=None), ["cell_size"]),
    (dict(window_size=0), ["window_size"]),
    (dict(min_stddev=-0.01), ["min_stddev"]),
    (dict(min_stddev=0.0), ["min_stddev"]),      # no floor: collinear points give a singular covariance
    (dict(min_stddev="small"), ["min_stddev"]),
    (dict(max_extent=0.0), ["max_extent"]),
    (dict(max_extent=float("inf")), ["max_extent"]),
    (dict(max_extent="far"), ["max_extent"]),
])
def test_config_errors_name_the_parameter(kwargs, names):
    with pytest.raises(ConfigError) as info:
        NDTConfig(**kwargs).validate()
    for name in names:
        assert name in str(info.value)
    with pytest.raises(ConfigError):
        NDTGrid(NDTConfig(**kwargs))


def test_valid_configs_pass():
    for update, line_fit in VALID_PAIRS:
        assert NDTConfig(cell_update=update, line_fit=line_fit).validate().line_fit == line_fit
