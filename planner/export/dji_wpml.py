"""DJI WPML missions (.kmz: wpmz/template.kml + wpmz/waylines.wpml) for DJI Pilot 2 / FlightHub 2.

Per DJI's WPML spec (reference/mission_formats.md §2d): heights relative to the take-off point
in both files, per-waypoint speed (for the leg leaving it), heading interpolated along each leg
(``smoothTransition``, shortest way round), gimbal pitch per waypoint in the template
(``usePointSetting``) and as an even rotation along each leg in the executed waylines, video
recorded from the first to the last filmed waypoint. Coordinated turns cut each corner by at
most the 0.2 m damping distance. RC loss makes the drone hover: a straight return-to-home from
an arbitrary point could cross a building.
"""

from __future__ import annotations

import io
import itertools
import zipfile
from xml.etree import ElementTree as ET

import numpy as np

from planner.export.gate import FlownPath, UnsafeMissionError, number
from planner.flight.waypoints import SPEED_RANGE_M_S, Mission

SUFFIX = ".kmz"
TEMPLATE, WAYLINES = "wpmz/template.kml", "wpmz/waylines.wpml"
KML_NS, WPML_NS = "http://www.opengis.net/kml/2.2", "http://www.dji.com/wpmz/1.0.2"
NS = {"kml": KML_NS, "wpml": WPML_NS}
DRONE_ENUM, DRONE_SUB_ENUM, PAYLOAD_ENUM = 77, 0, 66  # DJI Mavic 3 Enterprise and its camera
TURN_DAMPING_M = 0.2
ET.register_namespace("", KML_NS)
ET.register_namespace("wpml", WPML_NS)


def write(m: Mission) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as kmz:
        for name, template in ((TEMPLATE, True), (WAYLINES, False)):
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))  # reproducible bytes
            kmz.writestr(info, _document(m, template), zipfile.ZIP_DEFLATED)
    return buf.getvalue()


def _document(m: Mission, template: bool) -> bytes:
    """template.kml (editable in DJI's apps) or waylines.wpml (what the aircraft executes)."""
    kml = ET.Element(f"{{{KML_NS}}}kml")
    doc = ET.SubElement(kml, f"{{{KML_NS}}}Document")
    if template:
        _w(doc, "author", "Flyby Studio")
    _mission_config(doc, m, template)
    folder = ET.SubElement(doc, f"{{{KML_NS}}}Folder")
    speed = _speed(float(np.median(m.speed_m_s)))
    if template:
        _w(folder, "templateType", "waypoint")
        _w(folder, "templateId", 0)
        system = _w(folder, "waylineCoordinateSysParam")
        _w(system, "coordinateMode", "WGS84")
        _w(system, "heightMode", "relativeToStartPoint")
        _w(folder, "autoFlightSpeed", speed)
        _w(folder, "gimbalPitchMode", "usePointSetting")
        _heading(_w(folder, "globalWaypointHeadingParam"), float(m.heading_deg[0]))
        _w(folder, "globalWaypointTurnMode", "coordinateTurn")
        _w(folder, "globalHeight", _num(m.alt_rel_m[0]))
    else:
        _w(folder, "templateId", 0)
        _w(folder, "executeHeightMode", "relativeToStartPoint")
        _w(folder, "waylineId", 0)
        _w(folder, "autoFlightSpeed", speed)
    group_ids = itertools.count()  # unique per file
    for k in range(len(m)):
        _placemark(folder, m, k, template, group_ids)
    return ET.tostring(kml, encoding="UTF-8", xml_declaration=True)


def _mission_config(doc: ET.Element, m: Mission, template: bool) -> None:
    config = _w(doc, "missionConfig")
    _w(config, "flyToWaylineMode", "safely")  # climb at home, then level to the first waypoint
    _w(config, "finishAction", "goHome" if m.returns_home else "noAction")
    _w(config, "exitOnRCLost", "executeLostAction")
    _w(config, "executeRCLostAction", "hover")
    _w(config, "takeOffSecurityHeight", _num(np.clip(m.alt_rel_m[0], 1.2, 1500.0)))
    if template:
        _w(config, "takeOffRefPoint", f"{m.home_lat:.8f},{m.home_lon:.8f},{m.home_amsl_m:.3f}")
    _w(config, "globalTransitionalSpeed", _speed(float(m.speed_m_s.max())))
    _w(config, "globalRTHHeight", _num(np.clip(m.alt_rel_m[-1], 2.0, 1500.0)))  # no climb above home
    drone = _w(config, "droneInfo")
    _w(drone, "droneEnumValue", DRONE_ENUM)
    _w(drone, "droneSubEnumValue", DRONE_SUB_ENUM)
    payload = _w(config, "payloadInfo")
    _w(payload, "payloadEnumValue", PAYLOAD_ENUM)
    _w(payload, "payloadPositionIndex", 0)


def _placemark(folder: ET.Element, m: Mission, k: int, template: bool,
               group_ids: itertools.count) -> None:
    pm = ET.SubElement(folder, f"{{{KML_NS}}}Placemark")
    point = ET.SubElement(pm, f"{{{KML_NS}}}Point")
    ET.SubElement(point, f"{{{KML_NS}}}coordinates").text = f"{m.lon[k]:.8f},{m.lat[k]:.8f}"
    _w(pm, "index", k)
    height = _num(m.alt_rel_m[k])
    if template:
        _w(pm, "ellipsoidHeight", height)  # equal to height when relative to the start point
        _w(pm, "height", height)
        _w(pm, "useGlobalHeight", 0)
        _w(pm, "useGlobalSpeed", 0)
    else:
        _w(pm, "executeHeight", height)
    _w(pm, "waypointSpeed", _speed(float(m.speed_m_s[k])))
    if template:
        _w(pm, "useGlobalHeadingParam", 0)
    _heading(_w(pm, "waypointHeadingParam"), float(m.heading_deg[k]))
    if template:
        _w(pm, "useGlobalTurnParam", 0)
    turn = _w(pm, "waypointTurnParam")
    end = k in (0, len(m) - 1)
    _w(turn, "waypointTurnMode",
       "toPointAndStopWithDiscontinuityCurvature" if end else "coordinateTurn")
    _w(turn, "waypointTurnDampingDist", 0 if end else TURN_DAMPING_M)
    if template:
        _w(pm, "gimbalPitchAngle", _num(m.tilt_deg[k]))

    on_arrival = []
    if k == 0 and not template:
        on_arrival.append(("gimbalRotate", _gimbal_rotate(float(m.tilt_deg[0]))))
    if k == m.record_start:
        on_arrival.append(("startRecord", {"payloadPositionIndex": 0}))
    if k == m.record_stop:
        on_arrival.append(("stopRecord", {"payloadPositionIndex": 0}))
    if on_arrival:
        _action_group(pm, next(group_ids), k, k, "reachPoint", on_arrival)
    if not template and k < len(m) - 1:
        _action_group(pm, next(group_ids), k, k + 1, "betweenAdjacentPoints",
                      [("gimbalEvenlyRotate", {"gimbalPitchRotateAngle": _num(m.tilt_deg[k + 1]),
                                               "payloadPositionIndex": 0})])


def _heading(param: ET.Element, heading_deg: float) -> None:
    _w(param, "waypointHeadingMode", "smoothTransition")
    _w(param, "waypointHeadingAngle", _num(heading_deg))
    _w(param, "waypointPoiPoint", "0.000000,0.000000,0.000000")
    _w(param, "waypointHeadingPathMode", "followBadArc")  # the shorter way round


def _gimbal_rotate(pitch_deg: float) -> dict:
    return {"gimbalHeadingYawBase": "north", "gimbalRotateMode": "absoluteAngle",
            "gimbalPitchRotateEnable": 1, "gimbalPitchRotateAngle": _num(pitch_deg),
            "gimbalRollRotateEnable": 0, "gimbalRollRotateAngle": 0,
            "gimbalYawRotateEnable": 0, "gimbalYawRotateAngle": 0,
            "gimbalRotateTimeEnable": 0, "gimbalRotateTime": 0, "payloadPositionIndex": 0}


def _action_group(pm: ET.Element, group_id: int, start: int, end: int, trigger: str,
                  actions: list[tuple[str, dict]]) -> None:
    group = _w(pm, "actionGroup")
    _w(group, "actionGroupId", group_id)
    _w(group, "actionGroupStartIndex", start)
    _w(group, "actionGroupEndIndex", end)
    _w(group, "actionGroupMode", "sequence")
    _w(_w(group, "actionTrigger"), "actionTriggerType", trigger)
    for action_id, (func, params) in enumerate(actions):
        action = _w(group, "action")
        _w(action, "actionId", action_id)
        _w(action, "actionActuatorFunc", func)
        holder = _w(action, "actionActuatorFuncParam")
        for key, value in params.items():
            _w(holder, key, value)


def _w(parent: ET.Element, tag: str, text: object = None) -> ET.Element:
    """Append a wpml:``tag`` element with optional text."""
    el = ET.SubElement(parent, f"{{{WPML_NS}}}{tag}")
    if text is not None:
        el.text = str(text)
    return el


def _num(value: float) -> str:
    return f"{float(value):.3f}"


def _speed(value: float) -> str:
    return _num(np.clip(value, *SPEED_RANGE_M_S))


def read(data: bytes) -> FlownPath:
    """The executed waylines.wpml, and the take-off point from template.kml."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as kmz:
            waylines = ET.fromstring(kmz.read(WAYLINES))
            template = ET.fromstring(kmz.read(TEMPLATE))
    except (zipfile.BadZipFile, KeyError, ET.ParseError) as exc:
        raise UnsafeMissionError(f"not a readable DJI WPML .kmz: {exc}") from exc
    doc = waylines.find("kml:Document", NS)
    folder = doc.find("kml:Folder", NS) if doc is not None else None
    mode = folder.findtext("wpml:executeHeightMode", None, NS) if folder is not None else None
    if mode != "relativeToStartPoint":
        raise UnsafeMissionError("waylines.wpml does not fly heights relative to the take-off "
                                 f"point (executeHeightMode {mode})")
    points = []
    for n, pm in enumerate(folder.findall("kml:Placemark", NS)):
        if pm.findtext("wpml:index", None, NS) != str(n):
            raise UnsafeMissionError(f"waylines.wpml placemark {n + 1} is not index {n}")
        coords = pm.findtext("kml:Point/kml:coordinates", "", NS).strip().split(",")
        lon, lat = (coords + ["", ""])[:2]
        what = f"waylines.wpml waypoint {n}"
        for tag in ("waypointSpeed", "waypointHeadingParam/wpml:waypointHeadingAngle"):
            number(pm.findtext(f"wpml:{tag}", None, NS), f"{what} {tag}")
        points.append((number(lon, f"{what} longitude"), number(lat, f"{what} latitude"),
                       number(pm.findtext("wpml:executeHeight", None, NS), f"{what} height")))
    ref = template.findtext("kml:Document/wpml:missionConfig/wpml:takeOffRefPoint", "",
                            NS).split(",")
    home = ((number(ref[1], "take-off longitude"), number(ref[0], "take-off latitude"))
            if len(ref) == 3 else tuple(points[0][:2]) if points else (0.0, 0.0))
    finish = doc.findtext("wpml:missionConfig/wpml:finishAction", None, NS)
    return FlownPath(home, np.array(points, dtype=float).reshape(-1, 3), finish == "goHome")
