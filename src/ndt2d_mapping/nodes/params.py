"""The one parameter helper of the nodes: private parameters read once into a typed,
validated configuration, errors naming the parameter (``~matcher/min_overlap``), and the
values in effect written back, so that ``rosparam get`` shows every parameter a node uses.

The ``data_handle`` node's parameters are :class:`~ndt2d_mapping.presets.Settings`: the
``node`` section's keys directly under ``~`` (``~map_frame``), the other sections nested
(``~matcher/min_overlap``), and, as in presets, the flat names of earlier versions
(``~match_min_overlap``) mapped to their place.
"""
from __future__ import annotations

import os
from typing import Any, Dict, Mapping

from .. import settings as schema
from ..errors import ConfigError
from ..presets import SECTIONS, Settings, load_preset, nested_values, settings_as_dict
from .config import NodeConfig

NODE_KEYS = frozenset(f for f in NodeConfig.__dataclass_fields__)

# gmapping's and slam_toolbox's names of parameters whose meaning is one of ours (the
# names that are the same - base_frame, throttle_scans, transform_publish_period, ... -
# need none): theirs -> (ours, how the value converts).  docs/ros_interface.md has them all.
FOREIGN_NAMES = {
    "maxUrange": ("frontend/max_range", None),           # gmapping: the longest range used [m]
    "max_laser_range": ("frontend/max_range", None),     # slam_toolbox
    "delta": ("map_resolution", None),                   # gmapping: /map's pixel [m]
    "resolution": ("map_resolution", None),              # slam_toolbox
    "map_update_interval": ("map_rate", "inverse"),      # both: s between /map updates; ours is a rate
    "do_loop_closing": ("loop_closure/enabled", None),   # slam_toolbox
}


def _get(values: Mapping[str, Any], path: str):
    node = values
    for part in path.split("/"):
        if not isinstance(node, Mapping) or part not in node:
            return None
        node = node[part]
    return node


def foreign_names(values: Mapping[str, Any]):
    """``values`` (a node's private parameters) with gmapping's and slam_toolbox's names
    of :data:`FOREIGN_NAMES` read as ours, and a note for each.  Raises ConfigError when
    one disagrees with our name given as well, or cannot be converted."""
    import copy
    import math

    values = copy.deepcopy(dict(values))
    notes = []
    for theirs, (ours, conversion) in FOREIGN_NAMES.items():
        if theirs not in values:
            continue
        value = raw = values.pop(theirs)
        if conversion == "inverse":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
                raise ConfigError("parameter '~{}' (gmapping's and slam_toolbox's, s between /map updates) must be a "
                                  "positive number, got {!r}".format(theirs, value))
            value = 1.0 / float(value)
        given = _get(values, ours)
        if given is not None and given != value:
            raise ConfigError("parameters '~{}' ({!r}) and '~{}' ({!r}) disagree: they are the same parameter (give "
                              "one)".format(theirs, raw, ours, given))
        node = values
        parts = ours.split("/")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError("parameter '~{}' is a section: give a mapping".format(part))
        node[parts[-1]] = value
        notes.append("~{} read as ~{} = {!r}".format(theirs, ours, value))
    return values, notes


def _ros_name(message: str) -> str:
    """A ConfigError's message with 'section.key' names as ROS parameter names ('~section/key')."""
    import re

    def name(match) -> str:
        key = match.group(1)
        if key.startswith("node."):
            key = key[len("node."):]
        return "'~" + key.replace(".", "/") + "'"

    return re.sub(r"'((?:[a-z_]+\.)*[a-z_]+)'", name, message)


def settings_from_params(values: Mapping[str, Any]) -> Settings:
    """:class:`Settings` from a node's private parameters (a nested dict as
    ``rospy.get_param('~')`` returns it): ``~preset`` (a name or a path) gives the base,
    the rest override it.  Raises ConfigError naming the parameter."""
    values, _ = foreign_names(values)
    preset = values.pop("preset", "default")
    if not isinstance(preset, str) or not preset:
        raise ConfigError("parameter '~preset' must be a preset name or a preset file, got {!r}".format(preset))
    node = {key: values.pop(key) for key in list(values) if key in NODE_KEYS}
    nested = dict(values)
    if node:
        section = nested.setdefault("node", {})
        if not isinstance(section, dict):
            raise ConfigError("parameter '~node' must be a mapping")
        section.update(node)
    try:
        base = load_preset(preset)
        config = schema.build(Settings, nested_values(nested), base=base)
    except ConfigError as error:
        raise ConfigError(_ros_name(str(error))) from None
    return resolve_paths(config)


def resolve_paths(config: Settings) -> Settings:
    """Relative ``map_file``, ``save_path`` and ``trajectory_file`` resolved against
    ``node.working_directory`` (the folder roslaunch was started in), else the current
    one; ``~`` expanded."""
    node = config.node
    base = node.working_directory or os.getcwd()
    changes = {}
    for key in ("map_file", "save_path", "trajectory_file"):
        value = getattr(node, key)
        if value:
            changes[key] = os.path.normpath(os.path.join(base, os.path.expanduser(value)))
    if not changes:
        return config
    import dataclasses

    return dataclasses.replace(config, node=dataclasses.replace(node, **changes))


def parameter_tree(config: Settings) -> Dict[str, Any]:
    """The values in effect as the node's private parameters (the node section's keys at
    the top, the other sections nested)."""
    tree = settings_as_dict(config, node=True)
    node = tree.pop("node")
    tree.update(node)
    return tree


def read_settings() -> Settings:
    """The data_handle node's settings from the parameter server, with the values in
    effect written back (``rosparam get /data_handle`` lists every parameter)."""
    import rospy

    values = rospy.get_param("~", {})
    for note in foreign_names(values)[1]:
        rospy.loginfo(note)
    config = settings_from_params(values)
    for key, value in parameter_tree(config).items():
        rospy.set_param("~" + key, value)
    return config


__all__ = ["settings_from_params", "read_settings", "parameter_tree", "resolve_paths", "foreign_names", "FOREIGN_NAMES",
           "SECTIONS"]
