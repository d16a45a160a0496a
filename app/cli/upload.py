"""``flyby upload MISSION.plan --connect tcp:HOST:PORT``: send a mission to a vehicle, verify it."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(p: argparse.ArgumentParser) -> None:
    p.description = ("Upload the mission items, geofence and rally points of a QGroundControl .plan "
                     "with the MAVLink mission protocol, read them back from the vehicle and compare them with "
                     "what was sent, at the precision the autopilot stores them.")
    p.add_argument("plan", type=Path, metavar="MISSION.plan")
    p.add_argument("--connect", required=True, metavar="URL",
                   help="MAVLink connection, e.g. tcp:127.0.0.1:5760 (SITL) or udpin:0.0.0.0:14550")
    p.add_argument("--timeout", type=float, default=15.0, metavar="S",
                   help="seconds to wait for the vehicle to get ready (heartbeat, then its mission "
                   "protocol answering) and for each answer after that (default 15)")
    p.add_argument("--no-fence", action="store_true",
                   help="upload only the mission; leave the vehicle's geofence and rally points "
                   "as they are")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from app.upload import upload_plan  # pymavlink loads only when a mission is sent

    progress = TerminalProgress() if sys.stderr.isatty() else None
    try:
        report = upload_plan(args.plan, args.connect, timeout_s=args.timeout,
                             fence=not args.no_fence, progress=progress)
    finally:
        if progress:
            progress.end_line()
    print(f"uploaded {report.sent} items to {args.connect}; read back {report.stored}")
    if report.fenced:
        print(f"uploaded {report.fence_sent} geofence items and {report.rally_sent} rally points; "
              f"read back {report.fence_stored} and {report.rally_stored}")
    for line in report.warnings:
        print(f"warning: {line}", file=sys.stderr)
    for line in report.mismatches:
        print(f"mismatch: {line}")
    if report.mismatches:
        print("the vehicle holds a different mission than the file: check it before flying")
        return 1
    print("the vehicle holds the mission as planned")
    return 0


class TerminalProgress:
    """One stderr line per transfer, rewritten for each item; a broken-off line is ended, so an
    error after it starts on a line of its own."""

    def __init__(self) -> None:
        self.open = False

    def __call__(self, what: str, done: int, total: int) -> None:
        self.open = done < total
        print(f"\r{what}: item {done}/{total}", end="" if self.open else "\n", file=sys.stderr,
              flush=True)

    def end_line(self) -> None:
        if self.open:
            print(file=sys.stderr)
            self.open = False
