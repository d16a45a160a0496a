"""Benchmark of the shots: our plan against the flight any Litchi user builds, one orbit per landmark.

Run: ``python -m tests.bench.bench_shots [SCENE ...] [--storyboards DIR]`` (scene stems of
``scenes/`` or ``real_london``, ``real_nyc``), or ``--plans DIR`` to measure plans written
earlier (``DIR/<scene>/plan.json``, e.g. by an older version; only the trajectory is read).
Prints a markdown table per scene kind; the paper's videos show each landmark whole or nearly
whole (issue 10's bar: median crop <= 0.25 per move and <= 0.20 over a plan, median coverage
0.05-0.50, centred and in shot in >= 95 % of the frames, mean occlusion <= 10 %, a landmark in
shot for >= 60 % of the transition time, heading and tilt rate p95 <= 20 deg/s, max <= 30).

The baseline, visited in our plan's order: from the start view climb to a safe altitude, fly
straight to each landmark, orbit it once at the smallest radius whose whole circle keeps the
landmark inside the frame (looking at its centre, from just above its top, or the ceiling) and
is flyable, then on to the next and to the end view. Safe altitude of a leg: above every no-fly
zone it crosses (at most the ceiling; a leg that cannot clear is flown anyway and marked unsafe).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import shapely

from planner import shortfalls
from tests.shared import REAL

SCENES = Path(__file__).resolve().parents[2] / "scenes"
# The real files name no landmarks: these are filmed (Delft's LoD1 town is 8 m high at most,
# below the lowest flight altitude: nothing to film there).
REAL_SCENES = {
    "real_london": ("london_city_thames__london.osm.pbf", ("St Paul's Cathedral", "One London Wall")),
    "real_nyc": ("nyc_west_village__nyc.osm.pbf", ("Superior Ink", "St. Veronica's Church")),
}
ORBIT_SAMPLES_M = 1.0  # spacing of the baseline's samples, like the planner's trajectories
ORBIT_MAX_CROP = 0.02


def load(name: str):
    """A bench scene by stem, with start and end views (real files: the landmarks marked)."""
    from planner.io import load_scene
    from planner.io.names import mark_landmarks
    from planner.pipeline import with_default_views

    if name in REAL_SCENES:
        file, landmarks = REAL_SCENES[name]
        scene, _ = mark_landmarks(load_scene(REAL / file), landmarks, "bench")
    else:
        scene = load_scene(SCENES / f"{name}.geojson")
    return with_default_views(scene)


# ---- the orbit-per-landmark baseline -------------------------------------------------------------


@dataclass(frozen=True)
class Path3:
    """A densely sampled camera path with its segment labels (and times, once it has them)."""

    positions_m: np.ndarray
    heading_deg: np.ndarray
    tilt_deg: np.ndarray
    segment: np.ndarray
    t_s: np.ndarray | None = None


def _line(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(1, math.ceil(np.linalg.norm(b - a) / ORBIT_SAMPLES_M))
    return a + np.linspace(0.0, 1.0, n + 1)[:-1, None] * (b - a)


def orbit(scene, safety, meter, name: str) -> np.ndarray | None:
    """Circle (K,3) around a landmark: the smallest radius at which a flyable circle, at one of a
    few altitudes from just above the landmark's top to the ceiling, frames it whole."""
    from planner.field.camera import look_at
    from planner.field.saliency import landmark_size_m, landmark_structures

    members = landmark_structures(scene, name)
    centre = meter.centre(name)
    _, height = landmark_size_m(members)
    st = scene.settings
    lo, hi = st.floor_m + 1.0, st.ceiling_m - 1.0
    heights = sorted({min(max(z, lo), hi) for z in (height + 5.0, height + st.safety_radius_m + 2.0,
                                                     (height + st.safety_radius_m + st.ceiling_m) / 2, hi)})
    corners = shapely.get_coordinates([s.footprint for s in members])
    radius = float(np.max(np.hypot(*(corners - centre[:2]).T))) + 2.0
    for _ in range(40):
        k = max(36, math.ceil(2 * math.pi * radius / ORBIT_SAMPLES_M))
        a = np.linspace(0.0, 2 * math.pi, k, endpoint=False)
        for z in heights:
            ring = np.c_[centre[0] + radius * np.sin(a), centre[1] - radius * np.cos(a), np.full(k, z)]
            if not safety.polyline_clear(np.vstack([ring, ring[:1]])):
                continue
            probe = ring[:: max(1, k // 72)]
            heading, tilt = look_at(probe, centre)
            if meter.frames(name, probe, heading, tilt).crop.max() <= ORBIT_MAX_CROP:
                return ring
        radius *= 1.1
    return None


def safe_altitude(safety, a: np.ndarray, b: np.ndarray) -> float:
    """Just above every no-fly zone the leg a-b crosses in plan, at most the ceiling."""
    line = shapely.LineString([a[:2], b[:2]])
    hit = safety.tree.query(line, predicate="intersects")
    top = float(safety.tops[hit].max()) + 2.0 if len(hit) else safety.floor_m
    return min(max(top, a[2], b[2], safety.floor_m), safety.ceiling_m)


def orbit_baseline(scene, order: tuple[str, ...], safety, meter) -> tuple[Path3, bool]:
    """The baseline path through ``order`` and whether every sample and leg of it is flyable."""
    from planner.field.camera import look_at

    req = scene.request
    points, labels, looks = [], [], []
    here = req.start.xyz
    stops = [(name, orbit(scene, safety, meter, name)) for name in order]
    for name, ring in [*stops, (None, None)]:
        target = req.end.xyz if ring is None else ring[0]
        alt = safe_altitude(safety, here, target)
        for a, b in ((here, np.r_[here[:2], alt]), (np.r_[here[:2], alt], np.r_[target[:2], alt]),
                     (np.r_[target[:2], alt], target)):
            seg = _line(a, b)
            points.append(seg)
            labels += ["transition"] * len(seg)
            looks.append(None)
        if ring is not None:
            points.append(ring)
            labels += [f"move:{name}"] * len(ring)
            looks.append(meter.centre(name))
            here = ring[0]
    points.append(req.end.xyz[None])
    labels.append("transition")
    looks.append(None)
    pos = np.vstack(points)
    heading, tilt = np.empty(len(pos)), np.full(len(pos), -15.0)
    start = 0
    for seg, look in zip(points, looks):
        idx = slice(start, start + len(seg))
        if look is not None:
            heading[idx], tilt[idx] = look_at(seg, look)
        else:  # a Litchi leg: the camera looks where the drone goes
            d = np.diff(np.vstack([seg, pos[min(start + len(seg), len(pos) - 1)]]), axis=0)
            flat = np.hypot(d[:, 0], d[:, 1]) > 1e-6
            heading[idx] = np.where(flat, np.degrees(np.arctan2(d[:, 0], d[:, 1])), np.nan)
        start += len(seg)
    heading = _fill(heading)
    heading[-1], tilt[-1] = req.end.heading_deg, req.end.tilt_deg
    ok = all(r is not None for _, r in stops) and safety.polyline_clear(pos)
    return Path3(pos, (heading + 180.0) % 360.0 - 180.0, tilt, np.array(labels)), ok


def _fill(a: np.ndarray) -> np.ndarray:
    """NaNs (vertical climbs) take the last defined value, the first defined one at the start."""
    idx = np.where(np.isfinite(a), np.arange(len(a)), -1)
    np.maximum.accumulate(idx, out=idx)
    first = np.flatnonzero(np.isfinite(a))
    return np.where(idx >= 0, a[np.maximum(idx, 0)], a[first[0]] if len(first) else 0.0)


# ---- measuring ------------------------------------------------------------------------------------


def row(scene_name: str, method: str, shots: dict, length_m: float, duration_s: float, safe: bool) -> str:
    """One markdown table row: worst landmark per metric, the flight's numbers."""
    lms = {k: v for k, v in shots.items() if k != "flight" and v.get("crop_median") is not None}
    f = shots["flight"]

    def worst(key, fn):
        values = [v[key] for v in lms.values() if v.get(key) is not None]
        return fn(values) if values else float("nan")

    cover = f"{worst('coverage_median', min):.2f}-{worst('coverage_median', max):.2f}"
    return (f"| {scene_name} | {method} | {f['crop_median']:.2f} | {worst('crop_median', max):.2f} | {cover} | "
            f"{worst('centred_fraction', min):.0%} | {worst('in_shot_fraction', min):.0%} | "
            f"{worst('occlusion_mean', max):.0%} | {_pct(f['transition_in_shot_fraction'])} | "
            f"{f['heading_rate_p95_deg_s']:.0f}/{f['heading_rate_max_deg_s']:.0f} | "
            f"{f['tilt_rate_p95_deg_s']:.0f}/{f['tilt_rate_max_deg_s']:.0f} | {length_m:.0f} | "
            f"{duration_s / 60:.1f} | {'yes' if safe else 'NO'} | {len(shortfalls(shots)) or 'met'} |")


def _pct(v) -> str:
    return "-" if v is None else f"{v:.0%}"


HEADER = ("| scene | flight | crop (all) | crop (worst) | coverage | centred (min) | in shot (min) | "
          "occlusion (max) | trans. in shot | heading p95/max | tilt p95/max | length m | min | safe | bar |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")


def bench(names: list[str], storyboards: Path | None) -> None:
    from planner.flight.timelaw import compute_flight
    from planner.flight.trajectory import Trajectory
    from planner.pipeline import Planner
    from planner.safety import Safety
    from planner.shots import ShotMeter
    from planner.shots.storyboard import film

    print(HEADER)
    misses: dict[str, list[str]] = {}
    for name in names:
        scene = load(name)
        t0 = time.perf_counter()
        result = Planner().plan(scene)
        planned_s = time.perf_counter() - t0
        flight = compute_flight(result.trajectory, scene.settings)
        t0 = time.perf_counter()
        ours = film(scene, flight.trajectory)
        filmed_s = time.perf_counter() - t0
        safety = Safety.of(scene)
        print(row(name, "ours", ours.shots, flight.distance_m, flight.duration_s,
                  safety.polyline_clear(flight.trajectory.positions_m)), flush=True)
        misses[name] = shortfalls(ours.shots)
        path, ok = orbit_baseline(scene, result.landmarks, safety, ShotMeter(scene))
        base = compute_flight(Trajectory(path.positions_m, path.heading_deg, path.tilt_deg, path.segment),
                              scene.settings)
        orbits = film(scene, base.trajectory)
        print(row(name, "orbits", orbits.shots, base.distance_m, base.duration_s, ok), flush=True)
        print(f"  ({name}: planned in {planned_s:.1f} s, shots and storyboard in {filmed_s:.1f} s)",
              file=sys.stderr)
        if storyboards:
            storyboards.mkdir(parents=True, exist_ok=True)
            for tag, filmed in (("ours", ours), ("orbits", orbits)):
                cv2.imwrite(str(storyboards / f"{name}-{tag}.png"), filmed.storyboard[..., ::-1])
    _footer(misses)


def review_plans(folder: Path, scenes: Path | None, storyboards: Path | None) -> None:
    """Measure DIR/<scene>/plan.json files (e.g. planned by an older version)."""
    from planner.io import load_scene
    from planner.safety import Safety
    from planner.shots.storyboard import film

    print(HEADER)
    misses: dict[str, list[str]] = {}
    for plan in sorted(folder.glob("*/plan.json")):
        name = plan.parent.name
        own = scenes / f"{name}.geojson" if scenes else None
        scene = load_scene(own) if own and own.exists() else load(name)
        traj = json.loads(plan.read_text())["trajectory"]
        t = np.asarray(traj["t_s"], float)
        path = Path3(*(np.asarray(traj[k], float) for k in ("positions_m", "heading_deg", "tilt_deg")),
                     np.asarray(traj["segment"], str), t)
        filmed = film(scene, path)
        length = float(np.linalg.norm(np.diff(path.positions_m, axis=0), axis=1).sum())
        print(row(name, plan.parent.parent.name, filmed.shots, length, float(t[-1] - t[0]),
                  Safety.of(scene).polyline_clear(path.positions_m)), flush=True)
        misses[name] = shortfalls(filmed.shots)
        if storyboards:
            storyboards.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(storyboards / f"{name}.png"), filmed.storyboard[..., ::-1])
    _footer(misses)


def _footer(misses: dict[str, list[str]]) -> None:
    print("\ncrop: median share of the landmark's silhouette outside the frame, over all move frames "
          "and for the worst landmark; coverage: the landmarks' median shares of the frame (lowest-highest); "
          "centred, in shot: share of a move's frames, for the worst landmark; occlusion: the worst "
          "landmark's mean; trans. in shot: share of transition time with the landmark left or "
          "approached in shot; rates in deg/s; min: flight minutes. Issue 10's bar: crop <= 0.20 (all) "
          "and <= 0.25 (each), coverage 0.05-0.50, centred and in shot >= 95 %, occlusion <= 10 %, "
          "transitions >= 60 %, rates p95 <= 20 and max <= 30; bar: how many of those the flight misses.")
    for name, found in misses.items():
        if found:
            print(f"\n{name} misses the bar: " + "; ".join(found))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenes", nargs="*", help="scene stems (default: every sample scene and the real ones)")
    p.add_argument("--plans", type=Path, help="measure DIR/<scene>/plan.json instead of planning")
    p.add_argument("--scene-dir", type=Path, help="with --plans: where <scene>.geojson files are looked up first")
    p.add_argument("--storyboards", type=Path, help="write each flight's storyboard PNG here")
    args = p.parse_args(argv)
    if args.plans:
        review_plans(args.plans, args.scene_dir, args.storyboards)
        return
    names = args.scenes or [f.stem for f in sorted(SCENES.glob("*.geojson"))] + \
        [n for n, (file, _) in REAL_SCENES.items() if (REAL / file).exists()]
    missing = [n for n, (file, _) in REAL_SCENES.items() if not (REAL / file).exists()]
    if missing and not args.scenes:
        print(f"(skipped {', '.join(missing)}: {REAL} is absent)", file=sys.stderr)
    bench(names, args.storyboards)


if __name__ == "__main__":
    main()
