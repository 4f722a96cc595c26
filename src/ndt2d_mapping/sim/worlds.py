"""Finding a world by name or path: the shipped worlds (``worlds/worlds.yaml``), any
SDF world file, or any map_server map YAML."""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import yaml

from ..resources import package_path
from ..errors import ConfigError
from .map_image import map_image_world
from .sdf import load_sdf_world
from .world import World

WORLDS_DIR = package_path("worlds")
INDEX_FILE = os.path.join(WORLDS_DIR, "worlds.yaml")
DEFAULT_WORLD = "willow_garage"


@dataclass(frozen=True)
class WorldEntry:
    """A shipped world: its name, file, default spawn pose (x, y, yaw) and description."""

    name: str
    path: str
    spawn: Tuple[float, float, float]
    description: str = ""


def shipped_worlds() -> Dict[str, WorldEntry]:
    """The worlds listed in ``worlds/worlds.yaml``, by name."""
    with open(INDEX_FILE) as stream:
        index = yaml.safe_load(stream) or {}
    entries = {}
    for name, item in index.items():
        spawn = tuple(float(v) for v in item.get("spawn", (0.0, 0.0, 0.0)))
        entries[name] = WorldEntry(name, os.path.join(WORLDS_DIR, item["file"]), spawn,
                                   str(item.get("description", "")))
    return entries


def resolve_world(world: str, map_wall_height: float = 1.0) -> Tuple[World, Optional[Tuple[float, float, float]]]:
    """Load ``world``: a shipped world's name, an SDF ``.world``/``.sdf`` path, or a
    map_server ``.yaml`` path.  Returns the world and its default spawn pose (None when
    the world has none: the caller's spawn arguments, or the origin, apply)."""
    entries = shipped_worlds()
    if world in entries:
        entry = entries[world]
        return load_sdf_world(entry.path), entry.spawn
    if os.path.isfile(world):
        if world.endswith((".yaml", ".yml")):
            return map_image_world(world, wall_height=map_wall_height), None
        return load_sdf_world(world), None
    listing = "\n".join("  {:<15} {}".format(e.name, e.description) for e in entries.values())
    raise ConfigError("unknown world {!r}: give one of the shipped worlds\n{}\nor the path of an SDF "
                      ".world file or a map_server map .yaml".format(world, listing))
