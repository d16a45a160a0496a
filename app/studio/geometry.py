"""Geometry the studio draws and picks: building meshes, camera rotations, and click picking.

Rotations follow viser: camera frames use the OpenCV convention (+x right, +y down, +z forward);
the gizmo of a view uses a body frame (+x forward, +y left, +z up) so that its rings turn the
view about the vertical (heading) and its own left axis (tilt). Poses are DESIGN §2 poses.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
import trimesh
import viser.transforms as tf
from shapely.geometry import LineString, Polygon
from shapely.geometry.polygon import orient
from shapely.strtree import STRtree

from planner.scene import CameraSpec, Pose, Structure, Surface

TILT_RANGE_DEG = (-90.0, 0.0)


def polygons(geom) -> list[Polygon]:
    """The polygons of a Polygon or MultiPolygon footprint."""
    if isinstance(geom, Polygon):
        return [geom]
    return [g for g in getattr(geom, "geoms", ()) if isinstance(g, Polygon)]


Mesh = tuple[np.ndarray, np.ndarray, np.ndarray]  # vertices (V,3), faces (F,3), vertex normals (V,3)
DRAWN_TOLERANCE_M = 0.25  # footprints are drawn simplified by this much: the eye cannot tell at city
# scale, but software WebGL pays for every wall (London: 94k -> 50k triangles with the floors gone)


def _empty() -> Mesh:
    return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3))


def _sheet(poly: Polygon, z: float) -> Mesh:
    """A polygon (holes kept) triangulated at height ``z``, every triangle facing up."""
    xy, tris = trimesh.creation.triangulate_polygon(poly)
    (ux, uy), (vx, vy) = (xy[tris[:, 1]] - xy[tris[:, 0]]).T, (xy[tris[:, 2]] - xy[tris[:, 0]]).T
    down = ux * vy - uy * vx < 0  # clockwise triangles would face the ground
    tris[down] = tris[down][:, ::-1]
    normals = np.tile([0.0, 0.0, 1.0], (len(xy), 1))
    return np.column_stack([xy, np.full(len(xy), z)]), tris, normals


def _walls(poly: Polygon, base: float, top: float) -> Mesh:
    """One outward-facing quad per footprint edge (outer ring and holes), with its own vertices."""
    verts, faces, normals = [], [], []
    for ring in [poly.exterior, *poly.interiors]:  # oriented: outer ring anticlockwise, holes clockwise
        xy = np.asarray(ring.coords)[:, :2]
        a, b = xy[:-1], xy[1:]
        d = b - a
        length = np.hypot(d[:, 0], d[:, 1])
        keep = length > 1e-9
        a, b, d, length = a[keep], b[keep], d[keep], length[keep]
        n = len(a)
        quad = np.stack([np.column_stack([a, np.full(n, base)]), np.column_stack([b, np.full(n, base)]),
                         np.column_stack([b, np.full(n, top)]), np.column_stack([a, np.full(n, top)])], axis=1)
        out = np.column_stack([d[:, 1] / length, -d[:, 0] / length, np.zeros(n)])  # right of the edge
        first = sum(len(v) for v in verts) + 4 * np.arange(n)[:, None]
        verts.append(quad.reshape(-1, 3))
        faces.append(np.vstack([first + [0, 1, 2], first + [0, 2, 3]]))
        normals.append(np.repeat(out, 4, axis=0))
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(normals)


def structure_mesh(s: Structure) -> Mesh:
    """Walls and roof of a structure's footprint extruded from base to height.

    Every flat face has vertices of its own, so one colour per vertex shades it flat; there is
    no floor, which stands on the ground where nobody sees it."""
    parts = []
    top = s.base_m + max(s.height_m - s.base_m, 0.1)
    for poly in polygons(s.footprint):
        if poly.is_empty or poly.area <= 0:
            continue
        drawn = poly.simplify(DRAWN_TOLERANCE_M, preserve_topology=True)
        drawn = orient(drawn if isinstance(drawn, Polygon) and drawn.area > 0 else poly, 1.0)
        parts += [_walls(drawn, s.base_m, top), _sheet(drawn, top)]
    return merge_meshes(parts) if parts else _empty()


# Height of each kind of context sheet above the ground (m): overlapping sheets never flicker.
SURFACE_Z = {Surface.UNKNOWN: 0.02, Surface.WATER: 0.04, Surface.GREEN: 0.06, Surface.PAVED: 0.08}


def flat_mesh(s: Structure) -> Mesh:
    """A context area (water, park, pier) as a flat sheet on the ground, facing up.

    On terrain the sheet lies at the highest ground under it (a context area's ``height_m``), the
    level a lake or a quay has."""
    parts = [_sheet(poly, s.height_m + SURFACE_Z[s.surface])
             for poly in polygons(s.footprint) if not poly.is_empty and poly.area > 0]
    return merge_meshes(parts) if parts else _empty()


def merge_meshes(meshes: list[Mesh]) -> Mesh:
    """One mesh from many, for a single batched scene node."""
    meshes = [m for m in meshes if len(m[1])]
    if not meshes:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32), np.zeros((0, 3), np.float32)
    offsets = np.cumsum([0] + [len(v) for v, _, _ in meshes[:-1]])
    verts = np.concatenate([v for v, _, _ in meshes]).astype(np.float32)
    faces = np.concatenate([f + o for (_, f, _), o in zip(meshes, offsets)]).astype(np.uint32)
    normals = np.concatenate([n for _, _, n in meshes]).astype(np.float32)
    return verts, faces, normals


class Picker:
    """Finds the structure a click ray hits first, by intersecting the ray with footprint prisms.

    The browser only says that the batched building mesh was clicked; which building it was is
    the nearest prism the world ray enters (walls or roof).
    """

    def __init__(self, structures: tuple[Structure, ...], candidates: list[int]):
        self.structures = structures
        self.indices = np.asarray(candidates, dtype=np.int64)
        self.tree = STRtree([structures[i].footprint for i in candidates])
        xmin, ymin, xmax, ymax = (shapely.total_bounds([structures[i].footprint for i in candidates])
                                  if candidates else (0.0, 0.0, 0.0, 0.0))
        self.reach_m = 4.0 * math.hypot(xmax - xmin, ymax - ymin) + 1e4

    def pick(self, origin: np.ndarray, direction: np.ndarray) -> int | None:
        """Index (into the scene's structures) of the first structure hit by the ray, or None."""
        o = np.asarray(origin, dtype=float)
        d = np.asarray(direction, dtype=float)
        d = d / np.linalg.norm(d)
        flat = float(np.hypot(d[0], d[1]))
        if flat < 1e-9:
            hits = self.tree.query(shapely.points(o[0], o[1]), predicate="intersects")
            spans = {int(k): [(0.0, math.inf)] for k in hits}
        else:
            end = o[:2] + d[:2] / flat * self.reach_m
            line = LineString([o[:2], end])
            spans = {int(k): self._spans(line, o, d, k) for k in self.tree.query(line, predicate="intersects")}
        best: tuple[float, int] | None = None
        for k, pieces in spans.items():
            s = self.structures[self.indices[k]]
            for t0, t1 in pieces:
                t = _prism_entry(o[2], d[2], t0, t1, s.base_m, s.height_m)
                if t is not None and (best is None or t < best[0]):
                    best = (t, int(self.indices[k]))
        return None if best is None else best[1]

    def _spans(self, line: LineString, o: np.ndarray, d: np.ndarray, k: int) -> list[tuple[float, float]]:
        """Ray parameter intervals over which the ray's ground track is inside footprint k."""
        inside = self.structures[self.indices[k]].footprint.intersection(line)
        pieces = [g for g in getattr(inside, "geoms", [inside]) if not g.is_empty]
        flat2 = d[0] ** 2 + d[1] ** 2
        out = []
        for g in pieces:
            xy = shapely.get_coordinates(g)
            t = ((xy - o[:2]) @ d[:2]) / flat2
            out.append((float(t.min()), float(t.max())))
        return out


def _prism_entry(oz: float, dz: float, t0: float, t1: float, base: float, top: float) -> float | None:
    """Smallest ray parameter in [t0, t1] at which the ray's height is within [base, top]."""
    lo, hi = t0, t1
    if abs(dz) > 1e-12:
        ta, tb = sorted(((base - oz) / dz, (top - oz) / dz))
        lo, hi = max(lo, ta), min(hi, tb)
    elif not base <= oz <= top:
        return None
    return lo if lo <= hi and hi >= 0 else None


def forward(heading_deg: float, tilt_deg: float) -> np.ndarray:
    """Unit viewing direction of a compass heading and gimbal tilt (DESIGN §2)."""
    h, t = math.radians(heading_deg), math.radians(tilt_deg)
    return np.array([math.sin(h) * math.cos(t), math.cos(h) * math.cos(t), math.sin(t)])


def _body_matrix(heading_deg: float, tilt_deg: float) -> np.ndarray:
    """Columns forward, left, up of a roll-free camera body."""
    f = forward(heading_deg, tilt_deg)
    h = math.radians(heading_deg)
    left = np.array([-math.cos(h), math.sin(h), 0.0])
    return np.stack([f, left, np.cross(f, left)], axis=1)


def body_wxyz(heading_deg: float, tilt_deg: float) -> np.ndarray:
    """Gizmo orientation of a view: body frame x forward, y left, z up."""
    return tf.SO3.from_matrix(_body_matrix(heading_deg, tilt_deg)).wxyz


def camera_wxyz(heading_deg: float, tilt_deg: float) -> np.ndarray:
    """OpenCV camera orientation (x right, y down, z forward) of a heading and tilt."""
    f, left, up = _body_matrix(heading_deg, tilt_deg).T
    return tf.SO3.from_matrix(np.stack([-left, -up, f], axis=1)).wxyz


# Constant rotation taking a view's body frame to its OpenCV camera frame (frustum under gizmo).
BODY_TO_CAMERA_WXYZ = tf.SO3.from_matrix(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])).wxyz


def heading_tilt(direction: np.ndarray) -> tuple[float, float]:
    """Compass heading and tilt of a viewing direction, tilt clamped to the gimbal range."""
    x, y, z = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    tilt = min(max(math.degrees(math.asin(max(-1.0, min(1.0, z)))), TILT_RANGE_DEG[0]), TILT_RANGE_DEG[1])
    heading = math.degrees(math.atan2(x, y)) if math.hypot(x, y) > 1e-9 else 0.0
    return heading, tilt


def pose_from_body(position: np.ndarray, wxyz: np.ndarray) -> Pose:
    """The pose a dragged gizmo describes (roll dropped, tilt clamped)."""
    heading, tilt = heading_tilt(tf.SO3(np.asarray(wxyz)).as_matrix()[:, 0])
    return Pose(tuple(np.asarray(position, dtype=float)), heading, tilt)


def pose_from_camera(position: np.ndarray, wxyz: np.ndarray) -> Pose:
    """The pose of a browser camera (OpenCV frame), roll dropped and tilt clamped."""
    heading, tilt = heading_tilt(tf.SO3(np.asarray(wxyz)).as_matrix()[:, 2])
    return Pose(tuple(np.asarray(position, dtype=float)), heading, tilt)


def vertical_fov_rad(camera: CameraSpec) -> float:
    """Vertical field of view of the drone camera from its diagonal field and aspect."""
    diag = math.hypot(camera.aspect, 1.0)
    return 2.0 * math.atan(math.tan(math.radians(camera.fov_diag_deg) / 2.0) / diag)
