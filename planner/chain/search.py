"""Iterated local search over cluster orders, for chains too big for the exact DP.

A candidate is an order of the free clusters; its cost is exact: the layered DP picks the best
node per cluster ("cluster optimisation"). Both neighbourhoods are scored for every move at
once with forward/backward DP vectors, so one local-search step is O(M) numpy calls:

- relocation (Or-opt): move one cluster to any other gap;
- reversal (2-opt): reverse a segment. Costs are asymmetric, so the reversed inner path is
  re-optimised (its own DP product), not assumed to keep its cost.

Kicks alternate a double bridge (segment swap, no reversal) and a random removal of a few
clusters followed by cheapest re-insertion. Forbidden (inf) edges are replaced by a penalty
larger than any finite path, so the search first minimises how many it uses.
"""

from __future__ import annotations

import time

import numpy as np

from planner.chain.reduced import Reduced


def search_order(red: Reduced, rng: np.random.Generator, deadline: float) -> list[int]:
    """Best order of ``red``'s free clusters found before ``deadline`` (perf_counter time)."""
    space = _Space(red)
    m = red.m
    seq = space.construct(rng)
    seq, cost = space.descend(seq, deadline)
    best, best_cost = seq, cost
    patience = _patience(m)
    stall = 0
    kick = 0
    while m >= 2 and stall < patience and time.perf_counter() < deadline:
        kick += 1
        cand = space.double_bridge(seq, rng) if kick % 2 else space.reinsert_some(seq, rng)
        cand, cand_cost = space.descend(cand, deadline)
        if cand_cost < best_cost - _tol(best_cost):
            best, best_cost, stall = cand, cand_cost, 0
        else:
            stall += 1
        if cand_cost <= cost + _tol(cost):
            seq, cost = cand, cand_cost
    return [int(k) for k in best[1:-1]]


def _patience(m: int) -> int:
    """Kicks without a new best before stopping; more clusters, more chances to improve.

    On 21eil101 (measured) new bests still came up to ~140 kicks apart; 10 M covers that.
    """
    return 10 * m


def _tol(cost: float) -> float:
    return 1e-9 * max(1.0, abs(cost))


def _step(F: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """out[..., b, v] = min_u F[..., b, u] + blocks[..., u, v]."""
    return np.minimum.reduce(F[..., :, :, None] + blocks[..., None, :, :], axis=-2)


def _back(blocks: np.ndarray, G: np.ndarray) -> np.ndarray:
    """out[..., b, u] = min_v blocks[..., u, v] + G[..., b, v]."""
    return np.minimum.reduce(blocks[..., None, :, :] + G[..., :, None, :], axis=-1)


class _Space:
    """Padded cluster-to-cluster cost blocks; sequences run source M -> ... -> sink M + 1."""

    def __init__(self, red: Reduced):
        m, nb = red.m, red.entry.shape[0]
        sizes = np.diff(red.offsets)
        k = int(max(nb, sizes.max()))
        E = np.full((m + 2, m + 2, k, k), np.inf)
        for a in range(m):
            ka = sizes[a]
            for c in range(m):
                if c != a:
                    E[a, c, :ka, : sizes[c]] = red.D[red.nodes(a), red.nodes(c)]
            E[m, a, :nb, :ka] = red.entry[:, red.nodes(a)]
            E[a, m + 1, :ka, :nb] = red.exit[red.nodes(a)]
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

    def best_insertion(self, seq: np.ndarray, x: int) -> np.ndarray:
        F, G = self.forward(seq), self.backward(seq)
        into = _step(F[:-1], self.E[seq[:-1], x])
        total = (_step(into, self.E[x, seq[1:]]) + G[1:]).min(axis=(1, 2))
        g = int(np.argmin(total))
        return np.concatenate([seq[: g + 1], [x], seq[g + 1 :]])

    # --- neighbourhoods ------------------------------------------------------------------
    def relocations(self, seq: np.ndarray, F: np.ndarray, G: np.ndarray):
        """Cost of moving the cluster at position p (1..M) into gap g of the rest, all at once.

        Returns (costs (M, M), reduced sequences (M, M + 1)); the move (p, g) gives
        reduced[p - 1] with cluster seq[p] inserted after its position g.
        """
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
        return total, reduced

    def reversals(self, seq: np.ndarray, F: np.ndarray, G: np.ndarray):
        """Cost of reversing seq[i..j] for every 1 <= i < j <= M: returns (costs, i, j)."""
        m, E = self.m, self.E
        k = self.ident.shape[1]
        zero = np.full((k, k), np.inf)
        np.fill_diagonal(zero, 0.0)
        # R[i, j][x, y]: cheapest walk from x in seq[j] down through seq[j-1].. to y in seq[i]
        R = np.empty((m + 2, m + 2, k, k))
        for i in range(m, 0, -1):
            R[i, i] = zero
            R[i, i + 1 : m + 1] = _step(R[i + 1, i + 1 : m + 1], E[seq[i + 1], seq[i]])
        i, j = np.triu_indices(m, 1)
        i, j = i + 1, j + 1
        head = _step(F[i - 1], E[seq[i - 1], seq[j]])
        inner = _step(head, R[i, j])
        total = (_step(inner, E[seq[i], seq[j + 1]]) + G[j + 1]).min(axis=(1, 2))
        return total, i, j

    def descend(self, seq: np.ndarray, deadline: float) -> tuple[np.ndarray, float]:
        """Local search: best relocation until none improves, then the best reversal; repeat.

        Relocations are the cheaper neighbourhood, so reversals are scored only at their
        local optima (variable neighbourhood descent). Returns (seq, cost).
        """
        flipped_last = False
        while True:
            F, G = self.forward(seq), self.backward(seq)
            cost = self.cost(F)
            if self.m < 2 or time.perf_counter() >= deadline:
                return seq, cost
            moved, reduced = self.relocations(seq, F, G)
            p, g = np.unravel_index(int(np.argmin(moved)), moved.shape)
            if moved[p, g] < cost - _tol(cost):
                rest = reduced[p]
                seq = np.concatenate([rest[: g + 1], [seq[p + 1]], rest[g + 1 :]])
                flipped_last = False
                continue
            if flipped_last:
                return seq, cost
            flipped, ri, rj = self.reversals(seq, F, G)
            r = int(np.argmin(flipped))
            if flipped[r] >= cost - _tol(cost):
                return seq, cost
            a, b = ri[r], rj[r]
            seq = np.concatenate([seq[:a], seq[a : b + 1][::-1], seq[b + 1 :]])
            flipped_last = True

    # --- construction and kicks ----------------------------------------------------------
    def construct(self, rng: np.random.Generator) -> np.ndarray:
        """Cheapest insertion of the clusters in a random order."""
        seq = np.array([self.m, self.m + 1])
        for x in rng.permutation(self.m):
            seq = self.best_insertion(seq, int(x))
        return seq

    def double_bridge(self, seq: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A B C D -> A C B D on the inner order (a segment swap; no edge is reversed).

        A may be empty, so the first cluster can move too.
        """
        inner = seq[1:-1]
        a, b, c = np.sort(rng.choice(len(inner) + 1, size=3, replace=False))
        inner = np.concatenate([inner[:a], inner[b:c], inner[a:b], inner[c:]])
        return np.concatenate([seq[:1], inner, seq[-1:]])

    def reinsert_some(self, seq: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Remove 2..max(2, M/4) random clusters and re-insert each at its cheapest gap."""
        count = int(rng.integers(2, max(3, self.m // 4 + 1)))
        out = rng.choice(seq[1:-1], size=min(count, self.m), replace=False)
        kept = seq[~np.isin(seq, out)]
        for x in rng.permutation(out):
            kept = self.best_insertion(kept, int(x))
        return kept
