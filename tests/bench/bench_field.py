"""Benchmark of planner.field.quality: view quality fields of every sample scene, cold and from cache.

Run as ``python -m tests.bench.bench_field``. For each landmark of ``scenes/*.geojson`` (and of a
synthetic 5-landmark city with 250 obstacles, the performance target's case) it prints the
voxel count, the cold time (empty disk cache), the cached time and voxels per second, then the
per-scene totals against the target: all fields of a 5-landmark scene in <= 5 s cold and
<= 0.2 s from cache. The CPU time is printed too: on a shared machine the wall time also counts
other people's processes (the load average is printed first).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from shapely.geometry import Point, box

SCENES = Path(__file__).resolve().parents[2] / "scenes"
TARGET_COLD_S, TARGET_CACHED_S = 5.0, 0.2


def synthetic_city(seed: int = 0):
    """Five landmarks 20-80 m tall with 20-150 m footprints among 250 obstacle blocks."""
    from planner.scene import GeoOrigin, Role, Scene, Structure

    rng = np.random.default_rng(seed)
    landmarks = [
        Structure(box(-10, -10, 10, 10), 80.0, name="Needle"),
        Structure(box(-75, -40, 75, 40), 20.0, name="Hall"),
        Structure(Point(0, 0).buffer(30, quad_segs=12), 45.0, name="Drum"),
        Structure(box(-25, -15, 25, 15), 60.0, name="Slab"),
        Structure(box(-35, -35, 35, 35), 30.0, name="Block"),
    ]
    centres = [(0, 0), (400, 0), (0, 400), (400, 400), (200, 200)]
    structures = [Structure(_moved(s.footprint, c), s.height_m, role=Role.LANDMARK, group=s.name, name=s.name)
                  for s, c in zip(landmarks, centres)]
    taken = [_moved(s.footprint, c).buffer(30) for s, c in zip(landmarks, centres)]
    while len(structures) < 255:
        x, y = rng.uniform(-200, 600, 2)
        w, d = rng.uniform(12, 30, 2)
        fp = box(x, y, x + w, y + d)
        if any(fp.intersects(t) for t in taken):
            continue
        taken.append(fp.buffer(4))
        structures.append(Structure(fp, float(rng.uniform(8, 45)), name=f"b{len(structures)}"))
    return Scene(structures=tuple(structures), origin=GeoOrigin(47.0, 8.0), name="synthetic city")


def _moved(poly, c):
    from shapely.affinity import translate

    return translate(poly, *c)


def _scenes():
    from planner.io import load_scene

    for path in sorted(SCENES.glob("*.geojson")):
        yield path.stem, load_scene(path)
    yield "synthetic_city", synthetic_city()


def bench_scene(name: str, scene) -> tuple[int, float, float, float]:
    """Print one row per landmark; return (landmarks, cold s, cached s, cold CPU s) totals."""
    from planner.field import quality
    from planner.safety import Safety

    wall, cpu = time.perf_counter(), time.process_time()
    safety = Safety.of(scene)
    cold_total, cached_total = time.perf_counter() - wall, 0.0
    for lm in scene.landmarks:
        t = time.perf_counter()
        field = quality.compute_field(scene, lm.name, safety)
        cold = time.perf_counter() - t
        t = time.perf_counter()
        quality.compute_field(scene, lm.name, safety)
        cached = time.perf_counter() - t
        cold_total, cached_total = cold_total + cold, cached_total + cached
        n = int(field.inside.sum())
        print(f"{name:22s} {lm.name[:26]:26s} {n:7d} {field.voxel_m:6.1f} {cold:8.2f} {cached * 1e3:9.1f} "
              f"{n / cold:10.0f}")
    return len(scene.landmarks), cold_total, cached_total, time.process_time() - cpu


def main() -> int:
    load = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["FLYBY_CACHE_DIR"] = tmp  # cold means an empty cache; never the user's own
        print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
        print(f"{'scene':22s} {'landmark':26s} {'voxels':>7s} {'vox m':>6s} {'cold s':>8s} {'cached ms':>9s} "
              f"{'voxels/s':>10s}")
        totals = [(name, *bench_scene(name, scene)) for name, scene in _scenes()]
    print("\nper scene (cold includes building the no-fly zones once):")
    print(f"{'scene':22s} {'landmarks':>9s} {'cold s':>8s} {'cpu s':>7s} {'cached s':>9s}  target")
    ok = True
    for name, count, cold, cached, cpu in totals:
        verdict = ""
        if count == 5:
            met = cold <= TARGET_COLD_S and cached <= TARGET_CACHED_S
            ok &= met
            verdict = "met" if met else f"MISSED (<= {TARGET_COLD_S:g} s cold, <= {TARGET_CACHED_S:g} s cached)"
        print(f"{name:22s} {count:9d} {cold:8.2f} {cpu:7.2f} {cached:9.3f}  {verdict}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
