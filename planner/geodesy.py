"""Local ENU metres <-> WGS84, through pyproj.

The 2.5D scene has flat ground, so the horizontal frame is an azimuthal equidistant projection
centred on the scene origin (distances from the origin exact, scale error below 1e-6 within
10 km) and z is height above the origin's ground altitude. Grid north differs from true north by
the meridian convergence, under 0.1 degree within a 10 km scene, which we neglect for headings.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import CRS, Transformer

from planner.scene import GeoOrigin


@lru_cache(maxsize=32)
def _transformers(lat: float, lon: float) -> tuple[Transformer, Transformer]:
    local = CRS.from_proj4(f"+proj=aeqd +lat_0={lat!r} +lon_0={lon!r} +x_0=0 +y_0=0 +datum=WGS84 +units=m")
    to_local = Transformer.from_crs("EPSG:4326", local, always_xy=True)
    to_geo = Transformer.from_crs(local, "EPSG:4326", always_xy=True)
    return to_local, to_geo


def local_crs(origin: GeoOrigin) -> CRS:
    """The local frame's projected CRS (for reprojecting rasters into it)."""
    return _transformers(origin.lat, origin.lon)[0].target_crs


def to_local(origin: GeoOrigin, lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Longitude/latitude (degrees) to local x east, y north (metres)."""
    forward, _ = _transformers(origin.lat, origin.lon)
    x, y = forward.transform(np.asarray(lon, dtype=float), np.asarray(lat, dtype=float))
    return np.asarray(x), np.asarray(y)


def to_geographic(origin: GeoOrigin, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local x, y (metres) to longitude, latitude (degrees)."""
    _, inverse = _transformers(origin.lat, origin.lon)
    lon, lat = inverse.transform(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    return np.asarray(lon), np.asarray(lat)


def transformer_from(crs: str | CRS, origin: GeoOrigin) -> Transformer:
    """A transformer from a projected CRS (e.g. EPSG:28992 of a CityJSON file) to local metres."""
    forward, _ = _transformers(origin.lat, origin.lon)
    return Transformer.from_crs(CRS.from_user_input(crs), forward.target_crs, always_xy=True)


def lonlat_of(crs: str | CRS, x: float, y: float) -> tuple[float, float]:
    """Longitude and latitude of a point given in another CRS."""
    t = Transformer.from_crs(CRS.from_user_input(crs), "EPSG:4326", always_xy=True)
    lon, lat = t.transform(x, y)
    return float(lon), float(lat)
