"""CityJSON scenes (1.x and 2.0, LoD1/LoD2): each building becomes a footprint and a height.

Vertices are integers scaled by ``transform``; ``metadata.referenceSystem`` names the CRS (a
compound one such as EPSG:7415 = RD New + NAP contributes its horizontal part, EPSG:28992).
The footprint is the union of the building's GroundSurface polygons, or, without semantics, of
every surface projected to the ground; the height is the top minus the building's lowest point,
so terrain height is subtracted. Water and bridges are context; roads and land use are left out.
A ``TINRelief`` (its triangles, heights taken as AMSL) becomes the scene's terrain model.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import shapely
from pyproj import CRS, Transformer
from pyproj.exceptions import CRSError
from shapely.geometry import Polygon

from planner.errors import SceneError
from planner.geodesy import to_local
from planner.io.dem import from_tin
from planner.io.footprints import DEGENERATE, clean, transform_xy
from planner.io.heights import DEFAULT_HEIGHT_M, assumed_note, parse_length
from planner.io.notes import Notes
from planner.scene import GeoOrigin, Role, Scene, Structure, Surface
from planner.terrain import Terrain

BUILDING_TYPES = ("Building", "BuildingPart")
CONTEXT_TYPES = {"WaterBody": Surface.WATER, "Bridge": Surface.PAVED, "BridgePart": Surface.PAVED}
_EPSG = re.compile(r"EPSG(?:::|:|/\d+/)(\d+)$", re.IGNORECASE)
# Nesting depth of surfaces inside "boundaries" (each surface is a list of rings) per type.
_SURFACE_DEPTH = {"MultiSurface": 1, "CompositeSurface": 1, "Solid": 2, "MultiSolid": 3,
                  "CompositeSolid": 3}
TEMPLATES = "{n} CityObject{s} drawn with geometry templates {were} skipped (not supported)"


@dataclass(frozen=True)
class _Solid:
    oid: str
    role: Role
    attributes: dict[str, Any]
    footprint: shapely.Geometry  # in the file's CRS
    ground_z: float
    top_z: float
    surface: Surface = Surface.UNKNOWN  # of a context area


def read(doc: Mapping[str, Any], path: str, name: str) -> tuple[Scene, Terrain | None]:
    """The buildings of a parsed CityJSON document, centred on the centre of their extent, and
    the terrain of its TINRelief objects (None without any)."""
    version = str(doc.get("version", ""))
    if not re.match(r"^[12]\.\d", version):
        raise SceneError(f"CityJSON version {version or '(none)'} is not supported (1.x or 2.0)",
                         path=path)
    objects = doc.get("CityObjects")
    if not isinstance(objects, dict):
        raise SceneError('"CityObjects" must be a JSON object', path=path)
    vertices = _vertices(doc, path)
    crs = _horizontal_crs(doc.get("metadata"), path)
    notes = Notes()
    solids = [s for oid, obj in objects.items() if (s := _solid(oid, obj, objects, vertices, notes, path))]
    buildings = [s for s in solids if s.role is not Role.IGNORED]
    if not buildings:
        raise SceneError("the CityJSON file has no buildings", path=path)
    x0, y0, x1, y1 = shapely.total_bounds([s.footprint for s in buildings])
    to_wgs84 = _to_wgs84(crs)
    lon, lat = to_wgs84.transform((x0 + x1) / 2, (y0 + y1) / 2)
    if not (math.isfinite(lon) and math.isfinite(lat)):
        raise SceneError(f"the buildings lie outside the area where {crs.name} is defined", path=path)
    origin = GeoOrigin(lat=lat, lon=lon, alt_m=float(np.median([s.ground_z for s in buildings])))
    local = transform_xy([s.footprint for s in solids],
                         lambda x, y: to_local(origin, *to_wgs84.transform(x, y)))
    structures = []
    for solid, footprint in zip(solids, local):
        parts = clean(footprint, _label(solid.oid), notes)
        if not parts:
            notes.add(DEGENERATE, solid.oid)
        height, from_data = _height(solid, notes)
        structures += [Structure(footprint=p, height_m=height, name=str(solid.attributes.get("name") or ""),
                                 source_id=solid.oid, role=solid.role, height_from_data=from_data,
                                 surface=solid.surface)
                       for p in parts]
    scene = Scene(structures=tuple(structures), origin=origin, name=name, warnings=notes.lines())
    return scene, _relief(objects, vertices, origin, to_wgs84, path)


def _relief(objects: Mapping[str, Any], vertices: np.ndarray, origin: GeoOrigin,
            to_wgs84: Transformer, path: str) -> Terrain | None:
    """The triangles of every TINRelief (polygons fanned into triangles) as one Terrain."""
    triangles = []
    for oid, obj in objects.items():
        if not isinstance(obj, dict) or obj.get("type") != "TINRelief":
            continue
        for geometry in obj.get("geometry") or []:
            if not isinstance(geometry, dict) or geometry.get("type") not in (
                    "CompositeSurface", "MultiSurface", "TIN"):
                continue
            for surface in _flatten(geometry.get("boundaries") or [], 1):
                ring = surface[0] if isinstance(surface, list) and surface else []
                _checked(vertices, ring, oid, path)
                triangles += [(ring[0], ring[k], ring[k + 1]) for k in range(1, len(ring) - 1)]
    if not triangles:
        return None
    tri = np.asarray(triangles, dtype=np.int64)
    used, inverse = np.unique(tri, return_inverse=True)
    x, y = to_local(origin, *to_wgs84.transform(vertices[used, 0], vertices[used, 1]))
    xyz = np.column_stack([x, y, vertices[used, 2]])
    return from_tin(xyz, inverse.reshape(-1, 3), f"{path} (TINRelief)")


def _solid(oid: str, obj: Any, objects: Mapping[str, Any], vertices: np.ndarray, notes: Notes,
           path: str) -> _Solid | None:
    role = _role(obj, objects)
    surfaces = _surfaces(oid, obj, notes, path) if role else []
    if not surfaces:
        return None
    z = _checked(vertices, [i for s in surfaces for ring in s for i in ring], oid, path)[:, 2]
    footprint = _footprint(surfaces, vertices)
    if footprint.is_empty:
        notes.add(DEGENERATE, oid)
        return None
    attributes = obj.get("attributes")
    attributes = attributes if isinstance(attributes, dict) else {}
    return _Solid(oid, role, attributes, footprint, float(z.min()), float(z.max()),
                  CONTEXT_TYPES.get(obj.get("type"), Surface.UNKNOWN))


def _label(oid: str) -> str:
    return f'CityObject "{oid}"'


def _role(obj: Any, objects: Mapping[str, Any]) -> Role | None:
    """Obstacle for a building (unless its parts carry the geometry), context for water, else None."""
    if not isinstance(obj, dict):
        return None
    kind = obj.get("type")
    if not isinstance(kind, str):
        return None
    if kind in CONTEXT_TYPES:
        return Role.IGNORED
    if kind not in BUILDING_TYPES:
        return None
    children = obj.get("children")
    children = [objects.get(c) for c in children if isinstance(c, str)] if isinstance(children, list) else []
    if any(isinstance(c, dict) and c.get("type") == "BuildingPart" and c.get("geometry")
           for c in children):
        return None  # the parts replace it, as building:part does in OSM
    return Role.OBSTACLE


@lru_cache(maxsize=8)
def _to_wgs84(crs: CRS) -> Transformer:
    """Kept between files: building a transformer with a datum shift takes a tenth of a second."""
    return Transformer.from_crs(crs, "EPSG:4326", always_xy=True)


def _vertices(doc: Mapping[str, Any], path: str) -> np.ndarray:
    try:
        vertices = np.asarray(doc.get("vertices"), dtype=float)
    except (TypeError, ValueError):
        vertices = np.empty(0)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise SceneError('"vertices" must be a list of [x, y, z] triples', path=path)
    transform = doc.get("transform")
    if transform is not None:
        try:
            scale = np.asarray(transform["scale"], dtype=float).reshape(3)
            translate = np.asarray(transform["translate"], dtype=float).reshape(3)
        except (KeyError, TypeError, ValueError):
            raise SceneError('"transform" needs "scale" and "translate", three numbers each',
                             path=path) from None
        vertices = vertices * scale + translate
    if not np.isfinite(vertices).all():
        raise SceneError("vertices contain NaN or infinity", path=path)
    return vertices


def _horizontal_crs(metadata: Any, path: str) -> CRS:
    system = metadata.get("referenceSystem") if isinstance(metadata, dict) else None
    if not system:
        raise SceneError("metadata.referenceSystem is missing, so the buildings cannot be placed "
                         "on the map", path=path)
    match = _EPSG.search(str(system))
    try:
        crs = CRS.from_epsg(int(match[1])) if match else CRS.from_user_input(system)
    except (CRSError, TypeError, ValueError):
        raise SceneError(f"unknown reference system {system!r}", path=path) from None
    if crs.is_compound:
        crs = crs.sub_crs_list[0]
    if crs.is_vertical or not (crs.is_projected or crs.is_geographic):
        raise SceneError(f"reference system {system!r} has no horizontal part", path=path)
    return crs


def _surfaces(oid: str, obj: dict, notes: Notes, path: str) -> list[list[list[int]]]:
    """The surfaces (lists of rings of vertex indices) of the object's most detailed geometry.

    With semantics, only GroundSurface ones are returned when there are any.
    """
    geometries = obj.get("geometry")
    geometries = [g for g in geometries if isinstance(g, dict)] if isinstance(geometries, list) else []
    if any(g.get("type") == "GeometryInstance" for g in geometries):
        notes.add(TEMPLATES, oid)
    usable = [g for g in geometries if isinstance(g.get("type"), str) and g["type"] in _SURFACE_DEPTH]
    if not usable:
        return []
    geometry = max(usable, key=lambda g: _lod(g.get("lod")))
    depth = _SURFACE_DEPTH[geometry["type"]]
    try:
        surfaces = list(_flatten(geometry["boundaries"], depth))
        values = geometry.get("semantics", {}).get("values")
        kinds = [s.get("type") for s in geometry.get("semantics", {}).get("surfaces", [])]
        labels = list(_flatten(values, depth - 1)) if values is not None else []
        rings_ok = all(isinstance(r, list) and all(isinstance(i, int) for i in r)
                       for s in surfaces for r in s)
    except (TypeError, KeyError, AttributeError):
        rings_ok = False
    if not rings_ok:
        raise SceneError(f"{geometry['type']} boundaries are malformed", path=path,
                         feature=_label(oid))
    ground = [s for s, v in zip(surfaces, labels)
              if isinstance(v, int) and 0 <= v < len(kinds) and kinds[v] == "GroundSurface"]
    return ground or surfaces


def _lod(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return 0.0


def _flatten(nested: Any, depth: int) -> Iterator[Any]:
    """Items ``depth`` list levels down (depth 0 yields ``nested`` itself)."""
    if depth == 0:
        yield nested
        return
    for item in nested:
        yield from _flatten(item, depth - 1)


def _checked(vertices: np.ndarray, indices: list[int], oid: str, path: str) -> np.ndarray:
    """The vertices at ``indices``, or a SceneError naming the first index out of range."""
    idx = np.asarray(indices, dtype=np.int64)
    if len(idx) == 0 or idx.min() < 0 or idx.max() >= len(vertices):
        bad = next((i for i in indices if not 0 <= i < len(vertices)), None)
        raise SceneError(f"vertex index {bad} is out of range (the file has {len(vertices)} "
                         "vertices)", path=path, feature=_label(oid))
    return vertices[idx]


def _footprint(surfaces: list[list[list[int]]], vertices: np.ndarray) -> shapely.Geometry:
    """Union of the surfaces projected to the ground; walls project to nothing and drop out.

    Indices must already be checked. Surfaces without holes (nearly all) are built in one
    vectorised call.
    """
    plain = [s[0] for s in surfaces if len(s) == 1 and len(s[0]) >= 3]
    shapes = []
    if plain:
        ids = np.repeat(np.arange(len(plain)), [len(r) for r in plain])
        rings = shapely.linearrings(vertices[np.concatenate(plain), :2], indices=ids)
        shapes = list(shapely.polygons(rings))
    shapes += [Polygon(vertices[s[0], :2], [vertices[r, :2] for r in s[1:] if len(r) >= 3])
               for s in surfaces if len(s) > 1 and len(s[0]) >= 3]
    shapes = np.array(shapes, dtype=object)
    shapes = shapes[shapely.area(shapes) > 0] if len(shapes) else shapes
    if not len(shapes):
        return Polygon()
    broken = ~shapely.is_valid(shapes)
    shapes[broken] = shapely.make_valid(shapes[broken])
    return shapely.union_all(shapes)


def _height(solid: _Solid, notes: Notes) -> tuple[float, bool]:
    """Height above the building's own ground; LoD0 (flat) falls back to measuredHeight, then 10 m."""
    if solid.role is Role.IGNORED:
        return 0.0, True
    if solid.top_z > solid.ground_z:
        return solid.top_z - solid.ground_z, True
    measured = parse_length(solid.attributes.get("measuredHeight"))
    if measured is not None and measured > 0:
        return measured, True
    notes.add(assumed_note(DEFAULT_HEIGHT_M))
    return DEFAULT_HEIGHT_M, False
