"""carmen_to_bag: a CARMEN log as a rosbag, to replay through the data_handle node.

    carmen_to_bag csail-corrected.log.gz csail.bag
    roslaunch ndt2d_mapping mapping.launch          # in one terminal
    rosbag play --clock csail.bag                     # in another
"""
from __future__ import annotations

import argparse
import math
import sys

from ..carmen import LaserGeometry
from ..errors import LogFormatError, WriteRefused
from ..progress import Progress


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="carmen_to_bag", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("log", help="CARMEN log (plain or gzipped)")
    p.add_argument("bag", help="rosbag to write")
    p.add_argument("--pose", choices=("corrected", "odometry"), default="corrected",
                   help="FLASER pose that places the laser: the logged (corrected) one, which is the laser's, or the "
                        "odometry, the robot's centre with the laser robot_frontlaser_offset ahead (default: %(default)s)")
    p.add_argument("--fov", type=float, help="laser field of view [rad] (default: PARAM laser_front_laser_fov, or pi)")
    p.add_argument("--keep-partial", action="store_true", help="on a corrupt line, keep what came before it")
    p.add_argument("--force", action="store_true", help="replace the output even when it is not a rosbag")
    p.add_argument("--laser-topic", default="/laser")
    p.add_argument("--odom-topic", default="/odom")
    p.add_argument("--time-step", type=float,
                   help="stamp message i of the log time-step s after message i-1 instead of using the log's "
                        "timestamps (done anyway, at 0.05 s, when they cannot serve as a clock)")
    args = p.parse_args(argv)
    if args.time_step is not None and not (0 < args.time_step < 3600):
        print("carmen_to_bag: error: --time-step must be a positive number of seconds", file=sys.stderr)
        return 2
    from ..nodes.bag_io import carmen_to_bag

    geometry = LaserGeometry(fov=args.fov, range_max=None) if args.fov else None
    if args.fov is not None and not (0 < args.fov <= 2 * math.pi):
        print("carmen_to_bag: error: --fov must lie in (0, 2 pi]", file=sys.stderr)
        return 2
    bar = Progress("converting", None, unit=" messages")
    try:
        log, scans = carmen_to_bag(args.log, args.bag, args.pose, geometry, args.keep_partial, args.laser_topic,
                                   args.odom_topic, progress=bar.update, time_step=args.time_step, force=args.force)
    except (LogFormatError, WriteRefused) as error:
        bar.close()
        print("carmen_to_bag: error: {}".format(error), file=sys.stderr)
        return 2
    except OSError as error:
        bar.close()
        print("carmen_to_bag: error: cannot write {}: {}".format(args.bag, error), file=sys.stderr)
        return 2
    bar.close()
    print("wrote {} ({} scans on {}, odometry on {}, /tf, /tf_static) from {} lines".format(
        args.bag, scans, args.laser_topic, args.odom_topic, log.lines))
    if log.synthetic_clock:
        print("message times: one every {} s in the log's order (its own timestamps {})".format(
            log.synthetic_clock, "were overridden" if args.time_step else "do not increase from message to message"))
    if log.skipped:
        print("skipped message types: " + ", ".join("{} x{}".format(k, v) for k, v in log.skipped.items()))
    if log.invalid:
        print("records skipped as invalid: " + ", ".join("{} x{}".format(k, v) for k, v in log.invalid.items())
              + " (first: {})".format(log.first_invalid))
    if log.error:
        print("stopped early (--keep-partial): {}".format(log.error))
    return 0


if __name__ == "__main__":
    sys.exit(main())
