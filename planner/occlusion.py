"""Occlusion of a landmark's surface by the other structures, via horizon maps on a height field.

The scene is 2.5D, so "is the segment from a surface point p to a viewer v blocked?" is a
height-field question: does the segment pass below the roof of a structure somewhere between
them? For each probe point p we march outwards along ``N_AZIMUTH`` compass directions through a
height map of the occluders and keep the running maximum of the elevation slope
(H(r) - z_p) / r: the horizon of p as a function of distance. A viewer at horizontal distance r
and slope s from p sees p iff s exceeds the horizon slope of its direction just before r.

Building the maps costs (probes x azimuths x radii) look-ups once per landmark; a query costs
one look-up per (viewer, probe) pair, which keeps occlusion cheap for thousands of voxels.
Structures are treated as solid from the ground up (``base_m`` is ignored), which can only
over-estimate occlusion under bridges and overhangs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from planner.saliency import polygons
from planner.scene import Structure

N_AZIMUTH = 180  # 2 degree sectors
CELL_M = 2.0  # height map resolution; also the radial step of the horizon march


class HorizonOcclusion:
    """Horizon maps of ``probes`` (P,3) against ``occluders`` within ``reach_m`` of the probes."""

    def __init__(self, occluders: Sequence[Structure], probes: np.ndarray, reach_m: float,
                 *, cell_m: float = CELL_M, n_azimuth: int = N_AZIMUTH):
        self.probes = np.asarray(probes, dtype=float).reshape(-1, 3)
        self.cell_m = float(cell_m)
        self.n_azimuth = int(n_azimuth)
        lo = self.probes[:, :2].min(axis=0) - reach_m
        hi = self.probes[:, :2].max(axis=0) + reach_m
        self.origin = lo
        self.heights = _height_map(occluders, lo, hi, self.cell_m)
        self.horizon = self._horizons(math.ceil(reach_m / self.cell_m))

    def _lookup(self, xy: np.ndarray) -> np.ndarray:
        """Height-map values at ground points (..., 2); 0 outside the map."""
        ij = np.floor((xy - self.origin) / self.cell_m).astype(np.int64)
        ny, nx = self.heights.shape
        ok = (ij[..., 0] >= 0) & (ij[..., 0] < nx) & (ij[..., 1] >= 0) & (ij[..., 1] < ny)
        return np.where(ok, self.heights[np.clip(ij[..., 1], 0, ny - 1), np.clip(ij[..., 0], 0, nx - 1)], 0.0)

    def _horizons(self, n_radii: int) -> np.ndarray:
        """Running maximum of the occluders' elevation slope, (P, azimuths, radii) float32."""
        az = 2.0 * np.pi * np.arange(self.n_azimuth + 1) / self.n_azimuth - np.pi  # -pi..pi, both ends
        radii = self.cell_m * (np.arange(n_radii) + 1.0)
        ray = np.stack([np.cos(az)[:, None] * radii, np.sin(az)[:, None] * radii], axis=-1)
        out = np.empty((len(self.probes), len(az), n_radii), dtype=np.float32)
        for i, p in enumerate(self.probes):  # one (azimuths x radii) march per probe, ~100 probes
            slope = (self._lookup(p[:2] + ray) - p[2]) / radii
            out[i] = np.maximum.accumulate(slope, axis=1)
        return out

    def visible(self, viewers: np.ndarray) -> np.ndarray:
        """True where viewer v (V,3) has a clear line of sight to probe p: (V, P) bool."""
        d = np.asarray(viewers, dtype=np.float32).reshape(-1, 1, 3) - self.probes.astype(np.float32)[None]
        dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
        r = np.sqrt(dx * dx + dy * dy)
        n_probes, n_az, n_radii = self.horizon.shape
        turns = np.arctan2(dy, dx) * np.float32((n_az - 1) / (2.0 * np.pi)) + np.float32((n_az - 1) / 2.0 + 0.5)
        sector = turns.astype(np.int32)  # nearest of the n_azimuth + 1 directions from -pi to pi
        k = np.minimum((r * np.float32(1.0 / self.cell_m)).astype(np.int32) - 1, n_radii - 1)
        flat = (np.arange(n_probes) * n_az + sector) * n_radii + np.maximum(k, 0)
        horizon = self.horizon.ravel()[flat]  # last radius strictly before the viewer
        return (k < 0) | (dz > horizon * r)


def _height_map(structures: Sequence[Structure], lo: np.ndarray, hi: np.ndarray, cell_m: float) -> np.ndarray:
    """Max roof height per ground cell (rows = y, cols = x) of the structures, 0 where none."""
    nx, ny = (int(v) for v in np.ceil((hi - lo) / cell_m))
    heights = np.zeros((ny, nx), dtype=np.float32)
    scale = 16  # cv2 sub-pixel shift of 4 bits
    for s in sorted(structures, key=lambda s: s.height_m):  # taller roofs painted last win
        for poly in polygons(s.footprint):
            rings = [poly.exterior, *poly.interiors]
            pts = [np.rint(((np.asarray(r.coords)[:, :2] - lo) / cell_m - 0.5) * scale).astype(np.int32)
                   for r in rings]
            cv2.fillPoly(heights, pts, float(s.height_m), lineType=cv2.LINE_8, shift=4)
    return heights
