"""``flyby scene info|convert``: inspect a scene file, or turn OSM/CityJSON into a GeoJSON scene."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from planner import Pose, RequestError, Role, Scene, load_scene, save_scene
from planner.io.names import named_structures


def register(scene: argparse.ArgumentParser) -> None:
    scene.description = "Inspect a scene file, or convert it to GeoJSON."
    actions = scene.add_subparsers(dest="action", metavar="ACTION", required=True)
    info = actions.add_parser("info", help="structures, landmarks, extent, heights and warnings")
    info.add_argument("scene", metavar="SCENE",
                      help="a .geojson, .city.json, .osm or .osm.pbf file")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.add_argument("--names", action="store_true",
                      help="list the named structures with their heights, tallest first (the "
                      "names --landmarks, --order and --keyview of flyby plan take)")
    info.add_argument("--min-height", metavar="H", type=float, default=0.0,
                      help="with --names: only structures at least H metres tall")
    info.set_defaults(handler=_info)
    convert = actions.add_parser("convert", help="write any readable scene as GeoJSON")
    convert.add_argument("source", metavar="IN", help="a .geojson, .city.json, .osm or .osm.pbf file")
    convert.add_argument("target", metavar="OUT", help="the .geojson file to write")
    convert.set_defaults(handler=_convert)


def summary(scene: Scene) -> dict[str, Any]:
    """What ``scene info --json`` prints; ``structures`` counts obstacles and landmarks, not context."""
    solid = [s for s in scene.structures if s.role is not Role.IGNORED]
    heights = np.array([s.own_height_m for s in solid])
    measured = np.array([s.own_height_m for s in solid if s.height_from_data])
    x0, y0, x1, y1 = scene.extent
    req = scene.request
    return {
        "name": scene.name,
        "structures": len(solid),
        "with_height": len(measured),
        "context": len(scene.structures) - len(solid),
        "landmarks": [lm.name for lm in scene.landmarks],
        "landmark_structures": {lm.name: len(lm.members) for lm in scene.landmarks},
        "extent_m": [round(x1 - x0, 1), round(y1 - y0, 1)],
        "height_m": _stats(heights),
        "height_from_data_m": _stats(measured),
        "origin": {"lat": scene.origin.lat, "lon": scene.origin.lon, "alt_m": scene.origin.alt_m},
        "terrain": terrain_summary(scene),
        "start": _pose(scene, req.start),
        "end": _pose(scene, req.end),
        "keyviews": len(req.keyviews),
        "order": list(req.order) if req.order is not None else None,
        "attribution": scene.attribution,
        "warnings": list(scene.warnings),
    }


def terrain_summary(scene: Scene) -> dict[str, Any]:
    """The ground model: flat, or the elevation model's source, heights and take-off ground."""
    t = scene.terrain
    if t is None:
        return {"model": "flat", "note": "no elevation model: the ground is flat at the origin's "
                "altitude"}
    amsl = t.amsl[np.isfinite(t.amsl)]
    return {"model": "elevation", "source": t.source, "cell_m": round(t.cell, 2),
            "ground_amsl_m": {"min": round(float(amsl.min()), 2),
                              "max": round(float(amsl.max()), 2)},
            "takeoff_ground_amsl_m": round(t.datum_amsl_m, 2),
            "no_data_fraction": round(float(np.isnan(t.amsl).mean()), 4)}


def _stats(values: np.ndarray) -> dict[str, float] | None:
    if not len(values):
        return None
    return {"min": round(float(values.min()), 2), "median": round(float(np.median(values)), 2),
            "max": round(float(values.max()), 2)}


def _pose(scene: Scene, pose: Pose | None) -> dict[str, Any] | None:
    if pose is None:
        return None
    out = {"position_m": [round(v, 2) for v in pose.position], "heading_deg": pose.heading_deg,
           "tilt_deg": pose.tilt_deg}
    if scene.terrain is not None:  # z is above the take-off ground; say how high above its own
        out["above_ground_m"] = round(pose.position[2] - float(scene.ground(pose.xyz[None, :2])[0]), 2)
    return out


def names(scene: Scene, min_height_m: float = 0.0) -> list[dict[str, Any]]:
    """What ``scene info --names --json`` prints: one entry per name, tallest first."""
    return [{"name": n.name, "height_m": round(n.height_m, 2), "structures": len(n.members),
             "sites": [scene.structures[site[0]].source_id for site in n.sites],
             "landmark": n.landmark or None}
            for n in named_structures(scene) if n.height_m >= min_height_m]


def _info(args: argparse.Namespace) -> int:
    if args.min_height and not args.names:
        raise RequestError("--min-height goes with --names")
    scene = load_scene(args.scene)
    if args.names:
        found = names(scene, args.min_height)
        print(json.dumps(found, ensure_ascii=False) if args.json else _names_text(found))
        return 0
    facts = summary(scene)
    if args.json:
        print(json.dumps(facts, ensure_ascii=False))
    else:
        print(_text(facts))
    return 0


def _names_text(found: list[dict[str, Any]]) -> str:
    if not found:
        return "no named structures"
    lines = []
    for n in found:
        notes = [f"{n['structures']} structures"] if n["structures"] > 1 else []
        if len(n["sites"]) > 1:
            notes.append(f"{len(n['sites'])} separate sites: {', '.join(n['sites'])}")
        if n["landmark"]:
            notes.append(f"landmark {n['landmark']}" if n["landmark"] != n["name"] else "landmark")
        lines.append(f"{n['height_m']:7.1f} m  {n['name']}{'  (' + '; '.join(notes) + ')' if notes else ''}")
    return "\n".join(lines)


def _text(facts: dict[str, Any]) -> str:
    h = facts["height_m"]
    n = facts["context"]
    context = f", {n} context area{'s' if n > 1 else ''}" if n else ""
    lines = [
        f"scene:      {facts['name']}",
        f"structures: {facts['structures']} ({facts['with_height']} with a height in the data{context})",
        f"extent:     {facts['extent_m'][0]:.0f} m x {facts['extent_m'][1]:.0f} m",
        f"heights:    {h['min']:g} to {h['max']:g} m, median {h['median']:g} m",
        f"origin:     {facts['origin']['lat']:.6f}, {facts['origin']['lon']:.6f}",
        f"terrain:    {_terrain_text(facts['terrain'])}",
    ]
    names = facts["landmarks"]
    listed = ", ".join(f"{n} ({facts['landmark_structures'][n]} structures)"
                       if facts["landmark_structures"][n] > 1 else n for n in names)
    lines.append(f"landmarks:  {len(names)}{': ' + listed if names else ''}")
    for which in ("start", "end"):
        pose = facts[which]
        if pose:
            x, y, z = pose["position_m"]
            agl = f" ({pose['above_ground_m']:g} m above the ground)" if "above_ground_m" in pose else ""
            lines.append(f"{which + ':':11} ({x:g}, {y:g}) m at {z:g} m{agl}, heading "
                         f"{pose['heading_deg']:.1f} deg, tilt {pose['tilt_deg']:.1f} deg")
    if facts["keyviews"]:
        lines.append(f"key views:  {facts['keyviews']}")
    if facts["order"]:
        lines.append(f"order:      {' -> '.join(facts['order'])}")
    if facts["attribution"]:
        lines.append(f"credit:     {facts['attribution']}")
    lines += [f"warning:    {w}" for w in facts["warnings"]]
    return "\n".join(lines)


def _terrain_text(t: dict[str, Any]) -> str:
    if t["model"] == "flat":
        return "flat (" + t["note"] + ")"
    g = t["ground_amsl_m"]
    return (f"{Path(t['source']).name}: ground {g['min']:g} to {g['max']:g} m AMSL, take-off ground "
            f"{t['takeoff_ground_amsl_m']:g} m AMSL, {t['cell_m']:g} m cells")


def _convert(args: argparse.Namespace) -> int:
    scene = load_scene(args.source)
    save_scene(scene, args.target)
    print(f"wrote {args.target}: {summary(scene)['structures']} structures")
    return 0
