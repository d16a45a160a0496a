"""Tests of planner.chain.set_tsp against independent oracles.

Oracles: brute-force enumeration (small random instances), GTSPLIB literature optima read
with an independent TSPLIB95 reader (tests/gtsplib.py), and hand-made instances whose answer
is forced by construction.
"""

from __future__ import annotations

import itertools
import json
import os
import re
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.chain.neighbourhoods import Space
from planner.chain.reduced import reduce_problem
from planner.chain.search import _GRACE_S, run_worker, workers_for
from planner.chain.set_tsp import ChainError, ChainSolution, solve_set_tsp
from tests.bench.bench_chain import (
    BEST_FILE,
    DRONE3D_SIZES,
    drone3d_instance,
    drone_instance,
    flight_energy,
)
from tests.gtsplib import GTSPLIB_DIR, OPTIMA, load, read_gtsplib, tour_cost
from tests.shared import needs

INF = np.inf

needs_gtsplib = needs(GTSPLIB_DIR)


def n_clusters(name: str) -> int:
    return int(re.match(r"\d+", name).group())


SMALL = sorted((k for k in OPTIMA if n_clusters(k) <= 16), key=n_clusters)
MEDIUM = [k for k in OPTIMA if 20 <= n_clusters(k) <= 22]


def heuristic_only():
    """Force the heuristic path, whatever the size (it is otherwise used only for big M)."""
    return mock.patch("planner.chain.set_tsp._held_karp_fits", return_value=False)


@pytest.fixture
def cpu_clock(monkeypatch):
    """Time limits in CPU seconds per worker: quality tests measure the search, not the load
    of a shared machine (on free cores the two clocks agree)."""
    monkeypatch.setenv("FLYBY_CHAIN_CLOCK", "cpu")


# --- oracles ------------------------------------------------------------------------------


def walk_cost(costs, node_costs, path, *, closed, endpoints=()):
    """Independent evaluation: edges along path (+ closing edge), node costs of cluster nodes."""
    edges = list(itertools.pairwise(path))
    if closed and len(path) > 1:
        edges.append((path[-1], path[0]))
    total = sum(costs[u, v] for u, v in edges if u != v)
    if node_costs is not None:
        total += sum(node_costs[v] for v in path if v not in endpoints)
    return float(total)


def brute_force(costs, clusters, start=None, end=None, node_costs=None, order=None):
    """Cheapest cost by enumerating every cluster order and node choice."""
    closed = start is None and end is None
    head = [start] if start is not None else []
    tail = [end] if end is not None else []
    orders = [order] if order is not None else itertools.permutations(range(len(clusters)))
    best = INF
    for perm in orders:
        for picks in itertools.product(*(clusters[k] for k in perm)):
            path = head + list(picks) + tail
            cost = walk_cost(costs, node_costs, path, closed=closed, endpoints={start, end})
            best = min(best, cost)
    return best


def check_path(sol: ChainSolution, clusters, start, end, order=None):
    """Shape of a valid answer: endpoints in place, exactly one node of every cluster."""
    inner = sol.path[(start is not None) : len(sol.path) - (end is not None)]
    if start is not None:
        assert sol.path[0] == start
    if end is not None:
        assert sol.path[-1] == end
    owner = {v: k for k, c in enumerate(clusters) for v in c}
    visited = [owner[v] for v in inner]
    assert sorted(visited) == list(range(len(clusters)))
    assert sol.order == visited
    if order is not None:
        assert visited == list(order)


# --- random small instances vs brute force ------------------------------------------------


@st.composite
def instances(draw):
    """Small asymmetric instances with inf edges, node costs and every endpoint mode."""
    m = draw(st.integers(0, 4))
    sizes = draw(st.lists(st.integers(1, 3), min_size=m, max_size=m))
    mode = draw(st.sampled_from(["path", "path", "closed", "free-start", "free-end", "loop"]))
    if mode == "closed" and m == 0:
        mode = "path"
    seed = draw(st.integers(0, 2**32 - 1))
    p_inf = draw(st.sampled_from([0.0, 0.2, 0.5]))
    rng = np.random.default_rng(seed)
    n = sum(sizes) + 2
    costs = rng.integers(-5, 30, size=(n, n)).astype(float)  # negative costs are allowed
    costs[rng.random((n, n)) < p_inf] = INF
    perm = rng.permutation(n)  # clusters and endpoints spread over the index range
    clusters = [sorted(perm[o : o + s].tolist()) for o, s in zip(np.cumsum([0] + sizes), sizes)]
    s, t = int(perm[-2]), int(perm[-1])
    start, end = {
        "path": (s, t),
        "closed": (None, None),
        "free-start": (None, t),
        "free-end": (s, None),
        "loop": (s, s),
    }[mode]
    node_costs = rng.integers(0, 10, size=n).astype(float) if draw(st.booleans()) else None
    order = [int(k) for k in rng.permutation(m)]
    return costs, clusters, start, end, node_costs, order


def solve_or_inf(*args, **kwargs):
    try:
        return solve_set_tsp(*args, **kwargs)
    except ChainError:
        return None


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(instances())
def test_exact_modes_match_brute_force(inst):
    costs, clusters, start, end, node_costs, order = inst
    for given_order in (None, order):
        expected = brute_force(costs, clusters, start, end, node_costs, given_order)
        sol = solve_or_inf(
            costs, clusters, start=start, end=end, order=given_order, node_costs=node_costs
        )
        if not np.isfinite(expected):
            assert sol is None, f"expected ChainError, got {sol}"
            continue
        assert sol is not None and sol.optimal
        assert sol.cost == pytest.approx(expected)
        check_path(sol, clusters, start, end, given_order)
        closed = start is None and end is None
        assert sol.cost == pytest.approx(
            walk_cost(costs, node_costs, sol.path, closed=closed, endpoints={start, end})
        )


@settings(max_examples=50, deadline=None)
@given(instances())
def test_heuristic_matches_brute_force_on_small_instances(inst):
    costs, clusters, start, end, node_costs, _ = inst
    expected = brute_force(costs, clusters, start, end, node_costs)
    with heuristic_only():
        sol = solve_or_inf(costs, clusters, start=start, end=end, node_costs=node_costs)
    if not np.isfinite(expected):
        assert sol is None
        return
    assert sol is not None and sol.solver in ("ils", "trivial")
    assert sol.cost == pytest.approx(expected)
    check_path(sol, clusters, start, end)


# --- hand-made instances ------------------------------------------------------------------


def one_way_chain(m: int):
    """Single-node clusters 0..m-1, start m, end m+1; only s->0->1->..->m-1->t is cheap."""
    n = m + 2
    costs = np.full((n, n), 100.0)
    for u, v in zip([m] + list(range(m)), list(range(m)) + [m + 1]):
        costs[u, v] = 1.0
    return costs, [[k] for k in range(m)], m, m + 1


def test_direction_of_asymmetric_edges():
    costs, clusters, s, t = one_way_chain(6)
    sol = solve_set_tsp(costs, clusters, start=s, end=t)
    assert sol.path == [s, 0, 1, 2, 3, 4, 5, t]
    assert sol.cost == 7.0
    back = solve_set_tsp(costs, clusters, start=t, end=s)  # against the grain: all 100s
    assert back.cost > 100
    transposed = solve_set_tsp(costs.T, clusters, start=t, end=s)
    assert transposed.path == sol.path[::-1] and transposed.cost == 7.0


def test_no_cluster_is_just_start_to_end():
    costs = np.array([[0.0, 4.0], [9.0, 0.0]])
    sol = solve_set_tsp(costs, [], start=0, end=1)
    assert (sol.path, sol.cost, sol.optimal, sol.order) == ([0, 1], 4.0, True, [])
    assert solve_set_tsp(costs, [], start=1, end=0).cost == 9.0
    assert solve_set_tsp(costs, [], start=0, end=0).path == [0, 0]
    assert solve_set_tsp(costs, [], start=None, end=1).path == [1]
    with pytest.raises(ChainError):
        solve_set_tsp(np.array([[0.0, INF], [1.0, 0.0]]), [], start=0, end=1)


def test_one_cluster_picks_the_cheapest_node():
    # nodes 0..2 form the cluster, 3 = start, 4 = end
    costs = np.full((5, 5), 10.0)
    costs[3, :3] = [1.0, 2.0, 3.0]
    costs[:3, 4] = [5.0, 1.0, 1.0]
    w = np.array([0.0, 0.0, -2.0, 50.0, 50.0])  # endpoint costs must never be charged
    sol = solve_set_tsp(costs, [[0, 1, 2]], start=3, end=4, node_costs=w)
    assert (sol.path, sol.cost) == ([3, 2, 4], 2.0)
    tour = solve_set_tsp(costs, [[0, 1, 2]], node_costs=w)  # tour of one node: just its cost
    assert (tour.path, tour.cost) == ([2], -2.0)


def test_infeasible_raises_chain_error_in_every_method():
    costs, clusters, s, t = one_way_chain(5)
    costs[:, 2] = INF  # cluster 2 cannot be entered
    for kwargs in ({}, {"order": [0, 1, 2, 3, 4]}):
        with pytest.raises(ChainError, match="no finite path visits every cluster"):
            solve_set_tsp(costs, clusters, start=s, end=t, **kwargs)
    with heuristic_only(), pytest.raises(ChainError, match="heuristic"):
        solve_set_tsp(costs, clusters, start=s, end=t)
    assert issubclass(ChainError, ValueError)


def test_given_order_is_followed_even_when_worse():
    costs, clusters, s, t = one_way_chain(4)
    sol = solve_set_tsp(costs, clusters, start=s, end=t, order=[3, 2, 1, 0])
    assert sol.path == [s, 3, 2, 1, 0, t] and sol.solver == "layered-dp" and sol.optimal
    assert sol.cost == 500.0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"costs": np.zeros((3, 4))}, "square"),
        ({"clusters": [[0, 1], [1, 2]]}, "overlap"),
        ({"clusters": [[0], []]}, "non-empty"),
        ({"clusters": [[0, 7]]}, "out of range"),
        ({"start": 0}, "inside cluster"),
        ({"end": 9}, "end must be a node index"),
        ({"order": [0, 0]}, "order must list every cluster"),
        ({"node_costs": np.zeros(3)}, "node_costs must have shape"),
        ({"costs": np.array([[0, np.nan, 1, 1, 1]] + [[1.0] * 5] * 4)}, "NaN"),
        ({"time_limit_s": -1.0}, "time_limit_s"),
        ({"clusters": [], "start": None, "end": None}, "needs at least one cluster"),
    ],
)
def test_bad_input_raises_value_error(kwargs, message):
    args = {"costs": np.ones((5, 5)), "clusters": [[0, 1], [2]], "start": 3, "end": 4} | kwargs
    costs, clusters = args.pop("costs"), args.pop("clusters")
    with pytest.raises(ValueError, match=message):
        solve_set_tsp(costs, clusters, **args)


# --- node costs ---------------------------------------------------------------------------


def test_node_costs_equal_folding_them_into_incoming_edges():
    costs, clusters, w, s, t = drone_instance(6, seed=3)
    folded = costs + w[None, :]  # w[s] is never entered; w[t] is 0
    native = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w)
    plain = solve_set_tsp(folded, clusters, start=s, end=t)
    assert native.cost == pytest.approx(plain.cost) and native.path == plain.path
    assert native.cost == pytest.approx(brute_force_order_dp(costs, clusters, s, t, w))


def brute_force_order_dp(costs, clusters, s, t, w):
    """Oracle for mid-size M: every order (itertools), node choice by a plain-Python DP."""
    best = INF
    for perm in itertools.permutations(range(len(clusters))):
        reach = {s: 0.0}
        for k in perm:
            reach = {v: w[v] + min(c + costs[u, v] for u, c in reach.items()) for v in clusters[k]}
        best = min(best, min(c + costs[u, t] for u, c in reach.items()))
    return best


def test_cluster_constant_node_costs_shift_cost_not_path():
    costs, clusters, w, s, t = drone_instance(6, seed=5)
    base = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w)
    shift = np.zeros_like(w)
    extra = [3.0, -1.0, 7.5, 0.0, 2.0, 11.0]
    for k, c in enumerate(clusters):
        shift[c] = extra[k]
    shifted = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w + shift)
    assert shifted.path == base.path
    assert shifted.cost == pytest.approx(base.cost + sum(extra))


# --- drone-like instances: heuristic vs exact ---------------------------------------------


@pytest.mark.parametrize("m", [1, 2, 5, 8, 11])
def test_heuristic_finds_the_exact_optimum_on_drone_instances(m):
    costs, clusters, w, s, t = drone_instance(m, seed=m)
    exact = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w)
    assert exact.optimal and exact.solver == "held-karp"
    with heuristic_only():
        # a roomy limit so both runs stop on patience, never on the clock
        found = solve_set_tsp(
            costs, clusters, start=s, end=t, node_costs=w, seed=1, time_limit_s=60
        )
        again = solve_set_tsp(
            costs, clusters, start=s, end=t, node_costs=w, seed=1, time_limit_s=60
        )
    assert found.cost == pytest.approx(exact.cost) and not found.optimal
    assert found.path == again.path  # deterministic for a seed (it stopped on patience)
    check_path(found, clusters, s, t)


def test_planner_sized_calls_are_fast_and_exact():
    costs, clusters, w, s, t = drone_instance(12, seed=0)
    sol = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w)
    # ~0.09 s of CPU on the dev machine; the bounds leave room for a busy CI machine
    assert sol.solver == "held-karp" and sol.optimal and sol.elapsed_s < 2.5
    sol = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w, order=list(range(12)))
    assert sol.solver == "layered-dp" and sol.elapsed_s < 0.5


@pytest.mark.parametrize("limit", [0.5, 1.5])  # one worker, then two processes
def test_time_limit_is_respected_by_the_heuristic(limit):
    costs, clusters, w, s, t = drone_instance(30, seed=0)
    sol = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w, time_limit_s=limit)
    # a late child is waited for at most _GRACE_S past the deadline, then dropped
    assert sol.solver == "ils" and sol.elapsed_s < limit + 1.0 + (_GRACE_S if limit > 1 else 0)
    check_path(sol, clusters, s, t)
    assert sol.cost == pytest.approx(walk_cost(costs, w, sol.path, closed=False, endpoints={s, t}))


# --- GTSPLIB ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "fmt, weights",
    [
        ("FULL_MATRIX", "0 1 2  1 0 3  2 3 0"),
        ("LOWER_DIAG_ROW", "0  1 0  2 3 0"),
        ("UPPER_ROW", "1 2  3"),
        ("UPPER_DIAG_ROW", "0 1 2  0 3  0"),
    ],
)
def test_gtsplib_reader_explicit_formats(tmp_path, fmt, weights):
    text = (
        f"NAME: t\nTYPE: GTSP\nDIMENSION: 3\nGTSP_SETS: 2\nEDGE_WEIGHT_TYPE: EXPLICIT\n"
        f"EDGE_WEIGHT_FORMAT: {fmt}\nEDGE_WEIGHT_SECTION\n{weights}\n"
        "GTSP_SET_SECTION:\n1 1 3 -1\n2 2 -1\nEOF\n"
    )
    (tmp_path / "t.gtsp").write_text(text)
    inst = read_gtsplib(tmp_path / "t.gtsp")
    expected = np.array([[INF, 1, 2], [1, INF, 3], [2, 3, INF]])
    assert np.array_equal(inst.costs, expected) and inst.clusters == [[0, 2], [1]]


def pinned_path_optimum(inst, node_cost: float = 0.0, time_limit_s: float = 10.0):
    """Tour -> path reduction: start at a node a of the smallest cluster, end at a copy a'."""
    c0 = min(range(len(inst.clusters)), key=lambda k: len(inst.clusters[k]))
    others = [c for k, c in enumerate(inst.clusters) if k != c0]
    n = len(inst.costs)
    best = None
    for a in inst.clusters[c0]:
        big = np.full((n + 1, n + 1), INF)
        big[:n, :n] = inst.costs
        big[n, :n] = inst.costs[a]
        big[:n, n] = inst.costs[:, a]
        sol = solve_set_tsp(
            big,
            others,
            start=a,
            end=n,
            node_costs=np.full(n + 1, node_cost),
            time_limit_s=time_limit_s,
        )
        check_path(sol, others, a, n)
        if best is None or sol.cost < best.cost:
            best = sol
    return best


@needs_gtsplib
@pytest.mark.parametrize("name", SMALL)
def test_gtsplib_small_tours_reach_the_optimum(name):
    inst = load(name)
    sol = solve_set_tsp(inst.costs, inst.clusters)
    assert sol.optimal and sol.solver == "held-karp" and sol.elapsed_s < 10
    assert sol.cost == inst.optimum
    assert tour_cost(inst.costs, sol.path) == inst.optimum  # evaluated by the oracle
    check_path(sol, inst.clusters, None, None)


@needs_gtsplib
@pytest.mark.parametrize("name", ["4br17", "7ftv33", "8ftv35", "11berlin52", "16eil76"])
def test_gtsplib_as_paths_through_the_pinning_reduction(name):
    inst = load(name)
    assert pinned_path_optimum(inst).cost == inst.optimum
    # a constant node cost w on every cluster node: the path's M - 1 nodes pay it
    shifted = pinned_path_optimum(inst, node_cost=5.0)
    assert shifted.cost == inst.optimum + 5.0 * (len(inst.clusters) - 1)


@needs_gtsplib
@pytest.mark.parametrize("name", ["7ftv33", "8ftv35"])  # 4br17's reversed optimum ties
def test_gtsplib_asymmetric_direction(name):
    inst = load(name)
    sol = solve_set_tsp(inst.costs, inst.clusters)
    assert tour_cost(inst.costs, sol.path) == inst.optimum
    # the instance discriminates direction: the same tour backwards costs something else ...
    assert tour_cost(inst.costs, sol.path[::-1]) != inst.optimum
    # ... and on the transposed matrix the optimum is the reverse of an optimal tour
    back = solve_set_tsp(inst.costs.T, inst.clusters)
    assert back.cost == inst.optimum
    assert tour_cost(inst.costs, back.path[::-1]) == inst.optimum


@needs_gtsplib
def test_gtsplib_given_order_reproduces_the_optimum():
    inst = load("16eil76")
    best = solve_set_tsp(inst.costs, inst.clusters)
    rotated = best.order[3:] + best.order[:3]  # a tour's order may start anywhere
    sol = solve_set_tsp(inst.costs, inst.clusters, order=rotated)
    assert sol.solver == "layered-dp" and sol.optimal and sol.cost == inst.optimum
    worse = solve_set_tsp(inst.costs, inst.clusters, order=list(range(16)))
    assert worse.cost > inst.optimum


@needs_gtsplib
@pytest.mark.slow
@pytest.mark.parametrize("name", MEDIUM)
def test_gtsplib_20_to_22_clusters_reach_the_optimum(name, cpu_clock):
    inst = load(name)
    # the spec is the optimum within 10 s on 2 cores; 6 s checks it with room
    sol = solve_set_tsp(inst.costs, inst.clusters, time_limit_s=6.0)
    assert sol.solver == "ils" and not sol.optimal
    assert tour_cost(inst.costs, sol.path) == sol.cost == inst.optimum
    check_path(sol, inst.clusters, None, None)


@needs_gtsplib
@pytest.mark.slow
def test_gtsplib_20_clusters_as_path_reach_the_optimum(cpu_clock):
    inst = load("20kroA100")
    sol = pinned_path_optimum(inst, time_limit_s=6.0)
    assert sol.solver == "ils" and sol.cost == inst.optimum


@needs_gtsplib
@pytest.mark.slow
def test_gtsplib_40kroA200_within_half_a_percent(cpu_clock):
    inst = load("40kroA200")
    sol = solve_set_tsp(inst.costs, inst.clusters, time_limit_s=10.0)
    assert tour_cost(inst.costs, sol.path) == sol.cost
    assert inst.optimum <= sol.cost <= 1.005 * inst.optimum
    check_path(sol, inst.clusters, None, None)


@needs_gtsplib
@pytest.mark.slow
def test_gtsplib_40kroA200_made_asymmetric_keeps_its_optimum(cpu_clock):
    """c'(u, v) = c(u, v) + p(u) - p(v) changes every edge, not one tour: the optimum stays."""
    inst = load("40kroA200")
    p = np.random.default_rng(4).integers(0, 3000, len(inst.costs)).astype(float)
    skewed = inst.costs + p[:, None] - p[None, :]
    off = np.where(np.isfinite(skewed), skewed, 0.0)  # the diagonal is inf
    assert np.abs(off - off.T).max() > 1000  # strongly asymmetric
    sol = solve_set_tsp(skewed, inst.clusters, time_limit_s=10.0)
    assert tour_cost(skewed, sol.path) == sol.cost == tour_cost(inst.costs, sol.path)
    assert inst.optimum <= sol.cost <= 1.005 * inst.optimum


# --- the local search's parts ---------------------------------------------------------------


def packed(costs, clusters, s, t, w):
    """The reduced problem solve_set_tsp hands to the search (open path s -> t)."""
    c = np.array(costs, dtype=float)
    np.fill_diagonal(c, INF)
    groups = [np.asarray(g) for g in clusters]
    return reduce_problem(c, groups, w, s, t, None, list(range(len(groups))))


def rescored(space, seq):
    return space.cost(space.forward(seq))


def swapped(seq, i, j, c):
    return np.concatenate([seq[:i], seq[j:c], seq[i:j], seq[c:]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_neighbourhood_scores_its_best_move_exactly(seed):
    """Each neighbourhood's vectorised score equals rescoring every move one by one."""
    costs, clusters, w, s, t = drone3d_instance(8, seed=seed)
    space = Space(packed(costs, clusters, s, t, w))
    m = space.m
    seq = np.r_[m, np.random.default_rng(seed).permutation(m), m + 1]
    F, G = space.forward(seq), space.backward(seq)
    triples = list(itertools.combinations(range(1, m + 2), 3))
    gaps = range(1, m + 1)
    moved = [np.insert(np.delete(seq, p), g, seq[p]) for p in range(1, m + 1) for g in gaps]
    flipped = [np.r_[seq[:i], seq[i : j + 1][::-1], seq[j + 1 :]] for i, j in triples_2(m)]
    for move, every in (
        (space.relocation, moved),
        (space.segment_swap, [swapped(seq, *x) for x in triples]),
        (space.reversal, flipped),
    ):
        value, order = move(seq, F, G)
        assert sorted(order) == sorted(seq) and order[0] == m and order[-1] == m + 1
        assert value == pytest.approx(rescored(space, order))
        assert value == pytest.approx(min(rescored(space, o) for o in every))


def triples_2(m):
    return [(i, j) for i in range(1, m + 1) for j in range(i + 1, m + 1)]


def test_descent_ends_in_a_local_optimum_of_all_three_neighbourhoods():
    costs, clusters, w, s, t = drone3d_instance(10, seed=3)
    space = Space(packed(costs, clusters, s, t, w))
    seq, cost = space.descend(space.construct(np.random.default_rng(0)), deadline=INF)
    F, G = space.forward(seq), space.backward(seq)
    assert cost == pytest.approx(rescored(space, seq))
    for move in (space.relocation, space.segment_swap, space.reversal):
        assert move(seq, F, G)[0] >= cost - 1e-9


def test_assignment_tour_follows_the_only_cheap_cycle():
    costs, clusters, s, t = one_way_chain(9)
    space = Space(packed(costs, clusters, s, t, np.zeros(len(costs))))
    assert space.assignment_tour().tolist() == [9, *range(9), 10]
    noisy = space.assignment_tour(np.random.default_rng(0))  # perturbed costs: same forced cycle
    assert noisy.tolist() == [9, *range(9), 10]


def test_assignment_tour_patches_subtours_into_one_order():
    costs, clusters, w, s, t = drone3d_instance(20, seed=1)
    space = Space(packed(costs, clusters, s, t, w))
    for rng in (None, np.random.default_rng(1), np.random.default_rng(2)):
        tour = space.assignment_tour(rng)
        assert tour[0] == 20 and tour[-1] == 21 and sorted(tour) == list(range(22))


def test_dominated_nodes_leave_the_search_but_not_the_answer():
    """Copies of cluster 0's nodes that cost 1 more to enter: the search drops them."""
    costs, clusters, w, s, t = drone3d_instance(6, seed=2)
    n, extra = len(costs), clusters[0]
    big = np.empty((n + len(extra),) * 2)
    big[:n, :n] = costs
    big[n:, :n] = costs[extra]
    big[:, n:] = big[:, extra] + 1.0
    w2 = np.r_[w, w[extra]]
    padded = [clusters[0] + list(range(n, n + len(extra)))] + clusters[1:]
    space = Space(packed(big, padded, s, t, w2))
    assert space.E.shape[-1] == len(extra)  # the copies are gone from every block
    exact = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w)
    with heuristic_only():
        found = solve_set_tsp(big, padded, start=s, end=t, node_costs=w2, time_limit_s=60)
    assert found.cost == pytest.approx(exact.cost) and max(found.path) < n


# --- asymmetric instances with known optima -------------------------------------------------


def sub_instance(inst, m, seed):
    """Random clusters of 2-4 nodes drawn from a GTSPLIB matrix, plus distinct start and end."""
    rng = np.random.default_rng(seed)
    sizes = rng.integers(2, 5, size=m)
    nodes = rng.permutation(len(inst.costs))[: sizes.sum() + 2]
    costs = inst.costs[np.ix_(nodes, nodes)]
    clusters = [list(range(o, o + k)) for o, k in zip(np.r_[0, np.cumsum(sizes)[:-1]], sizes)]
    return costs, clusters, len(nodes) - 2, len(nodes) - 1


@needs_gtsplib
@pytest.mark.parametrize("name, m, seed", [("7ftv33", 7, 0), ("8ftv35", 7, 1), ("8ftv35", 9, 2)])
def test_asymmetric_sub_instances_reach_the_known_optimal_order(name, m, seed):
    costs, clusters, s, t = sub_instance(load(name), m, seed)
    exact = solve_set_tsp(costs, clusters, start=s, end=t)
    if m <= 7:  # independent oracle: every cluster order, nodes by a plain-Python DP
        zero = np.zeros(len(costs))
        assert exact.cost == pytest.approx(brute_force_order_dp(costs, clusters, s, t, zero))
    reverse = solve_set_tsp(costs, clusters, start=s, end=t, order=exact.order[::-1])
    assert reverse.cost > exact.cost  # asymmetric: the optimal order backwards is worse
    with heuristic_only():
        found = solve_set_tsp(costs, clusters, start=s, end=t, time_limit_s=60, seed=seed)
    assert found.cost == exact.cost
    again = solve_set_tsp(costs, clusters, start=s, end=t, order=found.order)
    assert again.cost == exact.cost


@needs_gtsplib
@pytest.mark.parametrize("name", ["7ftv33", "8ftv35"])
def test_heuristic_reaches_asymmetric_gtsplib_optima(name):
    inst = load(name)
    with heuristic_only():
        sol = solve_set_tsp(inst.costs, inst.clusters, time_limit_s=60)
    assert sol.solver == "ils" and tour_cost(inst.costs, sol.path) == sol.cost == inst.optimum


# --- drone-like 3D instances ---------------------------------------------------------------


def test_drone3d_climbing_costs_more_than_descending():
    low, high = np.array([0.0, 0.0, 10.0]), np.array([30.0, 40.0, 60.0])
    level = low + [30.0, 40.0, 0.0]
    assert flight_energy(low, high) > flight_energy(high, low) > flight_energy(low, level)
    costs, clusters, w, s, _ = drone3d_instance(6, seed=0)
    assert costs[s, clusters[0][0]] > costs[clusters[0][0], s]  # taking off vs landing
    assert not np.allclose(w[0::2][:30], w[1::2][:30])  # a move climbs one way, descends back


def test_two_workers_are_deterministic_and_keep_the_cheaper():
    costs, clusters, w, s, t = drone3d_instance(12, seed=4, moves=2)
    exact = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w)
    workers = workers_for(60, 12)
    assert workers == (2 if len(os.sched_getaffinity(0)) >= 2 else 1)
    with heuristic_only():  # a roomy limit: every worker stops on patience, never on the clock
        found = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w, time_limit_s=60)
    assert found.cost == pytest.approx(exact.cost)
    # the same workers run here one after the other give the same answer
    red = packed(costs, clusters, s, t, w)
    alone = min(run_worker(red, 0, k, INF, INF) for k in range(workers))
    assert found.order == [int(k) for k in alone[2]]


def test_drone3d_30_to_50_are_valid_and_near_the_stored_best(cpu_clock):
    """One CPU second per solve (one worker): far less than the spec's 10 s, so 2 % is the bar."""
    best = json.loads(BEST_FILE.read_text())["drone3d"]
    for m in DRONE3D_SIZES:
        costs, clusters, w, s, t = drone3d_instance(m, seed=0)
        sol = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w, time_limit_s=1.0)
        check_path(sol, clusters, s, t)
        walked = walk_cost(costs, w, sol.path, closed=False, endpoints={s, t})
        assert sol.cost == pytest.approx(walked)
        assert best[str(m)]["cost"] <= sol.cost <= 1.02 * best[str(m)]["cost"]


@pytest.mark.slow
@pytest.mark.parametrize("m, bar", [(30, 0.01), (40, 0.01), (50, 0.005)])
def test_drone3d_near_the_stored_best_in_ten_seconds(m, bar, cpu_clock):
    """The spec: M = 50 within 0.5 % of the 120 s best. M = 40 (seed 0) ends at +0.52 %
    (seeds 1 and 2 reach the best), so 30 and 40 are held to 1 %."""
    best = json.loads(BEST_FILE.read_text())["drone3d"][str(m)]["cost"]
    costs, clusters, w, s, t = drone3d_instance(m, seed=0)
    sol = solve_set_tsp(costs, clusters, start=s, end=t, node_costs=w, time_limit_s=10.0)
    assert best - 1e-6 <= sol.cost <= (1 + bar) * best
