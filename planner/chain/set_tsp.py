"""Global chain solver: one local move per landmark, in the best order (paper §5.2).

The chain is a Set-TSP (equality generalised TSP): the nodes are the directed local moves,
each landmark's moves form a cluster, and the cheapest path visits exactly one node per
cluster. Costs are directed (transition energy is not symmetric) and nodes carry their own
cost (the move's E_local), folded into the arcs that enter them. The paper used GLKH; LKH's
licence is non-commercial, so this is our own code, numpy only.

Method, by case. Numbers are CPU seconds on the 2-core dev machine, drone-like instances
with 10 nodes per cluster unless named (tests/bench/bench_chain.py prints the full table):

- ``order`` given -> "layered-dp": Viterbi over the fixed cluster sequence. Exact,
  0.06-0.3 ms for M = 4..17.
- otherwise, if Held-Karp's estimated time fits ``time_limit_s`` and its table fits 256 MB
  -> "held-karp": exact DP over subsets of clusters, vectorised over each popcount layer.
  M = 8: 11 ms, 10: 30 ms, 12: 87 ms, 14: 0.44 s, 16: 1.8 s (140 MB), 17: 3.6 s (230 MB).
  Every GTSPLIB tour with <= 16 clusters is solved to its known optimum (16eil76: 0.4 s).
- otherwise (M >= 18 at the default budget) -> "ils": iterated local search over cluster
  orders (planner/chain/search.py, moves in planner/chain/neighbourhoods.py), every order
  scored exactly by the layered DP, on both cores when the limit is over a second. Not
  proven optimal. With 10 s of CPU per worker (the limit on two free cores) it reached the
  optimum of all 12 GTSPLIB tours with 20-22 clusters and of 35ftv170 (asymmetric),
  35si175, 36brg180, 39rat195, 40kroA200 and 40kroB200; 40d198 ends at +0.16 %. Drone-like
  3D M = 30 and 50 reach the best cost of 120 s runs, M = 40 +0.52 % (seed 0; seeds 1, 2
  reach it); tests/bench/bench_chain.py prints the table. It stops at the deadline or when its restarts run out of patience, so for a
  seed it is deterministic unless the deadline cuts it short.

Why our own heuristic: the survey in shared/reference/set_tsp_solvers.md measured OR-Tools
(GLS, 5 s) and PyVRP (5 s) at 0-0.27 % above the optimum on drone-like M = 20 and up to 6.9 %
on 40kroA200; the ILS above reaches the optimum there, so neither earns a dependency.

Closed tours (start = end = None) pin the smallest cluster: the tour is a path from each of
its nodes back to the same node through the other clusters, solved as one batch. With one of
start/end None the path starts (or ends) at whichever cluster node is best, at no cost.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.chain.reduced import Reduced, layered_path, reduce_problem
from planner.chain.search import search_order, workers_for
from planner.errors import PlanningError

# Held-Karp budget: measured throughput of its min-plus steps (element ops/s, conservative)
# and overhead per numpy step on the 2-core dev machine, and a memory cap for the table.
_HK_OPS_PER_S = 1.5e8
_HK_S_PER_CALL = 3e-5
_HK_MAX_BYTES = 256 * 2**20


class ChainError(PlanningError, ValueError):
    """No finite chain exists (or, for the heuristic, none was found)."""


@dataclass(frozen=True)
class ChainSolution:
    """The chosen chain; ``cost`` is recomputed from the inputs, not taken from the solver."""

    path: list[int]  # [start,] one node per cluster in visiting order [, end]; tour: each once
    cost: float  # edges + node costs, re-evaluated in float64 on the input matrix
    optimal: bool  # True only when the method proves optimality
    solver: str  # "trivial", "layered-dp", "held-karp" or "ils"
    order: list[int]  # cluster indices in visiting order
    elapsed_s: float


def solve_set_tsp(
    costs: np.ndarray,
    clusters: Sequence[Sequence[int]],
    *,
    start: int | None = None,
    end: int | None = None,
    order: Sequence[int] | None = None,
    node_costs: np.ndarray | None = None,
    time_limit_s: float = 10.0,
    seed: int = 0,
) -> ChainSolution:
    """Cheapest path (or tour) visiting exactly one node of every cluster.

    ``costs[i, j]`` is the directed edge cost (inf = no edge, diagonal ignored); ``node_costs``
    are charged once per visited cluster node. ``start``/``end`` lie outside every cluster;
    both None asks for a closed tour, one None for a path that starts (ends) anywhere.
    ``order`` fixes the cluster visiting order. Raises ValueError on bad input and ChainError
    when no finite path exists.
    """
    t0 = time.perf_counter()
    c, groups, w = _validate(costs, clusters, start, end, order, node_costs, time_limit_s)
    closed = start is None and end is None
    if closed and not groups:
        raise ValueError("a closed tour (start and end None) needs at least one cluster")
    visit = [int(k) for k in order] if order is not None else list(range(len(groups)))
    pinned = None
    if closed:  # any cluster works; the smallest keeps the batch of sources small
        pinned = visit[0] if order is not None else min(visit, key=lambda k: len(groups[k]))
    free = [k for k in visit if k != pinned]
    red = reduce_problem(c, groups, w, start, end, pinned, free)

    if not free:
        solver, optimal = "trivial", True
        value, b, picks = layered_path(red, [])
    elif order is not None:
        solver, optimal = "layered-dp", True
        value, b, picks = layered_path(red, list(range(len(free))))
    elif _held_karp_fits(red, time_limit_s):
        solver, optimal = "held-karp", True
        value, b, picks = _held_karp(red)
    else:
        solver, optimal = "ils", False
        workers = workers_for(time_limit_s, red.m)
        budget_s = max(0.0, t0 + time_limit_s - time.perf_counter())
        found = search_order(red, seed, budget_s, workers=workers)
        value, b, picks = layered_path(red, found)
    if not np.isfinite(value):
        raise ChainError(
            f"no finite path visits every cluster ({len(groups)} clusters, start={start}, "
            f"end={end}{', in the given order' if order is not None else ''})"
            + ("" if optimal else "; the heuristic search found none within the time limit")
        )

    owner = np.repeat(free, np.diff(red.offsets))
    chosen = [int(red.ids[p]) for p in picks]
    if closed:
        path = [int(groups[pinned][b])] + chosen
    else:
        path = ([start] if start is not None else []) + chosen + ([end] if end is not None else [])
    return ChainSolution(
        path=[int(v) for v in path],
        cost=_path_cost(c, w, path, closed=closed, endpoints={start, end} - {None}),
        optimal=optimal,
        solver=solver,
        order=([pinned] if closed else []) + [int(owner[p]) for p in picks],
        elapsed_s=time.perf_counter() - t0,
    )


def _path_cost(
    costs: np.ndarray, node_costs: np.ndarray, path: list[int], *, closed: bool, endpoints: set[int]
) -> float:
    """Edges plus node costs of ``path`` in float64; tours add the closing edge."""
    edges = list(itertools.pairwise(path))
    if closed and len(path) > 1:
        edges.append((path[-1], path[0]))
    total = sum(float(costs[u, v]) for u, v in edges if u != v)
    return total + sum(float(node_costs[v]) for v in path if v not in endpoints)


def _validate(costs, clusters, start, end, order, node_costs, time_limit_s):
    """Checked float64 copies of the inputs (diagonal set to inf), or ValueError."""
    c = np.array(costs, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise ValueError(f"costs must be a square (n, n) matrix, got shape {c.shape}")
    n = c.shape[0]
    np.fill_diagonal(c, np.inf)  # ignored: never an edge
    if np.isnan(c).any() or np.isneginf(c).any():
        raise ValueError("costs must not contain NaN or -inf off the diagonal")

    groups: list[np.ndarray] = []
    seen: dict[int, int] = {}
    for k, members in enumerate(clusters):
        g = np.asarray(members)
        if g.ndim != 1 or g.size == 0 or not np.issubdtype(g.dtype, np.integer):
            raise ValueError(f"cluster {k} must be a non-empty list of node indices")
        for v in g.tolist():
            if not 0 <= v < n:
                raise ValueError(f"cluster {k}: node {v} is out of range 0..{n - 1}")
            if v in seen:
                raise ValueError(f"node {v} is in clusters {seen[v]} and {k}: clusters overlap")
            seen[v] = k
        groups.append(g.astype(int))

    for name, v in (("start", start), ("end", end)):
        if v is None:
            continue
        if not isinstance(v, (int, np.integer)) or not 0 <= v < n:
            raise ValueError(f"{name} must be a node index in 0..{n - 1}, got {v!r}")
        if int(v) in seen:
            raise ValueError(f"{name} node {v} is inside cluster {seen[int(v)]}; must be outside")

    if order is not None and sorted(int(k) for k in order) != list(range(len(groups))):
        raise ValueError(
            f"order must list every cluster index 0..{len(groups) - 1} once, got {list(order)}"
        )

    w = np.zeros(n) if node_costs is None else np.array(node_costs, dtype=np.float64)
    if w.shape != (n,):
        raise ValueError(f"node_costs must have shape ({n},), got {w.shape}")
    if np.isnan(w).any() or np.isneginf(w).any():
        raise ValueError("node_costs must not contain NaN or -inf")
    if not time_limit_s >= 0:
        raise ValueError(f"time_limit_s must be >= 0, got {time_limit_s}")
    return c, groups, w


def _popcount(x: np.ndarray, bits: int) -> np.ndarray:
    return sum((x >> i) & 1 for i in range(bits))


def _held_karp_cost(red: Reduced) -> tuple[float, float]:
    """Estimated (seconds, bytes) of ``_held_karp`` from its element-operation count."""
    m, n, b = red.m, red.D.shape[0], red.entry.shape[0]
    sizes = np.diff(red.offsets).astype(float)
    ops = 2.0 ** (m - 2) * b * (n * n - float(sizes @ sizes))
    seconds = ops / _HK_OPS_PER_S + m * m * (m - 1) * _HK_S_PER_CALL
    return seconds, 8.0 * b * n * 2.0**m * 1.25  # dp table plus the largest layer's temporaries


def _held_karp_fits(red: Reduced, time_limit_s: float) -> bool:
    seconds, mem = _held_karp_cost(red)
    return seconds <= time_limit_s and mem <= _HK_MAX_BYTES


def _held_karp(red: Reduced) -> tuple[float, int, list[int]]:
    """Exact DP over (visited set of free clusters, last node), batched over sources b.

    dp[v, b, S] = cheapest path from source b through the clusters of S ending at node v.
    Subsets are processed by popcount layer; for each target cluster a and source cluster c
    one broadcast min-plus covers every subset of the layer that holds both. Subsets are the
    last (contiguous) axis so the reductions run over long rows.
    """
    m, n, nb = red.m, red.D.shape[0], red.entry.shape[0]
    full = (1 << m) - 1
    dp = np.full((n, nb, full + 1), np.inf)
    for a in range(m):
        dp[red.nodes(a), :, 1 << a] = red.entry[:, red.nodes(a)].T
    masks = np.arange(full + 1)
    pop = _popcount(masks, m)
    for k in range(2, m + 1):
        layer = masks[pop == k]
        for a in range(m):
            targets = layer[(layer >> a) & 1 == 1]
            prev = targets ^ (1 << a)
            sa = red.nodes(a)
            out = np.full((sa.stop - sa.start, nb, len(targets)), np.inf)
            for c in range(m):
                if c == a:
                    continue
                pos = np.flatnonzero((prev >> c) & 1)
                sc = red.nodes(c)
                reach = dp[sc][:, :, prev[pos]]  # (Kc, B, S)
                step = (reach[:, None] + red.D[sc, sa][:, :, None, None]).min(axis=0)
                out[:, :, pos] = np.minimum(out[:, :, pos], step)
            dp[sa, :, targets] = out

    total = dp[:, :, full].T + red.exit.T  # (B, N)
    b, v = np.unravel_index(int(np.argmin(total)), total.shape)
    value = float(total[b, v])
    if not np.isfinite(value):
        return value, 0, []
    picks = [int(v)]
    mask = full
    while True:
        cluster = int(np.searchsorted(red.offsets, picks[-1], side="right")) - 1
        mask ^= 1 << cluster
        if not mask:
            break
        picks.append(int(np.argmin(dp[:, b, mask] + red.D[:, picks[-1]])))
    picks.reverse()
    return value, int(b), picks
