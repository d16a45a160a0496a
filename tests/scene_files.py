"""Small scene files written from Python, for reader tests and the bad-input corpus.

Coordinates are given in local metres around a fixed origin and converted here with pyproj
directly, independently of planner.geodesy, so the readers' projection is checked too.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pyproj import CRS, Transformer

LAT0, LON0 = 51.5, -0.1

_LOCAL = CRS.from_proj4(f"+proj=aeqd +lat_0={LAT0} +lon_0={LON0} +datum=WGS84 +units=m")
_TO_LONLAT = Transformer.from_crs(_LOCAL, "EPSG:4326", always_xy=True)


def lonlat(x: float, y: float) -> list[float]:
    lon, lat = _TO_LONLAT.transform(x, y)
    return [lon, lat]


def square(x: float, y: float, side: float) -> list[list[float]]:
    """A closed ring of local metres (not yet lon/lat)."""
    h = side / 2
    return [[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h], [x - h, y - h]]


def polygon(*rings: list[list[float]]) -> dict[str, Any]:
    return {"type": "Polygon", "coordinates": [[lonlat(x, y) for x, y in ring] for ring in rings]}


def building(x: float, y: float, side: float = 20.0, **props: Any) -> dict[str, Any]:
    return {"type": "Feature", "properties": props, "geometry": polygon(square(x, y, side))}


def view(role: str, x: float, y: float, **props: Any) -> dict[str, Any]:
    return {"type": "Feature", "properties": {"flyby:role": role, **props},
            "geometry": {"type": "Point", "coordinates": lonlat(x, y)}}


def scene_doc(features: list[dict[str, Any]], **flyby: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {"type": "FeatureCollection", "features": features}
    if flyby:
        doc["flyby"] = flyby
    return doc


def small_scene(**flyby: Any) -> dict[str, Any]:
    """Two landmarks, a few obstacles, start and end views: a valid scene to break on purpose."""
    features = [
        building(0, 0, 30, name="Tower", height=60, **{"flyby:role": "landmark"}),
        building(200, 0, 40, name="Hall", height=20, **{"flyby:role": "landmark"}),
        building(100, 100, 20, height=15),
        building(100, -100, 20, height=25),
        view("start", -150, -150, altitude_m=40, heading_deg=45, tilt_deg=-10),
        view("end", 350, 150, altitude_m=50, heading_deg=-135, tilt_deg=-20),
    ]
    return scene_doc(features, **flyby)


def write_json(path: Path, doc: Any) -> Path:
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


def osm_xml(areas: list[tuple[dict[str, str], list[list[list[float]]]]],
            relations: list[tuple[dict[str, str], list[tuple[str, int]]]] = ()) -> str:
    """An .osm document: each area is (tags, rings in local metres) -> one closed way per ring.

    Ways get ids 1, 2, ... in ring order; a relation lists (role, way id) members, and its
    ways should carry no tags.
    """
    nodes, ways, node_id, way_id = [], [], 0, 0
    for tags, rings in areas:
        for ring in rings:
            refs = []
            for x, y in ring[:-1]:
                node_id += 1
                lon, lat = lonlat(x, y)
                nodes.append(f'<node id="{node_id}" version="1" lat="{lat:.9f}" lon="{lon:.9f}"/>')
                refs.append(node_id)
            way_id += 1
            nds = "".join(f'<nd ref="{r}"/>' for r in refs + refs[:1])
            ways.append(f'<way id="{way_id}" version="1">{nds}{_tags(tags)}</way>')
    rels = []
    for i, (tags, members) in enumerate(relations, start=1):
        mem = "".join(f'<member type="way" ref="{ref}" role="{role}"/>' for role, ref in members)
        rels.append(f'<relation id="{i}" version="1">{mem}{_tags(tags)}</relation>')
    body = "\n".join(nodes + ways + rels)
    return f'<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6">\n{body}\n</osm>\n'


def _tags(tags: dict[str, str]) -> str:
    return "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())


# Amersfoort / RD New coordinates near Delft, for CityJSON files.
RD_X, RD_Y = 84_900.0, 447_600.0


def box_solid(x0: float, y0: float, x1: float, y1: float, z0: float, z1: float, base: int
              ) -> tuple[list[list[float]], list[list[list[int]]]]:
    """Vertices and the six faces (outward rings of vertex indices, offset by ``base``) of a box."""
    v = [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
         [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]]
    faces = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]]
    return v, [[[base + i for i in f]] for f in faces]


def cityjson(objects: dict[str, Any], vertices: list[list[float]], version: str = "2.0",
             reference: str | None = "https://www.opengis.net/def/crs/EPSG/0/7415",
             scale: float = 0.001) -> dict[str, Any]:
    """A CityJSON document; ``vertices`` are metres in RD New + NAP, stored as scaled integers."""
    translate = [RD_X, RD_Y, 0.0]
    ints = [[round((c - t) / scale) for c, t in zip(v, translate)] for v in vertices]
    doc: dict[str, Any] = {"type": "CityJSON", "version": version, "CityObjects": objects,
                           "vertices": ints, "transform": {"scale": [scale] * 3, "translate": translate}}
    if reference is not None:
        doc["metadata"] = {"referenceSystem": reference}
    return doc
