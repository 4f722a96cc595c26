"""The ``data_handle`` node's own parameters (preset section ``node``; the private
parameters of the same names).  No rospy: read once, validated, tested without a master."""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import ConfigError
from ..settings import check, knob

MAPPING = "mapping"
LOCALIZATION = "localization"
MODES = (MAPPING, LOCALIZATION)


@dataclass(frozen=True)
class NodeConfig:
    """Frames, files, rates and the node's mode."""

    mode: str = knob(MAPPING, "mapping: build the map (continue map_file if given) | localization: localize in "
                     "map_file, add nothing", choices=MODES)
    map_frame: str = knob("map", "the map's frame: /map, ~markers, ~pose, ~trajectory (REP 105)")
    odom_frame: str = knob("odom", "the odometry frame: laser poses are looked up in it")
    base_frame: str = knob("base_footprint", "the robot frame (~pose, /initialpose, pose_source odom)")
    publish_map_to_odom: bool = knob(True, "publish tf map -> odom (false: another node does; presets that trust "
                                     "their poses only)")
    transform_publish_period: float = knob(0.05, "time between tf map -> odom messages", "s", gt=0)
    transform_tolerance: float = knob(0.1, "the map -> odom stamp is dated this far ahead (gmapping's tf_delay)",
                                      "s", gt=0)
    working_directory: str = knob("", "relative map_file, save_path and trajectory_file are resolved against this "
                                  "folder (the launch files pass the one roslaunch was started in); empty: the "
                                  "node's own")
    map_file: str = knob("", "a saved map to continue (or to localize in)")
    save_path: str = knob("ndt_map.yaml", "where ~save_map and the shutdown write (default: map_file if set)")
    save_on_shutdown: bool = knob(True, "save the map when the node stops")
    trajectory_file: str = knob("", "on shutdown, the robot's trajectory (every scan) as TUM here")
    show_window: bool = knob(True, "the matplotlib map window (Agg and PNG snapshots without a display)")
    window_rate: float = knob(2.0, "map window refresh rate", "Hz", gt=0)
    snapshot_period: float = knob(10.0, "time between PNG snapshots without a display (0: none)", "s", ge=0)
    marker_rate: float = knob(2.0, "~markers rate (changed cells only)", "Hz", gt=0)
    pose_graph_rate: float = knob(1.0, "~pose_graph and ~trajectory rate", "Hz", gt=0)
    map_rate: float = knob(0.5, "/map rate", "Hz", gt=0)
    map_resolution: float = knob(0.05, "size of a /map pixel", "m", gt=0)
    diagnostics_rate: float = knob(1.0, "/diagnostics rate", "Hz", gt=0)
    transform_timeout: float = knob(0.3, "time to wait for tf at a scan's times before skipping it", "s", gt=0)
    scan_topic: str = knob("scan", "the LaserScan topic (slam_toolbox's scan_topic; or remap scan, e.g. to /laser)")
    throttle_scans: int = knob(1, "use one scan of every this many (gmapping's and slam_toolbox's throttle_scans; "
                               "the others are counted as scans_throttled)", ge=1)

    def check(self) -> None:
        if self.mode == LOCALIZATION and not self.map_file:
            raise ConfigError("parameter '@mode: localization' needs '@map_file', the map to localize in")
        for name in ("map_frame", "odom_frame", "base_frame", "scan_topic"):
            if not getattr(self, name):
                raise ConfigError("parameter '@{}' must not be empty".format(name))

    def validate(self) -> "NodeConfig":
        return check(self, "node.")
