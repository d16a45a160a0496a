"""Building heights from map tags: ``height`` with units, else ``building:levels`` x 3 m.

OpenStreetMap writes heights as free text ("12", "12 m", "40 ft", "12,5", "10'6\""), and some
extracts use 0 or -9999 for "unknown". These helpers turn a tag dictionary into metres, or None
when the data does not say, so that every reader applies the same rules.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

DEFAULT_HEIGHT_M = 10.0  # DESIGN §3: a structure with no height in the data
LEVEL_HEIGHT_M = 3.0

_FEET = 0.3048
_INCH = 0.0254
_UNITS = {"": 1.0, "m": 1.0, "meter": 1.0, "meters": 1.0, "metre": 1.0, "metres": 1.0,
          "ft": _FEET, "feet": _FEET, "foot": _FEET, "'": _FEET}
_NUMBER_UNIT = re.compile(r"^([-+]?\d+(?:\.\d+)?|[-+]?\.\d+)\s*([a-z']*)$")
_FEET_INCHES = re.compile(r"^(\d+)\s*'\s*(\d+(?:\.\d+)?)\s*\"$")
_UNKNOWN = (0.0, -9999.0)


def assumed_note(height_m: float) -> str:
    """The :class:`~planner.io.notes.Notes` template for buildings whose height had to be assumed."""
    return f"{{n}} building{{s}} {{have}} no height in the data; {height_m:g} m assumed"


def parse_length(value: object) -> float | None:
    """Metres from a number or a text like "12 m", "40 ft", "12,5" or "10'6\""; None if unreadable."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float):
        return float(value) if math.isfinite(value) else None
    if not isinstance(value, str):
        return None
    text = value.strip().lower()
    if re.fullmatch(r"[-+]?\d+,\d+(\s*[a-z']*)", text):
        text = text.replace(",", ".")  # decimal comma
    if m := _FEET_INCHES.match(text):
        return int(m[1]) * _FEET + float(m[2]) * _INCH
    m = _NUMBER_UNIT.match(text)
    if m is None or m[2] not in _UNITS:
        return None
    return float(m[1]) * _UNITS[m[2]]


def known_length(value: object) -> float | None:
    """A length that is really known: unreadable, zero, negative and -9999 all mean unknown."""
    length = parse_length(value)
    if length is None or length in _UNKNOWN or length < 0:
        return None
    return length


def height_from_tags(tags: Mapping[str, str]) -> float | None:
    """Height (m) from ``height``, else ``building:levels`` (+ ``roof:levels``) x 3 m, else None."""
    if (height := known_length(tags.get("height"))) is not None:
        return height
    levels = _count(tags.get("building:levels"))
    if not levels:
        return None
    return (levels + (_count(tags.get("roof:levels")) or 0.0)) * LEVEL_HEIGHT_M


def base_from_tags(tags: Mapping[str, str]) -> float:
    """Height (m) of the underside: ``min_height``, else ``building:min_level`` x 3 m, else 0."""
    if (base := known_length(tags.get("min_height"))) is not None:
        return base
    return (_count(tags.get("building:min_level")) or 0.0) * LEVEL_HEIGHT_M


def _count(value: object) -> float | None:
    """A non-negative level count ("5", "2.5", "3,5"), or None; levels carry no unit."""
    if value is None or not re.fullmatch(r"\s*\d+(?:[.,]\d+)?\s*", str(value)):
        return None
    return float(str(value).strip().replace(",", "."))
