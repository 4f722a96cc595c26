"""Horizontal ray casting against a world's static geometry (no robot, no physics), for
scoring: which true surface could the laser see from the recorded poses."""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .simulation import PyBulletClient, _quiet_stdout
from .static_geometry import paused_gc, tile_meshes
from .world import World


class RayCaster(PyBulletClient):
    """The static shapes of ``world`` in a PyBullet client of their own."""

    def __init__(self, world: World):
        import pybullet

        self._p = pybullet
        with _quiet_stdout():
            self._client = pybullet.connect(pybullet.DIRECT)
        try:
            with paused_gc():
                self._load(world)
        except BaseException:
            self.close()
            raise

    def _load(self, world: World) -> None:
        pybullet = self._p
        for vertices, faces in tile_meshes(world.static_primitives(), source=world.source or world.name):
            shape = pybullet.createCollisionShape(pybullet.GEOM_MESH, vertices=vertices.tolist(),
                                                  indices=faces.reshape(-1).tolist(),
                                                  flags=pybullet.GEOM_FORCE_CONCAVE_TRIMESH,
                                                  physicsClientId=self._client)
            pybullet.createMultiBody(0, shape, physicsClientId=self._client)

    def cast(self, origins: np.ndarray, height: float, beams: int = 720, range_min: float = 0.1,
             range_max: float = 30.0, angle_offset: float = 0.0) -> np.ndarray:
        """Hit points (H, 2) of ``beams`` rays over 360° from each of (P, 2) ``origins``
        at z = ``height``; rays that hit nothing are left out."""
        origins = np.asarray(origins, dtype=float).reshape(-1, 2)
        angles = angle_offset + 2 * math.pi * np.arange(beams) / beams
        directions = np.column_stack([np.cos(angles), np.sin(angles)])
        hits = []
        batch = max(1, 16384 // beams)  # PyBullet takes at most 16384 rays per batch
        for start in range(0, len(origins), batch):
            o = origins[start:start + batch]
            a = (o[:, None, :] + range_min * directions[None]).reshape(-1, 2)
            b = (o[:, None, :] + range_max * directions[None]).reshape(-1, 2)
            z = np.full((len(a), 1), height)
            results = self._p.rayTestBatch(np.hstack([a, z]), np.hstack([b, z]),
                                           physicsClientId=self._client)
            hit = np.fromiter((r[0] >= 0 for r in results), dtype=bool, count=len(results))
            if hit.any():
                hits.append(np.array([r[3][:2] for r, h in zip(results, hit) if h]))
        return np.vstack(hits) if hits else np.zeros((0, 2))



def subsample_path(path: np.ndarray, spacing: float = 0.5, max_poses: Optional[int] = None) -> np.ndarray:
    """Poses (P, ≥2) of a path at least ``spacing`` m apart (the first and last kept)."""
    path = np.asarray(path, dtype=float)
    if len(path) <= 1:
        return path
    kept = [0]
    for i in range(1, len(path)):
        if np.hypot(*(path[i, :2] - path[kept[-1], :2])) >= spacing:
            kept.append(i)
    if kept[-1] != len(path) - 1:
        kept.append(len(path) - 1)
    out = path[kept]
    if max_poses is not None and len(out) > max_poses:
        out = out[np.linspace(0, len(out) - 1, max_poses).astype(int)]
    return out
