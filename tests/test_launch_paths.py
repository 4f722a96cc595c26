"""The README's commands as written: ``roslaunch ndt2d_mapping mapping.launch
map_file:=maps/rooms.yaml`` from a folder takes the map from that folder (it used to be
looked up in $ROS_HOME, the node's own folder), and without map_file the map is saved
to maps/ndt_map.yaml there.  mapping.launch runs with a master of its own on a free
port (roslaunch -p), from a temporary folder, as a shell would start it (PWD set)."""
import math
import os
import shutil
import socket
import subprocess
import time

import numpy as np
import pytest

pytestmark = pytest.mark.rostest


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def room_map(path):
    """A small SLAM map (keyframes, as map_file needs) of a square room."""
    from ndt2d_mapping.laser_poses import FixedSource
    from ndt2d_mapping.presets import load_preset
    from ndt2d_mapping.scan import ScanData
    from ndt2d_mapping.session import Session

    beams, half = 360, 3.0
    angles = -math.pi + np.arange(beams) * (2 * math.pi / beams)
    session = Session(load_preset("default"), "map")
    for k in range(12):
        x = 0.1 * k
        c, s = np.cos(angles), np.sin(angles)
        with np.errstate(divide="ignore"):
            tx = np.where(c > 0, (half - x) / c, np.where(c < 0, (-half - x) / c, np.inf))
            ty = np.where(s > 0, half / s, np.where(s < 0, -half / s, np.inf))
        session.process(ScanData(10.0 + 0.1 * k, np.minimum(tx, ty), angles[0], angles[-1], angles[1] - angles[0],
                                 range_min=0.1, range_max=30.0, frame_id="laser"), FixedSource((x, 0.0, 0.0)))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    session.save(path, png=False, occupancy=False)
    return len(session.grid)


class Launched:
    """mapping.launch started from ``folder`` with its own master; ``ros(*command)`` runs
    a ROS command line tool against it."""

    def __init__(self, folder, *args):
        self.folder = str(folder)
        port = free_port()
        self.env = dict(os.environ, PWD=self.folder, ROS_MASTER_URI="http://127.0.0.1:{}".format(port),
                        ROS_HOME=os.path.join(self.folder, "ros_home"))
        self.log = open(os.path.join(self.folder, "roslaunch.log"), "wb")
        self.process = subprocess.Popen(["roslaunch", "-p", str(port), "ndt2d_mapping", "mapping.launch",
                                         "show_window:=false", "use_sim_time:=false"] + list(args),
                                        cwd=self.folder, env=self.env, stdout=self.log, stderr=subprocess.STDOUT)

    def ros(self, *command, timeout=30.0):
        done = subprocess.run(list(command), env=self.env, cwd=self.folder, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, timeout=timeout, universal_newlines=True)
        return done.returncode, done.stdout

    def wait_for_service(self, name, timeout=90.0):
        deadline = time.time() + timeout
        while time.time() < deadline:
            assert self.process.poll() is None, "roslaunch ended (exit {}):\n{}".format(self.process.returncode,
                                                                                        self.output())
            code, out = self.ros("rosservice", "list")
            if code == 0 and name in out.split():
                return
            time.sleep(1.0)
        raise AssertionError("no {} after {} s:\n{}".format(name, timeout, self.output()))

    def output(self):
        self.log.flush()
        with open(os.path.join(self.folder, "roslaunch.log"), errors="replace") as stream:
            return stream.read()[-4000:]

    def stop(self):
        if self.process.poll() is None:
            self.process.send_signal(subprocess.signal.SIGINT)
            try:
                self.process.wait(40)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log.close()


@pytest.fixture
def launch(tmp_path):
    if shutil.which("roslaunch") is None:
        pytest.fail("roslaunch is not on PATH: run the tests through `make test` (it sources .build/env.sh)")
    started = []

    def start(*args):
        started.append(Launched(tmp_path, *args))
        return started[-1]

    yield start
    for launched in started:
        launched.stop()


def test_a_relative_map_file_is_taken_from_where_roslaunch_was_started(tmp_path, launch):
    cells = room_map(str(tmp_path / "maps" / "rooms.yaml"))
    before = os.path.getmtime(str(tmp_path / "maps" / "rooms.yaml"))
    run = launch("map_file:=maps/rooms.yaml")
    run.wait_for_service("/data_handle/save_map")
    code, out = run.ros("rosparam", "get", "/data_handle/map_file")
    assert code == 0 and out.strip() == str(tmp_path / "maps" / "rooms.yaml"), out
    code, out = run.ros("rosservice", "call", "/data_handle/save_map")
    assert code == 0 and "success: True" in out and str(tmp_path / "maps" / "rooms.yaml") in out, out
    assert os.path.getmtime(str(tmp_path / "maps" / "rooms.yaml")) > before         # saved back there
    assert "continuing the map {} ({} cells".format(tmp_path / "maps" / "rooms.yaml", cells) in run.output()
    assert not os.path.exists(str(tmp_path / "ros_home" / "maps"))


def test_the_default_save_path_is_maps_ndt_map_yaml_where_roslaunch_was_started(tmp_path, launch):
    run = launch("preset:=known_poses")        # (its empty map can be saved before any scan)
    run.wait_for_service("/data_handle/save_map")
    code, out = run.ros("rosparam", "get", "/data_handle/save_path")
    assert code == 0 and out.strip() == str(tmp_path / "maps" / "ndt_map.yaml"), out
    code, out = run.ros("rosservice", "call", "/data_handle/save_map")
    assert code == 0 and "success: True" in out, out
    assert os.path.isfile(str(tmp_path / "maps" / "ndt_map.yaml"))
