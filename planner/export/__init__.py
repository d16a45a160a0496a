"""Mission files: one module per format, each with ``write(mission) -> bytes``, ``read(bytes)`` and
its file ``SUFFIX``; every export passes the safety gate on the bytes it produced.

Formats: ``plan`` (QGroundControl), ``waypoints`` (QGC WPL 110), ``kmz`` (DJI WPML), ``litchi``
(Litchi CSV), ``kml`` (Google Earth preview). ``FORMAT_TARGET`` says which waypoint target
(:data:`planner.flight.waypoints.TARGET_LIMITS`) a format's missions must be sampled for.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from types import ModuleType

import numpy as np

from planner.errors import RequestError
from planner.export import dji_wpml, kml, litchi_csv, qgc_plan, waypoints
from planner.export.gate import UnsafeMissionError, check_flown_path
from planner.flight.waypoints import TARGET_LIMITS, Mission
from planner.safety import Safety

FORMATS: dict[str, ModuleType] = {"plan": qgc_plan, "waypoints": waypoints, "kmz": dji_wpml,
                                  "litchi": litchi_csv, "kml": kml}
FORMAT_TARGET = {"plan": "mavlink", "waypoints": "mavlink", "kmz": "dji", "litchi": "litchi",
                 "kml": "preview"}

__all__ = ["FORMATS", "FORMAT_TARGET", "UnsafeMissionError", "export_mission", "write_atomic",
           "write_missions"]


def export_mission(mission: Mission, fmt: str, safety: Safety) -> bytes:
    """The file contents of ``mission`` in ``fmt``, after the gate has checked them."""
    module = _format(fmt)
    limit = TARGET_LIMITS[FORMAT_TARGET[fmt]]
    if limit is not None and len(mission) > limit:
        raise RequestError(f"{mission.name} has {len(mission)} waypoints; a {fmt} mission holds at "
                           f"most {limit}: sample it for target '{FORMAT_TARGET[fmt]}'")
    _check_finite(mission)
    data = module.write(mission)
    check_flown_path(module.read(data), safety, mission.origin, mission.name + module.SUFFIX)
    return data


def write_missions(missions: list[Mission], out_dir: str | Path, formats: list[str],
                   safety: Safety) -> list[Path]:
    """Write every mission in every format; nothing at all is written unless all pass the gate.

    Each file is written to a temporary name in ``out_dir`` and renamed into place, so a reader
    never sees half a file.
    """
    out = Path(out_dir)
    files = {out / f"{m.name}{_format(fmt).SUFFIX}": export_mission(m, fmt, safety)
             for m in missions for fmt in formats}
    out.mkdir(parents=True, exist_ok=True)
    for path, data in files.items():
        write_atomic(path, data)
    return list(files)


def _format(fmt: str) -> ModuleType:
    if fmt not in FORMATS:
        raise RequestError(f'unknown mission format "{fmt}" (known: {", ".join(FORMATS)})')
    return FORMATS[fmt]


def _check_finite(m: Mission) -> None:
    arrays = {"position": m.xyz, "heading": m.heading_deg, "gimbal pitch": m.tilt_deg,
              "speed": m.speed_m_s, "time": m.t_s, "latitude": m.lat, "longitude": m.lon}
    for what, values in arrays.items():
        if not np.isfinite(values).all():
            raise UnsafeMissionError(f"{m.name}: a waypoint {what} is NaN or infinite")


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary name beside ``path``, then rename it: never half a file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
