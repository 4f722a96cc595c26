"""run_experiments: the thesis's experiments, scored - every world × every preset, the
same route and seed, in-process (no ROS master), faster than real time.

    run_experiments                                   # all, writes docs/experiments.md + figures
    run_experiments --worlds obstacles --presets default thesis_unconstrained --no-write
"""
from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import time
from typing import Dict, List

from ..experiments import PRESETS, WORLDS, run_mapping

DOC = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", "..", "docs", "experiments.md"))
COLUMNS = [
    ("route_time", "time [s]", "{:.0f}"),
    ("cells", "cells", "{:d}"),
    ("precision_5cm", "≤5 cm", "{:.1%}"),
    ("precision_10cm", "≤10 cm", "{:.1%}"),
    ("mean_distance", "mean [m]", "{:.3f}"),
    ("p95_distance", "p95 [m]", "{:.3f}"),
    ("coverage", "coverage", "{:.1%}"),
    ("orientation_error_deg", "orient. [°]", "{:.2f}"),
    ("ghosts", "ghosts", "{:.1%}"),
    ("memory_ratio", "grid/map bytes", "{:.1f}×"),
]


def _run(job) -> Dict[str, object]:
    world, preset, seed, odometry, figures = job
    from dataclasses import replace

    from ..sim.config import SimulatorConfig

    sim_config = replace(SimulatorConfig(), seed=seed, odometry_source=odometry)
    result = run_mapping(world, preset, seed=seed, sim_config=sim_config)
    row = dict(result.scores.as_dict())
    row.update(world=world, preset=preset, route_time=result.route_time, finished=result.finished,
               stop_and_scan=result.stop_and_scan, wall_time=result.wall_time,
               real_time_factor=result.real_time_factor)
    if figures:
        cells = result.session.grid.parameters()
        row["_panel"] = (cells, result.session.path[:, :2] if len(result.session.path) else None)
    return row


def fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    return spec.format(int(value) if "d}" in spec else value)


def markdown_table(rows: List[Dict[str, object]]) -> str:
    head = "| world | preset | motion | " + " | ".join(label for _, label, _ in COLUMNS) + " |"
    rule = "|" + "---|" * (3 + len(COLUMNS))
    lines = [head, rule]
    for row in rows:
        motion = "stop and scan" if row["stop_and_scan"] else "continuous"
        lines.append("| {} | {} | {} | ".format(row["world"], row["preset"], motion)
                     + " | ".join(fmt(row.get(key), spec) for key, _, spec in COLUMNS) + " |")
    return "\n".join(lines)


def findings(rows: List[Dict[str, object]]) -> List[str]:
    """The thesis's findings and the default's claim, checked against the numbers."""
    out = []
    by = {(r["world"], r["preset"]): r for r in rows}
    for world in sorted({r["world"] for r in rows}):
        u, c, s, d = (by.get((world, p)) for p in PRESETS)
        if u and c:
            doubled = u["ghosts"] > c["ghosts"] and u["precision_10cm"] < c["precision_10cm"]
            out.append("- **{}**: unconstrained vs constrained - ghosts {} vs {}, within 10 cm {} vs {}: {}".format(
                world, fmt(u["ghosts"], "{:.1%}"), fmt(c["ghosts"], "{:.1%}"), fmt(u["precision_10cm"], "{:.1%}"),
                fmt(c["precision_10cm"], "{:.1%}"),
                "the thesis's doubled walls while rotating show, and the constraints remove them" if doubled
                else "the thesis's finding does NOT show here"))
        if s and c:
            # Lower is better for distances and ghosts, higher for shares.
            contest = [("precision_5cm", True), ("precision_10cm", True), ("p95_distance", False), ("ghosts", False)]
            wins = sum(1 for k, high in contest if (s[k] >= c[k] - 1e-9 if high else s[k] <= c[k] + 1e-9))
            out.append("  - stationary vs constrained: within 5 cm {} vs {}, p95 {} vs {} m, ghosts {} vs {}; as good or "
                       "better on {} of 4 accuracy scores, at {} s of mapping instead of {} s".format(
                           fmt(s["precision_5cm"], "{:.1%}"), fmt(c["precision_5cm"], "{:.1%}"),
                           fmt(s["p95_distance"], "{:.3f}"), fmt(c["p95_distance"], "{:.3f}"),
                           fmt(s["ghosts"], "{:.1%}"), fmt(c["ghosts"], "{:.1%}"), wins,
                           fmt(s["route_time"], "{:.0f}"), fmt(c["route_time"], "{:.0f}")))
        if d and s:
            tolerance = 0.01
            keys = ("precision_10cm", "coverage")
            matches = all(d[k] >= s[k] - tolerance for k in keys) and d["ghosts"] <= s["ghosts"] + tolerance
            out.append("  - default (driving continuously) vs stationary: within 10 cm {} vs {}, coverage {} vs {}, "
                       "ghosts {} vs {}, time {} s vs {} s: {}".format(
                           fmt(d["precision_10cm"], "{:.1%}"), fmt(s["precision_10cm"], "{:.1%}"),
                           fmt(d["coverage"], "{:.1%}"), fmt(s["coverage"], "{:.1%}"), fmt(d["ghosts"], "{:.1%}"),
                           fmt(s["ghosts"], "{:.1%}"), fmt(d["route_time"], "{:.0f}"), fmt(s["route_time"], "{:.0f}"),
                           "matches or beats it (tolerance 1 point)" if matches else "does NOT match it"))
            if d["precision_5cm"] < s["precision_5cm"] - tolerance:
                out.append("    (within 5 cm the default is lower: {} vs {}; see the note on corner cells)".format(
                    fmt(d["precision_5cm"], "{:.1%}"), fmt(s["precision_5cm"], "{:.1%}")))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="run_experiments", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--worlds", nargs="+", default=list(WORLDS), choices=WORLDS)
    p.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--odometry", choices=("world", "encoders"), default="world",
                   help="world: the true pose, as the thesis's Gazebo odometry (default); encoders: the wheel "
                        "encoders with the simulator's default noise")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="runs in parallel (default: %(default)s)")
    p.add_argument("--output", default=DOC, help="markdown file to write (default: docs/experiments.md)")
    p.add_argument("--no-write", action="store_true", help="print the table only")
    p.add_argument("--json", help="also write the rows as JSON to this file")
    args = p.parse_args(argv)
    jobs = [(w, preset, args.seed, args.odometry, not args.no_write) for w in args.worlds for preset in args.presets]
    started = time.perf_counter()
    rows = []
    print("running {} experiments ({} at a time)...".format(len(jobs), args.jobs), file=sys.stderr)
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        for done, row in enumerate(pool.imap(_run, jobs), 1):
            rows.append(row)
            print("  [{}/{}] {:<14} {:<21} {:>5.0f} s of driving in {:>5.1f} s ({:.0f}x real time)".format(
                done, len(jobs), row["world"], row["preset"], row["route_time"], row["wall_time"],
                row["real_time_factor"]), file=sys.stderr)
    table = markdown_table(rows)
    notes = findings(rows)
    print(table)
    print("\n".join(notes))
    print("total {:.0f} s".format(time.perf_counter() - started), file=sys.stderr)
    if args.json:
        with open(args.json, "w") as stream:
            json.dump([{k: v for k, v in r.items() if not k.startswith("_")} for r in rows], stream, indent=2)
    if not args.no_write:
        write_document(args, rows, table, notes)
    return 0


def write_document(args, rows, table, notes) -> None:
    from ..mapfile import atomic_write
    from ..sim.robot_description import process_xacro, read_drive_geometry
    from ..sim.worlds import resolve_world
    from ..viz import save_comparison_png

    folder = os.path.dirname(os.path.abspath(args.output))
    figures = os.path.join(folder, "figures")
    os.makedirs(figures, exist_ok=True)
    height = read_drive_geometry(process_xacro()).laser_offset[2]
    images = []
    for world in args.worlds:
        panels = [("{}{}".format(r["preset"], " (stop and scan)" if r["stop_and_scan"] else ""), *r["_panel"])
                  for r in rows if r["world"] == world and "_panel" in r]
        if panels:
            name = "experiments_{}.png".format(world)
            footprint = resolve_world(world)[0].footprint(height)
            save_comparison_png(os.path.join(figures, name), panels, footprint,
                                "{}: the same route, seed {}, true surfaces in grey".format(world, args.seed))
            images.append((world, "figures/" + name))
    command = "make experiments" if args.output == DOC else "run_experiments " + " ".join(sys.argv[1:])
    text = [
        "# The thesis's experiments, scored",
        "",
        "Generated by `{}` (`scripts/run_experiments`; deterministic: seed {}, odometry `{}`). Every preset drives "
        "the same route of its world (`config/routes/`) in the same in-process simulator and mapping code as the "
        "ROS nodes; `thesis_stationary` stops to scan every 1 m and at each waypoint (the thesis's protocol), "
        "the others drive continuously and turn on the spot at waypoints. Scores: `ndt2d_mapping.metrics` "
        "(README, \"Scoring maps\").".format(command, args.seed, args.odometry),
        "",
        table,
        "",
        "Columns: *time* - simulated seconds to drive the route (mapping time); *≤5 cm*, *≤10 cm* - share of cell "
        "means within that distance of a true surface; *mean*, *p95* - that distance; *coverage* - share of the "
        "surface the laser could see that lies inside some cell's 3σ ellipse; *orient.* - median angle between "
        "elongated cells and the true surface; *ghosts* - share of cells with no true surface inside (doubled "
        "walls); *grid/map bytes* - a 0.05 m occupancy grid of the same area against the map's bytes.",
        "",
        "## What the numbers say",
        "",
    ] + notes + [
        "",
        "Note on corner cells: a cell holding two surfaces (a corner, both faces of a thin wall) has its exact mean "
        "between them, off both; the `thesis` and `window` modes keep only the latest batch of points, which often "
        "comes from one face. This, not misplaced points, is what lowers the default's share within 5 cm.",
        "",
    ]
    for world, image in images:
        text += ["## {}".format(world), "", "![{}]({})".format(world, image), ""]
    with atomic_write(args.output) as stream:
        stream.write("\n".join(text))
    print("wrote {} and {} figures in {}".format(args.output, len(images), figures), file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
