"""World geometry shared by the simulator and the map scoring: primitives with poses,
and their cross-section at the laser's height as 2D polygons and circles."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

BOX, CYLINDER, SPHERE, PLANE = "box", "cylinder", "sphere", "plane"


@dataclass(frozen=True)
class Primitive:
    """One collision shape of a world, in the world frame.

    ``size``: box (sx, sy, sz) full extents; cylinder (radius, length) with its axis
    along the local z; sphere (radius,); plane (nx, ny, nz) normal in the local frame.
    ``pose``: 4×4 transform, shape frame → world, metres.  ``name``: where it came
    from (``model/link/collision``) for messages.  ``static``: False for shapes of
    non-static models, which the simulator lets move and the scoring ignores.
    """

    kind: str
    size: Tuple[float, ...]
    pose: np.ndarray
    name: str = ""
    static: bool = True
    body: str = ""  # model/link that owns it: shapes of one dynamic link move together
    mass: float = 0.0  # mass of that link (dynamic links only), kg
    rgba: Tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)


@dataclass
class World:
    """A world: its primitives, a name and the file it came from."""

    name: str
    primitives: List[Primitive] = field(default_factory=list)
    source: str = ""
    warnings: List[str] = field(default_factory=list)

    def static_primitives(self) -> List[Primitive]:
        return [p for p in self.primitives if p.static]

    def footprint(self, height: float) -> "Footprint":
        """The static geometry cut by the horizontal plane z = ``height`` (m)."""
        return slice_primitives(self.static_primitives(), height)


@dataclass
class Footprint:
    """2D cross-section of a world: polygons and circles (world frame, metres).

    ``polygons``: list of (K, 2) vertex arrays (convex, counter-clockwise);
    ``circles``: (M, 3) array of (x, y, radius).
    """

    polygons: List[np.ndarray]
    circles: np.ndarray

    def segments(self) -> np.ndarray:
        """(S, 4) polygon edges as (x0, y0, x1, y1)."""
        if not self.polygons:
            return np.zeros((0, 4))
        parts = [np.hstack([poly, np.roll(poly, -1, axis=0)]) for poly in self.polygons]
        return np.vstack(parts)

    def bounds(self) -> Optional[Tuple[float, float, float, float]]:
        """(xmin, ymin, xmax, ymax) of all geometry, or None if empty."""
        pts = [poly for poly in self.polygons]
        if len(self.circles):
            c = self.circles
            pts.append(np.column_stack([c[:, 0] - c[:, 2], c[:, 1] - c[:, 2]]))
            pts.append(np.column_stack([c[:, 0] + c[:, 2], c[:, 1] + c[:, 2]]))
        if not pts:
            return None
        allp = np.vstack(pts)
        return float(allp[:, 0].min()), float(allp[:, 1].min()), float(allp[:, 0].max()), float(allp[:, 1].max())

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each of (N, 2) points to the nearest surface (polygon edge or
        circle), inf when there is no geometry; 0 on the surface, positive elsewhere."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        best = np.full(len(points), np.inf)
        segments = self.segments()
        chunk = max(1, 2_000_000 // max(1, len(segments)))
        for start in range(0, len(points), chunk):
            p = points[start:start + chunk]
            if len(segments):
                best[start:start + chunk] = np.minimum(best[start:start + chunk], point_segment_distance(p, segments).min(axis=1))
            if len(self.circles):
                c = self.circles
                d = np.abs(np.hypot(p[:, None, 0] - c[None, :, 0], p[:, None, 1] - c[None, :, 1]) - c[None, :, 2])
                best[start:start + chunk] = np.minimum(best[start:start + chunk], d.min(axis=1))
        return best

    def surface_direction(self, points: np.ndarray) -> np.ndarray:
        """Direction (rad, in [0, π)) of the nearest surface at each of (N, 2) points:
        the edge direction, or the circle's tangent."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        segments = self.segments()
        best = np.full(len(points), np.inf)
        angle = np.zeros(len(points))
        if len(segments):
            d = point_segment_distance(points, segments)
            idx = d.argmin(axis=1)
            best = d[np.arange(len(points)), idx]
            s = segments[idx]
            angle = np.arctan2(s[:, 3] - s[:, 1], s[:, 2] - s[:, 0])
        if len(self.circles):
            c = self.circles
            dc = np.abs(np.hypot(points[:, None, 0] - c[None, :, 0], points[:, None, 1] - c[None, :, 1]) - c[None, :, 2])
            idx = dc.argmin(axis=1)
            closer = dc[np.arange(len(points)), idx] < best
            radial = np.arctan2(points[:, 1] - c[idx, 1], points[:, 0] - c[idx, 0])
            angle = np.where(closer, radial + math.pi / 2, angle)
        return np.mod(angle, math.pi)


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """(N, S) distances from (N, 2) points to (S, 4) segments (x0, y0, x1, y1)."""
    a = segments[None, :, 0:2]
    ab = segments[None, :, 2:4] - a
    ap = points[:, None, :] - a
    denom = np.maximum((ab * ab).sum(axis=2), 1e-18)
    t = np.clip((ap * ab).sum(axis=2) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.hypot(points[:, None, 0] - closest[..., 0], points[:, None, 1] - closest[..., 1])


_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
_BOX_EDGES = [(i, j) for i in range(8) for j in range(i + 1, 8)
              if bin(i ^ j).count("1") == 1]


def _convex_ccw(points: np.ndarray) -> Optional[np.ndarray]:
    """Convex hull (counter-clockwise) of a few 2D points, None if degenerate."""
    pts = np.unique(np.round(points, 12), axis=0)
    if len(pts) < 3:
        return None
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) >= 3 else None


def slice_primitives(primitives: Sequence[Primitive], height: float) -> Footprint:
    """Cut boxes, cylinders and spheres by the plane z = ``height``.

    Boxes give convex polygons whatever their orientation; upright cylinders and
    spheres give circles; a tilted cylinder is approximated by the polygon through 32
    points of its cut.  Planes are the floor and give nothing.
    """
    polygons: List[np.ndarray] = []
    circles: List[Tuple[float, float, float]] = []
    for prim in primitives:
        pose = prim.pose
        if prim.kind == BOX:
            corners = (_BOX_CORNERS * (np.asarray(prim.size) / 2.0)) @ pose[:3, :3].T + pose[:3, 3]
            cut = []
            for i, j in _BOX_EDGES:
                zi, zj = corners[i, 2] - height, corners[j, 2] - height
                if zi == 0.0:
                    cut.append(corners[i, :2])
                if zi * zj < 0:
                    t = zi / (zi - zj)
                    cut.append(corners[i, :2] + t * (corners[j, :2] - corners[i, :2]))
            if len(cut) >= 3:
                hull = _convex_ccw(np.array(cut))
                if hull is not None:
                    polygons.append(hull)
        elif prim.kind == CYLINDER:
            radius, length = prim.size
            axis = pose[:3, 2]
            centre = pose[:3, 3]
            if abs(axis[2]) > 1.0 - 1e-9:
                if abs(height - centre[2]) <= length / 2.0:
                    circles.append((centre[0], centre[1], radius))
            elif abs(axis[2]) > 1e-9:
                # Points of the cylinder's surface where it meets the plane.
                u, v = pose[:3, 0], pose[:3, 1]
                ring = []
                for phi in np.linspace(0, 2 * math.pi, 32, endpoint=False):
                    radial = radius * (math.cos(phi) * u + math.sin(phi) * v)
                    t = (height - centre[2] - radial[2]) / axis[2]
                    if abs(t) <= length / 2.0:
                        ring.append((centre + radial + t * axis)[:2])
                if len(ring) >= 3:
                    hull = _convex_ccw(np.array(ring))
                    if hull is not None:
                        polygons.append(hull)
        elif prim.kind == SPHERE:
            radius = prim.size[0]
            dz = height - pose[2, 3]
            if abs(dz) < radius:
                circles.append((pose[0, 3], pose[1, 3], math.sqrt(radius * radius - dz * dz)))
    return Footprint(polygons, np.array(circles, dtype=float).reshape(-1, 3))
