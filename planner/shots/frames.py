"""Per-frame shot metrics: where a landmark sits in the drone camera's frame (issue 10).

The field scores views by what the landmark's surface shows; these metrics say what a viewer of
the video would see, exactly, frame by frame, so that a plan can be judged (and compared with a
naive orbit) on the thing the product exists for.

- ``crop`` and ``coverage`` come from the landmark's projected silhouette. A structure's footprint
  is replaced by its convex hull, which makes its prism convex, so the prism's silhouette is the
  convex hull of its projected vertices. The part behind the camera is cut off at a near plane
  first (the vertices in front plus the points where the prism's edges cross the plane): a
  camera looking down past a wall sees the wall run out of the frame instead of losing it. The
  silhouettes of a landmark's structures are united (shapely) in the image plane at unit depth,
  where the frame is [-tan(hfov/2), tan(hfov/2)] x [-tan(vfov/2), tan(vfov/2)].
- ``centred``: the landmark centre projects inside the frame with a ``CENTRE_MARGIN`` margin.
- ``in_shot`` and ``occlusion`` cast one ray per camera-facing surface sample inside the frustum
  (samples as in :mod:`planner.field.saliency`) against the scene's prisms and its terrain model
  (trimesh, with Embree when ``embreex`` is installed). A sample is hidden when the first hit is
  another structure, or a ridge, before it. ``in_shot``: the unoccluded samples in the frame carry at least ``IN_SHOT_SHARE`` of
  the area of all camera-facing samples, so a landmark behind the camera, behind another building
  or mostly outside the frame is not in shot. ``occlusion``: the share of the samples in the frame
  that are hidden (area-weighted, NaN when none is in the frame).
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
import trimesh
from shapely.geometry import box
from shapely.strtree import STRtree

from planner.field.camera import Camera
from planner.field.saliency import landmark_centre, landmark_structures, landmark_surface
from planner.safety import prism_meshes
from planner.scene import Role, Scene, Structure

NEAR_M = 0.5  # near plane of the silhouette clip
CENTRE_MARGIN = 0.05  # of the frame's width and height, on each side
IN_SHOT_SHARE = 0.25  # of the camera-facing surface area, visible in the frame
SURFACE_SAMPLES = 200  # per landmark: ray count per frame, enough to resolve a 25 % share
BOXES_KEPT = 16  # ray-casting meshes of field-grid boxes a meter keeps (a scene's landmarks, a few edits)
_PULL_M = 0.1  # ray targets sit this far out of the wall, so the wall itself does not hide them


@dataclass(frozen=True)
class Frames:
    """Shot metrics of one landmark in N frames, each array (N,)."""

    crop: np.ndarray  # share of the silhouette outside the frame; 1 when nothing is in front
    coverage: np.ndarray  # share of the frame covered by the silhouette
    centred: np.ndarray  # bool
    in_shot: np.ndarray  # bool
    occlusion: np.ndarray  # share of the in-frame surface hidden by other structures; NaN if none


@dataclass(frozen=True)
class _Landmark:
    """What measuring one landmark needs, prepared once."""

    verts: np.ndarray  # (V,3) the vertices of every structure's convex prism
    edges: np.ndarray  # (E,2) vertex index pairs of the prisms' edges
    order: np.ndarray  # (V+E,) vertices then edges, regrouped structure by structure
    owner: np.ndarray  # (V+E,) structure (0..count-1) of each entry of ``order``
    count: int  # structures measured (the outermost ones)
    centre: np.ndarray  # (3,)
    points: np.ndarray  # (S,3) surface samples
    normals: np.ndarray  # (S,3)
    area: np.ndarray  # (S,)
    members: np.ndarray  # structure indices of the landmark in the scene


class ShotMeter:
    """Measures frames of a scene's landmarks; holds the ray-casting mesh and per-landmark data.

    ``cameras`` (any (P,3) positions), when given, bounds the occluders to the box that holds
    them and the landmarks: no ray from those cameras to a landmark leaves it.
    """

    def __init__(self, scene: Scene, cameras: np.ndarray | None = None, *, samples: int = SURFACE_SAMPLES):
        self.scene = scene
        self.samples = samples
        self.camera = Camera(scene.settings.camera)
        self.tan_half = (math.tan(math.radians(self.camera.hfov) / 2), math.tan(math.radians(self.camera.vfov) / 2))
        self.frame = box(-self.tan_half[0], -self.tan_half[1], self.tan_half[0], self.tan_half[1])
        self._cameras = None if cameras is None else np.asarray(cameras, float).reshape(-1, 3)
        self._landmarks: dict[str, _Landmark] = {}
        # meshes by box (a landmark's field grid: a new one after a settings edit), the last BOXES_KEPT
        self._boxed: OrderedDict[tuple, tuple[trimesh.Trimesh, np.ndarray] | None] = OrderedDict()
        self._lock = threading.Lock()

    def frames(self, landmark: str, positions: np.ndarray, heading_deg: np.ndarray,
               tilt_deg: np.ndarray, *, coverage: bool = True, within: np.ndarray | None = None) -> Frames:
        """The metrics of ``landmark`` seen from N poses.

        ``coverage=False`` (the move check, which reads only crop) leaves coverage NaN, so that a
        frame holding the whole silhouette has crop 0 without uniting the structures' silhouettes.
        ``within``, a (2,2) plan box [lo, hi] that holds the landmark and usually the poses (the
        move check: its field's grid), casts the rays against a mesh of the structures meeting
        it alone, kept for the next call; poses outside it use the whole mesh (the same hits).
        """
        lm = self._landmark(landmark)
        pos = np.asarray(positions, float).reshape(-1, 3)
        heading, tilt = np.broadcast_to(heading_deg, len(pos)), np.broadcast_to(tilt_deg, len(pos))
        crop, cover = self._silhouette(lm, pos, heading, tilt, coverage)
        x, y, z = self.camera.to_camera(lm.centre, pos, heading, tilt)
        tx, ty = (1.0 - 2.0 * CENTRE_MARGIN) * np.array(self.tan_half)
        with np.errstate(divide="ignore", invalid="ignore"):
            centred = (z[:, 0] > 0) & (np.abs(x[:, 0]) <= tx * z[:, 0]) & (np.abs(y[:, 0]) <= ty * z[:, 0])
        in_shot, occlusion = self._visibility(lm, pos, heading, tilt, within)
        return Frames(crop, cover, centred, in_shot, occlusion)

    def in_shot(self, landmark: str, positions: np.ndarray, heading_deg: np.ndarray,
                tilt_deg: np.ndarray) -> np.ndarray:
        """Only ``in_shot`` of :meth:`frames` (N,), without the silhouettes: for transitions."""
        pos = np.asarray(positions, float).reshape(-1, 3)
        heading, tilt = np.broadcast_to(heading_deg, len(pos)), np.broadcast_to(tilt_deg, len(pos))
        return self._visibility(self._landmark(landmark), pos, heading, tilt)[0]

    def centre(self, landmark: str) -> np.ndarray:
        """The landmark centre the metrics use (the planner's one definition)."""
        return self._landmark(landmark).centre

    def _landmark(self, name: str) -> _Landmark:
        if name not in self._landmarks:
            structures = landmark_structures(self.scene, name)
            outer = _outermost(structures)
            verts, edges, vert_owner = _convex_prisms(outer)
            owner = np.concatenate([vert_owner, vert_owner[edges[:, 0]]])
            order = np.argsort(owner, kind="stable")  # each structure's vertices, then its edges
            surface = landmark_surface(self.scene, name, samples=self.samples)
            self._landmarks[name] = _Landmark(verts, edges, order, owner[order], len(outer),
                                              landmark_centre(structures), surface.points,
                                              surface.normals, surface.area_m2,
                                              np.array(self.scene.landmark(name).members))
        return self._landmarks[name]

    def _silhouette(self, lm: _Landmark, pos: np.ndarray, heading: np.ndarray, tilt: np.ndarray,
                    coverage: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(crop, coverage) per pose from the union of the structures' clipped silhouettes; without
        ``coverage`` (NaN), only the frames whose silhouette leaves the frame are united."""
        hulls, inside = self._hulls(lm, pos, heading, tilt)  # (N, count), (N,)
        crop, cover = np.ones(len(pos)), np.full(len(pos), np.nan)
        unite = np.ones(len(pos), bool)
        if not coverage:
            some = shapely.area(hulls).max(axis=1) > 0  # the union has area
            unite = some & ~inside
            crop[some & inside] = 0.0
        if unite.any():
            sub = hulls[unite]
            union = sub[:, 0] if lm.count == 1 else shapely.union_all(sub, axis=1)
            area = shapely.area(union)
            held = shapely.area(shapely.intersection(union, self.frame))
            with np.errstate(divide="ignore", invalid="ignore"):
                crop[unite] = np.where(area > 0, 1.0 - held / area, 1.0)
            if coverage:
                cover = held / self.frame.area
        return np.clip(crop, 0.0, 1.0), cover

    def _hulls(self, lm: _Landmark, pos: np.ndarray, heading: np.ndarray,
               tilt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each structure's silhouette (N, count) at unit depth, cut at the near plane (the hull of
        its vertices in front and of its edges' crossings of the plane), and whether the points of
        every silhouette lie in the frame (N,). All structures in one pass: one line string per
        pose and structure through its points (its hull is theirs, built without a point geometry
        per vertex, three times faster than multipoints)."""
        cam = np.stack(self.camera.to_camera(lm.verts, pos, heading, tilt), axis=-1)  # (N,V,3)
        a, b = cam[:, lm.edges[:, 0]], cam[:, lm.edges[:, 1]]  # (N,E,3)
        crosses = (a[..., 2] >= NEAR_M) != (b[..., 2] >= NEAR_M)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (NEAR_M - a[..., 2]) / (b[..., 2] - a[..., 2])
            cut = a + t[..., None] * (b - a)
        pts = np.concatenate([cam, cut], axis=1)  # (N, V+E, 3)
        keep = np.concatenate([cam[..., 2] >= NEAR_M, crosses], axis=1)[:, lm.order]
        n = len(pos)
        frame, k = np.nonzero(keep)
        group = frame * lm.count + lm.owner[k]  # (pose, structure), in order
        enough = np.bincount(group, minlength=n * lm.count) >= 3  # fewer points have no area
        frame, k, group = frame[enough[group]], k[enough[group]], group[enough[group]]
        p = pts[frame, lm.order[k]]
        xy = p[:, :2] / p[:, 2:3]
        out = np.full(n * lm.count, shapely.LineString(), dtype=object)
        shapely.linestrings(xy, indices=group, out=out)
        tx, ty = self.tan_half
        outside = np.zeros(n, bool)
        outside[frame[(np.abs(xy[:, 0]) > tx) | (np.abs(xy[:, 1]) > ty)]] = True
        return shapely.convex_hull(out).reshape(n, lm.count), ~outside

    def _visibility(self, lm: _Landmark, pos: np.ndarray, heading: np.ndarray, tilt: np.ndarray,
                    within: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(in_shot, occlusion) per pose, from rays to the camera-facing samples in the frame."""
        facing = np.einsum("nsk,sk->ns", pos[:, None, :] - lm.points[None], lm.normals) > 0
        x, y, z = self.camera.to_camera(lm.points, pos, heading, tilt)
        tx, ty = self.tan_half
        framed = facing & (z > 0) & (np.abs(x) <= tx * z) & (np.abs(y) <= ty * z)
        n, s = np.nonzero(framed)
        hidden = np.zeros(framed.shape, bool)
        hidden[n, s] = self._hidden(pos[n], lm.points[s] + _PULL_M * lm.normals[s], lm.members, within)
        area = lm.area[None, :]
        seen = ((framed & ~hidden) * area).sum(axis=1)
        in_frame = (framed * area).sum(axis=1)
        in_shot = seen >= IN_SHOT_SHARE * (facing * area).sum(axis=1) - 1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            occlusion = np.where(in_frame > 0, (hidden * area).sum(axis=1) / in_frame, np.nan)
        return in_shot & (seen > 0), occlusion

    def _hidden(self, origins: np.ndarray, targets: np.ndarray, members: np.ndarray,
                within: np.ndarray | None = None) -> np.ndarray:
        """True where the first structure a ray from origin to target hits is not the landmark and
        lies before the target. A ray whose ends lie in the box ``within`` stays in it (the box is
        convex), so only the structures meeting the box can block it."""
        if len(origins) == 0:
            return np.zeros(len(origins), bool)
        held = within is not None and all(bool(np.all((e[:, :2] >= within[0]) & (e[:, :2] <= within[1])))
                                          for e in (origins, targets))
        built = self._mesh_within(within) if held else self._mesh
        if built is None:
            return np.zeros(len(origins), bool)
        mesh, owner = built
        d = targets - origins
        dist = np.linalg.norm(d, axis=1)
        loc, ray, tri = mesh.ray.intersects_location(origins, d / dist[:, None], multiple_hits=False)
        hit_dist = np.linalg.norm(loc - origins[ray], axis=1)
        blocked = ~np.isin(owner[tri], members) & (hit_dist < dist[ray])
        out = np.zeros(len(origins), bool)
        out[ray[blocked]] = True
        return out

    @cached_property
    def _mesh(self) -> tuple[trimesh.Trimesh, np.ndarray] | None:
        """One mesh of every structure that can block a view (in the cameras' region, if given)."""
        return self._build_mesh(self._region())

    def _mesh_within(self, box_xy: np.ndarray) -> tuple[trimesh.Trimesh, np.ndarray] | None:
        """The mesh of the structures meeting ``box_xy``, built once per box."""
        key = tuple(np.asarray(box_xy, float).ravel())
        with self._lock:
            if key not in self._boxed:
                self._boxed[key] = self._build_mesh(np.asarray(box_xy, float))
                while len(self._boxed) > BOXES_KEPT:
                    self._boxed.popitem(last=False)
            self._boxed.move_to_end(key)
            return self._boxed[key]

    def _build_mesh(self, box_xy: np.ndarray | None) -> tuple[trimesh.Trimesh, np.ndarray] | None:
        """One mesh of every structure that can block a view, and of the terrain (ridges hide too),
        with each triangle's structure index (-1: the terrain); only what meets ``box_xy`` if given."""
        kept = [i for i, s in enumerate(self.scene.structures) if s.role is not Role.IGNORED]
        if box_xy is not None and kept:
            (x0, y0), (x1, y1) = box_xy
            b = shapely.bounds(np.array([self.scene.structures[i].footprint for i in kept], dtype=object))
            near = (b[:, 0] <= x1) & (b[:, 2] >= x0) & (b[:, 1] <= y1) & (b[:, 3] >= y0)
            kept = [i for i, ok in zip(kept, near) if ok]
        structures = [self.scene.structures[i] for i in kept]
        parts, part_of = shapely.get_parts(np.array([s.footprint for s in structures], dtype=object),
                                           return_index=True)
        solid = (shapely.get_type_id(parts) == shapely.GeometryType.POLYGON) & ~shapely.is_empty(parts)
        parts, part_of = parts[solid], part_of[solid]  # the polygons of each footprint, in order
        base = np.array([s.base_m for s in structures], float)
        top = np.array([max(s.height_m, s.base_m + 0.1) for s in structures], float)
        verts, faces, face_part = prism_meshes(parts, base[part_of], top[part_of])
        owner = np.asarray(kept, np.int64)[part_of[face_part]]
        t_verts, t_faces = _terrain_mesh(self.scene, box_xy) if self.scene.terrain is not None else (None, ())
        if len(t_faces):
            faces = np.concatenate([faces, t_faces + len(verts)])
            verts = np.concatenate([verts, t_verts])
            owner = np.concatenate([owner, np.full(len(t_faces), -1)])
        if not len(faces):
            return None
        return trimesh.Trimesh(verts, faces, process=False), owner

    def _region(self) -> np.ndarray | None:
        """(2,2) plan box [lo, hi] of the cameras and the landmarks: every ray stays inside it."""
        if self._cameras is None:
            return None
        lm_idx = [i for lm in self.scene.landmarks for i in lm.members]
        pts = [self._cameras[:, :2]]
        if lm_idx:
            foot = shapely.total_bounds([self.scene.structures[i].footprint for i in lm_idx])
            pts.append(foot.reshape(2, 2))
        pts = np.vstack(pts)
        return np.array([pts.min(axis=0), pts.max(axis=0)])


def _terrain_mesh(scene: Scene, box_xy: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles per terrain cell with data at its four corners (inside ``box_xy``, if given)."""
    t = scene.terrain
    ny, nx = t.amsl.shape
    i0, j0, i1, j1 = 0, 0, nx - 1, ny - 1
    if box_xy is not None:
        (x0, y0), (x1, y1) = box_xy
        i0, i1 = (int(np.clip(v, 0, nx - 1)) for v in (np.floor((x0 - t.x0) / t.cell), np.ceil((x1 - t.x0) / t.cell)))
        j0, j1 = (int(np.clip(v, 0, ny - 1)) for v in (np.floor((y0 - t.y0) / t.cell), np.ceil((y1 - t.y0) / t.cell)))
    z = t.amsl[j0:j1 + 1, i0:i1 + 1] - t.datum_amsl_m
    h, w = z.shape
    if h < 2 or w < 2:
        return np.empty((0, 3)), np.empty((0, 3), np.int64)
    jj, ii = np.mgrid[j0:j1 + 1, i0:i1 + 1]
    verts = np.c_[t.x0 + ii.ravel() * t.cell, t.y0 + jj.ravel() * t.cell, z.ravel()]
    a = (np.arange(h - 1)[:, None] * w + np.arange(w - 1)[None, :]).ravel()  # lower-left node of each cell
    quads = np.c_[a, a + 1, a + w + 1, a + w]
    ok = np.isfinite(verts[quads, 2]).all(axis=1)
    quads = quads[ok]
    faces = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return np.nan_to_num(verts), faces.astype(np.int64)


def _outermost(structures: Sequence[Structure]) -> list[Structure]:
    """The structures whose convex prism is not inside another's: an inner one's silhouette lies
    inside the outer one's from every viewpoint (St Paul's has 107 parts, 98 outermost)."""
    hulls = shapely.convex_hull(np.array([s.footprint for s in structures], dtype=object))
    base = np.array([s.base_m for s in structures])
    top = np.array([s.height_m for s in structures])
    inner, outer = STRtree(hulls).query(hulls, predicate="covered_by")
    inside = (inner != outer) & (base[inner] >= base[outer]) & (top[inner] <= top[outer])
    same = inside & shapely.covers(hulls[inner], hulls[outer]) & (base[inner] == base[outer]) & \
        (top[inner] == top[outer])
    drop = set(inner[inside & (~same | (outer < inner))].tolist())  # of two equal ones, keep the first
    return [s for i, s in enumerate(structures) if i not in drop]


def _convex_prisms(structures: Sequence[Structure]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The prisms over the convex hulls of the footprints: vertices (V,3), edges (E,2) and each
    vertex's structure (V,). Structure by structure, its k hull points at the base then at the
    top, and its k bottom, k top and k vertical edges."""
    hulls = shapely.get_exterior_ring(shapely.convex_hull(np.array([s.footprint for s in structures], dtype=object)))
    xy, ring = shapely.get_coordinates(hulls, return_index=True)
    k = np.bincount(ring, minlength=len(structures)) - 1  # without the closing point
    first = np.cumsum(k + 1) - (k + 1)
    start = 2 * (np.cumsum(k) - k)  # each structure's first vertex
    base = np.array([s.base_m for s in structures], float)
    top = np.array([max(s.height_m, s.base_m) for s in structures], float)
    owner = np.repeat(np.arange(len(structures)), 2 * k)
    local = np.arange(len(owner)) - np.repeat(start, 2 * k)  # 0..2k-1 within the structure
    lower = local < k[owner]
    point = first[owner] + np.where(lower, local, local - k[owner])
    verts = np.column_stack([xy[point], np.where(lower, base[owner], top[owner])])
    edge_owner = np.repeat(np.arange(len(structures)), 3 * k)
    e = np.arange(len(edge_owner)) - np.repeat(3 * (np.cumsum(k) - k), 3 * k)  # 0..3k-1 within it
    kk = k[edge_owner]
    i = e % kk
    j = (i + 1) % kk
    lift = np.where(e < kk, 0, kk)  # bottom ring, then top ring, then verticals from the bottom
    a = i + lift * (e < 2 * kk)
    b = np.where(e < 2 * kk, j + lift, i + kk)
    edges = np.column_stack([a, b]) + start[edge_owner, None]
    return verts, edges, owner


_METERS: OrderedDict[tuple, tuple[tuple, ShotMeter]] = OrderedDict()  # by what a meter reads of a scene
_METERS_LOCK = threading.Lock()  # the studio plans and films in worker threads


def scene_meter(scene: Scene) -> ShotMeter:
    """One meter for all the landmarks of a scene, shared by the move check and the filmed flight:
    its ray-casting meshes (one per landmark's field grid, for the move check; one of the whole
    scene, for a flight) cost more to build than a landmark's candidates cost to measure. Kept for the last two scenes by what a meter reads of them: the
    structures and the terrain (held, so that their ids stay unique while cached) and the camera."""
    held = (scene.structures, scene.terrain)
    key = (id(scene.structures), id(scene.terrain), scene.settings.camera)
    with _METERS_LOCK:
        found = _METERS.get(key)
        if found is not None and all(a is b for a, b in zip(found[0], held)):
            _METERS.move_to_end(key)
            return found[1]
        meter = ShotMeter(scene)
        _METERS[key] = (held, meter)
        while len(_METERS) > 2:
            _METERS.popitem(last=False)
        return meter
