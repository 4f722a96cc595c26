"""The map window and pictures (matplotlib, Agg backend; no display needed)."""
import math

import numpy as np

from ndt2d_mapping.ndt import CellArrays, covariance_from_axes
from ndt2d_mapping.viz import INITIAL_VIEW, MapFigure, save_map_png, use_backend


def cells_at(means, sigma=(0.2, 0.02), beta=0.0):
    means = np.asarray(means, dtype=float)
    n = len(means)
    s = np.tile(sigma, (n, 1))
    b = np.full(n, beta)
    return CellArrays(np.floor(means / 0.5).astype(int), np.full(n, 10), means, s, b,
                      covariance_from_axes(s[:, 0], s[:, 1], b), np.arange(n))


def test_view_starts_at_ten_metres_and_grows_with_the_map():
    assert use_backend(True) == "Agg"   # no DISPLAY here: Agg
    figure = MapFigure()
    figure.update(cells_at([[1.0, 1.0]]), pose=(0.0, 0.0, 0.0))
    x0, x1 = figure.ax.get_xlim()
    assert (x1 - x0) == INITIAL_VIEW
    figure.update(cells_at([[1.0, 1.0], [20.0, -3.0]]), pose=(0.0, 0.0, 0.0))
    x0, x1 = figure.ax.get_xlim()
    y0, y1 = figure.ax.get_ylim()
    # The far cell's 3-sigma ellipse (0.6 m half-length) plus the 0.5 m margin.
    assert x1 >= 20.0 + 0.6 + 0.5 - 1e-9 and y0 <= -3.0 - 0.5 - 1e-9
    assert x0 == -INITIAL_VIEW / 2      # never shrinks
    figure.close()


def test_redraw_over_the_saved_background_until_the_view_changes():
    use_backend(False)
    figure = MapFigure()
    figure.update(cells_at([[0.0, 0.0]]), pose=(0.0, 0.0, 0.0))
    figure.draw()
    first = figure._background
    figure.update(cells_at([[0.0, 0.0], [1.0, 1.0]]), pose=(0.2, 0.0, 0.1), subtitle="2 cells")
    figure.draw()
    assert figure._background is first              # same view: only the map was drawn again
    assert len(figure.collection.get_offsets()) == 2
    figure.update(cells_at([[0.0, 0.0], [30.0, 0.0]]), pose=(0.2, 0.0, 0.1))
    figure.draw()
    assert figure._background is not first          # the view grew: a full drawing
    figure.close()


def test_saved_picture_shows_the_ellipses(tmp_path):
    import matplotlib.image as mpimg

    path = str(tmp_path / "map.png")
    save_map_png(path, cells_at([[0.0, 0.0], [2.0, 0.0]], sigma=(0.3, 0.1)), pose=(1.0, 1.0, math.pi / 2),
                 path_xy=np.array([[0.0, 1.0], [1.0, 1.0]]), title="test")
    image = mpimg.imread(path)
    # Blue-ish ellipse pixels: blue clearly above red.
    blue = (image[..., 2] > image[..., 0] + 0.2).sum()
    assert blue > 500
