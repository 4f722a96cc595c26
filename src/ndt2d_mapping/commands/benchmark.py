"""benchmark: the speed and memory figures quoted in the README, measured here and now.

    benchmark                 # everything (the ROS parts start their own roslaunch on a free port)
    benchmark --only sim map  # some sections: sim, sim_node, map, draw, memory, node, build, experiment
    benchmark --json out.json

Each figure is printed with what it measures; ratios come from one run.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import replace
from typing import Dict, List

import numpy as np

SECTIONS = ("sim", "sim_node", "map", "draw", "memory", "node", "build", "experiment")
# The repository's sibling ../shared (resolved through the catkin workspace's symlink).
FREIBURG = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.realpath(__file__)))))), "shared", "datasets", "freiburg-079-corrected.log.gz")
RESULTS: Dict[str, object] = {}


def report(key: str, value, text: str) -> None:
    RESULTS[key] = value
    print("  " + text, flush=True)


# ------------------------------------------------------------------ simulator core
def bench_sim(seconds: float = 60.0) -> None:
    from ..route import RouteFollower, load_route
    from ..sim.config import SimulatorConfig
    from ..sim.robot_description import process_xacro
    from ..sim.simulation import Simulation
    from ..sim.worlds import resolve_world

    print("simulator core, headless (PyBullet DIRECT, 240 Hz physics, 720-ray rolling laser at 10 Hz, odometry at "
          "50 Hz), driving the world's route for {:.0f} s of sim time:".format(seconds))
    urdf = process_xacro()
    for name in ("obstacles", "rooms", "willow_garage"):
        world, spawn = resolve_world(name)
        _, waypoints = load_route(name)
        with Simulation(world, urdf, SimulatorConfig(), spawn=spawn) as sim:
            follower = RouteFollower(waypoints)
            cast_time = [0.0, 0]
            original = sim._cast

            def timed(*a, _original=original):
                t = time.perf_counter()
                _original(*a)
                cast_time[0] += time.perf_counter() - t
                cast_time[1] += 1

            sim._cast = timed
            steps = int(seconds * sim.config.physics_rate)
            started = time.perf_counter()
            for i in range(steps):
                sim.step()
                if i % 12 == 0:
                    sim.set_command(*follower.command(sim.time, sim.odometry().pose))
            wall = time.perf_counter() - started
        rtf = seconds / wall
        per_scan = 1000 * cast_time[0] / max(1, cast_time[1])
        report("sim_rtf/" + name, rtf, "{:<14} {:5.1f}x real time; laser {:.2f} ms per 720-ray scan ({} shapes)".format(
            name, rtf, per_scan, len(world.primitives)))
        RESULTS["laser_ms_per_scan/" + name] = per_scan


# ------------------------------------------------------------------ ROS helpers
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def roslaunch(*args: str):
    """roslaunch with its own master on a free port; ROS_MASTER_URI points at it meanwhile."""
    port = free_port()
    env = dict(os.environ, ROS_MASTER_URI="http://127.0.0.1:{}".format(port))
    process = subprocess.Popen(["roslaunch", "-p", str(port)] + list(args), stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, env=env)
    old = os.environ.get("ROS_MASTER_URI")
    os.environ["ROS_MASTER_URI"] = env["ROS_MASTER_URI"]
    try:
        yield
    finally:
        process.terminate()
        try:
            process.wait(20)
        except subprocess.TimeoutExpired:
            process.kill()
        if old is None:
            os.environ.pop("ROS_MASTER_URI", None)
        else:
            os.environ["ROS_MASTER_URI"] = old


def _init_node(name: str) -> None:
    import rospy

    if not rospy.core.is_initialized():
        rospy.init_node(name, anonymous=True, disable_signals=True)


SUBSCRIBED = ("/odom", "/tf", "/laser", "/ground_truth/odom", "/joint_states")


def bench_sim_node(seconds: float = 20.0) -> None:
    """The simulator node at real_time_factor 0, everything published, measured on /clock
    (each world in a process of its own: a rospy node belongs to one master); then with
    a subscriber on every topic, so that every message is also serialised and sent."""
    print("simulator node through ROS (roslaunch sim.launch real_time_factor:=0; /clock, /odom, tf, /joint_states, "
          "/laser all published), sim seconds per wall second over {:.0f} s:".format(seconds))
    for name, listen in (("obstacles", False), ("willow_garage", False), ("willow_garage", True)):
        output = subprocess.run([sys.executable, "-m", "ndt2d_mapping.commands.benchmark", "--child-sim-node", name,
                                 "--seconds", str(seconds)] + (["--listen-all"] if listen else []),
                                stdout=subprocess.PIPE, universal_newlines=True, timeout=seconds + 120).stdout
        rtf = float(json.loads(output.strip().splitlines()[-1])["rtf"])
        key = "sim_node_rtf/" + name + ("/every_topic_subscribed" if listen else "")
        report(key, rtf, "{:<14} {:5.1f}x real time{}".format(
            name, rtf, " (a subscriber on /clock and {} as well)".format(", ".join(SUBSCRIBED)) if listen else ""))


def _sim_node_child(name: str, seconds: float, listen_all: bool = False) -> None:
    import rospy
    from rosgraph_msgs.msg import Clock

    with roslaunch("ndt2d_mapping", "sim.launch", "world:=" + name, "real_time_factor:=0"):
        stamps: List[float] = []
        _init_node("benchmark")
        rospy.Subscriber("/clock", Clock, lambda m: stamps.append(m.clock.to_sec()), queue_size=1000)
        if listen_all:   # raw bytes (AnyMsg): the messages are sent, and not decoded here
            for topic in SUBSCRIBED:
                rospy.Subscriber(topic, rospy.AnyMsg, lambda _m: None, queue_size=10)
        deadline = time.time() + 60
        while not stamps and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(2.0)
        t0, s0 = time.time(), stamps[-1] if stamps else 0.0
        time.sleep(seconds)
        t1, s1 = time.time(), stamps[-1] if stamps else 0.0
    print(json.dumps({"rtf": (s1 - s0) / (t1 - t0)}), flush=True)


# ------------------------------------------------------------------ mapping core
def collect_scans(world: str = "willow_garage", seconds: float = 120.0):
    """Scans and per-ray poses from the simulator driving the world's route (in-process)."""
    from ..mapping import ray_poses
    from ..poses import PoseHistory
    from ..route import RouteFollower, load_route
    from ..scan import ScanData
    from ..sim.config import SimulatorConfig
    from ..sim.robot_description import process_xacro
    from ..sim.simulation import Simulation
    from ..sim.worlds import resolve_world

    w, spawn = resolve_world(world)
    _, waypoints = load_route(world)
    follower = RouteFollower(waypoints)
    history = PoseHistory(max_age=5.0)
    scans = []
    with Simulation(w, process_xacro(), replace(SimulatorConfig(), odometry_source="world"), spawn=spawn) as sim:
        pending = []
        for i in range(int(seconds * sim.config.physics_rate)):
            out = sim.step()
            if out.odometry is not None:
                history.append(out.odometry.stamp, out.odometry.pose)
            if i % 12 == 0:
                sim.set_command(*follower.command(sim.time, sim.odometry().pose))
            if out.scan is not None:
                pending.append(out.scan)
            while pending and history.times[-1] >= pending[0].stamp + 0.1:
                s = pending.pop(0)
                scan = ScanData(s.stamp, s.ranges.astype(float), s.angle_min,
                                s.angle_min + s.angle_increment * (len(s.ranges) - 1), s.angle_increment,
                                s.time_increment, s.scan_time, s.range_min, s.range_max)
                scans.append((scan, ray_poses(scan, history)))
    return scans


def bench_map(scans) -> None:
    from ..mapping import Mapper, load_preset
    from ..ndt import ReferenceGrid
    from ..scan import scan_points

    print("map update per 720-ray scan ({} scans of willow_garage, per-ray poses; validation, (3.1)/(3.2), "
          "binning and cell update; best of 3 passes):".format(len(scans)))
    for preset, label in (("default", "exact (default)"), ("thesis_unconstrained", "thesis, vectorised")):
        config = replace(load_preset(preset), gating="none")
        for scan, poses in scans[:20]:  # warm-up
            Mapper(config).integrate(scan, poses)
        per_scan = math.inf
        for _ in range(3):   # best of three passes over the scans, each on a new map
            mapper = Mapper(config)
            started = time.perf_counter()
            for scan, poses in scans:
                mapper.integrate(scan, poses)
            per_scan = min(per_scan, (time.perf_counter() - started) / len(scans))
        report("map_update_us/" + preset, 1e6 * per_scan, "{:<28} {:7.1f} us per scan ({:,.0f} scans/s), {} cells".format(
            label, 1e6 * per_scan, 1 / per_scan, len(mapper.grid)))
    # The thesis's own order: every point binned one at a time, then every cell refitted after each scan.
    config = load_preset("thesis_unconstrained")
    grid = ReferenceGrid(config.ndt)
    marks = sorted({len(scans) // 8, len(scans) // 2, len(scans) - 1})
    started = time.perf_counter()
    for index, (scan, poses) in enumerate(scans):
        t = time.perf_counter()
        grid.add_scan(scan_points(scan, poses)[0])
        if index in marks:
            elapsed = time.perf_counter() - t
            report("thesis_refit_ms/{}".format(len(grid.cells)), 1000 * elapsed,
                   "{:<28} {:7.1f} ms per scan with {:,} cells (the thesis's loop: refit every cell after every "
                   "scan)".format("thesis, cell by cell", 1000 * elapsed, len(grid.cells)))
    RESULTS["thesis_refit_total_s"] = time.perf_counter() - started


def bench_draw(count: int = 10000) -> None:
    from ..ndt import CellArrays, covariance_from_axes
    from ..viz import MapFigure, use_backend

    use_backend(False)
    rng = np.random.default_rng(0)
    mean = rng.uniform(0, 60, (count, 2))
    sigma = np.column_stack([rng.uniform(0.02, 0.15, count), rng.uniform(0.01, 0.03, count)])
    beta = rng.uniform(-math.pi / 2, math.pi / 2, count)
    cells = CellArrays(np.floor(mean / 0.5).astype(int), np.full(count, 20), mean, sigma, beta,
                       covariance_from_axes(sigma[:, 0], sigma[:, 1], beta), np.arange(count))
    figure = MapFigure()
    figure.update(cells, (30, 30, 0), None)
    figure.draw()

    def median_ms(action) -> float:
        times = []
        for step in range(5):
            t = time.perf_counter()
            action(step)
            times.append(time.perf_counter() - t)
        return 1000 * float(np.median(times))

    def redraw(step):   # what the map window does each refresh while the view stays put
        figure.update(cells, (30, 30, 0.1 * step), None, "{} cells".format(count))
        figure.draw()

    def full(step):     # a full drawing, as after the view grew
        figure.update(cells, (30, 30, 0.1 * step), None)
        figure.figure.canvas.draw()

    fast, slow = median_ms(redraw), median_ms(full)
    figure.close()
    report("redraw_ms/{}".format(count), fast, "redraw of {:,} ellipses by the map window (one filled "
           "EllipseCollection over the saved background, Agg, 800x800 px): {:.1f} ms; a full drawing of the figure "
           "{:.1f} ms (medians of 5)".format(count, fast, slow))
    RESULTS["full_draw_ms/{}".format(count)] = slow


def bench_memory(scans) -> None:
    from ..mapping import Mapper, load_preset
    from ..occupancy import map_bounds, occupancy_grid_size

    print("memory (exact cells vs a 0.05 m occupancy grid covering the same ellipses):")
    mapper = Mapper(load_preset("default"))
    for scan, poses in scans:
        mapper.integrate(scan, poses)
    cells = mapper.grid.parameters()
    width, height = occupancy_grid_size(map_bounds(cells, 3.0), 0.05)
    nbytes = mapper.grid.nbytes()
    report("memory/map_bytes", nbytes, "willow_garage after {} scans: {:,} cells, {:,} bytes ({:.0f} per cell)".format(
        len(scans), len(mapper.grid), nbytes, nbytes / max(1, len(mapper.grid))))
    report("memory/occupancy_bytes", width * height, "0.05 m occupancy grid {} x {} px: {:,} bytes -> {:.1f}x the "
                                                     "map".format(width, height, width * height, width * height / nbytes))


def bench_node(seconds: float = 20.0, rate: float = 40.0, beams: int = 2000) -> None:
    """data_handle fed a 40 Hz, 2,000-ray laser (wall time, no simulator): does its queue grow?"""
    import rospy
    import tf2_ros
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import LaserScan

    from ..nodes.conversions import transform_msg

    print("data_handle node fed {:.0f} Hz, {:,}-ray scans for {:.0f} s (tf odom -> laser moving at 0.5 m/s, "
          "0.5 rad/s; per-ray poses):".format(rate, beams, seconds))
    with roslaunch("ndt2d_mapping", "mapping.launch", "show_window:=false", "use_sim_time:=false",
                   "save_path:=/tmp/ndt2d_benchmark_node.yaml"):
        _init_node("benchmark")
        diagnostics = {}

        def on_diag(msg):
            for status in msg.status:
                if status.name.startswith("data_handle"):
                    diagnostics.update({kv.key: kv.value for kv in status.values})

        rospy.Subscriber("/diagnostics", DiagnosticArray, on_diag)
        laser = rospy.Publisher("/laser", LaserScan, queue_size=100)
        broadcaster = tf2_ros.TransformBroadcaster()
        deadline = time.time() + 60
        while laser.get_num_connections() == 0 and time.time() < deadline:
            time.sleep(0.05)
        angles = -math.pi + 2 * math.pi * np.arange(beams) / beams
        ranges = (4.0 + np.cos(3 * angles)).astype(np.float32).tolist()
        period = 1.0 / rate
        sent = 0
        started = time.time()
        next_time = started
        while time.time() - started < seconds:
            now = time.time()
            t = now - started
            broadcaster.sendTransform(transform_msg(now, "odom", "laser", (0.5 * t, 0.0, 0.5 * t)))
            stamp = now - period   # the sweep just ended
            msg = LaserScan()
            msg.header.stamp = rospy.Time.from_sec(stamp)
            msg.header.frame_id = "laser"
            msg.angle_min, msg.angle_increment = -math.pi, 2 * math.pi / beams
            msg.angle_max = msg.angle_min + msg.angle_increment * (beams - 1)
            msg.time_increment, msg.scan_time = period / beams, period
            msg.range_min, msg.range_max = 0.1, 30.0
            msg.ranges = ranges
            laser.publish(msg)
            sent += 1
            next_time += period
            time.sleep(max(0.0, next_time - time.time()))
        time.sleep(3.0)
    used = int(diagnostics.get("scans_used", 0))
    report("node/sent", sent, "scans sent {}, used {}, skipped {}; queue length max {} (at the end {}); mean "
           "processing {} ms per scan".format(sent, used, {k: v for k, v in diagnostics.items() if k.startswith("scans_skipped")},
                                              diagnostics.get("max_queue_length"), diagnostics.get("queue_length"),
                                              diagnostics.get("mean_processing_ms")))
    RESULTS["node/used"] = used
    RESULTS["node/max_queue"] = diagnostics.get("max_queue_length")


def bench_build() -> None:
    from ..mapping import load_preset
    from ..offline import build, carmen_records

    if not os.path.isfile(FREIBURG):
        print("build_map: {} not found; skipped".format(FREIBURG))
        return
    session, report_ = build(load_preset("default"), carmen_records(FREIBURG), FREIBURG)
    report("build_map_scans_per_s", report_.scans_per_second,
           "build_map on freiburg-079-corrected.log.gz: {} scans in {:.2f} s = {:,.0f} scans/s (gzip reading and "
           "parsing included), {:,} cells".format(report_.scans_read, report_.seconds, report_.scans_per_second,
                                                 len(session.grid)))


def bench_experiment() -> None:
    from ..experiments import run_mapping

    result = run_mapping("willow_garage", "default")
    report("experiment_rtf", result.real_time_factor,
           "in-process experiment (willow_garage, default preset, whole route, scoring excluded): {:.0f} s of "
           "driving in {:.1f} s = {:.1f}x real time".format(result.route_time, result.wall_time, result.real_time_factor))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="benchmark", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--only", nargs="+", choices=SECTIONS + ("node-child",), default=list(SECTIONS))
    p.add_argument("--json", help="write the figures to this JSON file")
    p.add_argument("--child-sim-node", help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, default=20.0, help=argparse.SUPPRESS)
    p.add_argument("--listen-all", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child_sim_node:
        _sim_node_child(args.child_sim_node, args.seconds, args.listen_all)
        return 0
    print("machine: {} cores, Python {}".format(os.cpu_count(), sys.version.split()[0]))
    if "sim" in args.only:
        bench_sim()
    if "sim_node" in args.only:
        bench_sim_node()
    scans = None
    if {"map", "memory"} & set(args.only):
        scans = collect_scans()
    if "map" in args.only:
        bench_map(scans)
    if "draw" in args.only:
        bench_draw()
    if "memory" in args.only:
        bench_memory(scans)
    if "node" in args.only:
        # In a process of its own, like the simulator node's: a rospy node belongs to one master.
        output = subprocess.run([sys.executable, "-m", "ndt2d_mapping.commands.benchmark", "--only", "node-child"],
                                universal_newlines=True, stdout=subprocess.PIPE, timeout=300).stdout
        print(output, end="")
    if "node-child" in args.only:
        bench_node()
    if "build" in args.only:
        bench_build()
    if "experiment" in args.only:
        bench_experiment()
    if args.json:
        with open(args.json, "w") as stream:
            json.dump(RESULTS, stream, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
