"""Benchmark of the whole planner on every sample scene: cold, restarted on disk caches, one key view moved.

Run: ``python -m tests.bench.bench_plan [SCENE ...]``. Prints one table; the paper's Table 1
(field 5–10 min, local moves 15–50 s, global 10–38 s per scene) is the comparison.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SCENES = Path(__file__).resolve().parents[2] / "scenes"


def _moved_keyview(scene, result, metres: float = 5.0):
    """A key view on the first landmark's chosen move, moved ``metres`` outwards (a gizmo drag)."""
    from planner.scene import KeyView, Pose

    name = result.landmarks[0]
    move = result.moves[name].candidates[result.chosen[name]]
    i = len(move.positions_m) // 2
    p = move.positions_m[i].copy()
    centre = result.fields[name].centroid_m
    out = p[:2] - centre[:2]
    p[:2] += metres * out / max(np.linalg.norm(out), 1e-9)
    pose = Pose(tuple(p), float(move.heading_deg[i]), float(move.tilt_deg[i]))
    return [scene.with_request(dataclasses.replace(scene.request, keyviews=(KeyView(name, pose),))),
            pose]


def _timed(fn):
    """(result, wall seconds, CPU seconds) of ``fn()``: on a shared machine the CPU time is the steadier one."""
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def _row(label: str, scene) -> float:
    """Plan ``scene`` cold, restarted and after a key view moved; print its row; return the cold CPU time."""
    from planner.cache import flush_writes
    from planner.pipeline import Planner

    with tempfile.TemporaryDirectory() as cache:
        os.environ["FLYBY_CACHE_DIR"] = cache
        session = Planner()
        result, cold, cold_cpu = _timed(lambda: session.plan(scene))
        t = time.perf_counter()
        flush_writes()  # the plan's disk writes, done in the background before a user's first drag
        writes = time.perf_counter() - t
        keyview = _keyview(label, session, scene, result, 5.0)  # an edit in the studio's session
        planner = Planner()  # a restarted studio: fields, moves and transitions from disk
        _, restart, restart_cpu = _timed(lambda: planner.plan(scene))
        restart_kv = _keyview(label, planner, scene, result, 7.0)  # its first edit (not on disk yet)
        flush_writes()  # the background writer still fills the folder about to go
    ts = result.timings_s
    print(f"{label:22} {len(result.landmarks):3d} {len(scene.structures):5d} {ts['field']:6.2f} "
          f"{ts['moves']:6.2f} {ts['transitions']:6.2f} {ts['chain']:6.2f} {cold:5.2f}/{cold_cpu:5.2f} "
          f"{restart:5.2f}/{restart_cpu:5.2f} {keyview} {restart_kv} {result.length_m:7.0f} {result.min_clearance_m:6.1f}"
          f"  {result.chain.solver:10} {writes:5.2f}")
    return cold_cpu


def _keyview(label: str, planner, scene, result, metres: float) -> str:
    """'wall/CPU' of ``planner`` replanning with a key view moved ``metres``, or 'n/a' (said why)."""
    try:
        moved, _ = _moved_keyview(scene, result, metres)
        _, wall, cpu = _timed(lambda: planner.plan(moved))
        return f"{wall:5.2f}/{cpu:5.2f}"
    except Exception as exc:  # a moved view may land somewhere unflyable: say so
        print(f"  ({label}: key view replan failed: {exc})", file=sys.stderr)
        return f"{'n/a':>11}"


def _warm_up(scenes: list) -> float:
    """Plan the smallest listed scene, and the first with terrain, once and untimed: the rows then
    measure planning, not the imports and first calls a process pays once (terrain code loads
    scipy.ndimage on first use, so the terrain row, run first, paid for both). Returns seconds."""
    from planner.cache import flush_writes
    from planner.pipeline import Planner

    t = time.perf_counter()
    first = [min(scenes, key=lambda s: len(s.structures))]
    first += [s for s in scenes if s.terrain is not None and s is not first[0]][:1]
    with tempfile.TemporaryDirectory() as cache:
        os.environ["FLYBY_CACHE_DIR"] = cache
        for scene in first:
            Planner().plan(scene)
        flush_writes()
    return time.perf_counter() - t


def run(paths: list[Path]) -> None:
    from planner.io import load_scene
    from planner.pipeline import freeze_imports

    freeze_imports()  # as the studio and `flyby plan` do

    header = (f"{'scene':22} {'lm':>3} {'bldg':>5} {'field':>6} {'moves':>6} {'trans':>6} {'chain':>6} "
              f"{'cold':>11} {'restart':>11} {'keyview':>11} {'restart kv':>11} {'length':>7} {'clear':>6}  {'solver':10} writes")
    print(f"load average at start: {os.getloadavg()[0]:.1f} (2 cores)")
    scenes = [load_scene(path) for path in paths]
    print(f"warm-up (untimed rows): {_warm_up(scenes):.1f} s")
    print(header)
    print("-" * len(header))
    ratios = []
    for path, scene in zip(paths, scenes):
        cold = _row(path.stem, scene)
        if scene.terrain is not None:  # the same scene on flat ground, for the cost of terrain
            flat = _row(f"{path.stem} (flat)", scene.with_terrain(None))
            ratios.append(f"{path.stem}: terrain / flat cold CPU = {cold / flat:.2f}")
    print(f"\nseconds, wall/CPU; stages of the cold plan (wall); 'cold' = empty cache, 'restart' = a new "
          "Planner\nwith fields, moves and transitions on disk, 'keyview' = the cold plan's Planner replanning after "
          "one key view\nmoved 5 m (an edit in a studio session), 'restart kv' = the restarted Planner's first "
          "such edit (7 m);\n'writes' = the cold plan's disk-cache writes finishing in the background after it "
          "(waited for before the edit);\n'(flat)' = the scene without its elevation model."
          f"\nload average at end: {os.getloadavg()[0]:.1f}. "
          "Paper (Table 1): field 5-10 min, local moves 15-50 s, global 10-38 s per scene.")
    for line in ratios:
        print(line)


if __name__ == "__main__":
    names = sys.argv[1:]
    chosen = [SCENES / f"{n}.geojson" for n in names] if names else sorted(SCENES.glob("*.geojson"))
    run(chosen)
