"""MAVLink mission items of a Mission, shared by the .plan and .waypoints formats and the uploader.

Written for what ArduCopter 4.6 accepts (reference/mission_formats.md, appendix): no NaN in any
parameter, DO_GIMBAL_MANAGER_PITCHYAW always with pitch and yaw. A DO/CONDITION item runs when
the waypoint before it is reached, so the items before waypoint k set up the leg k-1 -> k: its
speed, the gimbal pitch for k, and a CONDITION_YAW (ArduCopter ignores the waypoint's own yaw)
turning to k's heading at the rate that gets there on time. CONDITION_YAW goes last because it
holds later items until the turn is done. Video starts on reaching the first filmed waypoint and
stops on reaching the last.

Gimbal pitch goes out in whole degrees: ArduPilot keeps DO_GIMBAL_MANAGER_PITCHYAW angles as
int8/int16 degrees (AP_Mission's gimbal_manager_pitchyaw_Command), so a fraction would be cut off
toward the horizon on the vehicle and the mission read back would differ from the file. Rounding
moves the camera by at most 0.5 deg, a tenth of the waypoint sampler's default angle tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.export.gate import FlownPath, UnsafeMissionError, number
from planner.flight.waypoints import Mission

FRAME_GLOBAL, FRAME_MISSION, FRAME_RELATIVE = 0, 2, 3  # MAV_FRAME: AMSL, no position, above home
NAV_WAYPOINT, NAV_RTL, NAV_TAKEOFF = 16, 20, 22
CONDITION_YAW, DO_CHANGE_SPEED = 115, 178
DO_GIMBAL_MANAGER_PITCHYAW, VIDEO_START_CAPTURE, VIDEO_STOP_CAPTURE = 1000, 2500, 2501
NAV_LAST = 95  # MAV_CMD ids up to this are navigation commands (ArduPilot's is_nav_cmd)
GIMBAL_EARTH_LEVEL = 4 | 8  # GIMBAL_MANAGER_FLAGS_ROLL_LOCK | PITCH_LOCK; yaw follows the vehicle
SPEED_TYPE_GROUND = 1
FIRST_TURN_RATE_DEG_S = 20.0  # turning to the first heading right after take-off
SPEED_STEP_M_S = 0.05  # smaller speed changes are not worth an item


@dataclass(frozen=True)
class Item:
    """One mission item: command, frame and params p1..p7 (p5..p7 = lat, lon, alt for positions)."""

    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]

    @property
    def is_nav(self) -> bool:
        return self.command <= NAV_LAST


def home_item(m: Mission) -> Item:
    """The planned home: the take-off point at its ground altitude (AMSL)."""
    return Item(NAV_WAYPOINT, FRAME_GLOBAL, (0, 0, 0, 0, m.home_lat, m.home_lon, m.home_amsl_m))


def mission_items(m: Mission) -> list[Item]:
    """Every item after home: take-off, the legs and their waypoints, then the return.

    Heights are above home (frame 3) or, with ``m.altitude_frame == "amsl"``, AMSL (frame 0).
    """
    amsl = m.altitude_frame == "amsl"
    frame, alt = (FRAME_GLOBAL, m.alt_amsl_m) if amsl else (FRAME_RELATIVE, m.alt_rel_m)
    items = [Item(NAV_TAKEOFF, frame,
                  (0, 0, 0, float(m.heading_deg[0]), m.home_lat, m.home_lon, float(alt[0])))]
    speed = None
    for k in range(len(m)):
        prev = k - 1 if k else None
        if prev is not None and prev == m.record_start:
            items.append(_do(VIDEO_START_CAPTURE))
        if prev is not None and prev == m.record_stop:
            items.append(_do(VIDEO_STOP_CAPTURE))
        leg_speed = float(m.speed_m_s[k - 1 if k else 0])
        if speed is None or abs(leg_speed - speed) > SPEED_STEP_M_S:
            items.append(_do(DO_CHANGE_SPEED, SPEED_TYPE_GROUND, leg_speed, -1))
            speed = leg_speed
        items.append(_do(DO_GIMBAL_MANAGER_PITCHYAW, float(round(m.tilt_deg[k])), 0, 0, 0,
                         GIMBAL_EARTH_LEVEL))
        items.append(_do(CONDITION_YAW, float(m.heading_deg[k]) % 360.0, _turn_rate(m, k), 0, 0))
        items.append(Item(NAV_WAYPOINT, frame,
                          (0, 0, 0, float(m.heading_deg[k]), float(m.lat[k]), float(m.lon[k]),
                           float(alt[k]))))
    if m.record_stop == len(m) - 1:
        items.append(_do(VIDEO_STOP_CAPTURE))
    if m.returns_home:
        items.append(Item(NAV_RTL, FRAME_MISSION, (0, 0, 0, 0, 0, 0, 0)))
    return items


def _do(command: int, *params: float) -> Item:
    """A DO/CONDITION item: unused params are 0, never NaN (ArduCopter rejects NaN there)."""
    padded = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
    return Item(command, FRAME_MISSION, padded)


def _turn_rate(m: Mission, k: int) -> float:
    """Yaw rate (deg/s) that turns from waypoint k-1's heading to k's over the leg's time."""
    if k == 0:
        return FIRST_TURN_RATE_DEG_S
    turn = abs((m.heading_deg[k] - m.heading_deg[k - 1] + 180.0) % 360.0 - 180.0)
    return float(max(turn / max(m.t_s[k] - m.t_s[k - 1], 1e-3), 1.0))


def flown_path(home_lat: float, home_lon: float, items: list[Item]) -> FlownPath:
    """Read back what a vehicle flies from mission items (home not included in ``items``)."""
    points, returns, takeoff, frames = [], False, None, set()
    for i, it in enumerate(items):
        for p, value in enumerate(it.params):
            number(value, f"param {p + 1} of item {i + 1}")  # ArduCopter rejects NaN params
        if not it.is_nav:
            continue
        if returns:
            raise UnsafeMissionError(f"item {i + 1} comes after the return to launch")
        if it.command == NAV_RTL:
            returns = True
        elif it.command in (NAV_TAKEOFF, NAV_WAYPOINT):
            if it.frame not in (FRAME_RELATIVE, FRAME_GLOBAL):
                raise UnsafeMissionError(f"item {i + 1} has altitude frame {it.frame}, neither "
                                         "relative to home nor AMSL")
            frames.add(it.frame)
            if len(frames) > 1:
                raise UnsafeMissionError(f"item {i + 1} mixes altitude frames (relative to home "
                                         "and AMSL)")
            if it.command == NAV_TAKEOFF:  # a copter takes off where it stands
                if takeoff is not None or points:
                    raise UnsafeMissionError(f"item {i + 1} is a take-off in mid-mission")
                takeoff = it.params[6]
            else:
                points.append((it.params[5], it.params[4], it.params[6]))
        else:
            raise UnsafeMissionError(f"item {i + 1} is navigation command {it.command}, which "
                                     "this check does not know how to follow")
    frame = "amsl" if frames == {FRAME_GLOBAL} else "relative"
    return FlownPath((home_lon, home_lat), np.array(points, dtype=float).reshape(-1, 3), returns,
                     takeoff, frame)
