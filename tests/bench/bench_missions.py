"""Missions per sample scene: waypoints per format, duration, distance, clearance, export time.

Run: ``python -m tests.bench.bench_missions [SCENE ...]``. Prints one table.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

SCENES = Path(__file__).resolve().parents[2] / "scenes"


def run(paths: list[Path]) -> None:
    from planner.io import load_scene
    from planner.missions import fly, mission_files
    from planner.pipeline import Planner

    header = (f"{'scene':22} {'mavlink':>8} {'dji':>8} {'litchi':>8} {'duration':>9} {'distance':>9} "
              f"{'clear':>6} {'export':>7}")
    print(header)
    print("-" * len(header))
    for path in paths:
        scene = load_scene(path)
        planner = Planner()
        result = planner.plan(scene)
        t = time.perf_counter()
        flight = fly(scene, result.trajectory)
        out = mission_files(flight, planner.safety(scene), scene)
        export_s = time.perf_counter() - t

        def count(target: str) -> str:
            return "+".join(str(len(m)) for m in out.missions[target])

        print(f"{path.stem:22} {count('mavlink'):>8} {count('dji'):>8} {count('litchi'):>8} "
              f"{flight.duration_s / 60:7.1f} m {flight.distance_m:7.0f} m {result.min_clearance_m:6.1f} "
              f"{export_s:6.2f}s")
        for w in out.warnings:
            print(f"  warning: {w}")
    print("\nwaypoints per mission (a+b: split into missions); duration in minutes; clearance in metres "
          "to the nearest structure")


if __name__ == "__main__":
    names = sys.argv[1:]
    run([SCENES / f"{n}.geojson" for n in names] if names else sorted(SCENES.glob("*.geojson")))
