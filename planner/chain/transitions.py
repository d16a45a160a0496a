"""Transition trajectories between local moves and their cost (paper §5.1, eqs. 6–9).

The chain graph has one node per (landmark, move, direction), plus the start and the end view.
A transition joins the exit of one node to the entry of a node of another landmark along the
shortest safe route (:mod:`planner.chain.routes`). All routes of a plan are found together and costed
as arrays; only the transitions the chain picks are smoothed (:mod:`planner.flight.smoothing`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.chain.routes import Route, RoutePlanner
from planner.field.camera import view_direction
from planner.field.quality import ViewQualityField
from planner.moves.local import LocalMove, e_rot
from planner.scene import Pose

SIGMA_SOURCE = 0.05  # σ of eq. (7)
SIGMA_DEST = 0.3  # σ' of eq. (7)
SAMPLE_STEP_M = 4.0  # spacing of the samples the transition cost is averaged over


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

    @property
    def middle(self) -> np.ndarray:
        """The point halfway along the node's path (its entry/exit for a single pose)."""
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
    eq_m, er_m, et_m = (np.full((n, n), np.nan) for _ in range(3))
    routes = planner.routes([(endpoint_of[(u, "exit")], endpoint_of[(v, "entry")]) for u, v in pairs])
    found = {pair: r for pair, r in zip(pairs, routes) if r is not None}
    if not found:
        return TransitionTable(found, cost, eq_m, er_m, et_m)
    names = sorted(fields)
    lm_index = np.array([names.index(nd.landmark) if nd.landmark else -1 for nd in nodes])
    centroids = np.array([fields[name].centroid_m for name in names])
    exit_pt = np.array([nd.exit for nd in nodes])
    entry_pt = np.array([nd.entry for nd in nodes])
    d_out = np.array([nd.direction_out() for nd in nodes])
    d_in = np.array([nd.direction_in() for nd in nodes])
    q_exit = view_direction(np.array([nd.heading_deg[-1] for nd in nodes]),
                            np.array([nd.tilt_deg[-1] for nd in nodes]))
    q_entry = view_direction(np.array([nd.heading_deg[0] for nd in nodes]),
                             np.array([nd.tilt_deg[0] for nd in nodes]))

    u, v = (np.array(x) for x in zip(*found))
    pts, owner, counts = _resample_all([r.points for r in found.values()], SAMPLE_STEP_M)
    src, dst = lm_index[u], lm_index[v]
    # eq. (7) span d(m, m'); from the start view or to the end view, the distance to that view
    span = np.where((src >= 0) & (dst >= 0),
                    np.linalg.norm(centroids[src] - centroids[dst], axis=1),
                    np.where(src >= 0, np.linalg.norm(centroids[src] - entry_pt[v], axis=1),
                             np.linalg.norm(centroids[dst] - exit_pt[u], axis=1)))
    span = np.maximum(span, 1.0)
    joint = np.zeros(len(pts))
    for lm, sigma in ((src, SIGMA_SOURCE), (dst, SIGMA_DEST)):
        which = lm[owner]
        has = np.flatnonzero(which >= 0)
        d2 = ((pts[has] - centroids[which[has]]) ** 2).sum(axis=1)
        weight = np.exp(-d2 / (sigma**2 * span[owner[has]] ** 2))
        for i, name in enumerate(names):  # the field is only looked up where its weight counts
            sel = (which[has] == i) & (weight > 1e-4)
            joint[has[sel]] += weight[sel] * fields[name].sample(pts[has[sel]])
    mean_q = np.bincount(owner, weights=joint) / counts
    length = np.array([r.length_m for r in found.values()])
    mid = pts[np.r_[0, np.cumsum(counts)[:-1]] + counts // 2]
    eq = 1.0 - np.minimum(mean_q, 1.0)  # eq. (8)
    er = e_rot(q_exit[u], q_entry[v], np.maximum(length, 1.0))  # eq. (5)
    et = e_turn(d_out[u], _units(mid - exit_pt[u]), _units(entry_pt[v] - mid), d_in[v])  # eq. (9)
    eq_m[u, v], er_m[u, v], et_m[u, v] = eq, er, et
    cost[u, v] = eq + er + et  # eq. (6)
    return TransitionTable(found, cost, eq_m, er_m, et_m)


def _resample_all(polylines: list[np.ndarray], step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every polyline resampled about every ``step`` m, ends included, as one array.

    Returns the samples, the polyline of each sample and the sample count per polyline.
    """
    seg_a = np.concatenate([p[:-1] for p in polylines])
    seg_b = np.concatenate([p[1:] for p in polylines])
    seg_owner = np.repeat(np.arange(len(polylines)), [len(p) - 1 for p in polylines])
    seg_len = np.linalg.norm(seg_b - seg_a, axis=1)
    total = np.bincount(seg_owner, weights=seg_len, minlength=len(polylines))
    counts = np.maximum(np.ceil(total / step).astype(np.int64) + 1, 2)
    owner = np.repeat(np.arange(len(polylines)), counts)
    first = np.repeat(np.r_[0, np.cumsum(counts)[:-1]], counts)
    s = (np.arange(counts.sum()) - first) / np.repeat(counts - 1, counts) * total[owner]
    # locate each sample's segment: offsets of the segments along their own polyline
    seg_start = np.cumsum(seg_len) - seg_len
    seg_start -= np.repeat(np.r_[0, np.cumsum(total)[:-1]], [len(p) - 1 for p in polylines])
    seg_start[np.r_[0, np.cumsum([len(p) - 1 for p in polylines])[:-1]]] = 0.0  # no round-off
    seg_start = np.maximum(seg_start, 0.0)
    key_seg = seg_owner * (total.max() + 1) + seg_start
    key = owner * (total.max() + 1) + s
    k = np.clip(np.searchsorted(key_seg, key, side="right") - 1, 0, len(seg_a) - 1)
    f = np.clip((s - seg_start[k]) / np.maximum(seg_len[k], 1e-12), 0.0, 1.0)
    return seg_a[k] + f[:, None] * (seg_b[k] - seg_a[k]), owner, counts


def _unit(v: np.ndarray) -> np.ndarray:
    return _units(v[None])[0]


def _units(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero."""
    n = np.linalg.norm(v, axis=1, keepdims=True)
    return np.where(n > 1e-9, v / np.maximum(n, 1e-9), 0.0)


def _horizontal(heading_deg: float) -> np.ndarray:
    h = np.radians(heading_deg)
    return np.array([np.sin(h), np.cos(h), 0.0])
