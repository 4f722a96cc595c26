"""The package's layering, checked in fresh interpreters: the core never imports rospy,
and only the SLAM back end imports GTSAM (writing a TUM file or a known-poses map must
not load it)."""
import pkgutil
import subprocess
import sys

import ndt2d_mapping



def imported_after(code: str):
    out = subprocess.run([sys.executable, "-c", code + "\nimport sys\nprint(' '.join(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True).stdout.split()
    return set(out)


def core_modules():
    names = []
    for module in pkgutil.walk_packages(ndt2d_mapping.__path__, "ndt2d_mapping."):   # (catkin's devel path too)
        if ".nodes" in module.name and not module.name.endswith(("nodes.config", "nodes.markers")):
            continue        # the ROS side (rosbag, messages, rospy)
        if module.name.startswith("ndt2d_mapping.srv"):
            continue        # the services catkin generates from srv/ (genpy messages)
        names.append(module.name)
    return names


def test_the_core_imports_no_rospy():
    names = core_modules()
    assert len(names) > 40
    modules = imported_after("\n".join("import " + name for name in names))
    assert not {"rospy", "rosbag", "tf2_ros", "genpy"} & modules


def test_only_the_slam_back_end_imports_gtsam(tmp_path):
    code = """
import numpy as np
from ndt2d_mapping.trajectory import write_tum
from ndt2d_mapping.session import Session
from ndt2d_mapping.presets import load_preset
from ndt2d_mapping.laser_poses import FixedSource
from ndt2d_mapping.scan import ScanData
write_tum({tum!r}, np.arange(3.0), np.zeros((3, 3)))
session = Session(load_preset("known_poses"))
ranges = np.full(90, 2.0)
session.process(ScanData(1.0, ranges, 0.0, np.radians(89.0), np.radians(1.0)), FixedSource((0.0, 0.0, 0.0)))
session.save({map!r}, png=False, occupancy=False)
""".format(tum=str(tmp_path / "t.tum"), map=str(tmp_path / "m.yaml"))
    assert "gtsam" not in imported_after(code)
    assert "gtsam" in imported_after("from ndt2d_mapping.session import Session\n"
                                     "from ndt2d_mapping.presets import load_preset\nSession(load_preset('default'))")
