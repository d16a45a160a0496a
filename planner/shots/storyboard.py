"""The storyboard: drone camera frames of a flight at a glance, each with its shot metrics.

One row per move in visiting order: the transition that leads into it (its middle frame), then
``PER_MOVE`` frames evenly over the move (at the middle of each sixth, so no row repeats the
frame at a move's ends). The transition after the last move gets a row of its own. Captions give
the landmark, the flight time and the landmark's crop and coverage, so that a bad framing is seen
and named in the same place. A transition frame is measured against whichever of the landmark
it leaves and the one it approaches it frames best, and its caption names that landmark.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from planner.scene import Pose, Scene
from planner.shots.frames import ShotMeter, scene_meter
from planner.shots.picture import DronePicture
from planner.shots.report import measure_flight, runs

PER_MOVE = 6
WIDTH = 320  # pixels per frame
CAPTION_PX = 38
_BACKGROUND = (32, 34, 38)
_TEXT = (235, 235, 235)
_WARN = (255, 170, 90)  # captions of frames that crop more than CROP_WARN
CROP_WARN = 0.25


@dataclass(frozen=True)
class Panel:
    """One storyboard frame: where it is in the grid and in the flight, and what it measures."""

    row: int
    col: int
    sample: int  # index of the trajectory sample shown
    t_s: float
    landmark: str | None  # the landmark measured: a move's; on a transition the end framed best
    title: str  # "Ocean Tower" or "to Ocean Tower" / "from Ocean Tower"
    crop: float = float("nan")
    coverage: float = float("nan")
    ends: tuple[str, ...] = ()  # a transition's landmarks (left, approached) that may be measured

    @property
    def caption(self) -> str:
        """Second caption line: time and metrics (on a transition, of which landmark)."""
        m, s = divmod(int(round(self.t_s)), 60)
        if self.landmark is None:
            return f"{m}:{s:02d}"
        which = f"{self.landmark}: " if self.ends else ""
        return f"{m}:{s:02d}  {which}crop {self.crop:.2f}  cover {self.coverage:.2f}"


def panels(segment: np.ndarray, t_s: np.ndarray, *, per_move: int = PER_MOVE) -> list[Panel]:
    """The storyboard's frames (without metrics), row by row."""
    t = np.asarray(t_s, float)
    found = runs(segment)
    out: list[Panel] = []
    row = 0
    for i, run in enumerate(found):
        if run.landmark is None:
            after = found[i + 1].landmark if i + 1 < len(found) else None
            before = found[i - 1].landmark if i > 0 else None
            ends = tuple(n for n in (before, after) if n is not None)
            if not ends:
                continue
            title = f"to {after}" if after else f"from {before}"
            out.append(Panel(row, 0, _nearest(t, run.start, run.stop, 0.5), 0.0, ends[-1], title, ends=ends))
            continue
        for k in range(per_move):
            out.append(Panel(row, 1 + k, _nearest(t, run.start, run.stop, (k + 0.5) / per_move), 0.0,
                             run.landmark, run.landmark))
        row += 1
    return [dataclasses.replace(p, t_s=float(t[p.sample])) for p in out]


def measured(panels_: list[Panel], meter: ShotMeter, positions_m: np.ndarray, heading_deg: np.ndarray,
             tilt_deg: np.ndarray) -> list[Panel]:
    """The panels with their landmark's crop and coverage (one vectorised call per landmark); a
    transition panel reports whichever of its ends it frames best (least cropped)."""
    asked = {(i, name) for i, p in enumerate(panels_) for name in (p.ends or (p.landmark,)) if name is not None}
    found: dict[tuple[int, str], tuple[float, float]] = {}
    for name in {n for _, n in asked}:
        which = sorted(i for i, n in asked if n == name)
        idx = np.array([panels_[i].sample for i in which])
        f = meter.frames(name, positions_m[idx], heading_deg[idx], tilt_deg[idx])
        found.update({(i, name): (float(c), float(v)) for i, c, v in zip(which, f.crop, f.coverage)})
    out = []
    for i, p in enumerate(panels_):
        options = [(found[(i, n)], n) for n in (p.ends or (p.landmark,)) if (i, n) in found]
        if options:
            (crop, coverage), name = min(options, key=lambda o: o[0][0])
            p = dataclasses.replace(p, landmark=name, crop=crop, coverage=coverage)
        out.append(p)
    return out


def render_storyboard(scene: Scene, positions_m: np.ndarray, heading_deg: np.ndarray, tilt_deg: np.ndarray,
                      segment: np.ndarray, t_s: np.ndarray, *, width: int = WIDTH,
                      meter: ShotMeter | None = None) -> tuple[np.ndarray, list[Panel]]:
    """The storyboard as an RGB image (H, W, 3), with the panels it shows."""
    pos = np.asarray(positions_m, float).reshape(-1, 3)
    heading, tilt = np.asarray(heading_deg, float), np.asarray(tilt_deg, float)
    shown = measured(panels(segment, t_s), meter or ShotMeter(scene, pos), pos, heading, tilt)
    picture = DronePicture(scene, width=width)
    cell_h = picture.height + CAPTION_PX
    rows = 1 + max((p.row for p in shown), default=-1)
    img = np.full((max(rows, 1) * cell_h, (1 + PER_MOVE) * width, 3), _BACKGROUND, np.uint8)
    for p in shown:
        x, y = p.col * width, p.row * cell_h
        pose = Pose(tuple(pos[p.sample]), float(heading[p.sample]), float(tilt[p.sample]))
        img[y:y + picture.height, x:x + width] = picture.render(pose, thirds=False)
        colour = _WARN if p.crop > CROP_WARN else _TEXT
        for k, text in enumerate((p.title, p.caption)):
            cv2.putText(img, text, (x + 6, y + picture.height + 15 + 16 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                        colour if k else _TEXT, 1, cv2.LINE_AA)
        cv2.rectangle(img, (x, y), (x + width - 1, y + cell_h - 1), _BACKGROUND, 2)
    return img, shown


class TimedPath(Protocol):
    """What :func:`film` reads of a trajectory with its time law (planner.flight's Trajectory)."""

    positions_m: np.ndarray
    heading_deg: np.ndarray
    tilt_deg: np.ndarray
    segment: np.ndarray
    t_s: np.ndarray


@dataclass(frozen=True, eq=False)
class Filmed:
    """A flight's shot metrics (plan.json ``shots``) and its storyboard."""

    shots: dict[str, dict]
    storyboard: np.ndarray  # RGB
    panels: list[Panel]


def film(scene: Scene, path: TimedPath, *, width: int = WIDTH) -> Filmed:
    """The shots and the storyboard of a timed flight, measured by the scene's meter: the one the
    move check used while planning it (same metrics as a meter of the flight's region), which
    builds its mesh of the whole scene the first time a flight is filmed."""
    views = (path.positions_m, path.heading_deg, path.tilt_deg, path.segment, path.t_s)
    meter = scene_meter(scene)
    shots = measure_flight(scene, *views, meter=meter)
    return Filmed(shots, *render_storyboard(scene, *views, width=width, meter=meter))


def _nearest(t: np.ndarray, start: int, stop: int, fraction: float) -> int:
    """The sample of [start, stop) nearest to ``fraction`` of the way through it in time."""
    target = t[start] + fraction * (t[stop - 1] - t[start])
    return start + int(np.argmin(np.abs(t[start:stop] - target)))
