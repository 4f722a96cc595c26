"""The map window and pictures (matplotlib, Agg backend; no display needed)."""
import math

import numpy as np
import pytest

from ndt2d_mapping.ndt import CellArrays, covariance_from_axes
from ndt2d_mapping.viz import INITIAL_VIEW, MapFigure, save_map_png, use_backend


def cells_at(means, sigma=(0.2, 0.02), beta=0.0):
    means = np.asarray(means, dtype=float)
    n = len(means)
    s = np.tile(sigma, (n, 1))
    b = np.full(n, beta)
    return CellArrays(np.floor(means / 0.5).astype(int), np.full(n, 10), means, s, b,
                      covariance_from_axes(s[:, 0], s[:, 1], b), np.arange(n))


def shown(figure):
    """(x0, y0, x1, y1) the axes show, and the scales (px per m) along x and y."""
    figure.figure.canvas.draw()
    (x0, x1), (y0, y1) = figure.ax.get_xlim(), figure.ax.get_ylim()
    box = figure.ax.get_window_extent()
    return (x0, y0, x1, y1), box.width / (x1 - x0), box.height / (y1 - y0)


def test_view_starts_at_ten_metres_and_grows_with_the_map():
    assert use_backend(True) == "Agg"   # no DISPLAY here: Agg
    figure = MapFigure()
    figure.update(cells_at([[1.0, 1.0]]), pose=(0.0, 0.0, 0.0))
    (x0, y0, x1, y1), _, _ = shown(figure)
    # The 10 m square around the first pose, widened to the axes' shape in one direction.
    assert x0 <= -INITIAL_VIEW / 2 and x1 >= INITIAL_VIEW / 2 and y0 <= -INITIAL_VIEW / 2 and y1 >= INITIAL_VIEW / 2
    assert min(x1 - x0, y1 - y0) == pytest.approx(INITIAL_VIEW)
    figure.update(cells_at([[1.0, 1.0], [20.0, -3.0]]), pose=(0.0, 0.0, 0.0))
    (x0, y0, x1, y1), _, _ = shown(figure)
    # The far cell's 3-sigma ellipse (0.6 m half-length) plus the 0.5 m margin.
    assert x1 >= 20.0 + 0.6 + 0.5 - 1e-9 and y0 <= -3.0 - 0.5 - 1e-9
    assert x0 <= -INITIAL_VIEW / 2 + 1e-9      # never shrinks
    figure.close()


@pytest.mark.parametrize("figsize", [(8, 6), (6, 8), (8, 8)])
def test_a_wide_map_fills_the_window_at_equal_scale(figsize):
    """A 14 m x 7 m map (the rooms world) in a 4:3, a 3:4 and a square window: the axes
    take the window but for the fixed margins, and metres are as long across as up."""
    figure = MapFigure(figsize=figsize)
    cells = cells_at([[0.0, 0.0], [14.0, 0.0], [0.0, 7.0], [14.0, 7.0]])
    figure.update(cells, pose=(7.0, 3.5, 0.0))
    (x0, y0, x1, y1), scale_x, scale_y = shown(figure)
    assert scale_x == pytest.approx(scale_y, rel=1e-3)                        # equal aspect
    assert x0 <= -0.6 and x1 >= 14.6 and y0 <= -0.5 and y1 >= 7.5             # the whole map
    box = figure.ax.get_position()
    width, height = figsize
    m = MapFigure.MARGINS
    assert box.x0 == pytest.approx(m["left"] / width) and box.x1 == pytest.approx(1 - m["right"] / width)
    assert box.y0 == pytest.approx(m["bottom"] / height) and box.y1 == pytest.approx(1 - m["top"] / height)
    assert box.height >= 0.8 and box.width >= 0.8                            # no empty band
    figure.close()


def test_resizing_the_window_keeps_the_margins_and_the_scale():
    figure = MapFigure(figsize=(8, 8))
    figure.update(cells_at([[0.0, 0.0], [14.0, 7.0]]), pose=(7.0, 3.5, 0.0))
    figure.figure.set_size_inches(10, 5)
    figure._layout()                       # what the window's resize event does
    _, scale_x, scale_y = shown(figure)
    assert scale_x == pytest.approx(scale_y, rel=1e-3)
    assert figure.ax.get_position().y0 == pytest.approx(MapFigure.MARGINS["bottom"] / 5)
    figure.close()


def test_the_s_key_and_the_button_save_the_window_and_the_map(tmp_path):
    import matplotlib
    import matplotlib.image as mpimg
    from matplotlib.backend_bases import KeyEvent, MouseEvent

    saved = []

    def save_map():
        saved.append(len(saved))
        (tmp_path / "map.yaml").write_text("cells: []\n")
        return [str(tmp_path / "map.yaml")]

    window = tmp_path / "map_window.png"
    figure = MapFigure(figsize=(8, 6), on_save=save_map, window_png=str(window))
    assert "s" not in matplotlib.rcParams["keymap.save"]      # not matplotlib's save dialog
    figure.update(cells_at([[0.0, 0.0], [3.0, 1.0]]), pose=(0.0, 0.0, 0.0), subtitle="2 cells")
    canvas = figure.figure.canvas
    canvas.draw()
    canvas.callbacks.process("key_press_event", KeyEvent("key_press_event", canvas, "s"))
    assert saved == [0]
    image = mpimg.imread(str(window))
    assert image.shape[:2] == (600, 800)                      # the whole window
    assert "saved " + str(window) in figure.status.get_text() and "map.yaml" in figure.status.get_text()
    box = figure.save_button.ax.get_window_extent()
    x, y = (box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2
    for name in ("button_press_event", "button_release_event"):
        canvas.callbacks.process(name, MouseEvent(name, canvas, x, y, button=1))
    assert saved == [0, 1]
    figure.update(cells_at([[0.0, 0.0]]), subtitle="1 cell")
    assert figure.status.get_text().startswith("1 cell\nsaved ")   # the notice stays a while
    figure.close()


def test_a_failed_save_is_reported_in_the_window(tmp_path):
    def fail():
        raise OSError("disk full")

    figure = MapFigure(on_save=fail)
    assert figure.save_now() == [] and "could not save: disk full" in figure.status.get_text()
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


def test_a_redraw_over_the_background_looks_like_a_full_drawing():
    """The blitted redraw puts the ellipses where a full drawing does (same limits, same
    transform): the two pictures are the same but for a few anti-aliased pixels."""
    use_backend(False)
    figure = MapFigure(figsize=(8, 6))
    figure.update(cells_at([[0.0, 0.0], [14.0, 7.0]]), pose=(7.0, 3.5, 0.0))
    figure.draw()
    figure.update(cells_at([[0.0, 0.0], [14.0, 7.0], [5.0, 2.0], [9.0, 6.0]]),
                  pose=(7.2, 3.5, 0.3), path=np.array([[7.0, 3.5], [7.2, 3.5]]), subtitle="4 cells")
    key = figure._background_key
    figure.draw()
    assert figure._background_key == key                       # the fast path was taken
    blitted = np.asarray(figure.figure.canvas.buffer_rgba()).astype(int)
    figure.figure.canvas.draw()
    full = np.asarray(figure.figure.canvas.buffer_rgba()).astype(int)
    differ = np.abs(blitted - full).max(axis=2) > 8
    assert differ.mean() < 0.001
    figure.close()
