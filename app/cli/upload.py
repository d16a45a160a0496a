"""``flyby upload MISSION.plan --connect tcp:HOST:PORT``: send a mission to a vehicle, verify it."""

from __future__ import annotations

import argparse
from pathlib import Path

from app.upload import upload_plan


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "upload", help="upload a .plan mission to a vehicle over MAVLink and read it back",
        description="Upload the mission items of a QGroundControl .plan with the MAVLink mission "
        "protocol, read the mission back from the vehicle and compare it with what was sent.")
    p.add_argument("plan", type=Path, metavar="MISSION.plan")
    p.add_argument("--connect", required=True, metavar="URL",
                   help="MAVLink connection, e.g. tcp:127.0.0.1:5760 (SITL) or udpin:0.0.0.0:14550")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="seconds to wait for each answer from the vehicle (default 5)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    report = upload_plan(args.plan, args.connect, timeout_s=args.timeout)
    print(f"uploaded {report.sent} items to {args.connect}; read back {report.stored}")
    for line in report.mismatches:
        print(f"mismatch: {line}")
    if report.mismatches:
        print("the vehicle holds a different mission than the file: check it before flying")
        return 1
    print("the vehicle holds the mission as planned")
    return 0
