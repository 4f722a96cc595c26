"""Static world geometry as a few PyBullet bodies, so physics and ray casting stay fast.

PyBullet's ``createCollisionShapeArray`` silently keeps only the first 16 shapes of a
compound (MAX_COMPOUND_COLLISION_SHAPES), and hundreds of separate static bodies cost
hundreds of µs per physics step.  So static boxes, cylinders and spheres become
triangles of one concave triangle mesh per tile (a BVH inside Bullet); cylinders and
spheres are polygonised finely enough that no surface moves by more than
``tolerance`` (default 1 mm).  Planes stay planes.  A tile's mesh is split where it would
pass PyBullet's limits of one mesh (MAX_MESH_VERTICES, MAX_MESH_TRIANGLES), beyond which
``createCollisionShape`` fails; boxes (all the walls of a map image) are meshed together,
vectorised.
"""
from __future__ import annotations

import contextlib
import gc
import math
from typing import Iterator, List, Sequence, Tuple

import numpy as np

from ..errors import WorldError
from .world import BOX, CYLINDER, MAX_WORLD_TRIANGLES, PLANE, SPHERE, Primitive

# PyBullet's limits of one mesh given by vertices (B3_MAX_NUM_VERTICES, B3_MAX_NUM_INDICES
# in SharedMemoryPublic.h): a larger one makes createCollisionShape fail.
MAX_MESH_VERTICES = 131072
MAX_MESH_TRIANGLES = 524288 // 3

_BOX_VERTICES = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) / 2.0
# Counter-clockwise seen from outside (vertex index = 4·(x>0) + 2·(y>0) + (z>0)).
_BOX_FACES = np.array([(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
                       (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)])
_BOTTOM_FACES = np.all((_BOX_FACES & 1) == 0, axis=1)     # the two triangles of the z < 0 face


@contextlib.contextmanager
def paused_gc():
    """No cyclic garbage collection while a world's many small objects are made: with
    125,000 shapes alive, each of the collections that millions of new lists trigger
    walks them all (meshing a map image took 7 times longer)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def segments_for_radius(radius: float, tolerance: float) -> int:
    """Sides of a polygon whose edges stay within ``tolerance`` of a circle of ``radius``.

    The polygon is circumscribed scaled to the mean: vertices at r / cos(π/2n)^½ keep
    both vertex and edge midpoint within tolerance of the true circle."""
    if radius <= tolerance:
        return 8
    n = math.ceil(math.pi / math.acos(max(-1.0, 1.0 - 2.0 * tolerance / radius)))
    return int(min(max(n, 8), 96))


def _prism(radius: float, length: float, tolerance: float) -> Tuple[np.ndarray, np.ndarray]:
    n = segments_for_radius(radius, tolerance)
    # Scale so that the true circle lies midway between the polygon's edges and vertices.
    r = radius * 2.0 / (1.0 + math.cos(math.pi / n))
    angles = np.arange(n) * (2 * math.pi / n)
    ring = np.column_stack([r * np.cos(angles), r * np.sin(angles)])
    bottom = np.column_stack([ring, np.full(n, -length / 2)])
    top = np.column_stack([ring, np.full(n, length / 2)])
    vertices = np.vstack([bottom, top, [[0, 0, -length / 2], [0, 0, length / 2]]])
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, n + j), (i, n + j, n + i)]          # side
        faces += [(2 * n, j, i), (2 * n + 1, n + i, n + j)]  # caps
    return vertices, np.array(faces)


def _sphere(radius: float, tolerance: float) -> Tuple[np.ndarray, np.ndarray]:
    n = segments_for_radius(radius, tolerance)
    rings = max(4, n // 2)
    r = radius * 2.0 / (1.0 + math.cos(math.pi / n))
    vertices = [[0, 0, -r], [0, 0, r]]
    for k in range(1, rings):
        polar = math.pi * k / rings
        for i in range(n):
            az = 2 * math.pi * i / n
            vertices.append([r * math.sin(polar) * math.cos(az), r * math.sin(polar) * math.sin(az), -r * math.cos(polar)])
    faces = []
    ring = lambda k, i: 2 + (k - 1) * n + (i % n)  # noqa: E731
    for i in range(n):
        faces.append((0, ring(1, i + 1), ring(1, i)))
        faces.append((1, ring(rings - 1, i), ring(rings - 1, i + 1)))
        for k in range(1, rings - 1):
            faces += [(ring(k, i), ring(k, i + 1), ring(k + 1, i + 1)), (ring(k, i), ring(k + 1, i + 1), ring(k + 1, i))]
    return np.array(vertices, dtype=float), np.array(faces)


def primitive_mesh(prim: Primitive, tolerance: float = 0.001) -> Tuple[np.ndarray, np.ndarray]:
    """Triangles of one primitive in the world frame: (V, 3) vertices, (F, 3) indices."""
    if prim.kind == BOX:
        local, faces = _BOX_VERTICES * np.asarray(prim.size), _BOX_FACES
    elif prim.kind == CYLINDER:
        local, faces = _prism(prim.size[0], prim.size[1], tolerance)
    elif prim.kind == SPHERE:
        local, faces = _sphere(prim.size[0], tolerance)
    else:
        raise ValueError("no mesh for {} primitives".format(prim.kind))
    return local @ prim.pose[:3, :3].T + prim.pose[:3, 3], faces


def box_meshes(boxes: Sequence[Primitive]) -> Tuple[np.ndarray, np.ndarray]:
    """Triangles of many boxes at once, world frame: (8·N, 3) vertices, (F, 3) indices.

    An upright box standing on the floor (its bottom at z <= 0, as every wall of a map
    image) has no bottom face: nothing reaches it there, and PyBullet keeps ~270 bytes a
    triangle."""
    poses = np.stack([b.pose for b in boxes])
    sizes = np.array([b.size for b in boxes], dtype=float)
    local = _BOX_VERTICES[None] * sizes[:, None, :]
    vertices = np.einsum("nij,nkj->nki", poses[:, :3, :3], local) + poses[:, None, :3, 3]
    faces = _BOX_FACES[None] + 8 * np.arange(len(boxes))[:, None, None]
    grounded = (np.abs(poses[:, 2, 2] - 1.0) < 1e-12) & (poses[:, 2, 3] - sizes[:, 2] / 2.0 <= 1e-9)
    keep = np.ones((len(boxes), len(_BOX_FACES)), dtype=bool)
    keep[grounded[:, None] & _BOTTOM_FACES[None]] = False
    return vertices.reshape(-1, 3), faces[keep]


def _pack(parts: List[Tuple[np.ndarray, np.ndarray]]) -> List[Tuple[np.ndarray, np.ndarray]]:
    """Join meshes into as few as PyBullet's limits of one mesh allow (in order), each
    vertex shared by the triangles that meet there (PyBullet keeps ~200 bytes a vertex)."""
    meshes, group, vertices, triangles = [], [], 0, 0
    for part in parts:
        if group and (vertices + len(part[0]) > MAX_MESH_VERTICES or triangles + len(part[1]) > MAX_MESH_TRIANGLES):
            meshes.append(group)
            group, vertices, triangles = [], 0, 0
        group.append(part)
        vertices += len(part[0])
        triangles += len(part[1])
    if group:
        meshes.append(group)
    joined = []
    for group in meshes:
        offsets = np.cumsum([0] + [len(v) for v, _ in group[:-1]])
        vertices = np.vstack([v for v, _ in group])
        faces = np.vstack([f + o for (_, f), o in zip(group, offsets)])
        joined.append(_shared_vertices(vertices, faces))
    return joined


def _shared_vertices(vertices: np.ndarray, faces: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """The mesh with each vertex (to 1 nm) once (sorted, vectorised)."""
    rounded = np.round(vertices, 9)
    order = np.lexsort((rounded[:, 2], rounded[:, 1], rounded[:, 0]))
    ordered = rounded[order]
    new = np.ones(len(order), dtype=bool)
    new[1:] = np.any(ordered[1:] != ordered[:-1], axis=1)
    inverse = np.empty(len(order), dtype=np.int64)
    inverse[order] = np.cumsum(new) - 1
    return ordered[new], inverse[faces]


def triangle_count(primitives: Sequence[Primitive], tolerance: float = 0.001) -> int:
    """Triangles the static meshes of ``primitives`` will have (planes have none)."""
    total = 0
    for prim in primitives:
        if prim.kind == BOX:
            total += 12
        elif prim.kind == CYLINDER:
            total += 4 * segments_for_radius(prim.size[0], tolerance)
        elif prim.kind == SPHERE:
            n = segments_for_radius(prim.size[0], tolerance)
            total += 2 * n * (max(4, n // 2) - 1)
    return total


def tile_meshes(primitives: Sequence[Primitive], tile_size: float = 16.0,
                tolerance: float = 0.001, source: str = "") -> Iterator[Tuple[np.ndarray, np.ndarray]]:
    """Group static non-plane primitives by the tile of their centre and yield one
    (vertices, indices) mesh per tile (several where a tile passes PyBullet's limits).

    Raises WorldError (naming ``source``, the world's file) before any mesh when they
    would pass MAX_WORLD_TRIANGLES."""
    solid = [prim for prim in primitives if prim.kind != PLANE]
    if not solid:
        return
    triangles = triangle_count(solid, tolerance)
    if triangles > MAX_WORLD_TRIANGLES:
        raise WorldError("{}: its shapes make {:,} triangles, more than the {:,} the simulator takes (PyBullet "
                         "keeps ~300 bytes a triangle): simplify the world (fewer or larger shapes)".format(
                             source or "the world", triangles, MAX_WORLD_TRIANGLES))
    centres = np.array([prim.pose[:2, 3] for prim in solid])
    keys = np.floor(centres / tile_size).astype(np.int64)
    _, first, tile = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    tile = tile.reshape(-1)
    by_tile = np.argsort(tile, kind="stable")
    bounds = np.searchsorted(tile[by_tile], np.arange(len(first) + 1))
    per_part = min(MAX_MESH_VERTICES // 8, MAX_MESH_TRIANGLES // 12)     # boxes in one mesh
    for index in np.argsort(first, kind="stable"):      # tiles in the order of their first primitive
        members = [solid[i] for i in by_tile[bounds[index]:bounds[index + 1]]]
        boxes = [prim for prim in members if prim.kind == BOX]
        parts = [box_meshes(boxes[start:start + per_part]) for start in range(0, len(boxes), per_part)]
        parts += [primitive_mesh(prim, tolerance) for prim in members if prim.kind != BOX]
        yield from _pack(parts)
