"""Waypoint missions sampled from a timed trajectory (DESIGN §8).

A waypoint mission flies straight legs and interpolates heading and gimbal pitch along each leg.
Waypoints are chosen by a Douglas-Peucker-like split in position, heading and tilt, so that the
smooth path stays within a tolerance of every leg; a leg that enters a no-fly zone is split
further, because the straight legs are what the drone really flies. Each mission also gets the
legs from its take-off point and back home, flown level above whatever is in the way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon
from shapely.geometry.polygon import orient

from planner.errors import PlanningError, RequestError
from planner.flight.timelaw import Flight
from planner.geodesy import to_geographic, to_local
from planner.safety import Safety
from planner.scene import GeoOrigin, wrap_heading

# Most waypoints one mission file may hold, per target (None: no limit of the format).
TARGET_LIMITS: dict[str, int | None] = {"mavlink": None, "dji": 99, "litchi": 99, "preview": None}
MIN_SPACING_M = 0.6  # DJI SDK: adjacent waypoints at least 0.6 m apart
SPEED_RANGE_M_S = (1.0, 15.0)  # DJI WPML waypointSpeed range; sane for every target
WIDEN_STEPS = (1.0, 1.5, 2.0, 3.0, 5.0)  # tolerance factors tried before splitting a mission
TRANSFER_MARGIN_M = 1.0  # clearance above the no-fly zones under a take-off or return leg
_TRANSFER_SLOTS = 4  # at most two waypoints out to the first view and two back home
FENCE_VERTEX_BUDGET = 400  # fits the polygon-fence storage of common autopilot boards
FENCE_SIMPLIFY_M = 1.0  # the fence is a backstop: a metre off the zone outline is fine
_LAT_LON_DECIMALS, _ALT_DECIMALS = 8, 3  # what every exporter writes (about 1 mm)


@dataclass(frozen=True, eq=False)
class Mission:
    """One flyable waypoint mission, in the local frame and in WGS84, ready for an exporter.

    ``z`` is local (above the datum, DESIGN §2); exporters write ``alt_rel_m`` (above the take-off
    ground, ``home_ground_m`` in local z) or ``alt_amsl_m``. ``speed_m_s[k]`` is
    the speed on the leg leaving waypoint k, ``t_s`` the planned arrival time at each waypoint.
    ``shot`` marks waypoints on the filmed trajectory (the others fly out from and back to home).
    ``geofence`` holds the no-fly zones near the flight that it never flies over, as clockwise
    (lon, lat) rings without the closing vertex: MAVLink fences have no height.
    """

    name: str
    target: str
    origin: GeoOrigin
    home_xy: tuple[float, float]
    home_lat: float
    home_lon: float
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    heading_deg: np.ndarray
    tilt_deg: np.ndarray
    speed_m_s: np.ndarray
    t_s: np.ndarray
    shot: np.ndarray
    returns_home: bool
    geofence: tuple[np.ndarray, ...] = ()
    warnings: tuple[str, ...] = ()
    home_ground_m: float = 0.0  # take-off ground, local z (0 on flat ground)
    datum_amsl_m: float | None = None  # AMSL of local z = 0; None: the origin's altitude
    altitude_frame: str = "relative"  # MAVLink exports: "relative" to home, or "amsl"

    def __len__(self) -> int:
        return len(self.x)

    @property
    def alt_rel_m(self) -> np.ndarray:
        """Height above the take-off ground (on flat ground: the local z)."""
        return self.z - self.home_ground_m

    @property
    def datum_m(self) -> float:
        return self.origin.alt_m if self.datum_amsl_m is None else self.datum_amsl_m

    @property
    def alt_amsl_m(self) -> np.ndarray:
        """Height above mean sea level."""
        return self.z + self.datum_m

    @property
    def home_amsl_m(self) -> float:
        """The take-off ground above mean sea level."""
        return self.home_ground_m + self.datum_m

    @property
    def xyz(self) -> np.ndarray:
        return np.column_stack([self.x, self.y, self.z])

    @property
    def record_start(self) -> int:
        """Index of the waypoint where filming starts."""
        return int(np.flatnonzero(self.shot)[0])

    @property
    def record_stop(self) -> int:
        return int(np.flatnonzero(self.shot)[-1])


def sample_waypoints(flight: Flight, safety: Safety, origin: GeoOrigin, *, target: str = "mavlink",
                     tolerance_m: float = 1.0, angle_tolerance_deg: float = 5.0,
                     max_waypoints: int | None = None, home_xy: tuple[float, float] | None = None,
                     name: str = "flyby") -> list[Mission]:
    """Missions for ``target`` that fly ``flight``: usually one, several if it needs more waypoints.

    ``home_xy`` is the take-off point (local metres; default: the ground below the first view).
    When the waypoints do not fit the target's limit, the tolerances are widened step by step
    (up to 5x) and, if that is not enough, the flight is split at shared waypoints into missions
    flown one after the other, each from home and back; both are said in the warnings.
    """
    if target not in TARGET_LIMITS:
        raise RequestError(f'unknown mission target "{target}" (known: {", ".join(TARGET_LIMITS)})')
    limit = TARGET_LIMITS[target] if max_waypoints is None else max_waypoints
    if limit is not None and limit < _TRANSFER_SLOTS + 2:
        raise RequestError(f"a mission needs room for at least {_TRANSFER_SLOTS + 2} waypoints")
    if not (tolerance_m > 0 and angle_tolerance_deg > 0):
        raise RequestError("waypoint tolerances must be positive")
    traj = flight.trajectory
    pos, _, _ = _on_grid(origin, traj.positions_m)
    violation = safety.polyline_violation(pos)
    if violation is not None:
        raise PlanningError(f"the trajectory itself {violation.describe()}: no waypoints can "
                            "fix that")
    if np.linalg.norm(np.ptp(pos, axis=0)) < MIN_SPACING_M:
        raise PlanningError("the trajectory is too short for a waypoint mission")
    takeoff = pos[0, :2] if home_xy is None else home_xy
    home_xyz, home_lon, home_lat = _on_grid(origin, [[*takeoff, 0.0]])
    if safety.terrain is not None:
        home_xyz[0, 2] = safety.terrain.require(home_xyz[:, :2], "the take-off point")[0]
    home, home_geo = home_xyz[0], (float(home_lon[0]), float(home_lat[0]))
    path = _Path(pos, np.asarray(traj.heading_deg, float), np.asarray(traj.tilt_deg, float),
                 np.asarray(traj.t_s, float), traj.arc_length())

    warnings: list[str] = []
    factor, idx, loose = _fit(path, safety, tolerance_m, angle_tolerance_deg, limit)
    if factor is None:
        parts = _chunks(idx, limit - _TRANSFER_SLOTS)
        warnings.append(f"the flight needs {len(idx)} waypoints, more than a {target} mission "
                        f"holds ({limit}) even with {WIDEN_STEPS[-1]:g}x the tolerance: it is "
                        f"split into {len(parts)} missions, each flown from home and back")
    else:
        parts = [idx]
        if factor > 1:
            warnings.append(f"waypoint tolerance widened to {tolerance_m * factor:g} m and "
                            f"{angle_tolerance_deg * factor:g} deg to fit {limit} waypoints")
    if loose:
        warnings.append(f"{loose} stretch(es) of the path turn the camera faster than waypoints "
                        f"{MIN_SPACING_M:g} m apart can follow; the mission interpolates there")
    names = [name] if len(parts) == 1 else [f"{name}-{i + 1}of{len(parts)}"
                                            for i in range(len(parts))]
    return [_mission(nm, target, origin, home, home_geo, path, part, safety, flight,
                     tuple(warnings)) for nm, part in zip(names, parts)]


@dataclass(frozen=True)
class _Path:
    pos: np.ndarray
    heading: np.ndarray
    tilt: np.ndarray
    t: np.ndarray
    s: np.ndarray


def _fit(path: _Path, safety: Safety, tol_m: float, tol_deg: float,
         limit: int | None) -> tuple[float | None, np.ndarray, int]:
    """The smallest widening of the tolerances whose waypoints fit ``limit``, and the waypoints.

    (None, waypoints at the given tolerances, ...) when even the widest does not fit.
    """
    first = None
    for factor in WIDEN_STEPS:
        idx, loose = _split(path, safety, tol_m * factor, tol_deg * factor)
        first = first or (idx, loose)
        if limit is None or len(idx) + _TRANSFER_SLOTS <= limit:
            return factor, idx, loose
    return None, *first


def _split(path: _Path, safety: Safety, tol_m: float, tol_deg: float) -> tuple[np.ndarray, int]:
    """Indices of the waypoints, and how many short stretches could not meet the tolerances.

    Iterative Douglas-Peucker: a leg (i, j) is split at the sample that deviates most (position
    over ``tol_m``, heading and tilt from their linear interpolation over ``tol_deg``) when that
    deviation exceeds 1 or when the straight leg enters a no-fly zone. Split points keep both
    new legs at least MIN_SPACING_M long.
    """
    pos, n = path.pos, len(path.pos)
    keep, loose, stack = {0, n - 1}, 0, [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        zone = int(safety.segment_zone_index(pos[i], pos[j])[0])
        unsafe = zone >= 0 or (safety.terrain is not None
                               and bool(safety.segment_out_of_altitude(pos[i], pos[j])[0]))
        score = _deviation(path, i, j, tol_m, tol_deg)
        if not unsafe and (len(score) == 0 or score.max() <= 1.0):
            continue
        inner = pos[i + 1:j]
        room = ((np.linalg.norm(inner - pos[i], axis=1) >= MIN_SPACING_M)
                & (np.linalg.norm(pos[j] - inner, axis=1) >= MIN_SPACING_M))
        if not room.any():
            if unsafe:
                what = safety.structures[zone].label if zone >= 0 else "the terrain"
                raise PlanningError(f"the path hugs the no-fly zone of "
                                    f"{what} so closely (near "
                                    f"t = {path.t[i]:.1f} s) that no waypoints {MIN_SPACING_M:g} m "
                                    "apart keep the straight legs out of it")
            loose += 1
            continue
        k = i + 1 + int(np.argmax(np.where(room, score, -np.inf)))
        keep.add(k)
        stack += [(i, k), (k, j)]
    return np.array(sorted(keep)), loose


def _deviation(path: _Path, i: int, j: int, tol_m: float, tol_deg: float) -> np.ndarray:
    """Worst normalised deviation of samples i+1..j-1 from the straight leg i->j (M,)."""
    p0, chord = path.pos[i], path.pos[j] - path.pos[i]
    q = path.pos[i + 1:j] - p0
    length2 = float(chord @ chord)
    u = np.clip(q @ chord / length2, 0.0, 1.0) if length2 > 0 else np.zeros(len(q))
    dist = np.linalg.norm(q - u[:, None] * chord, axis=1)
    span = path.s[j] - path.s[i]
    f = (path.s[i + 1:j] - path.s[i]) / span if span > 0 else np.linspace(0, 1, j - i + 1)[1:-1]
    turn = wrap_heading(path.heading[j] - path.heading[i])
    d_heading = np.abs(wrap_heading(path.heading[i + 1:j] - (path.heading[i] + f * turn)))
    d_tilt = np.abs(path.tilt[i + 1:j] - (path.tilt[i] + f * (path.tilt[j] - path.tilt[i])))
    return np.maximum.reduce([dist / tol_m, d_heading / tol_deg, d_tilt / tol_deg])


def _chunks(idx: np.ndarray, size: int) -> list[np.ndarray]:
    """Split waypoint indices into near-equal runs of at most ``size`` sharing their ends."""
    count = math.ceil((len(idx) - 1) / (size - 1))
    bounds = np.linspace(0, len(idx) - 1, count + 1).round().astype(int)
    return [idx[a:b + 1] for a, b in zip(bounds[:-1], bounds[1:])]


def _mission(name: str, target: str, origin: GeoOrigin, home: np.ndarray,
             home_geo: tuple[float, float], path: _Path, idx: np.ndarray, safety: Safety,
             flight: Flight, warnings: tuple[str, ...]) -> Mission:
    """One mission over path samples ``idx``, with the legs from home and back."""
    first, last = path.pos[idx[0]], path.pos[idx[-1]]
    out, blocker = _transfer(safety, home, first)
    if out is None:
        raise PlanningError(f"no straight way from the take-off point to the first view: "
                            f"{blocker}; choose another take-off point")
    back, blocker = _transfer(safety, home, last)
    notes, returns = list(warnings), back is not None
    if back is None:
        notes.append(f"{name}: no straight way home below the ceiling ({blocker}): the mission "
                     "ends hovering at its last view; fly home by hand")
        back = np.empty((0, 3))
    back = back[::-1]
    xyz = np.vstack([out, path.pos[idx], back])
    xyz, lon, lat = _on_grid(origin, xyz)
    fence, left_out = _geofence(safety, origin, home[:2], xyz)
    if left_out and target == "mavlink":  # only a .plan carries the fence
        notes.append(f"{name}: the geofence holds the {len(fence)} no-fly zones nearest the "
                     f"flight; {left_out} more are left out to fit autopilot fence storage")
    n_out, n_back = len(out), len(back)
    shot = np.r_[np.zeros(n_out, bool), np.ones(len(idx), bool), np.zeros(n_back, bool)]

    def hold(values: np.ndarray) -> np.ndarray:
        """Per-sample values at the waypoints; the camera is set up and kept on the way."""
        return np.r_[np.full(n_out, values[idx[0]]), values[idx], np.full(n_back, values[idx[-1]])]

    legs = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    transfer_speed = flight.limits.transition_speed_m_s
    leg_time = legs / transfer_speed
    shot_legs = slice(n_out, n_out + len(idx) - 1)
    leg_time[shot_legs] = np.diff(path.t[idx])
    speed = np.clip(legs / leg_time, *SPEED_RANGE_M_S)
    t = np.concatenate([[0.0], np.cumsum(leg_time)])
    datum = None if safety.terrain is None else safety.terrain.datum_amsl_m
    return Mission(name=name, target=target, origin=origin, home_ground_m=float(home[2]),
                   datum_amsl_m=datum, home_xy=(float(home[0]), float(home[1])),
                   home_lat=home_geo[1], home_lon=home_geo[0],
                   x=xyz[:, 0], y=xyz[:, 1], z=xyz[:, 2], lat=lat, lon=lon,
                   heading_deg=wrap_heading(hold(path.heading)), tilt_deg=hold(path.tilt),
                   speed_m_s=np.r_[speed, speed[-1]], t_s=t, shot=shot,
                   returns_home=returns,
                   geofence=fence, warnings=tuple(notes))


def _transfer(safety: Safety, home: np.ndarray, view: np.ndarray) -> tuple[np.ndarray | None, str]:
    """Waypoints between home and ``view`` (excluded): climb at home, fly level, descend.

    The level leg flies above every no-fly zone under it (vertical lines outside a zone, or
    above its top, stay clear of it). Returns (None, reason) when that is above the ceiling or
    the climb or descent itself is blocked.
    """
    ground = shapely.Point(home[:2]) if _above(view, home) else LineString([home[:2], view[:2]])
    under = safety.tree.query(ground, predicate="intersects")
    top = float(safety.tops[under].max()) + TRANSFER_MARGIN_M if len(under) else -np.inf
    level = max(float(view[2]), safety.floor_m, top)
    if safety.terrain is None and level > safety.ceiling_m:
        tall = under[safety.tops[under] + TRANSFER_MARGIN_M > safety.ceiling_m]
        names = ", ".join(sorted({safety.structures[i].label for i in tall}))
        return None, f"it would have to fly over {names}, whose no-fly zones reach above the {safety.ceiling_m:g} m ceiling"
    if safety.terrain is not None:
        low, high = _slab_along(safety, home[:2], view[:2])
        level = max(level, low + TRANSFER_MARGIN_M)
        if level > high:
            return None, (f"it would have to fly higher than the {safety.ceiling_m:g} m ceiling "
                          "above the ground under it")
    legs = np.array([home, [*home[:2], level], [*view[:2], level], view])
    hit = safety.segment_zone_index(legs[:-1], legs[1:])
    if (hit >= 0).any():
        return None, f"it crosses the no-fly zone of {safety.structures[hit[hit >= 0][0]].label}"
    if safety.terrain is not None and safety.segment_out_of_altitude(legs[1:-1], legs[2:]).any():
        return None, "it comes too close to the terrain or above the ceiling over it"
    kept = [view]
    for p in legs[2:0:-1]:
        if np.linalg.norm(p - kept[-1]) >= MIN_SPACING_M:
            kept.append(p)
    return np.array(kept[:0:-1]).reshape(-1, 3), ""


def _above(p: np.ndarray, home: np.ndarray) -> bool:
    return bool(np.linalg.norm(p[:2] - home[:2]) < MIN_SPACING_M)


def _slab_along(safety: Safety, a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Highest terrain floor and lowest terrain ceiling (local z) along the ground line a-b."""
    low, high = safety.limits.along(np.r_[a, 0.0], np.r_[b, 0.0])
    return float(low.max()), float(high.min())


def _geofence(safety: Safety, origin: GeoOrigin, home: np.ndarray,
              xyz: np.ndarray) -> tuple[tuple[np.ndarray, ...], int]:
    """Clockwise lon/lat rings of the zones near the flight that it never flies over.

    Nearest zones first, simplified, until the vertex budget is spent; also returns how many
    zones near the flight were left out for the budget.
    """
    track = LineString(np.vstack([home, xyz[:, :2], home]))
    near = safety.tree.query(track, predicate="dwithin", distance=safety.radius_m)
    parts = shapely.get_parts(shapely.simplify(np.array(safety.zones)[near], FENCE_SIMPLIFY_M))
    polys = [p for p in parts
             if isinstance(p, Polygon) and not p.is_empty and not track.intersects(p)]
    polys.sort(key=track.distance)
    rings, budget = [], FENCE_VERTEX_BUDGET
    for n, poly in enumerate(polys):
        x, y = np.asarray(orient(poly, sign=-1.0).exterior.coords)[:-1].T
        budget -= len(x)
        if budget < 0:
            return tuple(rings), len(polys) - n
        lon, lat = to_geographic(origin, x, y)
        rings.append(np.column_stack([lon, lat]).round(_LAT_LON_DECIMALS))
    return tuple(rings), 0


def _on_grid(origin: GeoOrigin, xyz) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local points snapped to what the exporters write: (xyz, lon, lat).

    Latitude and longitude are rounded to 8 decimals and height to mm, and x, y recomputed from
    the rounded values, so the safety checks here see exactly what the export gate reads back.
    """
    xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
    lon, lat = to_geographic(origin, xyz[:, 0], xyz[:, 1])
    lon, lat = np.round(lon, _LAT_LON_DECIMALS), np.round(lat, _LAT_LON_DECIMALS)
    x, y = to_local(origin, lon, lat)
    return np.column_stack([x, y, np.round(xyz[:, 2], _ALT_DECIMALS)]), lon, lat
