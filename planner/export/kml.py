"""KML preview for Google Earth: the take-off point, the flown path and a camera fly-through.

The path is a LineString through the waypoints; the fly-through is a ``gx:Tour`` with one
``gx:FlyTo`` per waypoint whose ``Camera`` has the drone's heading and the gimbal pitch as KML
tilt (0 = straight down, 90 = horizon, so tilt = 90 + pitch), timed like the mission. Over a
terrain model heights are absolute (AMSL), so Google Earth shows them over its own ground; on flat
ground (no elevation model, so no known AMSL) they are relative to the ground.
"""

from __future__ import annotations

from xml.etree import ElementTree as ET

import numpy as np

from planner.export.gate import FlownPath, UnsafeMissionError, number
from planner.flight.waypoints import Mission

SUFFIX = ".kml"
KML_NS, GX_NS = "http://www.opengis.net/kml/2.2", "http://www.google.com/kml/ext/2.2"
NS = {"kml": KML_NS, "gx": GX_NS}
FIRST_FLYTO_S = 3.0  # Google Earth flies in from wherever the view was
ET.register_namespace("", KML_NS)
ET.register_namespace("gx", GX_NS)


def write(m: Mission) -> bytes:
    absolute = m.datum_amsl_m is not None
    mode = "absolute" if absolute else "relativeToGround"
    alt = m.alt_amsl_m if absolute else m.z
    kml = _k(None, "kml")
    doc = _k(kml, "Document")
    _k(doc, "name", m.name)
    style = _k(doc, "Style", id="pathStyle")
    line_style = _k(style, "LineStyle")
    _k(line_style, "color", "ff00a5ff")
    _k(line_style, "width", "3")

    takeoff = _k(doc, "Placemark", id="takeoff")
    _k(takeoff, "name", "Take-off")
    point = _k(takeoff, "Point")
    _k(point, "altitudeMode", mode)
    _k(point, "coordinates", f"{m.home_lon:.8f},{m.home_lat:.8f},"
       f"{m.home_amsl_m if absolute else 0:.3f}")

    path = _k(doc, "Placemark", id="path")
    _k(path, "name", "Flight path")
    _k(path, "styleUrl", "#pathStyle")
    line = _k(path, "LineString")
    _k(line, "altitudeMode", mode)
    _k(line, "coordinates", " ".join(f"{lo:.8f},{la:.8f},{z:.3f}"
                                     for lo, la, z in zip(m.lon, m.lat, alt)))

    tour = ET.SubElement(doc, f"{{{GX_NS}}}Tour")
    _k(tour, "name", "Fly-through")
    playlist = ET.SubElement(tour, f"{{{GX_NS}}}Playlist")
    durations = np.r_[FIRST_FLYTO_S, np.diff(m.t_s)]
    for k in range(len(m)):
        fly = ET.SubElement(playlist, f"{{{GX_NS}}}FlyTo")
        ET.SubElement(fly, f"{{{GX_NS}}}duration").text = f"{durations[k]:.3f}"
        ET.SubElement(fly, f"{{{GX_NS}}}flyToMode").text = "smooth"
        camera = _k(fly, "Camera")
        for tag, value in (("longitude", f"{m.lon[k]:.8f}"), ("latitude", f"{m.lat[k]:.8f}"),
                           ("altitude", f"{alt[k]:.3f}"), ("heading", f"{m.heading_deg[k]:.3f}"),
                           ("tilt", f"{90.0 + m.tilt_deg[k]:.3f}"), ("roll", "0"),
                           ("altitudeMode", mode)):
            _k(camera, tag, value)
    return ET.tostring(kml, encoding="UTF-8", xml_declaration=True)


def _k(parent: ET.Element | None, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
    """A KML-namespace element, appended to ``parent`` when given."""
    name = f"{{{KML_NS}}}{tag}"
    el = ET.Element(name, attrs) if parent is None else ET.SubElement(parent, name, attrs)
    if text is not None:
        el.text = text
    return el


def read(data: bytes) -> FlownPath:
    try:
        root = ET.fromstring(data)
    except ET.ParseError as exc:
        raise UnsafeMissionError(f"not a readable KML file: {exc}") from exc
    line = "kml:Document/kml:Placemark[@id='path']/kml:LineString/"
    path = root.findtext(line + "kml:coordinates", None, NS)
    mode = root.findtext(line + "kml:altitudeMode", "clampToGround", NS)
    if mode not in ("absolute", "relativeToGround"):
        raise UnsafeMissionError(f"the KML path has altitudeMode {mode}: a drone cannot fly that")
    home = root.findtext("kml:Document/kml:Placemark[@id='takeoff']/kml:Point/kml:coordinates",
                         None, NS)
    if path is None or home is None:
        raise UnsafeMissionError("the KML file has no flight path or take-off point")
    points = [[number(v, f"KML path point {n + 1}") for v in tup.split(",")]
              for n, tup in enumerate(path.split())]
    lon, lat = (number(v, "KML take-off point") for v in home.split(",")[:2])
    return FlownPath((lon, lat), np.array(points, dtype=float).reshape(-1, 3), returns_home=False,
                     frame="amsl" if mode == "absolute" else "relative")
