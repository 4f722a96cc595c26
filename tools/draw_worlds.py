#!/usr/bin/env python3
"""Draw the shipped worlds from above (the laser's cut at its height), with their spawn
pose and mapping route: docs/figures/world_<name>.png.  python tools/draw_worlds.py"""
import math
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import EllipseCollection, PolyCollection  # noqa: E402

from ndt2d_mapping.safe_write import checked_write  # noqa: E402
from ndt2d_mapping.route import load_route, route_length  # noqa: E402
from ndt2d_mapping.sim.robot_description import process_xacro, read_drive_geometry  # noqa: E402
from ndt2d_mapping.sim.worlds import resolve_world, shipped_worlds  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def main() -> int:
    height = read_drive_geometry(process_xacro()).laser_offset[2]
    out = os.path.join(ROOT, "docs", "figures")
    os.makedirs(out, exist_ok=True)
    for name, entry in shipped_worlds().items():
        world, spawn = resolve_world(name)
        footprint = world.footprint(height)
        _, waypoints = load_route(name)
        xmin, ymin, xmax, ymax = footprint.bounds()
        scale = 7.0 / max(xmax - xmin, ymax - ymin)
        fig, ax = plt.subplots(figsize=(max(3.0, (xmax - xmin) * scale) + 1, max(3.0, (ymax - ymin) * scale) + 1), dpi=110)
        ax.add_collection(PolyCollection(footprint.polygons, facecolors="0.35", edgecolors="0.2", linewidths=0.3))
        if len(footprint.circles):
            c = footprint.circles
            ax.add_collection(EllipseCollection(2 * c[:, 2], 2 * c[:, 2], [0] * len(c), units="xy", offsets=c[:, :2],
                                                offset_transform=ax.transData, facecolors="0.35"))
        ax.plot(waypoints[:, 0], waypoints[:, 1], "-", color="tab:orange", linewidth=1.0, label="route")
        ax.annotate("", xy=(spawn[0] + 0.8 * math.cos(spawn[2]), spawn[1] + 0.8 * math.sin(spawn[2])),
                    xytext=spawn[:2], arrowprops=dict(arrowstyle="-|>", color="tab:red", linewidth=1.5))
        ax.set_aspect("equal")
        ax.set_xlim(xmin - 0.5, xmax + 0.5)
        ax.set_ylim(ymin - 0.5, ymax + 0.5)
        ax.set_title("{}: {} shapes, route {:.0f} m (cut at z = {:.2f} m)".format(
            name, len(world.primitives), route_length(waypoints), height), fontsize=9)
        ax.tick_params(labelsize=7)
        fig.tight_layout()
        path = os.path.join(out, "world_{}.png".format(name))
        with checked_write(path, "wb") as stream:
            fig.savefig(stream, format="png")
        plt.close(fig)
        print("wrote " + os.path.relpath(path, ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main())
