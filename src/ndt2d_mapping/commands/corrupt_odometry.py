"""corrupt_odometry: a raw CARMEN log with drifting wheel odometry, made from a corrected one.

    corrupt_odometry csail-corrected.log.gz csail-moderate.log.gz csail-moderate.truth.tum --level moderate --seed 1
    build_map csail-moderate.log.gz --trajectory est.tum        # map it (the poses are now the odometry)
    evaluate_map --trajectory csail-moderate.truth.tum est.tum   # ATE and relation error against the truth
    corrupt_odometry in.log.gz out.log.gz truth.tum --level pr_bad                 # Probabilistic Robotics' model
    corrupt_odometry in.log.gz out.log.gz truth.tum --alpha 0.1 0.02 0.06 0.02 --yaw-bias 0.01 --scale-error 0.01

Two models of the odometry's error, applied to the true motion between consecutive scans:
the package's levels (none, low, moderate, bad: a distance scale error, a yaw drift per
metre and random noise whose variance grows with the distance and rotation; ideal and
realistic are the former names of none and moderate), and the odometry motion model of
Probabilistic Robotics (Thrun, Burgard, Fox 2005, Table 5.6: a turn, a straight line and
a turn, each with noise of variance a1 rot^2 + a2 trans^2 (turns) and a3 trans^2 +
a4 (rot1^2 + rot2^2) (the line), plus a yaw bias per metre and a distance scale
error): its settings pr_moderate and pr_bad, or any alpha with --alpha.

FLASER's x y theta and odom_x odom_y odom_theta and the ODOM poses become the odometry;
TRUTH gets the corrected laser pose of every scan (TUM, at the scan's timestamp).  When
the log's scan timestamps cannot serve as a clock (CSAIL's repeat), both files get a
synthetic one.  The noise model and its levels: ndt2d_mapping.odometry_noise, README.
"""
from __future__ import annotations

import argparse
import json
import math
import sys

from ..errors import LogFormatError, TrajectoryError
from ..odometry_noise import ALIASES, MODELS, OdometryMotionModel, SYNTHETIC_TIME_STEP, corrupt_log, customised, \
    resolve_model
from .common import json_safe


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="corrupt_odometry", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n", 1)[1] + "\nLevels and settings:\n"
                                + "\n".join("  " + n.describe() for n in MODELS.values())
                                + "\n  aliases: " + ", ".join("{} = {}".format(a, c) for a, c in ALIASES.items()))
    p.add_argument("corrected_log", help="a corrected CARMEN log (plain or gzipped): its FLASER poses are the truth")
    p.add_argument("raw_log", help="raw log to write (gzipped when the name ends with .gz)")
    p.add_argument("truth", help="TUM file to write: the corrected laser pose of every scan")
    p.add_argument("--level", metavar="NAME", choices=list(MODELS) + list(ALIASES),
                   help="odometry error: a level ({}) or a Probabilistic Robotics setting ({}) (default: moderate; "
                        "pr_moderate with --alpha)".format(", ".join(n for n, m in MODELS.items()
                                                                      if not isinstance(m, OdometryMotionModel)),
                                                            ", ".join(n for n, m in MODELS.items()
                                                                      if isinstance(m, OdometryMotionModel))))
    p.add_argument("--alpha", type=float, nargs=4, metavar=("A1", "A2", "A3", "A4"),
                   help="the Probabilistic Robotics model with these alphas (variances: rotations a1 rot^2 + "
                        "a2 trans^2, translation a3 trans^2 + a4 (rot1^2 + rot2^2)); yaw bias and scale error those "
                        "of --level (a pr_ setting, default pr_moderate) unless given")
    p.add_argument("--yaw-bias", type=float, metavar="RAD_PER_M",
                   help="replace the level's systematic heading error: rad per metre driven, + = to the left")
    p.add_argument("--scale-error", type=float, metavar="FRACTION",
                   help="replace the level's distance scale error: 0.01 reports 1 %% more distance than driven")
    p.add_argument("--seed", type=int, default=0, help="seed of the random part (default: %(default)s)")
    p.add_argument("--time-step", type=float,
                   help="write a synthetic clock, one message every TIME_STEP s, even when the log's timestamps could "
                        "serve (done anyway, at {} s, when they cannot)".format(SYNTHETIC_TIME_STEP))
    p.add_argument("--json", action="store_true", help="print what was done as JSON")
    args = p.parse_args(argv)
    name = args.level or ("pr_moderate" if args.alpha else "moderate")
    base = resolve_model(name)
    if args.alpha and not isinstance(base, OdometryMotionModel):
        p.error("--alpha is the Probabilistic Robotics model's: use it with --level pr_moderate or pr_bad (or "
                "without --level), not with the level {!r}".format(args.level))
    try:
        noise = customised(base, args.alpha, args.yaw_bias, args.scale_error)
    except ValueError as error:
        p.error(str(error))
    try:
        report = corrupt_log(args.corrected_log, args.raw_log, args.truth, noise, args.seed, args.time_step)
    except (LogFormatError, TrajectoryError, ValueError) as error:
        print("corrupt_odometry: error: {}".format(error), file=sys.stderr)
        return 2
    except OSError as error:
        print("corrupt_odometry: error: {}".format(error), file=sys.stderr)
        return 2
    if args.json:
        summary = report.as_dict()
        summary.update(raw_log=args.raw_log, truth=args.truth)
        print(json.dumps(json_safe(summary), indent=2))
        return 0
    print(noise.describe() + ", seed {}".format(args.seed))
    print("read {} scans, {} ODOM lines, {} PARAMs from {}{}".format(
        report.scans, report.odometry_messages, report.params, args.corrected_log,
        " (dropped: " + ", ".join("{} x{}".format(k, v) for k, v in report.skipped.items()) + ")"
        if report.skipped else ""))
    print("laser {:+.3f} m ahead of the robot's centre (PARAM robot_frontlaser_offset)".format(report.laser_offset))
    if report.synthetic_time_step is not None:
        print("timestamps: synthetic, one message every {} s in the log's order ({}), in both files".format(
            report.synthetic_time_step, "as asked" if args.time_step is not None
            else "the log's scan timestamps cannot serve as a clock"))
    else:
        print("timestamps: the log's own")
    print("truth: {:.1f} m driven, {:.0f} deg turned; odometry at the last scan: {:.2f} m and {:+.1f} deg off".format(
        report.distance, math.degrees(report.rotation), report.final_position_error,
        math.degrees(report.final_heading_error)))
    print("wrote {} ({} lines) and {} ({} poses)".format(args.raw_log, report.lines_written, args.truth, report.scans))
    return 0


if __name__ == "__main__":
    sys.exit(main())
