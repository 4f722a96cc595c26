"""evaluate_map: put numbers on a map.

    evaluate_map maps/rooms.yaml                             # the map's own facts: cells, keyframes, extent, ...
    evaluate_map maps/obstacles.yaml --world obstacles       # against the world's true surfaces
    evaluate_map --log csail-corrected.log.gz                # real data: even scans build, odd ones score
    evaluate_map maps/rooms.yaml --world rooms --json
    evaluate_map --trajectory truth.tum est.tum              # ATE and relation error of a trajectory (TUM files)
    evaluate_map --trajectory truth.tum est.tum --plot ate.png
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Dict

from ..errors import ConfigError, LogFormatError, MapFileError, TrajectoryError, WorldError
from .common import json_safe
from ..presets import DEFAULT_PRESET, load_preset
from ..reports import rows, text_table

# (key, label, format) of the ground-truth and held-out tables.
TRUTH_ROWS = rows("cells", "precision_5cm", "precision_10cm", "mean_distance", "p95_distance", "coverage",
                  "orientation_error_deg", "ghosts", "map_bytes", "occupancy_bytes", "memory_ratio")
HELD_OUT_ROWS = rows("points", "inside_share", "mean_score")
table = text_table


def trajectory_report(evaluation) -> str:
    """The ATE and relation-error tables of a :class:`~ndt2d_mapping.trajectory.TrajectoryEvaluation`."""
    from ..trajectory import association_problem

    a, association = evaluation.absolute, evaluation.association
    lines = ["{} (estimate) against {} (reference)".format(evaluation.estimate.source, evaluation.reference.source),
             "  " + association.describe()]
    if association.matched < 0.5 * min(association.reference_count, association.estimate_count):
        lines.append("  (few matched: {})".format(association_problem(evaluation.reference, evaluation.estimate,
                                                                      association)))
    lines += ["  alignment (SE(2), estimate onto reference): x {:+.3f} m, y {:+.3f} m, yaw {:+.2f} deg".format(
                 a.alignment[0], a.alignment[1], math.degrees(a.alignment[2])),
             "absolute trajectory error (ATE), {} poses:".format(a.count),
             "  translation [m]:   RMSE {:.4f}   mean {:.4f}   median {:.4f}   max {:.4f}   std {:.4f}".format(
                 a.rmse, a.mean, a.median, a.max, a.std),
             "  rotation [deg]:    RMSE {:.3f}   mean {:.3f}   max {:.3f}".format(
                 a.rotation_rmse_deg, a.rotation_mean_deg, a.rotation_max_deg),
             "relation error (Kuemmerle et al. 2009; pairs i, i+k of matched poses):",
             "  {:>5} {:>7} {:>14} {:>14} {:>14} {:>16} {:>16} {:>16}".format(
                 "k", "pairs", "trans mean [m]", "trans RMSE [m]", "trans max [m]", "rot mean [deg]",
                 "rot RMSE [deg]", "rot max [deg]")]
    for r in evaluation.relations:
        if not r.pairs:
            lines.append("  {:>5} {:>7} {:>14}".format(r.label, 0, "n/a"))
            continue
        lines.append("  {:>5} {:>7} {:>14.4f} {:>14.4f} {:>14.4f} {:>16.3f} {:>16.3f} {:>16.3f}".format(
            r.label, r.pairs, r.translation_mean, r.translation_rmse, r.translation_max, r.rotation_mean_deg,
            r.rotation_rmse_deg, r.rotation_max_deg))
    return "\n".join(lines)


def evaluate_trajectories(truth_path: str, estimate_path: str, max_diff, steps, align: bool = True,
                          plot: str = None):
    """Read two TUM files and compare them (``max_diff`` None: half the truth's median
    spacing); with ``plot`` also draw them (PNG)."""
    from ..trajectory import evaluate, read_tum

    evaluation = evaluate(read_tum(truth_path), read_tum(estimate_path), max_diff, steps, align)
    if plot:
        from ..viz import save_trajectory_png, use_backend

        use_backend(False)
        a = evaluation.absolute
        reference = evaluation.reference.poses[evaluation.association.reference_indices]
        save_trajectory_png(plot, reference[:, :2], a.aligned[:, :2], a.translation_errors,
                            title="{} against {}: ATE RMSE {:.3f} m, {} poses".format(
                                estimate_path, truth_path, a.rmse, a.count),
                            labels=("truth", "estimate, aligned" if align else "estimate"))
    return evaluation


def evaluate_against_world(map_path: str, world: str, height: float = None) -> Dict[str, float]:
    from ..experiments import score_world
    from ..mapfile import load_map
    from ..sim.robot_description import process_xacro, read_drive_geometry
    from ..sim.worlds import resolve_world

    loaded = load_map(map_path)
    world_obj, _ = resolve_world(world)
    if height is None:
        height = read_drive_geometry(process_xacro()).laser_offset[2]
    if not len(loaded.trajectory):
        raise MapFileError("{}: the map has no trajectory, so the visible surface (coverage) is unknown; maps saved "
                           "by this version carry one".format(map_path))
    return score_world(loaded.grid, loaded.config, world_obj, loaded.trajectory, height).as_dict()


def map_facts(map_path: str) -> Dict[str, object]:
    """What a map file holds, without a world to score it against: cells, keyframes,
    loop closures, extent, bytes, frame, preset, when and by which session it was made,
    and the statistics saved with it."""
    import os

    import numpy as np

    from ..mapfile import load_map, read_header
    from ..occupancy import map_bounds

    loaded = load_map(map_path)
    header = read_header(map_path) or {}
    config = loaded.config
    cells = loaded.grid.parameters()
    bounds = map_bounds(cells, config.cells.ellipse_sigma)
    state = loaded.slam_state
    path = np.asarray(loaded.trajectory, dtype=float).reshape(-1, 3)
    stats = dict(loaded.statistics or {})
    facts = {
        "map": map_path, "format": "{} version {}".format(header.get("format", "ndt2d_map"), loaded.version),
        "frame": loaded.frame_id, "preset": config.preset, "backend": config.backend,
        "cell_size": config.cells.cell_size, "cell_update": config.cells.cell_update,
        "created": header.get("created"), "session": (header.get("session") or {}).get("id"),
        "cells": len(loaded.grid), "cells_drawn": len(cells),
        "keyframes": None if state is None else int(len(state["poses"])),
        "loop_closures": None if state is None else int(sum(1 for kind in state["edge_kinds"] if kind == "loop")),
        "extent_m": None if bounds is None else [round(bounds[2] - bounds[0], 2), round(bounds[3] - bounds[1], 2)],
        "bounds_m": None if bounds is None else [round(v, 2) for v in bounds],
        "path_m": round(float(np.hypot(*np.diff(path[:, :2], axis=0).T).sum()), 2) if len(path) > 1 else 0.0,
        "file_bytes": os.path.getsize(map_path), "map_bytes": loaded.grid.nbytes(),
        "keyframe_points": None if state is None else int(np.sum(state["point_counts"])),
        "statistics": stats,
    }
    return facts


def facts_report(facts: Dict[str, object]) -> str:
    """:func:`map_facts` as lines for the terminal."""
    stats = facts["statistics"]
    skipped = ", ".join("{} {}".format(v, k) for k, v in sorted((stats.get("scans_skipped") or {}).items())) or "none"
    extent = facts["extent_m"]
    lines = [
        ("file", "{} ({}, {:,} bytes)".format(facts["map"], facts["format"], facts["file_bytes"])),
        ("frame", facts["frame"]),
        ("preset", "{} (backend {}, {} m cells, {})".format(facts["preset"], facts["backend"], facts["cell_size"],
                                                          facts["cell_update"])),
        ("created", "{}{}".format(facts["created"] or "unknown",
                                  " (session {})".format(facts["session"]) if facts["session"] else "")),
        ("cells", "{:,} ({:,} drawn), {:,} bytes in memory".format(facts["cells"], facts["cells_drawn"],
                                                                 facts["map_bytes"])),
        ("keyframes", "none (a preset that trusts its poses)" if facts["keyframes"] is None else
         "{:,} ({:,} points), {} loop closures".format(facts["keyframes"], facts["keyframe_points"],
                                                       facts["loop_closures"])),
        ("extent", "empty" if extent is None else "{} m x {} m (x {} .. {}, y {} .. {})".format(
            extent[0], extent[1], facts["bounds_m"][0], facts["bounds_m"][2], facts["bounds_m"][1],
            facts["bounds_m"][3])),
        ("path", "{} m of the laser's path".format(facts["path_m"])),
        ("scans", "{} used of {} received (skipped: {})".format(stats.get("scans_used", "?"),
                                                               stats.get("scans_received", "?"), skipped)),
        ("points", "{:,}".format(stats["points"]) if isinstance(stats.get("points"), int) else "?"),
    ]
    slam = stats.get("slam")
    if isinstance(slam, dict):
        lines.append(("SLAM", ", ".join("{} {}".format(k.replace("_", " "), v) for k, v in sorted(slam.items()))))
    width = max(len(k) for k, _ in lines)
    return "\n".join("  {:<{w}}  {}".format(k, v, w=width) for k, v in lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="evaluate_map", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("map", nargs="?", help="a saved map (.yaml)")
    p.add_argument("--world", help="the world it was built in: a shipped world's name, an SDF world or a map_server YAML")
    p.add_argument("--height", type=float, help="height of the laser's scan plane [m] (default: from the robot description)")
    p.add_argument("--log", help="instead: a CARMEN log or rosbag; build from its even scans, score the odd ones")
    p.add_argument("--preset", default=DEFAULT_PRESET, help="preset for --log (default: %(default)s)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table (n/a values as null)")
    traj = p.add_argument_group("trajectories (TUM files: timestamp x y z qx qy qz qw)")
    traj.add_argument("--trajectory", nargs=2, metavar=("TRUTH", "EST"),
                      help="instead: the ATE after SE(2) alignment and the relation error of EST against TRUTH")
    traj.add_argument("--max-diff", type=float, default=None,
                      help="largest timestamp difference of matched poses [s] (default: half the median spacing of "
                           "TRUTH's stamps, within 0.001 to 0.5 s)")
    traj.add_argument("--steps", type=int, nargs="+", default=[1, 2, 5, 10], metavar="K",
                      help="relation error between poses i and i+K (default: 1 2 5 10)")
    traj.add_argument("--no-align", action="store_true", help="the ATE of EST as it is, without the SE(2) alignment")
    traj.add_argument("--plot", metavar="PNG", help="also draw both trajectories, the estimate coloured by its error")
    args = p.parse_args(argv)
    try:
        if args.trajectory:
            if args.map or args.log or args.world:
                p.error("--trajectory compares two TUM files; give no map, --world or --log with it")
            evaluation = evaluate_trajectories(args.trajectory[0], args.trajectory[1], args.max_diff, args.steps,
                                               not args.no_align, args.plot)
            if args.json:
                print(json.dumps(json_safe(evaluation.as_dict()), indent=2))
            else:
                print(trajectory_report(evaluation))
                if args.plot:
                    print("wrote " + args.plot)
            return 0
        if args.log:
            from ..offline import build
            from ..sources import open_records

            config = load_preset(args.preset)
            records, _ = open_records(args.log)
            session, report = build(config, records, args.log, held_out=True)
            if not len(session.grid) or not report.held_out.points:
                raise LogFormatError("{}: nothing to score: {} scans read, {} cells from the even ones, {} points "
                                     "in the odd ones".format(args.log, report.scans_read, len(session.grid),
                                                              report.held_out.points))
            values = report.held_out.as_dict()
            rows, title = HELD_OUT_ROWS, "{} (preset {}): map from the even scans, scored on the odd ones".format(
                args.log, config.preset)
        elif args.map and not args.world:
            facts = map_facts(args.map)
            print(json.dumps(json_safe(facts), indent=2) if args.json else
                  "{}: no --world to score it against; what it holds:\n{}".format(args.map, facts_report(facts)))
            return 0
        else:
            if not args.map:
                p.error("give a map (its facts; with --world its scores), --log, or --trajectory TRUTH EST")
            values = evaluate_against_world(args.map, args.world, args.height)
            rows, title = TRUTH_ROWS, "{} against world {}".format(args.map, args.world)
    except (ConfigError, MapFileError, WorldError, LogFormatError, TrajectoryError) as error:
        print("evaluate_map: error: {}".format(error), file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(json_safe(values), indent=2))
    else:
        print(table(values, rows, title))
    return 0


if __name__ == "__main__":
    sys.exit(main())
