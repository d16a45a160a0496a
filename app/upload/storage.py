"""What an autopilot keeps of each item, and the read-back comparison at that precision.

ArduPilot does not store MISSION_ITEM_INT as sent. AP_Mission::mavlink_int_to_mission_cmd packs
each command into a 15-byte Mission_Command (AP_Mission::write_cmd_to_storage: id, a 16-bit
``p1`` and 12 bytes of content, 10 for ids above 255) and mission_cmd_to_mavlink_int unpacks it
for a download, with frame 0 and zeros for everything not kept. Read from ArduPilot's source
(libraries/AP_Mission/AP_Mission.{h,cpp}, GCS_MAVLink/MissionItemProtocol_Fence.cpp and
MissionItemProtocol_Rally.cpp, AC_Fence/AC_PolyFence_loader.cpp), for every command we send:

- NAV_WAYPOINT, NAV_TAKEOFF: ``p1`` = param1 (uint16); a Location: lat/lon int32 as sent, alt in
  int32 centimetres (``packet.z * 100.0f``, cut toward zero) and a relative-altitude flag (frame);
  param2..4 are not kept (the waypoint's yaw comes back 0). NAV_RETURN_TO_LAUNCH keeps nothing.
- CONDITION_YAW: float angle, float rate, int8 direction, uint8 relative (Yaw_Command).
- DO_CHANGE_SPEED: uint8 speed type, float speed, float throttle (Change_Speed_Command).
- DO_GIMBAL_MANAGER_PITCHYAW: int8 pitch, int16 yaw, int8 pitch and yaw rates (degrees, cut
  toward zero), uint8 flags from x, uint8 gimbal id from z (gimbal_manager_pitchyaw_Command).
- VIDEO_START_CAPTURE / VIDEO_STOP_CAPTURE: uint8 stream id from param1, nothing else.
- Fence vertices (NAV_FENCE_POLYGON_VERTEX_INCLUSION/EXCLUSION): uint8 vertex count, lat/lon
  int32; circles: float radius, lat/lon int32; read back with frame 0 and z 0.
- Rally points: lat/lon int32 and an int16 altitude in metres (RallyLocation).

PX4 keeps the params as floats and positions as integers or doubles, so any other autopilot is
compared at float32 precision. Only what the vehicle keeps is compared, at the precision it keeps
it (or as the float it was sent as): a lost, moved or changed item is still a mismatch.
"""

from __future__ import annotations

import math
from difflib import SequenceMatcher

import numpy as np

from app.upload.link import GLOBAL_FRAMES, Wire, command_name

FIELDS = ("param 1", "param 2", "param 3", "param 4", "x", "y", "z")
POSITION_FIELDS = {4: "latitude", 5: "longitude", 6: "altitude"}
_POS = {4: "int", 5: "int", 6: "cm"}
# command -> {field index (p1..p4, x, y, z): how ArduPilot keeps it}
ARDUPILOT_KEPT: dict[int, dict[int, str]] = {
    16: {0: "u16", **_POS},  # NAV_WAYPOINT (copter): hold time, location
    22: {0: "u16", **_POS},  # NAV_TAKEOFF: minimum pitch, location
    20: {},  # NAV_RETURN_TO_LAUNCH
    115: {0: "f32", 1: "f32", 2: "i8", 3: "u8"},  # CONDITION_YAW
    178: {0: "u8", 1: "f32", 2: "f32"},  # DO_CHANGE_SPEED
    1000: {0: "i8", 1: "i16", 2: "i8", 3: "i8", 4: "u8", 6: "u8"},  # DO_GIMBAL_MANAGER_PITCHYAW
    2500: {0: "u8"}, 2501: {0: "u8"},  # VIDEO_START_CAPTURE, VIDEO_STOP_CAPTURE
    5001: {0: "u8", 4: "int", 5: "int"}, 5002: {0: "u8", 4: "int", 5: "int"},  # fence vertices
    5003: {0: "f32", 4: "int", 5: "int"}, 5004: {0: "f32", 4: "int", 5: "int"},  # fence circles
    5100: {4: "int", 5: "int", 6: "i16"},  # NAV_RALLY_POINT
}
FULL = {0: "f32", 1: "f32", 2: "f32", 3: "f32", 4: "int", 5: "int", 6: "f32"}
TOLERANCE = {"f32": 1e-6, "cm": 1e-4}  # relative for floats; cm: float32 of a centimetre count
_SAME_FRAME = {5: 0, 6: 3, 11: 10}  # the _INT frames mean the same as the plain ones


def kept(value: float, how: str) -> float:
    """The value an autopilot hands back after storing ``value`` as ``how``."""
    if how == "f32":
        return float(np.float32(value))
    if how == "cm":
        return math.trunc(float(np.float32(value) * np.float32(100.0))) / 100.0
    if how == "int":
        return float(value)
    return float(math.trunc(value))  # C's float-to-integer conversion cuts toward zero


def differences(what: str, sent: list[Wire], stored: list[Wire], ardupilot: bool,
                skip: int = 0) -> list[str]:
    """Mismatch lines for ``stored`` against ``sent``, leaving out the first ``skip`` items.

    Items are lined up by command and position first, so a lost or extra item is named as such
    and does not make every later item look changed.
    """
    out = []
    if len(stored) != len(sent):
        out.append(f"the vehicle holds {len(stored)} {what}s, {len(sent)} were sent")
    a_items, b_items = sent[skip:], stored[skip:]

    def key(w: Wire) -> tuple:
        return w.command, w.x, w.y

    matcher = SequenceMatcher(None, [key(w) for w in a_items], [key(w) for w in b_items],
                              autojunk=False)
    for tag, a0, a1, b0, b1 in matcher.get_opcodes():
        pairs = min(a1 - a0, b1 - b0) if tag in ("equal", "replace") else 0
        for i in range(pairs):
            line = difference(f"{what} {a0 + i + skip}", a_items[a0 + i], b_items[b0 + i],
                              ardupilot)
            if line:
                out.append(line)
        out += [f"{what} {i + skip} ({command_name(a_items[i].command)}) is missing on the "
                "vehicle" for i in range(a0 + pairs, a1)]
        out += [f"the vehicle holds an extra {what} {j + skip} "
                f"({command_name(b_items[j].command)})" for j in range(b0 + pairs, b1)]
    return out


def difference(label: str, sent: Wire, stored: Wire, ardupilot: bool) -> str | None:
    """What differs between one sent and one stored item, on what the vehicle keeps."""
    name = command_name(sent.command)
    if sent.command != stored.command:
        return f"{label}: sent {name}, the vehicle holds {command_name(stored.command)}"
    fields = ARDUPILOT_KEPT.get(sent.command, FULL) if ardupilot else FULL
    positional = sent.frame in GLOBAL_FRAMES
    problems = []
    if positional and _frame(sent.frame) != _frame(stored.frame):
        problems.append(f"altitude frame sent {sent.frame}, the vehicle holds {stored.frame}")
    for index, how in fields.items():
        value, got = sent.values[index], float(stored.values[index])
        full = how != "int" and _close(got, kept(value, "f32"), "f32")
        if not (full or _close(got, kept(value, how), how)):
            field = POSITION_FIELDS.get(index, FIELDS[index]) if positional else FIELDS[index]
            scale = 1e-7 if positional and index in (4, 5) else 1.0
            problems.append(f"{field} sent {sent.values[index] * scale:.7g}, the vehicle holds "
                            f"{got * scale:.7g}")
    return f"{label} ({name}): " + "; ".join(problems) if problems else None


def _close(got: float, want: float, how: str) -> bool:
    """Equal up to the rounding of the storage type (a vehicle may also keep full floats)."""
    tol = TOLERANCE.get(how, 0.0) * (max(1.0, abs(want)) if how == "f32" else 1.0)
    return abs(got - want) <= tol


def _frame(frame: int) -> int:
    return _SAME_FRAME.get(frame, frame)
