"""From a planned trajectory to mission files: time law, waypoints per target, gated exports.

The CLI and the studio both call :func:`mission_files`, so a download and a file written by
``flyby plan`` are the same bytes, through the same safety gate.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from planner.errors import RequestError
from planner.export import FORMAT_TARGET, FORMATS, export_mission
from planner.flight.timelaw import Flight, compute_flight
from planner.flight.trajectory import Trajectory
from planner.flight.waypoints import Mission, sample_waypoints
from planner.safety import Safety
from planner.scene import Scene

ALL_FORMATS = tuple(FORMATS)
ALTITUDE_FRAMES = ("relative", "amsl")  # for the MAVLink formats (.plan, .waypoints)


@dataclass(frozen=True)
class MissionFiles:
    """Exported file contents by file name, with the missions behind them and any warnings."""

    files: dict[str, bytes]
    missions: dict[str, list[Mission]]  # by waypoint target
    warnings: tuple[str, ...]


def fly(scene: Scene, trajectory: Trajectory) -> Flight:
    """The trajectory with the scene's time law."""
    return compute_flight(trajectory, scene.settings)


def mission_files(flight: Flight, safety: Safety, scene: Scene, formats: tuple[str, ...] = ALL_FORMATS,
                  *, name: str = "mission", altitude_frame: str = "relative") -> MissionFiles:
    """Every requested format's file(s); waypoints are sampled once per target.

    ``altitude_frame`` sets the MAVLink formats' heights: "relative" to home (the take-off
    point's ground) or "amsl". Raises (and exports nothing) when any file fails the gate.
    """
    if altitude_frame not in ALTITUDE_FRAMES:
        raise RequestError(f'unknown altitude frame "{altitude_frame}" (known: '
                           f'{", ".join(ALTITUDE_FRAMES)})')
    missions: dict[str, list[Mission]] = {}
    files: dict[str, bytes] = {}
    warnings: list[str] = list(flight.warnings)
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise RequestError(f'unknown mission format "{unknown[0]}" (known: {", ".join(FORMATS)})')
    for fmt in formats:
        target = FORMAT_TARGET[fmt]
        if target not in missions:
            missions[target] = sample_waypoints(flight, safety, scene.origin, target=target, name=name)
            if target == "mavlink":
                missions[target] = [dataclasses.replace(m, altitude_frame=altitude_frame)
                                    for m in missions[target]]
            warnings += [w for m in missions[target][:1] for w in m.warnings if w not in warnings]
        for m in missions[target]:
            files[m.name + FORMATS[fmt].SUFFIX] = export_mission(m, fmt, safety)
    return MissionFiles(files, missions, tuple(warnings))
