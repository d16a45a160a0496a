"""Elevation models: a GeoTIFF in any CRS, or a CityJSON TINRelief, as a :class:`Terrain`.

The raster is reprojected (bilinear, with rasterio) onto a grid of nodes in the local frame,
about as fine as the file and at most ``MAX_NODES`` per side, over the scene's area plus a margin
that holds its viewing spaces and routes. Heights are metres AMSL (feet are converted when the
band says so). No-data cells stay NaN: the planner treats them as places it cannot fly.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import shapely

from planner.errors import SceneError
from planner.geodesy import local_crs
from planner.scene import GeoOrigin
from planner.terrain import Terrain

MAX_NODES = 1024  # per side of the local grid
MARGIN_M = 1500.0  # around the scene's extent: viewing spaces and routes reach this far
PLAUSIBLE_M = (-1000.0, 9000.0)  # AMSL; values outside are no data (e.g. an undeclared -32768)
_FEET = ("ft", "foot", "feet", "us-ft", "us survey foot")


def read_geotiff(path: str | os.PathLike[str], origin: GeoOrigin,
                 extent: tuple[float, float, float, float], label: str | None = None) -> Terrain:
    """The GeoTIFF's first band as a Terrain over ``extent`` (local metres) plus the margin."""
    import rasterio
    from rasterio.crs import CRS
    from rasterio.errors import RasterioError
    from affine import Affine
    from rasterio.warp import Resampling, reproject, transform_bounds

    label = label or str(path)
    file = Path(path)
    if not file.is_file():
        raise SceneError("elevation model not found" if not file.exists() else "is not a file",
                         path=label)
    try:
        with rasterio.open(file) as src:
            if src.crs is None:
                raise SceneError("the elevation model has no coordinate reference system; "
                                 "georeference it (e.g. gdal_edit.py -a_srs EPSG:...)", path=label)
            dst_crs = CRS.from_wkt(local_crs(origin).to_wkt())
            left, bottom, right, top = transform_bounds(src.crs, dst_crs, *src.bounds,
                                                        densify_pts=21)
            x0, y0 = max(left, extent[0] - MARGIN_M), max(bottom, extent[1] - MARGIN_M)
            x1, y1 = min(right, extent[2] + MARGIN_M), min(top, extent[3] + MARGIN_M)
            if not (x0 < x1 and y0 < y1):
                raise SceneError("the elevation model does not cover the scene", path=label)
            native = min((right - left) / src.width, (top - bottom) / src.height)
            cell = max(native, max(x1 - x0, y1 - y0) / (MAX_NODES - 1), 0.5)
            nx, ny = int(math.floor((x1 - x0) / cell)) + 1, int(math.floor((y1 - y0) / cell)) + 1
            grid = np.full((ny, nx), np.nan, dtype=np.float64)
            top_row = y0 + (ny - 1) * cell
            reproject(source=rasterio.band(src, 1), destination=grid, src_transform=src.transform,
                      src_crs=src.crs, src_nodata=src.nodata, dst_transform=Affine(
                          cell, 0.0, x0 - cell / 2, 0.0, -cell, top_row + cell / 2),
                      dst_crs=dst_crs, dst_nodata=np.nan, resampling=Resampling.bilinear)
            unit = (src.units[0] or "").lower() if src.units else ""
    except RasterioError as exc:
        raise SceneError(f"not a readable elevation model (GeoTIFF): {exc}", path=label) from None
    if unit in _FEET:
        grid *= 0.3048
    grid[(grid < PLAUSIBLE_M[0]) | (grid > PLAUSIBLE_M[1])] = np.nan
    if np.isnan(grid).all():
        raise SceneError("the elevation model holds no data over the scene", path=label)
    return Terrain(x0=float(x0), y0=float(y0), cell=float(cell), amsl=grid[::-1].copy(),
                   source=str(file.resolve()))


def from_tin(xyz: np.ndarray, triangles: np.ndarray, source: str) -> Terrain:
    """A Terrain sampled from a triangulated surface (local x, y, z AMSL); NaN off the triangles.

    Each node takes the plane of the triangle it falls in (barycentric weights), so the grid
    reproduces the TIN at its nodes; the cell follows the triangles' mean size.
    """
    xyz = np.asarray(xyz, dtype=float)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    corners = xyz[tri]  # (T, 3, 3)
    x0, y0 = xyz[:, :2].min(axis=0)
    x1, y1 = xyz[:, :2].max(axis=0)
    u, v = corners[:, 1, :2] - corners[:, 0, :2], corners[:, 2, :2] - corners[:, 0, :2]
    area = float(np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]).sum() / 2.0)
    cell = max(math.sqrt(2.0 * area / max(len(tri), 1)) / 2.0,
               max(x1 - x0, y1 - y0) / (MAX_NODES // 2 - 1), 0.5)
    nx, ny = int(math.floor((x1 - x0) / cell)) + 1, int(math.floor((y1 - y0) / cell)) + 1
    gx, gy = np.meshgrid(x0 + cell * np.arange(nx), y0 + cell * np.arange(ny))
    nodes = np.column_stack([gx.ravel(), gy.ravel()])
    polys = shapely.polygons(corners[:, :, :2])
    node, face = shapely.STRtree(polys).query(shapely.points(nodes), predicate="intersects")
    a, b, c = (corners[face, k] for k in range(3))
    det = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    ok = np.abs(det) > 1e-12
    p = nodes[node]
    w1 = np.where(ok, ((b[:, 1] - c[:, 1]) * (p[:, 0] - c[:, 0])
                       + (c[:, 0] - b[:, 0]) * (p[:, 1] - c[:, 1])) / np.where(ok, det, 1.0), 0.0)
    w2 = np.where(ok, ((c[:, 1] - a[:, 1]) * (p[:, 0] - c[:, 0])
                       + (a[:, 0] - c[:, 0]) * (p[:, 1] - c[:, 1])) / np.where(ok, det, 1.0), 0.0)
    z = w1 * a[:, 2] + w2 * b[:, 2] + (1.0 - w1 - w2) * c[:, 2]
    grid = np.full(len(nodes), np.nan)
    grid[node[ok]] = z[ok]
    return Terrain(x0=float(x0), y0=float(y0), cell=float(cell), amsl=grid.reshape(ny, nx),
                   source=source)
