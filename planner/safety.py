"""No-fly zones and the checks every later stage trusts (paper §4.1, DESIGN §4).

A structure's no-fly zone is its footprint dilated by the safety radius r_s (Minkowski sum with a
disk) and extruded from ``base_m - r_s`` up to ``height_m + r_s``. The flyable space is also
bounded by the altitude floor h_min and the ceiling. Points exactly on a zone's surface count as
inside: the drone must stay strictly outside. Over a terrain model, floor and ceiling are measured
above the ground below the drone and the terrain surface is a no-fly zone with clearance r_s
(:class:`planner.terrain.TerrainLimits`); structures stand on it (their z are local already).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.strtree import STRtree

from planner.scene import Role, Scene, Structure
from planner.terrain import Terrain, TerrainLimits

# Buffer polygons are inscribed in their arcs; growing the radius by 1/cos(pi / (4 q)) makes each
# arc circumscribe the true disk, so the zone contains the exact Minkowski sum.
_QUAD_SEGS = 8
_CIRCUMSCRIBE = 1.0 / math.cos(math.pi / (4 * _QUAD_SEGS))
_SHIFT = 4  # sub-pixel bits of OpenCV's rasteriser, for the height raster
_PROBE_M = 1e-3  # radius of the sphere whose distance to the structures python-fcl measures


@dataclass(frozen=True)
class Violation:
    """Where a path first leaves the flyable space, for a message the user can act on."""

    index: int  # sample or segment index
    kind: str  # "no-fly zone", "below floor", "above ceiling", "terrain"
    what: str  # zone's structure label, or the limit

    def describe(self) -> str:
        if self.kind == "no-fly zone":
            return f"enters the no-fly zone of {self.what} (at point {self.index})"
        if self.kind == "terrain":
            return f"goes {self.what} (at point {self.index})"
        return f"goes {self.kind} {self.what} (at point {self.index})"


class Safety:
    """No-fly zones of a scene plus floor and ceiling, with vectorised point and segment tests."""

    _NOT_OWNED = ("structures", "footprints")  # the scene's (for planner.cache.nbytes_of)

    def __init__(self, structures: tuple[Structure, ...], *, radius_m: float, floor_m: float,
                 ceiling_m: float, terrain: Terrain | None = None):
        self.radius_m = float(radius_m)
        self.floor_m = float(floor_m)
        self.ceiling_m = float(ceiling_m)
        self.terrain = terrain
        self.limits: TerrainLimits | None = (
            None if terrain is None else terrain.limits(self.radius_m, self.floor_m, self.ceiling_m))
        kept = [s for s in structures if s.role is not Role.IGNORED]
        self.structures: tuple[Structure, ...] = tuple(kept)
        grow = self.radius_m * _CIRCUMSCRIBE
        # the structures' footprints as one array, for shapely's vectorised functions (N,)
        self.footprints: np.ndarray = np.array([s.footprint for s in kept], dtype=object)
        self.zones: list[Polygon] = list(shapely.buffer(self.footprints, grow, quad_segs=_QUAD_SEGS))
        self.tops = np.array([s.height_m + self.radius_m for s in kept], dtype=float)
        # A zone whose bottom is at or below the ground is a grounded prism: -inf, the fast case.
        self.bottoms = np.array([s.base_m - self.radius_m if s.own_base_m > self.radius_m
                                 else -np.inf for s in kept], dtype=float)
        self._zone_array = np.array(self.zones, dtype=object)
        self._meshes: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.tree = STRtree(self.zones)
        shapely.prepare(self._zone_array)

    @classmethod
    def of(cls, scene: Scene) -> Safety:
        s = scene.settings
        return cls(scene.structures, radius_m=s.safety_radius_m, floor_m=s.floor_m,
                   ceiling_m=s.ceiling_m, terrain=scene.terrain)

    # ---- points ---------------------------------------------------------------------------

    def zone_index(self, points: np.ndarray) -> np.ndarray:
        """Index of a no-fly zone containing each point, or -1 (N,); exact, via the STRtree."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        out = np.full(len(pts), -1, dtype=np.int64)
        if not self.zones or len(pts) == 0:
            return out
        cand = np.flatnonzero(pts[:, 2] <= self.tops.max())
        if len(cand) == 0:
            return out
        geoms = shapely.points(pts[cand, 0], pts[cand, 1])
        pi, zi = self.tree.query(geoms)  # bounding boxes only; the exact test follows
        z = pts[cand[pi], 2]
        live = (z <= self.tops[zi]) & (z >= self.bottoms[zi])
        pi, zi = pi[live], zi[live]
        hit = shapely.intersects_xy(self._zone_array[zi], pts[cand[pi], 0], pts[cand[pi], 1])
        out[cand[pi[hit]]] = zi[hit]
        return out

    def in_zone(self, points: np.ndarray) -> np.ndarray:
        """True where a point is inside (or on) any no-fly zone (N,).

        A raster of zone heights settles most points in O(1); only points in cells that a zone
        boundary crosses, with an altitude between the tops there, get the exact test.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if not self.zones or len(pts) == 0:
            return np.zeros(len(pts), dtype=bool)
        inside, unsure = self.raster.classify(pts)
        unsure |= self.raster.needs_exact(pts)
        idx = np.flatnonzero(unsure)
        if len(idx):
            inside[idx] = self.zone_index(pts[idx]) >= 0
        return inside

    @cached_property
    def prism_bounds(self) -> np.ndarray:
        """(N, 6) per structure: its footprint's plan bounding box (x0, y0, x1, y1), its base and
        its top, from which distances to its prism are bounded below."""
        boxes = shapely.bounds(self.footprints).reshape(-1, 4)
        heights = np.array([(s.base_m, s.height_m) for s in self.structures], float).reshape(-1, 2)
        return np.hstack([boxes, heights])

    @cached_property
    def raster(self) -> HeightRaster:
        """Zone tops on a grid, for fast conservative tests (built on first use)."""
        return HeightRaster(self.zones, self.tops, self.bottoms)

    def out_of_altitude(self, points: np.ndarray, tol_m: float = 1e-6) -> np.ndarray:
        """True where a point is below the floor h_min or above the ceiling (N,).

        Over terrain: below h_min above the ground, within r_s of the terrain surface, above the
        ceiling over the ground, or over no data.
        """
        if self.limits is not None:
            return self.limits.outside(points, tol_m)
        z = np.asarray(points, dtype=float).reshape(-1, 3)[:, 2]
        return (z < self.floor_m - tol_m) | (z > self.ceiling_m + tol_m)

    def segment_out_of_altitude(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """True where a straight segment a->b leaves the altitude slab somewhere (M,).

        On flat ground z is linear along the segment, so its ends decide; over terrain the
        segment is sampled against conservative bounds (:meth:`TerrainLimits.segments_outside`).
        """
        if self.limits is not None:
            return self.limits.segments_outside(a, b)
        return self.out_of_altitude(a) | self.out_of_altitude(b)

    def altitude_problem(self, point: np.ndarray) -> str:
        """Why a point out of altitude is, for messages: which limit, measured from where."""
        p = np.asarray(point, dtype=float).reshape(3)
        if self.terrain is None:
            return (f"below the {self.floor_m:g} m floor" if p[2] < self.floor_m
                    else f"above the {self.ceiling_m:g} m ceiling")
        ground = float(self.terrain.ground(p[None, :2])[0])
        if np.isnan(ground):
            return f"over an area where the elevation model {self.terrain.label} has no data"
        low, high = (float(v[0]) for v in self.limits.at(p[None, :2]))
        if p[2] > high:
            return f"above the {self.ceiling_m:g} m ceiling over the ground ({p[2] - ground:.1f} m)"
        return (f"too close to the terrain ({p[2] - ground:.1f} m above the ground; the floor is "
                f"{self.floor_m:g} m and the terrain clearance {self.radius_m:g} m)")

    def flyable(self, points: np.ndarray) -> np.ndarray:
        """True where a point is outside every zone and between floor and ceiling (N,)."""
        return ~self.in_zone(points) & ~self.out_of_altitude(points)

    # ---- segments and polylines -------------------------------------------------------------

    def segment_zone_index(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Index of a zone each straight segment a->b enters, or -1; exact for prisms (M,).

        z is linear along the segment, so the part of it inside a prism's height range is one
        sub-segment; the segment enters the prism iff that sub-segment's ground projection
        meets the dilated footprint.
        """
        a = np.asarray(a, dtype=float).reshape(-1, 3)
        b = np.asarray(b, dtype=float).reshape(-1, 3)
        out = np.full(len(a), -1, dtype=np.int64)
        if not self.zones or len(a) == 0:
            return out
        exact = np.flatnonzero(~self.raster.above_cells(a, b))
        lines = shapely.linestrings(np.stack([a[exact, :2], b[exact, :2]], axis=1))
        si, zi = self.tree.query(lines, predicate="intersects")
        si = exact[si]
        if len(si) == 0:
            return out
        za, zb = a[si, 2], b[si, 2]
        dz = zb - za
        lo, hi = self.bottoms[zi], self.tops[zi]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = np.where(dz > 0, (lo - za) / dz, np.where(dz < 0, (hi - za) / dz, -np.inf))
            t_hi = np.where(dz > 0, (hi - za) / dz, np.where(dz < 0, (lo - za) / dz, np.inf))
        flat_inside = (dz == 0) & (za <= hi) & (za >= lo)
        t0 = np.where(dz == 0, np.where(flat_inside, 0.0, 1.0), np.maximum(t_lo, 0.0))
        t1 = np.where(dz == 0, np.where(flat_inside, 1.0, 0.0), np.minimum(t_hi, 1.0))
        live = t0 <= t1
        if not live.any():
            return out
        si, zi, t0, t1 = si[live], zi[live], t0[live], t1[live]
        pa = a[si, :2] + (b[si, :2] - a[si, :2]) * t0[:, None]
        pb = a[si, :2] + (b[si, :2] - a[si, :2]) * t1[:, None]
        clipped = shapely.linestrings(np.stack([pa, pb], axis=1))
        degenerate = np.all(np.isclose(pa, pb, atol=1e-9), axis=1)
        if degenerate.any():
            clipped[degenerate] = shapely.points(pa[degenerate])
        hit = shapely.intersects(clipped, self._zone_array[zi])
        out[si[hit]] = zi[hit]
        return out

    def polyline_violation(self, points: np.ndarray) -> Violation | None:
        """The first place where the straight legs through ``points`` leave the flyable space."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        alt = self.out_of_altitude(pts)
        seg = self.segment_zone_index(pts[:-1], pts[1:]) if len(pts) > 1 else np.empty(0, int)
        zone_pt = np.full(len(pts), -1, dtype=np.int64)
        inside = self.in_zone(pts)  # the raster settles most vertices; which zone only for those in one
        zone_pt[inside] = self.zone_index(pts[inside])
        found: list[Violation] = []
        if alt.any():
            i = int(np.argmax(alt))
            found.append(self._altitude_violation(i, pts[i]))
        if self.terrain is not None and len(pts) > 1:
            legs = self.segment_out_of_altitude(pts[:-1], pts[1:])
            if legs.any():
                i = int(np.argmax(legs))
                found.append(Violation(i, "terrain", "too close to the terrain or above the ceiling on the leg after it"))
        if (zone_pt >= 0).any():
            i = int(np.argmax(zone_pt >= 0))
            found.append(Violation(i, "no-fly zone", self.structures[zone_pt[i]].label))
        if (seg >= 0).any():
            i = int(np.argmax(seg >= 0))
            found.append(Violation(i, "no-fly zone", self.structures[seg[i]].label))
        return min(found, key=lambda v: v.index) if found else None

    def _altitude_violation(self, i: int, p: np.ndarray) -> Violation:
        if self.terrain is not None:
            return Violation(i, "terrain", self.altitude_problem(p))
        below = p[2] < self.floor_m
        return Violation(i, "below floor" if below else "above ceiling",
                         f"{self.floor_m:g} m" if below else f"{self.ceiling_m:g} m")

    def polyline_clear(self, points: np.ndarray) -> bool:
        """True when every vertex and every straight leg between them is flyable."""
        return self.polyline_violation(points) is None

    # ---- clearance --------------------------------------------------------------------------

    def clearance(self, points: np.ndarray, reach_m: float = 60.0, *, terrain: bool = True) -> np.ndarray:
        """Distance (m) from each point to the nearest structure surface, via python-fcl (N,),
        or to the terrain surface when that is nearer (:meth:`Terrain.distance`; not with
        ``terrain=False``).

        Only structures within ``reach_m`` of the points enter the collision model (their meshes
        are kept for the next call); a point farther than that from all of them reports
        ``reach_m``.
        """
        out = self._structure_clearance(points, reach_m)
        if terrain and self.terrain is not None and len(out):
            out = np.minimum(out, self.terrain.distance(points, reach_m))
        return out

    def _structure_clearance(self, points: np.ndarray, reach_m: float) -> np.ndarray:
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(pts) == 0:
            return np.empty(0)
        return self.distance_to(pts, self.structures_near(pts, reach_m), reach_m)

    def structures_near(self, points: np.ndarray, reach_m: float = 60.0) -> np.ndarray:
        """Sorted indices of the structures :meth:`clearance` measures ``points`` (N,3) against:
        those whose no-fly zone is within ``reach_m`` - r_s of a point in plan."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        _, near = self.tree.query(shapely.points(pts[:, :2]), predicate="dwithin",
                                  distance=max(reach_m - self.radius_m, 1.0))
        return np.unique(near)

    def distance_to(self, points: np.ndarray, near: np.ndarray, reach_m: float = 60.0) -> np.ndarray:
        """Distance (m) from each point (N,3) to the nearest surface of the structures ``near``
        (sorted indices), capped at ``reach_m``: one collision model of them all."""
        import fcl

        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        model = self.collision_model(near)
        if model is None:
            return np.full(len(pts), reach_m)
        probe = fcl.CollisionObject(fcl.Sphere(_PROBE_M), fcl.Transform())
        request, out = fcl.DistanceRequest(), np.empty(len(pts))
        for i, p in enumerate(pts):
            probe.setTranslation(p)
            out[i] = fcl.distance(probe, model, request, fcl.DistanceResult()) + _PROBE_M
        return np.minimum(out, reach_m)

    def collision_model(self, indices: Sequence[int]):
        """One python-fcl collision object of the structures ``indices``' prisms, or None when
        they have no surface."""
        import fcl

        meshes = [m for m in (self._mesh(i) for i in indices) if len(m[0])]
        if not meshes:
            return None
        offsets = np.cumsum([0] + [len(v) for v, _ in meshes[:-1]])
        verts = np.concatenate([v for v, _ in meshes])
        faces = np.concatenate([f + o for (_, f), o in zip(meshes, offsets)])
        model = fcl.BVHModel()
        model.beginModel(len(verts), len(faces))
        model.addSubModel(verts, faces)
        model.endModel()
        return fcl.CollisionObject(model, fcl.Transform())

    def _mesh(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Closed mesh of structure ``index`` (all its polygons), built once."""
        if index not in self._meshes:
            s = self.structures[index]
            polys = _polygons(s.footprint)
            verts, faces, _ = prism_meshes(polys, np.full(len(polys), s.base_m), np.full(len(polys), s.height_m))
            self._meshes[index] = verts, faces
        return self._meshes[index]


class PairDistance:
    """Distance (m) from a point to the surface of one structure, for measuring a few (point,
    structure) pairs: each structure's collision model is built on first use, where
    :meth:`Safety.distance_to` builds one of many (London: 7 ms for 29 buildings). fcl's
    distance to a model is its least distance to a triangle, so the least over the pairs equals
    what one model of them all gives."""

    def __init__(self, safety: Safety):
        import fcl

        self.safety = safety
        self._models: dict[int, object] = {}
        self._probe = fcl.CollisionObject(fcl.Sphere(_PROBE_M), fcl.Transform())
        self._request = fcl.DistanceRequest()

    def __call__(self, point: np.ndarray, index: int) -> float:
        import fcl

        if index not in self._models:
            self._models[index] = self.safety.collision_model([index])
        model = self._models[index]
        if model is None:
            return math.inf
        self._probe.setTranslation(point)
        return fcl.distance(self._probe, model, self._request, fcl.DistanceResult()) + _PROBE_M


def prism_meshes(polys: Sequence[Polygon], base: Sequence[float] | np.ndarray,
                 top: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One mesh of many extruded polygons: vertices (V,3), faces (F,3) and each face's polygon (F,).

    Built in one pass: the coordinates of every ring at once and the walls of every ring at once;
    only the caps are triangulated polygon by polygon (earcut). Per polygon the vertices are its
    rings' points (exterior then holes, without the closing point) at ``base``, then at ``top``;
    the faces are the bottom cap (facing down), the top cap, then per ring its lower and its upper
    wall triangles.
    """
    import mapbox_earcut

    polys = np.asarray(polys, dtype=object).reshape(-1)
    if len(polys) == 0:
        return np.empty((0, 3)), np.empty((0, 3), np.int64), np.empty(0, np.int64)
    rings, ring_poly = shapely.get_rings(polys, return_index=True)
    coords, coord_ring = shapely.get_coordinates(rings, return_index=True)
    ring_len = np.bincount(coord_ring, minlength=len(rings)) - 1  # without the closing point
    keep = np.ones(len(coords), bool)
    keep[np.cumsum(ring_len + 1) - 1] = False
    flat, point_ring = coords[keep], coord_ring[keep]
    n = np.bincount(ring_poly, ring_len, minlength=len(polys)).astype(np.int64)  # points per polygon
    point_start = np.r_[0, np.cumsum(n)[:-1]]  # of each polygon in ``flat``
    vert_start = 2 * point_start  # of each polygon in the mesh: bottom ring points, then top
    caps, cap_count = [], np.zeros(len(polys), np.int64)
    ring_end = np.cumsum(ring_len)  # in ``flat``
    first_ring = np.searchsorted(ring_poly, np.arange(len(polys)))
    for p in np.flatnonzero(n):
        a, b = first_ring[p], first_ring[p + 1] if p + 1 < len(polys) else len(rings)
        ends = (ring_end[a:b] - point_start[p]).astype(np.uint32)
        tri = mapbox_earcut.triangulate_float64(flat[point_start[p]:point_start[p] + n[p]], ends)
        caps.append(tri.reshape(-1, 3).astype(np.int64))
        cap_count[p] = len(caps[-1])
    face_start = np.r_[0, np.cumsum(2 * cap_count + 2 * n)[:-1]]
    faces = np.empty((int((2 * cap_count + 2 * n).sum()), 3), np.int64)
    if caps:
        cap = np.concatenate(caps)
        cap_poly = np.repeat(np.arange(len(polys)), cap_count)
        k = np.arange(len(cap)) - np.repeat(np.cumsum(cap_count) - cap_count, cap_count)
        at = face_start[cap_poly] + k
        faces[at] = cap[:, ::-1] + vert_start[cap_poly, None]
        faces[at + cap_count[cap_poly]] = cap + (vert_start + n)[cap_poly, None]
    # walls: point i of a ring and the next one j (cyclic within the ring), local to the polygon
    point_poly = ring_poly[point_ring]
    i = np.arange(len(flat)) - point_start[point_poly]
    ring_first = (ring_end - ring_len)[point_ring] - point_start[point_poly]  # ring's first point
    j = np.where(i + 1 == ring_first + ring_len[point_ring], ring_first, i + 1)
    off, top_off = vert_start[point_poly], (vert_start + n)[point_poly]
    lower = face_start[point_poly] + 2 * cap_count[point_poly] + ring_first + i
    faces[lower] = np.c_[i + off, j + off, j + top_off]
    faces[lower + ring_len[point_ring]] = np.c_[i + off, j + top_off, i + top_off]
    base, top = (np.asarray(v, float).reshape(-1) for v in (base, top))
    bottom = off + i
    verts = np.empty((2 * len(flat), 3))
    verts[bottom, :2] = verts[bottom + n[point_poly], :2] = flat
    verts[bottom, 2], verts[bottom + n[point_poly], 2] = base[point_poly], top[point_poly]
    return verts, faces, np.repeat(np.arange(len(polys)), 2 * cap_count + 2 * n)


def _polygons(geom) -> list[Polygon]:
    if isinstance(geom, Polygon):
        return [geom]
    return [g for g in getattr(geom, "geoms", []) if isinstance(g, Polygon)]


class HeightRaster:
    """Per-cell zone tops: cells inside a zone away from its boundary, and cells a boundary crosses.

    A point with z at most the covered top of its cell is inside a zone; one above the crossed
    top (and the covered top) is outside every zone; anything between needs the exact test.
    Zones that do not reach the ground (parts on stilts) keep the lowest bottom and highest top
    of those meeting each cell: a point between the two takes the exact test. ``touched`` (the
    highest top of any zone meeting a cell) includes them: route planning and the exact segment
    test's culling (:meth:`above_cells`) rely on it never being lower than a zone there. Without lifted
    zones there are no lifted grids (None).

    Heights are float32 (a city's raster is millions of cells), tops rounded up and bottoms
    down, so that a cell never claims less of a zone than there is.
    """

    def __init__(self, zones: list[Polygon], tops: np.ndarray, bottoms: np.ndarray):
        import cv2

        grounded = ~np.isfinite(bottoms)
        tops, bottoms = _float32_outward(tops, up=True), _float32_outward(bottoms, up=False)
        x0, y0, x1, y1 = shapely.total_bounds(zones)
        self.cell = max(1.0, max(x1 - x0, y1 - y0) / 2048.0)
        self.x0, self.y0 = x0 - 2 * self.cell, y0 - 2 * self.cell
        nx = int(np.ceil((x1 - self.x0) / self.cell)) + 2
        ny = int(np.ceil((y1 - self.y0) / self.cell)) + 2
        # covered, crossed and touched are planes of one array: one window update per zone
        tops_grid = np.full((3, ny, nx), -np.inf, dtype=np.float32)
        self.covered, self.crossed, self.touched = tops_grid
        # only scenes with lifted zones pay for their two grids (None: no lifted zone)
        self.lifted_low = None if grounded.all() else np.full((ny, nx), np.inf, dtype=np.float32)
        self.lifted_high = None if grounded.all() else np.full((ny, nx), -np.inf, dtype=np.float32)
        # each zone is drawn in a window around its box: the window's corner cells per zone
        bounds = (shapely.bounds(np.asarray(zones, dtype=object)) - [self.x0, self.y0, self.x0, self.y0]) / self.cell
        i0 = np.maximum(bounds[:, 0].astype(np.int64) - 2, 0)
        j0 = np.maximum(bounds[:, 1].astype(np.int64) - 2, 0)
        i1 = np.minimum(bounds[:, 2].astype(np.int64) + 3, nx)
        j1 = np.minimum(bounds[:, 3].astype(np.int64) + 3, ny)
        rings, first_ring = self._window_rings(zones, i0, j0)
        # per zone, the value each mask class (0 outside, 1 inside, 2 on the boundary's 3-cell
        # stroke) gives each grid, -inf (inf for lifted_low) where the zone leaves it alone
        nothing, floor = np.float32(-np.inf), np.float32(np.inf)
        by_class = np.full((3, 3), nothing, np.float32)  # (covered, crossed, touched) x class
        for zi, (a, b, c, d) in enumerate(zip(i0.tolist(), j0.tolist(), i1.tolist(), j1.tolist())):
            mask = np.zeros((d - b, c - a), np.uint8)
            own = rings[first_ring[zi]:first_ring[zi + 1]]
            cv2.fillPoly(mask, own, 1, lineType=cv2.LINE_8, shift=_SHIFT)
            cv2.polylines(mask, own, True, 2, thickness=3, lineType=cv2.LINE_8, shift=_SHIFT)
            top = tops[zi]
            on_ground = grounded[zi]
            by_class[0, 1] = by_class[1, 2] = top if on_ground else nothing
            by_class[2, 1:] = top
            win = tops_grid[:, b:d, a:c]
            np.maximum(win, by_class.take(mask, axis=1), out=win)
            if not on_ground:
                for grid, keep, value in ((self.lifted_low, np.minimum, (floor, bottoms[zi], bottoms[zi])),
                                          (self.lifted_high, np.maximum, (nothing, top, top))):
                    win = grid[b:d, a:c]
                    keep(win, np.array(value, np.float32).take(mask), out=win)

    def _window_rings(self, zones: list[Polygon], i0: np.ndarray, j0: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """Every zone's rings in its window's fixed-point cell coordinates (OpenCV's sub-pixel
        bits), all zones at once: the rings, and the index of each zone's first ring (Z+1,)."""
        parts, zone_of_part = shapely.get_parts(np.asarray(zones, dtype=object), return_index=True)
        polygon = shapely.get_type_id(parts) == shapely.GeometryType.POLYGON
        parts, zone_of_part = parts[polygon], zone_of_part[polygon]
        rings, part_of_ring = shapely.get_rings(parts, return_index=True)  # exterior, then holes
        zone_of_ring = zone_of_part[part_of_ring]
        xy, ring_of_point = shapely.get_coordinates(rings, return_index=True)
        zone = zone_of_ring[ring_of_point]
        corner = np.column_stack([i0 + 0.5, j0 + 0.5])[zone]
        fixed = np.round(((xy - [self.x0, self.y0]) / self.cell - corner) * (1 << _SHIFT)).astype(np.int32)
        ends = np.cumsum(shapely.get_num_coordinates(rings))
        first_ring = np.searchsorted(zone_of_ring, np.arange(len(zones) + 1))
        return np.split(fixed, ends[:-1]), first_ring

    def cells_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Column and row of each point's cell, and whether it lies on the grid."""
        ij = np.floor((xy[:, :2] - (self.x0, self.y0)) / self.cell).astype(np.int64)  # both axes at once
        ny, nx = self.covered.shape
        unsigned = ij.view(np.uint64)  # a negative index is huge unsigned
        return ij[:, 0], ij[:, 1], (unsigned[:, 0] < nx) & (unsigned[:, 1] < ny)

    def above_cells(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """True where the segment a->b is higher than every zone meeting the cells of its bounding
        box, when that box spans at most two cells each way (a flight's half-metre legs): such a
        segment meets no zone, without the exact test (M,)."""
        ia, ja, on_a = self.cells_of(a)
        ib, jb, on_b = self.cells_of(b)
        near = np.flatnonzero(on_a & on_b & (np.abs(ia - ib) <= 1) & (np.abs(ja - jb) <= 1))
        ia, ja, ib, jb = ia[near], ja[near], ib[near], jb[near]
        t = self.touched
        top = np.maximum(np.maximum(t[ja, ia], t[jb, ib]), np.maximum(t[ja, ib], t[jb, ia]))
        out = np.zeros(len(a), dtype=bool)
        out[near] = np.minimum(a[near, 2], b[near, 2]) > top
        return out

    def classify(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(inside, unsure) for grounded zones."""
        flat, ok = self._flat_cells(pts)
        z = pts[:, 2]
        cov = z <= self.covered.ravel().take(flat)
        return ok & cov, ok & ~cov & (z <= self.crossed.ravel().take(flat))

    def needs_exact(self, pts: np.ndarray) -> np.ndarray:
        """Points between the lowest bottom and the highest top of the lifted zones at their cell."""
        if self.lifted_low is None:
            return np.zeros(len(pts), dtype=bool)
        flat, ok = self._flat_cells(pts)
        z = pts[:, 2]
        return ok & (z >= self.lifted_low.ravel().take(flat)) & (z <= self.lifted_high.ravel().take(flat))

    def _flat_cells(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat index of each point's cell in the grids (0 off the grid), and whether it is on it:
        one look-up per grid, no gathering of the points on the grid first."""
        i, j, ok = self.cells_of(pts)
        return np.where(ok, j * self.covered.shape[1] + i, 0), ok


def _float32_outward(values: np.ndarray, up: bool) -> np.ndarray:
    """``values`` as float32, each rounded up (or down) to the nearest float32 on that side."""
    out = np.asarray(values, dtype=np.float32)
    off = out < values if up else out > values
    out[off] = np.nextafter(out[off], np.float32(np.inf if up else -np.inf))
    return out
