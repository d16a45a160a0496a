"""Litchi mission CSV (the 46-column metric layout of Litchi Mission Hub), one row per waypoint.

Heights are above the take-off point, heading per row (set Heading Mode = Custom after import),
gimbal pitch interpolated between rows (gimbalmode 2), speed per row, video recorded from the
first to the last filmed row. Plain decimals only: Litchi's importers do not read exponents.
Mission-level settings (heading mode, path mode, finish action) are not storable in the CSV;
the take-off is assumed below the first row, which is where the mission starts.
"""

from __future__ import annotations

import csv
import io

import numpy as np

from planner.export.gate import FlownPath, UnsafeMissionError, number
from planner.flight.waypoints import Mission
from planner.scene import wrap_heading

SUFFIX = ".csv"
HEADER = ("latitude,longitude,altitude(m),heading(deg),curvesize(m),rotationdir,gimbalmode,"
          "gimbalpitchangle," + ",".join(f"actiontype{i},actionparam{i}" for i in range(1, 16))
          + ",altitudemode,speed(m/s),poi_latitude,poi_longitude,poi_altitude(m),"
          "poi_altitudemode,photo_timeinterval,photo_distinterval")
CURVE_SIZE_M = 0.2  # Litchi's own default; only used in "curved turns" path mode
GIMBAL_INTERPOLATE, ALTITUDE_ABOVE_TAKEOFF = 2, 0
NO_ACTION, START_RECORDING, STOP_RECORDING = -1, 2, 3


def write(m: Mission) -> bytes:
    rows = [HEADER]
    turn = np.r_[wrap_heading(np.diff(m.heading_deg)), 0.0]
    for k in range(len(m)):
        actions = [a for a, on in ((START_RECORDING, k == m.record_start),
                                   (STOP_RECORDING, k == m.record_stop)) if on]
        actions += [NO_ACTION] * (15 - len(actions))
        fields = [f"{m.lat[k]:.8f}", f"{m.lon[k]:.8f}", f"{m.alt_rel_m[k]:.3f}",
                  f"{m.heading_deg[k] % 360.0:.3f}", f"{CURVE_SIZE_M:g}",
                  "1" if turn[k] < 0 else "0",  # rotation towards the next row: 0 CW, 1 CCW
                  str(GIMBAL_INTERPOLATE), f"{m.tilt_deg[k]:.3f}",
                  *(f for a in actions for f in (str(a), "0")),
                  str(ALTITUDE_ABOVE_TAKEOFF), f"{m.speed_m_s[k]:.3f}",
                  "0", "0", "0", "0", "-1", "-1"]  # no point of interest, no photo interval
        rows.append(",".join(fields))
    return ("\n".join(rows) + "\n").encode()


def read(data: bytes) -> FlownPath:
    lines = list(csv.reader(io.StringIO(data.decode())))
    if not lines or ",".join(lines[0]) != HEADER:
        raise UnsafeMissionError("not a Litchi mission CSV: the header is not Litchi's 46 columns")
    points = []
    for n, row in enumerate(lines[1:], start=1):
        if len(row) != 46:
            raise UnsafeMissionError(f"Litchi CSV row {n} has {len(row)} columns, not 46")
        values = [number(v, f"Litchi CSV row {n} column {c + 1}") for c, v in enumerate(row)]
        points.append((values[1], values[0], values[2]))
    pts = np.array(points, dtype=float).reshape(-1, 3)
    home = (float(pts[0, 0]), float(pts[0, 1])) if len(pts) else (0.0, 0.0)
    return FlownPath(home, pts, returns_home=False)
