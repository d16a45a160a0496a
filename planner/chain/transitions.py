"""Transition trajectories between local moves and their cost (paper §5.1, eqs. 6–9).

The chain graph has one node per (landmark, move, direction), plus the start and the end view.
A transition joins the exit of one node to the entry of a node of another landmark along the
shortest safe route (:mod:`planner.chain.routes`). All routes of a plan are found together and costed
as arrays; only the transitions the chain picks are smoothed (:mod:`planner.flight.smoothing`).

The camera on a transition films (DESIGN §7): it keeps looking at the landmark it leaves, then
pans to the one it approaches (a reveal), and eases out of the exit view and into the entry view.
The pan is placed where it loses least view quality: with Q_m and Q_m' the two fields, the switch
sample k maximises sum_{i<k} Q_m(v_i) + sum_{i>=k} Q_m'(v_i), and eq. (8) averages exactly that
flown quality. This departs from the paper's joint field (eq. 7), whose Gaussian weights
(σ = 0.05, σ' = 0.3 of the landmarks' distance) stood in for where the camera looks; here the
camera that is scored is the camera that is flown, so the weights are not needed.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from planner.chain.polylines import arc_lengths, resample
from planner.chain.routes import Route, RoutePlanner
from planner.field.camera import look_at, view_direction
from planner.field.quality import ViewQualityField
from planner.moves.local import LocalMove, e_rot
from planner.scene import Pose

SAMPLE_STEP_M = 4.0  # spacing of the samples the transition cost is averaged over
PAN_RATE_DEG_S = 10.0  # planned mean pan rate; a smoothstep peaks at 1.5x, so 15 deg/s, half the limit
MIN_BLEND_M = 20.0  # shortest stretch over which the camera eases between two views


@dataclass(frozen=True)
class Node:
    """A chain node: a landmark's move flown one way, or the start/end view (landmark None)."""

    landmark: str | None
    move: int  # index into the landmark's candidates; -1 for start/end
    reverse: bool
    positions_m: np.ndarray  # (N, 3) in flying order (a single pose for start/end)
    heading_deg: np.ndarray
    tilt_deg: np.ndarray
    cost: float  # E_local of the move, 0 for start/end

    @classmethod
    def of_move(cls, move: LocalMove, index: int, reverse: bool) -> Node:
        order = slice(None, None, -1) if reverse else slice(None)
        return cls(move.landmark, index, reverse, move.positions_m[order], move.heading_deg[order],
                   move.tilt_deg[order], move.cost)

    @classmethod
    def of_pose(cls, pose: Pose) -> Node:
        return cls(None, -1, False, pose.xyz[None], np.array([pose.heading_deg]),
                   np.array([pose.tilt_deg]), 0.0)

    @property
    def entry(self) -> np.ndarray:
        return self.positions_m[0]

    @property
    def exit(self) -> np.ndarray:
        return self.positions_m[-1]

    @cached_property
    def middle(self) -> np.ndarray:
        """The point halfway along the node's path (its entry/exit for a single pose); kept:
        both directions of eq. (9) start from it."""
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.positions_m, axis=0), axis=1))]
        i = int(np.searchsorted(s, s[-1] / 2.0))
        return self.positions_m[min(i, len(s) - 1)]

    def direction_out(self) -> np.ndarray:
        """d_m of eq. (9): middle to exit, or the camera's heading for a single pose."""
        return _unit(self.exit - self.middle) if len(self.positions_m) > 1 else \
            _horizontal(self.heading_deg[-1])

    def direction_in(self) -> np.ndarray:
        """d_m' of eq. (9): entry to middle, or the camera's heading for a single pose."""
        return _unit(self.middle - self.entry) if len(self.positions_m) > 1 else \
            _horizontal(self.heading_deg[0])


@dataclass(frozen=True)
class TransitionTable:
    """Routes and E_trans for every ordered node pair; inf where no edge exists."""

    routes: dict[tuple[int, int], Route]
    cost: np.ndarray  # (n, n)
    e_quality: np.ndarray
    e_rot: np.ndarray
    e_turn: np.ndarray
    switch_m: np.ndarray  # (n, n) where along the route the camera pans (eq. 8's switch); NaN: no edge


def e_turn(d_m: np.ndarray, d_mt: np.ndarray, d_tm: np.ndarray, d_m2: np.ndarray) -> np.ndarray:
    """Eq. (9): turning between the coarse four-segment polyline's pairs of unit vectors."""
    return 0.25 * (2.0 - (d_m * d_mt).sum(-1) - (d_tm * d_m2).sum(-1))


def edge_pairs(nodes: list[Node]) -> list[tuple[int, int]]:
    """Ordered node pairs that are chain edges: different landmarks, none into start or out of end.

    Node 0 is the start view and node 1 the end view.
    """
    pairs = []
    for u, nu in enumerate(nodes):
        if u == 1:
            continue
        for v, nv in enumerate(nodes):
            if v == 0 or v == u or (nu.landmark is not None and nu.landmark == nv.landmark):
                continue
            if u == 0 and v == 1 and len(nodes) > 2:
                continue
            pairs.append((u, v))
    return pairs


def transition_table(nodes: list[Node], fields: dict[str, ViewQualityField],
                     planner: RoutePlanner, endpoint_of: dict[tuple[int, str], int],
                     pairs: list[tuple[int, int]]) -> TransitionTable:
    """Route and score every pair (u, v) from the exit of u to the entry of v (eqs. 6–9).

    ``endpoint_of[(node, "exit"|"entry")]`` is the node's point index in ``planner``. Routes
    are resampled every SAMPLE_STEP_M and all pairs are scored together as arrays.
    """
    n = len(nodes)
    cost = np.full((n, n), np.inf)
    eq_m, er_m, et_m, sw_m = (np.full((n, n), np.nan) for _ in range(4))
    routes = planner.routes([(endpoint_of[(u, "exit")], endpoint_of[(v, "entry")]) for u, v in pairs])
    found = {pair: r for pair, r in zip(pairs, routes) if r is not None}
    if not found:
        return TransitionTable(found, cost, eq_m, er_m, et_m, sw_m)
    names = sorted(fields)
    lm_index = np.array([names.index(nd.landmark) if nd.landmark else -1 for nd in nodes])
    exit_pt = np.array([nd.exit for nd in nodes])
    entry_pt = np.array([nd.entry for nd in nodes])
    d_out = np.array([nd.direction_out() for nd in nodes])
    d_in = np.array([nd.direction_in() for nd in nodes])
    q_exit = view_direction(np.array([nd.heading_deg[-1] for nd in nodes]),
                            np.array([nd.tilt_deg[-1] for nd in nodes]))
    q_entry = view_direction(np.array([nd.heading_deg[0] for nd in nodes]),
                             np.array([nd.tilt_deg[0] for nd in nodes]))

    u, v = (np.array(x) for x in zip(*found))
    pts, _, counts, _ = resample([r.points for r in found.values()], SAMPLE_STEP_M)
    k, mean_q = _switches(pts, counts, lm_index[u], lm_index[v], fields)
    length = np.array([r.length_m for r in found.values()])
    mid = pts[np.r_[0, np.cumsum(counts)[:-1]] + counts // 2]
    eq = 1.0 - np.minimum(mean_q, 1.0)  # eq. (8), the flown camera's quality
    er = e_rot(q_exit[u], q_entry[v], np.maximum(length, 1.0))  # eq. (5)
    et = e_turn(d_out[u], _units(mid - exit_pt[u]), _units(entry_pt[v] - mid), d_in[v])  # eq. (9)
    eq_m[u, v], er_m[u, v], et_m[u, v] = eq, er, et
    sw_m[u, v] = _switch_m(pts, counts, k)
    cost[u, v] = eq + er + et  # eq. (6)
    return TransitionTable(found, cost, eq_m, er_m, et_m, sw_m)


def reveal_switch(q_src: np.ndarray, q_dst: np.ndarray, tie: np.ndarray,
                  counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each transition pans from the landmark left to the one approached, and its quality.

    ``q_src``/``q_dst`` are the two fields at every sample, transitions one after another with
    ``counts`` samples each; switch k means samples 0..k-1 look at the source, k.. at the
    destination. ``tie`` (small, per sample, <= 0) breaks ties between equally good switches.
    Returns k per transition (0..count) and the mean flown quality (the average in eq. 8).
    """
    first = np.r_[0, np.cumsum(counts)[:-1]]
    n_opts = counts + 1
    starts = np.r_[0, np.cumsum(n_opts)[:-1]]  # each transition's options are contiguous
    k = np.arange(n_opts.sum()) - np.repeat(starts, n_opts)
    at = np.repeat(first, n_opts) + k  # global index of the first destination-looking sample (<= len(tie))
    cum_src = np.r_[0.0, np.cumsum(q_src)]
    cum_dst = np.r_[0.0, np.cumsum(q_dst)]
    score = ((cum_src.take(at) - np.repeat(cum_src[first], n_opts))
             + (np.repeat(cum_dst[first + counts], n_opts) - cum_dst.take(at)))
    score += np.r_[tie, 0.0].take(at) * (k < np.repeat(counts, n_opts))
    best = np.maximum.reduceat(score, starts)
    first_best = np.where(score >= np.repeat(best, n_opts), k, np.iinfo(np.int64).max)
    k_best = np.minimum.reduceat(first_best, starts)  # the first best switch of each transition
    flown = best - _at_switch(tie, first, k_best, counts)
    return k_best, flown / counts


def _at_switch(tie: np.ndarray, first: np.ndarray, k: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The tie-break term that :func:`reveal_switch` added to the chosen switch's score."""
    inside = k < counts
    out = np.zeros(len(k))
    out[inside] = tie[first[inside] + k[inside]]
    return out


def _switch_m(pts: np.ndarray, counts: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Metres along each resampled route of switch k: halfway between samples k - 1 and k."""
    offsets = np.r_[0, np.cumsum(counts)]
    s = arc_lengths(pts, offsets)
    first, last = offsets[:-1], offsets[1:] - 1
    inside = np.clip(first + k, first + 1, last)
    return np.where(k <= 0, 0.0, np.where(k >= counts, s[last], 0.5 * (s[inside - 1] + s[inside])))


def _switches(pts: np.ndarray, counts: np.ndarray, src: np.ndarray, dst: np.ndarray,
              fields: dict[str, ViewQualityField]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`reveal_switch` for resampled routes whose ends look at landmarks ``src``/``dst``.

    ``src``/``dst`` index the sorted landmark names per route, -1 for the start/end view.
    """
    names = sorted(fields)
    centroids = np.array([fields[name].centroid_m for name in names])
    q_src, q_dst = _looked_at(pts, counts, src, dst, names, fields)
    return reveal_switch(q_src, q_dst, _tie_break(pts, counts, src, dst, centroids), counts)


def _looked_at(pts: np.ndarray, counts: np.ndarray, src: np.ndarray, dst: np.ndarray, names: list[str],
               fields: dict[str, ViewQualityField]) -> tuple[np.ndarray, np.ndarray]:
    """Q of each route's landmarks ``src`` and ``dst`` (indices into names, -1 for none, never
    the same) at its ``counts`` samples, 0 where none; each field is sampled once, for both."""
    first = np.r_[0, np.cumsum(counts)[:-1]]
    q = np.zeros((2, len(pts)))
    columns = [np.ascontiguousarray(pts[:, axis]) for axis in range(3)]  # gathered faster than rows
    for i, name in enumerate(names):
        f = fields[name]
        routes = np.flatnonzero((src == i) | (dst == i))
        n = counts[routes]
        sel = np.arange(n.sum()) + np.repeat(first[routes] - (np.cumsum(n) - n), n)  # their samples
        leaving = np.repeat(src[routes] == i, n)
        dx, dy, dz = (col.take(sel) - c for col, c in zip(columns, f.centroid_m))
        distance = np.sqrt((dx * dx + dy * dy) + dz * dz)  # np.linalg.norm's sum, in its order
        near = distance <= f.max_distance_m + 2.0 * f.voxel_m
        sel, leaving = sel[near], leaving[near]  # the field is 0 beyond its viewing space
        value = f.sample(pts[sel])
        q[0, sel[leaving]] = value[leaving]
        q[1, sel[~leaving]] = value[~leaving]
    return q[0], q[1]


def _tie_break(pts: np.ndarray, counts: np.ndarray, src: np.ndarray, dst: np.ndarray,
               centroids: np.ndarray) -> np.ndarray:
    """-1e-6 per sample still nearer the source than the destination, at or after the switch.

    Where both fields are 0 (far from either landmark) every switch scores the same; this
    places the pan where the drone passes the halfway point between the two landmarks.
    """
    a, b = centroids[src], centroids[dst]  # per route; rows of -1 are not used
    # nearer a than b: on a's side of the plane halfway between them
    side = np.einsum("ij,ij->i", pts - np.repeat(0.5 * (a + b), counts, axis=0),
                     np.repeat(b - a, counts, axis=0)) < 0.0
    both = np.repeat((src >= 0) & (dst >= 0), counts)
    to_end = np.repeat((src >= 0) & (dst < 0), counts)  # towards the end view: keep the landmark
    return -1e-6 * ((both & side) | to_end)


@dataclass(frozen=True)
class TransitionCamera:
    """Where the camera looks along one transition route (see the module docstring).

    ``source``/``target`` are the centres of the landmark left and approached (None from the
    start view / to the end view); the pan between them is centred ``switch_m`` along the route.
    """

    source: np.ndarray | None
    target: np.ndarray | None
    switch_m: float
    exit_view: tuple[float, float]  # (heading, tilt) the route starts with
    entry_view: tuple[float, float]  # (heading, tilt) it ends with
    m_per_deg: float  # metres of route per degree of pan: cruise speed / PAN_RATE_DEG_S

    def views(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Heading and tilt (degrees) at each point of the route's polyline ``points`` (n, 3)."""
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
        length = s[-1]
        a = self.source if self.source is not None else self.target
        b = self.target if self.target is not None else self.source
        heading, tilt = np.full(len(s), self.exit_view[0]), np.full(len(s), self.exit_view[1])
        if a is not None:
            (h_a, t_a), (h_b, t_b) = look_at(points, a), look_at(points, b)
            at = int(np.clip(np.searchsorted(s, self.switch_m), 0, len(s) - 1))
            turn = _wrap(h_b[at] - h_a[at])
            d_h = turn + _wrap(h_b - h_a - turn)  # unwrapped around the pan's own turn
            w = self._ease(s, self.switch_m, max(abs(turn), abs(t_b[at] - t_a[at])), length)
            heading = _rate_limited(h_a + w * d_h, s, 1.0 / self.m_per_deg, self.exit_view[0])
            off_t = self.exit_view[1] - t_a[0]  # ease out of the exit view's tilt
            tilt = t_a + w * (t_b - t_a) + (1.0 - _smoothstep(s / self._span(abs(off_t), length))) * off_t
        off_h, off_t = _wrap(self.entry_view[0] - heading[-1]), self.entry_view[1] - tilt[-1]
        f = _smoothstep((s - length) / self._span(max(abs(off_h), abs(off_t)), length) + 1.0)
        heading, tilt = heading + f * off_h, tilt + f * off_t  # ease into the entry view
        return _wrap(heading), np.clip(tilt, -90.0, 0.0)

    def _span(self, angle_deg: float, length: float) -> float:
        """Route length over which the camera eases through ``angle_deg`` at the pan rate."""
        return float(np.clip(angle_deg * self.m_per_deg, MIN_BLEND_M, max(length / 2.0, 1e-6)))

    def _ease(self, s: np.ndarray, centre: float, angle_deg: float, length: float) -> np.ndarray:
        """0 before the pan, 1 after, smooth across a window sized by the pan rate."""
        if self.source is None or self.target is None:
            return np.ones(len(s)) if self.source is None else np.zeros(len(s))
        width = float(np.clip(angle_deg * self.m_per_deg, MIN_BLEND_M, max(length, 1e-6)))
        centre = float(np.clip(centre, width / 2.0, max(length - width / 2.0, width / 2.0)))
        return _smoothstep((s - (centre - width / 2.0)) / width)


def transition_camera(u: Node, v: Node, switch_m: float, fields: dict[str, ViewQualityField],
                      speed_m_s: float) -> TransitionCamera:
    """The camera of the chosen transition u -> v, panning where eq. (8) scored it
    (:attr:`TransitionTable.switch_m`)."""
    return TransitionCamera(
        source=fields[u.landmark].centroid_m if u.landmark else None,
        target=fields[v.landmark].centroid_m if v.landmark else None,
        switch_m=float(switch_m),
        exit_view=(float(u.heading_deg[-1]), float(u.tilt_deg[-1])),
        entry_view=(float(v.heading_deg[0]), float(v.tilt_deg[0])),
        m_per_deg=speed_m_s / PAN_RATE_DEG_S,
    )


def _rate_limited(heading_deg: np.ndarray, s: np.ndarray, deg_per_m: float, start_deg: float) -> np.ndarray:
    """``heading_deg`` followed from ``start_deg``, turning at most ``deg_per_m`` per metre of route.

    Passing over a landmark it looks at, a look-at heading spins (100 degrees in 30 m on Sea
    World): the image would rotate about its centre. Looking that steeply the landmark stays in
    frame whatever the heading, so the camera turns no faster than it pans elsewhere.
    """
    out = [float(start_deg)]
    # a sequential filter (only the chosen routes' control points), in Python floats: numpy's
    # calls on scalars cost microseconds a step. The same operations as _wrap and np.clip (a
    # turn below -limit is -limit, above limit is limit, else itself), so the same bits
    for want, limit in zip(np.asarray(heading_deg, dtype=float)[1:].tolist(), (deg_per_m * np.diff(s)).tolist()):
        turn = (want - out[-1] + 180.0) % 360.0 - 180.0
        out.append(out[-1] + (-limit if turn < -limit else limit if turn > limit else turn))
    return np.array(out)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _wrap(deg: np.ndarray | float) -> np.ndarray:
    """Angles wrapped into [-180, 180)."""
    return (np.asarray(deg, dtype=float) + 180.0) % 360.0 - 180.0


def _unit(v: np.ndarray) -> np.ndarray:
    return _units(v[None])[0]


def _units(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero."""
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(n > 1e-9, v / np.maximum(n, 1e-9), 0.0)


def _horizontal(heading_deg: float) -> np.ndarray:
    h = np.radians(heading_deg)
    return np.array([np.sin(h), np.cos(h), 0.0])
