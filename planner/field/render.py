"""Low-resolution renders of a landmark's saliency, scored by composition (paper §4.1, eq. 1, Fig. 5).

For many camera poses at once, the landmark's saliency-carrying surface samples
(:mod:`planner.field.saliency`) are projected, back faces culled, samples whose line of sight is
blocked by any structure (other buildings and the landmark itself, :mod:`planner.field.occlusion`)
dropped, and the rest z-buffered at the render resolution so that hidden samples do not count.
Each visible sample adds saliency x composition weight x the solid angle it subtends,
a (n . (c - p)) / |c - p|^3: the sum over pixels of I_m(v) . I^w (eq. 1) with every pixel
weighted by its solid angle, so that neither the holes of point splatting nor the rectilinear
lens' stretching of the frame's borders count as content. The weight map is read from tables
blurred to each sample's projected footprint (mip levels) and reaching past the frame border,
so that a sample crossing a thirds line or the border changes the score smoothly.

Departure from the paper (issue 10): eq. 1 as a plain sum grows with the landmark's apparent
size, so its best views are the closest ones, where every frame is a wall cut by all four
borders. Here the sum is divided by the same sum over *every* camera-facing sample in front of
the camera, in the frame or not, hidden or not, unweighted: the share of the salient surface the
camera faces that the frame shows unoccluded, weighted by where it lands (centre and thirds
lines count 1, the rest of the frame BASE_WEIGHT, outside 0). Cutting the landmark at the border
or hiding it behind a neighbour lowers that share. What the share cannot see is size (a speck
in the centre scores like a well-filled frame), so it is multiplied by a size term on the
landmark's apparent extent, ``fill``: the larger of its projected width and height as a share of
the frame's, a log-normal bump around the shot's target fill (:func:`size_weight`); a sample
behind the camera makes the extent unbounded and the size term 0. A landmark half hidden by a
neighbour is a poor shot even where what shows is well composed, so the visible share of the
in-frame camera-facing salient surface counts OCCLUSION_POWER more times (squared).

Everything is vectorised over (pose, sample) pairs, in chunks small enough for the CPU cache.
"""

from __future__ import annotations

import functools
import math
import os
import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from planner.field.camera import Camera
from planner.field.occlusion import CELL_M, HorizonOcclusion, probe_clusters
from planner.field.saliency import SalientSurface
from planner.scene import Structure
from planner.terrain import Terrain

PROBES = 64  # about this many occlusion probes per landmark (more where faces turn)
CHUNK_PAIRS = 64_000  # (pose, sample) pairs rendered at once: temporaries stay in the CPU cache
WORKERS = min(4, os.cpu_count() or 1)
NEAR_M = 1.0
_SINGLE_THREAD_MADDS = 200_000  # see _single_thread_product
WEIGHT_LUT = 8  # composition weights tabulated at 8x the render resolution (a power of 2)
_LUT_SHIFT = WEIGHT_LUT.bit_length() - 1  # table cell >> this = pixel
MARGIN_PX = 3  # render and tables reach this many pixels beyond the frame, where the weight is 0
BLUR_LEVELS = (0.0125, 0.025, 0.05, 0.1, 0.2)  # blur of each table, in frame heights (mip levels)
BASE_WEIGHT = 0.1  # composition weight anywhere in the frame, so "in frame" beats "out of frame"
CENTRE_SIGMA = 0.15  # centre blob of I^w, in frame heights
LINE_SIGMA = 0.05  # rule-of-thirds lines of I^w, in frame heights
OCCLUSION_POWER = 2  # the visible share counts once in ``framed`` and this many times more
FILL_SIGMA = 0.35  # width of the size term in log fill: at 1.4x or 0.7x the target it is 0.6


def size_weight(fill: np.ndarray, target: float) -> np.ndarray:
    """Size term of the view quality: exp(-(ln(fill / target))^2 / (2 FILL_SIGMA^2)), 0 when
    the extent is unbounded (part of the landmark behind the camera) or empty."""
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.exp(-0.5 * (np.log(np.asarray(fill, float) / target) / FILL_SIGMA) ** 2)
    return np.where(np.isfinite(fill) & (np.asarray(fill) > 0), g, 0.0)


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
class ViewTerms:
    """What the quality of N views is made of, each (N,)."""

    framed: np.ndarray  # eq. 1: saliency x I^w x solid angle over the unoccluded samples shown
    facing: np.ndarray  # saliency x solid angle over every camera-facing sample in front
    fill: np.ndarray  # apparent extent: share of the frame spanned (inf: part behind the camera)
    visible: np.ndarray  # share of the in-frame camera-facing salient surface not hidden


class SaliencyRenderer:
    """Raw Q (eq. 1, framed share times size term) of a landmark's ``surface`` seen by ``camera``
    among ``occluders``, for a shot that fills ``target_fill`` of the frame; ``corners`` (K,3)
    bound the landmark (its prisms' corners), for its apparent extent.

    ``occluders`` must include the landmark's own structures; occlusion horizons reach
    ``reach_m`` from the landmark, and occlusion probes are aligned on ``anchor_xy``.
    """

    def __init__(self, surface: SalientSurface, camera: Camera, occluders: Sequence[Structure],
                 anchor_xy: np.ndarray, reach_m: float, corners: np.ndarray, target_fill: float,
                 terrain: Terrain | None = None):
        self.camera = camera
        self.target_fill = target_fill
        corners = _hull_vertices(np.asarray(corners, float).reshape(-1, 3))
        self.outline = np.vstack([corners.T, np.ones(len(corners))])  # (4,K)
        self.surface = surface
        s = surface
        probe_spacing = math.sqrt(float(s.area_m2.sum()) / PROBES)
        probes, normals, self.probe_of = probe_clusters(s.points, s.normals, probe_spacing, anchor_xy)
        # probes sit one height-map cell off the surface, so the landmark itself occludes only
        # what it really hides (the far wing of an L, a podium behind its tower)
        self.occlusion = HorizonOcclusion(occluders, probes + CELL_M * normals, reach_m, terrain=terrain)
        homogeneous = np.vstack([s.points.T, np.ones(len(s.points))])  # (4,S)
        planes = np.vstack([s.normals.T, -np.einsum("ij,ij->i", s.normals, s.points)])  # n . c - n . p
        squares = (s.points**2).sum(axis=1)[None]  # |p|^2
        # C order: the product with it is 1.7x faster than with the F order vstack gives
        self.rhs = np.ascontiguousarray(np.vstack([homogeneous, planes, squares]), dtype=np.float32)  # (9,S)
        self.value = (s.saliency * s.area_m2).astype(np.float32)  # per sample, before projection
        self.weights = _weight_tables(camera)
        # depths below which a sample's footprint picks the next blurrier table (see _render)
        self.level_depths = (0.29 * s.spacing_m * camera.focal_px[1] / camera.height
                             / _LEVEL_EDGES).astype(np.float32)

    def raw_quality(self, positions: np.ndarray, heading_deg: np.ndarray, tilt_deg: np.ndarray) -> np.ndarray:
        """Unnormalised Q (N,) of N poses: framed share x size term x visible share squared."""
        t = self.terms(positions, heading_deg, tilt_deg)
        with np.errstate(divide="ignore", invalid="ignore"):
            share = np.where(t.facing > 0, t.framed / t.facing, 0.0)
        return share * size_weight(t.fill, self.target_fill) * t.visible**OCCLUSION_POWER

    def terms(self, positions: np.ndarray, heading_deg: np.ndarray, tilt_deg: np.ndarray) -> ViewTerms:
        """The :class:`ViewTerms` of N poses, rendered chunk by chunk on all cores."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        if len(pos) == 0:
            return ViewTerms(*(np.zeros(0) for _ in range(4)))
        ext = Camera.extrinsics(pos, heading_deg, tilt_deg)
        step = max(1, CHUNK_PAIRS // len(self.value))
        chunks = [slice(a, a + step) for a in range(0, len(pos), step)]

        def render(c: slice) -> np.ndarray:
            return self._render(pos[c], ext[c])

        if WORKERS == 1 or len(chunks) == 1:
            parts = list(map(render, chunks))
        else:
            parts = list(_workers().map(render, chunks))  # numpy releases the GIL in the heavy loops
        return ViewTerms(*(np.concatenate([p[i] for p in parts]) for i in range(4)))

    def _render(self, pos: np.ndarray, ext: np.ndarray) -> tuple[np.ndarray, ...]:
        """The view terms of V poses (positions, extrinsics): cull, occlude, z-buffer, weight
        and sum; the same over all camera-facing salient surface; the extent; the visible share."""
        cam, n_views, n_samples = self.camera, len(pos), len(self.value)
        w, h, k = cam.width, cam.height, WEIGHT_LUT
        fx, fy = cam.focal_px
        # a (V,5,9) x (9,S) product gives right, up, depth, n . (c - p) and |c - p|^2 per pair
        lhs = np.zeros((n_views, 5, 9), dtype=np.float32)
        lhs[:, :3, :4] = ext
        lhs[:, 3, 4:7] = pos
        lhs[:, 3, 7] = 1.0
        lhs[:, 4, :3] = -2.0 * pos
        lhs[:, 4, 3] = (pos * pos).sum(axis=1)
        lhs[:, 4, 8] = 1.0
        product = _single_thread_product(lhs.reshape(-1, 9), self.rhs)  # (V*5,S)
        x, y, z, facing, dist2 = product.reshape(n_views, 5, -1).transpose(1, 0, 2)  # (V,S) each
        wide, high = w + 2 * MARGIN_PX, h + 2 * MARGIN_PX  # the render with its margin
        ok = (z > NEAR_M) & (facing > 0)
        # the denominator: every camera-facing sample in front, in the frame or not, hidden or not
        solid_all = np.sqrt(dist2)  # facing / dist2^1.5 in place: one temporary less per pass
        solid_all *= dist2
        np.divide(facing, solid_all, out=solid_all)
        solid_all[~ok] = 0.0
        whole = solid_all @ self.value
        ok &= np.abs(x) < z * np.float32(0.9999 * wide / 2.0 / fx)
        ok &= np.abs(y) < z * np.float32(0.9999 * high / 2.0 / fy)
        in_frame = (solid_all * ok) @ self.value
        ok &= self.occlusion.visible(pos)[:, self.probe_of]
        unoccluded = (solid_all * ok) @ self.value
        # the unoccluded pairs in the frame, view by view, gathered by flat index (a boolean
        # mask over the product's strided rows costs several times more, once per quantity)
        pair = np.flatnonzero(ok)
        counts = np.diff(np.searchsorted(pair, n_samples * np.arange(n_views + 1)))  # pairs by view
        view = np.repeat(np.arange(n_views, dtype=np.int64), counts)
        right = pair + (4 * n_samples) * view  # the pair's right coordinate in the product
        flat = product.ravel()
        depth, solid = flat.take(right + 2 * n_samples), solid_all.ravel().take(pair)
        value = self.value.take(pair - n_samples * view)
        inv = np.float32(1.0) / depth
        col = ((flat.take(right) * inv) * np.float32(fx * k) + np.float32(wide * k / 2.0)).astype(np.int32)  # table cell
        row = ((flat.take(right + n_samples) * inv) * np.float32(-fy * k) + np.float32(high * k / 2.0)).astype(np.int32)
        # >> floors like //; as intp, an index for both uses below that is cast once
        pixel = ((view.astype(np.int32) * high + (row >> _LUT_SHIFT)) * wide + (col >> _LUT_SHIFT)).astype(np.intp)
        zbuf = np.full(n_views * wide * high, np.inf, dtype=np.float32)
        np.minimum.at(zbuf, pixel, depth)
        # a surface at a grazing angle spans about a pixel footprint of depth within one pixel
        shown = depth <= zbuf.take(pixel) * np.float32(1.0 + 4.0 / fx) + np.float32(self.surface.spacing_m)
        # the sample's footprint (a box of side spacing: sigma = side / sqrt(12), in frame heights
        # 0.29 spacing fy / (h z)) picks the table blurred as much, so that narrow thirds lines
        # and the frame border do not alias; footprints shrink with depth, hence depth thresholds
        level = np.zeros(len(depth), dtype=np.int8)
        for edge in self.level_depths:
            level += (depth < edge).view(np.int8)
        table = self.weights
        weight = table.ravel().take((level.astype(np.int32) * table.shape[1] + row) * table.shape[2] + col)
        # solid angle a (n . (c - p)) / |c - p|^3, times saliency and I^w, in place
        framed = solid * value
        framed *= weight
        framed *= shown
        framed = _sum_by_view(framed, counts)
        with np.errstate(divide="ignore", invalid="ignore"):
            visible = np.where(in_frame > 0, unoccluded / in_frame, 0.0)
        return framed, whole, self._fill(ext), visible

    def _fill(self, ext: np.ndarray) -> np.ndarray:
        """Apparent extent (V,) from the outline's corners: the larger of the projected width and
        height as shares of the frame's; inf when a corner is not in front of the camera."""
        fx, fy = self.camera.focal_px
        # one flat (3V,4) x (4,K) product, not V stacked ones; corners along rows, so that the
        # extremes are K - 1 whole-row maxima rather than V reductions of K values each
        corner = np.ascontiguousarray((ext.reshape(-1, 4) @ self.outline).T)  # (K,3V)
        x, y, z = corner[:, 0::3], corner[:, 1::3], corner[:, 2::3]  # (K,V) each
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = x / z, y / z  # only views with every corner in front are kept
        span_u = np.maximum.reduce(u, axis=0) - np.minimum.reduce(u, axis=0)
        span_v = np.maximum.reduce(v, axis=0) - np.minimum.reduce(v, axis=0)
        fill = np.maximum(span_u * (fx / self.camera.width), span_v * (fy / self.camera.height))
        return np.where(np.logical_and.reduce(z > NEAR_M, axis=0), fill, np.inf)


_WORKERS: dict[int, ThreadPoolExecutor] = {}  # by the nice value of the threads that use them
_WORKERS_LOCK = threading.Lock()


def _workers() -> ThreadPoolExecutor:
    """WORKERS render threads shared by every renderer called at the caller's CPU priority.

    Renderers used at once (the planner's and the studio's field warmer, each on its own
    thread) queue their chunks on a pool rather than each starting WORKERS threads, so the
    cores are not oversubscribed. A pool's threads are started by its callers and so inherit
    their nice value (Linux): background work at a low priority (the studio's field warmer)
    keeps its own pool and does not take the planner's, nor lend it its priority.
    """
    try:
        nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    except (AttributeError, OSError):
        nice = 0
    with _WORKERS_LOCK:
        if nice not in _WORKERS:
            _WORKERS[nice] = ThreadPoolExecutor(WORKERS, thread_name_prefix=f"flyby-render-nice{nice}")
        return _WORKERS[nice]


def _single_thread_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b for a thin b, in row blocks small enough that OpenBLAS keeps each on this thread.

    OpenBLAS threads a gemm above 65536 x 4 multiply-adds; on a flat thin product its threads
    are slower than none, badly so when other processes share the cores, and one (V,5,9) stacked
    product is 2x slower again (a gemm call per pose).
    """
    rows = max(1, _SINGLE_THREAD_MADDS // (a.shape[1] * b.shape[1]))
    out = np.empty((a.shape[0], b.shape[1]), dtype=np.result_type(a, b))
    for i in range(0, a.shape[0], rows):
        np.matmul(a[i:i + rows], b, out=out[i:i + rows])
    return out


def _hull_vertices(points: np.ndarray) -> np.ndarray:
    """The vertices of the convex hull of ``points`` (K,3), else all of them (a flat set).

    A perspective projection of points in front of the camera keeps their convex hull, so the
    extremes of the projected outline are projections of hull vertices: the extent of a many-part
    landmark (St Paul's: ~3000 prism corners, ~100 hull vertices) costs a few corners per view.
    """
    try:
        return points[ConvexHull(points).vertices]
    except QhullError:
        return points


def _sum_by_view(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Sums of consecutive runs of ``values``, ``counts`` (V,) long each (0 for an empty run)."""
    if len(values) == 0:
        return np.zeros(len(counts))
    starts = np.cumsum(counts) - counts
    sums = np.add.reduceat(values, np.minimum(starts, len(values) - 1)).astype(float)
    return np.where(counts > 0, sums, 0.0)


_LEVEL_EDGES = np.sqrt(np.array(BLUR_LEVELS[:-1]) * np.array(BLUR_LEVELS[1:]))  # geometric midpoints


@functools.lru_cache(maxsize=4)
def _weight_tables(camera: Camera) -> np.ndarray:
    """I^w tabulated over the frame plus MARGIN_PX, once per blur level: (levels, rows, cols) float32.

    The same for every landmark filmed by one camera, so made once (read-only).
    """
    w, h, k = camera.width, camera.height, WEIGHT_LUT
    cols, rows = (w + 2 * MARGIN_PX) * k, (h + 2 * MARGIN_PX) * k
    gx = ((np.arange(cols) + 0.5) / k - MARGIN_PX) / w
    gy = ((np.arange(rows) + 0.5) / k - MARGIN_PX) / h
    gx, gy = np.meshgrid(gx, gy)
    frame = (gx >= 0) & (gx <= 1) & (gy >= 0) & (gy <= 1)
    base = np.where(frame, composition_weights(gx, gy, camera.spec.aspect), 0.0).astype(np.float32)
    tables = np.stack([cv2.GaussianBlur(base, (0, 0), s * h * k, borderType=cv2.BORDER_CONSTANT)
                       for s in BLUR_LEVELS])
    tables.flags.writeable = False
    return tables
