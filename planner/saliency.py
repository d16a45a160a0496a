"""Saliency on a landmark's surface (paper §4.1 "Salient features", Fig. 4).

The surface of every structure of the landmark (walls and flat roofs of the extruded footprints)
is sampled on a regular grid; each sample carries its outward normal and the area it stands for.
Salient features get saliency 1 and the rest decays as a Gaussian of the distance to the nearest
feature. The features are

- silhouette edges: the footprint outline at the roof and at the base of each structure;
- sharp vertical edges: footprint corners whose edges turn by more than ``SHARP_TURN_DEG``;
- the skeletal region of each roof: the roof polygon eroded by ``SKELETON_EROSION`` times its
  inradius (the paper erodes instead of taking the noise-prone medial axis).

Surfaces and features buried inside another structure of the same landmark (a tower's walls
inside its podium, the podium roof under the tower) are dropped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from planner.scene import Scene, Structure

SAMPLES_PER_LANDMARK = 900  # target count; the render cost grows linearly with it
SHARP_TURN_DEG = 30.0  # a tessellated curve turns less per vertex; a building corner more
SKELETON_EROSION = 0.75  # fraction of the roof's inradius eroded away to leave its medial region
SIGMA_FRACTION = 0.08  # Gaussian decay width, as a fraction of the landmark's size
_BURIED_EPS_M = 0.05  # probe offset along the normal when testing whether a sample is buried


@dataclass(frozen=True)
class Surface:
    """Surface samples: positions (S,3), outward unit normals (S,3), represented area (S,) in m²."""

    points: np.ndarray
    normals: np.ndarray
    area_m2: np.ndarray


@dataclass(frozen=True)
class SalientSurface(Surface):
    """Surface samples with their saliency in [0, 1] (S,), as rendered by the view quality."""

    saliency: np.ndarray
    spacing_m: float
    sigma_m: float


def polygons(geom) -> list[Polygon]:
    """The polygons of a footprint (a Polygon, or the parts of a repaired MultiPolygon)."""
    return [g for g in shapely.get_parts(geom) if isinstance(g, Polygon) and not g.is_empty]


def landmark_structures(scene: Scene, landmark: str) -> tuple[Structure, ...]:
    """The structures that make up ``landmark`` (RequestError when it is unknown)."""
    return tuple(scene.structures[i] for i in scene.landmark(landmark).members)


def landmark_size_m(structures: Sequence[Structure]) -> tuple[float, float]:
    """(footprint diameter, height of the top above ground) of a group of structures."""
    union = shapely.union_all([s.footprint for s in structures])
    return 2.0 * float(shapely.minimum_bounding_radius(union)), max(s.height_m for s in structures)


def landmark_saliency(scene: Scene, landmark: str, *, samples: int = SAMPLES_PER_LANDMARK) -> SalientSurface:
    """Surface samples of ``landmark`` with saliency 1 on its features and Gaussian decay elsewhere."""
    structures = landmark_structures(scene, landmark)
    total_area = sum(_surface_area(s) for s in structures)
    spacing = math.sqrt(total_area / samples)
    anchor = _anchor_xy(structures)
    surface = sample_surface(structures, spacing, anchor)
    diameter, height = landmark_size_m(structures)
    sigma = max(SIGMA_FRACTION * max(diameter, height), spacing)
    dist = _feature_distance(surface.points, structures)
    saliency = np.exp(-0.5 * (dist / sigma) ** 2)
    return SalientSurface(surface.points, surface.normals, surface.area_m2, saliency, spacing, sigma)


def sample_surface(structures: Sequence[Structure], spacing_m: float, anchor_xy: np.ndarray) -> Surface:
    """Walls and roofs of ``structures`` sampled every ``spacing_m``, buried samples dropped.

    Roof grids are aligned on ``anchor_xy`` so that a symmetric landmark is sampled symmetrically.
    """
    parts = [(i, *part) for i, s in enumerate(structures)
             for part in (_walls(s, spacing_m), _roof(s, spacing_m, anchor_xy)) if len(part[0])]
    owner = np.concatenate([np.full(len(p[1]), p[0]) for p in parts])
    pts, nrm, area = (np.concatenate([p[k] for p in parts]) for k in (1, 2, 3))
    keep = ~_buried(pts + _BURIED_EPS_M * nrm, owner, structures)
    return Surface(pts[keep], nrm[keep], area[keep])


def _anchor_xy(structures: Sequence[Structure]) -> np.ndarray:
    union = shapely.union_all([s.footprint for s in structures])
    c = union.centroid
    return np.array([c.x, c.y])


def _surface_area(s: Structure) -> float:
    rise = max(s.height_m - s.base_m, 0.0)
    return s.footprint.area + rise * s.footprint.length


def _rings(poly: Polygon) -> list[np.ndarray]:
    """Rings of a polygon as (n+1,2) closed coordinate arrays, exterior CCW and holes CW."""
    poly = shapely.orient_polygons(poly)
    return [np.asarray(r.coords)[:, :2] for r in (poly.exterior, *poly.interiors)]


def _walls(s: Structure, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wall samples on a grid of about ``spacing`` along each footprint edge and up its height."""
    rise = s.height_m - s.base_m
    if rise <= 0:
        return np.empty((0, 3)), np.empty((0, 3)), np.empty(0)
    a = np.concatenate([r[:-1] for p in polygons(s.footprint) for r in _rings(p)])
    b = np.concatenate([r[1:] for p in polygons(s.footprint) for r in _rings(p)])
    length = np.linalg.norm(b - a, axis=1)
    a, b, length = a[length > 1e-9], b[length > 1e-9], length[length > 1e-9]
    nu = np.maximum(1, np.ceil(length / spacing)).astype(int)
    nz = max(1, math.ceil(rise / spacing))
    edge = np.repeat(np.arange(len(a)), nu)
    first = np.repeat(np.cumsum(nu) - nu, nu)
    t = (np.arange(len(edge)) - first + 0.5) / nu[edge]
    xy = a[edge] + t[:, None] * (b[edge] - a[edge])
    z = s.base_m + (np.arange(nz) + 0.5) * rise / nz
    pts = np.column_stack([np.repeat(xy, nz, axis=0), np.tile(z, len(xy))])
    d = (b - a) / length[:, None]
    normal = np.column_stack([d[:, 1], -d[:, 0], np.zeros(len(d))])  # right of a CCW exterior
    area = length / nu * rise / nz
    return pts, np.repeat(normal[edge], nz, axis=0), np.repeat(area[edge], nz)


def _roof(s: Structure, spacing: float, anchor: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roof samples on a grid aligned with ``anchor``; each polygon's area shared among its samples."""
    out = []
    for poly in polygons(s.footprint):
        x0, y0, x1, y1 = poly.bounds
        gx = anchor[0] + spacing * (np.arange(math.floor((x0 - anchor[0]) / spacing),
                                              math.ceil((x1 - anchor[0]) / spacing)) + 0.5)
        gy = anchor[1] + spacing * (np.arange(math.floor((y0 - anchor[1]) / spacing),
                                              math.ceil((y1 - anchor[1]) / spacing)) + 0.5)
        xx, yy = (g.ravel() for g in np.meshgrid(gx, gy))
        inside = shapely.contains_xy(poly, xx, yy)
        xy = np.column_stack([xx[inside], yy[inside]])
        if len(xy) == 0:
            rp = poly.representative_point()
            xy = np.array([[rp.x, rp.y]])
        out.append((xy, np.full(len(xy), poly.area / len(xy))))
    xy = np.concatenate([o[0] for o in out])
    area = np.concatenate([o[1] for o in out])
    pts = np.column_stack([xy, np.full(len(xy), s.height_m)])
    return pts, np.tile([0.0, 0.0, 1.0], (len(xy), 1)), area


def _buried(points: np.ndarray, owner: np.ndarray, structures: Sequence[Structure]) -> np.ndarray:
    """True where a point lies in the prism of a structure other than its owner (N,)."""
    out = np.zeros(len(points), dtype=bool)
    for i, s in enumerate(structures):
        zin = (owner != i) & (points[:, 2] >= s.base_m) & (points[:, 2] <= s.height_m)
        out |= zin & shapely.contains_xy(s.footprint, points[:, 0], points[:, 1])
    return out


def _edges(structures: Sequence[Structure]) -> np.ndarray:
    """Silhouette and sharp vertical edges (E,2,3) of all structures, buried ones dropped."""
    per = [_structure_edges(s) for s in structures]
    segs = np.concatenate(per)
    owner = np.repeat(np.arange(len(per)), [len(e) for e in per])
    return segs[~_buried(segs.mean(axis=1), owner, structures)]


def _structure_edges(s: Structure) -> np.ndarray:
    """Footprint outline at base and roof, and vertical edges at sharp corners, as (E,2,3)."""
    def lift(xy: np.ndarray, z: float) -> np.ndarray:
        return np.column_stack([xy, np.full(len(xy), z)])

    segs = []
    for poly in polygons(s.footprint):
        for ring in _rings(poly):
            segs += [np.stack([lift(ring[:-1], z), lift(ring[1:], z)], axis=1) for z in (s.base_m, s.height_m)]
            corners = ring[:-1][_sharp(ring)]
            segs.append(np.stack([lift(corners, s.base_m), lift(corners, s.height_m)], axis=1))
    return np.concatenate(segs) if segs else np.empty((0, 2, 3))


def _sharp(ring: np.ndarray) -> np.ndarray:
    """True at the vertices of a closed ring where the outline turns by more than SHARP_TURN_DEG."""
    incoming = ring[:-1] - np.roll(ring[:-1], 1, axis=0)
    outgoing = np.roll(ring[:-1], -1, axis=0) - ring[:-1]
    cross = incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]
    dot = np.einsum("ij,ij->i", incoming, outgoing)
    return np.abs(np.degrees(np.arctan2(cross, dot))) > SHARP_TURN_DEG


def _skeleton(s: Structure):
    """The roof's skeletal region: its polygons eroded by SKELETON_EROSION x their inradius."""
    parts = []
    for poly in polygons(s.footprint):
        circle = shapely.maximum_inscribed_circle(poly)
        eroded = poly.buffer(-SKELETON_EROSION * circle.length)
        parts.append(eroded if not eroded.is_empty else shapely.get_point(circle, 0))
    return shapely.union_all(parts)


def _feature_distance(points: np.ndarray, structures: Sequence[Structure]) -> np.ndarray:
    """Distance (S,) from each sample to the nearest salient edge or roof skeletal region."""
    dist = _segment_distance(points, _edges(structures))
    for s in structures:
        flat = shapely.distance(_skeleton(s), shapely.points(points[:, :2]))
        dist = np.minimum(dist, np.hypot(flat, points[:, 2] - s.height_m))
    return dist


def _segment_distance(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """Distance (S,) from each point to the nearest of the segments (E,2,3)."""
    if len(segs) == 0:
        return np.full(len(points), np.inf)
    a, ab = segs[:, 0], segs[:, 1] - segs[:, 0]
    ap = points[:, None, :] - a[None]
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    t = np.clip(np.einsum("sej,ej->se", ap, ab) / denom, 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab[None], axis=2).min(axis=1)
