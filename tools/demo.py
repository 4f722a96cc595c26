#!/usr/bin/env python3
"""make demo: simulator + mapping + route driver on a shipped world, headless, through
ROS (roslaunch demo.launch, with a master of its own on a free port: a master already
running is not touched, and nothing - /use_sim_time, the nodes' parameters - is left
behind); then maps/<world>.yaml and .png and a short summary.

    python tools/demo.py [--world willow_garage] [--preset default] [--odometry encoders|world]
                         [--odometry-noise none|low|moderate|bad] [--record-bag FILE]
"""
import argparse
import importlib
import os
import re
import socket
import subprocess
import sys
import time

ROUTE_FINISHED = re.compile(r"route .* finished at t=([0-9.]+) s")
ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
INTERESTING = re.compile(r"driving route|simulating world|data_handle: (mapping|localization)|loop closed|"
                         r"record_trajectory|trajectory of|route .* finished|map saved|"
                         r"\[data_handle\]|\[simulator\]|cmd_timeout|cannot keep up|ERROR|FATAL|Traceback|error", re.IGNORECASE)


def _import_pybullet_quietly() -> None:
    """PyBullet prints its build time to the process's stdout when imported (the scoring
    imports it): keep that line out of the summary."""
    sys.stdout.flush()
    saved, devnull = os.dup(1), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        importlib.import_module("pybullet")
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def free_port() -> int:
    """A TCP port nothing listens on now (for the demo's own master)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default="willow_garage")
    p.add_argument("--preset", default="default")
    p.add_argument("--odometry", choices=("world", "encoders"), default="encoders",
                   help="encoders: the wheel odometry, with --odometry-noise (default); world: the true pose, as the "
                        "thesis's Gazebo")
    p.add_argument("--odometry-noise", choices=("none", "low", "moderate", "bad", "ideal", "realistic"),
                   default="moderate", help="the wheel odometry's error (README, 'Odometry levels'; ideal and "
                                            "realistic: aliases of none and moderate; default: %(default)s)")
    p.add_argument("--real-time-factor", type=float, help="the simulator's speed (default: demo.launch's)")
    p.add_argument("--record-bag", metavar="FILE",
                   help="also record /laser, /odom, /tf, /tf_static and /ground_truth/odom to FILE, to replay with "
                        "build_map (demo.launch record_bag)")
    p.add_argument("--timeout", type=float, default=1200.0, help="seconds before giving up (default: %(default)s)")
    p.add_argument("--verbose", action="store_true", help="show all of roslaunch's output")
    args = p.parse_args()
    maps = os.path.join(ROOT, "maps")
    os.makedirs(maps, exist_ok=True)
    target = os.path.join(maps, args.world + ".yaml")
    estimate, truth = os.path.join(maps, args.world + ".tum"), os.path.join(maps, args.world + ".truth.tum")
    # The demo's own outputs of an earlier run are replaced (the node would keep a map of
    # another session that has more keyframes and write beside it).
    stem = os.path.splitext(target)[0]
    for stale in (estimate, truth, target, stem + ".png", stem + "_occupancy.pgm", stem + "_occupancy.yaml"):
        if os.path.exists(stale):
            os.remove(stale)
    command = ["roslaunch", "ndt2d_mapping", "demo.launch", "world:=" + args.world, "preset:=" + args.preset,
               "odometry_source:=" + args.odometry, "odometry_noise:=" + args.odometry_noise,
               "save_path:=" + target, "trajectory_file:=" + estimate, "truth_file:=" + truth]
    if args.real_time_factor is not None:
        command.append("real_time_factor:={:g}".format(args.real_time_factor))
    if args.record_bag:
        command.append("record_bag:=" + os.path.abspath(args.record_bag))
    port = free_port()
    command[1:1] = ["-p", str(port)]       # roslaunch starts a master there, and stops it at the end
    env = dict(os.environ, ROS_MASTER_URI="http://127.0.0.1:{}".format(port), PWD=ROOT)
    print("$ ROS_MASTER_URI={} {}".format(env["ROS_MASTER_URI"], " ".join(command)), flush=True)
    started = time.monotonic()
    before = os.stat(target).st_mtime if os.path.exists(target) else None
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, bufsize=1,
                               universal_newlines=True, env=env, cwd=ROOT)
    try:
        route_time = None
        for line in process.stdout:
            finished = ROUTE_FINISHED.search(line)
            if finished:
                route_time = float(finished.group(1))
            if args.verbose or INTERESTING.search(line):
                print("  " + line.rstrip()[:220], flush=True)
            if time.monotonic() - started > args.timeout:
                raise TimeoutError
        process.wait()
    except (TimeoutError, KeyboardInterrupt):
        process.terminate()
        process.wait(30)
        print("demo: stopped after {:.0f} s".format(time.monotonic() - started), file=sys.stderr)
        return 1
    if not os.path.exists(target) or (before is not None and os.stat(target).st_mtime == before):
        print("demo: error: no map was written to {} (roslaunch exit {})".format(target, process.returncode),
              file=sys.stderr)
        return 1
    wall = time.monotonic() - started
    _import_pybullet_quietly()
    from ndt2d_mapping.commands.evaluate_map import TRUTH_ROWS, evaluate_against_world, table
    from ndt2d_mapping.mapfile import load_map

    loaded = load_map(target)
    stats = loaded.statistics
    print("\ndemo finished in {:.0f} s: {} (preset {}, odometry {}{})".format(
        wall, args.world, args.preset, args.odometry, "" if args.odometry == "world" else ", " + args.odometry_noise))
    if route_time:
        print("  the route took {:.0f} s of sim time: {:.1f}x real time overall (start-up included)".format(
            route_time, route_time / wall))
    print("  map: {}  picture: {}".format(os.path.relpath(target, ROOT),
                                           os.path.relpath(os.path.splitext(target)[0] + ".png", ROOT)))
    print("  cells: {:,} ({:,} drawn), points: {:,}, scans used: {:,} of {:,}".format(
        stats.get("cells", 0), stats.get("cells_drawn", 0), stats.get("points", 0), stats.get("scans_used", 0),
        stats.get("scans_received", 0)))
    grid_bytes = stats.get("occupancy_grid_bytes_0.05m", 0)
    if grid_bytes:
        print("  map bytes: {:,}; a 0.05 m occupancy grid of the same {} m area: {:,} bytes ({:.1f}x more)".format(
            stats["map_bytes"], " x ".join(str(v) for v in stats.get("extent_m", [])), grid_bytes,
            grid_bytes / max(1, stats["map_bytes"])))
    print(table(evaluate_against_world(target, args.world), TRUTH_ROWS, "  scores against the true walls:"))
    slam = stats.get("slam")
    if slam:
        print("  SLAM: {} keyframes ({:,} bytes), {} scans matched, {} failed matches, {} degenerate, {} loop closures "
              "kept ({} removed)".format(slam["keyframes"], slam["keyframe_bytes"], slam["scans_matched"],
                                         slam["failed_matches"], slam["degenerate"], slam["loops_closed"],
                                         slam["loops_removed"]))
    if os.path.exists(estimate) and os.path.exists(truth):
        from ndt2d_mapping.poses import PoseHistory
        from ndt2d_mapping.trajectory import Trajectory, evaluate, read_tum

        # The map frame starts at the odometry's, which starts at the spawn pose in the world:
        # the trajectory is compared as it is, without alignment, with the truth (50 Hz)
        # interpolated at each scan's stamp.
        reference, mapped = read_tum(truth), read_tum(estimate)
        history = PoseHistory(max_age=1e12, capacity=len(reference.stamps) + 1)
        for stamp, pose in zip(reference.stamps, reference.poses):
            history.append(stamp, pose)
        inside = (mapped.stamps >= reference.stamps[0]) & (mapped.stamps <= reference.stamps[-1])
        interpolated = Trajectory(mapped.stamps[inside], history.interpolate(mapped.stamps[inside]), truth)
        result = evaluate(interpolated, Trajectory(mapped.stamps[inside], mapped.poses[inside], estimate),
                          align=False)
        every = result.relations[-1]
        print("  trajectory against the simulator's truth ({} poses): ATE {:.3f} m (max {:.3f} m), relation error "
              "{:.3f} m / {:.2f} deg".format(result.association.matched, result.absolute.rmse, result.absolute.max,
                                            every.translation_mean, every.rotation_mean_deg))
    return 0


if __name__ == "__main__":
    sys.exit(main())
