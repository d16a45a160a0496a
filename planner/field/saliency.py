"""Saliency on a landmark's surface (paper §4.1 "Salient features", Fig. 4).

The surface of every structure of the landmark (walls and flat roofs of the extruded footprints)
is sampled about every ``spacing`` metres, a spacing chosen to give ``SAMPLES_PER_LANDMARK``
samples; each carries its outward normal and the area it stands for.
Salient features get saliency 1 and the rest decays as a Gaussian of the distance to the nearest
feature. The features are

- silhouette edges: the footprint outline at the roof and at the base of each structure;
- sharp vertical edges: footprint corners whose edges turn by more than ``SHARP_TURN_DEG``;
- the skeletal region of each roof: the roof polygon eroded by ``SKELETON_EROSION`` times its
  inradius (the paper erodes instead of taking the noise-prone medial axis).

Surfaces buried inside another structure (a tower's walls inside its podium, the podium roof
under the tower, a party wall against the neighbour it touches, a roof under a hall that the
map draws as a separate building) are dropped: nobody can see them, so neither the field nor
the shot metrics may ask for them. Features are taken from the landmark's own structures.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon
from shapely.strtree import STRtree

from planner.scene import Scene, Structure

SAMPLES_PER_LANDMARK = 500  # target count; the render cost grows linearly with it
SHARP_TURN_DEG = 30.0  # a tessellated curve turns less per vertex; a building corner more
SKELETON_EROSION = 0.75  # fraction of the roof's inradius eroded away to leave its medial region
SIGMA_FRACTION = 0.08  # Gaussian decay width, as a fraction of the landmark's size
_SPACING_TRIES = 6  # sampling passes to reach the target count
_BURIED_EPS_M = 0.05  # probe offset along the normal when testing whether a sample is buried
_TOUCH_M = 0.5  # a neighbour this close to the footprint may bury part of the landmark's surface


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
    corners = shapely.multipoints(shapely.get_coordinates([s.footprint for s in structures]))
    return 2.0 * float(shapely.minimum_bounding_radius(corners)), max(s.height_m for s in structures)


def landmark_centre(structures: Sequence[Structure]) -> np.ndarray:
    """The landmark centre C_m (3,): the one point that field, key views, moves and transitions aim at.

    The paper's "geometric centroid" of the landmark. In plan it is the area centroid of the
    union of the footprints (the origin of the view cells, Fig. 6); in height it is the middle of
    the landmark's vertical extent, from its lowest base to its highest top, not the volume's
    centroid, so that a camera aimed at C_m frames the whole landmark: a dome over a low nave
    (St Paul's: volume centroid at 22 m, top at 111 m) is then not cut at the top of the frame.
    """
    union = shapely.union_all([s.footprint for s in structures])
    c = union.centroid
    low, high = min(s.base_m for s in structures), max(s.height_m for s in structures)
    return np.array([c.x, c.y, (low + high) / 2.0])


def landmark_saliency(scene: Scene, landmark: str, *, samples: int = SAMPLES_PER_LANDMARK) -> SalientSurface:
    """Surface samples of ``landmark`` with saliency 1 on its features and Gaussian decay elsewhere."""
    structures = landmark_structures(scene, landmark)
    prisms = _Prisms(structures)
    surface, spacing = _sample_about(prisms, samples, _neighbours(scene, landmark))
    diameter, height = landmark_size_m(structures)
    sigma = max(SIGMA_FRACTION * max(diameter, height), spacing)
    dist, _ = cKDTree(_feature_points(prisms, spacing / 3.0)).query(surface.points)
    saliency = np.exp(-0.5 * (dist / sigma) ** 2)
    return SalientSurface(surface.points, surface.normals, surface.area_m2, saliency, spacing, sigma)


def landmark_surface(scene: Scene, landmark: str, *, samples: int = SAMPLES_PER_LANDMARK) -> Surface:
    """The surface samples of :func:`landmark_saliency`, without the saliency: what the shot
    metrics cast rays to (the features cost as much again to find on a landmark of many parts)."""
    prisms = _Prisms(landmark_structures(scene, landmark))
    return _sample_about(prisms, samples, _neighbours(scene, landmark))[0]


class _Prisms:
    """The footprint polygons of a group of structures as flat arrays, with a spatial index."""

    def __init__(self, structures: Sequence[Structure]):
        parts = [(p, s.base_m, s.height_m, i) for i, s in enumerate(structures) for p in polygons(s.footprint)]
        self.polys = np.array([p[0] for p in parts], dtype=object)
        self.base = np.array([p[1] for p in parts], dtype=float)
        self.top = np.array([p[2] for p in parts], dtype=float)
        self.owner = np.array([p[3] for p in parts], dtype=int)
        self.rings = [[(r, _sharp(r)) for r in _rings(p)] for p in self.polys]  # with sharp corners
        self.tree = STRtree(self.polys)
        shapely.prepare(self.polys)
        union = shapely.union_all(self.polys)
        self.anchor = np.array(union.centroid.coords[0])  # roof grids align here: symmetric sampling
        self.area = float(sum(p.area + p.length * max(t - b, 0.0)
                              for p, b, t in zip(self.polys, self.base, self.top)))

    @cached_property
    def sides(self) -> _Sides:
        """The outline of the walls, for :func:`_wall_samples` (not needed of neighbours)."""
        return _Sides.of(self)

    def within(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(point, polygon) index pairs with the point strictly inside the polygon."""
        pi, qi = self.tree.query(shapely.points(xy))  # bounding boxes, then exact on prepared polygons
        inside = shapely.contains_xy(self.polys[qi], xy[pi, 0], xy[pi, 1])
        return pi[inside], qi[inside]

    def buried(self, points: np.ndarray, owner: np.ndarray) -> np.ndarray:
        """True where a point lies in the prism of a structure other than its owner (N,)."""
        pi, qi = self.within(points[:, :2])
        z = points[pi, 2]
        hit = (self.owner[qi] != owner[pi]) & (z >= self.base[qi]) & (z <= self.top[qi])
        out = np.zeros(len(points), dtype=bool)
        out[pi[hit]] = True
        return out


def _neighbours(scene: Scene, landmark: str) -> _Prisms | None:
    """The other structures that touch or overlap the landmark's footprint (None if none does)."""
    members = set(scene.landmark(landmark).members)
    union = shapely.union_all([scene.structures[i].footprint for i in members]).buffer(_TOUCH_M)
    touching = np.nonzero(shapely.intersects(union, [s.footprint for s in scene.structures]))[0]
    others = [scene.structures[i] for i in touching if i not in members]
    return _Prisms(others) if others else None


def _sample_about(prisms: _Prisms, samples: int, neighbours: _Prisms | None = None) -> tuple[Surface, float]:
    """Samples at the spacing that gives about ``samples`` of them once buried ones are dropped.

    The count falls slower than 1 / spacing^2 where many small parts each keep a sample per side
    (St Paul's, 107 parts: 1216, 891, 862, then 465 samples), so the spacing is refined until the
    count is within 20 % of the target, at most _SPACING_TRIES times; the spacing returned is the
    one the samples were taken at.
    """
    spacing = math.sqrt(prisms.area / samples)
    for _ in range(_SPACING_TRIES):
        surface = _sample(prisms, spacing, neighbours)
        ratio = len(surface.points) / samples
        if 0.8 <= ratio <= 1.25:
            break
        spacing *= math.sqrt(ratio)
    else:
        spacing /= math.sqrt(ratio)  # the last try's, which the samples were taken at
    return surface, spacing


def _sample(prisms: _Prisms, spacing: float, neighbours: _Prisms | None = None) -> Surface:
    """Walls and roofs sampled about every ``spacing``, samples buried in other prisms (the
    landmark's own or its ``neighbours``) dropped."""
    wall_pts, wall_nrm, wall_area, wall_owner = _wall_samples(prisms, spacing)
    roof_pts, roof_area, roof_owner = _roofs(prisms, spacing)
    pts = np.concatenate([wall_pts, roof_pts])
    nrm = np.concatenate([wall_nrm, np.tile([0.0, 0.0, 1.0], (len(roof_pts), 1))])
    area = np.concatenate([wall_area, roof_area])
    owner = np.concatenate([wall_owner, roof_owner])
    probe = pts + _BURIED_EPS_M * nrm
    keep = ~prisms.buried(probe, owner)
    if neighbours is not None:
        keep &= ~neighbours.buried(probe, np.full(len(pts), -1))
    return Surface(pts[keep], nrm[keep], area[keep])


def _rings(poly: Polygon) -> list[np.ndarray]:
    """Rings as closed (n+1,2) arrays without repeated points, exterior CCW and holes CW."""
    poly = shapely.orient_polygons(poly)
    out = []
    for ring in (poly.exterior, *poly.interiors):
        xy = np.asarray(ring.coords)[:-1, :2]
        xy = xy[np.linalg.norm(xy - np.roll(xy, 1, axis=0), axis=1) > 1e-9]
        if len(xy) >= 3:
            out.append(np.vstack([xy, xy[:1]]))
    return out


@dataclass(frozen=True)
class _Sides:
    """The rings of a group's walled prisms (rising, with rings) as flat arrays: what sampling them
    needs that does not depend on the spacing, prepared once for the spacing passes.

    Each ring's edges start at a sharp corner (any vertex when none is); a side runs from one
    sharp corner to the next. Edges (E), sides (D) and rings (R) are numbered ring by ring.
    """

    a: np.ndarray  # (E,2) edge starts
    b: np.ndarray  # (E,2) edge ends
    length: np.ndarray  # (E,)
    end: np.ndarray  # (E,) arc length along its ring at the edge's end
    normal: np.ndarray  # (E,2) outward
    edge_ring: np.ndarray  # (E,)
    side_start: np.ndarray  # (D,) arc length along its ring where the side starts
    side_len: np.ndarray  # (D,)
    side_ring: np.ndarray  # (D,)
    ring_start: np.ndarray  # (R,) first edge
    ring_edges: np.ndarray  # (R,) edge count
    ring_prism: np.ndarray  # (R,) index into the group's prisms

    @classmethod
    def of(cls, prisms: _Prisms) -> _Sides:
        parts: dict[str, list[np.ndarray]] = {k: [] for k in ("a", "b", "length", "end", "normal", "side_start",
                                                               "side_len", "ring_prism")}
        for k, rings in enumerate(prisms.rings):
            if prisms.top[k] - prisms.base[k] <= 0:
                continue
            for ring, sharp in rings:
                shift = int(np.argmax(sharp)) if sharp.any() else 0
                a = np.roll(ring[:-1], -shift, axis=0)
                b = np.roll(ring[1:], -shift, axis=0)
                sharp = np.roll(sharp, -shift)
                sharp[0] = True
                length = np.linalg.norm(b - a, axis=1)
                end = np.cumsum(length)
                d = (b - a) / length[:, None]
                found = dict(a=a, b=b, length=length, end=end,
                             normal=np.column_stack([d[:, 1], -d[:, 0]]),  # right of a CCW exterior / CW hole
                             side_start=(end - length)[sharp], side_len=np.bincount(np.cumsum(sharp) - 1, length),
                             ring_prism=np.array([k]))
                for key, value in found.items():
                    parts[key].append(value)
        if not parts["a"]:
            empty = np.empty(0)
            return cls(np.empty((0, 2)), np.empty((0, 2)), empty, empty, np.empty((0, 2)), np.empty(0, int), empty,
                       empty, np.empty(0, int), np.empty(0, int), np.empty(0, int), np.empty(0, int))
        ring_edges = np.array([len(a) for a in parts["a"]])
        ring_sides = np.array([len(d) for d in parts["side_len"]])
        rings = np.arange(len(ring_edges))
        flat = {key: np.concatenate(value) for key, value in parts.items()}
        return cls(flat["a"], flat["b"], flat["length"], flat["end"], flat["normal"], np.repeat(rings, ring_edges),
                   flat["side_start"], flat["side_len"], np.repeat(rings, ring_sides),
                   np.cumsum(ring_edges) - ring_edges, ring_edges, flat["ring_prism"])


def _wall_samples(prisms: _Prisms, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Wall samples of every prism (points, normals, areas, owners), about ``spacing`` apart along
    each ring and up its prism's height; prism by prism, ring by ring, each point bottom to top.

    Each side between two sharp corners is sampled evenly by arc length, so that the many short
    edges of a curved or detailed outline do not each demand a sample, while the straight sides
    of a box are sampled identically (symmetric boxes get symmetric samples). All rings at once.
    """
    s = prisms.sides
    count = np.maximum(1, np.rint(s.side_len / spacing)).astype(int)
    which = np.repeat(np.arange(len(count)), count)
    j = np.arange(len(which)) - np.repeat(np.cumsum(count) - count, count)
    arc = s.side_start[which] + (j + 0.5) * s.side_len[which] / count[which]
    ring = s.side_ring[which]
    edge = s.ring_start[ring] + np.minimum(_ends_below(s, arc, ring), s.ring_edges[ring] - 1)
    t = (arc - (s.end[edge] - s.length[edge])) / s.length[edge]
    xy = s.a[edge] + t[:, None] * (s.b[edge] - s.a[edge])
    width = (s.side_len / count)[which]
    prism = s.ring_prism[ring]
    rise = prisms.top - prisms.base
    nz = np.maximum(1, np.ceil(rise / spacing)).astype(int)
    reps = nz[prism]
    level = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
    up = np.repeat(prism, reps)
    pts = np.column_stack([np.repeat(xy, reps, axis=0), prisms.base[up] + (level + 0.5) * rise[up] / nz[up]])
    normals = np.column_stack([np.repeat(s.normal[edge], reps, axis=0), np.zeros(len(pts))])
    return pts, normals, np.repeat(width * rise[prism] / nz[prism], reps), prisms.owner[up]


def _ends_below(s: _Sides, arc: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """How many edges of its ring end before each arc length (``np.searchsorted`` within each
    ring), by one sort of every ring's edge ends and arc lengths: comparisons only, so exact."""
    value = np.concatenate([s.end, arc])
    owner = np.concatenate([s.edge_ring, ring])
    is_end = np.r_[np.ones(len(s.end), bool), np.zeros(len(arc), bool)]
    order = np.lexsort((is_end, value, owner))  # by ring, then value; an arc before an end equal to it
    before = np.cumsum(is_end[order]) - is_end[order]
    at = np.empty(len(order), np.int64)
    at[order] = np.arange(len(order))
    return before[at[len(s.end):]] - s.ring_start[ring]


def _roofs(prisms: _Prisms, spacing: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roof samples (points, areas, owners) on a grid aligned with the anchor.

    Each polygon's area is shared among its samples; a polygon too small to hold a grid point
    gets one sample at a representative point.
    """
    x0, y0, x1, y1 = shapely.total_bounds(prisms.polys)
    ax, ay = prisms.anchor
    gx = ax + spacing * (np.arange(math.floor((x0 - ax) / spacing), math.ceil((x1 - ax) / spacing)) + 0.5)
    gy = ay + spacing * (np.arange(math.floor((y0 - ay) / spacing), math.ceil((y1 - ay) / spacing)) + 0.5)
    xx, yy = (g.ravel() for g in np.meshgrid(gx, gy))
    pi, qi = prisms.within(np.column_stack([xx, yy]))
    empty = np.setdiff1d(np.arange(len(prisms.polys)), qi)
    rep = shapely.get_coordinates(shapely.point_on_surface(prisms.polys[empty]))
    part = np.concatenate([qi, empty])
    xy = np.vstack([np.column_stack([xx[pi], yy[pi]]), rep])
    count = np.bincount(part, minlength=len(prisms.polys))
    area = shapely.area(prisms.polys)[part] / count[part]
    return np.column_stack([xy, prisms.top[part]]), area, prisms.owner[part]


def _sharp(ring: np.ndarray) -> np.ndarray:
    """True at the vertices of a closed ring where the outline turns by more than SHARP_TURN_DEG."""
    incoming = ring[:-1] - np.roll(ring[:-1], 1, axis=0)
    outgoing = np.roll(ring[:-1], -1, axis=0) - ring[:-1]
    cross = incoming[:, 0] * outgoing[:, 1] - incoming[:, 1] * outgoing[:, 0]
    dot = np.einsum("ij,ij->i", incoming, outgoing)
    return np.abs(np.degrees(np.arctan2(cross, dot))) > SHARP_TURN_DEG


def _feature_points(prisms: _Prisms, step: float) -> np.ndarray:
    """Salient features as points about ``step`` apart (F,3), those buried in other prisms dropped.

    Silhouettes are the outlines at base and roof, sharp edges the verticals at sharp corners,
    and the skeletal region each roof eroded by SKELETON_EROSION x its inradius (filled).
    """
    pts, owner = [], []
    for rings, base, top, o in zip(prisms.rings, prisms.base, prisms.top, prisms.owner):
        for ring, sharp in rings:
            line = _densify(ring, step)
            corners = ring[:-1][sharp]
            z = np.linspace(base, top, max(2, math.ceil((top - base) / step) + 1))
            verticals = np.column_stack([np.repeat(corners, len(z), axis=0), np.tile(z, len(corners))])
            found = [_at(line, base), _at(line, top), verticals]
            pts += found
            owner += [np.full(len(f), o) for f in found]
    skeleton, sk_owner = _skeletons(prisms, step)
    pts, owner = np.concatenate(pts + [skeleton]), np.concatenate(owner + [sk_owner])
    return pts[~prisms.buried(pts, owner)]


def _skeletons(prisms: _Prisms, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Filled skeletal regions of all roofs as points (K,3), with their owners."""
    circles = shapely.maximum_inscribed_circle(prisms.polys)
    eroded = shapely.buffer(prisms.polys, -SKELETON_EROSION * shapely.length(circles))
    centre = shapely.get_coordinates(shapely.get_point(circles, 0))
    pts, idx = [centre], [np.arange(len(prisms.polys))]
    for i in np.flatnonzero(~shapely.is_empty(eroded)):
        edge = shapely.get_coordinates(shapely.segmentize(shapely.boundary(eroded[i]), step))
        x0, y0, x1, y1 = eroded[i].bounds
        xx, yy = (g.ravel() for g in np.meshgrid(np.arange(x0, x1, step), np.arange(y0, y1, step)))
        inner = shapely.contains_xy(eroded[i], xx, yy)
        found = np.vstack([edge, np.column_stack([xx[inner], yy[inner]])])
        pts.append(found)
        idx.append(np.full(len(found), i))
    xy, idx = np.vstack(pts), np.concatenate(idx)
    return np.column_stack([xy, prisms.top[idx]]), prisms.owner[idx]


def _densify(ring: np.ndarray, step: float) -> np.ndarray:
    """Points at most ``step`` apart along a closed ring (2D)."""
    a, b = ring[:-1], ring[1:]
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step)).astype(int)
    edge = np.repeat(np.arange(len(a)), n)
    t = (np.arange(len(edge)) - np.repeat(np.cumsum(n) - n, n)) / n[edge]
    return a[edge] + t[:, None] * (b[edge] - a[edge])


def _at(xy: np.ndarray, z: float) -> np.ndarray:
    return np.column_stack([xy, np.full(len(xy), z)])
