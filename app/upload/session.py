"""One ``flyby upload``: the mission, geofence and rally points of a .plan, sent and read back.

For ArduPilot the planned home goes in as item 0, as QGroundControl does; the vehicle keeps its
own home there, so item 0 is not compared. The geofence and rally points replace the vehicle's,
as QGroundControl's plan upload does, unless ``fence=False``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from app.upload.fence import nearest_first, rally_items, storable, upload_fence
from app.upload.link import (
    FENCE,
    GLOBAL_FRAMES,
    MAV,
    MISSION,
    RALLY,
    Link,
    Progress,
    UploadError,
    Wire,
)
from app.upload.storage import differences
from planner.export import qgc_plan
from planner.export.mavlink_items import FRAME_GLOBAL, NAV_WAYPOINT, Item


@dataclass(frozen=True)
class UploadReport:
    sent: int  # mission items uploaded (home included)
    stored: int  # mission items the vehicle holds when read back
    mismatches: tuple[str, ...]  # what the vehicle stored differently from what was sent
    fence_sent: int = 0  # geofence items uploaded (after fitting to the vehicle's storage)
    fence_stored: int = 0
    rally_sent: int = 0
    rally_stored: int = 0
    fenced: bool = False  # whether the geofence and rally points were uploaded at all
    warnings: tuple[str, ...] = ()


def upload_plan(plan: Path, connect: str, *, timeout_s: float = 5.0, fence: bool = True,
                progress: Progress | None = None) -> UploadReport:
    """Upload ``plan`` to the vehicle at ``connect`` (e.g. tcp:HOST:PORT) and read it back.

    Waits up to ``timeout_s`` for the vehicle to get ready (heartbeat, mission protocol
    answering, mission count accepted), then up to ``timeout_s`` for each answer.
    """
    try:
        data = Path(plan).read_bytes()
    except OSError as exc:
        raise UploadError(f"cannot read {plan}: {exc.strerror}") from exc
    (lat, lon, alt), firmware, items = qgc_plan.read_items(data)
    zones, points = qgc_plan.read_fence(data) if fence else ([], [])
    home = 1 if firmware == qgc_plan.FIRMWARE_ARDUPILOT else 0
    if home:
        items = [Item(NAV_WAYPOINT, FRAME_GLOBAL, (0, 0, 0, 0, lat, lon, alt)), *items]
    mission = [Wire.of(it) for it in items]
    link = Link(connect, timeout_s)
    try:
        ready_by = time.monotonic() + timeout_s
        link.wait_ready(ready_by)
        ardupilot = link.autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
        link.send_when_ready(MISSION, mission, ready_by, progress)
        stored = link.receive(MISSION, progress)
        mismatches = differences("item", mission, stored, ardupilot, skip=home)
        if not fence:
            return UploadReport(len(mission), len(stored), tuple(mismatches))
        track = [(lat, lon)] + [(w.x * 1e-7, w.y * 1e-7) for w in mission
                                if w.frame in GLOBAL_FRAMES and w.command == NAV_WAYPOINT]
        zones, too_big = storable(zones, ardupilot)
        try:
            fence_sent, too_many = upload_fence(link, nearest_first(zones, track), progress)
            fence_stored = link.receive(FENCE, progress)
            rally = rally_items(points)
            link.send(RALLY, rally, progress)
            rally_stored = link.receive(RALLY, progress)
        except UploadError as exc:
            raise UploadError(f"{exc} (the mission itself was uploaded; --no-fence leaves the "
                              "geofence and rally points out)") from None
    finally:
        link.close()
    mismatches += differences("fence item", fence_sent, fence_stored, ardupilot)
    mismatches += differences("rally point", rally, rally_stored, ardupilot)
    return UploadReport(len(mission), len(stored), tuple(mismatches), len(fence_sent),
                        len(fence_stored), len(rally), len(rally_stored), True,
                        tuple(w for w in (too_big, too_many) if w))
