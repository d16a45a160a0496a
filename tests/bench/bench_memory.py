"""Benchmark of a long editing session: one Planner, the start view moved EDITS times.

Run: ``python -m tests.bench.bench_memory [SCENE] [EDITS]`` (default sea_world, 500). Prints the
process's resident memory and the replan times as the edits go on, the memory cache's own byte
count and the disk cache folder's size. The planner's caches are LRU by bytes
(planner.cache.MemoryCache): the process should grow by less than 150 MB over 500 edits, with
replans as fast at the end as at the start. The folder stays within ``$FLYBY_CACHE_MAX_MB``
(300 MB by default; set it to a few MB to see it pruned within a short run).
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
MB = 2**20


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def folder_mb(folder: str) -> float:
    return sum(p.stat().st_size for p in Path(folder).glob("*.npz")) / MB


def moved_start(scene, k: int):
    """The start view moved around where it was, to a new place each edit (a gizmo drag)."""
    from planner.scene import Pose

    s = scene.request.start
    r = 5.0 + (k % 50) * 4.0
    a = k * 2.399963  # golden angle: no two edits alike
    xyz = np.array(s.xyz) + [r * np.cos(a), r * np.sin(a), 0.0]
    return scene.with_request(dataclasses.replace(scene.request, start=Pose(tuple(xyz), s.heading_deg,
                                                                            s.tilt_deg)))


def run(name: str, edits: int) -> None:
    from planner import cache as cache_module
    from planner.errors import FlybyError
    from planner.io import load_scene
    from planner.pipeline import Planner, freeze_imports

    with tempfile.TemporaryDirectory() as cache:
        os.environ["FLYBY_CACHE_DIR"] = cache
        scene = load_scene(SCENES / f"{name}.geojson")
        freeze_imports()  # as the studio does
        planner = Planner()
        planner.plan(scene)
        base = rss_mb()
        print(f"{name}: after the first plan {base:.0f} MB resident, cache {planner.memory.nbytes / MB:.0f} MB "
              f"(budget {planner.memory.budget_bytes / MB:.0f} MB); load {os.getloadavg()[0]:.1f}")
        header = (f"{'edits':>6} {'rss MB':>7} {'growth':>7} {'cache MB':>9} {'evicted':>8} {'disk MB':>8} "
                  f"{'wall s':>7} {'cpu s':>6}")
        print(header)
        print("-" * len(header))
        walls, cpus, failed = [], [], 0
        for k in range(1, edits + 1):
            t, c = time.perf_counter(), time.process_time()
            try:
                planner.plan(moved_start(scene, k))
            except FlybyError:
                failed += 1  # a start view moved into a building: the studio refuses it too
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
            if k % max(1, edits // 10) == 0 or k == edits:
                now = rss_mb()
                print(f"{k:6d} {now:7.0f} {now - base:7.0f} {planner.memory.nbytes / MB:9.0f} "
                      f"{planner.memory.evictions:8d} {folder_mb(cache):8.1f} {np.median(walls[-20:]):7.2f} "
                      f"{np.median(cpus[-20:]):6.2f}")
        print(f"\nreplan median wall / cpu: first 20 edits {np.median(walls[:20]):.2f} / {np.median(cpus[:20]):.2f} s,"
              f" last 20 {np.median(walls[-20:]):.2f} / {np.median(cpus[-20:]):.2f} s; {failed} edits refused; "
              f"load {os.getloadavg()[0]:.1f}")
        cache_module.flush_writes()  # before the folder goes
        print(f"disk cache {folder_mb(cache):.1f} MB, limit {cache_module.size_limit() / MB:g} MB")


if __name__ == "__main__":
    run(sys.argv[1] if len(sys.argv) > 1 else "sea_world", int(sys.argv[2]) if len(sys.argv) > 2 else 500)
