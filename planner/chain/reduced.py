"""The Set-TSP as its solvers see it: node costs folded into arcs, free clusters packed.

Shared by the exact solvers (:mod:`planner.chain.set_tsp`) and the local search
(:mod:`planner.chain.search`), so that neither imports the other.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Reduced:
    """The problem as the solvers see it: node costs folded into arcs, free clusters packed.

    The path runs from "source" b (start, or node b of the pinned cluster for tours) through
    every free cluster to "sink" b (end, or the same pinned node). Batch index b has size 1
    for open paths.
    """

    D: np.ndarray  # (N, N) costs[u, v] + w[v] between free-cluster nodes; inf inside a cluster
    entry: np.ndarray  # (B, N) source b -> node v, plus w[v] (and the pinned node's cost)
    exit: np.ndarray  # (N, B) node u -> sink b
    direct: np.ndarray  # (B,) cost when there is no free cluster
    offsets: np.ndarray  # (M + 1,) free cluster j holds nodes offsets[j]:offsets[j + 1]
    ids: np.ndarray  # (N,) input node index of each packed node

    @property
    def m(self) -> int:
        return len(self.offsets) - 1

    def nodes(self, j: int) -> slice:
        return slice(int(self.offsets[j]), int(self.offsets[j + 1]))


def reduce_problem(c, groups, w, start, end, pinned, free) -> Reduced:
    """Pack the free clusters' nodes and fold node costs into the arcs that enter them."""
    nodes = np.concatenate([groups[k] for k in free]).astype(int) if free else np.zeros(0, int)
    offsets = np.concatenate([[0], np.cumsum([len(groups[k]) for k in free])]).astype(int)
    D = c[np.ix_(nodes, nodes)] + w[nodes][None, :]
    for j in range(len(free)):
        D[offsets[j] : offsets[j + 1], offsets[j] : offsets[j + 1]] = np.inf
    if pinned is not None:
        pins = groups[pinned]
        entry = c[np.ix_(pins, nodes)] + w[nodes][None, :] + w[pins][:, None]
        exit_ = c[np.ix_(nodes, pins)]
        direct = w[pins].copy()  # single-cluster tour: the closing edge is the diagonal
    else:
        n_free = len(nodes)
        entry = (c[start, nodes] if start is not None else np.zeros(n_free))[None, :] + w[nodes]
        exit_ = (c[nodes, end] if end is not None else np.zeros(n_free))[:, None]
        linked = start is not None and end is not None and start != end
        direct = np.array([c[start, end] if linked else 0.0])
    return Reduced(D=D, entry=entry, exit=exit_, direct=direct, offsets=offsets, ids=nodes)


def layered_path(red: Reduced, seq: list[int]) -> tuple[float, int, list[int]]:
    """Exact cheapest path through free clusters in the order ``seq`` (Viterbi).

    Returns (cost, batch index b, packed node index per cluster).
    """
    if not seq:
        b = int(np.argmin(red.direct))
        return float(red.direct[b]), b, []
    F = red.entry[:, red.nodes(seq[0])]  # (B, K)
    back = []
    for a, z in itertools.pairwise(seq):
        cand = F[:, :, None] + red.D[red.nodes(a), red.nodes(z)][None, :, :]
        back.append(cand.argmin(axis=1))
        F = cand.min(axis=1)
    total = F + red.exit[red.nodes(seq[-1])].T
    b, v = np.unravel_index(int(np.argmin(total)), total.shape)
    picks = [int(v)]
    for arg in reversed(back):
        picks.append(int(arg[b, picks[-1]]))
    picks.reverse()
    return float(total[b, v]), int(b), [int(red.offsets[k]) + p for k, p in zip(seq, picks)]
