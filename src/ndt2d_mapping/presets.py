"""The settings of a mapping run - one section per component, each owned by its
component - and the presets of ``config/presets``.

The defaults live in the components' dataclasses and are the ``default`` preset (SLAM);
every other preset is a YAML of overrides of it, by section::

    backend: known_poses
    cells: {line_fit: least_squares, cell_update: thesis, min_points: 10}
    frontend: {pose_source: odom, gating: no_rotation}

Files written before the sections existed (flat keys: ``cell_size``, ``match_cell_sizes``,
``loop_kernel``, ...) still load: each flat key is mapped to its new place
(:data:`FLAT_KEYS`), and an unknown key names its section's keys.
"""
from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Dict, Mapping, Optional

import yaml

from . import settings as schema
from .errors import ConfigError
from .frontend import FrontEndConfig
from .ndt.cells import NDTConfig
from .nodes.config import NodeConfig
from .resources import package_root
from .settings import knob, section
from .slam.keyframes import KeyframeConfig
from .slam.localizer import LocalizerConfig
from .slam.loop_closure import LoopConfig
from .slam.matcher import MatcherConfig
from .slam.motion import MotionConfig

PRESETS_DIR = os.path.join(package_root(), "config", "presets")
DEFAULT_PRESET = "default"
SLAM, KNOWN_POSES = "slam", "known_poses"
BACKENDS = (SLAM, KNOWN_POSES)

# The sections, in the order of the documentation, with a line on each.
SECTIONS = {
    "cells": "NDT cells: what a cell keeps and how it is drawn (ndt/cells.py)",
    "frontend": "which scans are used and with what laser poses (frontend.py)",
    "motion": "SLAM and localization: the odometry prior of each match (slam/motion.py)",
    "matcher": "SLAM and localization: NDT scan matching (slam/matcher.py)",
    "keyframes": "SLAM: keyframes and the local map (slam/keyframes.py)",
    "loop_closure": "SLAM: loop closure (slam/loop_closure.py)",
    "localization": "localization in a saved map (slam/localizer.py)",
    "node": "the data_handle node: frames, files, rates (nodes/config.py)",
}


@dataclasses.dataclass(frozen=True)
class Settings:
    """Everything that decides how a map is built (or a robot localized)."""

    preset: str = knob(DEFAULT_PRESET, "the preset these settings came from (recorded in map files)")
    backend: str = knob(SLAM, "slam: correct the odometry by scan matching, keyframes in a pose graph with loop "
                        "closure | known_poses: trust the poses given (the thesis's setting)", choices=BACKENDS)
    cells: NDTConfig = section(NDTConfig)
    frontend: FrontEndConfig = section(FrontEndConfig)
    motion: MotionConfig = section(MotionConfig)
    matcher: MatcherConfig = section(MatcherConfig)
    keyframes: KeyframeConfig = section(KeyframeConfig)
    loop_closure: LoopConfig = section(LoopConfig)
    localization: LocalizerConfig = section(LocalizerConfig)
    node: NodeConfig = section(NodeConfig)

    def check(self) -> None:
        if self.backend == SLAM and self.cells.cell_update != "exact":
            raise ConfigError("parameter 'backend: slam' rebuilds the map from keyframes at their corrected poses, "
                              "which needs 'cells.cell_update: exact' (got {!r}); the thesis's update rules trust the "
                              "poses they are given (backend: known_poses)".format(self.cells.cell_update))
        if self.backend == SLAM and not self.node.publish_map_to_odom:
            raise ConfigError("parameter 'node.publish_map_to_odom' must be true with 'backend: slam': the "
                              "correction is what the node estimates")

    @property
    def slam(self) -> bool:
        return self.backend == SLAM

    def validate(self) -> "Settings":
        return schema.check(self)


# Flat keys of presets and map files written before the sections (and of the node's
# private parameters) -> their place now.  scan_matching maps to 'backend'.
FLAT_KEYS: Dict[str, str] = {}
for _section, _cls in (("cells", NDTConfig), ("frontend", FrontEndConfig), ("node", NodeConfig)):
    for _f in dataclasses.fields(_cls):
        FLAT_KEYS[_f.name] = _section + "." + _f.name
FLAT_KEYS.update({
    "scan_matching": "backend", "loop_closure": "loop_closure.enabled", "loop_kernel": "loop_closure.kernel",
    "keyframe_distance": "keyframes.distance", "keyframe_angle": "keyframes.angle",
    "keyframe_resolution": "keyframes.resolution", "keyframe_max_points": "keyframes.max_points",
    "keyframe_edge_stddev_xy": "keyframes.edge_stddev_xy", "keyframe_edge_stddev_yaw": "keyframes.edge_stddev_yaw",
    "local_map_keyframes": "keyframes.local_map_keyframes", "local_map_radius": "keyframes.local_map_radius",
    "match_min_distance": "matcher.min_distance", "match_min_angle": "matcher.min_angle",
    "match_resolution": "matcher.query_resolution", "match_max_points": "matcher.query_max_points",
    "match_cell_sizes": "matcher.cell_sizes", "match_min_overlap": "matcher.min_overlap",
    "degeneracy_ratio": "matcher.degeneracy_ratio", "skew_correction": "matcher.skew_correction",
    "prediction_stddev_xy": "motion.stddev_xy", "prediction_stddev_yaw": "motion.stddev_yaw",
    "odometry_error_distance": "motion.xy_per_metre", "odometry_error_rotation": "motion.yaw_per_radian",
    "odometry_error_yaw_per_metre": "motion.yaw_per_metre", "no_odometry_stddev_xy": "motion.no_odometry_stddev_xy",
    "no_odometry_stddev_yaw": "motion.no_odometry_stddev_yaw",
})
for _name in ("min_travel", "search_radius", "drift_rate", "max_search_radius", "search_yaw", "search_interval",
              "submap_keyframes", "query_keyframes", "min_overlap", "max_ambiguity"):
    FLAT_KEYS["loop_" + _name] = "loop_closure." + _name
FLAT_KEYS["preset"] = "preset"


def nested_values(values: Mapping[str, Any], where: str = "") -> Dict[str, Any]:
    """``values`` with flat (old) keys moved into their sections."""
    out: Dict[str, Any] = {}
    flat: Dict[str, Any] = {}
    for key, value in values.items():
        if (key in SECTIONS and isinstance(value, Mapping)) or key == "backend":
            out[key] = value
        elif key in FLAT_KEYS:
            target = FLAT_KEYS[key]
            if target == "backend":
                if not isinstance(value, bool):
                    raise ConfigError("{}parameter 'scan_matching' (now 'backend') must be true or false, got "
                                      "{!r}".format(where, value))
                flat["backend"] = SLAM if value else KNOWN_POSES
            else:
                flat[target] = value
        else:
            out[key] = value      # unknown: build() names it with the known keys
    for key, value in schema.nest(flat).items():
        if isinstance(value, dict):
            section_values = out.setdefault(key, {})
            if not isinstance(section_values, dict):
                raise ConfigError("{}parameter '{}' is a section: give a mapping".format(where, key))
            for name, item in value.items():
                section_values.setdefault(name, item)
        else:
            out.setdefault(key, value)
    return out


def settings_from_dict(values: Optional[Mapping[str, Any]], base: Optional[Settings] = None,
                       where: str = "", ignore_unknown: bool = False) -> Settings:
    """:class:`Settings` from nested (or old flat) ``values`` over ``base`` (default: the
    defaults); every value checked, every error naming its key (after ``where``).
    ``ignore_unknown``: keys this version does not know are left out (a map file's record
    of how it was built, written by another version) instead of refused."""
    values = dict(values or {})
    if ignore_unknown:
        known = set(schema.keys(Settings))
        flat = schema.flatten(nested_values(values, where))
        values = schema.nest({k: v for k, v in flat.items() if k in known})
    try:
        return schema.build(Settings, nested_values(values, where), base=base or Settings())
    except ConfigError as error:
        if where:
            raise ConfigError(where + str(error)) from None
        raise


def available_presets() -> Dict[str, str]:
    """Preset name → file, from config/presets."""
    if not os.path.isdir(PRESETS_DIR):
        return {}
    return {os.path.splitext(f)[0]: os.path.join(PRESETS_DIR, f)
            for f in sorted(os.listdir(PRESETS_DIR)) if f.endswith(".yaml")}


def load_preset(name_or_path: str, overrides: Optional[Mapping[str, Any]] = None) -> Settings:
    """A preset by name (``config/presets/<name>.yaml``) or path - overrides of the
    defaults - with ``overrides`` (nested, flat or dotted ``section.key``) on top."""
    presets = available_presets()
    path = presets.get(name_or_path, name_or_path)
    if not os.path.isfile(path):
        raise ConfigError("unknown preset {!r}: give one of {} or the path of a preset YAML".format(
            name_or_path, ", ".join(presets) or "(none found)"))
    try:
        with open(path) as stream:
            values = yaml.safe_load(stream) or {}
    except yaml.YAMLError as exc:
        raise ConfigError("{}: not valid YAML: {}".format(path, exc)) from None
    if not isinstance(values, dict):
        raise ConfigError("{}: a preset is a mapping of parameters".format(path))
    values = dict(values)
    name = os.path.splitext(os.path.basename(path))[0]
    values.setdefault("preset", name)
    config = settings_from_dict(values, where="{}: ".format(path))
    if overrides:
        config = settings_from_dict(dotted(overrides), base=config)
    return config


def dotted(values: Mapping[str, Any]) -> Dict[str, Any]:
    """``values`` whose keys may be ``section.key`` (``--set matcher.min_overlap=0.4``)
    as nested mappings; other keys as they are."""
    plain = {k: v for k, v in values.items() if "." not in k}
    nested = schema.nest({k: v for k, v in values.items() if "." in k})
    for key, value in nested.items():
        if isinstance(plain.get(key), dict):
            value = dict(plain[key], **value)
        plain[key] = value
    return plain


def settings_as_dict(config: Settings, node: bool = False) -> Dict[str, Any]:
    """The nested values of ``config`` (without the node section unless ``node``)."""
    out = schema.as_dict(config)
    if not node:
        out.pop("node", None)
    return out


DEFAULT_HEADER = """\
# The default preset: SLAM.  The odometry is corrected by NDT scan matching against a
# local map of recent keyframes, keyframes form a pose graph with loop closures (GTSAM
# ISAM2), and the map is every keyframe's points at its optimised pose.  Every other
# preset is a file of overrides of these values; every key may also be set per run
# (build_map --set section.key=value) or as a private parameter of the data_handle node
# (~section/key; the node section's keys directly under ~).
#
# GENERATED from the code's defaults (python -m ndt2d_mapping.presets --write); a test
# checks that it agrees.  Edit the defaults in the code, not here.
"""


def preset_yaml(config: Settings) -> str:
    """The commented YAML of every parameter (config/presets/default.yaml is this of the
    defaults, after :data:`DEFAULT_HEADER`)."""
    return schema.commented_yaml(config, headers=SECTIONS) + "\n"


def generated_files() -> Dict[str, str]:
    """Path → content of the files generated from the code: the default preset and the
    parameters page of the documentation."""
    root = package_root()
    return {os.path.join(PRESETS_DIR, DEFAULT_PRESET + ".yaml"): DEFAULT_HEADER + preset_yaml(Settings()),
            os.path.join(root, "docs", "parameters.md"): parameters_markdown()}


def parameters_markdown() -> str:
    """docs/parameters.md: every parameter of every section, generated from the code."""
    lines = ["# Parameters", "",
             "Generated from the code (`python -m ndt2d_mapping.presets --write`); a test checks that this page "
             "agrees with it.  Every key is a preset key (`config/presets/*.yaml`, by section), a `build_map --set "
             "section.key=value` and a private parameter of the `data_handle` node (`~section/key`; the `node` "
             "section's keys directly under `~`).  Units: SI (m, rad, s).", ""]
    lines.append(schema.markdown_table(_Top))
    for name, text in SECTIONS.items():
        cls = type(getattr(Settings(), name))
        lines += ["", "## `{}`: {}".format(name, text), "", schema.markdown_table(cls, name + ".")]
    lines += ["", "## Presets", "", "Overrides of the defaults above (`config/presets/`):", ""]
    for name, path in available_presets().items():
        if name == DEFAULT_PRESET:
            continue
        diff = schema.flatten(schema.differences(load_preset(name), Settings()))
        diff.pop("preset", None)
        lines.append("- `{}`: {}".format(name, ", ".join("`{}: {}`".format(k, _plain(v)) for k, v in sorted(
            diff.items())) or "(the defaults)"))
    return "\n".join(lines) + "\n"


@dataclasses.dataclass(frozen=True)
class _Top:
    """The top-level keys of :class:`Settings` (for the documentation)."""

    preset: str = dataclasses.field(default=DEFAULT_PRESET, metadata=Settings.__dataclass_fields__["preset"].metadata)
    backend: str = dataclasses.field(default=SLAM, metadata=Settings.__dataclass_fields__["backend"].metadata)


def _plain(value: Any) -> str:
    if isinstance(value, float):
        return ".inf" if value == math.inf else "{:g}".format(value)
    if isinstance(value, list):
        return "[" + ", ".join(_plain(v) for v in value) + "]"
    return str(value).lower() if isinstance(value, bool) else str(value)


if __name__ == "__main__":
    import sys

    if "--write" in sys.argv:
        for _path, _text in generated_files().items():
            with open(_path, "w") as _stream:
                _stream.write(_text)
            print("wrote " + _path)
    elif "--markdown" in sys.argv:
        sys.stdout.write(parameters_markdown())
    else:
        sys.stdout.write(preset_yaml(Settings()))
