"""A loader for Gazebo SDF worlds (the subset a static indoor world needs).

``pybullet.loadSDF`` ignores ``<include>`` and ``<static>``; this one reads
world → model (nested too) → link → collision with pose composition, ``<include>`` of
``model://NAME`` models (``model.config`` + its SDF file) from a model path, static and
non-static models, and box / cylinder / sphere / plane geometry.  Anything malformed
raises :class:`WorldError` naming the file and the element; geometry it cannot load
(meshes, heightmaps) is skipped with a warning kept in ``World.warnings``.

Within bounds: an ``<include>`` (``model://``, ``file://`` or a path) must resolve, links
followed, inside the world file's own folder, the package's ``worlds/`` folder or a
folder of ``GAZEBO_MODEL_PATH`` (so a world cannot read files elsewhere); files of at most
MAX_SDF_BYTES, models nested at most MAX_NESTING deep, at most MAX_STATIC_SHAPES shapes.
"""
from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from typing import List, Optional, Sequence

import numpy as np

from ..resources import package_path
from ..errors import WorldError
from .robot_description import transform_from_xyz_rpy
from .world import BOX, CYLINDER, MAX_STATIC_SHAPES, PLANE, SPHERE, Primitive, World

MAX_SDF_BYTES = 64 << 20      # bytes of one SDF file (100,000 boxes take ~30 MB)
MAX_NESTING = 16              # models within models, includes within includes

_UNSUPPORTED_GEOMETRY = ("mesh", "heightmap", "polyline", "image", "capsule", "ellipsoid")


class _Context:
    """Where we are while loading, for error messages and include resolution."""

    def __init__(self, path: str, model_path: Sequence[str], trail: str = "", depth: int = 0,
                 roots: Sequence[str] = (), nesting: int = 0):
        self.path = path
        self.model_path = list(model_path)
        self.trail = trail
        self.depth = depth
        self.roots = list(roots)        # the folders includes may resolve into (real paths)
        self.nesting = nesting          # models within models

    def child(self, kind: str, name: str) -> "_Context":
        step = "{} '{}'".format(kind, name)
        return _Context(self.path, self.model_path, self.trail + " > " + step if self.trail else step, self.depth,
                        self.roots, self.nesting + (kind == "model"))

    def where(self) -> str:
        return "{}: {}".format(self.path, self.trail) if self.trail else self.path

    def error(self, message: str) -> WorldError:
        return WorldError("{}: {}".format(self.where(), message))


def _numbers(ctx: _Context, element: ET.Element, tag: str, count: Optional[int]) -> List[float]:
    text = (element.text or "").split()
    try:
        values = [float(v) for v in text]
    except ValueError:
        raise ctx.error("<{}> must hold numbers, got {!r}".format(tag, element.text)) from None
    if count is not None and len(values) != count:
        raise ctx.error("<{}> needs {} numbers, got {!r}".format(tag, count, (element.text or "").strip()))
    if not all(math.isfinite(v) for v in values):
        raise ctx.error("<{}> holds a non-finite number: {!r}".format(tag, element.text))
    return values


def _pose(ctx: _Context, element: ET.Element) -> np.ndarray:
    """The element's ``<pose>`` relative to its parent frame (identity if absent)."""
    pose = element.find("pose")
    if pose is None:
        return np.eye(4)
    frame = pose.get("relative_to") or pose.get("frame")
    if frame:
        raise ctx.error("<pose relative_to/frame={!r}> is not supported: give poses relative to "
                        "the parent element".format(frame))
    if not (pose.text or "").strip():
        return np.eye(4)
    values = _numbers(ctx, pose, "pose", None)
    if len(values) == 6:
        return transform_from_xyz_rpy(values[:3], values[3:])
    if len(values) == 7 and pose.get("rotation_format") == "quat_xyzw":
        x, y, z, qx, qy, qz, qw = values
        return _quat_transform((x, y, z), (qx, qy, qz, qw))
    raise ctx.error("<pose> needs 6 numbers 'x y z roll pitch yaw', got {!r}".format(pose.text.strip()))


def _quat_transform(xyz, quat) -> np.ndarray:
    x, y, z, w = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
    transform = np.eye(4)
    transform[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    transform[:3, 3] = xyz
    return transform


def _bool(ctx: _Context, element: Optional[ET.Element], default: bool) -> bool:
    if element is None or element.text is None:
        return default
    text = element.text.strip().lower()
    if text in ("true", "1"):
        return True
    if text in ("false", "0"):
        return False
    raise ctx.error("<{}> must be true or false, got {!r}".format(element.tag, element.text))


def _rgba(visual: Optional[ET.Element]) -> tuple:
    if visual is None:
        return (0.7, 0.7, 0.7, 1.0)
    for tag in ("material/diffuse", "material/ambient"):
        colour = visual.find(tag)
        if colour is not None and colour.text:
            try:
                values = [float(v) for v in colour.text.split()]
            except ValueError:
                continue
            if len(values) in (3, 4):
                return tuple(values[:3]) + ((values[3],) if len(values) == 4 else (1.0,))
    return (0.7, 0.7, 0.7, 1.0)


def _geometry(ctx: _Context, geometry: Optional[ET.Element], pose: np.ndarray, name: str,
              static: bool, body: str, mass: float, rgba: tuple, world: World) -> Optional[Primitive]:
    if geometry is None:
        raise ctx.error("<collision> has no <geometry>")
    shapes = list(geometry)
    if len(shapes) != 1:
        raise ctx.error("<geometry> must hold exactly one shape, found {}".format([s.tag for s in shapes]))
    shape = shapes[0]
    if shape.tag == "box":
        size_element = shape.find("size")
        if size_element is None:
            raise ctx.error("<box> has no <size>")
        size = _numbers(ctx, size_element, "size", 3)
        if min(size) <= 0:
            raise ctx.error("<box><size> must be positive, got {}".format(size))
        return Primitive(BOX, tuple(size), pose, name, static, body, mass, rgba)
    if shape.tag == "cylinder":
        radius, length = shape.find("radius"), shape.find("length")
        if radius is None or length is None:
            raise ctx.error("<cylinder> needs <radius> and <length>")
        r = _numbers(ctx, radius, "radius", 1)[0]
        l = _numbers(ctx, length, "length", 1)[0]
        if r <= 0 or l <= 0:
            raise ctx.error("<cylinder> radius and length must be positive, got {} and {}".format(r, l))
        return Primitive(CYLINDER, (r, l), pose, name, static, body, mass, rgba)
    if shape.tag == "sphere":
        radius = shape.find("radius")
        if radius is None:
            raise ctx.error("<sphere> has no <radius>")
        r = _numbers(ctx, radius, "radius", 1)[0]
        if r <= 0:
            raise ctx.error("<sphere><radius> must be positive, got {}".format(r))
        return Primitive(SPHERE, (r,), pose, name, static, body, mass, rgba)
    if shape.tag == "plane":
        normal = shape.find("normal")
        n = _numbers(ctx, normal, "normal", 3) if normal is not None else [0.0, 0.0, 1.0]
        if np.linalg.norm(n) == 0:
            raise ctx.error("<plane><normal> must not be zero")
        return Primitive(PLANE, tuple(n), pose, name, True, body, 0.0, rgba)
    if shape.tag in _UNSUPPORTED_GEOMETRY:
        world.warnings.append("{}: <{}> geometry is not supported and was skipped".format(ctx.where(), shape.tag))
        return None
    raise ctx.error("unknown geometry <{}>".format(shape.tag))


def _load_model(ctx: _Context, model: ET.Element, parent: np.ndarray, world: World,
                static_override: Optional[bool] = None, pose_override: Optional[np.ndarray] = None,
                name_override: Optional[str] = None) -> None:
    name = name_override or model.get("name")
    if not name:
        raise ctx.error("<model> has no name attribute")
    ctx = ctx.child("model", name)
    if ctx.nesting > MAX_NESTING:
        raise ctx.error("models nested more than {} deep".format(MAX_NESTING))
    static = _bool(ctx, model.find("static"), False) if static_override is None else static_override
    model_pose = parent @ (pose_override if pose_override is not None else _pose(ctx, model))
    for link in model.findall("link"):
        link_name = link.get("name") or "link"
        lctx = ctx.child("link", link_name)
        link_pose = model_pose @ _pose(lctx, link)
        mass_element = link.find("inertial/mass")
        mass = _numbers(lctx, mass_element, "mass", 1)[0] if mass_element is not None else 1.0
        visuals = link.findall("visual")
        for index, collision in enumerate(link.findall("collision")):
            cname = collision.get("name") or "collision_{}".format(index)
            cctx = lctx.child("collision", cname)
            visual = visuals[index] if index < len(visuals) else (visuals[0] if visuals else None)
            prim = _geometry(cctx, collision.find("geometry"), link_pose @ _pose(cctx, collision),
                             "{}/{}/{}".format(name, link_name, cname), static,
                             "{}/{}".format(name, link_name), mass, _rgba(visual), world)
            if prim is not None:
                if len(world.primitives) >= MAX_STATIC_SHAPES:
                    raise cctx.error("the world has more than {:,} collision shapes, more than the simulator takes "
                                     "(they would need GB and minutes to load): simplify it".format(MAX_STATIC_SHAPES))
                world.primitives.append(prim)
    for nested in model.findall("model"):
        _load_model(ctx, nested, model_pose, world, static_override=True if static else None)
    for include in model.findall("include"):
        _load_include(ctx, include, model_pose, world, parent_static=static)


def find_model(ctx: _Context, uri: str) -> str:
    """Path of the SDF file of ``model://NAME`` (or a folder/file path)."""
    if uri.startswith("model://"):
        rest = uri[len("model://"):].strip("/")
        candidates = [os.path.join(d, rest) for d in ctx.model_path]
    elif uri.startswith("file://"):
        rest = uri[len("file://"):]
        candidates = [rest if os.path.isabs(rest) else os.path.join(os.path.dirname(ctx.path), rest)]
    else:
        candidates = [uri if os.path.isabs(uri) else os.path.join(os.path.dirname(ctx.path), uri)]
    for folder in candidates:
        if os.path.isfile(folder):
            return _confined(ctx, uri, folder)
        config = os.path.join(folder, "model.config")
        if os.path.isfile(config):
            _confined(ctx, uri, config)
            return _confined(ctx, uri, _sdf_from_config(ctx, config))
        if os.path.isfile(os.path.join(folder, "model.sdf")):
            return _confined(ctx, uri, os.path.join(folder, "model.sdf"))
    raise ctx.error("cannot find {!r}; model path searched: {}".format(uri, ", ".join(ctx.model_path) or "(empty)"))


def _inside(path: str, root: str) -> bool:
    try:
        return os.path.commonpath([path, root]) == root
    except ValueError:   # different drives
        return False


def _confined(ctx: _Context, uri: str, path: str) -> str:
    """``path`` if it lies (links followed) inside one of the folders includes may use."""
    real = os.path.realpath(path)
    if not ctx.roots or any(_inside(real, root) for root in ctx.roots):
        return path
    raise ctx.error("<include> {!r} resolves to {}, outside the folders a world may include from ({}): refused.  "
                    "Copy the model into the world's folder (e.g. models/ beside it) or add its folder to "
                    "GAZEBO_MODEL_PATH".format(uri, real, ", ".join(ctx.roots)))


def allowed_roots(world_file: str) -> List[str]:
    """The folders (real paths) a world's includes may resolve into: the world file's own
    folder, the package's ``worlds/`` and the folders of ``GAZEBO_MODEL_PATH``."""
    folders = [os.path.dirname(os.path.abspath(world_file)), package_path("worlds")]
    folders += [p for p in os.environ.get("GAZEBO_MODEL_PATH", "").split(os.pathsep) if p]
    roots = []
    for folder in folders:
        real = os.path.realpath(folder)
        if real not in roots:
            roots.append(real)
    return roots


def _sdf_from_config(ctx: _Context, config: str) -> str:
    root = _parse(config)
    entries = root.findall("sdf")
    if not entries:
        raise WorldError("{}: <model> lists no <sdf> file".format(config))

    def version(entry):
        try:
            return tuple(int(v) for v in entry.get("version", "0").split("."))
        except ValueError:
            return (0,)

    best = max(entries, key=version)
    return os.path.join(os.path.dirname(config), (best.text or "").strip())


def _load_include(ctx: _Context, include: ET.Element, parent: np.ndarray, world: World,
                  parent_static: bool = False) -> None:
    uri_element = include.find("uri")
    if uri_element is None or not (uri_element.text or "").strip():
        raise ctx.error("<include> has no <uri>")
    uri = uri_element.text.strip()
    if ctx.depth > MAX_NESTING:
        raise ctx.error("includes nested more than {} deep (a model including itself?) at {!r}".format(
            MAX_NESTING, uri))
    path = find_model(ctx, uri)
    inner = _Context(path, ctx.model_path, ctx.trail, ctx.depth + 1, ctx.roots, ctx.nesting)
    root = _parse(path)
    model = root.find("model") if root.tag == "sdf" else (root if root.tag == "model" else None)
    if model is None:
        if root.find("light") is not None or root.find("actor") is not None:
            return  # lights (model://sun) have no geometry
        raise WorldError("{}: no <model> in the included file {!r}".format(ctx.path, path))
    name_element = include.find("name")
    name = name_element.text.strip() if name_element is not None and name_element.text else None
    static_element = include.find("static")
    static = _bool(ctx, static_element, False) if static_element is not None else (True if parent_static else None)
    pose_override = _pose(ctx, include) if include.find("pose") is not None else None
    _load_model(inner, model, parent, world, static_override=static, pose_override=pose_override,
                name_override=name)


def _parse(path: str) -> ET.Element:
    try:
        if os.path.exists(path) and not os.path.isfile(path):
            raise WorldError("{}: not a regular file".format(path))
        size = os.path.getsize(path)
        if size > MAX_SDF_BYTES:
            raise WorldError("{}: {:,} bytes, more than the {:,} an SDF file may have: split the world or simplify "
                             "it".format(path, size, MAX_SDF_BYTES))
        return ET.parse(path).getroot()
    except FileNotFoundError:
        raise WorldError("{}: no such file".format(path)) from None
    except ET.ParseError as exc:
        raise WorldError("{}: not valid XML: {}".format(path, exc)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise WorldError("{}: cannot read: {}".format(path, exc)) from None


def default_model_path(world_file: str) -> List[str]:
    """Where ``model://`` URIs are looked up: ``models/`` beside the world, the package's
    ``worlds/models``, then ``GAZEBO_MODEL_PATH``."""
    here = os.path.dirname(os.path.abspath(world_file))
    package_models = package_path("worlds", "models")
    paths = [os.path.join(here, "models"), package_models]
    paths += [p for p in os.environ.get("GAZEBO_MODEL_PATH", "").split(os.pathsep) if p]
    unique = []
    for p in paths:
        if p not in unique and os.path.isdir(p):
            unique.append(p)
    return unique


def load_sdf_world(path: str, model_path: Optional[Sequence[str]] = None) -> World:
    """Read a Gazebo ``.world``/``.sdf`` file into a :class:`World`."""
    root = _parse(path)
    ctx = _Context(path, default_model_path(path) if model_path is None else model_path,
                   roots=allowed_roots(path) + ([os.path.realpath(p) for p in model_path] if model_path else []))
    world_element = root.find("world") if root.tag == "sdf" else (root if root.tag == "world" else None)
    if world_element is None:
        raise ctx.error("no <world> element (is this an SDF world file?)")
    world = World(name=world_element.get("name") or os.path.splitext(os.path.basename(path))[0], source=path)
    wctx = ctx.child("world", world.name)
    for element in world_element:
        if element.tag == "model":
            _load_model(wctx, element, np.eye(4), world)
        elif element.tag == "include":
            _load_include(wctx, element, np.eye(4), world)
    if not world.primitives:
        raise ctx.error("the world holds no collision geometry")
    return world
