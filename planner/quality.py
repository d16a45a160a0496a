"""Landmark-centric view quality field Q_m over the viewing space S(m) (paper §4.1, eq. 1; DESIGN §5).

Viewing space. The maximum viewing distance is where the landmark still fills ``FILL_FRACTION``
(2/3) of the frame. An object of size L at distance d spans L / (2 d tan(fov/2)) of the frame
along an axis with field of view fov, so

    d_max = max(h_m / tan(vfov/2), w_m / tan(hfov/2)) * 1 / (2 * 2/3)          (h_m: height,
                                                                                 w_m: footprint diameter)

measured from the landmark centroid C_m, and never less than R_m + 2 r_s (R_m: farthest
footprint point from C_m) so that a small landmark keeps an r_s-thick shell of flyable space
around its no-fly zone. S(m) is the ball of radius d_max around C_m, minus every no-fly zone,
between h_min and the ceiling, voxelised on a grid with a voxel centre straight above C_m (so
symmetric landmarks get symmetric fields). The voxel edge is chosen so that the ball-slab volume
holds about ``TARGET_VOXELS`` voxels: voxel = cbrt(volume(ball ∩ altitude slab) / TARGET_VOXELS),
rounded up to 0.1 m.

Quality. Each voxel is rendered with its default view (at C_m when above it, else level towards
it): the landmark's saliency-carrying surface samples (:mod:`planner.saliency`) are projected,
back faces culled, samples whose line of sight is blocked by any structure (other buildings and
the landmark itself, :mod:`planner.occlusion`) dropped, and the rest z-buffered at the render
resolution so that hidden samples do not count. Each visible sample adds saliency x composition
weight x the solid angle it subtends, a (n . (c - p)) / |c - p|^3: the sum over pixels of
I_m(v) . I^w (eq. 1) with every pixel weighted by its solid angle, so that neither the holes of
point splatting nor the rectilinear lens' stretching of the frame's borders count as content.
The weight map is tabulated finer than the render. Q is scaled to a fraction of the frame (in
centre-pixel units) and normalised by the best voxel of the field.
"""

from __future__ import annotations

import math
import os
import threading
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely
from scipy.ndimage import map_coordinates

from planner import cache as disk_cache
from planner.camera import Camera, look_at
from planner.errors import PlanningError, RequestError
from planner.occlusion import CELL_M, HorizonOcclusion, probe_clusters
from planner.saliency import SalientSurface, landmark_saliency, landmark_size_m, landmark_structures
from planner.safety import Safety
from planner.scene import Role, Scene, Structure

CODE_VERSION = "view-quality-1"  # bump whenever the field's values change for the same inputs
FILL_FRACTION = 2.0 / 3.0
TARGET_VOXELS = 12_000
MAX_GRID_CELLS = 4_000_000  # a requested voxel size giving a bigger grid is refused (memory, time)
RENDER_SIZE = (32, 18)
PROBES = 64  # about this many occlusion probes per landmark (more where faces turn); samples inherit theirs
CHUNK_PAIRS = 64_000  # (voxel, sample) pairs rendered at once: temporaries stay in the CPU cache
WORKERS = min(4, os.cpu_count() or 1)
NEAR_M = 1.0
BASE_WEIGHT = 0.1  # composition weight anywhere in the frame, so "in frame" beats "out of frame"
CENTRE_SIGMA = 0.15  # centre blob of I^w, in frame heights
LINE_SIGMA = 0.05  # rule-of-thirds lines of I^w, in frame heights


@dataclass(frozen=True)
class ViewQualityField:
    """Q_m sampled at voxel centres of S(m); ``scale`` is the raw Q that maps to 1."""

    landmark: str
    grid_origin_m: np.ndarray  # (3,) centre of voxel (0,0,0)
    voxel_m: float
    quality: np.ndarray  # (nx, ny, nz) float32, 0 outside S(m)
    inside: np.ndarray  # (nx, ny, nz) bool, the viewing space S(m)
    centroid_m: np.ndarray  # (3,) C_m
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
        (where the best views are) are not dragged towards the zeros inside it.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        idx = ((pts - self.grid_origin_m) / self.voxel_m).T
        num = map_coordinates(self.quality.astype(float), idx, order=1, mode="constant", cval=0.0)
        den = map_coordinates(self.inside.astype(float), idx, order=1, mode="constant", cval=0.0)
        near = np.rint(idx).astype(np.int64)
        shape = np.array(self.inside.shape)[:, None]
        ok = np.all((near >= 0) & (near < shape), axis=0)
        ok[ok] = self.inside[tuple(near[:, ok])]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(ok & (den > 0), num / den, 0.0)

    def default_views(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Default view (heading_deg, tilt_deg) at points: at C_m from above, else level towards it."""
        return look_at(points, self.centroid_m)


def max_viewing_distance(diameter_m: float, height_m: float, camera: Camera) -> float:
    """Distance at which a landmark of this size still fills FILL_FRACTION of the frame."""
    tan_h = math.tan(math.radians(camera.hfov) / 2.0)
    tan_v = math.tan(math.radians(camera.vfov) / 2.0)
    return max(height_m / tan_v, diameter_m / tan_h) / (2.0 * FILL_FRACTION)


def landmark_centroid(structures: Sequence[Structure]) -> np.ndarray:
    """Volume-weighted centroid C_m of a group of prisms."""
    vols, cents = [], []
    for s in structures:
        c = s.footprint.centroid
        vols.append(s.footprint.area * max(s.height_m - s.base_m, 1e-6))
        cents.append((c.x, c.y, (s.base_m + s.height_m) / 2.0))
    return np.average(np.array(cents), axis=0, weights=np.array(vols))


def auto_voxel_m(centre_z: float, radius: float, floor_m: float, ceiling_m: float) -> float:
    """Voxel edge giving about TARGET_VOXELS voxels in the ball ∩ altitude slab, up to 0.1 m."""
    lo, hi = np.clip([floor_m - centre_z, ceiling_m - centre_z], -radius, radius)
    volume = math.pi * ((radius**2) * (hi - lo) - (hi**3 - lo**3) / 3.0)  # ∫ π (R² - z²) dz
    return max(0.1, math.ceil(10.0 * (max(volume, 1.0) / TARGET_VOXELS) ** (1.0 / 3.0)) / 10.0)


def composition_weights(x: np.ndarray, y: np.ndarray, aspect: float) -> np.ndarray:
    """Composition weight map I^w (Fig. 5 top) at normalised image coordinates x, y in [0, 1].

    A Gaussian blob at the centre and Gaussian ridges on the rule-of-thirds lines, distances in
    frame heights so that the blob is round; BASE_WEIGHT elsewhere in the frame.
    """
    dx, dy = (x - 0.5) * aspect, y - 0.5
    w = np.exp(-(dx * dx + dy * dy) / (2.0 * CENTRE_SIGMA**2))
    for third in (1.0 / 3.0, 2.0 / 3.0):
        w = np.maximum(w, np.exp(-((x - third) * aspect) ** 2 / (2.0 * LINE_SIGMA**2)))
        w = np.maximum(w, np.exp(-((y - third) ** 2) / (2.0 * LINE_SIGMA**2)))
    return np.maximum(w, BASE_WEIGHT)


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
        centroid = landmark_centroid(members)
        diameter, height = landmark_size_m(members)
        corners = shapely.get_coordinates([s.footprint for s in members])
        reach = float(np.max(np.hypot(*(corners - centroid[:2]).T)))  # farthest footprint point
        d_max = max(max_viewing_distance(diameter, height, camera), reach + 2.0 * st.safety_radius_m)
        if voxel_m is None:
            voxel = auto_voxel_m(centroid[2], d_max, st.floor_m, st.ceiling_m)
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
        parts = [CODE_VERSION, self.landmark, repr((st.safety_radius_m, st.floor_m, st.ceiling_m)),
                 repr((st.camera.fov_diag_deg, st.camera.aspect, RENDER_SIZE)), repr(self.voxel)]
        for tag, group in (("landmark", self.members), ("nearby", self.nearby)):
            parts += [tag, np.array([(s.height_m, s.base_m) for s in group]).tobytes()]
            parts += list(shapely.to_wkb(np.array([s.footprint for s in group], dtype=object)))
        return "field-" + disk_cache.digest(parts)[:32]

    def grid(self) -> tuple[np.ndarray, tuple[int, int, int]]:
        """Origin (3,) and shape of the voxel grid: a centre above C_m, lowest centres at h_min + voxel/2."""
        st, v = self.scene.settings, self.voxel
        n = int(self.max_distance // v)
        top = min(st.ceiling_m, self.centroid[2] + self.max_distance)
        nz = max(0, int(math.floor((top - st.floor_m) / v - 0.5)) + 1)
        origin = np.array([self.centroid[0] - n * v, self.centroid[1] - n * v, st.floor_m + v / 2.0])
        return origin, (2 * n + 1, 2 * n + 1, nz)


def _nearby(scene: Scene, centre: np.ndarray, radius: float) -> tuple[Structure, ...]:
    """Non-ignored structures whose footprint box comes within ``radius`` of ``centre`` in plan."""
    kept = [s for s in scene.structures if s.role is not Role.IGNORED]
    if not kept:
        return ()
    b = shapely.bounds(np.array([s.footprint for s in kept], dtype=object))
    near = (b[:, 0] <= centre[0] + radius) & (b[:, 2] >= centre[0] - radius) & \
           (b[:, 1] <= centre[1] + radius) & (b[:, 3] >= centre[1] - radius)
    return tuple(s for s, n in zip(kept, near) if n)


class _Renderer:
    """Renders a landmark's saliency from many poses at once and returns raw Q (eq. 1)."""

    LUT = 8  # composition weights tabulated at 8x the render resolution

    def __init__(self, setup: _Setup):
        self.camera = setup.camera
        self.surface: SalientSurface = landmark_saliency(setup.scene, setup.landmark)
        s = self.surface
        probe_spacing = math.sqrt(float(s.area_m2.sum()) / PROBES)
        probes, normals, self.probe_of = probe_clusters(s.points, s.normals, probe_spacing, setup.centroid[:2])
        reach = setup.max_distance + float(np.max(np.hypot(*(probes[:, :2] - setup.centroid[:2]).T)))
        # probes sit one height-map cell off the surface, so the landmark itself occludes only
        # what it really hides (the far wing of an L, a podium behind its tower)
        self.occlusion = HorizonOcclusion(setup.nearby, probes + CELL_M * normals, reach)
        homogeneous = np.vstack([s.points.T, np.ones(len(s.points))])  # (4,S)
        planes = np.vstack([s.normals.T, -np.einsum("ij,ij->i", s.normals, s.points)])  # n . c - n . p
        self.rhs = np.vstack([homogeneous, planes]).astype(np.float32)  # (8,S)
        self.value = (s.saliency * s.area_m2).astype(np.float32)  # per sample, before projection
        w, h, k = self.camera.width, self.camera.height, self.LUT
        gx, gy = np.meshgrid((np.arange(w * k) + 0.5) / (w * k), (np.arange(h * k) + 0.5) / (h * k))
        self.weights = composition_weights(gx, gy, self.camera.spec.aspect).astype(np.float32).ravel()

    def raw_quality(self, positions: np.ndarray, heading_deg: np.ndarray, tilt_deg: np.ndarray) -> np.ndarray:
        """Unnormalised Q (N,) of N poses, rendered in chunks that keep temporaries in cache."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        ext = Camera.extrinsics(pos, heading_deg, tilt_deg)
        step = max(1, CHUNK_PAIRS // len(self.value))
        chunks = [slice(a, a + step) for a in range(0, len(pos), step)]

        def render(c: slice) -> np.ndarray:
            return self._render(pos[c], ext[c])

        if WORKERS == 1 or len(chunks) == 1:
            return np.concatenate([np.zeros(0), *map(render, chunks)])
        with ThreadPoolExecutor(WORKERS) as pool:  # numpy releases the GIL in the heavy loops
            return np.concatenate([np.zeros(0), *pool.map(render, chunks)])

    def _render(self, pos: np.ndarray, ext: np.ndarray) -> np.ndarray:
        """Raw Q of V poses (positions, extrinsics): cull, occlude, z-buffer, weight and sum."""
        cam, n_views, n_samples = self.camera, len(pos), len(self.value)
        w, h, k = cam.width, cam.height, self.LUT
        fx, fy = cam.focal_px
        # one stacked (V,4,8) x (8,S) product gives right, up, depth and n . (c - p) per pair;
        # stacked matmul stays single-threaded, where OpenBLAS threads on one flat thin product
        # are slower than no threads at all, badly so when other processes share the cores
        lhs = np.zeros((n_views, 4, 8), dtype=np.float32)
        lhs[:, :3, :4] = ext
        lhs[:, 3, 4:7] = pos
        lhs[:, 3, 7] = 1.0
        cam_xyzf = lhs @ self.rhs
        x, y, z, facing = cam_xyzf[:, 0], cam_xyzf[:, 1], cam_xyzf[:, 2], cam_xyzf[:, 3]
        ok = (z > NEAR_M) & (facing > 0)
        ok &= np.abs(x) < z * np.float32(0.9999 * w / 2.0 / fx)  # strictly inside the frame
        ok &= np.abs(y) < z * np.float32(0.9999 * h / 2.0 / fy)
        ok &= self.occlusion.visible(pos)[:, self.probe_of]
        flat = np.flatnonzero(ok)
        view = flat // n_samples
        sample = flat - view * n_samples
        at = flat + 3 * n_samples * view  # index of the pair's right coordinate in cam_xyzf
        values = cam_xyzf.ravel()
        z = values[at + 2 * n_samples]
        right, up = values[at], values[at + n_samples]
        inv = np.float32(1.0) / z
        col = ((right * inv) * np.float32(fx * k) + np.float32(w * k / 2.0)).astype(np.int64)
        row = ((up * inv) * np.float32(-fy * k) + np.float32(h * k / 2.0)).astype(np.int64)
        pixel = (view * h + row // k) * w + col // k
        zbuf = np.full(n_views * w * h, np.inf, dtype=np.float32)
        np.minimum.at(zbuf, pixel, z)
        # a surface at a grazing angle spans about a pixel footprint of depth within one pixel
        shown = z <= zbuf[pixel] * np.float32(1.0 + 4.0 / fx) + np.float32(self.surface.spacing_m)
        # solid angle a (n . (c - p)) / |c - p|^3, times saliency and I^w
        dist2 = right * right + up * up + z * z
        solid = values[at + 3 * n_samples] / (dist2 * np.sqrt(dist2))
        contrib = solid * self.value[sample] * self.weights[row * (w * k) + col]
        return np.bincount(view, contrib * shown, minlength=n_views) * (fx * fy / (w * h))


_RENDERERS: OrderedDict[str, _Renderer] = OrderedDict()
_RENDERERS_LOCK = threading.Lock()  # the studio plans in a worker thread


def _renderer(setup: _Setup) -> _Renderer:
    """The renderer of ``setup``, memoised for a few landmarks so view_quality calls stay cheap."""
    with _RENDERERS_LOCK:
        found = _RENDERERS.get(setup.key)
        if found is not None:
            _RENDERERS.move_to_end(setup.key)
            return found
    made = _Renderer(setup)
    with _RENDERERS_LOCK:
        _RENDERERS[setup.key] = made
        while len(_RENDERERS) > 8:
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
        safety = Safety(setup.nearby, radius_m=st.safety_radius_m, floor_m=st.floor_m, ceiling_m=st.ceiling_m)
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
