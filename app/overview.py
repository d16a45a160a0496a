"""The top-down overview picture of a plan, like the paper's Fig. 1 and 2 (OpenCV drawing)."""

from __future__ import annotations

import cv2
import numpy as np

from planner import PlanResult, Role, Scene

GREY, RED, YELLOW, BLUE = (170, 170, 170), (40, 40, 210), (0, 215, 255), (220, 120, 30)
ORANGE, BROWN, DARK, WHITE = (0, 140, 255), (30, 70, 130), (40, 40, 40), (255, 255, 255)


def render_overview(scene: Scene, result: PlanResult, size_px: int = 1400) -> np.ndarray:
    """BGR image: obstacles grey, landmarks red, candidates yellow, the flight highlighted."""
    pts = [result.trajectory.positions_m[:, :2]]
    pts += [m.positions_m[:, :2] for ms in result.moves.values() for m in ms.candidates]
    for name in result.landmarks:
        x0, y0, x1, y1 = scene.landmark_footprint(name).bounds
        pts.append(np.array([[x0, y0], [x1, y1]]))
    lo, hi = np.min([p.min(axis=0) for p in pts], axis=0), np.max([p.max(axis=0) for p in pts], axis=0)
    pad = 0.08 * max(hi - lo)
    lo, hi = lo - pad, hi + pad
    scale = (size_px - 1) / max(hi - lo)
    w, h = int((hi - lo)[0] * scale) + 1, int((hi - lo)[1] * scale) + 1
    img = np.full((h, w, 3), 250, np.uint8)

    def px(xy: np.ndarray) -> np.ndarray:
        p = (np.asarray(xy)[:, :2] - lo) * scale
        return np.stack([p[:, 0], h - 1 - p[:, 1]], axis=1).round().astype(np.int32)

    for s in scene.structures:
        colour = {Role.LANDMARK: RED, Role.OBSTACLE: GREY, Role.IGNORED: (225, 215, 200)}[s.role]
        for poly in getattr(s.footprint, "geoms", [s.footprint]):
            cv2.fillPoly(img, [px(np.asarray(poly.exterior.coords))], colour, cv2.LINE_AA)
    for ms in result.moves.values():
        for m in ms.candidates:
            cv2.polylines(img, [px(m.positions_m)], False, YELLOW, 2, cv2.LINE_AA)
    traj = result.trajectory
    seg = np.asarray(traj.segment)
    pos = px(traj.positions_m)
    breaks = np.flatnonzero(seg[1:] != seg[:-1]) + 1
    for a, b in zip(np.r_[0, breaks], np.r_[breaks, len(seg)]):
        colour = BLUE if seg[a] == "transition" else ORANGE
        cv2.polylines(img, [pos[max(a - 1, 0):b]], False, colour, 4, cv2.LINE_AA)
    for label, p in (("start", traj.positions_m[0]), ("end", traj.positions_m[-1])):
        c = tuple(int(v) for v in px(p[None])[0])
        cv2.circle(img, c, 11, BROWN, -1, cv2.LINE_AA)
        cv2.putText(img, label, (c[0] + 14, c[1] + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.8, DARK, 2, cv2.LINE_AA)
    for i, name in enumerate(result.landmarks):
        c = scene.landmark_footprint(name).centroid
        q = tuple(int(v) for v in px(np.array([[c.x, c.y]]))[0])
        cv2.putText(img, f"{i + 1}. {name}", (q[0] + 8, q[1] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.7, DARK, 2,
                    cv2.LINE_AA)
    _legend(img, scene, result, scale)
    return img


def _legend(img: np.ndarray, scene: Scene, result: PlanResult, scale: float) -> None:
    rows = [(RED, "landmark"), (GREY, "obstacle"), (YELLOW, "candidate moves"),
            (ORANGE, "chosen moves"), (BLUE, "transitions")]
    x, y = 16, 16
    cv2.rectangle(img, (x - 8, y - 8), (x + 250, y + 30 * len(rows) + 60), WHITE, -1)
    for k, (colour, text) in enumerate(rows):
        cv2.line(img, (x, y + 30 * k + 10), (x + 40, y + 30 * k + 10), colour, 6)
        cv2.putText(img, text, (x + 52, y + 30 * k + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.6, DARK, 1, cv2.LINE_AA)
    bar_m = 10 ** np.floor(np.log10(200 / scale))
    y0 = y + 30 * len(rows) + 20
    cv2.line(img, (x, y0), (x + int(bar_m * scale), y0), DARK, 3)
    cv2.putText(img, f"{bar_m:g} m", (x, y0 + 26), cv2.FONT_HERSHEY_SIMPLEX, 0.6, DARK, 1, cv2.LINE_AA)
    if scene.attribution:
        cv2.putText(img, scene.attribution[:90], (10, img.shape[0] - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    DARK, 1, cv2.LINE_AA)


def write_overview(path: str, scene: Scene, result: PlanResult) -> None:
    if not cv2.imwrite(path, render_overview(scene, result)):
        raise OSError(f"could not write {path}")
