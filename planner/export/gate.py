"""The last safety check before a mission file exists (DESIGN §4, §8).

Every exporter has a reader for its own output. What that reader gets back from the bytes just
produced (take-off point, waypoints, whether the drone returns home) is converted back to the
local frame and checked with :class:`Safety`: each waypoint against floor, ceiling and the
no-fly zones, each straight leg between consecutive waypoints, the climb at home to the first
waypoint's height and the descent at home after the return. Over a terrain model the heights
are read in the file's own frame (above home, or AMSL), each waypoint and each leg is checked
against the terrain too, and the take-off point's ground comes from the model. A failure names
the leg and the structure; the file is then never written.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.errors import FlybyError
from planner.geodesy import to_local
from planner.safety import Safety
from planner.scene import GeoOrigin


class UnsafeMissionError(FlybyError):
    """A mission file would send the drone somewhere unsafe, or could not be read back."""


@dataclass(frozen=True)
class FlownPath:
    """What a drone flies according to a mission file.

    It takes off at ``home`` (lon, lat), climbs there to ``takeoff_alt_m`` (default: the first
    waypoint's height), flies the straight legs through ``points`` ((N, 3): lon, lat, metres above
    the take-off ground, or above mean sea level when ``frame`` is "amsl") and, when
    ``returns_home``, flies level back above home and descends.
    """

    home: tuple[float, float]
    points: np.ndarray
    returns_home: bool
    takeoff_alt_m: float | None = None
    frame: str = "relative"


def number(text: str | float | None, what: str) -> float:
    """A finite number read from a mission file, or UnsafeMissionError naming the field."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise UnsafeMissionError(f"{what} is not a number: {text!r}") from None
    if not np.isfinite(value):
        raise UnsafeMissionError(f"{what} is {value}: a drone cannot fly NaN or infinity")
    return value


def check_flown_path(path: FlownPath, safety: Safety, origin: GeoOrigin, label: str) -> None:
    """Raise UnsafeMissionError unless ``path`` stays in the flyable space all the way."""
    if len(path.points) == 0:
        raise UnsafeMissionError(f"{label}: the file holds no waypoints")
    climb = path.points[0, 2] if path.takeoff_alt_m is None else path.takeoff_alt_m
    if not np.isfinite(np.r_[np.ravel(path.points), path.home, climb]).all():
        raise UnsafeMissionError(f"{label}: the file holds NaN or infinite coordinates")
    x, y = to_local(origin, path.points[:, 0], path.points[:, 1])
    hx, hy = (float(v) for v in to_local(origin, *path.home))
    ground = _home_ground(safety, hx, hy, label)
    if path.frame == "amsl":  # AMSL to local z: above the datum (the origin's ground if flat)
        shift = -(origin.alt_m if safety.terrain is None else safety.terrain.datum_amsl_m)
    elif path.frame == "relative":
        shift = ground
    else:
        raise UnsafeMissionError(f"{label}: unknown altitude frame {path.frame!r}")
    pts = np.column_stack([x, y, path.points[:, 2] + shift])
    climb = climb + shift
    n = len(pts)

    def where(i: int) -> str:
        return f"waypoint {i + 1} (of {n})"

    alt = safety.out_of_altitude(pts)
    if alt.any():
        i = int(np.argmax(alt))
        limit = safety.altitude_problem(pts[i])
        raise UnsafeMissionError(f"{label}: {where(i)} is at {pts[i, 2] - ground:.1f} m, {limit}")
    inside = safety.zone_index(pts)
    if (inside >= 0).any():
        i = int(np.argmax(inside >= 0))
        raise UnsafeMissionError(f"{label}: {where(i)} is inside the no-fly zone of "
                                 f"{safety.structures[inside[i]].label}")
    legs = safety.segment_zone_index(pts[:-1], pts[1:])
    if (legs >= 0).any():
        i = int(np.argmax(legs >= 0))
        raise UnsafeMissionError(f"{label}: the straight leg from waypoint {i + 1} to {i + 2} "
                                 f"(of {n}) crosses the no-fly zone of "
                                 f"{safety.structures[legs[i]].label}")
    low = safety.segment_out_of_altitude(pts[:-1], pts[1:])
    if low.any():
        i = int(np.argmax(low))
        raise UnsafeMissionError(f"{label}: the straight leg from waypoint {i + 1} to {i + 2} "
                                 f"(of {n}) comes too close to the terrain or above the ceiling "
                                 "over it")
    if safety.out_of_altitude(np.array([hx, hy, climb]))[0]:
        why = (f"outside the flight altitudes [{safety.floor_m:g}, {safety.ceiling_m:g}] m"
               if safety.terrain is None else safety.altitude_problem(np.array([hx, hy, climb])))
        raise UnsafeMissionError(f"{label}: the take-off climbs to {climb - ground:.1f} m, {why}")
    ends = [("the take-off climb to the first waypoint", [hx, hy, ground], [hx, hy, climb], pts[0])]
    if path.returns_home:
        ends.append(("the return home", pts[-1], [hx, hy, pts[-1, 2]], [hx, hy, ground]))
    for k, (what, a, b, c) in enumerate(ends):
        seg = np.array([a, b, c], dtype=float)
        hit = safety.segment_zone_index(seg[:-1], seg[1:])
        if (hit >= 0).any():
            raise UnsafeMissionError(f"{label}: {what} crosses the no-fly zone of "
                                     f"{safety.structures[hit[hit >= 0][0]].label}")
        level = seg[1:] if k == 0 else seg[:2]  # the climb or descent at home itself is exempt
        if safety.segment_out_of_altitude(level[:1], level[1:])[0]:
            raise UnsafeMissionError(f"{label}: {what} comes too close to the terrain or above "
                                     "the ceiling over it")


def _home_ground(safety: Safety, hx: float, hy: float, label: str) -> float:
    """The take-off point's ground (local z): 0 on flat ground, from the model over terrain."""
    if safety.terrain is None:
        return 0.0
    z = float(safety.terrain.ground(np.array([[hx, hy]]))[0])
    if not np.isfinite(z):
        raise UnsafeMissionError(f"{label}: the take-off point lies where the elevation model "
                                 f"{safety.terrain.label} has no data")
    return z
