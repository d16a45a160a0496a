"""Geofence and rally items of a .plan as QGroundControl sends them, fitted to the vehicle.

A polygon zone is one NAV_FENCE_POLYGON_VERTEX_INCLUSION/EXCLUSION item per vertex (param1 the
vertex count, frame GLOBAL), a circle one NAV_FENCE_CIRCLE_INCLUSION/EXCLUSION (param1 the
radius), a rally point one NAV_RALLY_POINT (frame GLOBAL_RELATIVE_ALT).

ArduPilot's fence storage is small on many boards: it refuses a fence count above
``storage bytes / 8`` with MAV_MISSION_NO_SPACE (MissionItemProtocol::handle_mission_count,
AC_PolyFence_loader::max_items) and a fence whose packed size (4 + per polygon 2 + 8 per vertex,
per circle 13 bytes; fence_storage_space_required) exceeds the storage with MAV_MISSION_ERROR
after the last item (write_fence). Then the vehicle gets every inclusion zone and as many of the
exclusion zones nearest the flight as fit, found by bisection, and the upload warns.
"""

from __future__ import annotations

import shapely
from shapely.geometry import LineString, Point, Polygon

from app.upload.link import FENCE, Link, Progress, Refused, UploadError, Wire
from planner import GeoOrigin, to_local
from planner.export.qgc_plan import Zone

POLYGON_INCLUSION, POLYGON_EXCLUSION = 5001, 5002
CIRCLE_INCLUSION, CIRCLE_EXCLUSION = 5003, 5004
RALLY_POINT = 5100
FRAME_GLOBAL, FRAME_RELATIVE = 0, 3
NO_SPACE, ERROR = 4, 1  # MAV_MISSION_RESULT
MAX_POLYGON_VERTICES = 255  # ArduPilot keeps a polygon's vertex count in one byte


def fence_items(zones: list[Zone]) -> list[Wire]:
    items = []
    for z in zones:
        if z.radius_m is None:
            command = POLYGON_INCLUSION if z.inclusion else POLYGON_EXCLUSION
            items += [Wire(command, FRAME_GLOBAL, (float(len(z.vertices)), 0.0, 0.0, 0.0),
                           round(lat * 1e7), round(lon * 1e7), 0.0) for lat, lon in z.vertices]
        else:
            (lat, lon), = z.vertices
            command = CIRCLE_INCLUSION if z.inclusion else CIRCLE_EXCLUSION
            items.append(Wire(command, FRAME_GLOBAL, (z.radius_m, 0.0, 0.0, 0.0),
                              round(lat * 1e7), round(lon * 1e7), 0.0))
    return items


def rally_items(points: list[tuple[float, float, float]]) -> list[Wire]:
    return [Wire(RALLY_POINT, FRAME_RELATIVE, (0.0, 0.0, 0.0, 0.0), round(lat * 1e7),
                 round(lon * 1e7), alt) for lat, lon, alt in points]


def nearest_first(zones: list[Zone], track: list[tuple[float, float]]) -> list[Zone]:
    """Inclusion zones first (they bound the flight), then exclusion zones nearest the track.

    ``track`` is the (lat, lon) of home and every waypoint, in flying order.
    """
    lat0, lon0 = track[0]
    origin = GeoOrigin(lat0, lon0)

    def local(points) -> list[tuple[float, float]]:
        lat, lon = zip(*points)
        return list(zip(*to_local(origin, list(lon), list(lat))))

    path = LineString(local(track)) if len(track) > 1 else Point(local(track)[0])

    def distance(z: Zone) -> float:
        if z.radius_m is not None:
            return max(0.0, path.distance(Point(local(z.vertices)[0])) - z.radius_m)
        return float(shapely.distance(path, Polygon(local(z.vertices))))

    inclusion = [z for z in zones if z.inclusion]
    return inclusion + sorted((z for z in zones if not z.inclusion), key=distance)


def storable(zones: list[Zone], ardupilot: bool) -> tuple[list[Zone], str | None]:
    """The zones the autopilot can store at all, and a warning naming those it cannot.

    ArduPilot refuses a polygon of more than 255 vertices (MissionItemProtocol_Fence checks
    param1 against uint8, AC_PolyFenceItem::vertex_count).
    """
    big = [z for z in zones if ardupilot and z.radius_m is None
           and len(z.vertices) > MAX_POLYGON_VERTICES]
    if not big:
        return zones, None
    return [z for z in zones if z not in big], (
        f"{len(big)} geofence zone(s) of more than {MAX_POLYGON_VERTICES} vertices left out: "
        "ArduPilot cannot store such a polygon (the mission itself avoids every zone)")


def upload_fence(link: Link, zones: list[Zone], progress: Progress | None = None
                 ) -> tuple[list[Wire], str | None]:
    """Send ``zones`` (nearest first); the items the vehicle took, and a warning if not all."""
    def fits(n: int) -> bool:
        try:
            link.send(FENCE, fence_items(zones[:n]), progress)
            return True
        except Refused as refused:
            if refused.result == NO_SPACE or (refused.result == ERROR and refused.after_last_item):
                return False
            raise

    if fits(len(zones)):
        return fence_items(zones), None
    must = sum(z.inclusion for z in zones)
    if not fits(must):
        raise UploadError(f"the vehicle's fence storage cannot hold the {must} inclusion zones of "
                          "the plan; upload with --no-fence and set the fence by hand")
    good, bad = must, len(zones)  # bisect: zones[:good] fit, zones[:bad] do not
    while bad - good > 1:
        mid = (good + bad) // 2
        good, bad = (mid, bad) if fits(mid) else (good, mid)
    # the vehicle holds the last upload that fitted, zones[:good]: later tries were refused
    left_out = len(zones) - good
    return fence_items(zones[:good]), (
        f"the vehicle's fence storage holds only {good} of the {len(zones)} geofence zones: the "
        f"{left_out} farthest from the flight are left out (the mission itself avoids them all)")
