"""Upload a .plan to a vehicle with the MAVLink mission protocol and read it back to compare.

Protocol (mavlink.io mission microservice): MISSION_COUNT, then answer each MISSION_REQUEST_INT
(or legacy MISSION_REQUEST) with a MISSION_ITEM_INT until the vehicle's MISSION_ACK; a
non-accepted ACK names the item the vehicle refused. Reading back is MISSION_REQUEST_LIST,
MISSION_COUNT, one MISSION_REQUEST_INT per item, and a final ACK. For ArduPilot the planned
home goes in as item 0, as QGroundControl does; the vehicle keeps its own home there.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from planner.errors import FlybyError
from planner.export import qgc_plan
from planner.export.mavlink_items import FRAME_GLOBAL, NAV_WAYPOINT, Item

MAV = mavutil.mavlink
GLOBAL_FRAMES = {0, 3, 10}  # lat/lon in x/y as degrees * 1e7
REQUEST_RETRIES = 3


class UploadError(FlybyError):
    """The vehicle could not be reached, stopped answering or refused the mission."""


@dataclass(frozen=True)
class UploadReport:
    sent: int  # items uploaded (home included)
    stored: int  # items the vehicle holds when read back
    mismatches: tuple[str, ...]  # items the vehicle stored differently from what was sent


def upload_plan(plan: Path, connect: str, *, timeout_s: float = 5.0) -> UploadReport:
    """Upload the mission items of ``plan`` to the vehicle at ``connect`` (e.g. tcp:HOST:PORT)."""
    try:
        data = Path(plan).read_bytes()
    except OSError as exc:
        raise UploadError(f"cannot read {plan}: {exc.strerror}") from exc
    (lat, lon, alt), firmware, items = qgc_plan.read_items(data)
    ardupilot = firmware == qgc_plan.FIRMWARE_ARDUPILOT
    if ardupilot:
        items = [Item(NAV_WAYPOINT, FRAME_GLOBAL, (0, 0, 0, 0, lat, lon, alt)), *items]
    conn = _connect(connect, timeout_s)
    try:
        beat = _expect(conn, None, ["HEARTBEAT"], timeout_s,
                       condition=lambda m: m.autopilot != MAV.MAV_AUTOPILOT_INVALID)
        if beat is None:
            raise UploadError(f"no MAVLink heartbeat from {connect} within {timeout_s:g} s")
        target = (beat.get_srcSystem(), beat.get_srcComponent())
        _send(conn, target, items, timeout_s)
        stored = _receive(conn, target, timeout_s)
    finally:
        conn.close()
    skip_home = 1 if ardupilot else 0
    mismatches = [f"the vehicle holds {len(stored)} items, {len(items)} were sent"] \
        if len(stored) != len(items) else []
    mismatches += [m for seq in range(skip_home, min(len(items), len(stored)))
                   if (m := _difference(seq, items[seq], stored[seq]))]
    return UploadReport(len(items), len(stored), tuple(mismatches))


def _connect(connect: str, timeout_s: float) -> mavutil.mavfile:
    """Open the link; a TCP connect gets the same timeout instead of the OS's minutes."""
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(timeout_s)
    try:
        return mavutil.mavlink_connection(connect, source_system=255, source_component=190,
                                          retries=0)
    except ConnectionRefusedError:
        raise UploadError(f"cannot connect to {connect}: connection refused (is the vehicle or "
                          "simulator running and listening there?)") from None
    except (socket.timeout, TimeoutError):
        raise UploadError(f"cannot connect to {connect}: no answer within {timeout_s:g} s") \
            from None
    except (OSError, ValueError) as exc:
        raise UploadError(f"cannot connect to {connect}: {exc}") from None
    finally:
        socket.setdefaulttimeout(previous)


def _send(conn: mavutil.mavfile, target: tuple[int, int], items: list[Item],
          timeout_s: float) -> None:
    conn.mav.mission_count_send(*target, len(items))
    last = None
    while True:
        msg = _expect(conn, target, ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                      timeout_s)
        if msg is None:
            where = "to the mission count" if last is None else f"after item {last}"
            raise UploadError(f"the vehicle stopped answering {where} (timeout {timeout_s:g} s)")
        if msg.get_type() == "MISSION_ACK":
            if msg.type != MAV.MAV_MISSION_ACCEPTED:
                where = "" if last is None else f" at item {last} ({_name(items[last])})"
                raise UploadError(f"the vehicle rejected the mission: {_result(msg.type)}{where}")
            if last != len(items) - 1:
                raise UploadError("the vehicle accepted the mission before receiving all "
                                  f"{len(items)} items")
            return
        if not 0 <= msg.seq < len(items):
            raise UploadError(f"the vehicle asked for item {msg.seq} of {len(items)}")
        conn.mav.send(_item_message(conn, target, msg.seq, items[msg.seq]))
        last = msg.seq


def _receive(conn: mavutil.mavfile, target: tuple[int, int], timeout_s: float) -> list[Item]:
    conn.mav.mission_request_list_send(*target)
    count = _expect(conn, target, ["MISSION_COUNT"], timeout_s)
    if count is None:
        raise UploadError("the vehicle did not answer the request to read the mission back")
    stored = []
    for seq in range(count.count):
        for _ in range(REQUEST_RETRIES):
            conn.mav.mission_request_int_send(*target, seq)
            msg = _expect(conn, target, ["MISSION_ITEM_INT"], timeout_s,
                          condition=lambda m, s=seq: m.seq == s)
            if msg is not None:
                break
        else:
            raise UploadError(f"the vehicle did not send back item {seq}")
        global_frame = msg.frame in GLOBAL_FRAMES
        scale = 1e-7 if global_frame else 1.0
        stored.append(Item(msg.command, msg.frame, (msg.param1, msg.param2, msg.param3, msg.param4,
                                                    msg.x * scale, msg.y * scale, msg.z)))
    conn.mav.mission_ack_send(*target, MAV.MAV_MISSION_ACCEPTED)
    return stored


def _expect(conn: mavutil.mavfile, target: tuple[int, int] | None, types: list[str],
            timeout_s: float, condition: Callable[[Any], bool] | None = None) -> Any | None:
    """The next message of ``types`` from ``target`` (any system if None), or None on timeout."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = conn.recv_match(type=types, blocking=True, timeout=left)
        if (msg is not None and (target is None or msg.get_srcSystem() == target[0])
                and (condition is None or condition(msg))):
            return msg
    return None


def _item_message(conn: mavutil.mavfile, target: tuple[int, int], seq: int, it: Item) -> Any:
    p = it.params
    if it.frame in GLOBAL_FRAMES:
        x, y = round(p[4] * 1e7), round(p[5] * 1e7)
    else:  # MAV_FRAME_MISSION: x and y carry the raw params (e.g. gimbal flags)
        x, y = round(p[4]), round(p[5])
    return conn.mav.mission_item_int_encode(*target, seq, it.frame, it.command, 0, 1,
                                            p[0], p[1], p[2], p[3], x, y, p[6])


def _difference(seq: int, sent: Item, stored: Item) -> str | None:
    """What differs between a sent and a stored item, on the fields every autopilot keeps.

    Command always; position for items with one (ArduPilot does not store a waypoint's yaw);
    the first two params otherwise.
    """
    if sent.command != stored.command:
        return f"item {seq}: sent {_name(sent)}, the vehicle holds {_name(stored)}"
    if sent.frame in GLOBAL_FRAMES:
        same = (abs(sent.params[4] - stored.params[4]) < 2e-7
                and abs(sent.params[5] - stored.params[5]) < 2e-7
                and abs(sent.params[6] - stored.params[6]) < 1e-2)
    else:
        same = all(abs(a - b) <= 1e-3 * max(1.0, abs(a))
                   for a, b in zip(sent.params[:2], stored.params[:2]))
    if same:
        return None
    return f"item {seq} ({_name(sent)}): sent {sent.params}, the vehicle holds {stored.params}"


def _name(it: Item) -> str:
    entry = MAV.enums["MAV_CMD"].get(it.command)
    return entry.name if entry else f"command {it.command}"


def _result(code: int) -> str:
    entry = MAV.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry else f"result {code}"
