"""corrupt_odometry: a raw CARMEN log with drifting wheel odometry, made from a corrected one.

    corrupt_odometry csail-corrected.log.gz csail-moderate.log.gz csail-moderate.truth.tum --level moderate --seed 1
    build_map csail-moderate.log.gz --trajectory est.tum        # map it (the poses are now the odometry)
    evaluate_map --trajectory csail-moderate.truth.tum est.tum   # ATE and relation error against the truth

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
from ..odometry_noise import LEVELS, SYNTHETIC_TIME_STEP, corrupt_log
from .build_map import json_safe


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="corrupt_odometry", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Levels:\n" + "\n".join("  " + n.describe() for n in LEVELS.values()))
    p.add_argument("corrected_log", help="a corrected CARMEN log (plain or gzipped): its FLASER poses are the truth")
    p.add_argument("raw_log", help="raw log to write (gzipped when the name ends with .gz)")
    p.add_argument("truth", help="TUM file to write: the corrected laser pose of every scan")
    p.add_argument("--level", choices=sorted(LEVELS), default="moderate", help="odometry error level (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random part (default: %(default)s)")
    p.add_argument("--time-step", type=float,
                   help="write a synthetic clock, one message every TIME_STEP s, even when the log's timestamps could "
                        "serve (done anyway, at {} s, when they cannot)".format(SYNTHETIC_TIME_STEP))
    p.add_argument("--json", action="store_true", help="print what was done as JSON")
    args = p.parse_args(argv)
    noise = LEVELS[args.level]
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
