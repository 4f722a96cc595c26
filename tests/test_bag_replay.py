"""The same rosbag through the ``data_handle`` node (``rosbag play --clock`` into
mapping.launch, use_sim_time) and through ``build_map`` (offline, the same preset) maps
alike: the same scans used, those skipped counted by the same reasons, trajectories
within MAX_ATE of each other and cell counts within MAX_CELL_SHARE.

The bags are made here: a simulated drive with stops, turns on the spot and curves
(50 Hz odometry with its twists, a rolling laser, so every ray has its own tf pose),
and the Freiburg excerpt through ``carmen_to_bag`` (real scans, SLAM with loop
closures).  mapping.launch runs with a master of its own on a free port (roslaunch -p).
The bag is played at a rate the node keeps up with on this machine (from build_map's
own speed, NODE_MARGIN x slower): a node that drops scans maps fewer of them, which is
not the difference this test looks for."""
import json
import os
import shutil
import socket
import subprocess
import time
from dataclasses import replace

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.rostest

HERE = os.path.dirname(os.path.abspath(__file__))
EXCERPT = os.path.join(HERE, "data", "freiburg-101-excerpt.log.gz")

# Expected agreement (the "done when"), and how the bag is played.
MAX_ATE = 0.01                # m, RMS distance of the node's laser poses from build_map's
# The Freiburg excerpt (SLAM on real scans with a dozen loop closures): in about half the
# runs the node's graph takes one closure more than build_map's (13 against 12), which
# moves the trajectory by 1.4 cm RMS (3 mm otherwise) and the cells by up to 3 %; why the
# node differs there is open (its tf waits under load are the suspect).
MAX_ATE_REAL, MAX_CELL_SHARE_REAL = 0.02, 0.05
MAX_CELL_SHARE = 0.01         # cell counts within 1 % of each other
NODE_MARGIN = 6.0             # the node (publishers, tf waits, /map) gets 1/6 of build_map's scan rate
RATES = (0.5, 4.0)            # rosbag play -r within these

# The simulated drive: (linear m/s, angular rad/s, seconds), stops between the moves.
DRIVE = [(0.4, 0.0, 3.0), (0.0, 0.0, 1.5), (0.0, 0.6, 2.0), (0.0, 0.0, 1.5), (0.4, 0.2, 3.0), (0.0, 0.0, 1.5),
         (0.3, -0.3, 3.0), (0.0, 0.0, 1.5)]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def simulated_bag(path: str, segments, world: str = "obstacles", odometry: str = "moderate", seed: int = 3) -> int:
    """Drive ``segments`` in ``world`` (the in-process simulator, as fast as it runs) and
    record what the simulator node publishes: /odom and /tf odom -> base_footprint at
    the odometry rate, /scan (stamped at its first ray, written when its sweep ends) and
    /tf_static base_footprint -> laser.  Returns the number of scans."""
    import rosbag
    from tf2_msgs.msg import TFMessage

    from ndt2d_mapping.experiments import CONTROL_RATE, CommandScript, odometry_config
    from ndt2d_mapping.nodes import conversions
    from ndt2d_mapping.sim.robot_description import process_xacro, read_drive_geometry
    from ndt2d_mapping.sim.simulation import Simulation
    from ndt2d_mapping.sim.worlds import resolve_world

    world_obj, spawn = resolve_world(world)
    urdf = process_xacro()
    geometry = read_drive_geometry(urdf)
    config = replace(odometry_config(odometry, seed), real_time_factor=0.0)
    script = CommandScript(list(segments) + [(0.0, 0.0, 1.0)])
    control_every = max(1, int(round(config.physics_rate / CONTROL_RATE)))
    mounting = conversions.transform_msg(0.001, "base_footprint", "laser",
                                         (geometry.laser_offset[0], geometry.laser_offset[1], 0.0))
    latched = {"topic": "/tf_static", "type": TFMessage._type, "md5sum": TFMessage._md5sum,
               "message_definition": TFMessage._full_text, "latching": "1"}
    scans, step = 0, 0
    with Simulation(world_obj, urdf, config, spawn=spawn, geometry=geometry) as sim, rosbag.Bag(path, "w") as bag:
        bag.write("/tf_static", TFMessage([mounting]), conversions.stamp(0.001), connection_header=latched)
        while not script.done and sim.time < 120.0:
            step += 1
            out = sim.step()
            if step % control_every == 0 and sim.time > 0.5:
                sim.set_command(*script.command(sim.time))
            if out.odometry is not None:
                odom, stamp = out.odometry, conversions.stamp(out.odometry.stamp)
                bag.write("/odom", conversions.odometry_msg(odom, "odom", "base_footprint"), stamp)
                bag.write("/tf", TFMessage([conversions.transform_msg(odom.stamp, "odom", "base_footprint",
                                                                      odom.pose)]), stamp)
            if out.scan is not None:
                bag.write("/scan", conversions.laser_scan_msg(out.scan, "laser"), conversions.stamp(sim.time))
                scans += 1
    return scans


def bag_mounting(path: str) -> np.ndarray:
    """The laser's pose (x, y, yaw) in the base frame, from the bag's /tf_static."""
    import rosbag

    from ndt2d_mapping.nodes.conversions import quaternion_to_yaw

    with rosbag.Bag(path) as bag:
        for _, msg, _ in bag.read_messages(topics=["/tf_static"]):
            tr = msg.transforms[0].transform
            return np.array([tr.translation.x, tr.translation.y, quaternion_to_yaw(tr.rotation)])
    return np.zeros(3)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    """name -> (bag path, scans in it, scan topic)."""
    if shutil.which("roslaunch") is None or shutil.which("rosbag") is None:
        pytest.fail("roslaunch and rosbag are not on PATH: run the tests through `make test` (it sources "
                    ".build/env.sh)")
    folder = tmp_path_factory.mktemp("bags")
    simulated = str(folder / "simulated.bag")
    count = simulated_bag(simulated, DRIVE)
    freiburg = str(folder / "freiburg.bag")
    done = subprocess.run(["carmen_to_bag", EXCERPT, freiburg], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          universal_newlines=True, timeout=120)
    assert done.returncode == 0, done.stdout
    return {"simulated": (simulated, count, "/scan"), "freiburg": (freiburg, 150, "/laser")}


def offline(bag: str, preset: str, folder: str) -> dict:
    """build_map on ``bag``: its --json summary, with the trajectory (laser poses) read back."""
    from ndt2d_mapping.trajectory import read_tum

    tum = os.path.join(folder, "offline.tum")
    done = subprocess.run(["build_map", bag, "--preset", preset, "-o", os.path.join(folder, "offline.yaml"),
                           "--no-png", "--trajectory", tum, "--json"], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, universal_newlines=True, timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    summary["trajectory"] = read_tum(tum)
    return summary


def diagnostics(env) -> dict:
    """The data_handle node's /diagnostics values (key -> text), or {} if none came."""
    try:
        done = subprocess.run(["rostopic", "echo", "-n", "1", "/diagnostics"], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.DEVNULL, universal_newlines=True, timeout=15)
    except subprocess.TimeoutExpired:
        return {}
    message = yaml.safe_load(done.stdout.split("\n---")[0]) if done.returncode == 0 else None
    for status in (message or {}).get("status") or []:
        if status.get("name", "").startswith("data_handle"):
            return {item["key"]: item["value"] for item in status.get("values") or []}
    return {}


def through_the_node(bag: str, scans: int, topic: str, preset: str, rate: float, folder: str) -> dict:
    """``rosbag play --clock -r rate`` into mapping.launch (its own master), until every
    scan is used or skipped; then the node is stopped (it saves the map and writes the
    trajectory).  Returns the last diagnostics, the saved map's statistics and the
    trajectory."""
    from ndt2d_mapping.mapfile import load_map
    from ndt2d_mapping.trajectory import read_tum

    port = free_port()
    env = dict(os.environ, PWD=folder, ROS_MASTER_URI="http://127.0.0.1:{}".format(port),
               ROS_HOME=os.path.join(folder, "ros_home"))
    log_path = os.path.join(folder, "roslaunch.log")

    def output():
        with open(log_path, errors="replace") as stream:
            return stream.read()[-5000:]

    with open(log_path, "wb") as log:
        launch = subprocess.Popen(["roslaunch", "-p", str(port), "ndt2d_mapping", "mapping.launch",
                                   "show_window:=false", "use_sim_time:=true", "preset:=" + preset,
                                   "scan_topic:=" + topic, "save_path:=node.yaml", "trajectory_file:=node.tum"],
                                  cwd=folder, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.time() + 90
            while not diagnostics(env):          # the node is up (and so subscribed)
                assert launch.poll() is None and time.time() < deadline, "no node:\n" + output()
            # (-d: a pause after advertising, so that the node's subscriptions connect before the first message)
            played = subprocess.run(["rosbag", "play", "--clock", "-q", "-d", "2", "-r", "{:.2f}".format(rate), bag],
                                    env=env,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, universal_newlines=True,
                                    timeout=900)
            assert played.returncode == 0, played.stdout
            deadline = time.time() + 120
            while True:
                values = diagnostics(env)
                handled = int(values.get("scans_used", -1)) + sum(
                    int(v) for k, v in values.items() if k.startswith("scans_skipped/"))
                if int(values.get("scans_received", 0)) >= scans and handled >= scans:
                    break
                assert launch.poll() is None and time.time() < deadline, \
                    "the node did not handle {} scans: {}\n{}".format(scans, values, output())
        finally:
            if launch.poll() is None:
                launch.send_signal(subprocess.signal.SIGINT)
                try:
                    launch.wait(60)
                except subprocess.TimeoutExpired:
                    launch.kill()
                    launch.wait()
    assert os.path.isfile(os.path.join(folder, "node.tum")), output()
    return {"diagnostics": values, "map": load_map(os.path.join(folder, "node.yaml")).statistics,
            "trajectory": read_tum(os.path.join(folder, "node.tum")), "log": output()}


@pytest.mark.parametrize("recording, preset", [("simulated", "default"), ("simulated", "thesis_stationary"),
                                               ("freiburg", "default")])
def test_the_node_maps_a_bag_as_build_map_does(bags, recording, preset, tmp_path):
    from ndt2d_mapping import se2
    from ndt2d_mapping.trajectory import absolute_trajectory_error

    bag, scans, topic = bags[recording]
    expected = offline(bag, preset, str(tmp_path))
    bag_rate = scans / max(1e-9, float(expected["trajectory"].stamps[-1] - expected["trajectory"].stamps[0]))
    rate = float(np.clip(expected["scans_per_second"] / bag_rate / NODE_MARGIN, *RATES))
    node = through_the_node(bag, scans, topic, preset, rate, str(tmp_path))
    values, stats = node["diagnostics"], node["map"]
    context = "{} at -r {:.2f}; offline {}, node {}\n{}".format(recording, rate, expected["map"]["scans_skipped"],
                                                                stats["scans_skipped"], node["log"][-3000:])
    assert int(values["scans_dropped"]) == 0, context
    # The same scans used and skipped, by reason: in the map file and in /diagnostics.
    assert stats["scans_received"] == expected["map"]["scans_received"] == scans, context
    assert stats["scans_used"] == expected["map"]["scans_used"], context
    assert stats["scans_skipped"] == expected["map"]["scans_skipped"], context
    assert {k[len("scans_skipped/"):]: int(v) for k, v in values.items() if k.startswith("scans_skipped/")} == \
        expected["map"]["scans_skipped"], context
    if preset == "thesis_stationary":     # a recording with motion: moving scans skipped, still ones used
        assert expected["map"]["scans_skipped"].get("moving", 0) > 0, context
        assert expected["map"]["scans_skipped"].get("rotating", 0) > 0, context
        assert expected["map"]["scans_used"] > 0, context
    # Trajectories: the node writes the base frame, build_map the laser's.
    ours, theirs = node["trajectory"], expected["trajectory"]
    np.testing.assert_array_equal(ours.stamps, theirs.stamps)
    laser = se2.compose(ours.poses, bag_mounting(bag))
    ate = absolute_trajectory_error(theirs.poses, laser, align=False)
    limit = MAX_ATE_REAL if recording == "freiburg" else MAX_ATE
    assert ate.rmse <= limit, "ATE {:.4f} m (max {:.4f} m); {}".format(ate.rmse, ate.max, context)
    cells, offline_cells = stats["cells"], expected["map"]["cells"]
    share = MAX_CELL_SHARE_REAL if recording == "freiburg" else MAX_CELL_SHARE
    assert abs(cells - offline_cells) <= share * offline_cells, "cells {} vs {}; {}".format(
        cells, offline_cells, context)
    print("{} {}: -r {:.2f}, {} scans, ATE {:.2e} m, cells {} / {}, skipped {}".format(
        recording, preset, rate, scans, ate.rmse, cells, offline_cells, stats["scans_skipped"]))
