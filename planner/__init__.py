"""Flyby Studio's planner: Xie et al., "Creating and Chaining Camera Moves for Quadrotor
Videography" (SIGGRAPH 2018), as a library.

Stages, each a subpackage: :mod:`planner.field` (view quality, §4.1), :mod:`planner.moves`
(local moves, §4.2), :mod:`planner.chain` (transitions and the Set-TSP, §5),
:mod:`planner.flight` (smoothing, time law, waypoints), :mod:`planner.export` (mission files and
their safety gate), and :mod:`planner.shots` (what the flight films: shot metrics, the drone
camera's picture, the storyboard); the foundation is :mod:`planner.scene`, :mod:`planner.safety`,
:mod:`planner.geodesy` and :mod:`planner.io`. :func:`plan` runs them all::

    from planner import Planner, fly, load_scene, mission_files
    scene = load_scene("scenes/sea_world.geojson")
    planner = Planner()
    result = planner.plan(scene)
    files = mission_files(fly(scene, result.trajectory), planner.safety(scene), scene, ("plan",))

Names are imported on first use, so ``import planner`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_EXPORTS: dict[str, str] = {
    # scenes and requests
    "load_scene": "planner.io", "save_scene": "planner.io", "validate_request": "planner.io",
    "Scene": "planner.scene", "Structure": "planner.scene", "Role": "planner.scene",
    "Pose": "planner.scene", "KeyView": "planner.scene", "FlightRequest": "planner.scene",
    "Settings": "planner.scene", "CameraSpec": "planner.scene", "GeoOrigin": "planner.scene",
    "to_local": "planner.geodesy", "to_geographic": "planner.geodesy",
    "Safety": "planner.safety",
    # the stages
    "compute_field": "planner.field", "ViewQualityField": "planner.field",
    "plan_moves": "planner.moves", "LocalMove": "planner.moves", "MoveSet": "planner.moves",
    "solve_set_tsp": "planner.chain", "ChainSolution": "planner.chain",
    "Trajectory": "planner.flight", "compute_flight": "planner.flight", "Flight": "planner.flight",
    "FlightLimits": "planner.flight", "sample_waypoints": "planner.flight", "Mission": "planner.flight",
    # what the flight films (issue 10)
    "ShotMeter": "planner.shots", "measure_flight": "planner.shots", "shortfalls": "planner.shots",
    "film": "planner.shots.storyboard", "DronePicture": "planner.shots.picture",
    # the whole method and its outputs
    "plan": "planner.pipeline", "Planner": "planner.pipeline", "PlanResult": "planner.pipeline",
    "freeze_imports": "planner.pipeline",
    "fly": "planner.missions", "mission_files": "planner.missions", "MissionFiles": "planner.missions",
    "export_mission": "planner.export", "write_missions": "planner.export", "FORMATS": "planner.export",
    # errors
    "FlybyError": "planner.errors", "SceneError": "planner.errors", "RequestError": "planner.errors",
    "PlanningError": "planner.errors", "UnsafeMissionError": "planner.export",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'planner' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:
    from planner.chain import ChainSolution, solve_set_tsp
    from planner.errors import FlybyError, PlanningError, RequestError, SceneError
    from planner.export import FORMATS, UnsafeMissionError, export_mission, write_missions
    from planner.field import ViewQualityField, compute_field
    from planner.flight import Flight, FlightLimits, Mission, Trajectory, compute_flight, sample_waypoints
    from planner.geodesy import to_geographic, to_local
    from planner.io import load_scene, save_scene, validate_request
    from planner.missions import MissionFiles, fly, mission_files
    from planner.moves import LocalMove, MoveSet, plan_moves
    from planner.pipeline import Planner, PlanResult, plan
    from planner.safety import Safety
    from planner.shots import ShotMeter, measure_flight, shortfalls
    from planner.shots.picture import DronePicture
    from planner.shots.storyboard import film
    from planner.scene import (
        CameraSpec,
        FlightRequest,
        GeoOrigin,
        KeyView,
        Pose,
        Role,
        Scene,
        Settings,
        Structure,
    )
