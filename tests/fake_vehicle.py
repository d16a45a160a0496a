"""A MAVLink vehicle on loopback that behaves like ArduCopter 4.6 where an upload can tell.

Written from ArduPilot's source, independently of app/upload/storage.py (bytes here, a table
there): mission commands are packed into ArduPilot's 15-byte records (AP_Mission::
mavlink_int_to_mission_cmd and write_cmd_to_storage: command id, uint16 p1, 12 bytes of content,
or a 0 tag, 16-bit id, p1 and 10 bytes for ids above 255) and unpacked for a download as
mission_cmd_to_mavlink_int does (frame 0 for commands without a location). Fences are kept as
AC_PolyFence_loader keeps them and refused as it refuses them (count above storage / 8:
MAV_MISSION_NO_SPACE; packed size above the storage: MAV_MISSION_ERROR after the last item);
rally points as RallyLocation (int16 metres). Fence and rally transfers need MAVLink 2.

A starting vehicle: for ``deaf_s`` it sends heartbeats but ignores the mission protocol, then
until ``boot_s`` it answers mission list requests but refuses every mission count with
MAV_MISSION_NO_SPACE, as the SITL in issue 15 did.
"""

from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections.abc import Callable
from typing import Any, Self

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as MAV

GCS = (255, 190)
LOCATION = {16, 20, 22}  # the location-carrying commands we send
CONTENT = {115: "<ffbB", 178: "<Bff", 1000: "<bhbbBB", 2500: "<B", 2501: "<B"}
NAN_OK = {16: 3, 22: 3}  # param index that may be NaN (sanity_check_params)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def f32(value: float) -> float:
    """The nearest float32, as C's float holds it."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def c_int(value: float, fmt: str) -> int:
    """C's conversion of a float to the integer type ``fmt``: cut toward zero, then wrap."""
    size = struct.calcsize(fmt)
    n = math.trunc(value) & ((1 << 8 * size) - 1)
    return struct.unpack("<" + fmt, n.to_bytes(size, "little"))[0]


def pack_command(m: Any) -> bytes | int:
    """ArduPilot's 15-byte record of a MISSION_ITEM_INT, or the MAV_MISSION_RESULT refusing it."""
    params = (m.param1, m.param2, m.param3, m.param4)
    for i, p in enumerate(params):
        if math.isinf(p) or (math.isnan(p) and NAN_OK.get(m.command) != i):
            return MAV.MAV_MISSION_INVALID_PARAM1 + i
    p1 = 0
    if m.command in LOCATION:
        if m.frame in (0, 2, 5):
            relative = 0
        elif m.frame in (3, 6):
            relative = 1
        else:
            return MAV.MAV_MISSION_UNSUPPORTED_FRAME
        p1 = 0 if m.command == 20 else c_int(m.param1, "H")
        alt_cm = c_int(f32(f32(m.z) * 100.0), "i")  # packet.z * 100.0f, into an int32
        content = struct.pack("<B", relative) + (alt_cm & 0xFFFFFF).to_bytes(3, "little") \
            + struct.pack("<ii", m.x, m.y)
    elif m.command == 115:
        content = struct.pack("<ffbB", m.param1, m.param2, c_int(m.param3, "b"),
                              c_int(m.param4, "B"))
    elif m.command == 178:
        content = struct.pack("<Bff", c_int(m.param1, "B"), m.param2, m.param3)
    elif m.command == 1000:
        content = struct.pack("<bhbbBB", c_int(m.param1, "b"), c_int(m.param2, "h"),
                              c_int(m.param3, "b"), c_int(m.param4, "b"), c_int(m.x, "B"),
                              c_int(m.z, "B"))
    elif m.command in (2500, 2501):
        content = struct.pack("<B", c_int(m.param1, "B"))
    else:
        return MAV.MAV_MISSION_UNSUPPORTED
    if m.command < 256:
        return struct.pack("<BH", m.command, p1) + content.ljust(12, b"\0")
    return struct.pack("<BHH", 0, m.command, p1) + content.ljust(10, b"\0")


def unpack_command(record: bytes) -> dict:
    """The MISSION_ITEM_INT fields ArduPilot sends back for a stored record."""
    command, p1 = struct.unpack_from("<BH", record)
    content = record[3:]
    if command == 0:
        command, p1 = struct.unpack_from("<HH", record, 1)
        content = record[5:]
    out = {"command": command, "frame": 0, "param1": 0.0, "param2": 0.0, "param3": 0.0,
           "param4": 0.0, "x": 0, "y": 0, "z": 0.0}
    if command in LOCATION:
        flags = content[0]
        alt_cm = int.from_bytes(content[1:4], "little", signed=True)
        x, y = struct.unpack_from("<ii", content, 4)
        out.update(frame=3 if flags & 1 else 0, x=x, y=y,
                   z=f32(alt_cm / 100.0))
        if command != 20:
            out["param1"] = float(p1)
    else:
        fields = struct.unpack_from(CONTENT[command], content)
        if command == 1000:
            out.update(param1=fields[0], param2=fields[1], param3=fields[2], param4=fields[3],
                       x=fields[4], z=float(fields[5]))
        else:
            out.update({f"param{i + 1}": float(v) for i, v in enumerate(fields)})
    return out


def _fields(command: int, frame: int, param1: float, x: int, y: int, z: float) -> dict:
    return {"command": command, "frame": frame, "param1": param1, "param2": 0.0, "param3": 0.0,
            "param4": 0.0, "x": x, "y": y, "z": z}


def fence_bytes_needed(items: list[tuple]) -> int:
    """AC_PolyFence_loader::fence_storage_space_required for (command, p1, x, y) items."""
    need, i = 4, 0
    while i < len(items):
        command, p1 = items[i][:2]
        if command in (5001, 5002):
            need += 2 + 8 * int(p1)
            i += int(p1)
        else:
            need += 13
            i += 1
    return need


class FakeVehicle(threading.Thread):
    """A vehicle's side of the MAVLink mission protocol, on a loopback TCP port.

    ``reject`` holds commands it refuses with MAV_MISSION_UNSUPPORTED (ArduPilot aborts the whole
    upload on the first refused item); ``tamper`` may change each mission item before it is
    stored; ``drop`` is a mission item it acknowledges but loses; ``fence_bytes`` its fence
    storage size; ``fence_protocol`` False makes it a build without fence and rally points.
    """

    def __init__(self, reject: set[int] = frozenset(), tamper: Callable[[Any], None] | None = None,
                 drop: int | None = None, deaf_s: float = 0.0, boot_s: float = 0.0,
                 fence_bytes: int = 4096):
        super().__init__(daemon=True)
        port = free_port()
        self.url = f"tcp:127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.conn.mav = MAV.MAVLink(self.conn, srcSystem=1, srcComponent=1)
        self.conn.WIRE_PROTOCOL_VERSION, self.conn.first_byte = "2.0", False
        self.reject, self.tamper, self.drop = reject, tamper, drop
        self.deaf_s, self.boot_s, self.fence_bytes = deaf_s, boot_s, fence_bytes
        self.mission: list[bytes] = []
        self.fence: list[tuple] = []  # (command, vertex count or radius, x, y)
        self.rally: list[tuple] = []  # (x, y, int16 metres)
        self.counts = {0: 0, 1: 0, 2: 0}  # uploads completed per mission type
        self.ignored_lists = self.refused_counts = 0
        self.fence_protocol = True  # False: a build without fence and rally points
        self.halt = threading.Event()
        self._incoming: tuple[int, list] | None = None

    def items(self, kind: int = 0) -> list[dict]:
        """What a download of ``kind`` returns, as MISSION_ITEM_INT fields."""
        if kind == 0:
            return [unpack_command(r) for r in self.mission]
        if kind == 1:
            return [_fields(c, 0, float(p), x, y, 0.0) for c, p, x, y in self.fence]
        return [_fields(5100, 6, 0.0, x, y, float(alt)) for x, y, alt in self.rally]

    def run(self) -> None:
        start, last_beat = time.monotonic(), 0.0
        while not self.halt.is_set():
            if time.monotonic() - last_beat > 0.3:
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR,
                                             MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                             MAV.MAV_STATE_STANDBY)
                last_beat = time.monotonic()
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            age = time.monotonic() - start
            kind = msg.get_type()
            if kind.startswith("MISSION") and age < self.deaf_s:
                self.ignored_lists += kind == "MISSION_REQUEST_LIST"
                continue
            if kind == "MISSION_COUNT":
                self._count(msg, starting=age < self.boot_s)
            elif kind == "MISSION_ITEM_INT":
                self._item(msg)
            elif kind == "MISSION_REQUEST_LIST":
                self.conn.mav.mission_count_send(*GCS, len(self.items(msg.mission_type)),
                                                 msg.mission_type)
            elif kind == "MISSION_REQUEST_INT":
                stored = self.items(msg.mission_type)
                if msg.seq < len(stored):
                    f = stored[msg.seq]
                    self.conn.mav.mission_item_int_send(
                        *GCS, msg.seq, f["frame"], f["command"], 0, 1, f["param1"], f["param2"],
                        f["param3"], f["param4"], f["x"], f["y"], f["z"], msg.mission_type)

    def _ack(self, result: int, kind: int) -> None:
        self.conn.mav.mission_ack_send(*GCS, result, kind)
        self._incoming = None

    def _count(self, msg: Any, starting: bool) -> None:
        kind = msg.mission_type
        if kind and msg.get_msgbuf()[0] != MAV.PROTOCOL_MARKER_V2:
            return self._ack(MAV.MAV_MISSION_UNSUPPORTED, kind)  # "Need mavlink2"
        if kind and not self.fence_protocol:  # GCS_MAVLINK: no protocol for that mission type
            return self._ack(MAV.MAV_MISSION_UNSUPPORTED, kind)
        if starting:
            self.refused_counts += 1
            return self._ack(MAV.MAV_MISSION_NO_SPACE, kind)
        if kind == 1 and msg.count > self.fence_bytes // 8:
            return self._ack(MAV.MAV_MISSION_NO_SPACE, kind)
        self._incoming = (kind, [])
        if msg.count == 0:
            return self._finish(kind, [])
        self.expected = msg.count
        self.conn.mav.mission_request_int_send(*GCS, 0, kind)

    def _item(self, m: Any) -> None:
        if self._incoming is None or m.mission_type != self._incoming[0]:
            return
        kind, got = self._incoming
        if m.seq != len(got):
            return
        if kind == 0:
            if m.command in self.reject:
                return self._ack(MAV.MAV_MISSION_UNSUPPORTED, kind)
            if self.tamper:
                self.tamper(m)
            record = pack_command(m)
            if isinstance(record, int):
                return self._ack(record, kind)
            got.append(None if m.seq == self.drop else record)
        elif kind == 1:
            if m.command not in (5001, 5002, 5003, 5004):
                return self._ack(MAV.MAV_MISSION_UNSUPPORTED, kind)
            if m.command < 5003 and not 0 <= m.param1 <= 255:  # a uint8 vertex count
                return self._ack(MAV.MAV_MISSION_INVALID_PARAM1, kind)
            size = c_int(m.param1, "B") if m.command < 5003 else f32(m.param1)
            got.append((m.command, size, m.x, m.y))
        else:
            got.append((m.x, m.y, c_int(m.z, "h")))
        if len(got) < self.expected:
            self.conn.mav.mission_request_int_send(*GCS, len(got), kind)
        else:
            self._finish(kind, got)

    def _finish(self, kind: int, got: list) -> None:
        if kind == 1 and fence_bytes_needed(got) > self.fence_bytes:
            return self._ack(MAV.MAV_MISSION_ERROR, kind)  # write_fence: exceeds storage size
        if kind == 0:
            self.mission = [r for r in got if r is not None]
        elif kind == 1:
            self.fence = got
        else:
            self.rally = got
        self.counts[kind] += 1
        self._ack(MAV.MAV_MISSION_ACCEPTED, kind)

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.halt.set()
        self.join(timeout=5)
        self.conn.close()
