"""OpenStreetMap scenes (``.osm`` XML, ``.osm.pbf``) through pyosmium's area assembly.

Areas come from closed ways and multipolygon relations (courtyards become holes). Buildings and
``building:part`` areas are obstacles; an outline whose parts cover it is replaced by them, as in
OSM's Simple 3D Buildings, and the parts inherit its name. Water, piers and bridges are drawn as
context (role IGNORED). Heights follow :mod:`planner.io.heights`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import osmium
import shapely
from shapely.geometry.base import BaseGeometry

from planner.errors import SceneError
from planner.io.footprints import (
    DEGENERATE,
    clean,
    lonlat_to_local,
    origin_at_centre,
    polygons,
)
from planner.io.heights import (
    DEFAULT_HEIGHT_M,
    assumed_note,
    base_from_tags,
    height_from_tags,
)
from planner.io.notes import Notes
from planner.io.surfaces import CONTEXT_KEYS, surface_of
from planner.scene import GeoOrigin, Role, Scene, Structure

ATTRIBUTION = "© OpenStreetMap contributors, ODbL 1.0"
PART_COVERAGE = 0.9  # share of an outline its parts must cover to replace it
CONTEXT_MARGIN_M = 100.0  # context is clipped to the buildings' extent plus this margin
UNASSEMBLED = "{n} OpenStreetMap area{s} with missing nodes or broken rings {were} skipped"
BASE_IGNORED = "{n} building part{s} with min_height at or above the top {were} set on the ground"


@dataclass(frozen=True)
class _Area:
    source_id: str  # "way/123" or "relation/45"
    tags: dict[str, str]
    geometry: BaseGeometry  # lon/lat multipolygon
    kind: str  # "building", "part" or "context"


def read(path: Path, label: str, name: str) -> Scene:
    """The buildings of an OSM file as a Scene centred on their extent (OSM files carry no origin)."""
    notes = Notes()
    areas = _areas(path, label, notes)
    if not any(a.kind != "context" for a in areas):
        raise SceneError("the OpenStreetMap data has no buildings", path=label)
    origin = origin_at_centre(shapely.total_bounds([a.geometry for a in areas if a.kind != "context"]))
    areas = _projected(areas, origin, notes)
    buildings = _without_hosting_outlines([a for a in areas if a.kind != "context"])
    structures = [s for area, host_name in buildings for s in _buildings(area, host_name, notes)]
    bounds = shapely.total_bounds([s.footprint for s in structures])
    structures += [s for a in areas if a.kind == "context" for s in _context(a, bounds)]
    return Scene(structures=tuple(structures), origin=origin, name=name, attribution=ATTRIBUTION,
                 warnings=notes.lines())


def _areas(path: Path, label: str, notes: Notes) -> list[_Area]:
    """Tagged areas in lon/lat, in file order.

    osmium's area assembler drops a closed way whose ring intersects itself; such a way is
    rebuilt from its nodes in a second pass, to be repaired like the others, rather than
    losing a building.
    """
    wkb = osmium.geom.WKBFactory()
    out: list[_Area] = []
    closed: dict[int, tuple[dict[str, str], str]] = {}  # tagged closed ways: id -> tags, kind
    assembled: set[int] = set()
    for obj in _read(path, label, with_areas=True):
        tags = dict(obj.tags)
        kind = _kind(tags)
        if kind is None:
            continue
        if obj.type_str() == "w":
            if obj.is_closed():
                closed[obj.id] = (tags, kind)
            continue
        if not obj.is_area():
            continue
        source = f"{'way' if obj.from_way() else 'relation'}/{obj.orig_id()}"
        try:
            geometry = shapely.from_wkb(wkb.create_multipolygon(obj))
        except (RuntimeError, osmium.InvalidLocationError):
            if not obj.from_way():
                notes.add(UNASSEMBLED, source)
            continue
        if obj.from_way():
            assembled.add(obj.orig_id())
        out.append(_Area(source, tags, geometry, kind))
    dropped = {i: closed[i] for i in closed if i not in assembled}
    rings = _rings(path, label, set(dropped)) if dropped else {}
    for way_id, (tags, kind) in dropped.items():
        ring = rings.get(way_id)
        if ring is None or len(ring) < 4:
            notes.add(UNASSEMBLED, f"way/{way_id}")
        else:
            out.append(_Area(f"way/{way_id}", tags, shapely.Polygon(ring), kind))
    return out


def _read(path: Path, label: str, with_areas: bool) -> Iterator[Any]:
    """The file's tagged objects (and areas), with OSM read errors as SceneErrors."""
    keys = ("building", "building:part", *CONTEXT_KEYS)
    processor = osmium.FileProcessor(str(path))
    processor = processor.with_areas() if with_areas else processor.with_locations()
    try:
        yield from processor.with_filter(osmium.filter.KeyFilter(*keys))
    except RuntimeError as exc:
        raise SceneError(f"not readable as OpenStreetMap data ({exc}); the file may be truncated "
                         "or not an .osm/.osm.pbf file", path=label) from None


def _rings(path: Path, label: str, way_ids: set[int]) -> dict[int, list[tuple[float, float]]]:
    """Node locations of the given ways, for those whose nodes are all in the file."""
    rings = {}
    for obj in _read(path, label, with_areas=False):
        if obj.type_str() == "w" and obj.id in way_ids and all(n.location.valid() for n in obj.nodes):
            rings[obj.id] = [(n.location.lon, n.location.lat) for n in obj.nodes]
    return rings


def _projected(areas: list[_Area], origin: GeoOrigin, notes: Notes) -> list[_Area]:
    """Areas in local metres, repaired; those left without area are dropped with a note."""
    out = []
    for area, geometry in zip(areas, lonlat_to_local([a.geometry for a in areas], origin)):
        parts = clean(geometry, area.source_id, notes)
        if parts:
            out.append(dataclasses.replace(area, geometry=shapely.multipolygons(parts)))
        else:
            notes.add(DEGENERATE, area.source_id)
    return out


def _kind(tags: dict[str, str]) -> str | None:
    if tags.get("building:part", "no") != "no":
        return "part"
    if tags.get("building", "no") != "no":
        return "building"
    return "context" if surface_of(tags) is not None else None


def _without_hosting_outlines(solid: list[_Area]) -> list[tuple[_Area, str]]:
    """Buildings to keep, each with the name a part inherits from the outline hosting it.

    A part belongs to the outline that contains its representative point. The outline is
    dropped only when its parts cover it: where they cover less, the parts are a partial
    mapping and dropping the outline would delete real volume, so both stay (the zones overlap).
    """
    parts = [a for a in solid if a.kind == "part"]
    outlines = [a for a in solid if a.kind == "building"]
    if not parts or not outlines:
        return [(a, "") for a in solid]
    points = shapely.point_on_surface([p.geometry for p in parts])
    part_i, outline_i = shapely.STRtree([o.geometry for o in outlines]).query(points, predicate="within")
    hosted: dict[int, list[int]] = {}
    for p, o in zip(part_i.tolist(), outline_i.tolist()):
        hosted.setdefault(o, []).append(p)
    inherited: dict[str, str] = {}  # part source id -> host's name
    replaced: set[str] = set()
    for o, members in hosted.items():
        outline = outlines[o]
        cover = shapely.union_all([parts[p].geometry for p in members]).intersection(outline.geometry)
        if cover.area >= PART_COVERAGE * outline.geometry.area:
            replaced.add(outline.source_id)
        for p in members:
            inherited.setdefault(parts[p].source_id, _name(outline.tags))
    return [(a, inherited.get(a.source_id, "")) for a in solid
            if not (a.kind == "building" and a.source_id in replaced)]


def _name(tags: dict[str, str]) -> str:
    return tags.get("name") or tags.get("addr:housename") or ""


def _buildings(area: _Area, host_name: str, notes: Notes) -> list[Structure]:
    height = height_from_tags(area.tags)
    if height is None:
        notes.add(assumed_note(DEFAULT_HEIGHT_M))
    top = DEFAULT_HEIGHT_M if height is None else height
    base = base_from_tags(area.tags)
    if base >= top:
        notes.add(BASE_IGNORED, area.source_id)
        base = 0.0
    name = _name(area.tags) or host_name
    return [Structure(footprint=p, height_m=top, base_m=base, name=name, source_id=area.source_id,
                      height_from_data=height is not None) for p in polygons(area.geometry)]


def _context(area: _Area, bounds: np.ndarray) -> list[Structure]:
    """Water, parks and piers near the buildings: a river crossing the map must not widen the scene."""
    x0, y0, x1, y1 = bounds
    m = CONTEXT_MARGIN_M
    clipped = shapely.clip_by_rect(area.geometry, x0 - m, y0 - m, x1 + m, y1 + m)
    return [Structure(footprint=p, height_m=0.0, name=_name(area.tags), source_id=area.source_id,
                      role=Role.IGNORED, surface=surface_of(area.tags)) for p in polygons(clipped)]
