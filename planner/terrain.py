"""The ground under a scene: a digital elevation model resampled into the local frame (DESIGN §2).

Heights are metres above mean sea level (AMSL) on a regular grid of nodes in local metres,
sampled bilinearly. The local frame's z = 0 is ``datum_amsl_m``, the ground at the take-off
point, so ``ground(xy)`` is a local z. NaN marks nodes without data: sampling there gives NaN and
:meth:`Terrain.require` turns it into a :class:`TerrainError`, never a silent 0.

:class:`TerrainLimits` holds the two surfaces the safety model needs (the lowest and highest
flyable z over each node), with conservative bounds for straight legs between samples.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass
from functools import cached_property

from pathlib import Path

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from planner.errors import RequestError

NO_FLY_M = 1e9  # stands for +/- infinity in limit grids (keeps bilinear weights finite)


class TerrainError(RequestError):
    """The elevation model cannot say how high the ground is where the flight needs it."""


@dataclass(frozen=True, eq=False)
class Terrain:
    """Ground heights AMSL at nodes ``(x0 + i cell, y0 + j cell)``: ``amsl[j, i]``, NaN = no data."""

    x0: float
    y0: float
    cell: float
    amsl: np.ndarray
    source: str = ""  # the file it came from (absolute path), for messages and for saving
    datum_amsl_m: float = 0.0

    @property
    def shape(self) -> tuple[int, int]:
        return self.amsl.shape

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        ny, nx = self.amsl.shape
        return (self.x0, self.y0, self.x0 + (nx - 1) * self.cell, self.y0 + (ny - 1) * self.cell)

    @cached_property
    def digest(self) -> str:
        """Identifies the model and its datum, for cache keys."""
        h = hashlib.sha1(np.ascontiguousarray(self.amsl).tobytes())
        h.update(repr((self.x0, self.y0, self.cell, self.datum_amsl_m)).encode())
        return h.hexdigest()

    def with_datum(self, datum_amsl_m: float) -> Terrain:
        return dataclasses.replace(self, datum_amsl_m=float(datum_amsl_m))

    def amsl_at(self, xy: np.ndarray) -> np.ndarray:
        """Ground AMSL (N,) under local points, bilinear; NaN off the grid or next to no data."""
        return bilinear(self, self.amsl, xy, np.nan)

    def ground(self, xy: np.ndarray) -> np.ndarray:
        """Ground as local z (N,): AMSL minus the datum; NaN where there is no data."""
        return self.amsl_at(xy) - self.datum_amsl_m

    def require(self, xy: np.ndarray, what: str) -> np.ndarray:
        """Ground local z (N,) under ``xy``, or a TerrainError naming ``what`` lies over no data."""
        z = self.ground(xy)
        if np.isnan(z).any():
            x, y = np.asarray(xy, float).reshape(-1, 2)[int(np.argmax(np.isnan(z)))]
            raise TerrainError(f"the elevation model {self.label} has no data under {what} "
                               f"(local x {x:.0f} m, y {y:.0f} m)")
        return z

    @property
    def label(self) -> str:
        return f'"{Path(self.source).name}"' if self.source else "(in memory)"

    def range_under(self, geometry: BaseGeometry, what: str) -> tuple[float, float]:
        """Lowest and highest ground (local z) under a footprint: its nodes, outline and vertices."""
        b = geometry.bounds
        i0, j0 = (math.floor((v - o) / self.cell) for v, o in ((b[0], self.x0), (b[1], self.y0)))
        i1, j1 = (math.ceil((v - o) / self.cell) for v, o in ((b[2], self.x0), (b[3], self.y0)))
        gx, gy = np.meshgrid(self.x0 + self.cell * np.arange(i0, i1 + 1),
                             self.y0 + self.cell * np.arange(j0, j1 + 1))
        inside = shapely.contains_xy(geometry, gx.ravel(), gy.ravel())
        pts = [np.column_stack([gx.ravel()[inside], gy.ravel()[inside]])]
        boundary = geometry.boundary
        n = max(int(math.ceil(boundary.length / (0.5 * self.cell))), 1)
        edge = shapely.line_interpolate_point(boundary, np.linspace(0.0, 1.0, n + 1), normalized=True)
        pts += [shapely.get_coordinates(edge), shapely.get_coordinates(geometry)]
        z = self.require(np.vstack(pts), what)
        return float(z.min()), float(z.max())

    def distance(self, points: np.ndarray, reach_m: float = 60.0) -> np.ndarray:
        """Distance (m) from each point (N, 3) to the ground surface, capped at ``reach_m``.

        Measured to samples of the surface a quarter cell apart (at most a million over the
        points' bounding box), so it may overstate the true distance by a sample's half-diagonal;
        for reporting clearance, never for safety (that is :class:`TerrainLimits`). Only the
        samples within ``reach_m`` of a point on both plan axes (and a sample more) can be
        nearer than ``reach_m``, so only those are sampled and searched: the same distances,
        without the rest of the box (a flight's band is a fraction of it).
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(pts) == 0:
            return np.empty(0)
        return _nearest(self._samples(pts, self._sample_grid(pts, reach_m), reach_m), pts, reach_m)

    def _sample_grid(self, pts: np.ndarray, reach_m: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """Where :meth:`distance` samples the surface for ``pts``: the grid's corner, spacing and
        sample coordinates on each axis over their bounding box grown by the reach."""
        lo, hi = pts[:, :2].min(axis=0) - reach_m, pts[:, :2].max(axis=0) + reach_m
        step = max(self.cell / 4.0, math.sqrt(float(np.prod(hi - lo)) / 1e6))
        return lo, step, np.arange(lo[0], hi[0] + step, step), np.arange(lo[1], hi[1] + step, step)

    def _samples(self, pts: np.ndarray, grid: tuple[np.ndarray, float, np.ndarray, np.ndarray],
                 within_m: float) -> np.ndarray:
        """The surface samples (M, 3) of ``grid`` within ``within_m`` of a point on both plan
        axes, and a sample more (over no data: none)."""
        lo, step, ax, ay = grid
        # each point's box of sample indices [i0, i1) x [j0, j1), one sample wider each way,
        # marked by +1/-1 at its corners and summed up both axes
        i0, j0 = np.maximum(np.floor((pts[:, :2] - within_m - lo) / step).astype(np.int64) - 1, 0).T
        i1, j1 = np.minimum(np.ceil((pts[:, :2] + within_m - lo) / step).astype(np.int64) + 2,
                            [len(ax), len(ay)]).T
        near = np.zeros((len(ay) + 1, len(ax) + 1), np.int32)
        for j, i, sign in ((j0, i0, 1), (j1, i1, 1), (j1, i0, -1), (j0, i1, -1)):
            np.add.at(near, (j, i), sign)
        jj, ii = np.nonzero(near.cumsum(axis=0).cumsum(axis=1)[:-1, :-1] > 0)
        xy = np.column_stack([ax[ii], ay[jj]])
        z = self.ground(xy)
        return np.column_stack([xy, z])[np.isfinite(z)]

    def least_distance(self, points: np.ndarray, reach_m: float = 60.0) -> float:
        """``distance(points, reach_m).min()``, measured only at the points that could hold it.

        The least height of a point above the ground under it bounds the least distance D from
        above. No ground within D of a point rises above the highest node of the cells around
        it, so a point more than D above that node is farther than D from the surface. Of the
        samples, only those within the lowest point's distance to a sample next to it can be the
        nearest one to a point (hill_town's key-view replan: 11,000 -> 6,500 samples).
        """
        from scipy.ndimage import maximum_filter

        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if len(pts) == 0:
            return float(reach_m)
        height = pts[:, 2] - self.ground(pts[:, :2])
        if not np.isfinite(height).any():
            return float(self.distance(pts, reach_m).min())
        bound = min(float(np.nanmin(height)), reach_m)
        k = math.ceil(max(bound, 0.0) / self.cell) + 1
        ny, nx = self.amsl.shape
        i = np.clip(np.rint((pts[:, 0] - self.x0) / self.cell).astype(np.int64), 0, nx - 1)
        j = np.clip(np.rint((pts[:, 1] - self.y0) / self.cell).astype(np.int64), 0, ny - 1)
        i0, j0 = max(int(i.min()) - k, 0), max(int(j.min()) - k, 0)
        window = self.amsl[j0:int(j.max()) + k + 1, i0:int(i.max()) + k + 1]
        top = maximum_filter(np.where(np.isnan(window), -np.inf, window), size=2 * k + 1, mode="nearest")
        near = pts[:, 2] - (top[j - j0, i - i0] - self.datum_amsl_m) <= bound + 1e-9
        if not near.any():  # the bound is the reach: every point is farther than that
            return float(reach_m)
        pts = pts[near]
        grid = lo, step, ax, ay = self._sample_grid(pts, reach_m)  # where distance(pts) samples
        lowest = pts[np.nanargmin(height[near])]
        i, j = np.floor((lowest[:2] - lo) / step).astype(np.int64)  # its samples around it:
        xy = np.array([(ax[a], ay[b]) for a in (i, i + 1) for b in (j, j + 1) if a < len(ax) and b < len(ay)])
        around = np.column_stack([xy, self.ground(xy)]) - lowest
        # the nearest sample of some point is at most this far (1e-6: the KD-tree's rounding)
        within = min(reach_m, float(np.nanmin(np.sqrt((around * around).sum(axis=1)), initial=np.inf)) + 1e-6)
        return float(_nearest(self._samples(pts, grid, within), pts, reach_m).min())

    def limits(self, radius_m: float, floor_m: float, ceiling_m: float) -> TerrainLimits:
        return TerrainLimits(self, radius_m, floor_m, ceiling_m)


def _nearest(surface: np.ndarray, pts: np.ndarray, reach_m: float) -> np.ndarray:
    """Distance from each point to the nearest surface sample, at most ``reach_m``."""
    from scipy.spatial import cKDTree

    if len(surface) == 0:
        return np.full(len(pts), float(reach_m))
    dist, _ = cKDTree(surface).query(pts, distance_upper_bound=reach_m)
    return np.minimum(dist, reach_m)


def bilinear(t: Terrain, grid: np.ndarray, xy: np.ndarray, fill: float) -> np.ndarray:
    """Bilinear sample of a node grid laid out like ``t`` at local points; ``fill`` off the grid."""
    return bilinear_grids(t, (grid,), xy, (fill,))[0]


def bilinear_grids(t: Terrain, grids: tuple[np.ndarray, ...], xy: np.ndarray,
                   fills: tuple[float, ...]) -> list[np.ndarray]:
    """:func:`bilinear` of several grids of one layout at the same points: their cells and weights
    found once, the corners taken by flat index (the moves test a hundred thousand points a replan)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    ny, nx = grids[0].shape
    u = (xy[:, 0] - t.x0) / t.cell
    v = (xy[:, 1] - t.y0) / t.cell
    ok = (u >= 0) & (v >= 0) & (u <= nx - 1) & (v <= ny - 1)
    i = np.minimum(np.maximum(np.floor(u).astype(np.int64), 0), max(nx - 2, 0))  # ints: no clip's checks
    j = np.minimum(np.maximum(np.floor(v).astype(np.int64), 0), max(ny - 2, 0))
    fu, fv = np.clip(u - i, 0.0, 1.0), np.clip(v - j, 0.0, 1.0)
    gu, gv = 1 - fu, 1 - fv
    c00 = j * nx + i  # corners (i, j), (i1, j), (i, j1), (i1, j1) with i1 = min(i + 1, nx - 1)
    c10 = c00 + (np.minimum(i + 1, nx - 1) - i)
    up = (np.minimum(j + 1, ny - 1) - j) * nx
    c01, c11 = c00 + up, c10 + up
    out = []
    for grid, fill in zip(grids, fills):
        g = grid.ravel()
        value = (g.take(c00) * gu + g.take(c10) * fu) * gv + (g.take(c01) * gu + g.take(c11) * fu) * fv
        out.append(np.where(ok, value, fill))
    return out


class TerrainLimits:
    """The flyable slab over the terrain: z between ``low`` and ``high`` at every node (local z).

    ``low`` is the higher of h_min above the ground and r_s above the highest ground within
    r_s (plus the reach of bilinear cells): a point above it is at least r_s from the terrain
    surface in any direction, so the terrain is a no-fly zone with clearance r_s. ``high`` is the
    ceiling above the ground below. No data counts as no-fly (``low`` = +NO_FLY_M).
    """

    def __init__(self, terrain: Terrain, radius_m: float, floor_m: float, ceiling_m: float):
        from scipy import ndimage  # 0.3 s to load: a scene without terrain never needs it

        self.terrain = terrain
        ground = terrain.amsl - terrain.datum_amsl_m
        missing = np.isnan(ground)
        reach = int(math.ceil(radius_m / terrain.cell)) + 3  # r_s plus two cells each way
        yy, xx = np.mgrid[-reach:reach + 1, -reach:reach + 1]
        disk = np.hypot(xx, yy) * terrain.cell <= radius_m + 3.0 * terrain.cell
        highest = ndimage.maximum_filter(np.where(missing, NO_FLY_M, ground), footprint=disk,
                                         mode="nearest")
        self.low = np.maximum(highest + radius_m, np.where(missing, NO_FLY_M, ground + floor_m))
        self.low = np.minimum(self.low, NO_FLY_M)
        self.high = np.where(missing, -NO_FLY_M, ground + ceiling_m)
        # any point within one cell (per axis) of a node lies in cells whose nodes are its 3x3
        self.low_bound = ndimage.maximum_filter(self.low, size=3, mode="nearest")
        self.high_bound = ndimage.minimum_filter(self.high, size=3, mode="nearest")

    def at(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) flyable z at points, bilinear; off the model nothing is flyable."""
        low, high = bilinear_grids(self.terrain, (self.low, self.high), xy, (NO_FLY_M, -NO_FLY_M))
        return low, high

    def outside(self, points: np.ndarray, tol_m: float = 1e-6) -> np.ndarray:
        """True where a point is below ``low`` or above ``high`` (N,).

        A point on the model between its nearest node's 3x3 bounds (which hold for every point
        of the cells around the node, bilinear sums a nanometre off at most) is inside: only the
        others (a few in a thousand of a move's samples) are sampled bilinearly.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        t, (ny, nx) = self.terrain, self.low.shape
        u, v, z = (pts[:, 0] - t.x0) / t.cell, (pts[:, 1] - t.y0) / t.cell, pts[:, 2]
        on = (u >= 0) & (v >= 0) & (u <= nx - 1) & (v <= ny - 1)  # on the model: its node's cells hold it
        low, high = self.bounds_at(pts[:, :2])
        slack = 1e-9 - tol_m  # the bilinear sums' rounding, less the tolerance
        sure = on & (z >= low + slack) & (z <= high - slack)
        out = np.zeros(len(pts), dtype=bool)
        rest = np.flatnonzero(~sure)
        if len(rest):
            low, high = self.at(pts[rest, :2])
            out[rest] = (z[rest] < low - tol_m) | (z[rest] > high + tol_m)
        return out

    def segments_outside(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """True where a straight segment a->b may leave the slab anywhere along it (M,).

        Samples at most half a cell apart; each stretch around a sample is within one cell of
        the sample's nearest node, so the 3x3 bounds there hold for it, and z varies by at most
        half a step's climb over it.
        """
        a = np.asarray(a, dtype=float).reshape(-1, 3)
        out = np.zeros(len(a), dtype=bool)
        if len(a) == 0:
            return out
        p, owner, slack, low, high = self._samples(a, b)
        za, zb = a[owner, 2], np.reshape(b, (-1, 3))[owner, 2]
        lo = np.maximum(p[:, 2] - slack, np.minimum(za, zb))  # z over the stretch, within the ends
        hi = np.minimum(p[:, 2] + slack, np.maximum(za, zb))
        bad = (lo < low - 1e-6) | (hi > high + 1e-6)
        np.logical_or.at(out, owner, bad)
        return out

    def along(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) bounds at the samples of one segment that :meth:`segments_outside` tests."""
        _, _, _, low, high = self._samples(np.reshape(a, (1, 3)), np.reshape(b, (1, 3)))
        return low, high

    def bounds_at(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) bounds that hold within one cell of each point's nearest node."""
        t = self.terrain
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        ny, nx = self.low.shape
        i = np.rint((xy[:, 0] - t.x0) / t.cell).astype(np.int64)
        j = np.rint((xy[:, 1] - t.y0) / t.cell).astype(np.int64)
        on = (i >= 0) & (j >= 0) & (i < nx) & (j < ny)
        node = np.where(on, j * nx + i, 0)
        return (np.where(on, self.low_bound.ravel().take(node), NO_FLY_M),
                np.where(on, self.high_bound.ravel().take(node), -NO_FLY_M))

    def _samples(self, a: np.ndarray, b: np.ndarray):
        """Sample points, their segment, z slack and the (low, high) bounds at their nodes."""
        a = np.asarray(a, dtype=float).reshape(-1, 3)
        b = np.asarray(b, dtype=float).reshape(-1, 3)
        t = self.terrain
        steps = np.maximum(np.ceil(np.linalg.norm(b[:, :2] - a[:, :2], axis=1) / (0.5 * t.cell)),
                           1).astype(np.int64)
        owner = np.repeat(np.arange(len(a)), steps + 1)
        first = np.repeat(np.cumsum(steps + 1) - (steps + 1), steps + 1)
        f = (np.arange(len(owner)) - first) / steps[owner]
        p = a[owner] + (b[owner] - a[owner]) * f[:, None]
        slack = 0.5 * np.abs(b[owner, 2] - a[owner, 2]) / steps[owner]
        low, high = self.bounds_at(p[:, :2])
        return p, owner, slack, low, high
