"""Benchmark of planner.chain.set_tsp: GTSPLIB tours and drone-like planner instances.

Run from the repo root: ``python -m tests.bench.bench_chain`` (or the file itself). Rows
marked "ils*" force the heuristic on instances the exact DP also solves, to show its gap.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np

if __package__ in (None, ""):  # run as a file: make the repo importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from planner.chain.set_tsp import solve_set_tsp

# Exact optimum of drone_instance(20, seed=0), by the Held-Karp DP without its memory cap
# (planner.chain.set_tsp._held_karp: 1.7 GB, 358 s on the loaded 2-core dev machine).
DRONE_20_OPTIMUM = 4795.820361211991


def drone_instance(m: int, seed: int = 0, moves: int = 5):
    """Planner-like instance: m landmarks, `moves` chords each (2 directed nodes per chord).

    Returns (costs, clusters, node_costs, start, end); start and end are the last two nodes.
    Travel is the gap from one move's end to the next move's start, scaled by a +-15 %
    direction-dependent "wind", so costs are asymmetric.
    """
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 1000, size=(m, 2))
    heads, tails, lengths = [], [], []
    for c in centres:
        r = rng.uniform(30, 80)
        for _ in range(moves):
            a, b = rng.uniform(0, 2 * np.pi, size=2)
            p = c + r * np.array([np.cos(a), np.sin(a)])
            q = c + r * np.array([np.cos(b), np.sin(b)])
            heads += [p, q]
            tails += [q, p]
            lengths += [np.linalg.norm(q - p)] * 2
    starts = np.array(heads + [[500.0, -100.0], [500.0, 1100.0]])
    ends = np.array(tails + [[500.0, -100.0], [500.0, 1100.0]])
    gap = starts[None, :, :] - ends[:, None, :]
    wind = 1.0 + 0.15 * np.cos(np.arctan2(gap[..., 1], gap[..., 0]) - 0.7)
    costs = np.linalg.norm(gap, axis=2) * wind
    n = len(starts)
    node_costs = np.zeros(n)
    node_costs[: n - 2] = np.array(lengths) * rng.uniform(1.0, 1.5, size=n - 2)
    clusters = [list(range(2 * moves * k, 2 * moves * (k + 1))) for k in range(m)]
    return costs, clusters, node_costs, n - 2, n - 1


def _timed(*args, **kwargs):
    """Solve, and also return the CPU seconds (wall time alone misleads on a shared machine)."""
    t0 = time.process_time()
    sol = solve_set_tsp(*args, **kwargs)
    return sol, time.process_time() - t0


def _row(name, clusters, nodes, result, known):
    sol, cpu_s = result
    gap = "" if known is None else f"{round(100 * (sol.cost / known - 1), 2) + 0.0:.2f}"
    known_s = "" if known is None else f"{known:.2f}"
    cost, time_s, cpu = f"{sol.cost:.2f}", f"{sol.elapsed_s:.3f}", f"{cpu_s:.3f}"
    cells = [name, clusters, nodes, sol.solver, cost, known_s, gap, time_s, cpu]
    return "| " + " | ".join(str(c) for c in cells) + " |"


def main() -> None:
    from tests.gtsplib import GTSPLIB_DIR, OPTIMA, load

    print("| instance | clusters | nodes | solver | cost | known opt | gap % | time s | cpu s |")
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|")
    if GTSPLIB_DIR.is_dir():
        for name in OPTIMA:  # listed by cluster count
            inst = load(name)
            result = _timed(inst.costs, inst.clusters)
            print(_row(name, len(inst.clusters), len(inst.costs), result, inst.optimum), flush=True)
    else:
        print(f"(GTSPLIB not found at {GTSPLIB_DIR}; skipped)")
    for m in (4, 8, 12, 16, 20):
        costs, clusters, w, s, t = drone_instance(m, seed=0)
        result = _timed(costs, clusters, start=s, end=t, node_costs=w)
        sol = result[0]
        known = sol.cost if sol.optimal else (DRONE_20_OPTIMUM if m == 20 else None)
        print(_row(f"drone{m}", m, len(costs), result, known), flush=True)
        if sol.optimal:
            with mock.patch("planner.chain.set_tsp._held_karp_fits", return_value=False):
                ils = _timed(costs, clusters, start=s, end=t, node_costs=w)
            print(_row(f"drone{m} ils*", m, len(costs), ils, known), flush=True)


if __name__ == "__main__":
    main()
