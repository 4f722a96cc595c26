"""Worlds from map_server maps: the occupied pixels of an occupancy image, extruded
into walls, so every existing ROS map becomes a world.

The YAML keys are map_server's: ``image`` (relative to the YAML file), ``resolution``
(m/pixel), ``origin`` [x, y, yaw] of the lower-left pixel, ``occupied_thresh``,
``free_thresh``, ``negate`` and optional ``mode`` (trinary / scale / raw).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import List, Tuple

import numpy as np
import yaml

from ..errors import WorldError
from .robot_description import transform_from_xyz_rpy
from .world import BOX, PLANE, Primitive, World


@dataclass(frozen=True)
class MapImage:
    """A map_server map: ``occupied`` (H, W) bool, row 0 at the top of the image."""

    occupied: np.ndarray
    resolution: float
    origin: Tuple[float, float, float]
    source: str


def read_map_yaml(path: str) -> MapImage:
    """Read a map_server YAML and its image; occupancy as map_server computes it."""
    try:
        with open(path) as stream:
            meta = yaml.safe_load(stream)
    except FileNotFoundError:
        raise WorldError("{}: no such file".format(path)) from None
    except yaml.YAMLError as exc:
        raise WorldError("{}: not valid YAML: {}".format(path, exc)) from None
    if not isinstance(meta, dict):
        raise WorldError("{}: expected a mapping with image, resolution, origin".format(path))
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise WorldError("{}: missing key {!r}".format(path, key))
    try:
        resolution = float(meta["resolution"])
        origin = [float(v) for v in meta["origin"]]
        occupied_thresh = float(meta.get("occupied_thresh", 0.65))
        negate = bool(int(meta.get("negate", 0)))
    except (TypeError, ValueError) as exc:
        raise WorldError("{}: bad value: {}".format(path, exc)) from None
    if not (resolution > 0 and math.isfinite(resolution)):
        raise WorldError("{}: resolution must be positive, got {}".format(path, meta["resolution"]))
    if len(origin) != 3:
        raise WorldError("{}: origin must be [x, y, yaw], got {}".format(path, meta["origin"]))
    if not 0.0 < occupied_thresh <= 1.0:
        raise WorldError("{}: occupied_thresh must lie in (0, 1], got {}".format(path, occupied_thresh))
    mode = str(meta.get("mode", "trinary"))
    image_path = str(meta["image"])
    if not os.path.isabs(image_path):
        image_path = os.path.join(os.path.dirname(os.path.abspath(path)), image_path)
    try:
        from PIL import Image
    except ImportError as exc:  # pragma: no cover
        raise WorldError("reading map images needs Pillow (installed with matplotlib)") from exc
    try:
        with Image.open(image_path) as img:
            pixels = np.asarray(img.convert("LA") if img.mode not in ("L", "I", "F") else img, dtype=float)
    except FileNotFoundError:
        raise WorldError("{}: image {!r} not found".format(path, image_path)) from None
    except OSError as exc:
        raise WorldError("{}: cannot read image {!r}: {}".format(path, image_path, exc)) from None
    if pixels.ndim == 3:  # grey + alpha: transparent pixels count as free, like map_server
        grey, alpha = pixels[..., 0], pixels[..., 1]
    else:
        grey, alpha = pixels, np.full(pixels.shape, 255.0)
    if mode == "raw":
        occupied = grey >= 100
    else:
        occupancy = grey / 255.0 if negate else (255.0 - grey) / 255.0
        occupied = (occupancy > occupied_thresh) & (alpha > 0)
    return MapImage(occupied, resolution, (origin[0], origin[1], origin[2]), path)


def occupied_rectangles(occupied: np.ndarray) -> List[Tuple[int, int, int, int]]:
    """Cover the True pixels of (H, W) ``occupied`` with few axis-aligned rectangles.

    Runs of each row, merged downwards while the next row has the same run.  Returns
    (row0, col0, row1, col1), end-exclusive.
    """
    padded = np.pad(occupied.astype(np.int8), ((0, 0), (1, 1)))
    edges = np.diff(padded, axis=1)
    open_runs = {}  # (col0, col1) -> row0 of the rectangle growing downwards
    rectangles = []
    for row in range(occupied.shape[0]):
        starts = np.flatnonzero(edges[row] == 1)
        ends = np.flatnonzero(edges[row] == -1)
        runs = set(zip(starts.tolist(), ends.tolist()))
        for run in list(open_runs):
            if run not in runs:
                rectangles.append((open_runs.pop(run), run[0], row, run[1]))
        for run in runs:
            open_runs.setdefault(run, row)
    for run, row0 in open_runs.items():
        rectangles.append((row0, run[0], occupied.shape[0], run[1]))
    return rectangles


def map_image_world(path: str, wall_height: float = 1.0) -> World:
    """A world of walls ``wall_height`` m tall over the occupied pixels of a map_server map."""
    image = read_map_yaml(path)
    height, width = image.occupied.shape
    res = image.resolution
    ox, oy, oyaw = image.origin
    frame = transform_from_xyz_rpy((ox, oy, 0.0), (0.0, 0.0, oyaw))
    world = World(name=os.path.splitext(os.path.basename(path))[0], source=path)
    world.primitives.append(Primitive(PLANE, (0.0, 0.0, 1.0), np.eye(4), "ground_plane"))
    for row0, col0, row1, col1 in occupied_rectangles(image.occupied):
        # Pixel (row, col) covers x in [col, col+1)·res, y in [H-1-row, H-row)·res.
        cx = (col0 + col1) / 2.0 * res
        cy = (height - (row0 + row1) / 2.0) * res
        local = np.eye(4)
        local[:3, 3] = (cx, cy, wall_height / 2.0)
        world.primitives.append(Primitive(
            BOX, ((col1 - col0) * res, (row1 - row0) * res, wall_height), frame @ local,
            "{}/pixels[{}:{},{}:{}]".format(world.name, row0, row1, col0, col1)))
    if len(world.primitives) == 1:
        raise WorldError("{}: the map has no occupied pixels".format(path))
    return world
