"""The map window and map pictures (matplotlib): every cell's k·σ ellipse in one
``EllipseCollection`` (never a patch per cell), the robot's pose and path.

The view starts at 10 m × 10 m around the first pose (as in the thesis) and grows to
take in every ellipse.  Without a display, use the Agg backend and :meth:`save`.
"""
from __future__ import annotations

import math
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

from .ndt import CellArrays
from .occupancy import map_bounds

INITIAL_VIEW = 10.0  # m, side of the first view (thesis: 10 m × 10 m)


def offscreen_figure(figsize, dpi: int):
    """A matplotlib Figure on its own Agg canvas, never registered with pyplot: safe to
    draw and save from any thread, even while a Tk map window runs in the main one
    (pyplot's figures belong to the GUI's thread; Tk aborts the process otherwise)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=figsize, dpi=dpi)
    FigureCanvasAgg(figure)
    return figure


def use_backend(show_window: bool) -> str:
    """Pick a matplotlib backend before pyplot is imported: an interactive one when a
    window is wanted and a display exists, else Agg.  Returns the backend's name."""
    import importlib
    import os

    import matplotlib

    if show_window and os.environ.get("DISPLAY"):
        for name in ("TkAgg", "QtAgg", "GTK3Agg"):
            try:
                matplotlib.use(name, force=True)
                importlib.import_module("matplotlib.pyplot")   # fails here if the backend cannot work
                return name
            except Exception:  # noqa: BLE001 - try the next backend
                continue
    matplotlib.use("Agg", force=True)
    return "Agg"


class MapFigure:
    """A figure showing an NDT map; :meth:`update` redraws it from new cell parameters.

    The axes fill the window (fixed margins in inches, kept on resize) and the view is
    widened to the window's shape, so an equal-aspect map leaves no empty band.  With
    ``on_save`` (returns the paths it wrote, e.g. the map file) and/or ``window_png`` (a
    PNG of the window), the key ``s`` and a "Save map" button save them.
    """

    # Margins around the axes, inches: room for the tick labels, axis labels and title.
    MARGINS = dict(left=0.75, right=0.15, bottom=0.55, top=0.4)

    def __init__(self, k: float = 3.0, title: str = "NDT map", figsize=(8, 8), dpi: int = 100,
                 ellipse_color=(0.12, 0.35, 0.75), edges: bool = False,
                 on_save: Optional[Callable[[], Sequence[str]]] = None, window_png: Optional[str] = None,
                 offscreen: bool = False):
        """``edges``: outline every ellipse (nicer pictures, but drawing takes about
        2.5 times as long); the live window fills them only.  ``offscreen``: a picture
        only (:func:`offscreen_figure`, any thread), not a window."""
        from matplotlib.collections import EllipseCollection

        self._EllipseCollection = EllipseCollection
        self.k = k
        self.offscreen = offscreen
        if offscreen:
            self.figure = offscreen_figure(figsize, dpi)
            self.ax = self.figure.add_subplot(1, 1, 1)
        else:
            import matplotlib.pyplot as plt

            self.figure, self.ax = plt.subplots(figsize=figsize, dpi=dpi)
        # datalim: the limits, not the box, give way to the equal aspect.
        self.ax.set_aspect("equal", adjustable="datalim")
        self.ax.set_xlabel("x [m]")
        self.ax.set_ylabel("y [m]")
        self.ax.grid(True, linewidth=0.3, alpha=0.5)
        self.title = title
        self.ax.set_title(title)
        self.color = ellipse_color
        self.edges = edges
        self.collection = None
        self.path_line, = self.ax.plot([], [], "-", color="tab:orange", linewidth=1.0, label="path")
        from matplotlib.collections import LineCollection

        self.loop_lines = LineCollection([], colors="tab:red", linewidths=1.2, label="loop closures", zorder=3)
        self.ax.add_collection(self.loop_lines)
        self.robot_marker = None
        self.status = self.ax.text(0.01, 0.99, "", transform=self.ax.transAxes, va="top", fontsize=8,
                                   bbox=dict(facecolor="white", alpha=0.7, edgecolor="none"))
        self.view: Optional[Tuple[float, float, float, float]] = None   # what must be seen (grows only)
        self._background = None      # the axes without the map, for redrawing only what changes
        self._background_key = None
        self.on_save = on_save
        self.window_png = window_png
        self.save_button = None
        self._notice, self._notice_until = "", -math.inf
        self._layout()
        self.figure.canvas.mpl_connect("resize_event", lambda _event: self._layout())
        if on_save is not None or window_png is not None:
            self._add_saving()

    def _layout(self) -> None:
        """Place the axes with the fixed margins for the figure's current size."""
        width, height = self.figure.get_size_inches()
        m = self.MARGINS
        self.figure.subplots_adjust(left=min(0.4, m["left"] / width), right=max(0.6, 1 - m["right"] / width),
                                    bottom=min(0.4, m["bottom"] / height), top=max(0.6, 1 - m["top"] / height))
        if self.save_button is not None:
            self.save_button.ax.set_position(self._button_box())
        if self.view is not None:
            self._show_view()

    def _button_box(self) -> List[float]:
        """Figure coordinates of the save button: the top right corner, above the axes."""
        width, height = self.figure.get_size_inches()
        w, h = 1.0 / width, 0.3 / height
        return [1 - w - 0.05 / width, 1 - h - 0.05 / height, w, h]

    def _add_saving(self) -> None:
        import matplotlib
        from matplotlib.widgets import Button

        # "s" is matplotlib's own key for its save dialog: here it saves the map.
        matplotlib.rcParams["keymap.save"] = [key for key in matplotlib.rcParams["keymap.save"] if key != "s"]
        self.figure.canvas.mpl_connect("key_press_event", self._on_key)
        self.save_button = Button(self.figure.add_axes(self._button_box()), "Save map (s)")
        self.save_button.label.set_fontsize(8)
        self.save_button.on_clicked(lambda _event: self.save_now())

    def _on_key(self, event) -> None:
        if event.key == "s":
            self.save_now()

    def save_now(self) -> List[str]:
        """What the key ``s`` and the button do: the window as a PNG (``window_png``) and
        whatever ``on_save`` writes; returns the paths and shows them in the window."""
        import time

        written: List[str] = []
        try:
            if self.window_png:
                self.save(self.window_png, tight=False)
                written.append(self.window_png)
            if self.on_save is not None:
                written.extend(self.on_save())
            self._notice = "saved " + ", ".join(written)
        except (OSError, ValueError) as error:
            self._notice = "could not save: {}".format(error)
        self._notice_until = time.monotonic() + 10.0
        self.status.set_text(self._status_text(self.status.get_text()))
        return written

    def _status_text(self, subtitle: str) -> str:
        import time

        subtitle = subtitle.split("\n")[0]
        return subtitle + ("\n" + self._notice if time.monotonic() < self._notice_until else "")

    def _grow_view(self, bounds: Optional[Tuple[float, float, float, float]], centre: Tuple[float, float]):
        if self.view is None:
            half = INITIAL_VIEW / 2
            self.view = (centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half)
        if bounds is not None:
            x0, y0, x1, y1 = self.view
            self.view = (min(x0, bounds[0]), min(y0, bounds[1]), max(x1, bounds[2]), max(y1, bounds[3]))
        self._show_view()

    def _show_view(self) -> None:
        """Limits that show ``self.view`` at equal scale and fill the axes: the view
        widened, about its centre, to the shape of the axes box."""
        x0, y0, x1, y1 = self.view
        box = self.ax.get_position()
        width, height = self.figure.get_size_inches()
        box_aspect = (box.width * width) / max(1e-9, box.height * height)     # width / height
        view_w, view_h = x1 - x0, y1 - y0
        if view_w / view_h < box_aspect:
            extra = (view_h * box_aspect - view_w) / 2
            x0, x1 = x0 - extra, x1 + extra
        else:
            extra = (view_w / box_aspect - view_h) / 2
            y0, y1 = y0 - extra, y1 + extra
        self.ax.set_xlim(x0, x1)
        self.ax.set_ylim(y0, y1)

    def update(self, cells: CellArrays, pose: Optional[Sequence[float]] = None,
               path: Optional[np.ndarray] = None, subtitle: str = "", loops=None) -> None:
        """Redraw: every ellipse, the robot at ``pose`` (x, y, yaw), ``path`` (P, 2) and the
        loop closures ``loops`` ([(xy of the old keyframe, xy of the new one)], red)."""
        if self.collection is not None:
            self.collection.remove()
        if loops is not None:
            self.loop_lines.set_segments([np.array([a, b]) for a, b in loops])
        offsets, widths, heights, angles = cells.ellipses(self.k)
        style = dict(facecolors=(*self.color, 0.25), edgecolors=(*self.color, 0.9), linewidths=0.6) if self.edges \
            else dict(facecolors=(*self.color, 0.55), edgecolors="none")
        self.collection = self._EllipseCollection(
            widths, heights, angles, units="xy", offsets=offsets, offset_transform=self.ax.transData, **style)
        self.ax.add_collection(self.collection)
        if path is not None and len(path):
            self.path_line.set_data(path[:, 0], path[:, 1])
        if self.robot_marker is not None:
            self.robot_marker.remove()
            self.robot_marker = None
        if pose is not None:
            x, y, yaw = pose
            self.robot_marker = self.ax.annotate(
                "", xy=(x + 0.5 * math.cos(yaw), y + 0.5 * math.sin(yaw)), xytext=(x, y),
                arrowprops=dict(arrowstyle="-|>", color="tab:red", linewidth=1.5))
        centre = (pose[0], pose[1]) if pose is not None else (
            tuple(offsets.mean(axis=0)) if len(offsets) else (0.0, 0.0))
        bounds = map_bounds(cells, self.k, margin=0.5)
        if path is not None and len(path):
            pb = (path[:, 0].min() - 0.5, path[:, 1].min() - 0.5, path[:, 0].max() + 0.5, path[:, 1].max() + 0.5)
            bounds = pb if bounds is None else (min(bounds[0], pb[0]), min(bounds[1], pb[1]),
                                                max(bounds[2], pb[2]), max(bounds[3], pb[3]))
        self._grow_view(bounds, centre)
        self.status.set_text(self._status_text(subtitle))

    def _dynamic(self):
        return [a for a in (self.collection, self.path_line, self.loop_lines, self.robot_marker, self.status)
                if a is not None]

    def draw_truth(self, segments: np.ndarray, circles: np.ndarray = None, color="0.55") -> None:
        """Draw the true surfaces under the map: (S, 4) segments and (M, 3) circles."""
        from matplotlib.collections import LineCollection

        if len(segments):
            self.ax.add_collection(LineCollection(segments.reshape(-1, 2, 2), colors=color, linewidths=0.7, zorder=0))
        if circles is not None and len(circles):
            self.ax.add_collection(self._EllipseCollection(
                2 * circles[:, 2], 2 * circles[:, 2], np.zeros(len(circles)), units="xy", offsets=circles[:, :2],
                offset_transform=self.ax.transData, facecolors="none", edgecolors=color, linewidths=0.7, zorder=0))

    def draw(self) -> None:
        """Draw now, without blocking.  While the view stays the same only the map, path,
        robot and status are drawn over a saved background (blitting); when it grows, the
        whole figure is drawn again."""
        canvas = self.figure.canvas
        key = (self.ax.get_xlim(), self.ax.get_ylim(), canvas.get_width_height())
        dynamic = self._dynamic()
        if not getattr(canvas, "supports_blit", False):
            canvas.draw_idle()
            canvas.flush_events()
            return
        if self._background is None or key != self._background_key:
            for artist in dynamic:
                artist.set_visible(False)
            canvas.draw()
            self._background = canvas.copy_from_bbox(self.figure.bbox)
            self._background_key = key
            for artist in dynamic:
                artist.set_visible(True)
        else:
            canvas.restore_region(self._background)
        for artist in dynamic:
            self.ax.draw_artist(artist)
        canvas.blit(self.figure.bbox)
        canvas.flush_events()

    def save(self, path: str, tight: bool = True) -> None:
        """Write a PNG atomically (a full drawing); ``tight``: cropped to what is drawn,
        else the whole window."""
        from .safe_write import checked_write

        with checked_write(path, "wb") as stream:
            self.figure.savefig(stream, format="png", bbox_inches="tight" if tight else None)

    def close(self) -> None:
        if self.offscreen:
            return
        import matplotlib.pyplot as plt

        plt.close(self.figure)


def save_map_png(path: str, cells: CellArrays, k: float = 3.0, pose=None, path_xy=None, title: str = "NDT map",
                 subtitle: str = "", truth=None, size_inches: float = 9.0) -> None:
    """One-shot picture of a map (with the true surfaces under it when ``truth`` is a
    ``Footprint``)."""
    figure = MapFigure(k=k, title=title, figsize=(size_inches, size_inches), dpi=110, edges=True, offscreen=True)
    try:
        if truth is not None:
            figure.draw_truth(truth.segments(), truth.circles)
        figure.update(cells, pose, path_xy)
        figure.ax.set_title(title + ("\n" + subtitle if subtitle else ""), fontsize=10)
        # Fit the view to the map (not the initial 10 m square) for a saved picture.
        bounds = map_bounds(cells, k, margin=0.5)
        if bounds is not None:
            figure.ax.set_xlim(bounds[0], bounds[2])
            figure.ax.set_ylim(bounds[1], bounds[3])
        figure.save(path)
    finally:
        figure.close()


def save_trajectory_png(path: str, reference_xy, estimate_xy, errors, title: str = "",
                        labels: Tuple[str, str] = ("truth", "estimate (aligned)")) -> None:
    """Two trajectories and the error between them: on the left the reference (grey)
    and the estimate (``estimate_xy`` (M, 2) m, matched pose by pose with
    ``reference_xy`` (M, 2), already aligned) coloured by ``errors`` (M,) [m]; on the
    right the error along the trajectory.  Written atomically."""
    from matplotlib import colormaps
    from matplotlib.collections import LineCollection

    reference_xy = np.asarray(reference_xy, dtype=float).reshape(-1, 2)
    estimate_xy = np.asarray(estimate_xy, dtype=float).reshape(-1, 2)
    errors = np.asarray(errors, dtype=float).reshape(-1)
    figure = offscreen_figure((13, 6), 100)
    ax, ax_error = figure.subplots(1, 2, gridspec_kw={"width_ratios": [3, 2]})
    ax.plot(reference_xy[:, 0], reference_xy[:, 1], "-", color="0.55", linewidth=1.2, label=labels[0], zorder=1)
    top = max(float(errors.max()) if len(errors) else 0.0, 1e-6)
    if len(estimate_xy) >= 2:
        segments = np.stack([estimate_xy[:-1], estimate_xy[1:]], axis=1)
        lines = LineCollection(segments, cmap="viridis", linewidths=1.6, zorder=2)
        lines.set_array(0.5 * (errors[:-1] + errors[1:]))
        lines.set_clim(0.0, top)
        ax.add_collection(lines)
        figure.colorbar(lines, ax=ax, fraction=0.046, pad=0.02).set_label("translation error [m]")
    ax.plot(*reference_xy[0], "o", color="0.3", markersize=5, zorder=3)
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    from matplotlib.lines import Line2D

    ax.legend([Line2D([], [], color="0.55", linewidth=1.2),
               Line2D([], [], color=colormaps["viridis"](0.5), linewidth=1.6),
               Line2D([], [], marker="o", color="0.3", linestyle="none", markersize=5)],
              [labels[0], labels[1] + ", coloured by its error", "start"], loc="best", fontsize=8)
    ax.grid(True, linewidth=0.3)
    ax_error.plot(np.arange(len(errors)), errors, "-", color="tab:blue", linewidth=1.0)
    ax_error.set_xlabel("pose (matched, in time order)")
    ax_error.set_ylabel("translation error after alignment [m]")
    ax_error.set_ylim(0, top * 1.05)
    ax_error.grid(True, linewidth=0.3)
    _save_figure(figure, path, title, 10)


def _save_figure(figure, path: str, title: str, title_size: int) -> None:
    """Title, lay out, write ``path`` atomically (checked as a PNG)."""
    from .safe_write import checked_write

    if title:
        figure.suptitle(title, fontsize=title_size)
    figure.tight_layout()
    with checked_write(path, "wb") as stream:
        figure.savefig(stream, format="png")


def save_comparison_png(path: str, panels, truth=None, title: str = "", k: float = 3.0, panel_size: float = 5.0) -> None:
    """Maps side by side, in the manner of the thesis's Fig. 3.9-3.12: ``panels`` is a
    list of (title, CellArrays, path (P, 2) or None); ``truth`` a Footprint drawn in grey
    under each.  Written atomically."""
    from matplotlib.collections import EllipseCollection, LineCollection

    bounds = truth.bounds() if truth is not None else None
    aspect = (bounds[2] - bounds[0]) / max(1e-9, bounds[3] - bounds[1]) if bounds else 1.0
    # Up to four panels in a row (two for wide worlds); more go on further rows.
    columns = min(len(panels), 2 if aspect >= 1.3 and len(panels) >= 4 else (3 if len(panels) > 4 else 4))
    rows = int(math.ceil(len(panels) / columns))
    width = panel_size * (1.4 if columns == 2 else 1.0)
    figure = offscreen_figure((width * columns, width / max(aspect, 0.5) * rows + 0.6), 110)
    axes = figure.subplots(rows, columns, squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (name, cells, path_xy) in zip(axes.flat, panels):
        if truth is not None:
            segments = truth.segments()
            if len(segments):
                ax.add_collection(LineCollection(segments.reshape(-1, 2, 2), colors="0.6", linewidths=0.6, zorder=0))
            if len(truth.circles):
                c = truth.circles
                ax.add_collection(EllipseCollection(2 * c[:, 2], 2 * c[:, 2], np.zeros(len(c)), units="xy",
                                                    offsets=c[:, :2], offset_transform=ax.transData,
                                                    facecolors="none", edgecolors="0.6", linewidths=0.6, zorder=0))
        offsets, widths, heights, angles = cells.ellipses(k)
        ax.add_collection(EllipseCollection(widths, heights, angles, units="xy", offsets=offsets,
                                            offset_transform=ax.transData, facecolors=(0.12, 0.35, 0.75, 0.25),
                                            edgecolors=(0.12, 0.35, 0.75, 0.9), linewidths=0.5))
        if path_xy is not None and len(path_xy):
            ax.plot(path_xy[:, 0], path_xy[:, 1], "-", color="tab:orange", linewidth=0.7)
        box = bounds or map_bounds(cells, k, 0.5)
        if box is not None:
            margin = 0.03 * max(box[2] - box[0], box[3] - box[1])
            ax.set_xlim(box[0] - margin, box[2] + margin)
            ax.set_ylim(box[1] - margin, box[3] + margin)
        ax.set_aspect("equal")
        ax.set_title(name, fontsize=9)
        ax.tick_params(labelsize=7)
    _save_figure(figure, path, title, 11)
