"""Landmark-centric view quality field Q_m over the viewing space S(m) (paper §4.1, eq. 1; DESIGN §5).

Shot size: the scene's ``shot`` setting (wide, medium, close) sets the target fill, the share of
the frame (the larger of width and height) that the landmark should span: ``SHOT_FILL``.

Maximum viewing distance: where the landmark fills only the target fill / ``FAR_RATIO`` of the
frame. An object of size L at distance d spans L / (2 d tan(fov/2)) of the frame along an axis
with field of view fov, so with h_m the landmark's height and w_m its footprint diameter

    d_max = max(h_m / tan(vfov/2), w_m / tan(hfov/2)) / (2 * fill),

measured from the landmark centre C_m (:func:`~planner.field.saliency.landmark_centre`, the
one centre every stage aims at), and never less than R_m + 2 r_s (R_m: farthest
footprint point from C_m), so that a small landmark keeps an r_s-thick shell of flyable space
around its no-fly zone. (The paper stops at a fill of 2/3: every view it keeps shows the
landmark at least that large, and its best views, which eq. 1 makes the closest, cut it. Here
S(m) reaches beyond the target so that the well-framed views are inside it, not on its rim.)

Viewing space S(m): the ball of radius d_max around C_m, minus every no-fly zone, between h_min
and the ceiling, voxelised on a grid with a voxel centre straight above C_m (symmetric landmarks
get symmetric fields). Voxel edge: cbrt(volume(ball ∩ altitude slab) / TARGET_VOXELS), rounded
up to 0.1 m, i.e. about 12k voxels before the no-fly zones are cut out; settable.

Quality: each voxel's default view (at C_m when above it, else level towards it) is rendered by
:mod:`planner.field.render` and scored by eq. 1 as the share of the landmark's salient surface
the frame composes, times a size term around the target fill (the departure from the paper is
explained there); the field is normalised by its best voxel. Fields are cached on disk
(:mod:`planner.cache`) under a hash of everything they depend on, their code (``FIELD_CODE``) included.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely

from planner import cache as disk_cache
from planner.errors import PlanningError, RequestError
from planner.field.camera import Camera, look_at
from planner.field.occlusion import CELL_M
from planner.field.render import SaliencyRenderer
from planner.field.saliency import landmark_centre, landmark_saliency, landmark_size_m, landmark_structures
from planner.safety import Safety
from planner.scene import Role, Scene, Structure

# code the field's values depend on: an edit to any of it changes the disk key (DESIGN §1)
FIELD_CODE = ("planner.field", "planner.safety", "planner.scene", "planner.terrain")
SHOT_FILL = {"wide": 0.45, "medium": 0.75, "close": 0.95}  # target share of the frame, by shot
FAR_RATIO = 1.6  # S(m) reaches where the landmark fills the target / FAR_RATIO
TARGET_VOXELS = 12_000
MAX_GRID_CELLS = 4_000_000  # a requested voxel size giving a bigger grid is refused (memory, time)
RENDER_SIZE = (32, 18)  # pixels of the z-buffer; the composition weights are tabulated finer
_MEMO_SIZE = 8  # renderers kept in memory for view_quality


@dataclass(frozen=True)
class ViewQualityField:
    """Q_m sampled at voxel centres of S(m); ``scale`` is the raw Q that maps to 1."""

    landmark: str
    grid_origin_m: np.ndarray  # (3,) centre of voxel (0,0,0)
    voxel_m: float
    quality: np.ndarray  # (nx, ny, nz) float32, 0 outside S(m)
    inside: np.ndarray  # (nx, ny, nz) bool, the viewing space S(m)
    centroid_m: np.ndarray  # (3,) C_m, :func:`~planner.field.saliency.landmark_centre`
    max_distance_m: float
    scale: float = 1.0

    def points(self) -> np.ndarray:
        """Voxel centres in S(m), (N,3)."""
        return self.grid_origin_m + self.voxel_m * np.argwhere(self.inside)

    def values(self) -> np.ndarray:
        """Quality at :meth:`points`, (N,)."""
        return self.quality[self.inside]

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Trilinear quality at arbitrary points (K,), over inside voxels only; 0 outside S(m).

        Weights are renormalised over the inside corners, so that points next to a no-fly zone
        (where the best views are) are not dragged towards the zeros inside it. Beyond the grid
        the corners count as 0 (a point a rounding error past the last layer still
        interpolates). See :class:`FieldSampler`, which a caller sampling many times keeps.
        """
        return FieldSampler(self, whole=False).sample(points)

    def sampler(self) -> FieldSampler:
        """The field's grids made ready for many :meth:`sample` calls (not kept on the field: a
        field in the planner's memory cache keeps the size it was put with)."""
        return FieldSampler(self)

    def default_views(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Default view (heading_deg, tilt_deg) at points: at C_m from above, else level towards it."""
        return look_at(points, self.centroid_m)


class FieldSampler:
    """:meth:`ViewQualityField.sample` from grids padded with a layer of zeros, made once.

    One pass over the eight corners gives both sums of the renormalised interpolation: what two
    ``scipy.ndimage.map_coordinates`` (order 1, grid-constant) give, to rounding, at under half
    the cost; each axis is handled as its own column and the corners are flat indices into the
    padded grids (the moves sample a field a hundred thousand times a replan). The padding also
    answers whether a point's nearest voxel is inside: off the grid it is a padding zero. Where
    all eight corners are inside (``whole``: most points, away from S(m)'s edges) the weights'
    sum is the renormalising one and the nearest voxel is inside: only the other points look
    the inside grid up.
    """

    def __init__(self, field: ViewQualityField, whole: bool = True):
        """``whole=False``: no table of whole cells (a sampler used once), every point the general way."""
        self.origin, self.voxel_m = field.grid_origin_m, field.voxel_m
        self.shape = field.inside.shape
        self.quality = np.pad(field.quality.astype(float), 1).ravel()
        self.inside = np.pad(field.inside.astype(float), 1).ravel()
        _, ny, nz = (n + 2 for n in self.shape)
        self.strides = (ny * nz, nz, 1)
        self.corners = [dx * ny * nz + dy * nz + dz for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
        self.whole = None
        if whole:
            inside = self.inside > 0.0
            self.whole = inside.copy()  # a cell (by its corner (0, 0, 0)) with every corner inside
            for off in self.corners[1:]:
                self.whole[:-off] &= inside[off:]
                self.whole[-off:] = False

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Quality at points (K,): :meth:`ViewQualityField.sample`."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        idx, frac, first = [], [], 0  # first: flat index of the padded grid's corner (0, 0, 0)
        for axis, (n, stride) in enumerate(zip(self.shape, self.strides)):
            idx.append((pts[:, axis] - self.origin[axis]) / self.voxel_m)
            low = np.floor(idx[-1])
            frac.append(idx[-1] - low)
            first = first + (np.minimum(np.maximum(low.astype(np.int64), -1), n - 1) + 1) * stride  # ints: no clip's checks
        (gx, fx), (gy, fy), (gz, fz) = ((1.0 - f, f) for f in frac)
        weights = [wxy * wz for wxy in (gx * gy, gx * fy, fx * gy, fx * fy) for wz in (gz, fz)]  # sums' order
        num = None
        for w, off in zip(weights, self.corners):
            q = w * self.quality[off:].take(first)  # 0 outside S(m); the corner's grid shifted
            if num is None:
                num = q
            else:
                num += q
        part = None if self.whole is None else np.flatnonzero(~self.whole.take(first))
        if part is None or 2 * len(part) > len(pts):  # mostly at S(m)'s edges (terrain): the general way
            part = slice(None)
            den, ok = np.empty(len(pts)), np.empty(len(pts), bool)
        else:
            den = weights[0].copy()  # w * 1 at every corner
            for w in weights[1:]:
                den += w
            ok = np.ones(len(pts), bool)
        at, near, sub = first[part], 0, None
        for w, off in zip(weights, self.corners):
            i = w[part] * self.inside[off:].take(at)
            if sub is None:
                sub = i
            else:
                sub += i
        den[part] = sub
        for axis, (n, stride) in enumerate(zip(self.shape, self.strides)):
            near = near + (np.minimum(np.maximum(np.rint(idx[axis][part]).astype(np.int64), -1), n) + 1) * stride
        ok[part] = self.inside.take(near) > 0.0  # beyond the grid: padding
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(ok & (den > 0), num / den, 0.0)


def target_fill(shot: str) -> float:
    """Share of the frame a landmark should span in a shot of this size (RequestError if unknown)."""
    if shot not in SHOT_FILL:
        raise RequestError(f'unknown shot size "{shot}": use one of {", ".join(SHOT_FILL)}')
    return SHOT_FILL[shot]


def max_viewing_distance(diameter_m: float, height_m: float, camera: Camera, fill: float) -> float:
    """Distance at which a landmark of this size fills ``fill`` of the frame (its larger extent)."""
    tan_h = math.tan(math.radians(camera.hfov) / 2.0)
    tan_v = math.tan(math.radians(camera.vfov) / 2.0)
    return max(height_m / tan_v, diameter_m / tan_h) / (2.0 * fill)


def auto_voxel_m(centre_z: float, radius: float, floor_m: float, ceiling_m: float) -> float:
    """Voxel edge giving about TARGET_VOXELS voxels in the ball ∩ altitude slab, up to 0.1 m."""
    lo, hi = np.clip([floor_m - centre_z, ceiling_m - centre_z], -radius, radius)
    volume = math.pi * ((radius**2) * (hi - lo) - (hi**3 - lo**3) / 3.0)  # ∫ π (R² - z²) dz
    return max(0.1, math.ceil(10.0 * (max(volume, 1.0) / TARGET_VOXELS) ** (1.0 / 3.0)) / 10.0)


@dataclass(frozen=True)
class _Setup:
    """What a landmark's field depends on, cheap to compute (no rendering): also its cache key."""

    scene: Scene
    landmark: str
    camera: Camera
    members: tuple[Structure, ...]
    nearby: tuple[Structure, ...]  # every non-ignored structure that can bound S(m) or occlude
    centroid: np.ndarray
    max_distance: float
    voxel: float

    @classmethod
    def of(cls, scene: Scene, landmark: str, voxel_m: float | None) -> _Setup:
        members = landmark_structures(scene, landmark)
        st = scene.settings
        camera = Camera(st.camera, *RENDER_SIZE)
        centroid = landmark_centre(members)
        diameter, height = landmark_size_m(members)
        corners = shapely.get_coordinates([s.footprint for s in members])
        reach = float(np.max(np.hypot(*(corners - centroid[:2]).T)))  # farthest footprint point
        far_fill = target_fill(st.shot) / FAR_RATIO
        d_max = max(max_viewing_distance(diameter, height, camera, far_fill), reach + 2.0 * st.safety_radius_m)
        if voxel_m is None:
            low, high = ground_range(scene, centroid, d_max, landmark)
            voxel = auto_voxel_m(centroid[2], d_max, st.floor_m + low, st.ceiling_m + high)
        elif not voxel_m > 0 or (2.0 * d_max / voxel_m) ** 3 > MAX_GRID_CELLS:
            least = 2.0 * d_max / MAX_GRID_CELLS ** (1.0 / 3.0)
            raise RequestError(f'voxel size {voxel_m:g} m does not fit landmark "{landmark}" (max viewing '
                               f"distance {d_max:.0f} m): use at least {least:.1f} m, or the automatic size")
        else:
            voxel = float(voxel_m)
        return cls(scene, landmark, camera, members, _nearby(scene, centroid, d_max + 1.1 * st.safety_radius_m),
                   centroid, d_max, voxel)

    @cached_property
    def key(self) -> str:
        st = self.scene.settings
        parts = [disk_cache.source_version(*FIELD_CODE), self.landmark,
                 repr((st.safety_radius_m, st.floor_m, st.ceiling_m, st.shot)),
                 repr((st.camera.fov_diag_deg, st.camera.aspect, RENDER_SIZE)), repr(self.voxel)]
        if self.scene.terrain is not None:
            parts.append(self.scene.terrain.digest)
        for tag, group in (("landmark", self.members), ("nearby", self.nearby)):
            parts += [tag, np.array([(s.height_m, s.base_m) for s in group]).tobytes()]
            parts += list(shapely.to_wkb(np.array([s.footprint for s in group], dtype=object)))
        return "field-" + disk_cache.digest(parts)[:32]

    def grid(self) -> tuple[np.ndarray, tuple[int, int, int]]:
        """Origin (3,) and shape of the voxel grid: a centre above C_m, lowest centres at h_min + voxel/2."""
        st, v = self.scene.settings, self.voxel
        n = int(self.max_distance // v)
        low, high = self.ground_range()
        top = min(st.ceiling_m + high, self.centroid[2] + self.max_distance)
        nz = max(0, math.floor((top - st.floor_m - low) / v - 0.5) + 1)
        origin = np.array([self.centroid[0] - n * v, self.centroid[1] - n * v,
                           st.floor_m + low + v / 2.0])
        return origin, (2 * n + 1, 2 * n + 1, nz)


    def ground_range(self) -> tuple[float, float]:
        return ground_range(self.scene, self.centroid, self.max_distance, self.landmark)


def ground_range(scene: Scene, centre: np.ndarray, radius: float, landmark: str) -> tuple[float, float]:
    """Lowest and highest ground (local z) within ``radius`` of ``centre``; 0, 0 on flat ground."""
    t = scene.terrain
    if t is None:
        return 0.0, 0.0
    ground = t.ground(_disk_nodes(t, shapely.Point(*centre[:2]).buffer(radius)))
    ground = ground[np.isfinite(ground)]
    if not len(ground):
        raise PlanningError(f'the elevation model has no data around landmark "{landmark}"')
    return float(ground.min()), float(ground.max())


def _disk_nodes(t, disk) -> np.ndarray:
    """Terrain nodes inside a disk, plus its centre (so the set is never empty)."""
    x0, y0, x1, y1 = disk.bounds
    xs = t.x0 + t.cell * np.arange(np.floor((x0 - t.x0) / t.cell), np.ceil((x1 - t.x0) / t.cell) + 1)
    ys = t.y0 + t.cell * np.arange(np.floor((y0 - t.y0) / t.cell), np.ceil((y1 - t.y0) / t.cell) + 1)
    gx, gy = np.meshgrid(xs, ys)
    inside = shapely.contains_xy(disk, gx.ravel(), gy.ravel())
    c = shapely.get_coordinates(disk.centroid)
    return np.vstack([np.column_stack([gx.ravel()[inside], gy.ravel()[inside]]), c])


def _nearby(scene: Scene, centre: np.ndarray, radius: float) -> tuple[Structure, ...]:
    """Non-ignored structures whose footprint box comes within ``radius`` of ``centre`` in plan."""
    kept = [s for s in scene.structures if s.role is not Role.IGNORED]
    if not kept:
        return ()
    b = shapely.bounds(np.array([s.footprint for s in kept], dtype=object))
    near = (b[:, 0] <= centre[0] + radius) & (b[:, 2] >= centre[0] - radius) & \
           (b[:, 1] <= centre[1] + radius) & (b[:, 3] >= centre[1] - radius)
    return tuple(s for s, n in zip(kept, near) if n)


def make_renderer(setup: _Setup) -> SaliencyRenderer:
    """A fresh renderer of the landmark of ``setup``, with every nearby structure occluding."""
    surface = landmark_saliency(setup.scene, setup.landmark)
    anchor = setup.centroid[:2]
    reach = setup.max_distance + CELL_M + float(np.max(np.hypot(*(surface.points[:, :2] - anchor).T)))
    corners = np.vstack([np.c_[xy, np.full(len(xy), z)] for s in setup.members
                         for xy in (shapely.get_coordinates(shapely.convex_hull(s.footprint)),)
                         for z in (s.base_m, s.height_m)])
    return SaliencyRenderer(surface, setup.camera, setup.nearby, anchor, reach, corners,
                            target_fill(setup.scene.settings.shot), setup.scene.terrain)


_RENDERERS: OrderedDict[str, SaliencyRenderer] = OrderedDict()
_RENDERERS_LOCK = threading.Lock()  # the studio plans in a worker thread


def _renderer(setup: _Setup) -> SaliencyRenderer:
    """The renderer of ``setup``, memoised for a few landmarks so view_quality calls stay cheap."""
    with _RENDERERS_LOCK:
        found = _RENDERERS.get(setup.key)
        if found is not None:
            _RENDERERS.move_to_end(setup.key)
            return found
    made = make_renderer(setup)
    with _RENDERERS_LOCK:
        _RENDERERS[setup.key] = made
        while len(_RENDERERS) > _MEMO_SIZE:
            _RENDERERS.popitem(last=False)
    return made


def compute_field(scene: Scene, landmark: str, safety: Safety | None = None, *, voxel_m: float | None = None,
                  cache: bool = True) -> ViewQualityField:
    """The view quality field of ``landmark`` (RequestError if unknown), from the disk cache when it can.

    ``safety`` must describe this scene's no-fly zones (default: built from the structures near
    the landmark, which is all S(m) can touch).
    """
    setup = _Setup.of(scene, landmark, voxel_m)
    if cache and (hit := disk_cache.load(setup.key)) is not None:
        return _from_arrays(landmark, hit)
    field = _compute(setup, safety)
    if cache:
        disk_cache.save(setup.key, _to_arrays(field))
    return field


def field_key(scene: Scene, landmark: str, voxel_m: float | None = None) -> str:
    """The disk cache key :func:`compute_field` stores the landmark's field under."""
    return _Setup.of(scene, landmark, voxel_m).key


def view_quality(scene: Scene, landmark: str, positions: np.ndarray, heading_deg: np.ndarray,
                 tilt_deg: np.ndarray, safety: Safety | None = None) -> np.ndarray:
    """Q_m (N,) of arbitrary poses, normalised like the landmark's field (may exceed 1 for a pose
    better than every voxel's default view)."""
    field = compute_field(scene, landmark, safety)
    raw = _renderer(_Setup.of(scene, landmark, field.voxel_m)).raw_quality(positions, heading_deg, tilt_deg)
    return raw / field.scale


def _compute(setup: _Setup, safety: Safety | None) -> ViewQualityField:
    st = setup.scene.settings
    if safety is None:
        safety = Safety(setup.nearby, radius_m=st.safety_radius_m, floor_m=st.floor_m, ceiling_m=st.ceiling_m,
                        terrain=setup.scene.terrain)
    origin, shape = setup.grid()
    idx = np.indices(shape).reshape(3, -1).T
    pts = origin + setup.voxel * idx
    near = np.linalg.norm(pts - setup.centroid, axis=1) <= setup.max_distance
    idx, pts = idx[near], pts[near]
    ok = safety.flyable(pts)
    idx, pts = idx[ok], pts[ok]
    if len(pts) == 0:
        raise PlanningError(f'landmark "{setup.landmark}" has no flyable viewing space within '
                            f"{setup.max_distance:.0f} m (no-fly zones, floor or ceiling cover it all)")
    heading, tilt = look_at(pts, setup.centroid)
    raw = _renderer(setup).raw_quality(pts, heading, tilt)
    scale = float(raw.max()) if raw.max() > 0 else 1.0
    quality = np.zeros(shape, dtype=np.float32)
    inside = np.zeros(shape, dtype=bool)
    quality[tuple(idx.T)] = raw / scale
    inside[tuple(idx.T)] = True
    return ViewQualityField(setup.landmark, origin, setup.voxel, quality, inside, setup.centroid,
                            setup.max_distance, scale)


def _to_arrays(f: ViewQualityField) -> dict[str, np.ndarray]:
    return {"grid_origin_m": f.grid_origin_m, "voxel_m": np.float64(f.voxel_m), "quality": f.quality,
            "inside": f.inside, "centroid_m": f.centroid_m, "max_distance_m": np.float64(f.max_distance_m),
            "scale": np.float64(f.scale)}


def _from_arrays(landmark: str, a: dict[str, np.ndarray]) -> ViewQualityField:
    return ViewQualityField(landmark, a["grid_origin_m"], float(a["voxel_m"]), a["quality"], a["inside"],
                            a["centroid_m"], float(a["max_distance_m"]), float(a["scale"]))
