"""Worlds from map_server maps: the occupied pixels of an occupancy image, extruded
into walls, so every existing ROS map becomes a world.

The YAML keys are map_server's: ``image`` (relative to the YAML file), ``resolution``
(m/pixel), ``origin`` [x, y, yaw] of the lower-left pixel, ``occupied_thresh``,
``free_thresh``, ``negate`` and optional ``mode`` (trinary / scale / raw).

Within budgets, so that a world accepted loads in seconds and well under 1 GB: at most
MAX_MAP_PIXELS pixels (checked from the image's header, before it is decoded) and at
most MAX_STATIC_SHAPES boxes once the occupied pixels are merged into rectangles; the
resolution and origin within sane ranges.  Beyond, a :class:`WorldError` names the
file, the limit and what to do.
"""
from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from typing import Any, Dict, Tuple

import numpy as np
import yaml

from ..errors import WorldError
from .robot_description import transform_from_xyz_rpy
from .static_geometry import paused_gc
from .world import BOX, MAX_COORDINATE, MAX_STATIC_SHAPES, PLANE, Primitive, World

# Pixels of a map image: 8,000 x 8,000 is 400 m square at 5 cm (real ROS maps: up to
# ~4,000 x 4,000).  Below PIL's own decompression-bomb warning (89 million).  Decoded as 1
# byte a pixel (grey) and tested in bands, the image's arrays stay under ~0.4 GB.
MAX_MAP_PIXELS = 64_000_000
MAX_MAP_YAML_BYTES = 1 << 20          # a map_server YAML is a few hundred bytes
MIN_RESOLUTION, MAX_RESOLUTION = 1e-3, 10.0   # m/pixel: 1 mm to 10 m (ROS maps: 1-10 cm)
MODES = ("trinary", "scale", "raw")
_BAND_PIXELS = 4_000_000              # pixels decoded to numbers at a time


@dataclass(frozen=True)
class MapImage:
    """A map_server map: ``occupied`` (H, W) bool, row 0 at the top of the image."""

    occupied: np.ndarray
    resolution: float
    origin: Tuple[float, float, float]
    source: str


def _g(value: float) -> str:
    return "{:.3g}".format(value)


def _number(path: str, meta: Dict[str, Any], key: str, default: Any = None) -> float:
    value = meta.get(key, default)
    try:
        value = float(str(value) if isinstance(value, bool) or not isinstance(value, (int, float)) else value)
    except ValueError:
        raise WorldError("{}: '{}' must be a number, got {}".format(path, key, _short(meta.get(key)))) from None
    except OverflowError:       # an integer of hundreds of digits
        value = math.inf
    if not math.isfinite(value):
        raise WorldError("{}: '{}' must be finite, got {}".format(path, key, _short(meta.get(key))))
    return value


def _short(value: Any) -> str:
    """A value for a message: its repr, cut at 40 characters."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _read_meta(path: str) -> Dict[str, Any]:
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        raise WorldError("{}: no such file".format(path)) from None
    except OSError as exc:
        raise WorldError("{}: cannot read: {}".format(path, exc.strerror or exc)) from None
    if size > MAX_MAP_YAML_BYTES:
        raise WorldError("{}: {} bytes, more than the {} a map YAML may have (a map_server YAML names its image "
                         "and gives a few numbers): is this the map's YAML?".format(path, size, MAX_MAP_YAML_BYTES))
    try:
        with open(path) as stream:
            meta = yaml.safe_load(stream)
    except (OSError, UnicodeDecodeError) as exc:
        raise WorldError("{}: cannot read: {}".format(path, exc)) from None
    except yaml.YAMLError as exc:
        raise WorldError("{}: not valid YAML: {}".format(path, exc)) from None
    if not isinstance(meta, dict):
        raise WorldError("{}: expected a mapping with image, resolution, origin".format(path))
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise WorldError("{}: missing key {!r}".format(path, key))
    return meta


def read_map_yaml(path: str) -> MapImage:
    """Read a map_server YAML and its image; occupancy as map_server computes it.

    Every key is checked (the message names it and the file); the image's size is
    checked against MAX_MAP_PIXELS before it is decoded."""
    meta = _read_meta(path)
    resolution = _number(path, meta, "resolution")
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise WorldError("{}: 'resolution' is {}: the resolution must be positive, from {} to {} m/pixel (ROS "
                         "maps: 0.01-0.1)".format(path, _g(resolution), _g(MIN_RESOLUTION), _g(MAX_RESOLUTION)))
    origin = meta["origin"]
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise WorldError("{}: 'origin' must be [x, y, yaw], got {}".format(path, _short(origin)))
    origin = [_number(path, {"origin": v}, "origin") for v in origin]
    if max(abs(origin[0]), abs(origin[1])) > MAX_COORDINATE:
        raise WorldError("{}: 'origin' [{}, {}] lies beyond {} m: the map's lower-left corner must be within "
                         "{} m of the world's origin".format(path, _g(origin[0]), _g(origin[1]),
                                                             _g(MAX_COORDINATE), _g(MAX_COORDINATE)))
    if abs(origin[2]) > 2 * math.pi + 1e-6:
        raise WorldError("{}: 'origin' yaw must lie within ±2π rad, got {}".format(path, _g(origin[2])))
    occupied_thresh = _number(path, meta, "occupied_thresh", 0.65)
    free_thresh = _number(path, meta, "free_thresh", 0.196)
    if not 0.0 < occupied_thresh <= 1.0:
        raise WorldError("{}: 'occupied_thresh' must lie in (0, 1], got {}".format(path, _g(occupied_thresh)))
    if not 0.0 <= free_thresh <= 1.0:
        raise WorldError("{}: 'free_thresh' must lie in [0, 1], got {}".format(path, _g(free_thresh)))
    negate = meta.get("negate", 0)
    if isinstance(negate, str):
        negate = {"0": 0, "1": 1, "true": 1, "false": 0}.get(negate.strip().lower(), negate)
    if isinstance(negate, list) or negate not in (0, 1):          # 0, 1, 0.0, 1.0, true, false
        raise WorldError("{}: 'negate' must be 0 or 1, got {}".format(path, _short(meta.get("negate"))))
    negate = bool(negate)
    mode = meta.get("mode", "trinary")
    if mode not in MODES:
        raise WorldError("{}: 'mode' must be one of {}, got {}".format(path, ", ".join(MODES), _short(mode)))
    if not isinstance(meta["image"], str) or not meta["image"]:
        raise WorldError("{}: 'image' must be the image's file name, got {}".format(path, _short(meta["image"])))
    image_path = meta["image"]
    if not os.path.isabs(image_path):
        image_path = os.path.join(os.path.dirname(os.path.abspath(path)), image_path)
    occupied = _read_occupancy(path, image_path, resolution, origin, negate, mode, occupied_thresh)
    return MapImage(occupied, resolution, (origin[0], origin[1], origin[2]), path)


def _read_occupancy(path: str, image_path: str, resolution: float, origin, negate: bool, mode: str,
                    occupied_thresh: float) -> np.ndarray:
    """(H, W) bool: the occupied pixels of the image, decoded in bands of rows."""
    try:
        from PIL import Image
    except ImportError as exc:  # pragma: no cover
        raise WorldError("reading map images needs Pillow (installed with matplotlib)") from exc
    if not os.path.isfile(image_path):
        raise WorldError("{}: image {!r} not found".format(path, image_path))
    try:
        with warnings.catch_warnings():   # PIL warns of large images: the budget below is ours
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            img = Image.open(image_path)  # reads the header only
    except Image.DecompressionBombError as exc:
        raise WorldError("{}: image {!r}: {} - more than the {:,} pixels a map image may have: crop it to the mapped "
                         "area or scale it down (and raise 'resolution' to match)".format(
                             path, image_path, exc, MAX_MAP_PIXELS)) from None
    except (OSError, ValueError) as exc:
        raise WorldError("{}: cannot read image {!r}: {}".format(path, image_path, exc)) from None
    with img:
        width, height = img.size
        if width * height > MAX_MAP_PIXELS:
            raise WorldError("{}: image {!r} is {} x {} pixels, more than the {:,} a map image may have: crop it to "
                             "the mapped area or scale it down (and raise 'resolution' to match)".format(
                                 path, image_path, width, height, MAX_MAP_PIXELS))
        if width == 0 or height == 0:
            raise WorldError("{}: image {!r} is empty ({} x {} pixels)".format(path, image_path, width, height))
        reach = math.hypot(width, height) * resolution
        if max(abs(origin[0]), abs(origin[1])) + reach > MAX_COORDINATE:
            raise WorldError("{}: the map reaches {} m from the world's origin ({} x {} pixels at {} m from origin "
                             "[{}, {}]), more than {} m: check 'resolution' and 'origin'".format(
                                 path, _g(max(abs(origin[0]), abs(origin[1])) + reach), width, height,
                                 _g(resolution), _g(origin[0]), _g(origin[1]), _g(MAX_COORDINATE)))
        occupied = np.empty((height, width), dtype=bool)
        rows = max(1, _BAND_PIXELS // width)
        try:
            for top in range(0, height, rows):
                band = img.crop((0, top, width, min(height, top + rows)))
                occupied[top:top + rows] = _occupied_band(band, negate, mode, occupied_thresh)
        except (OSError, ValueError, SyntaxError) as exc:      # a truncated or corrupt image
            raise WorldError("{}: cannot read image {!r}: {}".format(path, image_path, exc)) from None
    return occupied


def _occupied_levels(values: np.ndarray, negate: bool, mode: str, occupied_thresh: float) -> np.ndarray:
    """Whether grey ``values`` (any shape) are occupied, as map_server computes it."""
    if mode == "raw":
        return values >= 100
    occupancy = values / 255.0 if negate else (255.0 - values) / 255.0
    return occupancy > occupied_thresh


def _occupied_band(band, negate: bool, mode: str, occupied_thresh: float) -> np.ndarray:
    """Occupancy of some rows of the image, as map_server computes it (8-bit grey through
    a table of its 256 levels)."""
    if band.mode in ("F",) or band.mode.startswith("I"):
        return _occupied_levels(np.asarray(band, dtype=np.float64), negate, mode, occupied_thresh)
    table = _occupied_levels(np.arange(256, dtype=np.float64), negate, mode, occupied_thresh)
    if band.mode == "L":
        return table[np.asarray(band)]
    pixels = np.asarray(band.convert("LA"))      # grey + alpha: transparent pixels count as free, like map_server
    occupied = table[pixels[..., 0]]
    return occupied if mode == "raw" else occupied & (pixels[..., 1] > 0)


def _stacked_runs(occupied: np.ndarray, axis: int) -> np.ndarray:
    """The runs of True along ``axis`` of (H, W) ``occupied`` (1: in each row, 0: in each
    column), each stacked across the next lines while they have the very same run:
    (R, 4) int64 (row0, col0, row1, col1), end-exclusive."""
    pad = [(0, 0), (0, 0)]
    pad[axis] = (1, 1)
    edges = np.diff(np.pad(occupied.view(np.int8), pad), axis=axis)
    rows, cols = np.nonzero(edges)
    rising = edges[rows, cols] == 1
    del edges
    line, position = (rows, cols) if axis == 1 else (cols, rows)
    if axis == 0:      # nonzero gives row-major order: runs of a column need its edges in order
        order = np.lexsort((rows, cols))
        line, position, rising = line[order], position[order], rising[order]
    # Along a line the edges alternate: a run's start (rising), then its end.
    line, start, end = line[rising].astype(np.int64), position[rising].astype(np.int64), position[~rising]
    if not len(line):
        return np.zeros((0, 4), dtype=np.int64)
    span = occupied.shape[axis] + 1
    key = start * span + end
    order = np.lexsort((line, key))
    key, line = key[order], line[order]
    new = np.ones(len(key), dtype=bool)
    new[1:] = (key[1:] != key[:-1]) | (line[1:] != line[:-1] + 1)
    first = np.flatnonzero(new)
    last = np.append(first[1:], len(key)) - 1
    line0, line1, pos0, pos1 = line[first], line[last] + 1, key[first] // span, key[first] % span
    if axis == 1:
        return np.column_stack([line0, pos0, line1, pos1])
    return np.column_stack([pos0, line0, pos1, line1])


def occupied_rectangles(occupied: np.ndarray) -> np.ndarray:
    """Cover the True pixels of (H, W) ``occupied`` exactly once with few axis-aligned
    rectangles: (R, 4) int64 (row0, col0, row1, col1), end-exclusive, sorted by row0, col0.

    Runs of each row merged downwards while the next row has the same run, or runs of
    each column merged sideways, whichever gives fewer (vectorised)."""
    occupied = np.ascontiguousarray(occupied, dtype=bool)
    by_rows, by_columns = _stacked_runs(occupied, 1), _stacked_runs(occupied, 0)
    best = by_rows if len(by_rows) <= len(by_columns) else by_columns
    return best[np.lexsort((best[:, 1], best[:, 0]))]


def map_image_world(path: str, wall_height: float = 1.0) -> World:
    """A world of walls ``wall_height`` m tall over the occupied pixels of a map_server map."""
    image = read_map_yaml(path)
    height, width = image.occupied.shape
    rectangles = occupied_rectangles(image.occupied)
    if not len(rectangles):
        raise WorldError("{}: the map has no occupied pixels".format(path))
    if len(rectangles) > MAX_STATIC_SHAPES:
        raise WorldError("{}: its {:,} occupied pixels make {:,} walls even merged into rectangles, more than the "
                         "{:,} the simulator takes (they would need several GB and minutes to load): the image is "
                         "too busy (speckle or noise?) - clean it (e.g. remove isolated pixels with a median "
                         "filter) or scale it down (and raise 'resolution' to match)".format(
                             path, int(image.occupied.sum()), len(rectangles), MAX_STATIC_SHAPES))
    res = image.resolution
    ox, oy, oyaw = image.origin
    frame = transform_from_xyz_rpy((ox, oy, 0.0), (0.0, 0.0, oyaw))
    row0, col0, row1, col1 = rectangles.T.astype(float)
    # Pixel (row, col) covers x in [col, col+1)·res, y in [H-1-row, H-row)·res.
    centres = np.column_stack([(col0 + col1) / 2.0 * res, (height - (row0 + row1) / 2.0) * res,
                               np.full(len(rectangles), wall_height / 2.0)])
    poses = np.broadcast_to(frame, (len(rectangles), 4, 4)).copy()
    poses[:, :3, 3] = centres @ frame[:3, :3].T + frame[:3, 3]
    sizes = np.column_stack([(col1 - col0) * res, (row1 - row0) * res]).tolist()
    name = os.path.splitext(os.path.basename(path))[0]
    world = World(name=name, source=path)
    world.primitives.append(Primitive(PLANE, (0.0, 0.0, 1.0), np.eye(4), "ground_plane"))
    with paused_gc():
        world.primitives.extend(
            Primitive(BOX, (sx, sy, wall_height), poses[i], "{}/pixels[{}:{},{}:{}]".format(name, *rect))
            for i, ((sx, sy), rect) in enumerate(zip(sizes, rectangles.tolist())))
    return world
