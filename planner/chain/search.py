"""Iterated local search over cluster orders, for chains too big for the exact DP.

A candidate is an order of the free clusters; its cost is exact: the layered DP picks the best
node per cluster ("cluster optimisation" inside every move, not only at the end). The
neighbourhoods of :mod:`planner.chain.neighbourhoods` score every move of a kind at once.

A run starts from an order, descends, then repeats kick + descent, keeping the result when
it is not worse. Kicks are mostly double bridges (a random segment swap), with one in four a
GLNS-style removal of related clusters and cheapest re-insertion: on drone-like M = 50 and
35ftv170 the bridges found nearly every new best. A run ends after ``_patience`` kicks
without a new best and the worker restarts, up to ``_RUNS`` runs or the deadline. Start
orders: the assignment-relaxation tour (worker 0's first run), the same relaxation on
randomly perturbed arc costs, or cheapest insertion in a random order.

Limits over a second use two processes with fixed seeds (worker w draws from the seed
sequence (seed, w)); the cheaper result wins, ties to the lower worker. For a seed the
answer is therefore deterministic unless the deadline cuts a run short.

Benchmarks on a shared machine may set FLYBY_CHAIN_CLOCK=cpu: every worker then stops after
``time_limit_s`` seconds of its own CPU time, as if it had a core to itself.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from planner.chain.neighbourhoods import Space, tol
from planner.chain.reduced import Reduced

_RUNS = 4  # runs per worker: the first start order, then restarts
_PARALLEL_MIN_M = 12  # below this a second process costs more than the whole search
_KICKS = ("bridge", "bridge", "bridge", "related")
_GRACE_S = 1.0  # how long past its deadline a child may take to report


def workers_for(time_limit_s: float, m: int) -> int:
    """Processes to use: both cores when the limit is over a second and the problem is big."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return 2 if time_limit_s > 1.0 and m >= _PARALLEL_MIN_M and (cores or 1) >= 2 else 1


def search_order(red: Reduced, seed: int, budget_s: float, workers: int = 1) -> list[int]:
    """Best order of ``red``'s free clusters found within ``budget_s`` seconds from now.

    Workers after the first run in fresh interpreters (``python -m planner.chain.search``):
    unlike fork they are safe in a threaded caller (the studio), and unlike multiprocessing's
    spawn they never re-import the caller's main module. perf_counter is a system-wide
    monotonic clock, so every worker compares against the same wall deadline.
    """
    deadline = time.perf_counter() + budget_s
    with tempfile.TemporaryDirectory(prefix="flyby-chain-") as tmp:
        jobs = [(red, seed, w, deadline, budget_s) for w in range(1, workers)]
        children = [_start_child(job, Path(tmp)) for job in jobs]
        results = [run_worker(red, seed, 0, deadline, budget_s)]
        results += [r for r in (_collect(child, deadline) for child in children) if r]
    return min(results)[2]


def _start_child(job: tuple, tmp: Path) -> subprocess.Popen | None:
    path = tmp / f"worker{job[2]}.pickle"
    path.write_bytes(pickle.dumps(job))
    root = str(Path(__file__).resolve().parents[2])
    paths = [root, os.environ.get("PYTHONPATH", "")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in paths if p))
    cmd = [sys.executable, "-m", "planner.chain.search", str(path)]
    try:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    except OSError:  # no second process here: the first worker's answer stands alone
        return None


def _collect(child: subprocess.Popen | None, deadline: float):
    """A child's (cost, worker, order), or None if it failed or overran the deadline."""
    if child is None:
        return None
    wait = max(0.0, deadline - time.perf_counter()) + _GRACE_S
    if _cpu_clock():  # the child's CPU deadline may lie far beyond the wall one
        wait = None
    try:
        out, _ = child.communicate(timeout=wait)
    except subprocess.TimeoutExpired:
        child.kill()
        child.communicate()
        return None
    return pickle.loads(out) if child.returncode == 0 else None


def _cpu_clock() -> bool:
    return os.environ.get("FLYBY_CHAIN_CLOCK") == "cpu"


def run_worker(red: Reduced, seed: int, worker: int, deadline: float, budget_s: float):
    """One worker's runs; returns (cost, worker, order) so that min() breaks ties by worker."""
    if _cpu_clock():
        space = Space(red, clock=time.process_time)
        deadline = time.process_time() + budget_s
    else:
        space = Space(red)
    rng = np.random.default_rng([seed, worker])
    best, best_cost = None, np.inf
    for run in range(_RUNS):
        if run and space.clock() >= deadline:
            break
        if run == 0 and worker == 0:
            start = space.assignment_tour()
        elif (run + worker) % 2:
            start = space.assignment_tour(rng)
        else:
            start = space.construct(rng)
        seq, cost = _ils(space, start, rng, deadline)
        if best is None or cost < best_cost - tol(best_cost):
            best, best_cost = seq, cost
    return best_cost, worker, [int(k) for k in best[1:-1]]


def _ils(space: Space, seq: np.ndarray, rng: np.random.Generator, deadline: float):
    seq, cost = space.descend(seq, deadline)
    best, best_cost = seq, cost
    stall = kick = 0
    while space.m >= 2 and stall < _patience(space.m) and space.clock() < deadline:
        kind = _KICKS[kick % len(_KICKS)]
        kick += 1
        cand = space.double_bridge(seq, rng) if kind == "bridge" else space.reinsert(seq, rng)
        cand, cand_cost = space.descend(cand, deadline)
        if cand_cost < best_cost - tol(best_cost):
            best, best_cost, stall = cand, cand_cost, 0
        else:
            stall += 1
        if cand_cost <= cost + tol(cost):
            seq, cost = cand, cand_cost
    return best, best_cost


def _patience(m: int) -> int:
    """Kicks without a new best before a run ends and the worker restarts.

    35ftv170 from some starts stays 3.5 % above the optimum for hundreds of kicks while other
    starts reach it within 20, so runs are short and restarts many.
    """
    return 3 * m


if __name__ == "__main__":  # a worker process: job pickle in, (cost, worker, order) out
    job = pickle.loads(Path(sys.argv[1]).read_bytes())
    sys.stdout.buffer.write(pickle.dumps(run_worker(*job)))
