"""``flyby review PLAN_DIR``: measure the shots of a planned flight again, from its plan.json.

Only the trajectory (with its times) and the scene are needed, so a plan written by an older
version, or edited by hand, can be judged by today's metrics.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from planner import RequestError, Scene, load_scene

TRAJECTORY_KEYS = ("positions_m", "heading_deg", "tilt_deg", "segment", "t_s")


def register(p: argparse.ArgumentParser) -> None:
    p.description = ("Recompute the shot metrics of a plan folder written by `flyby plan` and print "
                     "them as a table. The scene is the one plan.json names, unless --scene gives another.")
    p.add_argument("plan_dir", metavar="PLAN_DIR", help="a folder holding plan.json")
    p.add_argument("--scene", metavar="SCENE", help="the scene file (default: plan.json's scene_file)")
    p.add_argument("--json", action="store_true", help="print the shots as JSON instead of a table")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    doc = read_plan(Path(args.plan_dir))  # a wrong folder is told before the stages load
    scene = planned_scene(load_scene(scene_path(doc, args.scene, Path(args.plan_dir))), doc)
    shots = review(scene, doc)
    from planner.shots import shots_table

    print(json.dumps(shots, indent=1) if args.json else shots_table(shots))
    return 0


def read_plan(folder: Path) -> dict:
    """plan.json of a plan folder, with a clear message when it is missing or not a plan."""
    path = folder / "plan.json"
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise RequestError(f"{path}: no plan.json (is {folder} a folder written by `flyby plan`?)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RequestError(f"{path}: not readable as JSON ({exc})") from None
    traj = doc.get("trajectory") if isinstance(doc, dict) else None
    missing = [k for k in TRAJECTORY_KEYS if not isinstance(traj, dict) or k not in traj]
    if missing:
        raise RequestError(f"{path}: trajectory lacks {', '.join(missing)}")
    return doc


def scene_path(doc: dict, given: str | None, folder: Path) -> Path:
    """The scene to measure against: --scene, else the scene_file plan.json records."""
    if given:
        return Path(given)
    if not doc.get("scene_file"):
        raise RequestError(f"{folder / 'plan.json'} does not name its scene file: pass --scene SCENE")
    return Path(doc["scene_file"])


def planned_scene(scene: Scene, doc: dict) -> Scene:
    """The scene with plan.json's landmarks as landmarks, as ``flyby plan`` marked them by name."""
    from planner.io.names import mark_landmarks
    from planner.pipeline import without_landmarks

    names = doc.get("landmarks")
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise RequestError("plan.json: landmarks must be a list of names")
    scene, found = mark_landmarks(scene, names, "plan.json landmarks")
    return without_landmarks(scene, list(found))


def review(scene: Scene, doc: dict) -> dict:
    """The ``shots`` section for plan.json's trajectory in ``scene``."""
    from planner.shots import measure_flight
    from planner.shots.video import Timeline

    flight = Timeline.from_plan(doc["trajectory"])
    for name in {s.removeprefix("move:") for s in flight.segment if s.startswith("move:")}:
        scene.landmark(name)
    return measure_flight(scene, flight.positions_m, flight.heading_deg, flight.tilt_deg, flight.segment,
                          flight.t_s)
