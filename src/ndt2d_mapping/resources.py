"""Where the package's files are (config/, worlds/, urdf/, docs/): one helper for every
module, so that the paths hold both in a source checkout (or a catkin devel space,
which runs the sources) and in an installed catkin package, whose Python modules
(lib/python3/dist-packages) are far from its share/ndt2d_mapping folder.

Order: ``$NDT2D_MAPPING_ROOT`` if set; the source tree around this file if it holds
config/; else the ROS package path (rospkg), for an installed package."""
from __future__ import annotations

import functools
import os

PACKAGE = "ndt2d_mapping"


@functools.lru_cache(maxsize=1)
def package_root() -> str:
    """The folder holding config/, worlds/, urdf/ (the package's share folder)."""
    override = os.environ.get("NDT2D_MAPPING_ROOT")
    if override:
        return os.path.abspath(override)
    source = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
    if os.path.isdir(os.path.join(source, "config")):
        return source
    try:
        import rospkg

        return rospkg.RosPack().get_path(PACKAGE)
    except Exception:   # noqa: BLE001 - rospkg missing or the package not on ROS_PACKAGE_PATH
        return source


def package_path(*parts: str) -> str:
    """A path inside :func:`package_root`."""
    return os.path.join(package_root(), *parts)
