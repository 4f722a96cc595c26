"""Every executable in scripts/ answers --help at once, without a ROS master (the node
executables used to wait for one in rospy.init_node).  No master is started: the
master URI points at a port nothing listens on."""
import os
import socket
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = sorted(name for name in os.listdir(os.path.join(ROOT, "scripts")) if not name.startswith("."))


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]          # (closed again: nothing listens there)


@pytest.mark.parametrize("script", SCRIPTS)
def test_help_without_a_master(script):
    pytest.importorskip("rospy")           # the node executables import rospy (tests/conftest.py)
    env = dict(os.environ, ROS_MASTER_URI="http://127.0.0.1:{}".format(closed_port()))
    done = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", script), "--help"], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, env=env, timeout=60, universal_newlines=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith("usage:") and len(done.stdout.splitlines()) >= 5, done.stdout[:500]


def test_the_mapping_node_lists_its_parameters_and_services():
    pytest.importorskip("rospy")
    env = dict(os.environ, ROS_MASTER_URI="http://127.0.0.1:{}".format(closed_port()))
    out = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "data_handle"), "-h"], stdout=subprocess.PIPE,
                         env=env, timeout=60, universal_newlines=True).stdout
    for key in ("~map_file", "~save_path", "~working_directory", "~scan_topic", "~throttle_scans", "~map_resolution",
                "docs/ros_interface.md"):
        assert key in out
