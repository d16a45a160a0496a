"""Benchmark of the preview video: a 5-minute stretch of planned flights at 1280x720, 30 fps.

Run: ``python -m tests.bench.bench_video [--seconds S] [--workers N] [SCENE ...]``. The target
(issue 11) is a video rendered in at most the flight's own duration on 2 cores (``ratio`` <= 1).
Prints one table with the load average before and after each row: on a shared machine the wall
time says little, so ``cpu s`` adds the CPU seconds of every process (painters and encoder) and
``cpu/2`` what that makes on two otherwise idle cores, as a share of the flight's duration.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

SCENES = Path(__file__).resolve().parents[2] / "scenes"
DEFAULT = ("sea_world", "london")


def flight_of(path: Path, seconds: float):
    """The scene and the first ``seconds`` of its planned flight as a video timeline."""
    from planner.io import load_scene
    from planner.missions import fly
    from planner.pipeline import Planner
    from planner.shots.video import Timeline

    scene = load_scene(path)
    traj = fly(scene, Planner().plan(scene).trajectory).trajectory
    keep = np.flatnonzero(traj.t_s <= seconds)
    cut = slice(0, keep[-1] + 1)
    timeline = Timeline(traj.t_s[cut], traj.positions_m[cut], traj.heading_deg[cut], traj.tilt_deg[cut],
                        traj.segment[cut])
    return scene, timeline, len(scene.structures)


def run(names: list[str], seconds: float, width: int, fps: float, workers: int) -> None:
    from planner.shots.video import render_video

    header = (f"{'scene':12} {'bldg':>5} {'flight s':>8} {'frames':>6} {'size':>9} {'codec':>5} "
              f"{'render s':>8} {'ratio':>5} {'ms/frame':>8} {'cpu s':>6} {'cpu/2':>5} {'MB':>5} {'load':>9}")
    print(f"{width} px wide, {fps:g} fps, {workers} painter processes, {os.cpu_count()} cores")
    print(header)
    print("-" * len(header))
    for name in names:
        scene, timeline, count = flight_of(SCENES / f"{name}.geojson", seconds)
        load0 = os.getloadavg()[0]
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            info = render_video(scene, timeline, Path(tmp) / "v.mp4", fps=fps, width=width, workers=workers)
            wall = time.perf_counter() - t0
            size = info.path.stat().st_size / 2**20
        print(f"{name:12} {count:5d} {timeline.duration_s:8.1f} {info.frames:6d} "
              f"{info.width:>4}x{info.height:<4} {info.codec:>5} {wall:8.1f} {wall / timeline.duration_s:5.2f} "
              f"{1000 * wall / info.frames:8.1f} {info.cpu_s:6.0f} {info.cpu_s / 2 / timeline.duration_s:5.2f} {size:5.1f} {load0:4.1f}-{os.getloadavg()[0]:<4.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="*", default=list(DEFAULT), help="sample scene names")
    parser.add_argument("--seconds", type=float, default=300.0, help="flight stretch to film (default 300)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--workers", type=int, default=2, help="painter processes (default 2)")
    args = parser.parse_args()
    run(args.scenes, args.seconds, args.width, args.fps, args.workers)


if __name__ == "__main__":
    main()
