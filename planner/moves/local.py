"""Field-guided local camera moves around one landmark (paper §4.2, Fig. 6, 7, 11, eqs. 2–5).

The viewing space is cut into S radial sectors (aligned with the landmark's dominant axis) times
L layers, plus two top layers of S cells each above the landmark's no-fly zone: up to
(L + 2) x S = 28 cells in S + 1 = 5 regions, and K <= 5 candidates; without the top region
20 cells in 4 regions and K <= 4. One key view per cell is picked greedily with r_s exclusion.
Every pair of key views gives two moves (the heading around the landmark swept either way),
interpolated in (heading ψ and tilt φ as seen from C_m, distance d to the landmark's no-fly
surface) with four intermediate poses and a quintic B-spline. Colliding moves are dropped, the
rest are scored with E_local (eq. 2), and the best move of each "regions crossed" category is
kept: K <= S + 1 candidates. Beyond the paper, a move is kept only once its frames, measured by
:mod:`planner.shots`, meet the videographer's bar (:mod:`planner.moves.framing`).

Distances: the key views come from a field that prefers views framing the landmark whole
(:mod:`planner.field.render`), so they lie a landmark-size or more away, and the moves
interpolating between them in (ψ, φ, d) stay out there; the camera aims at C_m, which puts the
landmark at the centre of the frame, the composition the field scored.

Layers (departs from the paper where the sky is short): the paper stacks L + 2 layers of
max(h_min, (h_m + r_s) / L) from h_min, which with the defaults (h_min = 20 m, 120 m ceiling)
puts the top region above the ceiling for every landmark. Here the stack is fitted into
[h_min, ceiling]: the layers shrink (all alike) until the top two fit under the ceiling, but
never below the height at which the L radial layers still reach the no-fly top h_m + r_s; the
top region then gets what is left above that, if it is at least one layer, and otherwise the
plan's warnings say there is none and why. A landmark whose no-fly zone reaches the ceiling has
its L radial layers fitted into [h_min, ceiling].
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.interpolate import make_interp_spline
from scipy.ndimage import gaussian_filter1d

from planner.errors import PlanningError, RequestError
from planner.field.camera import look_at, view_direction
from planner.field.quality import FieldSampler, ViewQualityField
from planner.field.saliency import landmark_centre, landmark_structures
from planner.moves import framing
from planner.moves.framing import ShotCheck
from planner.safety import Safety
from planner.scene import KeyView, Scene

SECTORS = 4  # S
LAYERS = 5  # L
TOP_LAYERS = 2
MIN_CELLS = 4  # a move must traverse at least this many cells
INTERMEDIATE = 4  # poses between two key views (Fig. 7a)
DEGREE = 5  # B-spline degree
MAX_STEP_M = 1.0  # sample spacing of the moves we keep, for the collision check
COARSE_STEP_M = 4.0  # sample spacing when scoring every candidate, at least half a field voxel
FROM_POLAR_TOL_M = 1e-4  # bracket width at which a control pose is placed
FROM_POLAR_BISECTIONS = 6  # halvings of the ray before regula falsi takes over
HEADING_SMOOTH_M = 6.0  # path length over which the camera heading is averaged
SAMPLE_RUNG = 1.25  # coarse sample counts are rounded up to a ladder of this ratio
CELL_POINTS_BETWEEN = 1  # coarse samples: view cells also looked up this many times between
MIN_COARSE_SAMPLES = 128  # short candidates: dense enough to see a cell corner they cut
ESTIMATE_STEP = 3.0  # the estimate pass samples this many times sparser than the coarse one
ESTIMATE_FROM = 150  # candidates of a group worth estimating before costing
ESTIMATE_KEEP = 24  # cheapest estimates of each category costed (twice framing.TRIES) ...
ESTIMATE_MARGIN = 0.05  # ... and all within this much of them, or twice the error seen
# through a mandatory key view (a replan while the user drags it) the estimate's error (at most
# 0.008 on the sample scenes) is what the costed ones show: fewer and a tighter margin suffice
REPLAN_KEEP = 16  # framing.TRIES and a few
REPLAN_MARGIN = 0.01
STEADY_M = 1e-6  # a segment whose ends are this far from their sector's edges stays in it
CHUNK_POINTS = 16_384  # samples of the batches costed together (their arrays stay in the cache)

Sampled = ViewQualityField | FieldSampler  # what the scoring samples (a sampler: made once)


@dataclass(frozen=True)
class LocalMove:
    """One candidate camera move; poses are densely sampled (spacing <= 1 m)."""

    landmark: str
    positions_m: np.ndarray  # (N, 3)
    heading_deg: np.ndarray  # (N,)
    tilt_deg: np.ndarray  # (N,)
    cost: float  # E_local, eq. (2), plus e_shot
    e_quality: float  # eq. (3)
    e_axis: float  # eq. (4)
    e_rot: float  # eq. (5)
    regions: int  # viewing regions crossed: the move's category
    cells: int  # view cells traversed
    quality: np.ndarray  # (N,) Q_m at each sample
    e_shot: float = 0.0  # shortfall of its frames (planner.moves.framing), part of ``cost``

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions_m, axis=0), axis=1).sum())


@dataclass(frozen=True)
class MoveSet:
    """The candidates of one landmark and what produced them (for the studio and reports)."""

    landmark: str
    candidates: tuple[LocalMove, ...]
    key_positions_m: np.ndarray  # (k, 3) key views, mandatory ones first
    key_cells: np.ndarray  # (k,) cell index of each key view
    considered: int  # candidate trajectories generated
    collided: int  # of those, discarded for entering a no-fly zone or leaving [h_min, ceiling]
    warnings: tuple[str, ...] = ()


# ---- cost terms (eqs. 3–5) -------------------------------------------------------------------


def e_quality(quality: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Eq. (3): one minus the mean view quality of the samples (last axis), weighted if given
    (``np.average``'s sums, without its checks: the moves cost some fifty batches a replan)."""
    if weights is None:
        return 1.0 - np.mean(quality, axis=-1)
    return 1.0 - (quality * weights).sum(axis=-1) / weights.sum(axis=-1)


def e_axis(p_start: np.ndarray, p_end: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Eq. (4): alignment of the move's chord with the landmark's dominant axis D_m."""
    chord = np.asarray(p_start, float) - np.asarray(p_end, float)
    dot = np.abs(chord @ np.asarray(axis, float))
    return 1.0 - dot / np.maximum((chord**2).sum(-1), float(np.dot(axis, axis)))


def e_rot(q_start: np.ndarray, q_end: np.ndarray, arc_length: np.ndarray) -> np.ndarray:
    """Eq. (5): change of the unit view direction per metre of arc length."""
    return (1.0 - (np.asarray(q_start) * np.asarray(q_end)).sum(-1)) / np.asarray(arc_length)


# ---- the landmark's frame ----------------------------------------------------------------------


@dataclass(frozen=True)
class LandmarkFrame:
    """Centroid, dominant axis, layer geometry and no-fly prisms of one landmark."""

    centroid: np.ndarray  # (3,) C_m, :func:`~planner.field.saliency.landmark_centre`
    axis: np.ndarray  # (3,) D_m: horizontal, length = footprint extent along it
    axis_heading_deg: float
    floor_m: float
    layer_m: float  # height of the L radial layers
    top_base_m: float  # where the top region starts (above the landmark's no-fly zone)
    top_layer_m: float  # height of each of the two top layers; 0: no top region
    zones: tuple  # dilated footprints of the landmark's structures
    tops: np.ndarray

    @classmethod
    def of(cls, scene: Scene, landmark: str) -> LandmarkFrame:
        lm = scene.landmark(landmark)
        footprint = scene.landmark_footprint(landmark)
        ground = min(scene.structures[i].ground_low_m for i in lm.members)  # 0 on flat ground
        height = scene.landmark_height(landmark) - ground
        r_s, floor = scene.settings.safety_radius_m, scene.settings.floor_m
        rect = np.asarray(footprint.minimum_rotated_rectangle.exterior.coords)[:4]
        edges = np.diff(np.vstack([rect, rect[:1]]), axis=0)
        long_edge = edges[np.argmax(np.linalg.norm(edges, axis=1))]
        axis = np.array([long_edge[0], long_edge[1], 0.0])
        if not np.any(axis):
            axis = np.array([0.0, 1.0, 0.0])
        axis_heading = float(np.degrees(np.arctan2(axis[0], axis[1])))
        safety = Safety(tuple(scene.structures[i] for i in lm.members), radius_m=r_s,
                        floor_m=floor, ceiling_m=scene.settings.ceiling_m)
        zones, tops = _height_bands(safety.zones, safety.tops)
        layer, top_layer = fit_layers(height + r_s, floor, scene.settings.ceiling_m)
        return cls(
            centroid=landmark_centre(landmark_structures(scene, landmark)),
            axis=axis,
            axis_heading_deg=axis_heading,
            floor_m=ground + floor,  # layers count from h_min above the landmark's lowest ground
            layer_m=layer,
            top_base_m=ground + floor + LAYERS * layer,
            top_layer_m=top_layer,
            zones=zones,
            tops=tops,
        )

    def cells(self, points: np.ndarray) -> np.ndarray:
        """View cell of each point (Fig. 6b), or -1 outside the 7 layers (any shape (..., 3)).

        The sector is the quadrant of the plan offset from C_m turned so that sector 0 starts at
        compass azimuth 0 (the signs of its two coordinates, not an arctangent per point: the
        moves ask for millions).
        """
        return self._cells(points)[0]

    def _cells(self, points: np.ndarray, steady: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`cells`, and with ``steady`` whether every point of a straight segment between
        successive points of a row (last axis but one) lies in their cell (..., n - 1).

        A cell is convex (a quadrant of the turned plane times a height band), so a segment with
        both ends in it stays in it; the computed cells agree too when both ends are in the same
        band as computed (z between the ends' z, and the band a monotone function of z) and more
        than STEADY_M from the quadrant's edges (the turned offsets' rounding is 1e-11 m).
        """
        p = np.asarray(points, float)
        turn = np.radians(self.axis_heading_deg - 45.0)
        x, y = p[..., 0] - self.centroid[0], p[..., 1] - self.centroid[1]
        east = x * np.cos(turn) - y * np.sin(turn)
        north = x * np.sin(turn) + y * np.cos(turn)
        # azimuth [0, 90) -> 0, [90, 180) -> 1, [180, 270) -> 2, [270, 360) -> 3; at C_m itself
        # the sector in which azimuth 0 lies
        above_centre = int(((45.0 - self.axis_heading_deg) % 360.0) // 90.0) % SECTORS
        by_signs = np.array([2, 2, 1, 3, above_centre, 1, 3, 0, 0])  # (north, east) signs -1, 0, 1
        sector = by_signs.take((3 * np.sign(north) + np.sign(east)).astype(np.int64) + 4, mode="clip")
        z = p[..., 2]
        radial = np.floor((z - self.floor_m) / self.layer_m)
        top = z >= self.top_base_m
        if self.top_layer_m > 0:
            layer = np.where(top, LAYERS + np.floor((z - self.top_base_m) / self.top_layer_m), radial)
        else:
            layer = np.where(top, float(LAYERS + TOP_LAYERS), radial)  # no cell above: one band
        cells = np.where((layer >= 0) & (layer < LAYERS + TOP_LAYERS), layer.astype(np.int64) * SECTORS + sector, -1)
        if not steady:
            return cells, None
        clear = (np.abs(east) > STEADY_M) & (np.abs(north) > STEADY_M)
        return cells, ((layer[..., 1:] == layer[..., :-1]) & (sector[..., 1:] == sector[..., :-1])
                       & clear[..., 1:] & clear[..., :-1])

    @property
    def has_top_region(self) -> bool:
        return self.top_layer_m > 0

    @staticmethod
    def region_of(cells: np.ndarray) -> np.ndarray:
        """Viewing region of each cell: the sector below the top layers, S for the top."""
        return np.where(cells < 0, -1, np.where(cells >= LAYERS * SECTORS, SECTORS, cells % SECTORS))

    def surface_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point to the landmark's no-fly surface (0 inside)."""
        p = np.asarray(points, float).reshape(-1, 3)
        geoms = shapely.points(p[:, 0], p[:, 1])
        best = np.full(len(p), np.inf)
        for zone, top in zip(self.zones, self.tops):
            dxy = shapely.distance(geoms, zone)
            dz = np.maximum(p[:, 2] - top, 0.0)
            best = np.minimum(best, np.hypot(dxy, dz))
        return best

    def polar(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ψ heading around the centroid, φ elevation from it, d to the no-fly surface)."""
        rel = np.asarray(points, float) - self.centroid
        psi = np.degrees(np.arctan2(rel[:, 0], rel[:, 1]))
        phi = np.degrees(np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1])))
        return psi, phi, self.surface_distance(points)

    def from_polar(self, psi: np.ndarray, phi: np.ndarray, dist: np.ndarray) -> np.ndarray:
        """Points on the ray from the centroid along (ψ, φ) at distance ``dist`` from the surface.

        The surface distance grows along such a ray once it leaves the no-fly zone, so a
        bisection on the ray parameter finds the point (Fig. 7a). After FROM_POLAR_BISECTIONS
        halvings the bracket is a few metres wide and the distance nearly linear in it: regula
        falsi (Illinois: the end kept twice has its value halved) closes it to the same
        tolerance in a few queries where bisection needs another eighteen.
        """
        psi_r, phi_r = np.radians(psi), np.radians(phi)
        u = np.stack([np.sin(psi_r) * np.cos(phi_r), np.cos(psi_r) * np.cos(phi_r), np.sin(phi_r)], -1)
        bounds = shapely.bounds(np.array(self.zones, dtype=object))
        reach = float(np.max(bounds[:, 2:] - bounds[:, :2]))

        def excess(t: np.ndarray, rays: np.ndarray | slice = slice(None)) -> np.ndarray:
            """Surface distance minus ``dist`` at ray parameter t: negative below the point."""
            return self.surface_distance(self.centroid + t[:, None] * u[rays]) - dist[rays]

        lo = np.zeros(len(psi))
        hi = np.full(len(psi), reach + self.tops.max()) + dist
        g_lo, g_hi = np.full(len(psi), -np.inf), np.full(len(psi), np.inf)  # unknown at the start
        for _ in range(FROM_POLAR_BISECTIONS):
            mid = 0.5 * (lo + hi)
            g = excess(mid)
            below = g < 0
            lo, g_lo = np.where(below, mid, lo), np.where(below, g, g_lo)
            hi, g_hi = np.where(below, hi, mid), np.where(below, g_hi, g)
        side = np.zeros(len(psi), np.int8)  # the end that moved last: -1 lo, 1 hi
        for _ in range(4 * FROM_POLAR_BISECTIONS):
            live = np.flatnonzero(hi - lo > FROM_POLAR_TOL_M)
            if not len(live):
                break
            a, b, ga, gb = lo[live], hi[live], g_lo[live], g_hi[live]
            with np.errstate(invalid="ignore"):  # an end never evaluated: bisect
                share = np.where(np.isfinite(ga) & np.isfinite(gb) & (gb > ga), -ga / (gb - ga), 0.5)
            t = np.clip(a + (b - a) * share, a + 1e-9, b - 1e-9)
            g = excess(t, live)
            below = g < 0
            kept = side[live]
            g_hi[live] = np.where(below & (kept == -1), 0.5 * gb, gb)  # Illinois
            g_lo[live] = np.where(~below & (kept == 1), 0.5 * ga, ga)
            lo[live], hi[live] = np.where(below, t, a), np.where(below, b, t)
            g_lo[live] = np.where(below, g, g_lo[live])
            g_hi[live] = np.where(below, g_hi[live], g)
            side[live] = np.where(below, -1, 1)
        return self.centroid + (0.5 * (lo + hi))[:, None] * u


def fit_layers(no_fly_top_m: float, floor_m: float, ceiling_m: float) -> tuple[float, float]:
    """(radial layer height, top layer height or 0) of the L + 2 layers fitted into [h_min, ceiling].

    The paper's max(h_min, (h_m + r_s) / L) when all seven layers fit; else shrunk to fit, but
    the L radial layers still reach the no-fly top (or fill [h_min, ceiling] when it is above
    the ceiling); the two top layers share what is left above, if that is at least one layer.
    """
    paper = max(floor_m, no_fly_top_m / LAYERS)
    sky = ceiling_m - floor_m
    layer = max(min(paper, sky / (LAYERS + TOP_LAYERS)), min(no_fly_top_m - floor_m, sky) / LAYERS)
    spare = ceiling_m - (floor_m + LAYERS * layer)
    return layer, (min(layer, spare / TOP_LAYERS) if spare >= layer - 1e-9 else 0.0)


def _height_bands(zones: list, tops: np.ndarray, band_m: float = 5.0) -> tuple[tuple, np.ndarray]:
    """Merge a landmark's zones into bands of similar top height (each at the band's highest top).

    A cathedral of a hundred parts then costs a few distance queries on simple outlines (grown
    by 2 m, then simplified within that), not a hundred; the merged surface is never inside a
    part's own, so distances to it err on the safe side.
    """
    band = np.floor(tops / max(band_m, np.ptp(tops) / 4.0))  # at most five bands
    merged, merged_tops = [], []
    for b in np.unique(band):
        sel = np.flatnonzero(band == b)
        union = shapely.union_all([zones[i] for i in sel])
        merged.append(shapely.simplify(shapely.buffer(union, 2.0, quad_segs=2), 1.9))
        merged_tops.append(tops[sel].max())
    return tuple(merged), np.array(merged_tops)


# ---- key views -----------------------------------------------------------------------------


def select_key_views(frame: LandmarkFrame, field: ViewQualityField, radius_m: float,
                     fixed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy key views: best voxel overall, drop its cell and everything within r_s, repeat.

    ``fixed`` (k, 3) are mandatory key views: they take their cells first.
    """
    pts, q = field.points(), field.values().astype(float)
    cells = frame.cells(pts)
    alive = cells >= 0
    chosen, chosen_cells = [], []
    for p in fixed:
        cell = int(frame.cells(p[None])[0])
        chosen.append(p)
        chosen_cells.append(cell)
        alive &= (cells != cell) & (np.linalg.norm(pts - p, axis=1) > radius_m)
    while alive.any():
        i = int(np.argmax(np.where(alive, q, -np.inf)))
        chosen.append(pts[i])
        chosen_cells.append(int(cells[i]))
        alive &= (cells != cells[i]) & (np.linalg.norm(pts - pts[i], axis=1) > radius_m)
    return np.array(chosen, float).reshape(-1, 3), np.array(chosen_cells, np.int64)


# ---- trajectories ----------------------------------------------------------------------------


def _sweeps(psi_a: np.ndarray, psi_b: np.ndarray) -> np.ndarray:
    """Heading changes from a to b both ways round, (2, n): counter-clockwise-positive and not."""
    d = (psi_b - psi_a) % 360.0
    return np.stack([d, d - 360.0])


def _sample_splines(controls: np.ndarray, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Quintic B-splines through each row of control points, sampled uniformly in the parameter.

    Returns samples (C, n, 3) and the parameter of every control point (P,) on [0, 1].
    """
    n_ctrl = controls.shape[1]
    return _spline_basis(n_ctrl, n_samples) @ controls, np.linspace(0.0, 1.0, n_ctrl)


@functools.lru_cache(maxsize=64)
def _spline_basis(n_ctrl: int, n_samples: int) -> np.ndarray:
    """(n_samples, n_ctrl): the samples of the interpolating spline through unit control points.

    The spline is linear in its control points and every candidate of a batch has the same
    knots, so one matrix product samples them all (what scipy's solve-then-evaluate gives,
    to rounding, at a fraction of the cost).
    """
    spline = make_interp_spline(np.linspace(0.0, 1.0, n_ctrl), np.eye(n_ctrl), k=min(DEGREE, n_ctrl - 1))
    basis = spline(np.linspace(0.0, 1.0, n_samples))
    basis.flags.writeable = False  # shared by every thread
    return basis


def _interp_rows(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``np.interp(x, xp, row)`` for every row of ``fp`` at once (xp increasing, fp finite).

    The same arithmetic as numpy's loop (slope * (x - xp[j]) + fp[j], fp[j] where x hits xp[j],
    the end values outside), so the same values, without a Python loop over thousands of rows.
    """
    j = np.searchsorted(xp, x, side="right") - 1
    jc = np.minimum(np.maximum(j, 0), len(xp) - 2)
    x0, y0, y1 = xp[jc], fp[:, jc], fp[:, jc + 1]
    out = (y1 - y0) / (xp[jc + 1] - x0) * (x - x0) + y0
    out = np.where(x0 == x, y0, out)
    out[:, j < 0] = fp[:, :1]
    out[:, j >= len(xp) - 1] = fp[:, -1:]
    return out


def _view_offsets(frame: LandmarkFrame, anchors: np.ndarray, anchor_views: np.ndarray,
                  anchor_u: np.ndarray, samples: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Heading and tilt along the samples: look at C_m, plus the anchors' own offsets blended.

    Looking almost straight down, the look-at heading is ill-defined and would spin the camera;
    the heading follows the horizontal part of the view direction averaged over HEADING_SMOOTH_M
    of path, which near vertical views is carried by the samples around. A default key view
    looks at C_m (offset 0); a mandatory key view keeps the user's heading and tilt exactly at
    its anchor. The result stays in the gimbal range. ``step`` is the mean sample spacing.
    """
    n_cand, n_samp, _ = samples.shape
    head, tilt = look_at(samples.reshape(-1, 3), frame.centroid)
    head, tilt = head.reshape(n_cand, n_samp), tilt.reshape(n_cand, n_samp)
    flat = np.cos(np.radians(tilt))
    h = np.radians(head)
    sigma = HEADING_SMOOTH_M / max(step, 1e-6)
    # rows of two quantities filtered and interpolated in one call each (row by row, the same)
    east, north = np.split(gaussian_filter1d(np.concatenate([flat * np.sin(h), flat * np.cos(h)]), sigma,
                                             axis=1, mode="nearest"), 2)
    head = np.unwrap(np.degrees(np.arctan2(east, north)), period=360.0, axis=1)
    u = np.linspace(0.0, 1.0, n_samp)
    a_head, a_tilt = np.split(_interp_rows(anchor_u, u, np.concatenate([head, tilt])), 2)
    d_head = ((anchor_views[..., 0] - a_head + 180.0) % 360.0) - 180.0
    d_tilt = anchor_views[..., 1] - a_tilt
    off_h, off_t = np.split(_interp_rows(u, anchor_u, np.concatenate([d_head, d_tilt])), 2)
    heading = ((head + off_h + 180.0) % 360.0) - 180.0
    return np.where(heading == -180.0, 180.0, heading), np.clip(tilt + off_t, -90.0, 0.0)


def _candidate_anchors(keys: np.ndarray, n_fixed: int) -> np.ndarray:
    """Anchor index rows of the candidate moves.

    Without mandatory key views: every unordered pair of key views. With them: moves from an
    automatic key view through the mandatory ones (in the user's order) to another, and moves
    that start or end at the mandatory views.
    """
    n = len(keys)
    auto = np.arange(n_fixed, n)
    if n_fixed == 0:
        a, b = np.triu_indices(n, 1)
        return np.stack([a, b], axis=1)
    fixed = list(range(n_fixed))
    rows = [[i, *fixed, j] for i in auto for j in auto if i < j]  # flown both ways by the chain
    rows += [[*fixed, j] for j in auto] + [[i, *fixed] for i in auto]
    if n_fixed > 1:
        rows.append(fixed)
    width = max(len(r) for r in rows)
    return np.array([r + [-1] * (width - len(r)) for r in rows], np.int64)


@dataclass(frozen=True)
class _Candidates:
    """Candidate moves of one anchor count: spline controls, anchors and anchor views."""

    controls: np.ndarray  # (C, P, 3)
    anchors: np.ndarray  # (C, A, 3)
    views: np.ndarray  # (C, A, 2) heading, tilt

    def take(self, idx: np.ndarray) -> _Candidates:
        return _Candidates(self.controls[idx], self.anchors[idx], self.views[idx])


def _generate(frame: LandmarkFrame, keys: np.ndarray, key_views: np.ndarray,
              rows: np.ndarray) -> _Candidates:
    """Every candidate through the anchor rows (same width), swept either way round the landmark."""
    return _generate_groups(frame, keys, key_views, [rows])[0]


def _generate_groups(frame: LandmarkFrame, keys: np.ndarray, key_views: np.ndarray,
                     groups: list[np.ndarray]) -> list[_Candidates]:
    """:func:`_generate` for groups of anchor rows, one width each.

    A candidate's control points are its anchors with INTERMEDIATE poses interpolated between
    each pair (Fig. 7a): P = A + INTERMEDIATE * (A - 1) of them, the anchors kept exactly. Every
    piece of a candidate turns the same way round. Candidates through mandatory key views share
    their pieces (two key views and the way round), within a group and across groups: each
    distinct one is placed once (:meth:`LandmarkFrame.from_polar` treats each point alone).
    """
    psi, phi, dist = frame.polar(keys)
    turns = [np.tile(rows, (2, 1)) for rows in groups]  # every row swept either way: way 0, then 1
    ways = [np.repeat([0, 1], len(rows)) for rows in groups]
    # piece (a, b, way) as one code; the distinct ones, and each candidate piece's among them
    codes = np.concatenate([((t[:, :-1] * len(keys) + t[:, 1:]) * 2 + w[:, None]).ravel()
                            for t, w in zip(turns, ways)])
    distinct, which = np.unique(codes, return_inverse=True)
    a, b, way = distinct // 2 // len(keys), distinct // 2 % len(keys), distinct % 2
    sweep = _sweeps(psi[a], psi[b])[way, np.arange(len(distinct))]
    f = np.arange(1, INTERMEDIATE + 1) / (INTERMEDIATE + 1)
    mids = frame.from_polar((psi[a, None] + f * sweep[:, None]).ravel(),
                            (phi[a, None] + f * (phi[b, None] - phi[a, None])).ravel(),
                            (dist[a, None] + f * (dist[b, None] - dist[a, None])).ravel())
    mids = mids.reshape(len(distinct), INTERMEDIATE, 3)
    out, start = [], 0
    for t in turns:
        n_cand, n_anchor = t.shape
        piece = which[start:start + n_cand * (n_anchor - 1)].reshape(n_cand, n_anchor - 1)
        start += piece.size
        anchors = keys[t]
        parts = [p for k in range(n_anchor - 1) for p in (anchors[:, k:k + 1], mids[piece[:, k]])]
        controls = np.concatenate([*parts, anchors[:, -1:]], axis=1)
        out.append(_Candidates(controls, anchors, key_views[t]))
    return out


def _score(frame: LandmarkFrame, field: Sampled, safety: Safety, cand: _Candidates,
           max_step_m: float, min_samples: int = 32, rungs: bool = False,
           between: int = 0) -> list[tuple[np.ndarray, dict]]:
    """Sample candidates at most ``max_step_m`` apart; check, classify and cost them (eqs. 2–5).

    Each candidate gets its own sample count, from its length and raised until no step is
    longer; with ``rungs`` the counts are rounded up to a ladder of ratio SAMPLE_RUNG, so that
    candidates of similar length are sampled and costed together. A candidate's values do not
    depend on the others, but for E_axis's last bit (its dot product's rounding depends on
    the batch: tests/test_moves.py). Returns (candidate indices, their scores) per batch.
    """
    chords = np.linalg.norm(np.diff(cand.controls, axis=1), axis=2).sum(axis=1)
    counts = _counts(np.minimum(np.ceil(1.6 * chords / max_step_m), 4000), min_samples, rungs)
    batches, todo = [], np.arange(len(chords))
    while len(todo):
        redo, now = [], counts[todo]  # a count raised below is sampled in the next pass, once
        for n in np.unique(now):
            idx = todo[now == n]
            samples, ctrl_u = _sample_splines(cand.controls[idx], int(n))
            d = np.diff(samples, axis=1)
            steps = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2)  # a sum's order, no reduction
            longest = steps.max(axis=1)
            short = longest > max_step_m  # the parameter is not arc length: sample it finer
            counts[idx[short]] = _counts(np.ceil(n * longest[short] / max_step_m) + 1, min_samples, rungs)
            redo.append(idx[short])
            if not short.all():
                keep = ~short
                batches.append((idx[keep], samples[keep], ctrl_u, steps[keep]))
        todo = np.concatenate(redo)

    out, first, size = [], 0, 0
    for end, batch in enumerate(batches, 1):  # batches costed together up to CHUNK_POINTS samples
        size += batch[1].shape[0] * batch[1].shape[1]
        if size >= CHUNK_POINTS or end == len(batches):
            chunk, first, size = batches[first:end], end, 0
            scores = _costs(frame, field, safety, [cand.take(idx) for idx, *_ in chunk],
                            [b[1] for b in chunk], [b[3] for b in chunk], between)
            out += [(idx, sc | dict(ctrl_u=ctrl_u, step=float(steps.mean())))
                    for (idx, _, ctrl_u, steps), sc in zip(chunk, scores)]
    return out


def _counts(n: np.ndarray, least: int, rungs: bool) -> np.ndarray:
    """Sample counts of at least ``least``, rounded up to the SAMPLE_RUNG ladder from it."""
    n = np.maximum(n, least)
    if rungs:
        n = np.ceil(least * SAMPLE_RUNG ** np.ceil(np.log(n / least) / np.log(SAMPLE_RUNG) - 1e-9))
    return n.astype(np.int64)


def _coarse(frame: LandmarkFrame, field: Sampled, safety: Safety, cand: _Candidates,
            step: float, replan: bool = False) -> tuple[list[_Candidates], list[dict[str, np.ndarray]], int]:
    """Batches of a group's candidates worth costing, their scores on samples ``step`` apart, and
    how many candidates were left out as colliding.

    A big group is first estimated on samples ESTIMATE_STEP times sparser; in each regions
    category estimated, the ESTIMATE_KEEP cheapest and all within the margin of them are
    costed, with those one region short (a sparse sampling can miss a region the curve cuts
    into) and one cell short. The margin starts at ESTIMATE_MARGIN and, should the costed ones
    show an estimate off by more than half of it, becomes twice that error and the candidates
    it adds are costed too. A ``replan`` through mandatory key views keeps REPLAN_KEEP and
    starts at REPLAN_MARGIN: on the sample scenes the same dozen cheapest of each category are
    costed (tests/test_moves.py), a third to a half as many candidates. A candidate left out as colliding has a sample in a no-fly zone or
    out of altitude: its curve is unflyable at any sampling. Each candidate is costed as it
    would be alone (:func:`_score`; to E_axis's last bit), so what is left out changes no
    other's cost.
    """
    def costed(idx: np.ndarray) -> list[tuple[np.ndarray, dict]]:
        return [(idx[i], c) for i, c in _score(frame, field, safety, cand.take(idx), step, MIN_COARSE_SAMPLES, True,
                                               CELL_POINTS_BETWEEN)]

    everyone = np.arange(len(cand.controls))
    if len(everyone) < ESTIMATE_FROM:
        parts = costed(everyone)
        return [cand.take(i) for i, _ in parts], [c for _, c in parts], 0
    cost, regions, cells = (np.empty(len(everyone)) for _ in range(3))
    flyable = np.empty(len(everyone), bool)
    for idx, e in _score(frame, field, safety, cand, step * ESTIMATE_STEP, 32, True,
                         CELL_POINTS_BETWEEN):
        cost[idx], regions[idx], cells[idx], flyable[idx] = e["cost"], e["regions"], e["cells"], e["flyable"]
    ok = flyable & (cells >= MIN_CELLS - 1)
    done = np.zeros(len(everyone), bool)
    keep_n, margin = (REPLAN_KEEP, REPLAN_MARGIN) if replan else (ESTIMATE_KEEP, ESTIMATE_MARGIN)
    parts = []
    while True:
        keep = np.zeros(len(everyone), bool)
        for r in np.unique(regions[ok]):
            limit = np.sort(cost[ok & (regions == r)])[:keep_n].max() + margin
            keep |= ok & ((regions == r) | (regions == r - 1)) & (cost <= limit)
        todo = np.flatnonzero(keep & ~done)
        if not len(todo):
            break
        done[todo] = True
        new = costed(todo)
        parts += new
        error = max(np.abs(cost[i] - c["cost"])[c["flyable"]].max(initial=0.0) for i, c in new)
        if error <= margin / 2:
            break
        margin = 2.0 * error
    return [cand.take(i) for i, _ in parts], [c for _, c in parts], int((~flyable).sum())


def _angles(frame: LandmarkFrame, cand: _Candidates, scored: dict[str, np.ndarray],
            i: int) -> tuple[np.ndarray, np.ndarray]:
    """Heading and tilt along the samples of scored candidate ``i`` (:func:`_view_offsets`): only
    the candidates measured or kept need them, so they are not computed for the thousands costed."""
    heading, tilt = _view_offsets(frame, cand.anchors[i:i + 1], cand.views[i:i + 1],
                                  scored["ctrl_u"][:: INTERMEDIATE + 1], scored["positions"][i:i + 1],
                                  float(scored["step"]))
    return heading[0], tilt[0]


def _costs(frame: LandmarkFrame, field: Sampled, safety: Safety, cands: list[_Candidates],
           samples: list[np.ndarray], steps: list[np.ndarray], between: int = 0) -> list[dict[str, np.ndarray]]:
    """Safety, view cells and E_local of batches of sampled candidates (C, n, 3), one dict each.

    The view cells are also looked up at ``between`` points evenly between successive samples
    (the curve is straight to centimetres there): a move that cuts a cell's corner is counted
    as crossing it, as it is on the metre samples it is kept at. E_rot needs the camera only at
    the ends, where :func:`_view_offsets` puts it exactly at the anchors' views, so the angles
    along the samples are left to :func:`_angles`. A candidate that is not flyable is never
    costed further (a quarter of the samples of a key-view replan): its cells are not looked up
    (none counted) nor its quality (NaN, and so its costs). What is measured point by point
    (safety, cells, quality) is measured for all the batches at once: a batch costs some fifty
    numpy calls, and a replan has some fifty batches.
    """
    fly, flyable, start = safety.flyable(_points_of(samples)), [], 0
    for s in samples:
        flyable.append(fly[start:start + s.shape[0] * s.shape[1]].reshape(s.shape[:2]).all(axis=1))
        start += s.shape[0] * s.shape[1]
    live = [s if f.all() else s[f] for s, f in zip(samples, flyable)]
    every = np.concatenate(flyable)  # every candidate's, batch after batch
    live_points = _points_of(live)
    seen = np.zeros(len(every), np.int64)
    seen[every] = np.concatenate(_cells_seen(frame, live, between, live_points))
    n_cells, regions = np.bitwise_count(seen).astype(np.int64), _regions_seen(seen)
    views = np.concatenate([c.views for c in cands])
    arc = np.concatenate([st.sum(axis=1) for st in steps])
    er = e_rot(view_direction(*views[:, 0].T), view_direction(*views[:, -1].T), arc)
    q_live = field.sample(live_points)
    out, start, row = [], 0, 0
    for s, st, f, lv in zip(samples, steps, flyable, live):
        quality = np.full(s.shape[:2], np.nan)
        quality[f] = q_live[start:start + lv.shape[0] * lv.shape[1]].reshape(lv.shape[:2])
        start += lv.shape[0] * lv.shape[1]
        weights = np.maximum(np.concatenate([st[:, :1], st[:, :-1] + st[:, 1:], st[:, -1:]], axis=1) / 2.0, 1e-9)
        eq = e_quality(quality, weights)
        ea = e_axis(s[:, 0], s[:, -1], frame.axis)  # batch by batch: its dot product's rounding depends on it
        mine = slice(row, row + len(s))
        row += len(s)
        out.append(dict(positions=s, quality=quality, flyable=f, cells=n_cells[mine], regions=regions[mine],
                        e_quality=eq, e_axis=ea, e_rot=er[mine], cost=eq + ea + er[mine]))  # eq. (2)
    return out


def _points_of(batches: list[np.ndarray]) -> np.ndarray:
    """The points (N, 3) of batches of rows of points, batch after batch, row after row."""
    return batches[0].reshape(-1, 3) if len(batches) == 1 else np.concatenate([b.reshape(-1, 3) for b in batches])


def _best_per_category(frame: LandmarkFrame, field: ViewQualityField, safety: Safety,
                       groups: list[_Candidates], check: ShotCheck | None,
                       replan: bool = False) -> tuple[list[LocalMove], int, int]:
    """The cheapest safe move of each regions-crossed category that films what it should.

    Every candidate is scored on samples every COARSE_STEP_M (or half a field voxel, finer than
    the field it samples cannot resolve), each at its own count; of a big group only those an
    estimate on sparser samples shows could be among the cheapest of a category
    (:func:`_coarse`: on the sample scenes the same ones as scoring all of them). Then,
    category by category and cheapest first,
    candidates are measured by ``check`` (:mod:`planner.moves.framing`) and re-sampled every
    metre until one passes both that and the safety check there; after ``framing.TRIES``
    short ones, the least short safe one is kept, its shortfall added to its cost. Returns the
    moves, the number considered and the number found colliding.
    """
    coarse_step = max(COARSE_STEP_M, field.voxel_m / 2.0)
    considered = sum(len(g.controls) for g in groups)
    sampler = field.sampler()  # the field is sampled some fifty times
    passes = [_coarse(frame, sampler, safety, g, coarse_step, replan) for g in groups]
    groups = [b for batches, _, _ in passes for b in batches]
    coarse = [c for _, scored, _ in passes for c in scored]
    table = [(float(c["cost"][i]), int(c["regions"][i]), gi, i)
             for gi, c in enumerate(coarse) for i in range(len(c["cost"]))
             if c["flyable"][i] and c["cells"][i] >= MIN_CELLS]
    collided = sum(dropped for _, _, dropped in passes) + sum(int((~c["flyable"]).sum()) for c in coarse)
    queue: dict[int, list[tuple[int, int]]] = {}
    for _, regions, gi, i in sorted(table):
        queue.setdefault(regions, []).append((gi, i))

    def shortfall(gi: int, i: int) -> float:
        c = coarse[gi]
        return 0.0 if check is None else check.shortfall(c["positions"][i], *_angles(frame, groups[gi], c, i))

    def fine(regions: int, gi: int, i: int, short: float) -> LocalMove | None:
        one = groups[gi].take(np.array([i]))
        (_, f), = _score(frame, sampler, safety, one, MAX_STEP_M)
        if not f["flyable"][0]:
            return None
        heading, tilt = _angles(frame, one, f, 0)
        return LocalMove(
            landmark=field.landmark, positions_m=f["positions"][0], heading_deg=heading,
            tilt_deg=tilt, cost=float(f["cost"][0]) + short, e_quality=float(f["e_quality"][0]),
            e_axis=float(f["e_axis"][0]), e_rot=float(f["e_rot"][0]), regions=regions,
            cells=int(f["cells"][0]), quality=f["quality"][0], e_shot=short)

    def select(regions: int, ranked: list[tuple[int, int]]) -> tuple[LocalMove | None, int]:
        """The move of one category, and how many candidates collided on the metre samples."""
        short_ones: list[tuple[float, int, int]] = []
        unsafe, k = 0, 0
        while k < len(ranked) and len(short_ones) < framing.TRIES:
            gi, i = ranked[k]
            k += 1
            short = shortfall(gi, i)
            if short > 0.0:
                short_ones.append((short, gi, i))
            elif (move := fine(regions, gi, i, 0.0)) is not None:
                return move, unsafe
            else:
                unsafe += 1
        # none passed: the least short safe one, then (all tried were unsafe) the rest by cost
        for short, gi, i in itertools.chain(sorted(short_ones), ((shortfall(gi, i), gi, i) for gi, i in ranked[k:])):
            if (move := fine(regions, gi, i, short)) is not None:
                return move, unsafe
            unsafe += 1
        return None, unsafe

    # One thread: measured quiet, threads over categories or batches made the stage slower
    # (Sea World 0.69 -> 0.43 s without them; the work holds the GIL between numpy calls).
    chosen = [select(regions, ranked) for regions, ranked in queue.items()]
    collided += sum(unsafe for _, unsafe in chosen)
    moves = {m.regions: m for m, _ in chosen if m is not None}
    return [moves[r] for r in sorted(moves)], considered, collided


_CELL_BITS = np.r_[0, np.left_shift(1, np.arange((LAYERS + TOP_LAYERS) * SECTORS), dtype=np.int64)]  # of cell + 1
_REGION_CELLS = [sum(1 << c for c in range(LAYERS * SECTORS) if c % SECTORS == r) for r in range(SECTORS)] \
    + [sum(1 << c for c in range(LAYERS * SECTORS, (LAYERS + TOP_LAYERS) * SECTORS))]  # cells of each region


def _cells_seen(frame: LandmarkFrame, batches: list[np.ndarray], between: int = 0,
                points: np.ndarray | None = None) -> list[np.ndarray]:
    """The set of view cells (bits) each row of samples visits, for batches of rows (C, n, 3),
    also at ``between`` points evenly between successive samples: its bits or-ed along the row
    (no sort of the thousands of samples). The points between are only looked up where the
    samples around them are not in one cell steadily (:meth:`LandmarkFrame._cells`): elsewhere
    they add no cell. All the batches' points are looked up together (``points``: them, made already)."""
    points = _points_of(batches) if points is None else points
    cells, steady = frame._cells(points, steady=between > 0)  # steady: of the flat pairs
    bits = _CELL_BITS.take(cells + 1)
    seen, ends, rows, start, first_row = [], [], [], 0, 0
    for b in batches:
        c, n = b.shape[:2]
        seen.append(np.bitwise_or.reduce(bits[start:start + c * n].reshape(c, n), axis=1))
        if between > 0 and c:  # the pairs within rows, not from one row's end to the next's start
            row, k = np.nonzero(~np.append(steady[start:start + c * n - 1], True).reshape(c, n)[:, :-1])
            ends.append((b[row, k], b[row, k + 1]))
            rows.append(first_row + row)
        start, first_row = start + c * n, first_row + c
    seen_all = np.concatenate(seen)
    if rows:
        row = np.concatenate(rows)
        a, b = (np.concatenate(e) for e in zip(*ends))
        for w in np.arange(1, between + 1) / (between + 1):
            np.bitwise_or.at(seen_all, row, _CELL_BITS.take(frame.cells(a + w * (b - a)) + 1))
    return np.split(seen_all, np.cumsum([len(x) for x in seen])[:-1])


def _regions_seen(cells: np.ndarray) -> np.ndarray:
    """Number of viewing regions (:meth:`LandmarkFrame.region_of`) among sets of cells (bits)."""
    return sum(((cells & bits) != 0).astype(np.int64) for bits in _REGION_CELLS)


def validate_key_view(scene: Scene, safety: Safety, kv: KeyView) -> None:
    """Refuse a mandatory key view the drone cannot fly: in a no-fly zone, out of range."""
    p = kv.pose.xyz
    if not -90.0 <= kv.pose.tilt_deg <= 0.0:
        raise RequestError(f'key view of "{kv.landmark}": tilt {kv.pose.tilt_deg:g}° is outside '
                           "the gimbal range [-90°, 0°]")
    zone = safety.zone_index(p[None])[0]
    if zone >= 0:
        raise RequestError(f'key view of "{kv.landmark}" at ({p[0]:.0f}, {p[1]:.0f}, {p[2]:.0f}) m '
                           f"is inside the no-fly zone of {safety.structures[zone].label}")
    if safety.out_of_altitude(p[None])[0] and safety.terrain is not None:
        raise RequestError(f'key view of "{kv.landmark}" is {safety.altitude_problem(p)}')
    if safety.out_of_altitude(p[None])[0]:
        raise RequestError(f'key view of "{kv.landmark}" at {p[2]:.1f} m is outside the flight '
                           f"altitudes [{safety.floor_m:g}, {safety.ceiling_m:g}] m")


def plan_moves(scene: Scene, landmark: str, field: ViewQualityField, safety: Safety,
               keyviews: tuple[KeyView, ...] = ()) -> MoveSet:
    """The top-K local camera moves of one landmark (K <= S + 1), through its mandatory key views."""
    frame = LandmarkFrame.of(scene, landmark)
    mine = tuple(k for k in keyviews if k.landmark == landmark)
    for kv in mine:
        validate_key_view(scene, safety, kv)
    fixed = np.array([k.pose.xyz for k in mine], float).reshape(-1, 3)
    keys, key_cells = select_key_views(frame, field, scene.settings.safety_radius_m, fixed)
    if len(keys) < 2:
        raise PlanningError(f'landmark "{landmark}" has no room for a camera move: its viewing '
                            f"space holds {len(keys)} key view(s) (is it enclosed by taller buildings "
                            "or above the ceiling?)")
    key_views = np.zeros((len(keys), 2))
    key_views[:, 0], key_views[:, 1] = look_at(keys, frame.centroid)
    for i, kv in enumerate(mine):
        key_views[i] = (kv.pose.heading_deg, kv.pose.tilt_deg)
    rows = _candidate_anchors(keys, len(mine))
    groups = _generate_groups(frame, keys, key_views, [np.array([r[:w] for r in rows if (r >= 0).sum() == w])
                                                       for w in sorted({int((r >= 0).sum()) for r in rows})])
    check = ShotCheck(scene, landmark, field=field)
    moves, considered, collided = _best_per_category(frame, field, safety, groups, check, bool(mine))
    if not moves:
        reason = (f"all {considered} candidate moves enter a no-fly zone or leave the flight altitudes"
                  if collided >= considered else
                  f"none of the {considered} candidate moves crosses {MIN_CELLS} view cells safely")
        raise PlanningError(f'landmark "{landmark}" admits no collision-free camera move: {reason}')
    warnings = ()
    if not frame.has_top_region:
        ground = frame.floor_m - scene.settings.floor_m  # 0 on flat ground
        no_fly_top = scene.landmark_height(landmark) - ground + scene.settings.safety_radius_m
        warnings = (f'no top view region above "{landmark}": its no-fly zone reaches {no_fly_top:.0f} m, '
                    f"less than one layer ({frame.layer_m:.0f} m) below the {scene.settings.ceiling_m:g} m "
                    "ceiling",)
    return MoveSet(landmark=landmark, candidates=tuple(moves), warnings=warnings, key_positions_m=keys, key_cells=key_cells,
                   considered=considered, collided=collided)
