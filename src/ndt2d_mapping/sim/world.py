"""World geometry shared by the simulator and the map scoring: primitives with poses,
and their cross-section at the laser's height as 2D polygons and circles."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

BOX, CYLINDER, SPHERE, PLANE = "box", "cylinder", "sphere", "plane"

# The budgets of a world (SDF or map image), so that any world accepted loads in seconds
# and under 1 GB: PyBullet keeps ~270 bytes a triangle of its static meshes and ~200 a
# vertex, the world's shapes ~0.9 kB each (measured peaks: 146,000 isolated map-image
# boxes 0.85 GB, 125,000 boxes sharing corners 0.69 GB, 100,000 isolated ones 0.6 GB).
MAX_STATIC_SHAPES = 100_000
MAX_WORLD_TRIANGLES = 1_200_000
# m: |x| and |y| of anything in a world (map origins and corners, spawn poses).  A building
# or a campus fits many times over; the window draws in float32, which keeps 1 cm here.
MAX_COORDINATE = 100_000.0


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

    def extent(self) -> Optional[Tuple[float, float, float, float, float]]:
        """(xmin, ymin, xmax, ymax, ztop) of the static geometry's bounding boxes (m), or
        None when it has none but planes."""
        return primitives_extent(self.static_primitives())


@dataclass
class Footprint:
    """2D cross-section of a world: polygons and circles (world frame, metres).

    ``polygons``: list of (K, 2) vertex arrays (convex, counter-clockwise);
    ``circles``: (M, 3) array of (x, y, radius).
    """

    polygons: List[np.ndarray]
    circles: np.ndarray

    def segments(self) -> np.ndarray:
        """(S, 4) polygon edges as (x0, y0, x1, y1) (each polygon's edges together)."""
        if not self.polygons:
            return np.zeros((0, 4))
        parts = []
        for _, polygons in _by_vertex_count(self.polygons):        # vectorised over polygons of one size
            stacked = np.stack(polygons)
            parts.append(np.concatenate([stacked, np.roll(stacked, -1, axis=1)], axis=2).reshape(-1, 4))
        return np.vstack(parts)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N,) True where each of (N, 2) points lies inside (or on) a polygon or a circle."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        inside = np.zeros(len(points), dtype=bool)
        for _, polygons in _by_vertex_count(self.polygons):       # convex, counter-clockwise
            stacked = np.stack(polygons)                           # (P, K, 2)
            edge = np.roll(stacked, -1, axis=1) - stacked
            for start in range(0, len(points), max(1, 4_000_000 // stacked.size)):
                p = points[start:start + max(1, 4_000_000 // stacked.size)]
                rel = p[:, None, None, :] - stacked[None]          # (N, P, K, 2)
                cross = edge[None, ..., 0] * rel[..., 1] - edge[None, ..., 1] * rel[..., 0]
                inside[start:start + len(p)] |= np.all(cross >= 0.0, axis=2).any(axis=1)
        if len(self.circles):
            c = self.circles
            inside |= (np.hypot(points[:, None, 0] - c[None, :, 0], points[:, None, 1] - c[None, :, 1])
                       <= c[None, :, 2]).any(axis=1)
        return inside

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


def _by_vertex_count(polygons: Sequence[np.ndarray]) -> List[Tuple[int, List[np.ndarray]]]:
    """The polygons grouped by their number of vertices (in order within each group)."""
    groups: dict = {}
    for poly in polygons:
        groups.setdefault(len(poly), []).append(poly)
    return list(groups.items())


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


def half_extents(primitives: Sequence[Primitive]) -> Tuple[np.ndarray, np.ndarray]:
    """Centres (N, 3) and half extents (N, 3) of the world-frame bounding boxes of
    non-plane ``primitives`` (in their order; m)."""
    solid = [p for p in primitives if p.kind != PLANE]
    if not solid:
        return np.zeros((0, 3)), np.zeros((0, 3))
    poses = np.stack([p.pose for p in solid])
    local = np.array([p.size if p.kind == BOX else (2 * p.size[0], 2 * p.size[0], p.size[1]) if p.kind == CYLINDER
                      else (2 * p.size[0],) * 3 for p in solid], dtype=float) / 2.0
    half = np.einsum("nij,nj->ni", np.abs(poses[:, :3, :3]), local)
    spheres = np.array([p.kind == SPHERE for p in solid])
    half[spheres] = local[spheres]          # a sphere's box does not turn with it
    return poses[:, :3, 3], half


def primitives_extent(primitives: Sequence[Primitive]) -> Optional[Tuple[float, float, float, float, float]]:
    """(xmin, ymin, xmax, ymax, ztop) of the bounding boxes of non-plane ``primitives``
    (m), None if there are none."""
    centres, half = half_extents(primitives)
    if not len(centres):
        return None
    low, high = (centres - half).min(axis=0), (centres + half).max(axis=0)
    return float(low[0]), float(low[1]), float(high[0]), float(high[1]), float(high[2])


def _upright_box_cuts(boxes: Sequence[Primitive], height: float) -> List[Optional[np.ndarray]]:
    """The cuts of boxes whose local z axis is vertical, all at once: for each a (4, 2)
    counter-clockwise rectangle starting at its lowest x (then y) corner, as
    :func:`_convex_ccw` gives it, or None where the plane misses the box."""
    poses = np.stack([b.pose for b in boxes])
    sizes = np.array([b.size for b in boxes], dtype=float)
    hit = np.abs(height - poses[:, 2, 3]) <= sizes[:, 2] / 2.0
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)[None] * (sizes[:, None, :2] / 2.0)
    xy = np.einsum("nij,nkj->nki", poses[:, :2, :2], corners) + poses[:, None, :2, 3]
    flipped = np.linalg.det(poses[:, :2, :2]) < 0       # upside down: the corners run clockwise
    xy[flipped] = xy[flipped, ::-1]
    rounded = np.round(xy, 12)
    first = np.lexsort((rounded[..., 1], rounded[..., 0]), axis=-1)[:, 0]
    order = (first[:, None] + np.arange(4)[None]) % 4
    xy = np.take_along_axis(rounded, order[..., None], axis=1)
    return [xy[i] if hit[i] else None for i in range(len(boxes))]


def _is_upright(prim: Primitive) -> bool:
    return prim.kind == BOX and abs(abs(prim.pose[2, 2]) - 1.0) < 1e-12


def slice_primitives(primitives: Sequence[Primitive], height: float) -> Footprint:
    """Cut boxes, cylinders and spheres by the plane z = ``height``.

    Boxes give convex polygons whatever their orientation; upright cylinders and
    spheres give circles; a tilted cylinder is approximated by the polygon through 32
    points of its cut.  Planes are the floor and give nothing.  Upright boxes (all the
    walls of a map image) are cut together, vectorised.
    """
    polygons: List[np.ndarray] = []
    circles: List[Tuple[float, float, float]] = []
    upright = [p for p in primitives if _is_upright(p)]
    upright_cuts = iter(_upright_box_cuts(upright, height) if upright else [])
    for prim in primitives:
        pose = prim.pose
        if _is_upright(prim):
            cut = next(upright_cuts)
            if cut is not None:
                polygons.append(cut)
        elif prim.kind == BOX:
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
