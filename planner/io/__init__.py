"""Scene files: :func:`load_scene` reads GeoJSON, CityJSON and OpenStreetMap; :func:`save_scene` writes GeoJSON.

A scene either loads completely and validated, or raises one :class:`~planner.errors.SceneError`
that names the file, the feature and the problem: never a traceback, never half a scene.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from planner.errors import SceneError
from planner.io import cityjson, dem, geojson, osm
from planner.io.validate import validate_request, validate_scene
from planner.scene import Scene
from planner.terrain import Terrain, TerrainError

__all__ = ["JSON_SUFFIXES", "OSM_SUFFIXES", "load_scene", "load_terrain", "save_scene",
           "validate_request", "validate_scene"]

JSON_SUFFIXES = (".geojson", ".city.json", ".json")  # GeoJSON or CityJSON, told apart by content
OSM_SUFFIXES = (".osm.pbf", ".pbf", ".osm")


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Read and validate the scene in ``path``; the format follows the file name and content."""
    label = str(path)
    file = Path(path)
    suffix = _suffix(file)
    if suffix is None:
        known = ", ".join(JSON_SUFFIXES + OSM_SUFFIXES)
        raise SceneError(f"unknown scene file type (expected one of {known})", path=label)
    if not file.exists():
        raise SceneError("file not found", path=label)
    if not file.is_file():
        raise SceneError("is not a file", path=label)
    try:
        empty = file.stat().st_size == 0
    except OSError as exc:
        raise SceneError(f"cannot read the file ({exc.strerror})", path=label) from None
    if empty:
        raise SceneError("the file is empty", path=label)
    name = file.name[: -len(suffix)]
    if suffix in OSM_SUFFIXES:
        scene = osm.read(file, label, name)
    else:
        scene = _read_json_scene(file, label, name)
    validate_scene(scene, label)
    return scene


def load_terrain(path: str | os.PathLike[str], scene: Scene, label: str | None = None) -> Scene:
    """``scene`` standing on the GeoTIFF elevation model in ``path`` (replacing any other).

    A SceneError names the file when it is unreadable or has no data where the scene needs it.
    """
    label = label or str(path)
    terrain = dem.read_geotiff(Path(path).resolve(), scene.origin, _area(scene), label)
    return _stand(scene, terrain, label)


def _area(scene: Scene) -> tuple[float, float, float, float]:
    """Extent of the structures and the views, local metres."""
    req = scene.request
    views = [p.xyz[:2] for p in (req.start, req.end, *(k.pose for k in req.keyviews)) if p]
    xy = np.vstack([np.reshape(scene.extent, (2, 2)), *views])
    return (*xy.min(axis=0), *xy.max(axis=0))


def _stand(scene: Scene, terrain: Terrain, label: str) -> Scene:
    try:
        return scene.with_terrain(terrain)
    except TerrainError as exc:
        raise SceneError(str(exc), path=label) from None


def save_scene(scene: Scene, path: str | os.PathLike[str]) -> None:
    """Write ``scene`` as GeoJSON, atomically (a failed save leaves any old file intact)."""
    file = Path(path)
    if not file.name.lower().endswith((".geojson", ".json")):
        raise SceneError("scenes are saved as GeoJSON; use a .geojson file name", path=str(path))
    doc = geojson.write(scene)
    source = Path(scene.terrain.source) if scene.terrain is not None else None
    if source is not None and source.suffix.lower() in (".tif", ".tiff") and source.is_file():
        doc["flyby"]["terrain"] = os.path.relpath(source, file.resolve().parent)
    text = geojson.dumps(doc)
    partial = file.with_name(f".{file.name}.partial")
    try:
        partial.write_text(text, encoding="utf-8")
        os.replace(partial, file)
    except OSError as exc:
        partial.unlink(missing_ok=True)
        raise SceneError(f"cannot write the file ({exc.strerror})", path=str(path)) from None


def _suffix(file: Path) -> str | None:
    lower = file.name.lower()
    return next((s for s in JSON_SUFFIXES + OSM_SUFFIXES if lower.endswith(s)), None)


def _read_json_scene(file: Path, label: str, name: str) -> Scene:
    doc = _read_json(file, label)
    if not isinstance(doc, dict):
        raise SceneError(f"not a GeoJSON or CityJSON document (the top level is a JSON "
                         f"{type(doc).__name__}, not an object)", path=label)
    if doc.get("type") == "CityJSON":
        scene, relief = cityjson.read(doc, label, name)
        return scene if relief is None else _stand(scene, relief, label)
    scene = geojson.read(doc, label, name)
    flyby = doc.get("flyby")
    dem_file = flyby.get("terrain") if isinstance(flyby, dict) else None
    if dem_file is None:
        return scene
    if not isinstance(dem_file, str) or not dem_file:
        raise SceneError(f"terrain must name an elevation model file (got {dem_file!r})",
                         path=label, feature="settings")
    return load_terrain(file.parent / dem_file, scene, dem_file)


def _read_json(file: Path, label: str) -> Any:
    try:
        text = file.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise SceneError(f"not a text file (invalid UTF-8 at byte {exc.start})", path=label) from None
    except OSError as exc:
        raise SceneError(f"cannot read the file ({exc.strerror})", path=label) from None
    if not text.strip():
        raise SceneError("the file is empty", path=label)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise SceneError(f"not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}",
                         path=label) from None
    except RecursionError:
        raise SceneError("not valid JSON: nested too deeply", path=label) from None
