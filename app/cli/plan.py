"""``flyby plan``: plan a flight headless and write plan.json, overview.png, storyboard.png and the missions.

The planner's stages are imported by the functions that run them, so that ``flyby plan --help``
and a scene file that cannot be read answer without loading them (a second).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from app.cli.scene import terrain_summary
from planner import RequestError, to_local
from planner.export import write_atomic
from planner.io import load_scene, load_terrain, validate_request
from planner.io.names import mark_landmarks
from planner.missions import ALL_FORMATS, ALTITUDE_FRAMES, fly, mission_files
from planner.scene import SHOTS, KeyView, Pose, Scene

if TYPE_CHECKING:
    from planner.pipeline import PlanResult

STAGES = ("field", "moves", "transitions", "chain", "clearance")


def register(p: argparse.ArgumentParser) -> None:
    p.description = ("Plan one smooth, collision-free flight through the scene's landmarks. Options "
                     "override the scene file's own flight request. Positions are LAT,LON,ALT_M with the "
                     "altitude above the ground; headings are compass degrees, tilts gimbal pitch in [-90, 0].")
    p.add_argument("scene", metavar="SCENE", help="a .geojson, .city.json, .osm or .osm.pbf file")
    p.add_argument("--landmarks", metavar="A,B,...", help="plan only these landmarks")
    p.add_argument("--order", metavar="A,B,...", help="visit the landmarks in this order")
    p.add_argument("--start", metavar="LAT,LON,ALT_M[,HEADING_DEG,TILT_DEG]", help="start view")
    p.add_argument("--end", metavar="LAT,LON,ALT_M[,HEADING_DEG,TILT_DEG]", help="end view")
    p.add_argument("--keyview", metavar="LANDMARK:LAT,LON,ALT_M,HEADING_DEG,TILT_DEG", action="append",
                   default=[], help="a mandatory view of a landmark (repeatable)")
    p.add_argument("--terrain", metavar="DEM.tif",
                   help="a GeoTIFF elevation model (any CRS, heights in metres AMSL) to plan over "
                   "instead of the scene file's terrain or flat ground")
    p.add_argument("--shot", choices=SHOTS, help="shot size: how much of the frame each landmark fills "
                   "(default: the scene's setting, else medium; close may crop on purpose)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: ./<scene>-plan)")
    p.add_argument("--format", metavar="F,...", default=",".join(ALL_FORMATS),
                   help=f"mission formats to write (default: all of {','.join(ALL_FORMATS)})")
    p.add_argument("--altitude-frame", choices=ALTITUDE_FRAMES, default="relative",
                   help="heights in .plan and .waypoints: relative to home (the take-off point's "
                   "ground, default) or AMSL")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    formats = tuple(f for f in args.format.split(",") if f)
    unknown = [f for f in formats if f not in ALL_FORMATS]
    if unknown or not formats:
        raise RequestError(f'--format "{args.format}": known formats are {", ".join(ALL_FORMATS)}')
    scene = load_scene(args.scene)
    if args.terrain:
        scene = load_terrain(args.terrain, scene)
    return plan_and_write(apply_options(scene, args), args, formats)


def plan_and_write(scene: Scene, args: argparse.Namespace, formats: tuple[str, ...]) -> int:
    """Plan the flight, write the plan folder and print what was planned."""
    from app.overview import render_overview
    from planner import Planner, film, freeze_imports
    from planner.shots import shots_table

    out = Path(args.out or f"{Path(args.scene).name.split('.')[0]}-plan")
    progress = None if args.quiet else _Progress()
    freeze_imports()
    planner = Planner()
    result = planner.plan(scene, progress)
    if progress:
        progress.finish()
    safety = planner.safety(scene)
    flight = fly(scene, result.trajectory)
    missions = mission_files(flight, safety, scene, formats, altitude_frame=args.altitude_frame)
    filmed = film(scene, flight.trajectory)
    doc = plan_document(scene, result, flight.trajectory.t_s, flight.duration_s, missions)
    doc.update(scene_file=str(Path(args.scene).resolve()), shots=filmed.shots)
    files = {"plan.json": json.dumps(doc).encode(), "overview.png": _png(render_overview(scene, result)),
             "storyboard.png": _png(filmed.storyboard[..., ::-1]), **missions.files}
    write_all(out, files)
    length, duration = result.length_m, flight.duration_s
    print(f"Flight: {length:.0f} m, {_clock(duration)} ({' -> '.join(result.landmarks)}); "
          f"min clearance {result.min_clearance_m:.1f} m; chain {result.chain.solver}"
          f"{' (optimal)' if result.chain.optimal else ''}; planned in {result.timings_s['total']:.1f} s")
    print(shots_table(filmed.shots))
    for w in result.warnings + missions.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"wrote {', '.join(sorted(files))} to {out}")
    return 0


def apply_options(scene: Scene, args: argparse.Namespace) -> Scene:
    """The scene with the command line's landmarks, order and views in place of the file's.

    Views neither the file nor the options give are placed by :func:`with_default_views`.

    Landmarks are named as the file names them, or by the names of its structures (a raw OSM or
    CityJSON file tags no landmarks): see :func:`planner.io.names.mark_landmarks`.
    """
    from planner.pipeline import with_default_views, without_landmarks

    chosen = None
    if args.shot:
        scene = dataclasses.replace(scene, settings=dataclasses.replace(scene.settings, shot=args.shot))
    if args.landmarks:
        scene, chosen = mark_landmarks(scene, _names(args.landmarks), "--landmarks")
        scene = without_landmarks(scene, list(chosen))
    if args.order:
        scene, order = _landmarks_named(scene, args.order.split(","), "--order", chosen)
        scene = scene.with_request(dataclasses.replace(scene.request, order=order))
    req = scene.request
    if args.start:
        req = dataclasses.replace(req, start=parse_pose(scene, args.start, "--start"))
    if args.end:
        req = dataclasses.replace(req, end=parse_pose(scene, args.end, "--end"))
    if args.keyview:
        views = []
        for text in args.keyview:
            name, sep, pose = text.rpartition(":")
            if not sep:
                raise RequestError(f'--keyview "{text}": expected LANDMARK:LAT,LON,ALT_M,HEADING_DEG,TILT_DEG')
            scene, (name,) = _landmarks_named(scene, [name], "--keyview", chosen)
            views.append(KeyView(name, parse_pose(scene, pose, f"--keyview {name}", full=True)))
        req = dataclasses.replace(req, keyviews=tuple(views))
    scene = with_default_views(scene.with_request(req))
    if scene.terrain is not None:  # z = 0 moves to the take-off ground of the start view
        scene = scene.with_terrain(scene.terrain)
    validate_request(scene, "command line")
    return scene


def _landmarks_named(scene: Scene, names: list[str], option: str,
                     chosen: tuple[str, ...] | None) -> tuple[Scene, tuple[str, ...]]:
    """Names of ``option`` as landmarks; with ``--landmarks`` given they must be among them."""
    scene, found = mark_landmarks(scene, [n.strip() for n in names if n.strip()], option)
    extra = [n for n in found if chosen is not None and n not in chosen]
    if extra:
        raise RequestError(f'{option}: "{extra[0]}" is not one of --landmarks ({", ".join(chosen)})')
    return scene, found


def parse_pose(scene: Scene, text: str, option: str, *, full: bool = False) -> Pose:
    """LAT,LON,ALT_M[,HEADING_DEG,TILT_DEG] to a local pose."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in ((5,) if full else (3, 5)) or not np.isfinite(values).all():
        shape = "LAT,LON,ALT_M,HEADING_DEG,TILT_DEG" if full else "LAT,LON,ALT_M[,HEADING_DEG,TILT_DEG]"
        raise RequestError(f'{option} "{text}": expected {shape} as numbers')
    lat, lon, alt = values[:3]
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise RequestError(f"{option}: latitude {lat:g} / longitude {lon:g} out of range")
    heading, tilt = values[3:5] if len(values) == 5 else (0.0, -15.0)
    x, y = to_local(scene.origin, np.array([lon]), np.array([lat]))
    xy = np.array([[float(x[0]), float(y[0])]])
    ground = 0.0 if scene.terrain is None else float(scene.terrain.require(xy, option)[0])
    return Pose((xy[0, 0], xy[0, 1], alt + ground), heading, tilt)


def plan_document(scene: Scene, result: PlanResult, t_s: np.ndarray, duration_s: float,
                  missions) -> dict:
    """What plan.json holds (documented in the README)."""
    traj = result.trajectory
    agl = traj.positions_m[:, 2] - scene.ground(traj.positions_m[:, :2])
    return {
        "scene": scene.name,
        "origin": {"lat": scene.origin.lat, "lon": scene.origin.lon, "alt_m": scene.origin.alt_m,
                   "ground_amsl_m": scene.ground_amsl_m},
        "terrain": terrain_summary(scene),
        "landmarks": list(result.landmarks),
        "candidates": {
            name: [{"cost": m.cost, "e_quality": m.e_quality, "e_axis": m.e_axis, "e_rot": m.e_rot,
                    "regions": m.regions, "length_m": m.length_m, "positions_m": _round(m.positions_m)}
                   for m in ms.candidates]
            for name, ms in result.moves.items()},
        "chosen": result.chosen,
        "reversed": result.reversed,
        "trajectory": {"positions_m": _round(traj.positions_m), "heading_deg": _round(traj.heading_deg),
                       "tilt_deg": _round(traj.tilt_deg), "segment": [str(s) for s in traj.segment],
                       "t_s": _round(t_s), "agl_m": _round(agl),
                       "amsl_m": _round(traj.positions_m[:, 2] + scene.ground_amsl_m)},
        "length_m": result.length_m,
        "duration_s": duration_s,
        "min_clearance_m": result.min_clearance_m,
        "chain": {"solver": result.chain.solver, "optimal": result.chain.optimal, "cost": result.chain.cost},
        "timings_s": result.timings_s,
        "missions": {target: [{"name": m.name, "waypoints": len(m)} for m in ms]
                     for target, ms in missions.missions.items()},
        "warnings": list(result.warnings + missions.warnings),
    }


def write_all(out: Path, files: dict[str, bytes]) -> None:
    """Write every file atomically (temporary name, then rename): no half-written file."""
    out.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        write_atomic(out / name, data)


def _png(bgr: np.ndarray) -> bytes:
    import cv2

    return cv2.imencode(".png", bgr)[1].tobytes()


def _names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def _round(a: np.ndarray) -> list:
    return np.round(np.asarray(a, float), 3).tolist()


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s:02d} s"


class _Progress:
    """One status line on stderr through the stages."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()

    def __call__(self, stage: str, fraction: float) -> None:
        if stage == "done":
            return
        k = STAGES.index(stage) if stage in STAGES else len(STAGES) - 1
        bar = "#" * (k + 1) + "-" * (len(STAGES) - k - 1)
        line = f"[{bar}] {stage} {fraction:4.0%}  {time.perf_counter() - self.t0:5.1f} s"
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif fraction == 0.0:
            print(line, file=sys.stderr, flush=True)

    def finish(self) -> None:
        if self.tty:
            print(file=sys.stderr)
