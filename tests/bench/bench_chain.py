"""Benchmark of planner.chain.set_tsp: GTSPLIB tours and drone-like planner instances.

Run from the repo root: ``python -m tests.bench.bench_chain [--limit S] [--cpu-clock]``.
Rows marked "ils*" force the heuristic on instances the exact DP also solves, to show its
gap. "cpu s" is the CPU time of this process plus its worker processes, and every row
carries the 1-minute load average: the dev machine is shared, so wall time alone misleads.
``--cpu-clock`` (FLYBY_CHAIN_CLOCK=cpu) stops every worker after ``--limit`` seconds of its
own CPU time, which is what the limit means on two free cores.

GTSPLIB files come from tests/gtsplib.py's folder (FLYBY_GTSPLIB_DIR overrides it, e.g. for
the full collection); the drone3d rows are compared with the best values of 120 s runs
stored in tests/bench/chain_best.json (``--reference`` recomputes them).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import sys
import time
from pathlib import Path
from unittest import mock

import numpy as np

if __package__ in (None, ""):  # run as a file: make the repo importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from planner import solve_set_tsp

# Exact optimum of drone_instance(20, seed=0), by the Held-Karp DP without its memory cap
# (planner.chain.set_tsp._held_karp: 1.7 GB, 358 s on the loaded 2-core dev machine).
DRONE_20_OPTIMUM = 4795.820361211991
BEST_FILE = Path(__file__).with_name("chain_best.json")
DRONE3D_SIZES = (30, 40, 50)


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


CLIMB, DESCENT = 4.0, 0.5  # energy per metre up / down, relative to a metre of level flight


def flight_energy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Level distance plus CLIMB per metre gained and DESCENT per metre lost, a -> b (3D)."""
    d = b - a
    dz = d[..., 2]
    return np.hypot(d[..., 0], d[..., 1]) + CLIMB * np.maximum(dz, 0) - DESCENT * np.minimum(dz, 0)


def drone3d_instance(m: int, seed: int = 0, moves: int = 5):
    """3D planner-like instance: climbing costs more than descending, in moves and transits.

    Landmarks of height 20-150 m stand in 1000 x 1000 m; each move is a helical arc around
    one (radius 30-80 m) from one altitude to another, flown either way (2 directed nodes),
    so a move's own cost depends on its direction too. Start and end are on the ground.
    Returns (costs, clusters, node_costs, start, end); start and end are the last two nodes.
    """
    rng = np.random.default_rng(seed)
    centres = rng.uniform(0, 1000, size=(m, 2))
    tops = rng.uniform(20, 150, size=m)
    heads, tails, node_costs = [], [], []
    for c, top in zip(centres, tops):
        r = rng.uniform(30, 80)
        for _ in range(moves):
            a, b = rng.uniform(0, 2 * np.pi, size=2)
            za, zb = rng.uniform(10, top + 30, size=2)
            p = np.r_[c + r * np.array([np.cos(a), np.sin(a)]), za]
            q = np.r_[c + r * np.array([np.cos(b), np.sin(b)]), zb]
            arc = r * abs(b - a)
            for x, y in ((p, q), (q, p)):
                heads.append(x)
                tails.append(y)
                node_costs.append(arc + flight_energy(x, y) - np.linalg.norm(y[:2] - x[:2]))
    ground = [[500.0, -100.0, 0.0], [500.0, 1100.0, 0.0]]
    starts, ends = np.array(heads + ground), np.array(tails + ground)
    costs = flight_energy(ends[:, None, :], starts[None, :, :])
    n = len(starts)
    clusters = [list(range(2 * moves * k, 2 * moves * (k + 1))) for k in range(m)]
    return costs, clusters, np.r_[node_costs, 0.0, 0.0], n - 2, n - 1


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _timed(*args, **kwargs):
    """Solve; also return CPU seconds of this process and of the worker processes it waited for."""
    t0, c0 = time.process_time(), _children_cpu()
    sol = solve_set_tsp(*args, **kwargs)
    return sol, time.process_time() - t0 + _children_cpu() - c0


def _row(name, clusters, nodes, result, known):
    sol, cpu_s = result
    gap = "" if known is None else f"{round(100 * (sol.cost / known - 1), 2) + 0.0:.2f}"
    known_s = "" if known is None else f"{known:.2f}"
    cost, time_s, cpu = f"{sol.cost:.2f}", f"{sol.elapsed_s:.3f}", f"{cpu_s:.3f}"
    load = f"{os.getloadavg()[0]:.1f}"
    cells = [name, clusters, nodes, sol.solver, cost, known_s, gap, time_s, cpu, load]
    return "| " + " | ".join(str(c) for c in cells) + " |"


def gtsplib_rows(limit: float) -> None:
    from tests.gtsplib import GTSPLIB_DIR, KNOWN, read_gtsplib

    if not GTSPLIB_DIR.is_dir():
        print(f"(GTSPLIB not found at {GTSPLIB_DIR}; skipped)")
        return
    for name in sorted(KNOWN, key=lambda k: (int(re.match(r"\d+", k).group()), k)):
        path = GTSPLIB_DIR / f"{name}.gtsp"
        if path.is_file():
            inst = read_gtsplib(path)
            result = _timed(inst.costs, inst.clusters, time_limit_s=limit)
            print(_row(name, len(inst.clusters), len(inst.costs), result, inst.optimum), flush=True)


def drone_rows(limit: float) -> None:
    for m in (4, 8, 12, 16, 20):
        costs, clusters, w, s, t = drone_instance(m, seed=0)
        result = _timed(costs, clusters, start=s, end=t, node_costs=w, time_limit_s=limit)
        sol = result[0]
        known = sol.cost if sol.optimal else (DRONE_20_OPTIMUM if m == 20 else None)
        print(_row(f"drone{m}", m, len(costs), result, known), flush=True)
        if sol.optimal:
            with mock.patch("planner.chain.set_tsp._held_karp_fits", return_value=False):
                ils = _timed(costs, clusters, start=s, end=t, node_costs=w, time_limit_s=limit)
            print(_row(f"drone{m} ils*", m, len(costs), ils, known), flush=True)


def drone3d_rows(limit: float) -> None:
    best = json.loads(BEST_FILE.read_text())["drone3d"] if BEST_FILE.is_file() else {}
    for m in DRONE3D_SIZES:
        costs, clusters, w, s, t = drone3d_instance(m, seed=0)
        result = _timed(costs, clusters, start=s, end=t, node_costs=w, time_limit_s=limit)
        known = best.get(str(m), {}).get("cost")
        print(_row(f"drone3d{m}", m, len(costs), result, known), flush=True)


def reference(limit: float, seed: int) -> None:
    """Recompute chain_best.json's drone3d values with ``limit``-second runs of ``seed``."""
    data = json.loads(BEST_FILE.read_text()) if BEST_FILE.is_file() else {"drone3d": {}}
    for m in DRONE3D_SIZES:
        costs, clusters, w, s, t = drone3d_instance(m, seed=0)
        sol, cpu_s = _timed(costs, clusters, start=s, end=t, node_costs=w, time_limit_s=limit,
                            seed=seed)
        old = data["drone3d"].get(str(m))
        if old is None or sol.cost < old["cost"]:
            data["drone3d"][str(m)] = {
                "cost": sol.cost,
                "order": sol.order,
                "how": f"solve_set_tsp(drone3d_instance({m}, seed=0), time_limit_s={limit}, "
                f"seed={seed}), FLYBY_CHAIN_CLOCK={os.environ.get('FLYBY_CHAIN_CLOCK', 'wall')}"
                f", {cpu_s:.0f} CPU s, load {os.getloadavg()[0]:.1f}",
            }
        print(f"drone3d{m}: {sol.cost:.2f} (stored best {data['drone3d'][str(m)]['cost']:.2f})")
        BEST_FILE.write_text(json.dumps(data, indent=1) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=float, default=10.0, help="time_limit_s per solve")
    parser.add_argument("--cpu-clock", action="store_true", help="limits in CPU s per worker")
    parser.add_argument("--only", choices=("gtsplib", "drone", "drone3d"), action="append")
    parser.add_argument("--reference", type=int, metavar="SEED", help="recompute the best values")
    args = parser.parse_args()
    if args.cpu_clock:
        os.environ["FLYBY_CHAIN_CLOCK"] = "cpu"  # read by planner.chain.search, workers inherit it
    if args.reference is not None:
        reference(args.limit, args.reference)
        return
    print(f"time_limit_s = {args.limit}, clock = {'CPU per worker' if args.cpu_clock else 'wall'}")
    print("| instance | clusters | nodes | solver | cost | known | gap % | time s | cpu s | load |")
    print("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    rows = {"gtsplib": gtsplib_rows, "drone": drone_rows, "drone3d": drone3d_rows}
    for part in args.only or rows:
        rows[part](args.limit)


if __name__ == "__main__":
    main()
