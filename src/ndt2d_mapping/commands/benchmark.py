"""benchmark: the speed and memory figures quoted in the README, measured here and now.

    benchmark                 # everything (the ROS parts start their own roslaunch on a free port)
    benchmark --only sim map  # some sections: sim, sim_node, map, match, draw, memory, node, realtime,
                              # build, logs, experiment
    benchmark --json out.json
    benchmark --soak 30       # memory over a long run: the demo in real time, RSS vs the map's data
    benchmark --soak 3 --soak-interval 10      # a short one, to check it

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

SECTIONS = ("sim", "sim_node", "map", "match", "draw", "memory", "node", "realtime", "build", "logs", "experiment")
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


SUBSCRIBED = ("/odom", "/tf", "/scan", "/ground_truth/odom", "/joint_states")


def subscribe_diagnostics():
    """The data_handle node's /diagnostics values, kept up to date (a mapping)."""
    from ..nodes.diagnostics_monitor import DiagnosticsMonitor

    return DiagnosticsMonitor()


def bench_sim_node(seconds: float = 20.0) -> None:
    """The simulator node at real_time_factor 0, everything published, measured on /clock
    (each world in a process of its own: a rospy node belongs to one master); then with
    a subscriber on every topic, so that every message is also serialised and sent."""
    print("simulator node through ROS (roslaunch sim.launch real_time_factor:=0; /clock, /odom, tf, /joint_states, "
          "/scan all published), sim seconds per wall second over {:.0f} s:".format(seconds))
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
    from ..laser_poses import ray_poses
    from ..poses import PoseHistory
    from ..route import RouteFollower, load_route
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
                scan = pending.pop(0)
                scans.append((scan, ray_poses(scan, history)))
    return scans


def bench_map(scans) -> None:
    from ..laser_poses import FixedSource
    from ..ndt import ReferenceGrid
    from ..presets import load_preset
    from ..scan import scan_points
    from ..session import Session

    print("map update per 720-ray scan ({} scans of willow_garage, per-ray poses; validation, (3.1)/(3.2), "
          "binning and cell update; best of 3 passes):".format(len(scans)))
    for preset, label in (("known_poses", "exact (known_poses)"), ("thesis_unconstrained", "thesis, vectorised")):
        config = load_preset(preset, {"frontend.gating": "none"})
        sources = [FixedSource(poses) for _, poses in scans]
        warm = Session(config)
        for (scan, _), source in zip(scans[:20], sources):  # warm-up
            warm.process(scan, source)
        per_scan = math.inf
        for _ in range(3):   # best of three passes over the scans, each on a new map
            session = Session(config)
            started = time.perf_counter()
            for (scan, _), source in zip(scans, sources):
                session.process(scan, source)
            per_scan = min(per_scan, (time.perf_counter() - started) / len(scans))
        report("map_update_us/" + preset, 1e6 * per_scan, "{:<28} {:7.1f} us per scan ({:,.0f} scans/s), {} cells".format(
            label, 1e6 * per_scan, 1 / per_scan, len(session.grid)))
    # The thesis's own order: every point binned one at a time, then every cell refitted after each scan.
    config = load_preset("thesis_unconstrained")
    grid = ReferenceGrid(config.cells)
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


def bench_match(scans) -> None:
    """Scan-to-map registration (the correlative search and its NDT refinement), timed
    call by call during SLAM over the willow_garage scans with the simulator's moderate
    wheel odometry drift added to their poses."""
    from .. import se2
    from ..laser_poses import FixedSource
    from ..presets import load_preset
    from ..session import Session
    from ..slam import estimator as estimator_module

    config = load_preset("default")
    timings: List[float] = []
    original = estimator_module.register

    def timed(*args, **kwargs):
        started = time.perf_counter()
        result = original(*args, **kwargs)
        timings.append(time.perf_counter() - started)
        return result

    # Drift as the realistic level does: 1.5 % scale, 0.84 deg/m to the left.
    drifted, previous, odom = [], None, None
    for scan, poses in scans:
        first = poses if np.ndim(poses) == 1 else poses[0]
        if previous is None:
            odom = np.asarray(first, dtype=float)
        else:
            step = se2.between(previous, first)
            d = math.hypot(step[0], step[1])
            odom = se2.compose(odom, (1.015 * step[0], 1.015 * step[1], step[2] + 0.0147 * d))
        correction = se2.compose(odom, se2.inverse(first))
        drifted.append((scan, FixedSource(se2.compose(correction, poses))))
        previous = first
    estimator_module.register = timed
    try:
        session = Session(config)
        started = time.perf_counter()
        for scan, source in drifted:
            session.process(scan, source)
        total = time.perf_counter() - started
    finally:
        estimator_module.register = original
    slam = session.statistics()["slam"]
    ms = 1000.0 * np.array(timings)
    report("match_ms/median", float(np.median(ms)),
           "scan-to-map registration per 720-ray scan (correlative search, NDT refinement of its distinct "
           "candidates): median {:.2f} ms, "
           "90th percentile {:.2f} ms ({} matches)".format(np.median(ms), np.percentile(ms, 90), len(ms)))
    report("slam_ms_per_scan", 1000.0 * total / len(drifted),
           "SLAM per scan in all (matching, keyframes, loop closure, ISAM2): {:.2f} ms ({} scans: {} matched, {} "
           "carried by odometry, {} keyframes, {} loop closures)".format(
               1000.0 * total / len(drifted), len(drifted), slam["scans_matched"], slam["scans_predicted"],
               slam["keyframes"], slam["loops_closed"]))
    per_keyframe = slam["keyframe_bytes"] / max(1, slam["keyframes"])
    report("keyframe_bytes", per_keyframe,
           "keyframe storage: {:,.0f} bytes per keyframe on average (at most 8 x keyframes.max_points {} + 56 = {:,})"
           "".format(per_keyframe, config.keyframes.max_points, 8 * config.keyframes.max_points + 56))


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
    from ..laser_poses import FixedSource
    from ..occupancy import map_bounds, occupancy_grid_size
    from ..presets import load_preset
    from ..session import Session

    print("memory (exact cells vs a 0.05 m occupancy grid covering the same ellipses):")
    session = Session(load_preset("known_poses"))
    for scan, poses in scans:
        session.process(scan, FixedSource(poses))
    grid = session.grid
    cells = grid.parameters()
    width, height = occupancy_grid_size(map_bounds(cells, 3.0), 0.05)
    nbytes = grid.nbytes()
    report("memory/map_bytes", nbytes, "willow_garage after {} scans: {:,} cells, {:,} bytes ({:.0f} per cell)".format(
        len(scans), len(grid), nbytes, nbytes / max(1, len(grid))))
    report("memory/occupancy_bytes", width * height, "0.05 m occupancy grid {} x {} px: {:,} bytes -> {:.1f}x the "
                                                     "map".format(width, height, width * height, width * height / nbytes))


def bench_node(seconds: float = 20.0, rate: float = 40.0, beams: int = 2000) -> None:
    """data_handle fed a 40 Hz, 2,000-ray laser (wall time, no simulator): does its queue grow?"""
    import rospy
    import tf2_ros
    from sensor_msgs.msg import LaserScan

    from ..nodes.conversions import transform_msg

    print("data_handle node fed {:.0f} Hz, {:,}-ray scans for {:.0f} s (tf odom -> laser on a 1 m circle at 0.5 m/s, "
          "0.5 rad/s in a 12 x 8 m room, each ray cast from its own time's pose; the default preset, SLAM):".format(
              rate, beams, seconds))
    with roslaunch("ndt2d_mapping", "mapping.launch", "show_window:=false", "use_sim_time:=false",
                   "save_path:=/tmp/ndt2d_benchmark_node.yaml"):
        _init_node("benchmark")
        diagnostics = subscribe_diagnostics()
        laser = rospy.Publisher("/scan", LaserScan, queue_size=100)
        broadcaster = tf2_ros.TransformBroadcaster()
        deadline = time.time() + 60
        while laser.get_num_connections() == 0 and time.time() < deadline:
            time.sleep(0.05)
        angles = -math.pi + 2 * math.pi * np.arange(beams) / beams
        period = 1.0 / rate

        def pose_at(t):          # a 1 m circle at 0.5 rad/s: 0.5 m/s
            t = np.asarray(t, dtype=float)
            return np.stack([np.cos(0.5 * t), np.sin(0.5 * t), 0.5 * t + math.pi / 2], axis=-1)

        def room_ranges(t0):     # the room's walls, each ray from the laser pose at its own time
            poses = pose_at(t0 + period * np.arange(beams) / beams)
            heading = poses[:, 2] + angles
            d = np.stack([np.cos(heading), np.sin(heading)], axis=1)
            with np.errstate(divide="ignore"):
                tx = np.where(d[:, 0] > 0, 6.0 - poses[:, 0], -6.0 - poses[:, 0]) / d[:, 0]
                ty = np.where(d[:, 1] > 0, 4.0 - poses[:, 1], -4.0 - poses[:, 1]) / d[:, 1]
            return np.minimum(np.abs(tx), np.abs(ty)).astype(np.float32).tolist()

        sent = 0
        started = time.time()
        next_time = started
        while time.time() - started < seconds:
            now = time.time()
            t = now - started
            broadcaster.sendTransform(transform_msg(now, "odom", "laser", tuple(pose_at(t))))
            stamp = now - period   # the sweep just ended
            msg = LaserScan()
            msg.header.stamp = rospy.Time.from_sec(stamp)
            msg.header.frame_id = "laser"
            msg.angle_min, msg.angle_increment = -math.pi, 2 * math.pi / beams
            msg.angle_max = msg.angle_min + msg.angle_increment * (beams - 1)
            msg.time_increment, msg.scan_time = period / beams, period
            msg.range_min, msg.range_max = 0.1, 30.0
            msg.ranges = room_ranges(t - period)
            laser.publish(msg)
            sent += 1
            next_time += period
            time.sleep(max(0.0, next_time - time.time()))
        time.sleep(3.0)
    used = int(diagnostics.get("scans_used", 0))
    skipped = {k: v for k, v in diagnostics.items() if k.startswith("scans_skipped")}
    report("node/sent", sent, "scans sent {}, used {}, skipped {}, dropped from the full queue {}; queue length max "
           "{} (at the end {}); mean processing {} ms per scan; SLAM: {} matched, {} carried by odometry, {} failed "
           "matches; the node's CPU {}% of one core".format(
               sent, used, skipped, diagnostics.get("scans_dropped"), diagnostics.get("max_queue_length"),
               diagnostics.get("queue_length"), diagnostics.get("mean_processing_ms"),
               diagnostics.get("slam/matched"), diagnostics.get("slam/predicted"),
               diagnostics.get("slam/failed_matches"), diagnostics.get("cpu_percent")))
    RESULTS["node/used"] = used
    RESULTS["node/max_queue"] = diagnostics.get("max_queue_length")


def bench_build() -> None:
    """build_map on Freiburg 079: known_poses on the corrected log, default (SLAM) on the
    same log made raw with moderate drifting odometry (corrupt_odometry, seed 1), in one
    run so that their ratio holds."""
    import tempfile

    from ..carmen import carmen_scans
    from ..odometry_noise import MODERATE, corrupt_log
    from ..offline import build
    from ..presets import load_preset
    from ..trajectory import Trajectory, evaluate, read_tum

    if not os.path.isfile(FREIBURG):
        print("build_map: {} not found; skipped".format(FREIBURG))
        return
    session, known = build(load_preset("known_poses"), carmen_scans(FREIBURG), FREIBURG)
    report("build_map_scans_per_s", known.scans_per_second,
           "build_map on freiburg-079-corrected.log.gz, known_poses: {} scans in {:.2f} s = {:,.0f} scans/s (gzip "
           "reading and parsing included), {:,} cells".format(known.scans_read, known.seconds, known.scans_per_second,
                                                             len(session.grid)))
    with tempfile.TemporaryDirectory() as folder:
        raw, truth = os.path.join(folder, "raw.log.gz"), os.path.join(folder, "truth.tum")
        corrupt_log(FREIBURG, raw, truth, MODERATE, seed=1)
        session, slam = build(load_preset("default"), carmen_scans(raw), raw)
        result = evaluate(read_tum(truth), Trajectory.from_records(slam.trajectory))
    loops = session.statistics()["slam"]["loops_closed"]
    report("slam_build_scans_per_s", slam.scans_per_second,
           "build_map, default (SLAM) on it with moderate drifting odometry: {:,.0f} scans/s ({:.1f} s), 1/{:.0f} of "
           "known_poses; ATE {:.3f} m, {} loop closures".format(
               slam.scans_per_second, slam.seconds, known.scans_per_second / slam.scans_per_second,
               result.absolute.rmse, loops))
    RESULTS["slam_build_ratio"] = known.scans_per_second / slam.scans_per_second


# Issue 16's speed targets: scans/s of SLAM on Freiburg 079 and on each thinned log, SLAM
# against the known-poses build of the same log in the same run, one registration.
LOG_TARGETS = {"freiburg-079": 250.0}
THINNED_TARGET, RATIO_TARGET, MATCH_TARGET_MS = 100.0, 20.0, 3.0


def bench_logs(folder: str = "", model: str = "pr_moderate", seed: int = 1) -> None:
    """SLAM (default preset) on every recorded log, its odometry corrupted (``model``,
    ``seed``), against known_poses on the corrected log in the same run: scans/s of both,
    their ratio, and one registration (correlative search + NDT refinement, timed call by
    call).  The logs of ../shared/datasets where present, else the test excerpt."""
    import glob
    import tempfile

    from ..carmen import carmen_scans
    from ..offline import build
    from ..presets import load_preset
    from ..robustness import model_spec
    from ..odometry_noise import corrupt_log
    from ..slam import estimator as estimator_module

    folder = folder or os.path.dirname(FREIBURG)
    logs = sorted(glob.glob(os.path.join(folder, "*-corrected.log.gz")))
    if not logs:
        logs = [os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(
            __file__))))), "tests", "data", "freiburg-101-excerpt.log.gz")]
    print("SLAM on recorded logs ({} odometry, seed {}) against known_poses on the corrected log; targets: >= {:.0f} "
          "scans/s on freiburg-079, >= {:.0f} on the others, SLAM >= 1/{:.0f} of known_poses, a registration <= {:.0f} "
          "ms:".format(model, seed, LOG_TARGETS["freiburg-079"], THINNED_TARGET, RATIO_TARGET, MATCH_TARGET_MS))
    odometry_model, _ = model_spec(model)
    original = estimator_module.register
    for path in logs:
        name = os.path.basename(path).replace("-corrected.log.gz", "").replace(".log.gz", "")
        _, known = build(load_preset("known_poses"), carmen_scans(path), path)
        timings: List[float] = []

        def timed(*args, **kwargs):
            started = time.perf_counter()
            result = original(*args, **kwargs)
            timings.append(time.perf_counter() - started)
            return result

        with tempfile.TemporaryDirectory() as work:
            raw, truth = os.path.join(work, "raw.log.gz"), os.path.join(work, "truth.tum")
            corrupt_log(path, raw, truth, odometry_model, seed=seed)
            estimator_module.register = timed
            try:
                _, slam = build(load_preset("default"), carmen_scans(raw), raw)
            finally:
                estimator_module.register = original
        ratio = known.scans_per_second / max(1e-9, slam.scans_per_second)
        median = 1000.0 * float(np.median(timings)) if timings else float("nan")
        target = LOG_TARGETS.get(name, THINNED_TARGET)
        RESULTS["logs/" + name] = {"slam_scans_per_s": slam.scans_per_second, "known_scans_per_s":
                                   known.scans_per_second, "ratio": ratio, "registration_ms_median": median}
        report("logs/" + name + "/slam_scans_per_s", slam.scans_per_second,
               "{:<16} {:6,} scans: SLAM {:5.0f} scans/s ({}), known_poses {:6,.0f} scans/s, 1/{:.0f} of it ({}); "
               "registration median {:.1f} ms, 90th percentile {:.1f} ms ({})".format(
                   name, slam.scans_read, slam.scans_per_second, "met" if slam.scans_per_second >= target else
                   "target {:.0f}".format(target), known.scans_per_second, ratio,
                   "met" if ratio <= RATIO_TARGET else "target 1/{:.0f}".format(RATIO_TARGET), median,
                   1000.0 * float(np.percentile(timings, 90)) if timings else float("nan"),
                   "met" if median <= MATCH_TARGET_MS else "target {:.0f} ms".format(MATCH_TARGET_MS)))


def bench_realtime(seconds: float = 60.0) -> None:
    """The simulator in real time (willow_garage, realistic odometry) and data_handle with
    SLAM: does the mapper keep up with 10 Hz × 720 rays?"""
    print("data_handle (SLAM) with the simulator at real time on willow_garage, realistic wheel odometry, the route "
          "driven for {:.0f} s:".format(seconds))
    with roslaunch("ndt2d_mapping", "demo.launch", "real_time_factor:=1", "show_window:=false",
                   "save_path:=/tmp/ndt2d_benchmark_realtime.yaml", "trajectory_file:=", "truth_file:=/dev/null"):
        _init_node("benchmark")
        diagnostics = subscribe_diagnostics()
        deadline = time.time() + 90
        while "scans_received" not in diagnostics and time.time() < deadline:
            time.sleep(0.2)
        start = dict(diagnostics)
        time.sleep(seconds)
        end = dict(diagnostics)
    received = int(end.get("scans_received", 0)) - int(start.get("scans_received", 0))
    used = int(end.get("scans_used", 0)) - int(start.get("scans_used", 0))
    share = used / received if received else math.nan
    report("realtime/used_share", share,
           "scans received {}, used {} ({:.1%}); queue length at most {} (bound 50), dropped {}; SLAM matching {} ms "
           "per matched scan, {} keyframes, {} loop closures; the node's CPU {}% of one core".format(
               received, used, share, end.get("max_queue_length"), end.get("scans_dropped"),
               end.get("slam/matching_ms"), end.get("slam/keyframes"), end.get("slam/loops_closed"),
               end.get("cpu_percent")))
    RESULTS["realtime/max_queue"] = end.get("max_queue_length")


def bench_experiment() -> None:
    from ..experiments import run_mapping

    result = run_mapping("willow_garage", "default", odometry="realistic")
    report("experiment_rtf", result.real_time_factor,
           "in-process experiment (willow_garage, default preset (SLAM), realistic odometry, whole route, scoring "
           "excluded): {:.0f} s of driving in {:.1f} s = {:.1f}x real time".format(
               result.route_time, result.wall_time, result.real_time_factor))



# ------------------------------------------------------------------ soak: memory over a long run
DRIVE_ROUTE = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(
    __file__))))), "scripts", "drive_route")
SOAK_LAUNCH = """<launch>
  <include file="$(find ndt2d_mapping)/launch/sim.launch">
    <arg name="world" value="{world}"/>
    <arg name="real_time_factor" value="{rate}"/>
  </include>
  <include file="$(find ndt2d_mapping)/launch/mapping.launch">
    <arg name="show_window" value="false"/>
    <arg name="save_path" value="{save_path}"/>
    <arg name="output" value="log"/>
  </include>
</launch>
"""


# With --soak-tracemalloc (or --soak-malloc-trim): put on the nodes' PYTHONPATH, so that
# data_handle (only it) traces its allocations and, every interval, writes the sites that
# grew since the first snapshot (taken a minute in, after start-up) to
# tracemalloc-<pid>.txt (or gives the memory glibc keeps for reuse back every interval);
# the node's code is not touched.
SOAK_SITECUSTOMIZE = """
import os, sys
if sys.argv and sys.argv[0].endswith("data_handle") and (os.environ.get("NDT2D_TRACEMALLOC_DIR") or
                                                         os.environ.get("NDT2D_MALLOC_TRIM")):
    import threading, time

    def _trim(interval=float(os.environ.get("NDT2D_SOAK_S", "60"))):
        import ctypes
        libc = ctypes.CDLL("libc.so.6")
        while True:
            time.sleep(interval)
            libc.malloc_trim(0)

    def _trace(folder=os.environ.get("NDT2D_TRACEMALLOC_DIR"), interval=float(os.environ.get("NDT2D_SOAK_S", "60"))):
        import gc, tracemalloc
        tracemalloc.start(8)
        ignore = [tracemalloc.Filter(False, tracemalloc.__file__), tracemalloc.Filter(False, __file__),
                  tracemalloc.Filter(False, "<frozen importlib._bootstrap>"), tracemalloc.Filter(False, "*linecache.py")]
        time.sleep(60.0)
        gc.collect()
        first = tracemalloc.take_snapshot().filter_traces(ignore)
        while True:
            time.sleep(interval)
            gc.collect()
            grown = tracemalloc.take_snapshot().filter_traces(ignore).compare_to(first, "traceback")
            lines = ["traced now {{:.2f}} MB".format(tracemalloc.get_traced_memory()[0] / 1e6)]
            for stat in grown[:12]:
                lines.append("{{:+9.1f}} KB {{:+7d}} blocks".format(stat.size_diff / 1e3, stat.count_diff))
                lines.extend("    " + line for line in stat.traceback.format()[-4:])
            path = os.path.join(folder, "tracemalloc-{{}}.txt".format(os.getpid()))
            with open(path + ".tmp", "w") as stream:
                stream.write("\\n".join(lines) + "\\n")
            os.replace(path + ".tmp", path)

    if os.environ.get("NDT2D_MALLOC_TRIM"):
        threading.Thread(target=_trim, name="malloc_trim", daemon=True).start()
    if os.environ.get("NDT2D_TRACEMALLOC_DIR"):
        threading.Thread(target=_trace, name="tracemalloc", daemon=True).start()
"""


def rss_bytes(pid: int) -> int:
    """Resident memory of process ``pid`` (VmRSS of /proc/PID/status), bytes."""
    with open("/proc/{}/status".format(pid)) as stream:
        for line in stream:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    return 0


def growth_per_minute(minutes, values) -> float:
    """Least-squares slope of ``values`` over ``minutes`` (per minute; nan with < 2 samples)."""
    if len(minutes) < 2:
        return math.nan
    return float(np.polyfit(np.asarray(minutes, dtype=float), np.asarray(values, dtype=float), 1)[0])


def soak_summary(samples: List[Dict[str, float]]) -> Dict[str, float]:
    """Growth rates (MB/min) of the mapper's RSS and of its map's own data (keyframe points
    and cells), fitted after the first sample (start-up: imports, the first map)."""
    use = samples[1:] if len(samples) > 2 else samples
    minutes = [s["minute"] for s in use]
    rss = growth_per_minute(minutes, [s["rss"] / 1e6 for s in use])
    data = growth_per_minute(minutes, [(s["keyframe_bytes"] + s["map_bytes"]) / 1e6 for s in use])
    scans = growth_per_minute(minutes, [s["scans_received"] for s in use])
    keyframes = growth_per_minute(minutes, [s["keyframes"] for s in use])
    return {"rss_mb_per_min": rss, "map_data_mb_per_min": data, "other_mb_per_min": rss - data,
            "scans_per_min": scans, "keyframes_per_min": keyframes,
            "other_kb_per_scan": 1000.0 * (rss - data) / scans if scans > 0 else math.nan,
            "other_kb_per_keyframe": 1000.0 * (rss - data) / keyframes if keyframes > 0 else math.nan}


def bench_soak(minutes: float = 30.0, interval: float = 60.0, world: str = "willow_garage",
               trace: bool = False, trim: bool = False) -> None:
    """The demo in real time for ``minutes`` (the route driven again and again): the
    data_handle node's RSS (/proc/PID/status) and its map's own data (keyframe points and
    cells, from /diagnostics) every ``interval`` s, and both growth rates; with ``trace``
    also what grew in the node's Python heap (tracemalloc, SOAK_SITECUSTOMIZE).  Needs no
    data outside the repository."""
    import glob
    import tempfile

    print("soak: data_handle (SLAM, the default preset) with the simulator at real time on {}, the route driven "
          "again and again for {:g} min; RSS and the map's data every {:g} s:".format(world, minutes, interval),
          flush=True)
    folder = tempfile.mkdtemp(prefix="ndt2d_soak_")
    launch = os.path.join(folder, "soak.launch")
    with open(launch, "w") as stream:
        stream.write(SOAK_LAUNCH.format(world=world, rate=1, save_path=os.path.join(folder, "soak.yaml")))
    samples: List[Dict[str, float]] = []
    saved_env = {k: os.environ.get(k) for k in ("PYTHONPATH", "NDT2D_TRACEMALLOC_DIR", "NDT2D_SOAK_S",
                                                "NDT2D_MALLOC_TRIM")}
    if trace or trim:
        with open(os.path.join(folder, "sitecustomize.py"), "w") as stream:
            stream.write(SOAK_SITECUSTOMIZE.format())
        os.environ["PYTHONPATH"] = folder + os.pathsep + os.environ.get("PYTHONPATH", "")
        os.environ["NDT2D_SOAK_S"] = str(interval)
        if trace:
            os.environ["NDT2D_TRACEMALLOC_DIR"] = folder
        if trim:
            os.environ["NDT2D_MALLOC_TRIM"] = "1"
            print("  (data_handle gives the memory malloc keeps for reuse back every {:g} s: malloc_trim)".format(
                interval), flush=True)
    try:
        _soak_run(launch, minutes, interval, world, samples)
    finally:
        for key, value in saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    summary = soak_summary(samples)
    summary["laps"] = samples[-1].get("laps", 0) if samples else 0
    RESULTS["soak"] = {"samples": samples, **summary}
    report("soak/rss_mb_per_min", summary["rss_mb_per_min"],
           "growth: RSS {:.2f} MB/min, the map's own data (keyframe points + cells) {:.2f} MB/min: {:.2f} MB/min "
           "besides ({:.2f} KB per scan received, {:.1f} KB per keyframe); {:.0f} scans/min, {:.1f} keyframes/min, "
           "{} laps of the route".format(summary["rss_mb_per_min"], summary["map_data_mb_per_min"],
                                        summary["other_mb_per_min"], summary["other_kb_per_scan"],
                                        summary["other_kb_per_keyframe"], summary["scans_per_min"],
                                        summary["keyframes_per_min"], summary["laps"]))
    for path in glob.glob(os.path.join(folder, "tracemalloc-*.txt")):
        print("  what grew in data_handle's Python heap since its first minute (tracemalloc):")
        print("    " + open(path).read().replace("\n", "\n    ").rstrip())


def _soak_run(launch: str, minutes: float, interval: float, world: str, samples: List[Dict[str, float]]) -> None:
    """Run the soak's launch file and fill ``samples`` (see :func:`bench_soak`)."""
    with roslaunch(launch):
        _init_node("benchmark_soak")
        import rosgraph
        import rosnode
        import rospy
        import xmlrpc.client

        diagnostics = subscribe_diagnostics()
        deadline = time.time() + 120
        while "scans_received" not in diagnostics and time.time() < deadline:
            time.sleep(0.5)
        master = rosgraph.Master("/benchmark_soak")
        uri = rosnode.get_api_uri(master, "/data_handle")
        pid = xmlrpc.client.ServerProxy(uri).getPid("/benchmark_soak")[2]
        driver = None
        laps = 0
        started = time.time()
        next_sample = started
        print("  {:>6} {:>9} {:>15} {:>12} {:>10} {:>8} {:>9}".format(
            "minute", "RSS [MB]", "keyframes [MB]", "cells [MB]", "keyframes", "cells", "scans"), flush=True)
        try:
            while True:
                now = time.time()
                if driver is None or driver.poll() is not None:
                    laps += driver is not None
                    driver = subprocess.Popen([sys.executable, DRIVE_ROUTE, "_route:=" + world,
                                               "_exit_when_done:=true", "__name:=soak_route"],
                                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                if now >= next_sample:
                    values = dict(diagnostics)
                    sample = {"minute": (now - started) / 60.0, "rss": rss_bytes(pid), "laps": laps,
                              "keyframe_bytes": float(values.get("slam/keyframe_bytes", 0)),
                              "map_bytes": float(values.get("map_bytes", 0)),
                              "keyframes": float(values.get("slam/keyframes", 0)),
                              "cells": float(values.get("cells", 0)),
                              "scans_received": float(values.get("scans_received", 0))}
                    samples.append(sample)
                    print("  {:6.1f} {:9.1f} {:15.2f} {:12.2f} {:10.0f} {:8.0f} {:9.0f}".format(
                        sample["minute"], sample["rss"] / 1e6, sample["keyframe_bytes"] / 1e6,
                        sample["map_bytes"] / 1e6, sample["keyframes"], sample["cells"], sample["scans_received"]),
                        flush=True)
                    next_sample += interval
                if now - started >= minutes * 60.0:
                    break
                time.sleep(1.0)
        finally:
            if driver is not None and driver.poll() is None:
                driver.terminate()
                driver.wait(10)
            rospy.signal_shutdown("soak done")


def _malloc_trim() -> None:
    """Give the memory malloc keeps for reuse back to the system (glibc), if it can."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def bench_soak_in_process(scans: int = 3000, every: int = 1000) -> None:
    """What grows, in process: a SLAM Session fed synthetic scans (a furnished 8 x 6 m room,
    an ellipse driven at 0.5 m/s, 10 Hz) under tracemalloc; RSS and the traced Python
    heap every ``every`` scans, then the allocation sites that grew most (Python objects;
    native memory - GTSAM, malloc - shows only in RSS)."""
    import gc
    import tracemalloc

    from ..laser_poses import FixedSource
    from ..presets import load_preset
    from ..scan import ScanData
    from ..session import Session

    print("soak in process: {} synthetic scans through a SLAM Session, tracemalloc on:".format(scans), flush=True)
    walls = [(-4, -3, 4, -3), (4, -3, 4, 3), (4, 3, -4, 3), (-4, 3, -4, -3), (1.3, 0.3, 1.7, 0.3), (1.7, 0.3, 1.7, 0.7),
             (1.7, 0.7, 1.3, 0.7), (1.3, 0.7, 1.3, 0.3), (-3.1, -2.3, -1.9, -2.3), (-1.9, -2.3, -1.9, -1.7)]
    segments = np.array(walls, dtype=float)
    angles = -math.pi + np.arange(720) * (2 * math.pi / 720)

    def ranges_at(pose):
        x, y, yaw = pose
        heading = yaw + angles
        dx, dy = np.cos(heading)[:, None], np.sin(heading)[:, None]
        ax, ay = segments[None, :, 0], segments[None, :, 1]
        ex, ey = segments[None, :, 2] - ax, segments[None, :, 3] - ay
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((ax - x) * ey - (ay - y) * ex) / den
            u = ((ax - x) * dy - (ay - y) * dx) / den
        hit = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
        return np.where(hit, t, np.inf).min(axis=1)

    session = Session(load_preset("default"), "map")
    rng = np.random.default_rng(0)
    tracemalloc.start(10)
    snapshots = []
    started = time.perf_counter()
    for k in range(scans):
        a = 0.025 * k
        pose = (2.0 * math.cos(a), 1.3 * math.sin(a), a + math.pi / 2)
        ranges = ranges_at(pose) + rng.normal(0.0, 0.01, len(angles))
        session.process(ScanData(10.0 + 0.1 * k, ranges, -math.pi, float(angles[-1]), 2 * math.pi / 720,
                                 range_min=0.1, range_max=30.0, frame_id="laser"), FixedSource(pose))
        if k % 50 == 0:      # what the node's outputs read now and then
            session.update_map()
            session.statistics()
            _ = session.path
        if (k + 1) % every == 0:
            gc.collect()
            _malloc_trim()           # RSS then counts what is held, not what malloc kept for reuse
            snapshots.append(tracemalloc.take_snapshot())
            stats = session.statistics()
            print("  {:6d} scans, {:4.0f} s: RSS {:6.1f} MB, Python heap {:6.2f} MB, {} keyframes ({:.2f} MB of "
                  "points), cells {:.2f} MB".format(k + 1, time.perf_counter() - started, rss_bytes(os.getpid()) / 1e6,
                                                    tracemalloc.get_traced_memory()[0] / 1e6,
                                                    stats["slam"]["keyframes"], stats["slam"]["keyframe_bytes"] / 1e6,
                                                    stats["map_bytes"] / 1e6), flush=True)
    tracemalloc.stop()
    if len(snapshots) >= 2:
        grown = snapshots[-1].compare_to(snapshots[0], "lineno")
        print("  grew most between the first and the last sample ({} scans):".format(every * (len(snapshots) - 1)))
        for stat in grown[:8]:
            frame = stat.traceback[0]
            print("    {:+8.1f} KB ({:+d} blocks) {}:{}".format(stat.size_diff / 1e3, stat.count_diff,
                                                              os.path.relpath(frame.filename), frame.lineno))


def _in_child(part: str, timeout: float) -> None:
    """Run benchmark ``part`` in a process of its own (like the simulator node's: a rospy
    node belongs to one master) and print what it printed."""
    output = subprocess.run([sys.executable, "-m", "ndt2d_mapping.commands.benchmark", "--only", part],
                            universal_newlines=True, stdout=subprocess.PIPE, timeout=timeout).stdout
    print(output, end="")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="benchmark", description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--only", nargs="+", choices=SECTIONS + ("node-child", "realtime-child"), default=list(SECTIONS))
    p.add_argument("--json", help="write the figures to this JSON file")
    p.add_argument("--child-sim-node", help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, default=20.0, help=argparse.SUPPRESS)
    p.add_argument("--listen-all", action="store_true", help=argparse.SUPPRESS)
    soak = p.add_argument_group("soak: memory over a long run (instead of the sections)")
    soak.add_argument("--soak", type=float, nargs="?", const=30.0, metavar="MINUTES",
                      help="run the demo in real time for MINUTES (default 30; the route again and again) and print "
                           "data_handle's RSS and its map's data every --soak-interval, and their growth rates")
    soak.add_argument("--soak-interval", type=float, default=60.0, metavar="SECONDS",
                      help="seconds between samples (default: %(default)s; e.g. 10 with a short --soak to check it)")
    soak.add_argument("--soak-world", default="willow_garage", help="the world driven (default: %(default)s)")
    soak.add_argument("--soak-tracemalloc", action="store_true",
                      help="also trace data_handle's Python allocations and print what grew (slows the node)")
    soak.add_argument("--soak-malloc-trim", action="store_true",
                      help="data_handle calls malloc_trim every --soak-interval: what RSS holds besides what malloc "
                           "keeps for reuse")
    soak.add_argument("--soak-in-process", type=int, metavar="SCANS",
                      help="instead: SCANS synthetic scans through a SLAM Session under tracemalloc, and what grew")
    args = p.parse_args(argv)
    if args.child_sim_node:
        _sim_node_child(args.child_sim_node, args.seconds, args.listen_all)
        return 0
    if args.soak is not None or args.soak_in_process:
        if args.soak_in_process:
            bench_soak_in_process(args.soak_in_process, max(1, args.soak_in_process // 3))
        else:
            bench_soak(args.soak, args.soak_interval, args.soak_world, args.soak_tracemalloc, args.soak_malloc_trim)
        if args.json:
            with open(args.json, "w") as stream:
                json.dump(RESULTS, stream, indent=2)
        return 0
    print("machine: {} cores, Python {}".format(os.cpu_count(), sys.version.split()[0]))
    if "sim" in args.only:
        bench_sim()
    if "sim_node" in args.only:
        bench_sim_node()
    scans = None
    if {"map", "memory", "match"} & set(args.only):
        scans = collect_scans()
    if "map" in args.only:
        bench_map(scans)
    if "match" in args.only:
        bench_match(scans if scans is not None else collect_scans())
    if "draw" in args.only:
        bench_draw()
    if "memory" in args.only:
        bench_memory(scans)
    if "node" in args.only:
        _in_child("node-child", timeout=300)
    if "node-child" in args.only:
        bench_node()
    if "realtime" in args.only:
        _in_child("realtime-child", timeout=400)
    if "realtime-child" in args.only:
        bench_realtime()
    if "build" in args.only:
        bench_build()
    if "logs" in args.only:
        bench_logs()
    if "experiment" in args.only:
        bench_experiment()
    if args.json:
        with open(args.json, "w") as stream:
            json.dump(RESULTS, stream, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
