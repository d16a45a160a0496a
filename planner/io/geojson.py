"""GeoJSON scenes (RFC 7946, WGS84): the primary format and the studio's save format (DESIGN §3).

Polygons are structures; ``"flyby:role"`` marks landmarks (grouped by ``"flyby:landmark"``, else by
``name``) and context areas (``"ignored"``, drawn as ``"flyby:surface"`` water, green or paved, else
as their OpenStreetMap tags say); Point features with role start, end or keyview carry
the flight request, and the top-level ``"flyby"`` member the origin and settings. :func:`write`
emits everything :func:`read` understands, so read -> write -> read gives the same scene.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
import shapely.geometry
from shapely.errors import GEOSException
from shapely.geometry.base import BaseGeometry

from planner.errors import SceneError
from planner.geodesy import to_geographic, to_local
from planner.io.footprints import (
    DEGENERATE,
    clean,
    lonlat_to_local,
    origin_at_centre,
    transform_xy,
)
from planner.io.heights import (
    DEFAULT_HEIGHT_M,
    assumed_note,
    height_from_tags,
    parse_length,
)
from planner.io.notes import Notes
from planner.io.surfaces import surface_of
from planner.scene import (
    SHOTS,
    CameraSpec,
    FlightRequest,
    GeoOrigin,
    KeyView,
    Pose,
    Role,
    Scene,
    Settings,
    Structure,
    Surface,
)

ROLE = "flyby:role"
SURFACE = "flyby:surface"  # water, green or paved: how a context area is drawn
GROUP = "flyby:landmark"
ASSUMED_HEIGHT = "flyby:assumed_height_m"
VIEW_ROLES = ("start", "end", "keyview")
AREA_TYPES = ("Polygon", "MultiPolygon")
GEOMETRY_TYPES = ("Point", "MultiPoint", "LineString", "MultiLineString", "Polygon", "MultiPolygon",
                  "GeometryCollection")
WGS84_NAMES = ("urn:ogc:def:crs:OGC:1.3:CRS84", "urn:ogc:def:crs:OGC::CRS84", "EPSG:4326",
               "urn:ogc:def:crs:EPSG::4326")
_SETTINGS = ("safety_radius_m", "ceiling_m", "min_altitude_m", "move_speed_m_s",
             "transition_speed_m_s")
_KNOWN_MEMBERS = {"origin", "camera", "order", "terrain", "shot", *_SETTINGS}
_DEGREES = 9  # decimals written for lon/lat: 0.1 mm
SKIPPED = "{n} feature{s} that {were} neither polygons nor flight views {were} skipped"


@dataclass
class _Area:
    label: str
    geometry: BaseGeometry  # lon/lat
    props: dict[str, Any]
    role: Role
    source_id: str


@dataclass
class _View:
    label: str
    role: str
    lon: float
    lat: float
    props: dict[str, Any]


# ---- reading ----------------------------------------------------------------------------------


def read(doc: Mapping[str, Any], path: str, default_name: str = "") -> Scene:
    """The scene in a parsed GeoJSON document; a SceneError names the feature otherwise."""
    if doc.get("type") != "FeatureCollection":
        raise SceneError(f'top-level "type" is {doc.get("type")!r}; a scene is a GeoJSON '
                         "FeatureCollection", path=path)
    _check_crs(doc.get("crs"), path)
    features = doc.get("features")
    if not isinstance(features, list):
        raise SceneError('"features" must be a list of GeoJSON features', path=path)
    flyby = _mapping(doc.get("flyby"), "the flyby member", path)
    notes = Notes()
    areas: list[_Area] = []
    views: list[_View] = []
    for i, feature in enumerate(features):
        item = _feature(i, feature, path, notes)
        if isinstance(item, _View):
            views.append(item)
        elif item is not None:
            areas.append(item)
    origin = _origin(flyby.get("origin"), path) or _centre(areas, views, path)
    structures = _structures(areas, origin, path, notes)
    request = _request(views, flyby.get("order"), origin, path)
    for key in flyby:
        if key not in _KNOWN_MEMBERS:
            notes.add(f'unknown setting "{key}" in the flyby member ignored')
    props = _mapping(doc.get("properties"), "the properties member", path)
    attribution = doc.get("attribution") or props.get("attribution") or ""
    return Scene(structures=tuple(structures), origin=origin, request=request,
                 settings=_settings(flyby, path), name=str(doc.get("name") or default_name),
                 attribution=str(attribution), warnings=notes.lines())


def _check_crs(crs: Any, path: str) -> None:
    """RFC 7946 is WGS84 only; an old-style ``crs`` member naming anything else is refused."""
    if crs is None:
        return
    props = crs.get("properties") if isinstance(crs, dict) else None
    name = props.get("name") if isinstance(props, dict) else crs
    if not isinstance(name, str) or name not in WGS84_NAMES:
        raise SceneError(f"coordinates must be WGS84 longitude/latitude (RFC 7946), but the file "
                         f"declares crs {name!r}; reproject it, e.g. ogr2ogr -t_srs EPSG:4326",
                         path=path)


def _feature(i: int, feature: Any, path: str, notes: Notes) -> _Area | _View | None:
    where = f"feature {i}"
    if not isinstance(feature, dict) or feature.get("type") != "Feature":
        raise SceneError("is not a GeoJSON Feature", path=path, feature=where)
    props = _mapping(feature.get("properties"), "properties", path, where)
    name = props.get("name")
    if name is not None and not isinstance(name, str):
        raise SceneError(f"name must be text (got {name!r})", path=path, feature=where)
    label = f'{where} ("{name}")' if name else where
    role = props.get(ROLE)
    if role is not None and role not in (*VIEW_ROLES, *(r.value for r in Role)):
        raise SceneError(f'unknown {ROLE} "{role}" (use landmark, obstacle, ignored, start, end '
                         "or keyview)", path=path, feature=label)
    geometry = feature.get("geometry")
    if geometry is None and role is None:
        notes.add(SKIPPED, where)
        return None
    kind = geometry.get("type") if isinstance(geometry, dict) else None
    if kind not in GEOMETRY_TYPES:
        raise SceneError(f"geometry type {kind!r} is not a GeoJSON geometry", path=path, feature=label)
    wanted = ("Point",) if role in VIEW_ROLES else AREA_TYPES
    if kind not in wanted:
        if role is None:
            notes.add(SKIPPED, where)
            return None
        raise SceneError(f'a {role} must be a {" or ".join(wanted)}, not a {kind}', path=path,
                         feature=label)
    shape = _shape(geometry, path, label)
    if role in VIEW_ROLES:
        return _View(label, role, shape.x, shape.y, props)
    source_id = feature.get("id")
    return _Area(label, shape, props, Role(role or "obstacle"),
                 "" if source_id is None else str(source_id))


def _shape(geometry: dict, path: str, label: str) -> BaseGeometry:
    if not _finite(geometry.get("coordinates")):
        raise SceneError("coordinates contain NaN or infinity", path=path, feature=label)
    try:
        shape = shapely.geometry.shape(geometry)
    except (ValueError, TypeError, IndexError, KeyError, AttributeError, GEOSException) as exc:
        raise SceneError(f"malformed {geometry['type']} coordinates ({exc})", path=path,
                         feature=label) from None
    if shape.is_empty:
        raise SceneError(f"{geometry['type']} has no coordinates", path=path, feature=label)
    lon, lat = shapely.get_coordinates(shape).T
    if (np.abs(lon) > 180).any() or (np.abs(lat) > 90).any():
        raise SceneError(f"coordinates ({lon[0]:g}, {lat[0]:g}) are not WGS84 longitude/latitude "
                         "(RFC 7946); reproject the file to EPSG:4326", path=path, feature=label)
    return shape


def _finite(coordinates: Any) -> bool:
    """False when any number in nested coordinate lists is NaN or infinite."""
    if isinstance(coordinates, list):
        return all(_finite(c) for c in coordinates)
    return not isinstance(coordinates, float) or math.isfinite(coordinates)


def _centre(areas: list[_Area], views: list[_View], path: str) -> GeoOrigin:
    """Origin at the centre of the structures' extent (of the views when there is nothing else)."""
    geoms = [a.geometry for a in areas] or [shapely.Point(v.lon, v.lat) for v in views]
    if not geoms:
        raise SceneError("the scene has no buildings", path=path)
    return origin_at_centre(shapely.total_bounds(geoms))


def _structures(areas: list[_Area], origin: GeoOrigin, path: str, notes: Notes) -> list[Structure]:
    _check_landmark_names(areas, path)
    local = lonlat_to_local([a.geometry for a in areas], origin)
    out: list[Structure] = []
    for area, geom in zip(areas, local):
        height, from_data = _height(area, path)
        base = _length(area.props, ("min_height", "base"), area.label, path, default=0.0)
        if from_data is False:
            notes.add(assumed_note(height))
        parts = clean(geom, area.label, notes)
        if not parts:
            if area.role is Role.LANDMARK:
                raise SceneError("landmark footprint has zero area", path=path, feature=area.label)
            notes.add(DEGENERATE, area.label)
        name = area.props.get("name") or ""
        group = _landmark_name(area) if area.role is Role.LANDMARK else ""
        surface = _surface(area, path) if area.role is Role.IGNORED else Surface.UNKNOWN
        out += [Structure(footprint=p, height_m=height, base_m=base, name=name,
                          source_id=area.source_id, role=area.role, group=group,
                          height_from_data=from_data, surface=surface) for p in parts]
    return out


def _surface(area: _Area, path: str) -> Surface:
    """A context area's ``flyby:surface``, else what OpenStreetMap-style tags say it is."""
    value = area.props.get(SURFACE)
    if value is None:
        return surface_of(area.props) or Surface.UNKNOWN
    try:
        return Surface(value)
    except ValueError:
        raise SceneError(f'unknown {SURFACE} "{value}" (use water, green or paved)', path=path,
                         feature=area.label) from None


def _height(area: _Area, path: str) -> tuple[float, bool]:
    """(height, from the data?): ``height``, else levels, else ``flyby:assumed_height_m``, else 10 m."""
    props = area.props
    if props.get("height") is not None:
        return _length(props, ("height",), area.label, path), True
    if area.role is Role.IGNORED:
        return 0.0, True
    if (levels := height_from_tags(props)) is not None:
        return levels, True
    return _length(props, (ASSUMED_HEIGHT,), area.label, path, default=DEFAULT_HEIGHT_M), False


def _length(props: Mapping[str, Any], keys: tuple[str, ...], label: str, path: str,
            default: float | None = None) -> float:
    """A non-negative length from the first of ``keys`` present; numbers or texts like "12 m"."""
    key = next((k for k in keys if props.get(k) is not None), None)
    if key is None:
        return float(default)
    value = parse_length(props[key])
    if value is None:
        raise SceneError(f"{key} {props[key]!r} is not a length", path=path, feature=label)
    if value < 0:
        raise SceneError(f"{key} is negative ({value:g} m)", path=path, feature=label)
    return value


def _landmark_name(area: _Area) -> str:
    return area.props.get(GROUP) or area.props.get("name") or ""


def _check_landmark_names(areas: list[_Area], path: str) -> None:
    """Structures share a landmark only through ``flyby:landmark``; two bare names clashing is an error."""
    grouped: set[str] = set()
    bare: dict[str, str] = {}
    for area in (a for a in areas if a.role is Role.LANDMARK):
        group = area.props.get(GROUP)
        if group is not None and not (isinstance(group, str) and group):
            raise SceneError(f"{GROUP} must be a non-empty text (got {group!r})", path=path,
                             feature=area.label)
        name = _landmark_name(area)
        if not name:
            raise SceneError(f"landmark has no name; give it a name or a {GROUP} property",
                             path=path, feature=area.label)
        if group:
            grouped.add(group)
            continue
        if name in bare:
            raise SceneError(f'{bare[name]} is a landmark with the same name "{name}"; give both '
                             f'"{GROUP}": "{name}" to film them as one landmark, or rename one',
                             path=path, feature=area.label)
        bare[name] = area.label
    for name, label in bare.items():
        if name in grouped:
            raise SceneError(f'landmark "{name}" is also a {GROUP} group; add "{GROUP}": "{name}" '
                             "to this feature to join it, or rename it", path=path, feature=label)


def _request(views: list[_View], order: Any, origin: GeoOrigin, path: str) -> FlightRequest:
    ends: dict[str, Pose] = {}
    keyviews: list[KeyView] = []
    for view in views:
        pose = _pose(view, origin, path)
        if view.role == "keyview":
            landmark = view.props.get("landmark")
            if not isinstance(landmark, str) or not landmark:
                raise SceneError('a key view needs a "landmark" property naming its landmark',
                                 path=path, feature=view.label)
            keyviews.append(KeyView(landmark, pose))
        elif view.role in ends:
            raise SceneError(f"the scene has more than one {view.role} view", path=path,
                             feature=view.label)
        else:
            ends[view.role] = pose
    if order is not None and not (isinstance(order, list) and all(isinstance(n, str) for n in order)):
        raise SceneError("order must be a list of landmark names", path=path, feature="settings")
    return FlightRequest(start=ends.get("start"), end=ends.get("end"), keyviews=tuple(keyviews),
                         order=None if order is None else tuple(order))


def _pose(view: _View, origin: GeoOrigin, path: str) -> Pose:
    where = f"{view.label} ({view.role} view)"
    if view.props.get("altitude_m") is None:
        raise SceneError("altitude_m (metres above ground) is missing", path=path, feature=where)
    altitude = _number(view.props, "altitude_m", path, where)
    heading = _number(view.props, "heading_deg", path, where, default=0.0)
    tilt = _number(view.props, "tilt_deg", path, where, default=0.0)
    x, y = to_local(origin, np.array([view.lon]), np.array([view.lat]))
    return Pose((float(x[0]), float(y[0]), altitude), heading_deg=heading, tilt_deg=tilt)


def _origin(member: Any, path: str) -> GeoOrigin | None:
    if member is None:
        return None
    where = "origin"
    member = _mapping(member, "origin", path, "settings")
    lat, lon = (_number(member, k, path, where) for k in ("lat", "lon"))
    if not (abs(lat) <= 90 and abs(lon) <= 180):
        raise SceneError(f"lat {lat:g}, lon {lon:g} is not a place on Earth", path=path,
                         feature=where)
    return GeoOrigin(lat=lat, lon=lon, alt_m=_number(member, "alt_m", path, where, default=0.0))


def _settings(flyby: Mapping[str, Any], path: str) -> Settings:
    defaults = Settings()
    values = {k: _number(flyby, k, path, "settings", default=getattr(defaults, k))
              for k in _SETTINGS if k != "min_altitude_m"}
    floor = flyby.get("min_altitude_m")
    values["min_altitude_m"] = None if floor is None else _number(flyby, "min_altitude_m", path,
                                                                   "settings")
    camera = _mapping(flyby.get("camera"), "camera", path, "settings")
    spec = CameraSpec(
        fov_diag_deg=_number(camera, "fov_diag_deg", path, "camera", CameraSpec.fov_diag_deg),
        aspect=_number(camera, "aspect", path, "camera", CameraSpec.aspect),
        name=str(camera.get("name", CameraSpec.name)))
    shot = flyby.get("shot", Settings.shot)
    if shot not in SHOTS:
        raise SceneError(f'shot "{shot}" is not a shot size: use one of {", ".join(SHOTS)}', path=path,
                         feature="settings")
    return Settings(camera=spec, shot=shot, **values)


def _number(obj: Mapping[str, Any], key: str, path: str, where: str,
            default: float | None = None) -> float:
    value = obj.get(key)
    if value is None and default is not None:
        return float(default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SceneError(f"{key} must be a finite number (got {value!r})", path=path, feature=where)
    return float(value)


def _mapping(value: Any, what: str, path: str, where: str | None = None) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SceneError(f"{what} must be a JSON object", path=path, feature=where)
    return value


# ---- writing ----------------------------------------------------------------------------------


def write(scene: Scene) -> dict[str, Any]:
    """A GeoJSON document holding the whole scene: structures, request, settings and attribution."""
    features = _structure_features(scene) + _view_features(scene)
    doc: dict[str, Any] = {"type": "FeatureCollection", "name": scene.name}
    if scene.attribution:
        doc["attribution"] = scene.attribution
        doc["properties"] = {"attribution": scene.attribution}
    doc["flyby"] = _settings_member(scene)
    doc["features"] = features
    return doc


def dumps(doc: dict[str, Any]) -> str:
    """JSON text with one feature per line, so that scene files diff well under version control."""
    head = json.dumps({k: v for k, v in doc.items() if k != "features"}, ensure_ascii=False)
    features = ",\n".join(json.dumps(f, ensure_ascii=False) for f in doc["features"])
    return f'{head[:-1]}, "features": [\n{features}\n]}}\n'


def _structure_features(scene: Scene) -> list[dict[str, Any]]:
    if not scene.structures:
        return []
    geoms = shapely.orient_polygons(np.array([s.footprint for s in scene.structures], dtype=object))
    lonlat = transform_xy(geoms, lambda x, y: np.round(to_geographic(scene.origin, x, y), _DEGREES))
    return [_structure_feature(s, g) for s, g in zip(scene.structures, lonlat)]


def _structure_feature(s: Structure, geometry: BaseGeometry) -> dict[str, Any]:
    props: dict[str, Any] = {}
    if s.name:
        props["name"] = s.name
    props["height" if s.height_from_data else ASSUMED_HEIGHT] = s.own_height_m
    if s.own_base_m:
        props["min_height"] = s.own_base_m
    if s.role is not Role.OBSTACLE:
        props[ROLE] = s.role.value
    if s.role is Role.LANDMARK:
        props[GROUP] = s.group or s.label
    if s.role is Role.IGNORED and s.surface is not Surface.UNKNOWN:
        props[SURFACE] = s.surface.value
    feature: dict[str, Any] = {"type": "Feature"}
    if s.source_id:
        feature["id"] = s.source_id
    feature["properties"] = props
    feature["geometry"] = shapely.geometry.mapping(geometry)
    return feature


def _view_features(scene: Scene) -> list[dict[str, Any]]:
    req = scene.request
    views = [("start", None, req.start), ("end", None, req.end)]
    views += [("keyview", kv.landmark, kv.pose) for kv in req.keyviews]
    out = []
    for role, landmark, pose in views:
        if pose is None:
            continue
        lon, lat = to_geographic(scene.origin, np.array([pose.position[0]]), np.array([pose.position[1]]))
        props: dict[str, Any] = {ROLE: role}
        if landmark is not None:
            props["landmark"] = landmark
        above_ground = pose.position[2] - float(scene.ground(pose.xyz[None, :2])[0])
        props |= {"altitude_m": above_ground, "heading_deg": pose.heading_deg,
                  "tilt_deg": pose.tilt_deg}
        point = [round(float(lon[0]), _DEGREES), round(float(lat[0]), _DEGREES)]
        out.append({"type": "Feature", "properties": props,
                    "geometry": {"type": "Point", "coordinates": point}})
    return out


def _settings_member(scene: Scene) -> dict[str, Any]:
    s = scene.settings
    member: dict[str, Any] = {"origin": dataclasses.asdict(scene.origin)}
    member |= {k: getattr(s, k) for k in _SETTINGS if getattr(s, k) is not None}
    member["camera"] = dataclasses.asdict(s.camera)
    member["shot"] = s.shot
    if scene.request.order is not None:
        member["order"] = list(scene.request.order)
    return member
