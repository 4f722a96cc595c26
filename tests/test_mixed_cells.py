"""Mixed cells (split_mixed_cells): each cell's quarter sums against numpy, which cells
are drawn as their quarters, the lookup of cells sharing an index, map files with and
without the quarters, and the markers of cells that became mixed.  No ROS needed."""
from __future__ import annotations

import base64
import math

import numpy as np
import pytest
import yaml

from ndt2d_mapping.errors import ConfigError, MapFileError
from ndt2d_mapping.mapfile import load_map, save_map
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.ndt import NDTConfig, NDTGrid
from ndt2d_mapping.ndt.score import CellLookup

SPLIT = NDTConfig(split_mixed_cells=True)
WHOLE = NDTConfig(split_mixed_cells=False)    # one Gaussian per cell


def grid_of(points, config=SPLIT, chunks=5, seed=0):
    """A grid fed ``points`` in ``chunks`` shuffled batches."""
    grid = NDTGrid(config)
    points = np.asarray(points, dtype=float)
    order = np.random.default_rng(seed).permutation(len(points))
    for batch in np.array_split(points[order], chunks):
        grid.add_points(batch)
    return grid


def blob(rng, centre, n=200, stddev=0.008):
    """A chair leg: a small round cluster of points."""
    return rng.normal(centre, stddev, (n, 2))


def wall(rng, start, end, n=400, noise=0.01):
    t = rng.uniform(0, 1, n)[:, None]
    start, end = np.asarray(start, float), np.asarray(end, float)
    direction = (end - start) / np.linalg.norm(end - start)
    return start + t * (end - start) + rng.normal(0, noise, (n, 1)) * np.array([-direction[1], direction[0]])


def quarter_of(points, size=0.5):
    """(ix, iy, quarter) of each point, one point at a time."""
    out = []
    for x, y in points:
        ix, iy = math.floor(x / size), math.floor(y / size)
        fx, fy = x / size - ix, y / size - iy
        out.append((ix, iy, 2 * (fx >= 0.5) + (fy >= 0.5)))
    return out


# ---------------------------------------------------------------- the quarter sums
def test_quarter_statistics_equal_numpy_and_sum_to_the_cell():
    rng = np.random.default_rng(3)
    points = rng.uniform(-2.0, 2.0, (3000, 2))
    grid = grid_of(points, chunks=9)
    plain = grid_of(points, WHOLE, chunks=9)
    # The cells are the same as without quarters (their own sums are unchanged) ...
    np.testing.assert_allclose(grid._sums[:len(grid)], plain._sums[:len(plain)], atol=1e-9)
    assert np.array_equal(grid._n_seen[:len(grid)], plain._n_seen[:len(plain)])
    # ... and every quarter's n, mean and covariance are those of its own points.
    labels = quarter_of(points)
    n, mean, sigma, beta = grid.quarter_parameters(np.arange(len(grid)))
    for slot, (ix, iy) in enumerate(grid.cell_indices()):
        for q in range(4):
            mine = points[[label == (ix, iy, q) for label in labels]]
            assert n[slot, q] == len(mine)
            if len(mine) >= 2:
                np.testing.assert_allclose(mean[slot, q], mine.mean(axis=0), atol=1e-9)
                cov = np.cov(mine.T)
                c, s = math.cos(beta[slot, q]), math.sin(beta[slot, q])
                along = math.sqrt(max(c * c * cov[0, 0] + 2 * c * s * cov[0, 1] + s * s * cov[1, 1], 0))
                assert sigma[slot, q, 0] == pytest.approx(max(along, 0.01), abs=1e-9)
    assert np.array_equal(n.sum(axis=1), grid._n_seen[:len(grid)])


def test_split_needs_the_exact_model():
    with pytest.raises(ConfigError, match="split_mixed_cells"):
        NDTGrid(NDTConfig(cell_update="thesis", split_mixed_cells=True))
    with pytest.raises(ConfigError, match="true or false"):
        NDTGrid(NDTConfig(split_mixed_cells="yes"))


# ---------------------------------------------------------------- which cells split
def test_two_chair_legs_in_one_cell_become_two_ellipses_at_the_legs():
    rng = np.random.default_rng(1)
    legs = [(0.1, 0.2), (0.4, 0.2)]                      # both in cell (0, 0), quarters 0 and 2
    points = np.vstack([blob(rng, legs[0]), blob(rng, legs[1])])
    whole = grid_of(points, WHOLE).parameters()
    assert len(whole) == 1 and np.linalg.norm(whole.mean[0] - (0.25, 0.2)) < 0.01   # between the legs
    cells = grid_of(points).parameters()
    assert len(cells) == 2 and cells.split == 1 and sorted(cells.part.tolist()) == [0, 2]
    assert np.array_equal(cells.index, [[0, 0], [0, 0]]) and len(set(cells.slots.tolist())) == 1
    for leg, count in zip(legs, (200, 200)):
        row = int(np.argmin(np.linalg.norm(cells.mean - leg, axis=1)))
        near = points[np.linalg.norm(points - leg, axis=1) < 0.1]
        np.testing.assert_allclose(cells.mean[row], near.mean(axis=0), atol=1e-9)
        assert cells.n[row] == count and cells.sigma[row].max() < 0.02


@pytest.mark.parametrize("surface", ["straight", "diagonal", "off_centre", "arc"])
def test_a_single_surface_stays_one_ellipse(surface):
    rng = np.random.default_rng(2)
    if surface == "straight":
        points = wall(rng, (0.0, 0.27), (0.5, 0.27))
    elif surface == "diagonal":
        points = wall(rng, (0.02, 0.02), (0.48, 0.48))
    elif surface == "off_centre":                     # a wall end: a third of the cell, dense near the end
        points = np.vstack([wall(rng, (0.0, 0.1), (0.2, 0.1)), wall(rng, (0.0, 0.1), (0.05, 0.1), n=300)])
    else:                                             # a curved wall of radius 2 m
        a = rng.uniform(-0.12, 0.12, 600)
        points = np.column_stack([-1.75 + 2.0 * np.cos(a), 0.25 + 2.0 * np.sin(a)]) + rng.normal(0, 0.01, (600, 2))
    cells = grid_of(points).parameters()
    assert cells.split == 0 and (cells.part == -1).all()
    plain = grid_of(points, WHOLE).parameters()
    np.testing.assert_allclose(cells.mean, plain.mean, atol=1e-12)


def test_a_corner_is_drawn_as_its_two_walls():
    """An L-shaped corner: one Gaussian is a wide blob whose mean lies 10 cm from both
    walls; the quarters are thin pieces on them (4 times thinner than the whole)."""
    rng = np.random.default_rng(4)
    points = np.vstack([wall(rng, (0.0, 0.075), (0.425, 0.075), n=600), wall(rng, (0.425, 0.075), (0.425, 0.5), n=600)])
    distance = lambda mean: np.minimum(np.abs(mean[:, 1] - 0.075), np.abs(mean[:, 0] - 0.425))   # noqa: E731
    whole = grid_of(points, WHOLE).parameters()
    assert distance(whole.mean)[0] > 0.09 and whole.sigma[0, 1] > 0.08
    cells = grid_of(points).parameters()
    assert cells.split == 1 and sorted(cells.part.tolist()) == [0, 2, 3]    # quarter 1 holds no wall
    assert (distance(cells.mean) < 0.05).all()
    assert (distance(cells.mean)[cells.sigma[:, 1] < 0.02] < 0.01).sum() >= 2    # the straight pieces lie on their wall


def test_a_thin_pillar_is_drawn_closer_to_its_surface():
    """A pillar of radius 0.2 m seen from one side: one Gaussian's mean lies 7 cm inside
    it; the quarters' means follow the curve."""
    rng = np.random.default_rng(3)
    centre, radius = np.array([0.05, 0.25]), 0.2
    a = rng.uniform(-math.pi / 2, math.pi / 2, 600)
    points = centre + radius * np.column_stack([np.cos(a), np.sin(a)]) + rng.normal(0, 0.005, (600, 2))
    inside = lambda cells: radius - np.linalg.norm(cells.mean - centre, axis=1)   # noqa: E731
    whole = grid_of(points, WHOLE).parameters()
    assert inside(whole)[0] == pytest.approx(radius * (1 - 2 / math.pi), abs=0.01)
    cells = grid_of(points).parameters()
    assert cells.split == 1
    big = cells.n > 100
    assert (inside(cells)[big] < 0.03).all() and cells.n[big].sum() > 0.9 * len(points)


def test_quarters_below_min_points_are_not_drawn_and_few_points_do_not_split():
    rng = np.random.default_rng(4)
    points = np.vstack([blob(rng, (0.1, 0.1)), blob(rng, (0.4, 0.4), n=3)])      # a leg and 3 stray points
    cells = grid_of(points).parameters()
    assert len(cells) == 1 and cells.split == 0                # only one quarter is drawable
    points = np.vstack([blob(rng, (0.1, 0.1)), blob(rng, (0.4, 0.4), n=3), blob(rng, (0.4, 0.1), n=50)])
    cells = grid_of(points).parameters()
    assert cells.split == 1 and sorted(cells.part.tolist()) == [0, 2]   # quarter 3 (3 points) left out
    assert cells.n.sum() == 250


def test_a_cell_whose_quarters_are_unknown_stays_whole():
    """Continued from a map without quarters: the old points are in no quarter."""
    rng = np.random.default_rng(5)
    old = NDTGrid(WHOLE)
    old.add_points(np.vstack([blob(rng, (0.1, 0.2)), blob(rng, (0.4, 0.2))]))
    state = old.state()
    grid = NDTGrid.from_state(SPLIT, state)
    grid.add_points(np.vstack([blob(rng, (0.1, 0.2), n=20), blob(rng, (0.4, 0.2), n=20)]))
    cells = grid.parameters()
    assert len(cells) == 1 and cells.split == 0 and cells.n[0] == 440


# ---------------------------------------------------------------- lookups with shared indices
def test_lookup_finds_every_quarter_of_a_mixed_cell():
    rng = np.random.default_rng(6)
    points = np.vstack([blob(rng, (0.1, 0.1)), blob(rng, (0.4, 0.1)), blob(rng, (0.4, 0.4)),
                        wall(rng, (0.5, 0.3), (1.0, 0.3))])
    cells = grid_of(points).parameters()
    assert cells.split == 1 and len(cells) == 4
    queries = rng.uniform(-0.5, 1.5, (500, 2))
    found = CellLookup(cells, 0.5).min_mahalanobis2(queries)
    # Brute force: every row whose cell is in the query's 3 x 3 neighbourhood.
    inverse = np.linalg.inv(cells.covariance)
    for point, got in zip(queries, found):
        base = np.floor(point / 0.5)
        near = (np.abs(cells.index - base) <= 1).all(axis=1)
        d = point - cells.mean[near]
        want = np.einsum("ni,nij,nj->n", d, inverse[near], d).min() if near.any() else np.inf
        assert got == pytest.approx(want, rel=1e-9)


# ---------------------------------------------------------------- map files
def legs_and_walls(rng):
    return np.vstack([blob(rng, (0.1, 0.2)), blob(rng, (0.4, 0.3)), wall(rng, (-3, 1.2), (3, 1.2), n=3000),
                      blob(rng, (2.1, -0.4)), blob(rng, (2.4, -0.4))])


def test_a_map_file_keeps_the_quarters(tmp_path):
    rng = np.random.default_rng(7)
    config = load_preset("known_poses")
    assert config.cells.split_mixed_cells
    grid = grid_of(legs_and_walls(rng), config.cells)
    path = str(tmp_path / "map.yaml")
    save_map(path, grid, config)
    loaded = load_map(path).grid
    a, b = grid.parameters(), loaded.parameters()
    assert a.split == 2 and b.split == 2
    assert np.array_equal(a.part, b.part) and np.array_equal(a.index, b.index) and np.array_equal(a.n, b.n)
    np.testing.assert_allclose(b.mean, a.mean, atol=1e-6)           # quarters in float32
    np.testing.assert_allclose(b.covariance, a.covariance, atol=1e-6)
    # Continuing the loaded map: new points join the quarters as they would have.
    more = legs_and_walls(np.random.default_rng(8))
    grid.add_points(more)
    loaded.add_points(more)
    np.testing.assert_allclose(loaded.parameters().mean, grid.parameters().mean, atol=1e-6)


def rewrite(path, change):
    doc = yaml.safe_load(open(path))
    change(doc)
    with open(path, "w") as f:
        yaml.safe_dump(doc, f)


def quarter_records(doc):
    raw = base64.b64decode(doc["quarters"][0])
    return np.frombuffer(raw, dtype=[("n", "<u4", (4,)), ("moments", "<f4", (4, 5))]).copy()


def put_records(doc, records):
    doc["quarters"][0] = base64.b64encode(records.tobytes()).decode("ascii")


def test_a_map_file_without_quarters_loads_with_whole_cells(tmp_path):
    rng = np.random.default_rng(9)
    config = load_preset("known_poses")
    grid = grid_of(legs_and_walls(rng), config.cells)
    path = str(tmp_path / "map.yaml")
    save_map(path, grid, config)

    def drop(doc):
        del doc["quarters"]
        del doc["rows"]["quarters"]

    rewrite(path, drop)
    cells = load_map(path).grid.parameters()
    assert cells.split == 0 and len(cells) == len(grid.parameters()) - 2


@pytest.mark.parametrize("change, words", [
    (lambda doc: doc.update(quarters=["AAAA"]), "not the base64"),
    (lambda doc: doc.update(quarters=doc["quarters"] * 2), "must hold 1 base64"),
    (lambda doc: doc.update(quarters=["!" * len(doc["quarters"][0])]), "not valid base64"),
])
def test_malformed_quarters_are_refused(tmp_path, change, words):
    rng = np.random.default_rng(10)
    config = load_preset("known_poses")
    path = str(tmp_path / "map.yaml")
    save_map(path, grid_of(legs_and_walls(rng), config.cells), config)
    rewrite(path, change)
    with pytest.raises(MapFileError, match=words):
        load_map(path)


@pytest.mark.parametrize("corrupt", ["mean_outside", "too_many_points", "not_finite"])
def test_quarters_that_are_not_their_cells_are_refused(tmp_path, corrupt):
    rng = np.random.default_rng(11)
    config = load_preset("known_poses")
    path = str(tmp_path / "map.yaml")
    save_map(path, grid_of(legs_and_walls(rng), config.cells), config)

    def change(doc):
        records = quarter_records(doc)
        row = int(np.flatnonzero(records["n"][:, 0] > 0)[0])
        if corrupt == "mean_outside":
            records["moments"][row, 0, 0] = 0.4          # quarter 0 spans 0 .. 0.25 m
        elif corrupt == "too_many_points":
            records["n"][row, 0] += 1000
        else:
            records["moments"][row, 0, 2] = np.nan
        put_records(doc, records)

    rewrite(path, change)
    with pytest.raises(MapFileError, match="quarters are not quarters"):
        load_map(path)


# ---------------------------------------------------------------- markers
def test_marker_ids_delete_what_a_cell_no_longer_draws():
    from ndt2d_mapping.nodes.markers import MarkerBook

    book = MarkerBook()
    rng = np.random.default_rng(12)
    grid = NDTGrid(load_preset("known_poses").cells)
    grid.add_points(blob(rng, (0.1, 0.1), n=50))                         # one leg: whole
    ids, stale = book.ids(np.array([0]), grid.parameters())
    assert ids.tolist() == [0] and stale == []
    grid.add_points(blob(rng, (0.4, 0.4), n=50))                         # a second leg: mixed
    ids, stale = book.ids(np.array([0]), grid.parameters())
    assert sorted(ids.tolist()) == [0, 3] and stale == []                # quarter 0 reuses id 0
    grid.add_points(wall(rng, (0.0, 0.25), (0.5, 0.25), n=4000))       # a wall through both: whole again
    cells = grid.parameters()
    assert cells.split == 0
    ids, stale = book.ids(np.array([0]), cells)
    assert ids.tolist() == [0] and stale == [3]
    ids, stale = book.ids(np.array([0]), cells, reset=True)
    assert stale == []


def test_a_rebuilt_slam_map_resends_every_cell():
    from test_frontend import FakeTf, run
    from ndt2d_mapping import se2
    from ndt2d_mapping.laser_poses import LookupSource
    from ndt2d_mapping.session import Session

    t = np.linspace(0, math.pi, 60)
    truth = np.column_stack([2.0 * np.cos(t), 1.3 * np.sin(t), t + math.pi / 2])
    stamps = 10.0 + 0.1 * np.arange(len(truth))
    session = Session(load_preset("default"), "map")
    run(session, LookupSource(FakeTf(stamps, truth), "odom", "base_footprint"), stamps, truth,
        np.random.default_rng(13))
    backend = session.backend
    backend.take_changes()
    assert not backend.take_changes().reset
    backend._grid_poses = se2.compose(backend._grid_poses, (0.0, 0.0, 0.01))   # as if a loop closure moved them
    backend._grid_version = None
    rebuilds = backend.rebuilds
    changes = backend.take_changes()
    assert backend.rebuilds == rebuilds + 1 and changes.reset
    assert set(changes.slots.tolist()) == set(session.grid.parametrised_slots().tolist()) and len(changes.slots) > 20


# ---------------------------------------------------------------- found in review
@pytest.mark.parametrize("cell_size", [0.5, 1.0, 2.0])
def test_noise_free_straight_walls_save_and_load_at_any_cell_size(tmp_path, cell_size):
    """Collinear points: a quarter's smallest eigenvalue is a float32 rounding error of
    either sign that grows with the cell's size; a fixed tolerance refused such maps
    (and so refused to save them)."""
    config = load_preset("known_poses", {"cell_size": cell_size})
    grid = NDTGrid(config.cells)
    t = np.linspace(0, 20, 10001)
    for k, angle in enumerate(np.linspace(0.01, 1.56, 20)):
        grid.add_points(np.column_stack([np.cos(angle) * t + 3 * k, np.sin(angle) * t]))
    path = str(tmp_path / "walls.yaml")
    save_map(path, grid, config)
    assert len(load_map(path).grid.parameters()) == len(grid.parameters())


def test_a_mixed_cells_view_is_the_whole_cell():
    rng = np.random.default_rng(14)
    points = np.vstack([blob(rng, (0.1, 0.1), n=50), blob(rng, (0.4, 0.4), n=50)])
    grid = grid_of(points)
    assert grid.parameters().split == 1
    view = grid.cell(0, 0)
    assert view.n_seen == 100
    np.testing.assert_allclose(view.mean, points.mean(axis=0), atol=1e-12)


def test_a_stray_quarter_is_a_ghost_of_its_own():
    """Ghosts are judged on each quarter's own square, not on its whole cell's."""
    from ndt2d_mapping.metrics import cells_without_surface
    from ndt2d_mapping.sim.world import Footprint

    wall = Footprint(polygons=[np.array([[0.0, 0.05], [0.2, 0.05], [0.2, 0.07], [0.0, 0.07]])], circles=np.zeros((0, 3)))
    index = np.array([[0, 0], [0, 0], [0, 0]])
    assert cells_without_surface(index, 0.5, wall, 0.05, np.array([0, 3, -1])).tolist() == [False, True, False]
    assert cells_without_surface(index, 0.5, wall, 0.05).tolist() == [False, False, False]
