"""QGroundControl .plan (JSON): the mission, no-fly zones as exclusion fences, no rally points.

Layout per QGC's plan-file spec and loader (reference/mission_formats.md §2b): SimpleItems with
7 params, ``null`` never needed because no item carries NaN, and ``geoFence`` and
``rallyPoints`` always present (MAVSDK refuses a plan without them). Firmware is ArduPilot.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from planner.export.gate import FlownPath, UnsafeMissionError
from planner.export.mavlink_items import FRAME_GLOBAL, FRAME_RELATIVE, Item, flown_path, mission_items
from planner.flight.waypoints import Mission

SUFFIX = ".plan"
FIRMWARE_ARDUPILOT, VEHICLE_QUADROTOR = 3, 2
ALTITUDE_MODE_RELATIVE, ALTITUDE_MODE_AMSL = 1, 2  # QGC AltMode for frames 3 and 0


def write(m: Mission) -> bytes:
    items = [_simple_item(it, n + 1) for n, it in enumerate(mission_items(m))]
    cruise = float(np.median(m.speed_m_s))
    plan = {
        "fileType": "Plan", "version": 1, "groundStation": "Flyby Studio",
        "mission": {
            "version": 2, "firmwareType": FIRMWARE_ARDUPILOT, "vehicleType": VEHICLE_QUADROTOR,
            "cruiseSpeed": cruise, "hoverSpeed": cruise,
            "globalPlanAltitudeMode": (ALTITUDE_MODE_AMSL if m.altitude_frame == "amsl"
                                       else ALTITUDE_MODE_RELATIVE),
            "plannedHomePosition": [m.home_lat, m.home_lon, m.home_amsl_m],
            "items": items,
        },
        "geoFence": {"version": 2, "circles": [], "polygons": [
            {"polygon": [[float(lat), float(lon)] for lon, lat in ring], "inclusion": False,
             "version": 1} for ring in m.geofence]},
        "rallyPoints": {"version": 2, "points": []},
    }
    return (json.dumps(plan, indent=2, allow_nan=False) + "\n").encode()


def _simple_item(it: Item, jump_id: int) -> dict:
    item = {"type": "SimpleItem", "autoContinue": True, "command": it.command,
            "doJumpId": jump_id, "frame": it.frame, "params": list(it.params)}
    if it.frame in (FRAME_RELATIVE, FRAME_GLOBAL) and it.is_nav:  # all three of these or none
        mode = ALTITUDE_MODE_RELATIVE if it.frame == FRAME_RELATIVE else ALTITUDE_MODE_AMSL
        item |= {"Altitude": it.params[6], "AltitudeMode": mode, "AMSLAltAboveTerrain": None}
    return item


def read_items(data: bytes) -> tuple[tuple[float, float, float], int, list[Item]]:
    """(planned home lat, lon, AMSL alt), firmware type and the items of a .plan."""
    try:
        plan = json.loads(data, parse_constant=_refuse)
        mission = plan["mission"]
        home = tuple(float(v) for v in mission["plannedHomePosition"])
        items = []
        for raw in mission["items"]:
            if raw.get("type") != "SimpleItem":
                raise ValueError(f'unsupported item type "{raw.get("type")}"')
            params = [np.nan if p is None else float(p) for p in raw["params"]]
            items.append(Item(int(raw["command"]), int(raw["frame"]), tuple(params)))
        return home, int(mission["firmwareType"]), items
    except (ValueError, KeyError, TypeError) as exc:
        raise UnsafeMissionError(f"not a readable QGroundControl plan: {exc}") from exc


@dataclass(frozen=True)
class Zone:
    """A geofence zone of a .plan: a polygon of (lat, lon) vertices, or a circle (one vertex, the
    centre, and a radius)."""

    inclusion: bool
    vertices: tuple[tuple[float, float], ...]
    radius_m: float | None = None


def read_fence(data: bytes) -> tuple[list[Zone], list[tuple[float, float, float]]]:
    """The geofence zones and the rally points (lat, lon, metres above home) of a .plan.

    Both sections are optional in QGC's loader; a plan without them has neither.
    """
    try:
        plan = json.loads(data, parse_constant=_refuse)
        fence, rally = plan.get("geoFence") or {}, plan.get("rallyPoints") or {}
        zones = [Zone(bool(p["inclusion"]), tuple((float(a), float(b)) for a, b in p["polygon"]))
                 for p in fence.get("polygons", [])]
        zones += [Zone(bool(c["inclusion"]), ((float(c["circle"]["center"][0]),
                                                float(c["circle"]["center"][1])),),
                       float(c["circle"]["radius"])) for c in fence.get("circles", [])]
        points = [(float(lat), float(lon), float(alt)) for lat, lon, alt in rally.get("points", [])]
        return zones, points
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise UnsafeMissionError(f"not a readable QGroundControl plan fence: {exc}") from exc


def read(data: bytes) -> FlownPath:
    (lat, lon, _), _, items = read_items(data)
    return flown_path(lat, lon, items)


def _refuse(token: str) -> float:
    raise ValueError(f"{token} is not valid JSON")
