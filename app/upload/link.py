"""The client side of the MAVLink mission protocol (mavlink.io mission microservice), MAVLink 2.

Upload: MISSION_COUNT, then one MISSION_ITEM_INT per MISSION_REQUEST_INT (or legacy
MISSION_REQUEST) until the vehicle's MISSION_ACK; a refusing ACK names the item it refused.
Download: MISSION_REQUEST_LIST, MISSION_COUNT, one MISSION_REQUEST_INT per item, a final ACK.
Each message carries its mission type (mission, fence or rally), a MAVLink 2 extension field:
over MAVLink 1 a fence would arrive as a mission, and ArduPilot refuses fence and rally
transfers there (MissionItemProtocol::mavlink2_requirement_met). So the link always speaks 2.

A vehicle that is still starting (SITL boots when the first client connects; a real one after
power-on) may send heartbeats before its mission protocol answers, and may refuse a mission count
for a while after that (ArduCopter 4.6 answered MAV_MISSION_NO_SPACE): :meth:`Link.wait_ready`
waits for both, :meth:`Link.send_when_ready` retries such a refusal, all within one deadline.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as MAV

from planner import FlybyError
from planner.export.mavlink_items import Item

MISSION, FENCE, RALLY = (MAV.MAV_MISSION_TYPE_MISSION, MAV.MAV_MISSION_TYPE_FENCE,
                         MAV.MAV_MISSION_TYPE_RALLY)
KIND = {MISSION: "mission", FENCE: "geofence", RALLY: "rally points"}
GLOBAL_FRAMES = {0, 3, 10, 5, 6, 11}  # lat/lon in x/y as degrees * 1e7 (plain and _INT frames)
REQUEST_RETRIES = 3
POLL_S = 0.5  # how often a starting vehicle is asked again
# Refusals of a mission count that a starting vehicle gives and later stops giving.
TRANSIENT = {MAV.MAV_MISSION_NO_SPACE, MAV.MAV_MISSION_ERROR, MAV.MAV_MISSION_DENIED,
             MAV.MAV_MISSION_OPERATION_CANCELLED}
GCS_SYSTEM, GCS_COMPONENT = 255, 190  # what QGroundControl uses

Progress = Callable[[str, int, int], None]  # (what, items done, items in all)


class UploadError(FlybyError):
    """The vehicle could not be reached, stopped answering or refused the mission."""


class Refused(UploadError):
    """The vehicle answered a transfer with a refusing MISSION_ACK (``seq`` None: the count)."""

    def __init__(self, message: str, result: int, seq: int | None, last: bool):
        super().__init__(message)
        self.result, self.seq, self.after_last_item = result, seq, last


@dataclass(frozen=True)
class Wire:
    """One item as MISSION_ITEM_INT carries it: p1..p4, x and y as int32, z."""

    command: int
    frame: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float

    @classmethod
    def of(cls, it: Item) -> Wire:
        """Positions go as degrees * 1e7; other items carry raw values in x, y (gimbal flags)."""
        p = it.params
        scale = 1e7 if it.frame in GLOBAL_FRAMES else 1.0
        return cls(it.command, it.frame, (p[0], p[1], p[2], p[3]), round(p[4] * scale),
                   round(p[5] * scale), p[6])

    @property
    def values(self) -> tuple[float, ...]:
        return (*self.params, self.x, self.y, self.z)


def command_name(command: int) -> str:
    entry = MAV.enums["MAV_CMD"].get(command)
    return entry.name if entry else f"command {command}"


def result_name(code: int) -> str:
    entry = MAV.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry else f"result {code}"


class Link:
    """A MAVLink 2 connection to one vehicle, for mission transfers."""

    def __init__(self, connect: str, timeout_s: float):
        self.url, self.timeout_s = connect, timeout_s
        self.conn = _open(connect, timeout_s)
        self.target: tuple[int, int] = (0, 0)
        self.autopilot = MAV.MAV_AUTOPILOT_INVALID

    def close(self) -> None:
        self.conn.close()

    def wait_ready(self, deadline: float) -> None:
        """A heartbeat, then a mission count in answer to a mission list request, by ``deadline``."""
        beat = self._expect(["HEARTBEAT"], deadline - time.monotonic(), any_system=True,
                            condition=lambda m: m.autopilot != MAV.MAV_AUTOPILOT_INVALID)
        if beat is None:
            raise UploadError(f"no MAVLink heartbeat from {self.url} within {self.timeout_s:g} s")
        self.target = (beat.get_srcSystem(), beat.get_srcComponent())
        self.autopilot = beat.autopilot
        while True:
            self.conn.mav.mission_request_list_send(*self.target, MISSION)
            count = self._expect(["MISSION_COUNT"], min(POLL_S, deadline - time.monotonic()),
                                 condition=lambda m: m.mission_type == MISSION)
            if count is not None:
                self.conn.mav.mission_ack_send(*self.target, MAV.MAV_MISSION_ACCEPTED, MISSION)
                return
            if time.monotonic() >= deadline:
                raise UploadError(
                    f"the vehicle at {self.url} sends heartbeats, but its mission protocol did not "
                    f"answer within {self.timeout_s:g} s (no MISSION_COUNT for a "
                    "MISSION_REQUEST_LIST): is it still starting? Try a longer --timeout")

    def send_when_ready(self, kind: int, items: list[Wire], deadline: float,
                        progress: Progress | None = None) -> None:
        """:meth:`send`, asking again while the vehicle refuses the count as a starting one does."""
        started = time.monotonic()
        while True:
            try:
                return self.send(kind, items, progress)
            except Refused as refused:
                if (refused.seq is not None or refused.result not in TRANSIENT
                        or time.monotonic() + POLL_S > deadline):
                    if refused.seq is None and time.monotonic() - started > POLL_S:
                        raise UploadError(f"{refused} (asked again for "
                                          f"{time.monotonic() - started:.0f} s)") from None
                    raise
                time.sleep(POLL_S)

    def send(self, kind: int, items: list[Wire], progress: Progress | None = None) -> None:
        """Upload ``items`` as the vehicle's whole ``kind`` (mission, fence or rally points)."""
        what = KIND[kind]
        self.conn.mav.mission_count_send(*self.target, len(items), kind)
        last = None
        while True:
            msg = self._expect(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                               self.timeout_s, condition=lambda m: m.mission_type == kind)
            if msg is None:
                where = "to the count" if last is None else f"after item {last}"
                raise UploadError(f"the vehicle stopped answering the {what} upload {where} "
                                  f"(timeout {self.timeout_s:g} s)")
            if msg.get_type() == "MISSION_ACK":
                if msg.type != MAV.MAV_MISSION_ACCEPTED:
                    at = "" if last is None else f" at item {last} ({command_name(items[last].command)})"
                    raise Refused(f"the vehicle rejected the {what}: {result_name(msg.type)}{at}",
                                  msg.type, last, last == len(items) - 1)
                if len(items) and last != len(items) - 1:
                    raise UploadError(f"the vehicle accepted the {what} before receiving all "
                                      f"{len(items)} items")
                return
            if not 0 <= msg.seq < len(items):
                raise UploadError(f"the vehicle asked for {what} item {msg.seq} of {len(items)}")
            it = items[msg.seq]
            self.conn.mav.mission_item_int_send(*self.target, msg.seq, it.frame, it.command, 0, 1,
                                                *it.params, it.x, it.y, it.z, kind)
            last = msg.seq
            if progress:
                progress(f"uploading {what}", msg.seq + 1, len(items))

    def receive(self, kind: int, progress: Progress | None = None) -> list[Wire]:
        """Read the vehicle's ``kind`` back, item by item."""
        what = KIND[kind]
        self.conn.mav.mission_request_list_send(*self.target, kind)
        count = self._expect(["MISSION_COUNT"], self.timeout_s,
                             condition=lambda m: m.mission_type == kind)
        if count is None:
            raise UploadError(f"the vehicle did not answer the request to read the {what} back")
        stored = []
        for seq in range(count.count):
            for _ in range(REQUEST_RETRIES):
                self.conn.mav.mission_request_int_send(*self.target, seq, kind)
                msg = self._expect(["MISSION_ITEM_INT"], self.timeout_s,
                                   condition=lambda m, s=seq: m.seq == s and m.mission_type == kind)
                if msg is not None:
                    break
            else:
                raise UploadError(f"the vehicle did not send back {what} item {seq}")
            stored.append(Wire(msg.command, msg.frame,
                               (msg.param1, msg.param2, msg.param3, msg.param4), msg.x, msg.y, msg.z))
            if progress:
                progress(f"reading back {what}", seq + 1, count.count)
        self.conn.mav.mission_ack_send(*self.target, MAV.MAV_MISSION_ACCEPTED, kind)
        return stored

    def _expect(self, types: list[str], timeout_s: float, any_system: bool = False,
                condition: Callable[[Any], bool] | None = None) -> Any | None:
        """The next message of ``types`` from the vehicle, or None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.conn.recv_match(type=types, blocking=True, timeout=left)
            if (msg is not None and (any_system or msg.get_srcSystem() == self.target[0])
                    and (condition is None or condition(msg))):
                return msg
        return None


def _open(connect: str, timeout_s: float) -> mavutil.mavfile:
    """Open the link in MAVLink 2; a TCP connect gets the timeout instead of the OS's minutes."""
    previous = socket.getdefaulttimeout()
    socket.setdefaulttimeout(timeout_s)
    try:
        conn = mavutil.mavlink_connection(connect, source_system=GCS_SYSTEM,
                                          source_component=GCS_COMPONENT, retries=0)
    except ConnectionRefusedError:
        raise UploadError(f"cannot connect to {connect}: connection refused (is the vehicle or "
                          "simulator running and listening there?)") from None
    except TimeoutError:
        raise UploadError(f"cannot connect to {connect}: no answer within {timeout_s:g} s") \
            from None
    except (OSError, ValueError) as exc:
        raise UploadError(f"cannot connect to {connect}: {exc}") from None
    finally:
        socket.setdefaulttimeout(previous)
    conn.mav = MAV.MAVLink(conn, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION, conn.first_byte = "2.0", False  # no switching back and forth
    return conn
