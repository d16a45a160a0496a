"""A flight's shots: per-move fractions and medians, camera rates, transitions (plan.json ``shots``).

Frames are taken evenly in time (``FPS``), as a video would hold them, so every statistic is a
share of screen time: a slow stretch of a move counts as much as it is watched. The camera's
heading and tilt rates use every trajectory sample, weighted by the time each lasts, so that a
short fast turn between two frames is not missed.

During a transition the frames are measured for the landmark just left and the one approached
(either may be missing before the first move and after the last); a frame has "a landmark in
shot" when either is.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from planner.shots.frames import Frames, ShotMeter
from planner.scene import Scene

FPS = 2.0  # frames measured per second of flight
TRANSITION = "transition"
MOVE_PREFIX = "move:"


@dataclass(frozen=True)
class Run:
    """A stretch of consecutive trajectory samples with one segment label, [start, stop)."""

    landmark: str | None  # None for a transition
    start: int
    stop: int


def runs(segment: np.ndarray) -> list[Run]:
    """The moves and transitions of a trajectory, in flight order."""
    seg = np.asarray(segment).astype(str)
    if len(seg) == 0:
        return []
    cuts = np.flatnonzero(seg[1:] != seg[:-1]) + 1
    starts, stops = np.r_[0, cuts], np.r_[cuts, len(seg)]
    return [Run(label[len(MOVE_PREFIX):] if label.startswith(MOVE_PREFIX) else None, int(a), int(b))
            for label, a, b in zip(seg[starts], starts, stops)]


def frame_samples(t_s: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Indices of the trajectory samples nearest to frames taken every 1/fps seconds."""
    t = np.asarray(t_s, float)
    times = np.arange(t[0], t[-1] + 1e-9, 1.0 / fps)
    idx = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    return np.where(times - t[idx - 1] < t[idx] - times, idx - 1, idx)


def weighted_quantile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    """The q-quantile of values where each counts with its weight (time, for rates)."""
    order = np.argsort(values)
    v, w = np.asarray(values, float)[order], np.asarray(weights, float)[order]
    cum = np.cumsum(w)
    if len(v) == 0 or cum[-1] <= 0:
        return float("nan")
    return float(v[min(np.searchsorted(cum, q * cum[-1]), len(v) - 1)])


def camera_rates(heading_deg: np.ndarray, tilt_deg: np.ndarray, t_s: np.ndarray) -> dict[str, float]:
    """Heading and tilt rates (deg/s): time-weighted p95 and maximum."""
    dt = np.diff(np.asarray(t_s, float))
    ok = dt > 1e-9
    out = {}
    for name, angle in (("heading", np.unwrap(np.asarray(heading_deg, float), period=360.0)),
                        ("tilt", np.asarray(tilt_deg, float))):
        rate = np.abs(np.diff(angle))[ok] / dt[ok]
        out[f"{name}_rate_p95_deg_s"] = weighted_quantile(rate, dt[ok], 0.95)
        out[f"{name}_rate_max_deg_s"] = float(rate.max()) if len(rate) else 0.0
    return out


def summarise(frames: Frames, seconds: float) -> dict[str, float | int | None]:
    """Fractions and medians of one landmark's move frames."""
    occ = frames.occlusion[np.isfinite(frames.occlusion)]
    return {
        "frames": int(len(frames.crop)),
        "duration_s": seconds,
        "crop_median": _stat(np.median, frames.crop),
        "coverage_median": _stat(np.median, frames.coverage),
        "centred_fraction": _stat(np.mean, frames.centred),
        "in_shot_fraction": _stat(np.mean, frames.in_shot),
        "occlusion_mean": _stat(np.mean, occ),
        "occlusion_median": _stat(np.median, occ),
    }


def measure_flight(scene: Scene, positions_m: np.ndarray, heading_deg: np.ndarray, tilt_deg: np.ndarray,
                   segment: np.ndarray, t_s: np.ndarray, *, fps: float = FPS,
                   meter: ShotMeter | None = None) -> dict[str, dict]:
    """The ``shots`` section of plan.json: {landmark: move statistics, "flight": flight statistics}."""
    pos = np.asarray(positions_m, float).reshape(-1, 3)
    heading, tilt, t = (np.asarray(a, float) for a in (heading_deg, tilt_deg, t_s))
    meter = meter or ShotMeter(scene, pos)
    picked = frame_samples(t, fps)
    out: dict[str, dict] = {}
    move_crops: list[np.ndarray] = []
    seen_in_transition, transition_frames = 0, 0
    for run, before, after in _with_neighbours(runs(segment)):
        idx = picked[(picked >= run.start) & (picked < run.stop)]
        if run.landmark is not None:
            frames = meter.frames(run.landmark, pos[idx], heading[idx], tilt[idx])
            out[run.landmark] = summarise(frames, float(t[run.stop - 1] - t[run.start]))
            move_crops.append(frames.crop)
            continue
        seen = np.zeros(len(idx), bool)
        for name in {n for n in (before, after) if n is not None}:
            seen |= meter.in_shot(name, pos[idx], heading[idx], tilt[idx])
        seen_in_transition += int(seen.sum())
        transition_frames += len(idx)
    crops = np.concatenate(move_crops) if move_crops else np.empty(0)
    out["flight"] = {
        "frames": int(len(picked)),
        "fps": fps,
        "crop_median": _stat(np.median, crops),
        "transition_in_shot_fraction": seen_in_transition / transition_frames if transition_frames else None,
        **camera_rates(heading, tilt, t),
    }
    return out


def _with_neighbours(found: list[Run]) -> Iterator[tuple[Run, str | None, str | None]]:
    """Each run with the landmark of the move before and after it (None at the ends)."""
    for i, run in enumerate(found):
        before = found[i - 1].landmark if i > 0 else None
        after = found[i + 1].landmark if i + 1 < len(found) else None
        yield run, before, after


def _stat(fn, values: np.ndarray) -> float | None:
    """fn(values) as a float; None (JSON null) when there is nothing to summarise."""
    values = np.asarray(values, float)
    return float(fn(values)) if len(values) else None


@dataclass(frozen=True)
class Bar:
    """What a videographer accepts (issue 10, item 2); ``coverage`` moves with the shot size."""

    crop_move: float = 0.25  # median crop of each move
    crop_all: float = 0.20  # median crop over all moves
    coverage: tuple[float, float] = (0.05, 0.50)  # median coverage of each move
    centred: float = 0.95  # share of a move's frames
    in_shot: float = 0.95
    occlusion: float = 0.10  # mean over a move
    transition_in_shot: float = 0.60  # share of transition time
    rate_p95_deg_s: float = 20.0
    rate_max_deg_s: float = 30.0


def shortfalls(shots: dict[str, dict], bar: Bar = Bar()) -> list[str]:
    """Every way the ``shots`` of a plan miss ``bar``, one readable line each (empty: it meets it)."""
    out = []

    def check(name: str, key: str, value: float | None, ok: bool, limit: str) -> None:
        if value is not None and not ok:
            out.append(f"{name}: {key} {value:.3f} (wanted {limit})")

    lo, hi = bar.coverage
    for name, s in shots.items():
        if name == "flight" or s.get("crop_median") is None:
            continue
        check(name, "median crop", s["crop_median"], s["crop_median"] <= bar.crop_move, f"<= {bar.crop_move:g}")
        cov = s["coverage_median"]
        check(name, "median coverage", cov, lo <= cov <= hi, f"{lo:g}-{hi:g}")
        check(name, "centred", s["centred_fraction"], s["centred_fraction"] >= bar.centred, f">= {bar.centred:g}")
        check(name, "in shot", s["in_shot_fraction"], s["in_shot_fraction"] >= bar.in_shot, f">= {bar.in_shot:g}")
        occ = s.get("occlusion_mean")
        check(name, "mean occlusion", occ, occ is None or occ <= bar.occlusion, f"<= {bar.occlusion:g}")
    f = shots.get("flight", {})
    check("flight", "median crop", f.get("crop_median"), (f.get("crop_median") or 0.0) <= bar.crop_all,
          f"<= {bar.crop_all:g}")
    share = f.get("transition_in_shot_fraction")
    check("flight", "landmark in shot during transitions", share, (share or 0.0) >= bar.transition_in_shot,
          f">= {bar.transition_in_shot:g}")
    for angle in ("heading", "tilt"):
        for stat, limit in (("p95", bar.rate_p95_deg_s), ("max", bar.rate_max_deg_s)):
            value = f.get(f"{angle}_rate_{stat}_deg_s")
            check("flight", f"{angle} rate {stat}", value, (value or 0.0) <= limit + 1e-6, f"<= {limit:g} deg/s")
    return out


COLUMNS = (("crop_median", "crop", "{:.2f}"), ("coverage_median", "cover", "{:.2f}"),
           ("centred_fraction", "centred", "{:.0%}"), ("in_shot_fraction", "in shot", "{:.0%}"),
           ("occlusion_mean", "occl", "{:.0%}"), ("duration_s", "time", "{:.0f} s"))


def shots_table(shots: dict[str, dict]) -> str:
    """The ``shots`` section as a small markdown table, one row per landmark, then the flight line."""
    rows = [["landmark", *(c[1] for c in COLUMNS)], ["---"] * (len(COLUMNS) + 1)]
    for name, stats in shots.items():
        if name != "flight":
            rows.append([name, *(_fmt(fmt, stats.get(key)) for key, _, fmt in COLUMNS)])
    width = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["| " + " | ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, width)))
             + " |" for r in rows]
    lines[1] = "|" + "|".join("-" * (w + 2) for w in width) + "|"
    f = shots.get("flight", {})
    lines.append(f"all moves: crop median {_fmt('{:.2f}', f.get('crop_median'))}; landmark in shot "
                 f"{_fmt('{:.0%}', f.get('transition_in_shot_fraction'))} of transition time; heading rate "
                 f"p95 {_fmt('{:.1f}', f.get('heading_rate_p95_deg_s'))} / max "
                 f"{_fmt('{:.1f}', f.get('heading_rate_max_deg_s'))} deg/s; tilt rate p95 "
                 f"{_fmt('{:.1f}', f.get('tilt_rate_p95_deg_s'))} / max {_fmt('{:.1f}', f.get('tilt_rate_max_deg_s'))} deg/s")
    return "\n".join(lines)


def _fmt(fmt: str, value: float | None) -> str:
    return "-" if value is None or not np.isfinite(value) else fmt.format(value)
