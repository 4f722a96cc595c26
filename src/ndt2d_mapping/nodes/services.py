"""The ``data_handle`` node's services: what a slam_toolbox or gmapping user reaches for.

=====================  ==============================  =============================================
service                type                            what
=====================  ==============================  =============================================
``~save_map``          std_srvs/Trigger                the map file, its PNG and a map_server export
                                                       at ``save_path``; replies with the map's path
``~save_map_as``       ndt2d_mapping/SaveMap           the same under a name of its own
``~serialize_map``     ndt2d_mapping/SerializeMap      the map file only (cells, keyframes, graph)
``~deserialize_map``   ndt2d_mapping/DeserializeMap    a map file replaces the map; mapping goes on
                                                       in it (localization: localizes in it)
``~pause``             std_srvs/Trigger                new scans are counted (``paused``), not used
``~resume``            std_srvs/Trigger                ... and used again
``~reset``             std_srvs/Trigger                a new empty map with the same settings
``/dynamic_map``       nav_msgs/GetMap                 the /map grid (gmapping's)
=====================  ==============================  =============================================

File names are resolved as the node's parameters are: relative to ``~working_directory``
(the folder roslaunch was started in), ``~`` expanded, ``.yaml`` added when missing.
Each handler answers with ``success`` and a message saying what it did or why not; a
failed one leaves the map as it was.
"""
from __future__ import annotations

import math
import os
from typing import Optional, Tuple

import numpy as np
import rospy
from nav_msgs.srv import GetMap, GetMapResponse
from std_srvs.srv import Trigger, TriggerResponse

from .. import se2
from ..errors import ConfigError, MapFileError
from ..session import Session
from ..srv import (DeserializeMap, DeserializeMapResponse, SaveMap, SaveMapResponse, SerializeMap,
                   SerializeMapResponse)
from ..validation import printable
from .config import LOCALIZATION, MAPPING


def resolve_map_name(name: str, working_directory: str) -> Tuple[Optional[str], Optional[str]]:
    """(the path of a map file named ``name`` by a user, None) or (None, why not): relative
    to ``working_directory`` (else the node's own folder), ``~`` expanded, ``.yaml`` added
    when there is no extension; another extension is refused (a map file is YAML)."""
    name = (name or "").strip()
    if not name:
        return None, "no file name given"
    if "\0" in name or len(name) > 4096:
        return None, "not a file name: {}".format(printable(name, 60))
    path = os.path.expanduser(name)
    root, extension = os.path.splitext(path)
    if not extension:
        path += ".yaml"
    elif extension.lower() not in (".yaml", ".yml"):
        return None, "a map file ends in .yaml (got {}): the PNG and the map_server export are written beside it".format(
            printable(name, 200))
    return os.path.normpath(os.path.join(working_directory or os.getcwd(), path)), None


class MapServices:
    """The services above, for ``robot`` (a :class:`~ndt2d_mapping.nodes.data_handle_node.Robot`)."""

    def __init__(self, robot):
        self.robot = robot
        self.node = robot.config.node
        self.services = [
            rospy.Service("~save_map", Trigger, self._on_save),
            rospy.Service("~save_map_as", SaveMap, self._on_save_as),
            rospy.Service("~serialize_map", SerializeMap, self._on_serialize),
            rospy.Service("~deserialize_map", DeserializeMap, self._on_deserialize),
            rospy.Service("~pause", Trigger, lambda _req: self._pause(True)),
            rospy.Service("~resume", Trigger, lambda _req: self._pause(False)),
            rospy.Service("~reset", Trigger, self._on_reset),
            rospy.Service("/dynamic_map", GetMap, self._on_get_map),
        ]

    def _nothing_to_save(self) -> Optional[str]:
        if self.robot.session.backend.adds_to_map:
            return None
        return "localization adds nothing to the map: nothing to save (the map is {})".format(self.robot.map_file)

    # ------------------------------------------------------------------ saving
    def _on_save(self, _req):
        refused = self._nothing_to_save()
        if refused:
            return TriggerResponse(success=False, message=refused)
        robot = self.robot
        try:
            written, error = robot.save_or_fall_back()
        except (OSError, ValueError) as error:
            return TriggerResponse(success=False, message="could not save the map: {}".format(error))
        rospy.loginfo("map saved: {}".format(", ".join(written.values())))
        if error is not None:
            return TriggerResponse(success=False, message="could not save the map to {}: {}; saved it to {} "
                                                          "instead".format(robot.save_path, error, written["map"]))
        return TriggerResponse(success=True, message=written["map"])

    def _on_save_as(self, req):
        refused = self._nothing_to_save()
        if refused:
            return SaveMapResponse(success=False, message=refused)
        if not req.name.strip():
            response = self._on_save(None)
            return SaveMapResponse(success=response.success, message=response.message,
                                   files=[response.message] if response.success else [])
        path, problem = resolve_map_name(req.name, self.node.working_directory)
        if problem:
            return SaveMapResponse(success=False, message=problem)
        try:
            written = self.robot.save(path)
        except (OSError, ValueError) as error:
            return SaveMapResponse(success=False, message="could not save the map to {}: {}".format(path, error))
        rospy.loginfo("map saved: {}".format(", ".join(written.values())))
        return SaveMapResponse(success=True, message=written["map"], files=list(written.values()))

    def _on_serialize(self, req):
        refused = self._nothing_to_save()
        if refused:
            return SerializeMapResponse(success=False, message=refused)
        path, problem = resolve_map_name(req.filename, self.node.working_directory)
        if problem:
            return SerializeMapResponse(success=False, message=problem)
        try:
            written = self.robot.save(path, png=False, occupancy=False)
        except (OSError, ValueError) as error:
            return SerializeMapResponse(success=False, message="could not write {}: {}".format(path, error))
        keyframes, cells = self.robot.map_counts()
        rospy.loginfo("pose graph serialized: {} ({} keyframes, {} cells)".format(written["map"], keyframes, cells))
        return SerializeMapResponse(success=True, message=written["map"], keyframes=keyframes, cells=cells)

    # ------------------------------------------------------------------ replacing the map
    def _on_deserialize(self, req):
        robot = self.robot
        path, problem = resolve_map_name(req.filename, self.node.working_directory)
        if problem:
            return DeserializeMapResponse(success=False, message=problem)
        if req.use_pose and not all(math.isfinite(v) and abs(v) <= robot.config.cells.max_extent
                                    for v in (req.x, req.y, req.yaw)):
            return DeserializeMapResponse(success=False, message="the pose ({}, {}, {}) must be finite and within "
                                          "max_extent ({} m)".format(req.x, req.y, req.yaw,
                                                                     robot.config.cells.max_extent))
        mode = self.node.mode
        try:
            session = Session.open(robot.config, path, mode, self.node.map_frame, robot.lock)
        except (ConfigError, MapFileError, OSError, ValueError) as error:
            return DeserializeMapResponse(success=False, message="the map was left as it was: {}".format(
                printable(str(error), 500)))
        if req.use_pose:
            laser = se2.compose(np.array([req.x, req.y, se2.wrap(req.yaw)]), robot.mounting())
            ignored = session.backend.set_pose(laser, None)
            if ignored:
                rospy.logwarn("deserialize_map: the pose given is not used: " + ignored)
        robot.replace_session(session, path if mode == MAPPING else None, map_file=path)
        keyframes, cells = robot.map_counts()
        what = "localizing in" if mode == LOCALIZATION else "continuing"
        message = "{} {} ({} keyframes, {} cells){}".format(
            what, path, keyframes, cells, "; it is saved back there" if mode == MAPPING else "")
        rospy.loginfo("deserialize_map: " + message)
        return DeserializeMapResponse(success=True, message=message, keyframes=keyframes, cells=cells)

    def _on_reset(self, _req):
        robot = self.robot
        if self.node.mode == LOCALIZATION:
            return TriggerResponse(success=False, message="localization builds no map to reset; ~deserialize_map "
                                                          "loads another map to localize in")
        session = Session.open(robot.config, "", MAPPING, self.node.map_frame, robot.lock)
        robot.replace_session(session, self.node.save_path, map_file="")
        rospy.loginfo("map reset: a new empty map (preset {}); it is saved to {}".format(robot.config.preset,
                                                                                       robot.save_path))
        return TriggerResponse(success=True, message="a new empty map; saved to {}".format(robot.save_path))

    def _pause(self, paused: bool):
        robot = self.robot
        was, robot.paused = robot.paused, paused
        if paused:
            message = "paused: new scans are counted (scans_skipped/paused), not used" if not was else "already paused"
        else:
            message = "resumed: new scans are used again" if was else "not paused"
        rospy.loginfo(message)
        return TriggerResponse(success=True, message=message)

    # ------------------------------------------------------------------ gmapping's
    def _on_get_map(self, _req):
        msg = self.robot.outputs.current_map()
        if msg is None:
            raise rospy.ServiceException("no map yet: no scan has been used")
        return GetMapResponse(map=msg)
