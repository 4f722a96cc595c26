"""Static world geometry as a few PyBullet bodies, so physics and ray casting stay fast.

PyBullet's ``createCollisionShapeArray`` silently keeps only the first 16 shapes of a
compound (MAX_COMPOUND_COLLISION_SHAPES), and hundreds of separate static bodies cost
hundreds of µs per physics step.  So static boxes, cylinders and spheres become
triangles of one concave triangle mesh per tile (a BVH inside Bullet); cylinders and
spheres are polygonised finely enough that no surface moves by more than
``tolerance`` (default 1 mm).  Planes stay planes.
"""
from __future__ import annotations

import math
from typing import Dict, List, Sequence, Tuple

import numpy as np

from .world import BOX, CYLINDER, PLANE, SPHERE, Primitive

_BOX_VERTICES = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float) / 2.0
# Counter-clockwise seen from outside (vertex index = 4·(x>0) + 2·(y>0) + (z>0)).
_BOX_FACES = np.array([(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
                       (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)])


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


def tile_meshes(primitives: Sequence[Primitive], tile_size: float = 16.0,
                tolerance: float = 0.001) -> List[Tuple[np.ndarray, np.ndarray]]:
    """Group static non-plane primitives by the tile of their centre and return one
    (vertices, indices) mesh per tile."""
    tiles: Dict[Tuple[int, int], List[Tuple[np.ndarray, np.ndarray]]] = {}
    for prim in primitives:
        if prim.kind == PLANE:
            continue
        key = (int(math.floor(prim.pose[0, 3] / tile_size)), int(math.floor(prim.pose[1, 3] / tile_size)))
        tiles.setdefault(key, []).append(primitive_mesh(prim, tolerance))
    meshes = []
    for parts in tiles.values():
        offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
        vertices = np.vstack([v for v, _ in parts])
        faces = np.vstack([f + o for (_, f), o in zip(parts, offsets)])
        meshes.append((vertices, faces))
    return meshes
