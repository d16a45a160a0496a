"""Occlusion of a landmark's surface by structures, via horizon maps on a height field.

The scene is 2.5D, so "is the segment from a surface point p to a viewer v blocked?" is a
height-field question: does the segment pass below a roof somewhere between them? For each probe
point p we march outwards along ``N_AZIMUTH`` compass directions through a height map of the
occluders and keep the running maximum of the elevation slope (H(r) - z_p) / r: the horizon of p
as a function of distance. A viewer at horizontal distance r and slope s from p sees p iff s
exceeds the horizon slope of its direction just before r.

Building the maps costs (probes x azimuths x radii) look-ups once per landmark; a query costs
one look-up per (viewer, probe) pair, which keeps occlusion cheap for thousands of voxels.
Structures are treated as solid from the ground up (``base_m`` is ignored), which can only
over-estimate occlusion under bridges and overhangs. Over a terrain model the height map starts
from the ground, so a ridge hides what lies behind it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from planner.field.saliency import polygons
from planner.scene import Structure
from planner.terrain import Terrain

_NO_GROUND = -1e4  # height-map value where the terrain model has no data: hides nothing

N_AZIMUTH = 180  # 2 degree sectors
CELL_M = 2.0  # height map resolution; also the radial step of the horizon march
_WALL_SECTORS = 8  # probes never mix wall samples whose normals differ by more than ~45 degrees


def probe_clusters(points: np.ndarray, normals: np.ndarray, spacing_m: float,
                   anchor_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Group surface samples into probes: cubes of ``spacing_m`` split by facing direction.

    Returns the probes' mean positions (P,3), mean unit normals (P,3), and each sample's probe
    (S,). Cubes are aligned on ``anchor_xy`` so that symmetric landmarks get symmetric probes.
    """
    cell = np.floor((points - np.array([*anchor_xy, 0.0])) / spacing_m).astype(np.int64)
    sector = np.rint(np.arctan2(normals[:, 1], normals[:, 0]) / (2 * np.pi / _WALL_SECTORS)) % _WALL_SECTORS
    facing = np.where(normals[:, 2] > 0.5, _WALL_SECTORS, sector).astype(np.int64)
    _, probe = np.unique(np.column_stack([cell, facing]), axis=0, return_inverse=True)
    probe = probe.ravel()
    count = np.bincount(probe)[:, None]
    centre = np.stack([np.bincount(probe, points[:, k]) for k in range(3)], axis=1) / count
    normal = np.stack([np.bincount(probe, normals[:, k]) for k in range(3)], axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return centre, normal, probe


class HorizonOcclusion:
    """Horizon maps of ``probes`` (P,3) against ``occluders`` within ``reach_m`` of the probes."""

    def __init__(self, occluders: Sequence[Structure], probes: np.ndarray, reach_m: float,
                 *, cell_m: float = CELL_M, n_azimuth: int = N_AZIMUTH, terrain: Terrain | None = None):
        self.probes = np.asarray(probes, dtype=float).reshape(-1, 3)
        self.cell_m = float(cell_m)
        n_radii = max(1, math.ceil(reach_m / self.cell_m))
        margin = (n_radii + 2) * self.cell_m  # every march stays inside the map
        self.origin = self.probes[:, :2].min(axis=0) - margin
        heights = _height_map(occluders, self.origin, self.probes[:, :2].max(axis=0) + margin, self.cell_m,
                              terrain)
        self.horizon = self._horizons(heights, n_radii, n_azimuth)

    def _horizons(self, heights: np.ndarray, n_radii: int, n_azimuth: int) -> np.ndarray:
        """Running maximum of the occluders' elevation slope, (radii, P, n_azimuth + 1) float32.

        Azimuths run from -pi to pi inclusive so that a query never wraps around. Each probe is
        snapped to its height-map cell, so the march is one gather per radius at fixed cell
        offsets, for all probes and azimuths at once (numpy's maximum.accumulate is several times
        slower than this loop of whole-row maxima).
        """
        nx = heights.shape[1]
        az = 2.0 * np.pi * np.arange(n_azimuth + 1) / n_azimuth - np.pi
        radii = self.cell_m * (np.arange(n_radii) + 1.0)
        steps = np.rint(np.stack([np.cos(az)[:, None] * radii, np.sin(az)[:, None] * radii]) / self.cell_m)
        offsets = np.ascontiguousarray((steps[1] * nx + steps[0]).astype(np.int64).T)  # (radii, azimuths)
        cells = np.floor((self.probes[:, :2] - self.origin) / self.cell_m).astype(np.int64)
        start = (cells[:, 1] * nx + cells[:, 0])[:, None]
        flat = heights.ravel()
        z = self.probes[:, 2].astype(np.float32)[:, None]
        inv_r = (1.0 / radii).astype(np.float32)
        out = np.empty((n_radii, len(self.probes), len(az)), dtype=np.float32)
        for j in range(n_radii):
            slope = flat.take(start + offsets[j])  # 3x faster than np.take(..., out=), which buffers
            slope -= z
            slope *= inv_r[j]
            if j:
                np.maximum(out[j - 1], slope, out=out[j])
            else:
                out[j] = slope
        return out

    def visible(self, viewers: np.ndarray) -> np.ndarray:
        """True where viewer v (V,3) has a clear line of sight to probe p: (V, P) bool."""
        v = np.asarray(viewers, dtype=np.float32).reshape(-1, 3)
        p = self.probes.astype(np.float32)
        dx, dy, dz = (v[:, i, None] - p[None, :, i] for i in range(3))
        r = np.sqrt(dx * dx + dy * dy)
        n_radii, n_probes, n_az = self.horizon.shape
        turns = np.arctan2(dy, dx) * np.float32((n_az - 1) / (2.0 * np.pi)) + np.float32((n_az - 1) / 2.0 + 0.5)
        sector = turns.astype(np.int32)  # nearest of the azimuths from -pi to pi
        k = np.minimum((r * np.float32(1.0 / self.cell_m)).astype(np.int32) - 1, n_radii - 1)
        flat = (np.maximum(k, 0) * n_probes + np.arange(n_probes, dtype=np.int32)) * n_az + sector
        horizon = np.take(self.horizon, flat)  # last radius strictly before the viewer
        return (k < 0) | (dz > horizon * r)


def _height_map(structures: Sequence[Structure], lo: np.ndarray, hi: np.ndarray, cell_m: float,
                terrain: Terrain | None = None) -> np.ndarray:
    """Max roof height per cell (rows = y, cols = x) of the structures, else the ground (0 if flat)."""
    nx, ny = (int(v) for v in np.ceil((hi - lo) / cell_m))
    heights = np.zeros((ny, nx), dtype=np.float32)
    if terrain is not None:
        gx, gy = np.meshgrid(lo[0] + cell_m * (np.arange(nx) + 0.5), lo[1] + cell_m * (np.arange(ny) + 0.5))
        ground = terrain.ground(np.column_stack([gx.ravel(), gy.ravel()])).reshape(ny, nx)
        heights[:] = np.where(np.isfinite(ground), ground, _NO_GROUND)
    scale = 16  # cv2 sub-pixel coordinates with shift=4
    for s in sorted(structures, key=lambda s: s.height_m):  # taller roofs painted last win
        for poly in polygons(s.footprint):
            rings = [poly.exterior, *poly.interiors]
            pts = [np.rint(((np.asarray(r.coords)[:, :2] - lo) / cell_m - 0.5) * scale).astype(np.int32)
                   for r in rings]
            cv2.fillPoly(heights, pts, float(s.height_m), lineType=cv2.LINE_8, shift=4)
    return heights
