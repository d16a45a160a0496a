"""QGC WPL 110 text missions (.waypoints) for Mission Planner, QGroundControl and MAVProxy.

QGC's loader wants a header of exactly ``QGC WPL 110``, TAB-separated lines of exactly 12 fields
and takes line 0 as the planned home (reference/mission_formats.md §2a). Latitude and longitude
get 8 decimals (pymavlink's own writer uses 6, about 11 cm).
"""

from __future__ import annotations

from planner.export.gate import FlownPath, UnsafeMissionError
from planner.export.mavlink_items import Item, flown_path, home_item, mission_items
from planner.flight.waypoints import Mission

SUFFIX = ".waypoints"
HEADER = "QGC WPL 110"


def write(m: Mission) -> bytes:
    lines = [HEADER] + [_line(seq, it) for seq, it in enumerate([home_item(m), *mission_items(m)])]
    return ("\n".join(lines) + "\n").encode()


def _line(seq: int, it: Item) -> str:
    p = it.params
    fields = [str(seq), "1" if seq == 0 else "0", str(it.frame), str(it.command),
              *(f"{v:.6f}" for v in p[:4]), f"{p[4]:.8f}", f"{p[5]:.8f}", f"{p[6]:.3f}", "1"]
    return "\t".join(fields)


def read_items(data: bytes) -> tuple[Item, list[Item]]:
    """Home and the other items, read as strictly as QGC: TABs, 12 fields, numbered in order."""
    lines = data.decode().splitlines()
    if not lines or lines[0].strip() != HEADER:
        first = lines[0] if lines else ""
        raise UnsafeMissionError(f'not a QGC WPL 110 file (first line "{first}")')
    items = []
    for n, line in enumerate(lines[1:]):
        fields = line.split("\t")
        try:
            if len(fields) != 12 or int(fields[0]) != n:
                raise ValueError(f"{len(fields)} fields, index {fields[0]!r}")
            params = tuple(float(v) for v in fields[4:11])
            items.append(Item(int(fields[3]), int(fields[2]), params))
        except ValueError as exc:
            raise UnsafeMissionError(f"line {n + 2} of the .waypoints file: {exc}") from exc
    if not items:
        raise UnsafeMissionError("the .waypoints file has no home line")
    return items[0], items[1:]


def read(data: bytes) -> FlownPath:
    home, items = read_items(data)
    return flown_path(home.params[4], home.params[5], items)
