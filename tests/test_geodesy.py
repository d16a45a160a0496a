"""Local ENU metres <-> WGS84: round trips below 1 cm at 10 km, true distances, CRS transforms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import Geod, Transformer

from planner import GeoOrigin
from planner.geodesy import lonlat_of, to_geographic, to_local, transformer_from

GEOD = Geod(ellps="WGS84")
ORIGINS = [GeoOrigin(51.5139, -0.0983), GeoOrigin(-33.86, 151.21), GeoOrigin(0.0, 0.0),
           GeoOrigin(69.65, 18.96), GeoOrigin(22.4826, 113.913)]


def ring_of_points(radius_m: float, n: int = 72) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return radius_m * np.sin(t), radius_m * np.cos(t)


@pytest.mark.parametrize("origin", ORIGINS, ids=lambda o: f"{o.lat},{o.lon}")
def test_round_trip_below_a_centimetre_at_10_km(origin: GeoOrigin) -> None:
    x, y = ring_of_points(10_000.0)
    lon, lat = to_geographic(origin, x, y)
    x2, y2 = to_local(origin, lon, lat)
    assert np.hypot(x2 - x, y2 - y).max() < 0.01


@pytest.mark.parametrize("origin", ORIGINS, ids=lambda o: f"{o.lat},{o.lon}")
def test_local_distance_and_bearing_from_origin_are_geodesic(origin: GeoOrigin) -> None:
    x, y = ring_of_points(10_000.0)
    lon, lat = to_geographic(origin, x, y)
    azimuth, _, distance = GEOD.inv(np.full_like(lon, origin.lon), np.full_like(lat, origin.lat), lon, lat)
    assert np.abs(distance - 10_000.0).max() < 0.01
    bearing = np.degrees(np.arctan2(x, y))
    assert np.abs((azimuth - bearing + 180) % 360 - 180).max() < 1e-6


def test_axes_point_east_and_north() -> None:
    origin = GeoOrigin(47.0, 8.0)
    lon, lat = to_geographic(origin, np.array([1000.0, 0.0]), np.array([0.0, 1000.0]))
    assert lon[0] > 8.0 and lat[0] == pytest.approx(47.0, abs=1e-4)
    assert lat[1] > 47.0 and lon[1] == pytest.approx(8.0, abs=1e-12)


@settings(max_examples=25, deadline=None)
@given(lat=st.floats(-80, 80), lon=st.floats(-179, 179), dx=st.floats(-10_000, 10_000),
       dy=st.floats(-10_000, 10_000))
def test_round_trip_anywhere(lat: float, lon: float, dx: float, dy: float) -> None:
    origin = GeoOrigin(lat, lon)
    plon, plat = to_geographic(origin, np.array([dx]), np.array([dy]))
    x, y = to_local(origin, plon, plat)
    assert np.hypot(x[0] - dx, y[0] - dy) < 0.01


def test_rd_new_to_local_matches_going_through_wgs84() -> None:
    """EPSG:28992 (Dutch RD New, the horizontal part of CityJSON's EPSG:7415) into local metres."""
    x_rd, y_rd = 84_900.0, 447_600.0  # Delft
    lon, lat = lonlat_of("EPSG:28992", x_rd, y_rd)
    assert lat == pytest.approx(52.01, abs=0.02) and lon == pytest.approx(4.36, abs=0.02)
    origin = GeoOrigin(lat, lon)
    t = transformer_from("EPSG:28992", origin)
    x, y = t.transform(np.array([x_rd, x_rd + 500.0]), np.array([y_rd, y_rd + 300.0]))
    assert np.hypot(x[0], y[0]) < 0.01
    direct = Transformer.from_crs("EPSG:28992", "EPSG:4326", always_xy=True)
    lon2, lat2 = direct.transform(x_rd + 500.0, y_rd + 300.0)
    ex, ey = to_local(origin, np.array([lon2]), np.array([lat2]))
    assert np.hypot(x[1] - ex[0], y[1] - ey[0]) < 0.01
    # RD New is conformal with a scale near 1; its grid north is turned by the meridian
    # convergence, under a degree at Delft.
    assert np.hypot(x[1], y[1]) == pytest.approx(np.hypot(500.0, 300.0), rel=1e-3)
    turn = np.degrees(np.arctan2(x[1], y[1]) - np.arctan2(500.0, 300.0))
    assert 0.1 < abs(turn) < 1.5
