"""Unit tests of ndt2d_mapping.metrics on synthetic maps whose scores are known by hand:
a square room whose walls run through the middle of cells, the same map shifted off the
walls, a doubled wall, single cells of known covariance, circles and segments against
cell boxes.  No ROS master needed."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ndt2d_mapping.metrics import (CellLookup, _segment_box_distance, cells_without_surface, score_against_truth,
                                   score_held_out, visible_surface_samples)
from ndt2d_mapping.ndt import CellArrays, NDTConfig, NDTGrid, covariance_from_axes
from ndt2d_mapping.occupancy import occupancy_grid_size
from ndt2d_mapping.sim.world import Footprint

CELL = 0.5
# Inner faces of the room's walls.  West and east walls run through cells 0 and 8 at
# 0.35 and 4.15 m (0.15 m from a cell border), south and north walls through the middle
# of cells 0 and 8 (0.25 and 4.25 m).
WEST, EAST, SOUTH, NORTH = 0.35, 4.15, 0.25, 4.25
THICK = 1.0          # the walls are 1 m thick boxes, outside the room
SPACING = 0.01       # 50 points per cell along each wall
# The walls are sampled from 0.5 to 4.0 m only, so no cell holds a corner: 7 cells a wall.
SPAN = (0.5, 4.0)


def box(x0, y0, x1, y1):
    """A counter-clockwise rectangle."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def room_footprint() -> Footprint:
    return Footprint(polygons=[
        box(WEST - THICK, SOUTH - THICK, WEST, NORTH + THICK),     # west wall
        box(EAST, SOUTH - THICK, EAST + THICK, NORTH + THICK),     # east wall
        box(WEST - THICK, SOUTH - THICK, EAST + THICK, SOUTH),     # south wall
        box(WEST - THICK, NORTH, EAST + THICK, NORTH + THICK),     # north wall
    ], circles=np.zeros((0, 3)))


def along():
    """Positions along a wall: 0.005, 0.015, … inside [0.5, 4.0], never on a cell border."""
    return SPAN[0] + SPACING / 2 + SPACING * np.arange(int(round((SPAN[1] - SPAN[0]) / SPACING)))


def wall_points(shift: float = 0.0) -> dict:
    """Points exactly on each wall's inner face, moved ``shift`` m into the room."""
    t = along()
    return {
        "west": np.column_stack([np.full_like(t, WEST + shift), t]),
        "east": np.column_stack([np.full_like(t, EAST - shift), t]),
        "south": np.column_stack([t, np.full_like(t, SOUTH + shift)]),
        "north": np.column_stack([t, np.full_like(t, NORTH - shift)]),
    }


def grid_of(*batches) -> NDTGrid:
    grid = NDTGrid(NDTConfig(cell_size=CELL))
    for points in batches:
        grid.add_points(points)
    grid.update()
    return grid


def score(grid, visible, footprint=None):
    return score_against_truth(grid.parameters(), CELL, footprint or room_footprint(), visible, grid.nbytes())


def test_the_room_fixture_is_what_the_hand_arithmetic_assumes():
    cells = grid_of(*wall_points().values()).parameters()
    assert len(cells) == 28                                   # 4 walls x 7 cells
    assert np.all(cells.n == 50)
    # Means on the walls, at the middle of each 0.5 m stretch: 0.75, 1.25, …, 3.75.
    middles = 0.75 + 0.5 * np.arange(7)
    expected = np.vstack([np.column_stack([np.full(7, WEST), middles]), np.column_stack([np.full(7, EAST), middles]),
                          np.column_stack([middles, np.full(7, SOUTH)]), np.column_stack([middles, np.full(7, NORTH)])])
    order = np.lexsort(cells.mean.T[::-1].round(9))
    assert np.allclose(cells.mean[order], expected[np.lexsort(expected.T[::-1].round(9))], atol=1e-12)
    assert np.allclose(cells.sigma[:, 1], 0.01)               # collinear points: the 0.01 m floor across
    assert np.allclose(cells.sigma[:, 0], np.std(along()[:50], ddof=1))


def test_perfect_map_scores_perfectly():
    walls = wall_points()
    grid = grid_of(*walls.values())
    visible = np.vstack(list(walls.values()))
    s = score(grid, visible)
    assert s.cells == 28
    assert s.precision_5cm == 1.0 and s.precision_10cm == 1.0
    assert s.mean_distance == pytest.approx(0.0, abs=1e-9)
    assert s.p95_distance == pytest.approx(0.0, abs=1e-9)
    assert s.coverage == 1.0
    assert s.ghosts == 0.0
    assert s.orientation_error_deg == pytest.approx(0.0, abs=1e-6)


def test_memory_figures_follow_from_the_cell_ellipses():
    walls = wall_points()
    grid = grid_of(*walls.values())
    s = score(grid, np.vstack(list(walls.values())))
    # Bounds of the 3-sigma ellipses, by hand: a vertical wall's cells reach 3*0.01 m
    # across, the horizontal walls' end cells 3*sigma_along beyond their means (0.75 m
    # and 3.75 m); sigma_along is the sample std of 50 points 0.01 m apart.
    sigma_along = np.std(along()[:50], ddof=1)
    xmin = min(WEST - 0.03, 0.75 - 3 * sigma_along)
    xmax = max(EAST + 0.03, 3.75 + 3 * sigma_along)
    ymin = min(SOUTH - 0.03, 0.75 - 3 * sigma_along)
    ymax = max(NORTH + 0.03, 3.75 + 3 * sigma_along)
    width, height = math.ceil((xmax - xmin) / 0.05), math.ceil((ymax - ymin) / 0.05)
    assert (width, height) == occupancy_grid_size((xmin, ymin, xmax, ymax), 0.05)
    assert s.occupancy_bytes == width * height
    assert s.map_bytes == grid.nbytes()
    assert s.memory_ratio == pytest.approx(s.occupancy_bytes / s.map_bytes)
    assert s.as_dict()["memory_ratio"] == pytest.approx(s.occupancy_bytes / s.map_bytes)


def test_map_shifted_off_the_walls():
    walls = wall_points()
    shifted = wall_points(shift=0.2)
    grid = grid_of(*shifted.values())
    s = score(grid, np.vstack(list(walls.values())))
    assert s.cells == 28
    assert s.precision_5cm == 0.0 and s.precision_10cm == 0.0
    assert s.mean_distance == pytest.approx(0.2, abs=1e-6)
    assert s.p95_distance == pytest.approx(0.2, abs=1e-6)
    # Every visible point is 0.2 m across from the nearest mean and sigma_across is the
    # 0.01 m floor: 20 sigma > 3 sigma, so nothing is covered.
    assert s.coverage == 0.0
    # No mean lies within 0.10 m of a wall: no cell counts for the orientation.
    assert math.isnan(s.orientation_error_deg)
    # Ghosts by hand: west points at x = 0.55 fall in cell column 1, [0.5, 1.0]; widened
    # by the 0.05 m margin it reaches 0.45 > 0.35, so no wall: ghosts.  East points at
    # 3.95 fall in column 7, [3.5, 4.0] -> 4.05 < 4.15: ghosts.  South points at 0.45 stay
    # in row 0, [0, 0.5], which holds the wall at 0.25; north points at 4.05 stay in row
    # 8, [4.0, 4.5], which holds 4.25.  14 ghosts of 28 cells.
    assert s.ghosts == pytest.approx(14 / 28)
    index = grid.parameters().index
    ghost = cells_without_surface(index, CELL, room_footprint())
    assert set(map(tuple, index[ghost])) == {(1, j) for j in range(1, 8)} | {(7, j) for j in range(1, 8)}


def test_doubled_wall_counts_as_ghosts():
    walls = wall_points()
    double = walls["west"] + (1.0, 0.0)      # the west wall again, 1 m into the room (x = 1.35)
    grid = grid_of(*walls.values(), double)
    s = score(grid, np.vstack(list(walls.values())))
    assert s.cells == 35                      # 28 + 7 cells in column 2
    assert s.ghosts == pytest.approx(7 / 35)
    assert s.precision_5cm == pytest.approx(28 / 35)
    # The doubled cells' means (1.35, 0.75 + 0.5 k): 1.0 m from the west wall, but the
    # end ones are 0.5 m from the south / north wall: distances 0.5, 1, 1, 1, 1, 1, 0.5.
    assert s.mean_distance == pytest.approx((0.5 + 5 * 1.0 + 0.5) / 35)
    assert s.coverage == 1.0                  # the true walls are all still covered


@pytest.mark.parametrize("wall_deg, off_deg", [(30.0, 2.0), (100.0, 2.0), (-45.0, -3.0), (0.5, -1.5)])
def test_orientation_error_of_a_tilted_wall(wall_deg, off_deg):
    # A wall face along wall_deg (an edge of a thin box); short runs of points laid
    # off_deg off it, centred on it: every elongated cell is off by |off_deg|.  (At 100
    # deg the cells' beta is about -78 deg, in (-90, 90], the wall's direction 100 deg
    # in [0, 180): the error must be taken modulo 180 deg.)
    wall = math.radians(wall_deg)
    direction = np.array([math.cos(wall), math.sin(wall)])
    down = 0.3 * np.array([math.sin(wall), -math.cos(wall)])
    footprint = Footprint(polygons=[np.array([[0.0, 0.0], down, 20 * direction + down, 20 * direction])],
                          circles=np.zeros((0, 3)))
    tilt = wall + math.radians(off_deg)
    u = np.arange(-0.1, 0.1, 0.004)
    points = np.vstack([centre * direction + np.column_stack([np.cos(tilt) * u, np.sin(tilt) * u])
                        for centre in (2.0, 3.0, 4.0)])
    grid = grid_of(points)
    cells = grid.parameters()
    assert (cells.sigma[:, 0] >= 3 * cells.sigma[:, 1]).any()
    s = score_against_truth(cells, CELL, footprint, points, grid.nbytes())
    assert s.precision_10cm == 1.0
    assert s.orientation_error_deg == pytest.approx(abs(off_deg), abs=1e-6)


def test_empty_map_scores():
    grid = NDTGrid(NDTConfig(cell_size=CELL))
    s = score(grid, np.vstack(list(wall_points().values())))
    assert s.cells == 0 and s.precision_5cm == 0.0 and s.coverage == 0.0 and s.ghosts == 0.0
    assert math.isinf(s.mean_distance) and math.isnan(s.orientation_error_deg)
    assert s.occupancy_bytes == 0


# --------------------------------------------------------------------- held-out scores
def one_cell(mean=(0.7, 1.2), sigma=(0.1, 0.02), beta=0.3) -> CellArrays:
    mean = np.array([mean], dtype=float)
    sigma = np.array([sigma], dtype=float)
    beta = np.array([beta])
    index = np.floor(mean / CELL).astype(np.int64)
    return CellArrays(index, np.array([10]), mean, sigma, beta,
                      covariance_from_axes(sigma[:, 0], sigma[:, 1], beta), np.array([0]))


def test_held_out_scores_of_known_offsets():
    cells = one_cell()
    beta = 0.3
    u = np.array([math.cos(beta), math.sin(beta)])      # along the cell's major axis
    n = np.array([-math.sin(beta), math.cos(beta)])     # across it
    mean = cells.mean[0]
    points = np.array([
        mean + 0.03 * n,       # 0.03 / 0.02 = 1.5 sigma across  -> d² = 2.25
        mean + 0.2 * u,        # 0.2 / 0.1 = 2 sigma along       -> d² = 4
        mean + 0.08 * n,       # 4 sigma across: outside the 3-sigma ellipse, d² = 16
        mean + (0.12 * u + 0.03 * n),   # d² = 1.2² + 1.5² = 3.69
    ])
    h = score_held_out(cells, CELL, points)
    assert h.points == 4
    assert h.inside_share == pytest.approx(3 / 4)
    assert h.mean_score == pytest.approx((math.exp(-2.25 / 2) + math.exp(-2.0) + math.exp(-8.0)
                                          + math.exp(-3.69 / 2)) / 4)
    m2 = CellLookup(cells, CELL).min_mahalanobis2(points)
    assert m2 == pytest.approx([2.25, 4.0, 16.0, 3.69])
    # As visible surface samples, the same points give the coverage: 3 of 4 inside the
    # 3-sigma ellipse (d² <= 9), 1 of 4 inside the 1.6-sigma one (d² <= 2.56).
    footprint = Footprint(polygons=[], circles=np.array([[0.7, 1.2, 0.1]]))
    assert score_against_truth(cells, CELL, footprint, points, 100).coverage == pytest.approx(3 / 4)
    assert score_against_truth(cells, CELL, footprint, points, 100, k=1.6).coverage == pytest.approx(1 / 4)
    assert score_held_out(cells, CELL, points, k=1.6).inside_share == pytest.approx(1 / 4)


def test_held_out_points_far_from_every_cell_score_zero():
    cells = one_cell()
    far = np.array([[5.0, 5.0], [-3.0, 0.2]])          # no cell in their 3x3 neighbourhoods
    h = score_held_out(cells, CELL, far)
    assert h.points == 2 and h.inside_share == 0.0 and h.mean_score == 0.0
    assert np.all(np.isinf(CellLookup(cells, CELL).min_mahalanobis2(far)))
    assert score_held_out(cells, CELL, np.zeros((0, 2))).points == 0


def test_held_out_points_on_the_walls_of_the_perfect_map():
    walls = wall_points()
    grid = grid_of(*walls.values())
    points = np.vstack(list(walls.values()))
    h = score_held_out(grid.parameters(), CELL, points)
    assert h.points == len(points) == 28 * 50
    assert h.inside_share == 1.0
    # Independently: each point lies on its own cell's axis, at the along distance from
    # the cell middle; its own cell is the best one (the neighbours' means are farther
    # along the same line, with the same sigma).
    sigma_along = np.std(along()[:50], ddof=1)
    offsets = np.abs(((along() - SPAN[0]) % CELL) - CELL / 2)
    expected = np.mean(np.exp(-0.5 * (offsets / sigma_along) ** 2))
    assert h.mean_score == pytest.approx(expected, rel=1e-9)


def cells_of(*cells) -> CellArrays:
    return CellArrays(*(np.concatenate([getattr(c, f) for c in cells]) for f in
                        ("index", "n", "mean", "sigma", "beta", "covariance")), np.arange(len(cells)))


def test_cell_lookup_takes_the_best_of_the_neighbouring_cells():
    # Cell (0, 0) with its mean near its east border, cell (1, 0) with its mean far east,
    # cell (1, 1) with its mean near its south-west corner.
    a = one_cell(mean=(0.49, 0.25), sigma=(0.05, 0.05), beta=0.0)
    b = one_cell(mean=(0.9, 0.25), sigma=(0.05, 0.05), beta=0.0)
    c = one_cell(mean=(0.52, 0.51), sigma=(0.02, 0.02), beta=0.0)
    lookup = CellLookup(cells_of(a, b, c), CELL)
    points = np.array([
        [0.52, 0.25],     # in cell (1, 0), 0.03 from a's mean (x-neighbour): d² = 0.36
        [0.80, 0.25],     # in cell (1, 0), 0.1 from b's mean: d² = 4 (a: 0.31 away, 38)
        [0.52, 0.46],     # in cell (1, 0), 0.05 below c's mean (y-neighbour): d² = 6.25
        [0.45, 0.45],     # in cell (0, 0): a (0.04, 0.2) away (d² 16.64), c (0.07, 0.06) (d² 21.25): a
        [0.52, 1.49],     # in cell (1, 2): c 0.98 away, d² 2401; nothing nearer
        [2.00, 2.00],     # no cell around: inf
    ])
    m2 = lookup.min_mahalanobis2(points)
    assert m2[:5] == pytest.approx([0.36, 4.0, 6.25, (0.04 ** 2 + 0.2 ** 2) / 0.0025, 0.98 ** 2 / 0.0004])
    assert math.isinf(m2[5])
    # Negative cell indices work as well.
    d = one_cell(mean=(-0.8, -1.3), sigma=(0.1, 0.1), beta=0.0)
    assert CellLookup(d, CELL).min_mahalanobis2(np.array([[-0.8, -1.1]]))[0] == pytest.approx(4.0)


# --------------------------------------------------------------------- cells without surface
def test_cells_without_surface_against_a_circle():
    footprint = Footprint(polygons=[], circles=np.array([[0.0, 0.0, 1.0]]))
    index = np.array([
        [0, 0],     # [0, 0.5]²: farthest corner (0.55, 0.55) with the margin, 0.78 < 1: inside the circle
        [1, 1],     # [0.5, 1]²: nearest 0.45√2 = 0.64, farthest 1.05√2 = 1.48: the circle crosses it
        [3, 3],     # nearest corner 1.45√2 = 2.05 > 1: outside
        [2, 0],     # [1, 1.5] x [0, 0.5]: nearest point 0.95 from the centre <= 1: crosses
        [2, 1],     # nearest (0.95, 0.45): 1.051 > 1: outside
        [-1, -1],   # [-0.5, 0]²: inside
        [-3, 0],    # [-1.5, -1] x [0, 0.5]: nearest 0.95: crosses
    ])
    empty = cells_without_surface(index, CELL, footprint, margin=0.05)
    assert empty.tolist() == [True, False, True, False, True, True, False]
    # The margin matters: a circle of radius 0.97 reaches cell (2, 0) (at 1.0 m) only
    # through the 0.05 m margin.
    small = Footprint(polygons=[], circles=np.array([[0.0, 0.0, 0.97]]))
    assert cells_without_surface(np.array([[2, 0]]), CELL, small, margin=0.05).tolist() == [False]
    assert cells_without_surface(np.array([[2, 0]]), CELL, small, margin=0.0).tolist() == [True]


def _segments_intersect_box(seg, box_) -> bool:
    """Independent test: an endpoint inside the box, or the segment crossing one of its
    four sides (orientation tests)."""
    x0, y0, x1, y1 = seg
    bx0, by0, bx1, by1 = box_

    def inside(x, y):
        return bx0 <= x <= bx1 and by0 <= y <= by1

    if inside(x0, y0) or inside(x1, y1):
        return True

    def orient(ax, ay, bx, by, cx, cy):
        return np.sign((bx - ax) * (cy - ay) - (by - ay) * (cx - ax))

    corners = [(bx0, by0), (bx1, by0), (bx1, by1), (bx0, by1)]
    for (ax, ay), (bx, by) in zip(corners, corners[1:] + corners[:1]):
        if (orient(x0, y0, x1, y1, ax, ay) != orient(x0, y0, x1, y1, bx, by)
                and orient(ax, ay, bx, by, x0, y0) != orient(ax, ay, bx, by, x1, y1)):
            return True
    return False


def test_segment_box_intersection_agrees_with_an_independent_test():
    rng = np.random.default_rng(7)
    boxes = np.column_stack([rng.uniform(-2, 2, (60, 2)), np.zeros((60, 2))])
    boxes[:, 2:4] = boxes[:, 0:2] + rng.uniform(0.1, 1.0, (60, 2))
    segments = rng.uniform(-3, 3, (80, 4))
    segments[:10, 2] = segments[:10, 0]     # vertical and horizontal ones (parallel cases)
    segments[10:20, 3] = segments[10:20, 1]
    distance = _segment_box_distance(boxes, segments)
    hits = np.array([[_segments_intersect_box(s, b) for s in segments] for b in boxes])
    assert hits.any() and not hits.all()
    assert np.array_equal(distance == 0, hits)
    # Where they miss, the distance is that of the nearest sampled segment point.
    t = np.linspace(0, 1, 4001)
    for bi, si in zip(*np.nonzero(~hits[:10, :10])):
        b, s = boxes[bi], segments[si]
        px, py = s[0] + t * (s[2] - s[0]), s[1] + t * (s[3] - s[1])
        d = np.hypot(np.maximum(np.maximum(b[0] - px, 0), px - b[2]), np.maximum(np.maximum(b[1] - py, 0), py - b[3]))
        assert distance[bi, si] == pytest.approx(d.min(), abs=2e-3)


def test_cells_without_surface_against_a_triangle():
    triangle = Footprint(polygons=[np.array([[0.1, 0.1], [2.9, 0.1], [0.1, 2.9]])], circles=np.zeros((0, 3)))
    index = np.array([[0, 0], [1, 1], [2, 2], [4, 4], [0, 3]])
    # (0, 0) holds the corner (0.1, 0.1); (1, 1) = [0.5, 1]² lies wholly inside the
    # triangle (x + y <= 2 < 3), so no edge passes: empty; (2, 2) = [1, 1.5]² holds the
    # hypotenuse x + y = 3 at (1.5, 1.5); (4, 4) is far outside; (0, 3) = [0, 0.5] x
    # [1.5, 2] holds the west edge x = 0.1.
    assert cells_without_surface(index, CELL, triangle).tolist() == [False, True, False, True, False]


def test_visible_surface_samples_thin_to_one_per_square():
    hits = np.array([[0.01, 0.01], [0.02, 0.03], [0.06, 0.01], [np.nan, 1.0], [0.011, 0.012], [-0.01, 0.0],
                     [np.inf, 0.0], [0.07, 0.04]])
    # Squares (0, 0), (0, 0), (1, 0), dropped, (0, 0), (-1, 0), dropped, (1, 0): keep the
    # first of each, in the input's order.
    out = visible_surface_samples(hits, spacing=0.05)
    assert np.array_equal(out, hits[[0, 2, 5]])
    assert visible_surface_samples(np.zeros((0, 2))).shape == (0, 2)
