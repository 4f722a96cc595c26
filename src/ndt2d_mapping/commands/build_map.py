"""build_map: an NDT map from a recorded rosbag or CARMEN log, at full speed.

    build_map freiburg-079-corrected.log.gz -o maps/freiburg.yaml
    build_map run.bag --topic /scan --fixed-frame odom
    build_map csail.log.gz --held-out --json      # score without ground truth
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys


from ..carmen import NOT_CARMEN, LaserGeometry
from ..errors import ConfigError, LogFormatError, WriteRefused
from ..presets import DEFAULT_PRESET, available_presets, load_preset
from ..offline import build, check_offline
from ..reasons import Reason
from ..sources import count_scans, open_records
from .common import json_safe, parse_overrides
from ..progress import Progress
from ..validation import printable, shorten


def default_output(path: str) -> str:
    name = os.path.basename(path)
    for suffix in (".gz", ".bag", ".log", ".clf", ".txt"):
        if name.endswith(suffix):
            name = name[: -len(suffix)]
    return os.path.join("maps", name + ".yaml")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="build_map", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Presets: " + ", ".join(available_presets()))
    p.add_argument("input", help="a rosbag (.bag) or a CARMEN log (plain or gzipped)")
    p.add_argument("-o", "--output", help="map file to write (default: maps/<input name>.yaml); a PNG and a "
                                          "map_server export are written beside it")
    p.add_argument("--preset", default=DEFAULT_PRESET, help="mapping preset (default: %(default)s)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a preset parameter, e.g. min_points=10")
    p.add_argument("--keep-partial", action="store_true",
                   help="on a truncated or corrupt input, keep the map of everything before the fault")
    p.add_argument("--held-out", action="store_true",
                   help="build from the even scans and score the odd ones (no ground truth needed)")
    p.add_argument("--json", action="store_true",
                   help="print the summary as JSON: input, preset, scans_read, seconds, scans_per_second, "
                        "skipped_messages, stopped_by, scans_without_pose, invalid_records, notes, files, map (and held_out "
                        "with --held-out)")
    p.add_argument("--no-png", action="store_true", help="do not draw the PNG")
    p.add_argument("--trajectory", metavar="FILE",
                   help="also write the laser pose of every scan mapped, at the scan's own timestamp, as a TUM file "
                        "(timestamp x y z qx qy qz qw; for evaluate_map --trajectory or evo)")
    p.add_argument("--force", action="store_true",
                   help="replace the output even when it is not a map of this format, or has cells and the new map "
                        "has none")
    bag = p.add_argument_group("rosbag input")
    bag.add_argument("--topic", help="LaserScan topic (default: the first one in the bag)")
    bag.add_argument("--odom-topic", help="Odometry topic, used when the bag has no /tf (default: the first one)")
    bag.add_argument("--fixed-frame", default="odom", help="tf frame the map is built in (default: %(default)s)")
    log = p.add_argument_group("CARMEN input")
    log.add_argument("--pose", choices=("corrected", "odometry", "none"), default="corrected",
                     help="FLASER pose to use: its logged x y theta (the laser's pose: the odometry in a raw log, "
                          "someone's SLAM in a corrected one), its odom_x odom_y odom_theta (the robot's centre), or "
                          "none (SLAM from the laser alone) (default: %(default)s)")
    log.add_argument("--laser-offset", type=float,
                     help="laser ahead of the chosen pose [m] (default: 0 with --pose corrected, as FLASER's logged "
                          "pose is the laser's; PARAM robot_frontlaser_offset with --pose odometry, the robot's centre)")
    log.add_argument("--fov", type=float, help="laser field of view [rad] (default: PARAM laser_front_laser_fov, or pi)")
    return p


def nothing_mapped(report, session, log, args) -> str:
    """Why a build produced no cell, from what reading found."""
    skips = session.statistics()["scans_skipped"]
    parts = ["{} scans read".format(report.scans_read)]
    if getattr(log, "lines", None) is not None:
        parts[0] += " from {} lines".format(log.lines)
    if skips:
        parts.append("scans skipped: " + ", ".join("{} {}".format(v, k) for k, v in sorted(skips.items())))
    if skips.get(Reason.NO_POSE.value) and hasattr(log, "frames"):
        frames = sorted(log.frames)
        parts.append("{} scans without a pose in the fixed frame {!r} (tf frames in the bag: {})".format(
            skips[Reason.NO_POSE.value], args.fixed_frame, shorten(", ".join(frames), 200) if frames else "none"))
        if session.settings.frontend.gating != "none":
            parts.append("gating {!r} needs the robot's speeds from nav_msgs/Odometry".format(
                session.settings.frontend.gating))
    if getattr(log, "invalid", None):
        parts.append("records skipped as invalid: " + ", ".join("{} {}".format(v, k) for k, v in log.invalid.items()))
        parts.append("first: " + str(log.first_invalid))
    skipped = getattr(log, "skipped", {})
    if skipped:
        parts.append("other lines / messages: " + ", ".join("{} x{}".format(printable(k, 40), v)
                                                            for k, v in list(skipped.items())[:10]))
        if report.scans_read == 0 and set(skipped) <= {NOT_CARMEN}:
            parts.append("it is neither a CARMEN log nor a rosbag")
    if getattr(log, "error", None):
        parts.append("stopped by: " + log.error)
    return "; ".join(parts)


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    bar = None
    try:
        config = load_preset(args.preset, parse_overrides(args.set))
        if not os.path.isfile(args.input):
            raise LogFormatError("{}: no such file".format(args.input))
        check_offline(config, args.pose != "none")
        options = dict(keep_partial=args.keep_partial)
        if args.topic:
            options["topic"] = args.topic
        if args.odom_topic:
            options["odom_topic"] = args.odom_topic
        options["fixed_frame"] = args.fixed_frame
        options.update(pose=args.pose, laser_offset=args.laser_offset)
        if args.fov is not None:
            if not (0 < args.fov <= 2 * math.pi):
                raise ConfigError("--fov must lie in (0, 2 pi], got {}".format(args.fov))
            options["geometry"] = LaserGeometry(fov=args.fov, range_max=None)   # no-return range: PARAM
        records, log = open_records(args.input, **options)
        total = count_scans(args.input)
        bar = Progress("building", total, unit=" scans")
        session, report = build(config, records, args.input, progress=bar.update, held_out=args.held_out,
                                frame_id=args.fixed_frame)
        bar.close(report.scans_read)
    except (ConfigError, LogFormatError) as error:
        if bar is not None:
            bar.close()     # end the progress line before the message
        print("build_map: error: {}".format(error), file=sys.stderr)
        return 2
    output = args.output or default_output(args.input)
    if not len(session.grid):
        print("build_map: error: nothing to map in {}: {}; {} left as it was".format(
            args.input, nothing_mapped(report, session, log, args), output), file=sys.stderr)
        return 2
    try:
        written = session.save(output, png=not args.no_png, title=os.path.basename(args.input), force=args.force)
    except WriteRefused as error:
        print("build_map: error: {}".format(error), file=sys.stderr)
        return 2
    except OSError as error:
        print("build_map: error: cannot write {}: {}".format(output, error), file=sys.stderr)
        return 2
    if args.trajectory:
        from ..errors import TrajectoryError
        from ..trajectory import Trajectory, write_tum

        try:
            mapped = Trajectory.from_records(report.trajectory)
            write_tum(args.trajectory, mapped.stamps, mapped.poses, ["laser poses of {}, preset {}".format(
                args.input, config.preset)])
        except TrajectoryError as error:   # the log's stamps cannot be a trajectory's (CSAIL's repeat)
            print("build_map: error: --trajectory: {} (corrupt_odometry writes logs with a clock)".format(error),
                  file=sys.stderr)
            return 2
        except OSError as error:
            print("build_map: error: cannot write {}: {}".format(args.trajectory, error), file=sys.stderr)
            return 2
        written["trajectory"] = args.trajectory
    summary = {
        "input": args.input, "preset": config.preset, "scans_read": report.scans_read,
        "seconds": round(report.seconds, 3), "scans_per_second": round(report.scans_per_second, 1),
        "skipped_messages": dict(getattr(log, "skipped", {})), "stopped_by": getattr(log, "error", None),
        "scans_without_pose": session.statistics()["scans_skipped"].get(Reason.NO_POSE.value, 0), "files": written,
        "map": session.statistics(),
        "invalid_records": dict(getattr(log, "invalid", {})), "notes": list(session.save_notes),
    }
    if report.held_out is not None:
        summary["held_out"] = report.held_out.as_dict()
    if args.json:
        print(json.dumps(json_safe(summary), indent=2))
    else:
        print("read {} scans in {:.2f} s ({:,.0f} scans/s) from {}".format(
            report.scans_read, report.seconds, report.scans_per_second, args.input))
        if summary["skipped_messages"]:
            print("skipped message types: " + ", ".join("{} x{}".format(printable(k, 40), v)
                                                        for k, v in summary["skipped_messages"].items()))
        if summary["invalid_records"]:
            print("records skipped as invalid: " + ", ".join("{} x{}".format(k, v)
                                                             for k, v in summary["invalid_records"].items())
                  + " (first: {})".format(getattr(log, "first_invalid", "")))
        if summary["stopped_by"]:
            print("stopped early (--keep-partial): {}".format(summary["stopped_by"]))
        if summary["scans_without_pose"]:
            print("scans without a pose (not mapped): {}".format(summary["scans_without_pose"]))
        print(session.summary())
        for note in session.save_notes:
            print("note: " + note)
        if report.held_out is not None:
            h = report.held_out
            print("held-out (odd) scans: {:,} points, {:.1%} inside a cell's {:g}-sigma ellipse, mean NDT score "
                  "{:.3f}".format(h.points, h.inside_share, config.cells.ellipse_sigma, h.mean_score))
        print("wrote " + ", ".join(written.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
