"""Footprint geometry shared by the readers: projection to local metres, repair, origin choice."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from planner.geodesy import to_local
from planner.io.notes import Notes
from planner.scene import GeoOrigin

_POLYGON = 3  # shapely type id
MIN_AREA_M2 = 1e-3  # below this a footprint is a line or a point, not an obstacle

REPAIRED = "{n} self-intersecting footprint{s} {were} repaired with shapely.make_valid"
DEGENERATE = "{n} footprint{s} of zero area {were} dropped"


def origin_at_centre(lonlat_bounds: np.ndarray) -> GeoOrigin:
    """Origin at the centre of a (lon_min, lat_min, lon_max, lat_max) box, on the ground (DESIGN §3)."""
    lon0, lat0, lon1, lat1 = (float(v) for v in lonlat_bounds)
    return GeoOrigin(lat=(lat0 + lat1) / 2.0, lon=(lon0 + lon1) / 2.0, alt_m=0.0)


def transform_xy(geoms: np.ndarray, fn: Callable[[np.ndarray, np.ndarray], tuple]) -> np.ndarray:
    """Apply ``fn(x, y) -> (x', y')`` to every vertex of an array of geometries, vectorised."""
    return shapely.transform(np.asarray(geoms, dtype=object),
                             lambda c: np.column_stack(fn(c[:, 0], c[:, 1])))


def lonlat_to_local(geoms: np.ndarray, origin: GeoOrigin) -> np.ndarray:
    """Project an array of lon/lat geometries to local metres."""
    return transform_xy(geoms, lambda lon, lat: to_local(origin, lon, lat))


def polygons(geom: BaseGeometry) -> list[Polygon]:
    """The polygons in a geometry; ``make_valid`` may nest them in a collection beside lines."""
    parts = shapely.get_parts(shapely.get_parts(geom))
    keep = (shapely.get_type_id(parts) == _POLYGON) & ~shapely.is_empty(parts)
    return list(parts[keep])


def clean(geom: BaseGeometry, label: str, notes: Notes) -> list[Polygon]:
    """Valid polygons of non-zero area from a footprint, repairing self-intersections with a note."""
    if not geom.is_valid:
        geom = shapely.make_valid(geom)
        notes.add(REPAIRED, label)
    parts = np.array(polygons(geom), dtype=object)
    return list(parts[shapely.area(parts) >= MIN_AREA_M2]) if len(parts) else []
