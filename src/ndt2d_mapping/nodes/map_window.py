"""The ``data_handle`` node's map window (matplotlib): every cell's ellipse, the path, the
robot, the loop closures, twice a second; the key ``s`` and its button save the map.
Without a display it writes PNG snapshots instead.  It lives in the main thread (Tk's);
everything else the node draws (the map's PNG on ~save_map) is drawn off screen."""
from __future__ import annotations

import os

import rospy

from ..viz import MapFigure, use_backend
from .publishers import every


class MapWindow:
    """The window (or, without a display, the PNG snapshots) of one node."""

    def __init__(self, robot):
        self.robot = robot
        node = robot.config.node
        self.backend = use_backend(node.show_window)
        rospy.loginfo("map window: matplotlib backend {}".format(self.backend))
        self.snapshot_path = os.path.splitext(robot.save_path)[0] + "_live.png"
        if self.backend == "Agg":
            rospy.logwarn("no display for the map window: writing PNG snapshots to {} every {} s instead".format(
                self.snapshot_path, node.snapshot_period))
        saving = {} if self.backend == "Agg" else dict(
            on_save=self._save, window_png=os.path.splitext(robot.save_path)[0] + "_window.png")
        self.figure = MapFigure(k=robot.config.cells.ellipse_sigma, title="NDT map ({}, {})".format(
            robot.config.preset, node.mode), **saving)
        self.refresh_due = every(1.0 / node.window_rate)
        self.snapshot_due = every(node.snapshot_period or 1e9)
        self.snapshot_due()       # the first snapshot after one period
        if self.backend != "Agg":
            import matplotlib.pyplot as plt

            plt.ion()
            plt.show(block=False)

    def _save(self):
        """The key s and the window's button: the map as ~save_map saves it."""
        written = self.robot.save()
        rospy.loginfo("map saved from the window: {}".format(", ".join(written.values())))
        return list(written.values())

    @property
    def interactive(self) -> bool:
        return self.backend != "Agg"

    def step(self) -> None:
        """Redraw when due; with a display, let the GUI handle its events for 50 ms
        (unlike plt.pause this does not force a full redraw)."""
        if self.refresh_due():
            self._redraw()
        if self.interactive:
            self.figure.figure.canvas.start_event_loop(0.05)

    def _redraw(self) -> None:
        with self.robot.lock:
            session = self.robot.session       # (~reset and ~deserialize_map replace it)
            session.update_map()
            cells = session.grid.parameters()
            path = session.path
            graph = session.backend.pose_graph()
            stats = session.statistics()
        loops = None
        if graph is not None:
            poses, edges = graph
            loops = [(poses[i, :2], poses[j, :2]) for i, j, kind in edges if kind == "loop"]
        status = "{} cells, {} scans used{}".format(stats["cells_drawn"], stats["scans_used"],
                                                    ", {} loop closures".format(len(loops)) if loops is not None
                                                    else "")
        self.figure.update(cells, path[-1] if len(path) else None, path[:, :2] if len(path) else None, status,
                           loops=loops)
        if self.backend != "Agg":
            self.figure.draw()
        elif self.robot.config.node.snapshot_period and self.snapshot_due():
            self.figure.save(self.snapshot_path)
