"""Moves on cluster orders for the local search, each neighbourhood scored in one sweep.

An order runs source M -> clusters -> sink M + 1 over padded cluster-to-cluster cost blocks.
Its cost is exact: min-plus products through the blocks are the layered DP, so every move is
scored with its best node choice ("cluster optimisation" inside the move). Forward values F
(source to each position) and backward values G (each position to the sink) make a move's
score a few block products, and numpy does all moves of a kind at once:

- relocation: move one cluster to any other gap, O(M^2) moves;
- segment swap (or-3opt, the asymmetric 3-opt move: A B C D -> A C B D, nothing reversed),
  O(M^3) moves; it holds Or-opt of segments of every length in both directions;
- reversal (2-opt): reverse a segment; costs are asymmetric, so the reversed inner path is
  re-optimised (its own DP product), not assumed to keep its cost.

Forbidden (inf) edges are replaced by a penalty larger than any finite path, so the search
first minimises how many it uses.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.optimize import linear_sum_assignment

from planner.chain.reduced import Reduced


def tol(cost: float) -> float:
    """Improvements smaller than this are rounding, not progress."""
    return 1e-9 * max(1.0, abs(cost))


def _step(F: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """out[..., b, v] = min_u F[..., b, u] + blocks[..., u, v]."""
    return np.minimum.reduce(F[..., :, :, None] + blocks[..., None, :, :], axis=-2)


def _back(blocks: np.ndarray, G: np.ndarray) -> np.ndarray:
    """out[..., b, u] = min_v blocks[..., u, v] + G[..., b, v]."""
    return np.minimum.reduce(blocks[..., None, :, :] + G[..., :, None, :], axis=-1)


def _undominated(red: Reduced, a: int) -> np.ndarray:
    """Packed nodes of free cluster a that no other node of a dominates.

    u dominates v when every arc into u costs at most the same arc into v and every arc out
    of u at most the same arc out of v: any path through v is then no cheaper than through
    u, so dropping v keeps every order's exact cost. Blocks are padded to the largest
    cluster, so one big cluster (36brg180 has one of 110 nodes, 29 undominated) would
    otherwise slow every move.
    """
    nodes = red.nodes(a)
    outside = np.ones(red.D.shape[0], bool)
    outside[nodes] = False
    into = np.vstack([red.D[outside][:, nodes], red.entry[:, nodes]])  # (arcs, K)
    out = np.hstack([red.D[nodes][:, outside], red.exit[nodes]]).T  # (arcs, K)
    le = (into[:, :, None] <= into[:, None, :]).all(0) & (out[:, :, None] <= out[:, None, :]).all(0)
    dominated = np.zeros(len(le), bool)
    for v in range(len(le)):  # le[u, v]: u dominates v; of identical nodes the last stays
        dominated[v] = bool((le[:, v] & ~dominated & (np.arange(len(le)) != v)).any())
    return np.arange(nodes.start, nodes.stop)[~dominated]


class Space:
    """Padded cluster-to-cluster cost blocks E[a, c] (k x k) and the moves over them.

    Dominated nodes are left out (see _undominated): orders cost the same, moves run faster.
    """

    def __init__(self, red: Reduced, clock=time.perf_counter):
        self.clock = clock  # what deadlines are measured in
        m, nb = red.m, red.entry.shape[0]
        kept = [_undominated(red, a) for a in range(m)]
        sizes = np.array([len(x) for x in kept])
        k = int(max(nb, sizes.max()))
        E = np.full((m + 2, m + 2, k, k), np.inf)
        for a in range(m):
            ka = sizes[a]
            for c in range(m):
                if c != a:
                    E[a, c, :ka, : sizes[c]] = red.D[np.ix_(kept[a], kept[c])]
            E[m, a, :nb, :ka] = red.entry[:, kept[a]]
            E[a, m + 1, :ka, :nb] = red.exit[kept[a]]
        real = np.zeros((m + 2, k), bool)
        real[:m] = np.arange(k)[None, :] < sizes[:, None]
        real[m:, :nb] = True
        real_cell = real[:, None, :, None] & real[None, :, None, :]
        finite = E[real_cell & np.isfinite(E)]
        if finite.size:
            hi, lo = float(finite.max()), float(finite.min())
            penalty = (m + 1) * abs(hi) + m * abs(lo) + 1.0
            E[real_cell & np.isinf(E)] = penalty
        self.E = E
        self.m = m
        self.ident = np.full((nb, k), np.inf)  # source b starts (and sink b ends) at b
        self.ident[np.arange(nb), np.arange(nb)] = 0.0
        self.zero = np.full((k, k), np.inf)  # min-plus identity
        np.fill_diagonal(self.zero, 0.0)
        # cheapest arc between clusters; the depot M stands for sink -> source
        ends = np.arange(m + 1)
        A = E.min(axis=(2, 3))[np.ix_(ends, np.append(ends[:-1], m + 1))]
        np.fill_diagonal(A, np.inf)
        self.arcs = A
        link = np.minimum(A[:m, :m], A[:m, :m].T)
        self.near = np.argsort(link, axis=1, kind="stable")  # related clusters, nearest first

    # --- exact scoring -------------------------------------------------------------------
    def forward(self, seq: np.ndarray) -> np.ndarray:
        F = np.empty((len(seq),) + self.ident.shape)
        F[0] = self.ident
        for i in range(1, len(seq)):
            F[i] = _step(F[i - 1], self.E[seq[i - 1], seq[i]])
        return F

    def backward(self, seq: np.ndarray) -> np.ndarray:
        G = np.empty((len(seq),) + self.ident.shape)
        G[-1] = self.ident
        for i in range(len(seq) - 2, -1, -1):
            G[i] = _back(self.E[seq[i], seq[i + 1]], G[i + 1])
        return G

    def cost(self, F: np.ndarray) -> float:
        return float(np.min(F[-1] + self.ident))

    def paths(self, seq: np.ndarray) -> np.ndarray:
        """P[a, b] (a <= b, inner positions): cheapest walk through seq[a..b], in order."""
        m = self.m
        P = np.empty((m + 2, m + 2) + self.zero.shape)
        P[np.arange(1, m + 1), np.arange(1, m + 1)] = self.zero
        for b in range(2, m + 1):
            P[1:b, b] = _step(P[1:b, b - 1], self.E[seq[b - 1], seq[b]])
        return P

    def best_insertion(self, seq: np.ndarray, x: int) -> np.ndarray:
        F, G = self.forward(seq), self.backward(seq)
        into = _step(F[:-1], self.E[seq[:-1], x])
        total = (_step(into, self.E[x, seq[1:]]) + G[1:]).min(axis=(1, 2))
        g = int(np.argmin(total))
        return np.concatenate([seq[: g + 1], [x], seq[g + 1 :]])

    # --- neighbourhoods: each returns (best cost, the order that has it) ----------------------
    def relocation(self, seq: np.ndarray, F: np.ndarray, G: np.ndarray):
        """Best move of the cluster at one position (1..M) into another gap."""
        m, E = self.m, self.E
        bypass = E[seq[:-2], seq[2:]]  # bypass[p - 1]: the edge that skips position p
        bypass_f, bypass_b = _step(F[:-2], bypass), _back(bypass, G[2:])
        FP = np.empty((m, m + 1) + self.ident.shape)  # forward values of each reduced sequence
        GP = np.empty_like(FP)
        for j in range(m + 1):
            FP[j:, j] = F[j]
            if j >= 1:
                FP[j - 1, j] = bypass_f[j - 1]
                FP[: j - 1, j] = _step(FP[: j - 1, j - 1], E[seq[j], seq[j + 1]])
        for j in range(m, -1, -1):
            GP[:j, j] = G[j + 1]
            if j <= m - 1:
                GP[j, j] = bypass_b[j]
                GP[j + 1 :, j] = _back(E[seq[j], seq[j + 1]], GP[j + 1 :, j + 1])
        pos = np.arange(m + 1)
        removed = np.arange(1, m + 1)
        reduced = np.where(pos[None, :] < removed[:, None], seq[pos], seq[pos + 1])
        x = seq[removed][:, None]
        into = _step(FP[:, :-1], E[reduced[:, :-1], x])
        total = (_step(into, E[x, reduced[:, 1:]]) + GP[:, 1:]).min(axis=(2, 3))
        p, g = np.unravel_index(int(np.argmin(total)), total.shape)
        rest = reduced[p]
        return float(total[p, g]), np.concatenate([rest[: g + 1], [seq[p + 1]], rest[g + 1 :]])

    def segment_swap(self, seq: np.ndarray, F: np.ndarray, G: np.ndarray):
        """Best swap of adjacent segments B = seq[i..j-1], C = seq[j..c-1], 1 <= i < j < c <= M+1.

        seq[i-1] -> C -> B -> seq[c]: head X[i] = F[i-1] into seq[j], through C (P[j, c-1]),
        the edge last of C -> seq[i], through B (P[i, j-1]), tail H[c] = seq[j-1] -> seq[c]
        -> G[c]. One numpy sweep per middle cut j covers every (i, c) by broadcasting.
        """
        m = self.m
        Es = self.E[seq[:, None], seq[None, :]]  # blocks in position order
        P = self.paths(seq)
        best, arg = np.inf, (1, 2, 3)
        for j in range(2, m + 1):
            head = _step(F[: j - 1], Es[: j - 1, j])  # (i, b, u) at seq[j], i = 1..j-1
            tail = _back(Es[j - 1, j + 1 :], G[j + 1 :])  # (c, b, v) at seq[j-1], c = j+1..M+1
            left = _step(head[:, None], P[j, j:m + 1][None])  # (i, c, b, u) at seq[c-1]
            right = _back(P[1:j, j - 1][:, None], tail[None])  # (i, c, b, v) at seq[i]
            link = Es[j : m + 1, 1:j].transpose(1, 0, 2, 3)  # (i, c) edge seq[c-1] -> seq[i]
            total = (_step(left, link) + right).min(axis=(2, 3))
            r = int(np.argmin(total))
            if total.flat[r] < best:
                i, c = np.unravel_index(r, total.shape)
                best, arg = float(total.flat[r]), (int(i) + 1, j, int(c) + j + 1)
        i, j, c = arg
        return best, np.concatenate([seq[:i], seq[j:c], seq[i:j], seq[c:]])

    def reversal(self, seq: np.ndarray, F: np.ndarray, G: np.ndarray):
        """Best reversal of seq[i..j] for 1 <= i < j <= M."""
        m, E = self.m, self.E
        # R[i, j][x, y]: cheapest walk from x in seq[j] down through seq[j-1].. to y in seq[i]
        R = np.empty((m + 2, m + 2) + self.zero.shape)
        for i in range(m, 0, -1):
            R[i, i] = self.zero
            R[i, i + 1 : m + 1] = _step(R[i + 1, i + 1 : m + 1], E[seq[i + 1], seq[i]])
        i, j = np.triu_indices(m, 1)
        i, j = i + 1, j + 1
        head = _step(F[i - 1], E[seq[i - 1], seq[j]])
        inner = _step(head, R[i, j])
        total = (_step(inner, E[seq[i], seq[j + 1]]) + G[j + 1]).min(axis=(1, 2))
        r = int(np.argmin(total))
        a, b = i[r], j[r]
        return float(total[r]), np.concatenate([seq[:a], seq[a : b + 1][::-1], seq[b + 1 :]])

    def descend(self, seq: np.ndarray, deadline: float) -> tuple[np.ndarray, float]:
        """Variable neighbourhood descent: relocation, then segment swap, then reversal.

        A bigger neighbourhood is scored only where the cheaper ones have nothing left, and
        any improvement returns to the cheapest. Returns (seq, cost).
        """
        moves = (self.relocation, self.segment_swap, self.reversal)
        level = 0
        while True:
            F, G = self.forward(seq), self.backward(seq)
            cost = self.cost(F)
            if self.m < 2 or self.clock() >= deadline:
                return seq, cost
            while level < len(moves) and self.clock() < deadline:
                value, cand = moves[level](seq, F, G)
                if value < cost - tol(cost):
                    seq, level = cand, 0
                    break
                level += 1
            else:  # nothing improves (or time is up)
                return seq, cost

    # --- start orders and kicks ----------------------------------------------------------
    def construct(self, rng: np.random.Generator) -> np.ndarray:
        """Cheapest insertion of the clusters in a random order."""
        seq = np.array([self.m, self.m + 1])
        for x in rng.permutation(self.m):
            seq = self.best_insertion(seq, int(x))
        return seq

    def assignment_tour(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """Assignment relaxation on the cheapest inter-cluster arcs, subtours patched (Karp).

        The assignment gives each cluster (and the depot, sink -> source) a successor at least
        cost; its cycles are merged into one by the cheapest exchange of two successors. With
        ``rng`` the arc costs are first scaled by U(1, 1.2), for a different start each time.
        """
        m = self.m
        A = self.arcs if rng is None else self.arcs * rng.uniform(1.0, 1.2, self.arcs.shape)
        A = np.where(np.isfinite(A), A, 1e300 / (m + 2))  # only the diagonal is inf
        _, succ = linear_sum_assignment(A)
        while True:
            cycle = np.zeros(m + 1, bool)
            v = m
            while not cycle[v]:
                cycle[v], v = True, succ[v]
            if cycle.all():
                break
            a, b = np.flatnonzero(cycle), np.flatnonzero(~cycle)
            old = A[a, succ[a]][:, None] + A[b, succ[b]][None, :]
            delta = A[a[:, None], succ[b][None, :]] + A[b[None, :], succ[a][:, None]] - old
            r, s = np.unravel_index(int(np.argmin(delta)), delta.shape)
            succ[a[r]], succ[b[s]] = succ[b[s]], succ[a[r]]
        seq, v = [m], succ[m]
        while v != m:
            seq.append(int(v))
            v = succ[v]
        return np.array(seq + [m + 1])

    def double_bridge(self, seq: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A B C D -> A C B D on the inner order (a segment swap; no edge is reversed).

        A may be empty, so the first cluster can move too. Cuts anywhere: on drone-like
        M = 50 and 35ftv170, kicks kept within M/5 clusters never found a new best.
        """
        inner = seq[1:-1]
        a, b, c = np.sort(rng.choice(len(inner) + 1, size=3, replace=False))
        inner = np.concatenate([inner[:a], inner[b:c], inner[a:b], inner[c:]])
        return np.concatenate([seq[:1], inner, seq[-1:]])

    def reinsert(self, seq: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """GLNS-style: remove a random cluster and its nearest (by cheapest arc either way),
        2..max(2, M/4) in all, and re-insert each at its cheapest gap, in random order.
        """
        count = min(int(rng.integers(2, max(3, self.m // 4 + 1))), self.m)
        x = int(rng.integers(self.m))
        out = np.append(x, self.near[x][: count - 1])
        kept = seq[~np.isin(seq, out)]
        for x in rng.permutation(out):
            kept = self.best_insertion(kept, int(x))
        return kept
