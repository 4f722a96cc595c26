"""run_experiments: the thesis's experiments and SLAM, scored - every world × preset ×
odometry, the same route and seed, in-process (no ROS master), faster than real time;
and SLAM on recorded logs with drifting odometry.

    run_experiments                                   # the simulated worlds: docs/experiments.md + figures
    run_experiments --worlds rooms --presets default --odometry moderate --no-write
    run_experiments --logs ../shared/datasets/*.log.gz  # the logs' section of docs/experiments.md
"""
from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from typing import Dict, List

from .. import reports
from ..reports import formatted, replace_section, rows
from ..resources import package_path
from ..experiments import ODOMETRY, PRESETS, WORLDS, run_mapping

DOC = package_path("docs", "experiments.md")
COLUMNS = rows("route_time", "cells", "precision_5cm", "precision_10cm", "mean_distance", "p95_distance", "coverage",
               "orientation_error_deg", "ghosts", "memory_ratio", "ate", "loops_closed", short=True)
THESIS_PRESETS = ("thesis_unconstrained", "thesis_constrained", "thesis_stationary")
# The default set of runs: the thesis's presets with perfect odometry (the true pose, as
# Gazebo's diff drive plugin reports it by default: the thesis's setting), known_poses and
# default (SLAM) with it and with the moderate (formerly realistic) and bad wheel odometry.
DEFAULT_RUNS = [(preset, "world") for preset in THESIS_PRESETS] + \
    [(preset, odometry) for odometry in ("world", "moderate", "bad") for preset in ("known_poses", "default")]
SIM_BEGIN, SIM_END = "<!-- simulated worlds: begin -->", "<!-- simulated worlds: end -->"
LOGS_BEGIN, LOGS_END = "<!-- recorded logs: begin -->", "<!-- recorded logs: end -->"


def _run(job) -> Dict[str, object]:
    world, preset, seed, odometry, figures = job
    result = run_mapping(world, preset, seed=seed, odometry=odometry)
    row = dict(result.scores.as_dict())
    row.update(world=world, preset=preset, odometry=odometry, route_time=result.route_time, finished=result.finished,
               stop_and_scan=result.stop_and_scan, wall_time=result.wall_time,
               real_time_factor=result.real_time_factor, ate=result.ate, loops_closed=result.loops_closed)
    if figures:
        cells = result.session.grid.parameters()
        row["_panel"] = (cells, result.session.path[:, :2] if len(result.session.path) else None)
    return row


def markdown_table(records: List[Dict[str, object]]) -> str:
    records = [dict(r, motion="stop and scan" if r["stop_and_scan"] else "continuous") for r in records]
    return reports.markdown_table(records, [("world", "world"), ("preset", "preset"), ("odometry", "odometry"),
                                            ("motion", "motion")], COLUMNS)


def findings(rows: List[Dict[str, object]]) -> List[str]:
    """The thesis's findings and the default's claim, checked against the numbers."""
    out = []
    by = {(r["world"], r["preset"], r["odometry"]): r for r in rows}
    for world in sorted({r["world"] for r in rows}):
        u, c, s = (by.get((world, p, "world")) for p in THESIS_PRESETS)
        d = by.get((world, "known_poses", "world"))
        if u and c:
            doubled = u["ghosts"] > c["ghosts"] and u["precision_10cm"] < c["precision_10cm"]
            out.append("- **{}**: unconstrained vs constrained - ghosts {} vs {}, within 10 cm {} vs {}: {}".format(
                world, formatted(u["ghosts"], "{:.1%}"), formatted(c["ghosts"], "{:.1%}"), formatted(u["precision_10cm"], "{:.1%}"),
                formatted(c["precision_10cm"], "{:.1%}"),
                "the thesis's doubled walls while rotating show, and the constraints remove them" if doubled
                else "the thesis's finding does NOT show here"))
        if s and c:
            # Lower is better for distances and ghosts, higher for shares.
            contest = [("precision_5cm", True), ("precision_10cm", True), ("p95_distance", False), ("ghosts", False)]
            wins = sum(1 for k, high in contest if (s[k] >= c[k] - 1e-9 if high else s[k] <= c[k] + 1e-9))
            out.append("  - stationary vs constrained: within 5 cm {} vs {}, p95 {} vs {} m, ghosts {} vs {}; as good or "
                       "better on {} of 4 accuracy scores, at {} s of mapping instead of {} s".format(
                           formatted(s["precision_5cm"], "{:.1%}"), formatted(c["precision_5cm"], "{:.1%}"),
                           formatted(s["p95_distance"], "{:.3f}"), formatted(c["p95_distance"], "{:.3f}"),
                           formatted(s["ghosts"], "{:.1%}"), formatted(c["ghosts"], "{:.1%}"), wins,
                           formatted(s["route_time"], "{:.0f}"), formatted(c["route_time"], "{:.0f}")))
        if d and s:
            tolerance = 0.01
            keys = ("precision_10cm", "coverage")
            matches = all(d[k] >= s[k] - tolerance for k in keys) and d["ghosts"] <= s["ghosts"] + tolerance
            out.append("  - known_poses (driving continuously) vs stationary: within 10 cm {} vs {}, coverage {} vs {}, "
                       "ghosts {} vs {}, time {} s vs {} s: {}".format(
                           formatted(d["precision_10cm"], "{:.1%}"), formatted(s["precision_10cm"], "{:.1%}"),
                           formatted(d["coverage"], "{:.1%}"), formatted(s["coverage"], "{:.1%}"), formatted(d["ghosts"], "{:.1%}"),
                           formatted(s["ghosts"], "{:.1%}"), formatted(d["route_time"], "{:.0f}"), formatted(s["route_time"], "{:.0f}"),
                           "matches or beats it (tolerance 1 point)" if matches else "does NOT match it"))
            if d["precision_5cm"] < s["precision_5cm"] - tolerance:
                out.append("    (within 5 cm known_poses is lower: {} vs {}; see the note on corner cells)".format(
                    formatted(d["precision_5cm"], "{:.1%}"), formatted(s["precision_5cm"], "{:.1%}")))
        for odometry in ("world", "none", "ideal", "low", "moderate", "realistic", "bad"):
            k, slam = by.get((world, "known_poses", odometry)), by.get((world, "default", odometry))
            if k and slam:
                out.append("  - {} odometry: known_poses (the odometry trusted) within 10 cm {}, ghosts {}, ATE {} m; "
                           "default (SLAM) within 10 cm {}, ghosts {}, ATE {} m, {} loop closures".format(
                               odometry, formatted(k["precision_10cm"], "{:.1%}"), formatted(k["ghosts"], "{:.1%}"),
                               formatted(k["ate"], "{:.3f}"), formatted(slam["precision_10cm"], "{:.1%}"),
                               formatted(slam["ghosts"], "{:.1%}"), formatted(slam["ate"], "{:.3f}"), slam["loops_closed"]))
    return out


class Eta:
    """Elapsed time and an estimate of what is left, from jobs of known relative cost
    (``weights``: a world's route length, a log's size) done so far."""

    def __init__(self, weights):
        self.weights = [float(w) if w and w > 0 else 1.0 for w in weights]
        self.total = sum(self.weights)
        self.done = 0.0
        self.started = time.perf_counter()

    def step(self, index: int) -> str:
        """Job ``index`` finished: "12 s elapsed, about 40 s left (eta 16:42)"."""
        self.done += self.weights[index]
        elapsed = time.perf_counter() - self.started
        left = elapsed * (self.total - self.done) / self.done if self.done else float("nan")
        if self.done >= self.total:
            return "{} elapsed, done".format(_duration(elapsed))
        return "{} elapsed, about {} left (eta {})".format(_duration(elapsed), _duration(left),
                                                          time.strftime("%H:%M", time.localtime(time.time() + left)))


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    return "{} min {:02d} s".format(seconds // 60, seconds % 60) if seconds >= 60 else "{} s".format(seconds)


def _route_weight(world: str) -> float:
    """The length of a world's route (m): what an experiment on it costs, relatively."""
    try:
        from ..route import load_route, route_length

        return route_length(load_route(world)[1])
    except Exception:  # noqa: BLE001 - only an estimate
        return 1.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="run_experiments", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--worlds", nargs="+", default=list(WORLDS), choices=WORLDS)
    p.add_argument("--presets", nargs="+", choices=PRESETS,
                   help="presets to run (default: the thesis's with the true pose as odometry, known_poses and "
                        "default with it and at moderate and bad odometry)")
    p.add_argument("--odometry", nargs="+", choices=ODOMETRY + ("encoders",),
                   help="odometry of the runs: world (the true pose, as the thesis's Gazebo), none (the wheel "
                        "encoders without noise), low, moderate, bad (the package's odometry levels; ideal and "
                        "realistic: aliases of none and moderate); encoders = moderate (default: see --presets)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), help="runs in parallel (default: %(default)s)")
    p.add_argument("--output", default=DOC, help="markdown file to write (default: docs/experiments.md)")
    p.add_argument("--no-write", action="store_true", help="print the table only")
    p.add_argument("--json", help="also write the rows as JSON to this file")
    p.add_argument("--logs", nargs="+", metavar="CORRECTED_LOG",
                   help="instead: SLAM on these corrected CARMEN logs, made raw at odometry none, moderate and bad "
                        "(corrupt_odometry, seed 1), with known_poses and default")
    args = p.parse_args(argv)
    started = time.perf_counter()
    if args.logs:
        return run_logs(args, started)
    if args.presets is None and args.odometry is None:
        runs = list(DEFAULT_RUNS)
    else:
        odometry = ["moderate" if o == "encoders" else o for o in (args.odometry or ["world"])]
        runs = [(preset, o) for o in odometry for preset in (args.presets or PRESETS)]
    jobs = [(w, preset, args.seed, odometry, not args.no_write) for w in args.worlds for preset, odometry in runs]
    rows = []
    print("running {} experiments ({} at a time)...".format(len(jobs), args.jobs), file=sys.stderr)
    eta = Eta([_route_weight(job[0]) for job in jobs])
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        for done, row in enumerate(pool.imap(_run, jobs), 1):
            rows.append(row)
            print("  [{}/{}] {:<14} {:<21} {:<9} {:>5.0f} s of driving in {:>5.1f} s ({:.0f}x real time); {}".format(
                done, len(jobs), row["world"], row["preset"], row["odometry"], row["route_time"], row["wall_time"],
                row["real_time_factor"], eta.step(done - 1)), file=sys.stderr, flush=True)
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


def run_logs(args, started: float) -> int:
    """The recorded logs' experiments, one run at a time (so that scans/s is not shared)."""
    from ..log_experiments import LOG_LEVELS, LOG_PRESETS, markdown_table as log_table, run_log

    for path in args.logs:
        if not os.path.isfile(path):
            print("run_experiments: error: {}: no such file".format(path), file=sys.stderr)
            return 2
    jobs = [(path, level, preset) for path in args.logs for level in LOG_LEVELS for preset in LOG_PRESETS]
    rows = []
    eta = Eta([os.path.getsize(path) for path, _, _ in jobs])
    for done, (path, level, preset) in enumerate(jobs, 1):
        row = run_log(path, level, preset)
        rows.append(row)
        print("  [{}/{}] {:<16} {:<9} {:<12} ATE {:.3f} m, relation {:.3f} m / {:.2f} deg, {:.0f} scans/s; {}".format(
            done, len(jobs), row["log"], level, preset, row["ate"], row["relation_m"], row["relation_deg"],
            row["scans_per_second"], eta.step(done - 1)), file=sys.stderr, flush=True)
    table = log_table(rows)
    print(table)
    print("total {:.0f} s".format(time.perf_counter() - started), file=sys.stderr)
    if args.json:
        with open(args.json, "w") as stream:
            json.dump(rows, stream, indent=2)
    if not args.no_write:
        names = ", ".join(os.path.basename(path) for path in args.logs)
        text = [
            "## SLAM on recorded logs",
            "",
            "Generated by `run_experiments --logs {}` (the logs are not part of the repository). Each corrected log "
            "(poses from a SLAM back end: a ground truth good to a few centimetres) is made raw by `corrupt_odometry` "
            "(seed 1) at odometry `none` (the poses kept), `moderate` and `bad` (README, \"corrupt_odometry\"), then "
            "mapped by `build_map` with `known_poses` (the odometry trusted) and `default` (SLAM). *ATE*: RMS error of "
            "the laser poses after SE(2) alignment; *relation*: mean translational and rotational error of the "
            "relative poses between scans i and i+k, k = 1, 2, 5, 10 together (Kümmerle et al. 2009); *held-out*: "
            "share of the odd scans' points inside a 3σ ellipse of the map of the even scans, each at its estimated "
            "pose; *loops*: loop closures kept; *scans/s*: the whole build, reading included, on this machine.".format(
                names),
            "",
            table,
            "",
        ]
        _replace_section(args.output, LOGS_BEGIN, LOGS_END, "\n".join(text))
        print("wrote the logs' section of {}".format(args.output), file=sys.stderr)
    return 0


def _replace_section(path: str, begin: str, end: str, body: str) -> None:
    replace_section(path, begin, end, body, "# Experiments, scored\n\n")


def write_document(args, rows, table, notes) -> None:
    from ..sim.robot_description import process_xacro, read_drive_geometry
    from ..sim.worlds import resolve_world
    from ..viz import save_comparison_png

    folder = os.path.dirname(os.path.abspath(args.output))
    figures = os.path.join(folder, "figures")
    os.makedirs(figures, exist_ok=True)
    height = read_drive_geometry(process_xacro()).laser_offset[2]
    images = []
    for world in args.worlds:
        panels = [("{}{}, {} odometry".format(r["preset"], " (stop and scan)" if r["stop_and_scan"] else "",
                                              r["odometry"]), *r["_panel"])
                  for r in rows if r["world"] == world and "_panel" in r]
        if panels:
            name = "experiments_{}.png".format(world)
            footprint = resolve_world(world)[0].footprint(height)
            save_comparison_png(os.path.join(figures, name), panels, footprint,
                                "{}: the same route, seed {}, true surfaces in grey".format(world, args.seed))
            images.append((world, "figures/" + name))
    command = "make experiments" if args.output == DOC else "run_experiments " + " ".join(sys.argv[1:])
    text = [
        "## The thesis's experiments and SLAM in the simulated worlds",
        "",
        "Generated by `{}` (`scripts/run_experiments`; deterministic: seed {}). Every preset drives "
        "the same route of its world (`config/routes/`) in the same in-process simulator and mapping code as the "
        "ROS nodes; `thesis_stationary` stops to scan every 1 m and at each waypoint (the thesis's protocol), "
        "the others drive continuously and turn on the spot at waypoints. *odometry*: `world` - the true pose (the "
        "thesis's setting: Gazebo's diff drive reports it by default), `moderate` (formerly `realistic`), `bad` - the "
        "simulator's wheel odometry at those levels (README, \"Odometry levels\"). Scores: `ndt2d_mapping.metrics` "
        "(README, \"Scoring maps\").".format(command, args.seed),
        "",
        table,
        "",
        "Columns: *time* - simulated seconds to drive the route (mapping time); *≤5 cm*, *≤10 cm* - share of cell "
        "means within that distance of a true surface; *mean*, *p95* - that distance; *coverage* - share of the "
        "surface the laser could see that lies inside some cell's 3σ ellipse; *orient.* - median angle between "
        "elongated cells and the true surface; *ghosts* - share of cells with no true surface inside (doubled "
        "walls); *grid/map bytes* - a 0.05 m occupancy grid of the same area against the map's bytes; *ATE* - RMS "
        "distance of the estimated laser poses from the true ones, in the world frame (no alignment); *loops* - loop "
        "closures kept.",
        "",
        "## What the numbers say",
        "",
    ] + notes + [
        "",
        "Note on corner cells: a cell holding two surfaces (a corner, two chair legs, both faces of a thin wall) has "
        "its exact mean between them, off both; the `thesis` and `window` modes keep only the latest batch of "
        "points, which often comes from one face. `known_poses` and `default` draw such a mixed cell as its "
        "quarters (`split_mixed_cells`, README, \"Mixed cells\"), but the two faces of a wall thinner than a "
        "quarter (0.25 m) stay in one ellipse.",
        "",
    ]
    for world, image in images:
        text += ["## {}".format(world), "", "![{}]({})".format(world, image), ""]
    _replace_section(args.output, SIM_BEGIN, SIM_END, "\n".join(text))
    print("wrote {} and {} figures in {}".format(args.output, len(images), figures), file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
