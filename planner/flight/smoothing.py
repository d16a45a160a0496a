"""One smooth trajectory from the chained moves and transition routes (paper §5.1, DESIGN §7).

The paper smooths each transition together with the two moves it joins. We do that for the
whole chain at once: the moves (sampled every 2 m) and the routes (every 6 m, corners kept) form
the control polygon of a single clamped quintic B-spline, so position, velocity and acceleration
are continuous at every join, the start and end views are hit exactly, and the smooth moves
are changed by centimetres. Route corners get cut by at most a few metres, which the routes'
margin absorbs; where the result still touches a no-fly zone, that route's control points are
densified (pulling the curve onto its safe polyline) and the check runs again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline

from planner.chain.routes import Route
from planner.chain.transitions import Node, TransitionCamera
from planner.errors import PlanningError
from planner.flight.trajectory import Trajectory
from planner.safety import Safety, Violation

DEGREE = 5
MOVE_STEP_M = 2.0
ROUTE_STEP_M = 6.0
SAMPLE_STEP_M = 0.5  # spacing of the output samples
REPAIRS = 4  # times a route's control spacing is halved before giving up


class SmoothingError(PlanningError):
    """The chain could not be smoothed safely; ``piece`` is the index of the culprit piece."""

    def __init__(self, message: str, piece: int):
        super().__init__(message)
        self.piece = piece


@dataclass(frozen=True)
class _Piece:
    """A stretch of the control polygon with its label and camera views."""

    points: np.ndarray
    heading: np.ndarray
    tilt: np.ndarray
    label: str


def assemble(nodes: list[Node], routes: list[Route], cameras: list[TransitionCamera],
             safety: Safety) -> Trajectory:
    """Smooth nodes[0] -> routes[0] -> nodes[1] -> ... -> nodes[-1] into one safe trajectory.

    ``cameras[k]`` says where the camera looks along ``routes[k]``. Raises SmoothingError
    naming the piece (even = node, odd = route) that stays unsafe.
    """
    steps = [ROUTE_STEP_M] * len(routes)
    for _ in range(REPAIRS + 1):
        pieces = _pieces(nodes, routes, cameras, steps)
        traj, piece_of = _smooth(pieces)
        bad = safety.polyline_violation(traj.positions_m)
        if bad is None:
            return traj
        culprit = int(piece_of[min(bad.index, len(piece_of) - 1)])
        route_piece = culprit if culprit % 2 == 1 else _nearest_route(culprit, len(pieces))
        steps[route_piece // 2] /= 2.0
    raise SmoothingError(_describe(bad, pieces[culprit].label), culprit)


def _describe(v: Violation, label: str) -> str:
    where = "a transition" if label == "transition" else f"the move of {label.split(':', 1)[1]}"
    return f"the smoothed flight {v.describe()} in {where}"


def _nearest_route(piece: int, n_pieces: int) -> int:
    return piece - 1 if piece > 0 else min(piece + 1, n_pieces - 1)


def _pieces(nodes: list[Node], routes: list[Route], cameras: list[TransitionCamera],
            steps: list[float]) -> list[_Piece]:
    out: list[_Piece] = []
    for k, node in enumerate(nodes):
        label = f"move:{node.landmark}" if node.landmark else "transition"
        pts, idx = _resample(node.positions_m, MOVE_STEP_M)
        out.append(_Piece(pts, _interp_angle(idx, node.heading_deg), np.interp(idx, np.arange(len(node.tilt_deg)), node.tilt_deg), label))
        if k < len(routes):
            pts, _ = _resample_legs(routes[k].points, steps[k])
            heading, tilt = cameras[k].views(pts)
            out.append(_Piece(pts, heading, tilt, "transition"))
    return out


def _smooth(pieces: list[_Piece]) -> tuple[Trajectory, np.ndarray]:
    """Clamped quintic B-spline over the concatenated control polygon, resampled by arc length."""
    ctrl, head, tilt, owner = [], [], [], []
    for i, p in enumerate(pieces):
        start = 1 if ctrl else 0  # joints are shared between consecutive pieces
        ctrl.append(p.points[start:])
        head.append(np.unwrap(p.heading, period=360.0)[start:] if len(p.heading) else p.heading)
        tilt.append(p.tilt[start:])
        owner.append(np.full(len(p.points) - start, i))
    c = np.concatenate(ctrl)
    c_head = np.unwrap(np.concatenate(head), period=360.0)
    c_tilt, c_owner = np.concatenate(tilt), np.concatenate(owner)
    if len(c) < 2:
        raise PlanningError("the flight has fewer than two distinct points")
    k = min(DEGREE, len(c) - 1)
    n = len(c)
    knots = np.r_[np.zeros(k), np.linspace(0.0, 1.0, n - k + 1), np.ones(k)]
    spline = BSpline(knots, c, k)
    greville = np.lib.stride_tricks.sliding_window_view(knots[1:], k)[:n].mean(axis=1)  # knots i+1..i+k
    dense_u = np.linspace(0.0, 1.0, max(int(_arc(c)[-1] / (SAMPLE_STEP_M / 4)), 2 * n))
    dense = spline(dense_u)
    s = _arc(dense)
    m = max(int(np.ceil(s[-1] / SAMPLE_STEP_M)) + 1, 2)
    u = np.interp(np.linspace(0.0, s[-1], m), s, dense_u)
    pos = spline(u)
    pos[0], pos[-1] = c[0], c[-1]
    heading = np.interp(u, greville, c_head)
    tilt = np.clip(np.interp(u, greville, c_tilt), -90.0, 0.0)
    piece_of = c_owner[np.clip(np.searchsorted(greville, u), 0, n - 1)]
    used = np.flatnonzero(np.bincount(piece_of, minlength=len(pieces)))
    width = max(len(pieces[i].label) for i in used)  # what astype(str) of the samples' labels gives
    labels = np.array([p.label[:width] for p in pieces], dtype=f"<U{width}")[piece_of]
    heading = ((heading + 180.0) % 360.0) - 180.0
    heading = np.where(heading == -180.0, 180.0, heading)
    return Trajectory(pos, heading, tilt, labels), piece_of


def _arc(points: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]


def _resample(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points about every ``step`` m along a polyline (ends kept) and their fractional indices."""
    s = _arc(points)
    if len(points) < 2 or s[-1] <= 0:
        return points[:1], np.zeros(1)
    t = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / step)) + 1, 2))
    idx = np.interp(t, s, np.arange(len(points)))
    return np.stack([np.interp(t, s, points[:, i]) for i in range(3)], axis=1), idx


def _resample_legs(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`_resample` but keeping every corner of the polyline."""
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        f = np.arange(1, n + 1)[:, None] / n
        out.append(a + f * (b - a))
    pts = np.concatenate(out)
    return pts, np.arange(len(pts), dtype=float)


def _interp_angle(idx: np.ndarray, angles_deg: np.ndarray) -> np.ndarray:
    return np.interp(idx, np.arange(len(angles_deg)), np.unwrap(angles_deg, period=360.0))
