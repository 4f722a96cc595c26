"""The tests under a Python without ROS: `make test`'s second run, on Python 3.8 in
.build/venv38, which keeps the promise that the core runs on ROS Noetic's Python
(docs/noetic.md).  A test that needs ROS is skipped there, with the reason shown by `-ra`.

What needs ROS is found, not listed: when rospy cannot be imported, an import of a ROS 1
module that is not installed (rospy, rosbag, roslaunch, tf2_ros, message packages, ...)
skips - the whole module when a test module imports it, directly or through
ndt2d_mapping's nodes, or the one test whose body or fixture imports it - and the tests
marked ``rostest`` (they run the rostest command) are skipped.  With ROS nothing changes:
a missing ROS module is then an error, as it should be.
"""
import importlib.abc
import importlib.util
import os
import sys

import pytest

# ROS 1's Python packages (rospkg and catkin_pkg are plain PyPI packages and optional).
ROS_PACKAGES = frozenset([
    "rospy", "rosbag", "roslaunch", "rostest", "rosunit", "rosgraph", "rosnode", "roslib",
    "rosparam", "rosservice", "rostopic", "rosmsg", "genpy", "genmsg", "message_filters",
    "tf", "tf2_ros", "tf2_py", "actionlib", "dynamic_reconfigure",
])
HAVE_ROS = importlib.util.find_spec("rospy") is not None
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def is_ros_module(name: str) -> bool:
    top = name.partition(".")[0]
    return top in ROS_PACKAGES or top.endswith(("_msgs", "_srvs"))


def importers() -> str:
    """The chain of this repository's files whose imports are running, outermost first:
    "tests/test_x.py -> src/ndt2d_mapping/nodes/bag_io.py"."""
    chain = []
    frame = sys._getframe(1)
    while frame is not None:
        if frame.f_code.co_filename.startswith("<"):      # <frozen importlib._bootstrap>
            frame = frame.f_back
            continue
        path = os.path.abspath(frame.f_code.co_filename)
        inside = path.startswith(ROOT + os.sep) and not path.startswith(os.path.join(ROOT, ".build") + os.sep)
        if inside and path != os.path.abspath(__file__):
            relative = os.path.relpath(path, ROOT)
            if relative not in chain:
                chain.insert(0, relative)
        frame = frame.f_back
    return " -> ".join(chain) or "a test"


class SkipWithoutRos(importlib.abc.MetaPathFinder):
    """Last on sys.meta_path, so asked only about modules no other finder has."""

    def find_spec(self, name, path=None, target=None):
        if is_ros_module(name):
            pytest.skip("needs ROS: {} imports {} (this Python {}.{} has no ROS)".format(
                importers(), name, *sys.version_info[:2]), allow_module_level=True)
        return None


if not HAVE_ROS:
    sys.meta_path.append(SkipWithoutRos())


def pytest_report_header(config):
    if not HAVE_ROS:
        return "no ROS on this Python: tests that import ROS modules or run rostest are skipped (tests/conftest.py)"
    return None


def pytest_collection_modifyitems(config, items):
    if HAVE_ROS:
        return
    skip = pytest.mark.skip(reason="needs ROS: runs the rostest command (this Python {}.{} has no ROS)".format(
        *sys.version_info[:2]))
    for item in items:
        if item.get_closest_marker("rostest"):
            item.add_marker(skip)
