"""Transitions between local moves (paper §5.1, eqs. 6–9): routes around the no-fly zones,
the chain's edges, the turning term and the transition cost table.

Routes are checked with the exact segment test of planner.safety, not with the raster the
route planner itself uses.
"""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from planner import Safety, compute_field, plan_moves
from planner.chain import routes
from planner.chain.routes import Route, RoutePlanner, ZoneGraphs
from planner.chain.transitions import (
    Node,
    TransitionCamera,
    e_turn,
    edge_pairs,
    reveal_switch,
    transition_table,
)
from tests.planning_fixtures import (
    block,
    constructed_scene,
    ring_of_blocks,
    sample_scene,
    steps_m,
    walled_end_scene,
)

REGION = shapely.box(-800, -800, 800, 800)


def routes_between(structures, endpoints, pairs) -> tuple[Safety, list[Route | None]]:
    scene = constructed_scene(structures)
    safety = Safety.of(scene)
    planner = RoutePlanner(ZoneGraphs(safety, REGION), np.array(endpoints, float))
    return safety, planner.routes(pairs)


def assert_sound_route(safety: Safety, route: Route, a, b) -> None:
    """Ends at the endpoints, clear of every zone on the exact segment test, honest length."""
    pts = route.points
    np.testing.assert_allclose(pts[0], a, atol=1e-9)
    np.testing.assert_allclose(pts[-1], b, atol=1e-9)
    assert safety.flyable(pts).all(), "a route vertex is in a no-fly zone or out of altitude"
    legs = safety.segment_zone_index(pts[:-1], pts[1:])
    assert (legs < 0).all(), f"route leg {np.argmax(legs >= 0)} enters {safety.structures[legs.max()].label}"
    assert route.length_m == pytest.approx(steps_m(pts).sum())
    assert route.length_m >= np.linalg.norm(np.subtract(b, a)) - 1e-9


# ---- routes ---------------------------------------------------------------------------------

# 11 towers 20 m wide, 30 m apart, 150 m high: their zones (r_s = 20 m) merge into one wall
# from y = -180 to 180 that reaches 170 m, above the 120 m ceiling.
WALL = [block(-10, y - 10, 10, y + 10, 150.0, f"tower {i}") for i, y in enumerate(range(-150, 151, 30))]
WEST, EAST = (-120.0, 0.0, 40.0), (120.0, 0.0, 40.0)


def test_route_goes_around_a_wall_of_tall_buildings_not_through_it():
    safety, (there, back) = routes_between(WALL, [WEST, EAST], [(0, 1), (1, 0)])
    for route, (a, b) in ((there, (WEST, EAST)), (back, (EAST, WEST))):
        assert route is not None
        assert_sound_route(safety, route, a, b)
        assert not route.climbs
        assert np.abs(route.points[:, 1]).max() > 180.0, "the route must pass beyond an end of the wall"
        # around one end of the wall: at least the detour through the wall's end, not much more
        detour = 2 * np.hypot(120.0, 180.0)
        assert detour <= route.length_m <= 1.25 * detour


def test_a_route_asked_both_ways_is_found_once_and_flown_back_reversed():
    """The chain asks for u's exit to v's entry and for reversed v to reversed u: the same two
    points (here also given twice). The way back is the way there reversed, as short as
    routing it on its own."""
    endpoints = [WEST, EAST, EAST, (120.0, 60.0, 40.0)]
    safety, (there, back, back_too, other) = routes_between(WALL, endpoints, [(0, 1), (1, 0), (2, 0), (0, 3)])
    np.testing.assert_array_equal(back.points, there.points[::-1])
    assert back_too.length_m == back.length_m == there.length_m
    assert_sound_route(safety, back, EAST, WEST)
    _, (alone,) = routes_between(WALL, [EAST, WEST], [(0, 1)])
    assert back.length_m == pytest.approx(alone.length_m, abs=1e-6)
    assert other.points[-1, 1] == 60.0


def test_sight_line_clearance_is_the_free_distance_on_the_grid_and_to_it_off_it():
    """A level's clearance for sphere tracing: on the raster, the distance map of its cell (0 in
    a blocked cell); off it, the distance to the raster's rectangle, points of both in one call."""
    graph = ZoneGraphs(Safety.of(constructed_scene(WALL)), REGION).level(40.0)
    r = graph.raster
    ny, nx = r.covered.shape
    x1, y1 = r.x0 + nx * r.cell, r.y0 + ny * r.cell
    xy = np.array([[0.0, 0.0], [r.x0 - 30.0, 0.0], [x1 + 3.0, y1 + 4.0], [r.x0 + 0.5 * r.cell, r.y0 + 0.5 * r.cell], [0.5 * (r.x0 + x1), r.y0 - 7.0]])
    got = graph._clearance(xy)
    assert got[0] == 0.0, "inside the wall's zone"
    np.testing.assert_allclose(got[[1, 2, 4]], [30.0, 5.0, 7.0])
    assert got[3] == graph.free_m[0, 0] * graph.free_unit_m > 0.0, "the raster's corner cell"


def test_the_levels_next_to_those_built_are_built_ahead_as_they_would_be_on_demand():
    """After a plan the route levels one below the lowest and one above the highest built are
    built ahead (where an edit that lowers or raises a move routes next), never below the
    floor's level (20 m) or above the highest climb level (the 120 m ceiling); a level built
    ahead is the graph built on demand: corners, their sight lines and the distance map."""
    graphs = ZoneGraphs(Safety.of(constructed_scene(WALL)), REGION)
    graphs.level(60.0), graphs.level(80.0)
    assert graphs.ahead() == [(40.0, False), (100.0, False)]
    assert graphs.build_ahead()
    assert graphs.ahead() == [(20.0, False), (120.0, False)]
    graphs.build_ahead()
    assert graphs.ahead() == [] and not graphs.build_ahead()
    ahead = graphs.level(40.0)
    on_demand = ZoneGraphs(Safety.of(constructed_scene(WALL)), REGION).level(40.0)
    assert len(ahead.corners) == 4 and len(ahead.corner_edges[0]) > 0, "the wall's four corners"
    np.testing.assert_array_equal(ahead.corners, on_demand.corners)
    for got, want in zip(ahead.corner_edges, on_demand.corner_edges):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(ahead.free_m, on_demand.free_m)


def _march(a, b, start, end, clearance, min_step):
    """Sphere tracing one sight line at a time: the definition the batched trace must follow."""
    out = []
    for p, q, t, stop in zip(a, b, start, end):
        d = (q - p) / max(np.linalg.norm(q - p), 1e-9)
        while True:
            c = clearance((p + t * d)[None])[0]
            if c <= 0.0 or t >= stop:
                out.append(c > 0.0)
                break
            t = min(t + max(c, min_step), stop)
    return np.array(out)


def test_sight_lines_traced_together_are_each_traced_alone():
    """The batched sphere trace (lines packed as they finish) answers as tracing every line on
    its own does: lines through, beside, along and across the wall, some off the raster."""
    from planner.chain.routes import MIN_STEP_CELLS, _sphere_trace

    graph = ZoneGraphs(Safety.of(constructed_scene(WALL)), REGION).level(40.0)
    rng = np.random.default_rng(3)
    a, b = rng.uniform(-400, 400, (300, 2)), rng.uniform(-400, 400, (300, 2))
    a[:20, 0], b[:20, 0] = -45.0, -45.0  # along the wall's side
    length = np.linalg.norm(b - a, axis=1)
    start, end = np.minimum(rng.uniform(0, 10, 300), length), np.maximum(length - rng.uniform(0, 10, 300), 0.0)
    min_step = MIN_STEP_CELLS * graph.raster.cell
    clearances = [(graph._clearance, graph._clearance_at)]
    got = _sphere_trace(a, b, start, end, clearances, min_step)
    np.testing.assert_array_equal(got, _march(a, b, start, end, graph._clearance, min_step))
    assert 0 < got.sum() < len(got), "some lines blocked, some clear"
    few = slice(0, 6)  # fewer than SCALAR_LINES: each stepped on its own from the start
    np.testing.assert_array_equal(_sphere_trace(a[few], b[few], start[few], end[few], clearances, min_step),
                                  got[few])


def test_terrain_sight_lines_traced_together_are_each_traced_alone():
    """The same over a terrain model: the ground's distance map of one level (nodes by nearest,
    off the model blocked), for hill_town's 80 m level."""
    from planner.chain.routes import _sphere_trace, _TerrainSight

    safety = Safety.of(sample_scene("hill_town"))
    sight = _TerrainSight(safety.limits, 80.0, REGION)
    t = safety.limits.terrain
    rng = np.random.default_rng(4)
    lo, hi = (t.x0, t.y0), (t.x0 + t.cell * t.amsl.shape[1], t.y0 + t.cell * t.amsl.shape[0])
    a, b = rng.uniform(lo, hi, (200, 2)), rng.uniform(lo, hi, (200, 2))
    b[:10] = a[:10] + rng.normal(0.0, 300.0, (10, 2))  # some beyond the model
    length = np.linalg.norm(b - a, axis=1)
    got = _sphere_trace(a, b, np.zeros(200), length, [(sight.clearance, sight.clearance_at)], 0.5 * t.cell)
    np.testing.assert_array_equal(got, _march(a, b, np.zeros(200), length, sight.clearance, 0.5 * t.cell))
    assert 0 < got.sum() < len(got)


def test_a_level_graph_traces_each_endpoint_sight_line_once_per_pair_of_coordinates(monkeypatch):
    """A move's exit is the entry of it flown reversed: endpoints come twice. The graph traces
    one line per ordered pair of distinct coordinates, the next call only those from points
    not seen before, and its edges are those of tracing every pair of endpoints."""
    graph = ZoneGraphs(Safety.of(constructed_scene(WALL)), REGION).level(40.0)
    ends = np.array([[-120.0, 0.0], [120.0, 0.0], [-120.0, 0.0], [0.0, 250.0], [120.0, 0.0], [-90.0, -220.0]])
    traced = []
    real_together, real_visible = routes._visible_together, type(graph).visible
    monkeypatch.setattr(routes, "_visible_together", lambda graphs, a, *args: traced.append(sum(map(len, a))) or
                        real_together(graphs, a, *args))
    matrix, pts = graph.graph(ends)
    distinct, n_corner = 4, len(graph.corners)
    # A->B, A->A, A->C, A->D, B->A, B->B, B->C, B->D, C->B, C->D for the endpoints A B A C B D
    assert traced == [distinct * n_corner + 10], "to the corners, and i -> j once per coordinate pair"
    i, j = np.triu_indices(len(ends), 1)
    apart = ~np.all(ends[i] == ends[j], axis=1)  # (an edge between equal points weighs 0)
    stub = graph.stub_m
    want = real_visible(graph, ends[i], ends[j], skip_a=stub, skip_b=stub)
    np.testing.assert_array_equal(matrix[i, j].A1[apart] > 0.0, want[apart])
    assert want[apart].any() and not want[apart].all()
    to_corners = real_visible(graph, np.repeat(ends, n_corner, axis=0), np.tile(graph.corners, (len(ends), 1)),
                              skip_a=stub).reshape(len(ends), n_corner)
    np.testing.assert_array_equal(matrix[:len(ends), len(ends):].toarray() > 0.0, to_corners)
    traced.clear()
    moved = ends.copy()
    moved[3] = (10.0, 260.0)
    graph.graph(moved)
    assert traced == [n_corner + 4], "only the moved point's lines: to the corners and to the 4 others"


def test_point_keys_are_each_points_coordinates_as_bytes():
    endpoints = np.random.default_rng(2).normal(0.0, 100.0, (7, 3))
    xy = endpoints[:, :2]  # a view with rows of three, as the route planner passes them
    assert routes._point_keys(xy) == [np.asarray(p, float).tobytes() for p in xy]
    np.testing.assert_array_equal([np.frombuffer(k) for k in routes._point_keys(xy)], xy)


def test_level_graphs_built_together_are_those_built_one_by_one(monkeypatch):
    """The levels a search needs at once trace their sight lines in one trace (each level's on
    its own distance map, the terrain's too): the same graphs as built one after another."""
    structures = WALL + ring_of_blocks(300.0, 0.0, 60.0, 40.0, "Low ring")
    ends = np.array([[-120.0, 0.0], [120.0, 0.0], [300.0, 0.0], [0.0, 250.0], [-90.0, -220.0], [420.0, 30.0]])
    levels = [20.0, 40.0, 60.0, 80.0]
    alone = [ZoneGraphs(Safety.of(constructed_scene(structures)), REGION).level(level).graph(ends)
             for level in levels]
    graphs = ZoneGraphs(Safety.of(constructed_scene(structures)), REGION)
    level_graphs = [graphs.level(level) for level in levels]  # corners and their sight lines
    calls = []
    real_trace = routes._sphere_trace
    monkeypatch.setattr(routes, "_sphere_trace", lambda *args: calls.append(len(args[0])) or real_trace(*args))
    together = routes._graphs_together(level_graphs, ends)
    assert len(calls) == 1, "one trace for every level's new sight lines"
    for (got, got_pts), (want, want_pts) in zip(together, alone):
        np.testing.assert_array_equal(got_pts, want_pts)
        for attr in ("data", "indices", "indptr"):
            np.testing.assert_array_equal(getattr(got, attr), getattr(want, attr))
    assert len({g.nnz for g, _ in together}) > 1, "the levels' graphs differ"


def test_route_climbs_when_the_only_way_is_over():
    # a closed courtyard of 40 m buildings (zones up to 60 m) around the first endpoint
    ring = ring_of_blocks(0.0, 0.0, 70.0, 40.0, "Low wall")
    inside, outside = (0.0, 0.0, 30.0), (250.0, 30.0, 30.0)
    safety, (out, back) = routes_between(ring, [inside, outside], [(0, 1), (1, 0)])
    for route, (a, b) in ((out, (inside, outside)), (back, (outside, inside))):
        assert route is not None
        assert_sound_route(safety, route, a, b)
        assert route.climbs
        assert route.points[:, 2].max() > 60.0


def test_no_route_out_of_a_courtyard_walled_above_the_ceiling():
    ring = ring_of_blocks(0.0, 0.0, 70.0, 150.0, "High wall")
    _, routes = routes_between(ring, [(0.0, 0.0, 30.0), (250.0, 30.0, 30.0)], [(0, 1), (1, 0)])
    assert routes == [None, None]


def test_open_ground_route_is_the_straight_line():
    far = [block(500, 500, 520, 520, 30.0, "far away")]
    a, b = (-100.0, -50.0, 30.0), (150.0, 80.0, 60.0)
    safety, (route,) = routes_between(far, [a, b], [(0, 1)])
    assert_sound_route(safety, route, a, b)
    assert route.length_m == pytest.approx(np.linalg.norm(np.subtract(b, a)), rel=1e-6)


# ---- E_turn (eq. 9) and the chain's edges ----------------------------------------------------

EAST_V, NORTH_V = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])


@pytest.mark.parametrize("vectors, expected", [
    ((EAST_V, EAST_V, EAST_V, EAST_V), 0.0),  # straight through
    ((EAST_V, -EAST_V, EAST_V, -EAST_V), 1.0),  # full reversal twice: (2 + 1 + 1) / 4
    ((EAST_V, NORTH_V, NORTH_V, NORTH_V), 0.25),  # one right angle: (2 - 0 - 1) / 4
    ((EAST_V, -EAST_V, -EAST_V, -EAST_V), 0.5),  # a U-turn at the exit only: (2 + 1 - 1) / 4
])
def test_e_turn_hand_computed(vectors, expected):
    assert float(e_turn(*vectors)) == pytest.approx(expected)


def test_e_turn_is_vectorised_over_rows():
    d = np.stack([EAST_V, EAST_V])
    out = e_turn(d, np.stack([EAST_V, -EAST_V]), d, np.stack([EAST_V, EAST_V]))
    np.testing.assert_allclose(out, [0.0, 0.5])


# ---- the camera on a transition ------------------------------------------------------------


@pytest.mark.parametrize("q_src, q_dst, tie, k, mean", [
    ([0.8, 0.6, 0.1, 0.0], [0.0, 0.2, 0.5, 0.9], [0, 0, 0, 0], 2, (0.8 + 0.6 + 0.5 + 0.9) / 4),
    ([0.0, 0.0, 0.0], [0.3, 0.3, 0.3], [0, 0, 0], 0, 0.3),  # from the start view: look ahead
    ([0.4, 0.4, 0.0], [0.0, 0.0, 0.0], [-1e-6] * 3, 3, 0.8 / 3),  # to the end view: keep looking back
    ([0.0] * 4, [0.0] * 4, [-1e-6, -1e-6, 0, 0], 2, 0.0),  # nothing in view: pan at the halfway point
])
def test_reveal_switch_hand_computed(q_src, q_dst, tie, k, mean):
    ks, means = reveal_switch(np.array(q_src, float), np.array(q_dst, float), np.array(tie, float),
                              np.array([len(q_src)]))
    assert int(ks[0]) == k
    assert float(means[0]) == pytest.approx(mean, abs=1e-5)


def test_reveal_switch_is_vectorised_over_transitions():
    q_src = np.array([1.0, 0.0, 0.0, 1.0, 1.0])
    q_dst = np.array([0.0, 1.0, 1.0, 0.0, 0.0])
    ks, means = reveal_switch(q_src, q_dst, np.zeros(5), np.array([3, 2]))
    assert ks.tolist() == [1, 2] and means.tolist() == pytest.approx([1.0, 1.0])


def _camera(exit_view=(90.0, -10.0), entry_view=(90.0, -10.0), switch_m=200.0):
    return TransitionCamera(source=np.array([0.0, 50.0, 20.0]), target=np.array([400.0, 50.0, 20.0]),
                            switch_m=switch_m, exit_view=exit_view, entry_view=entry_view, m_per_deg=1.0)


ROUTE = np.c_[np.linspace(0.0, 400.0, 201), np.zeros(201), np.full(201, 40.0)]  # 2 m steps, due east


def test_transition_camera_looks_back_then_reveals_the_next_landmark():
    cam = _camera(exit_view=(0.0, -10.0), entry_view=(0.0, -10.0))
    heading, tilt = cam.views(ROUTE)
    assert heading[0] == pytest.approx(0.0) and heading[-1] == pytest.approx(0.0)  # joins the moves
    # a quarter of the way it looks back at the landmark left (west of north), at three quarters
    # ahead at the one approached (east of north): the landmark left stays in shot, then the pan
    quarter, three_quarters = 50, 150
    bearing = lambda i, c: np.degrees(np.arctan2(c[0] - ROUTE[i, 0], c[1] - ROUTE[i, 1]))
    assert heading[quarter] == pytest.approx(bearing(quarter, cam.source), abs=1.0)
    assert heading[three_quarters] == pytest.approx(bearing(three_quarters, cam.target), abs=1.0)
    assert np.all((tilt <= 0.0) & (tilt >= -90.0))


# 2 m steps; the heading follows its target at <= 1 deg/m, the ease into the entry view adds at
# most 1.5 deg/m (a smoothstep's peak over a span of 1 m per degree)
MAX_STEP_DEG = 2.0 * (1.0 + 1.5) + 1e-6


def test_transition_camera_turns_no_faster_than_its_pan_rate_and_joins_both_views():
    for exit_view, entry_view in (((0.0, -10.0), (0.0, -10.0)), ((170.0, -80.0), (-100.0, 0.0))):
        heading, tilt = _camera(exit_view, entry_view).views(ROUTE)
        assert (heading[0], tilt[0]) == pytest.approx(exit_view)
        assert (heading[-1], tilt[-1]) == pytest.approx(entry_view)
        step = np.abs((np.diff(heading) + 180.0) % 360.0 - 180.0)
        assert step.max() <= MAX_STEP_DEG
        assert np.abs(np.diff(tilt)).max() <= MAX_STEP_DEG


def test_transition_camera_passing_over_its_landmark_does_not_spin():
    over = TransitionCamera(source=np.array([200.0, 0.0, 0.0]), target=None, switch_m=400.0,
                            exit_view=(-90.0, -10.0), entry_view=(90.0, -10.0), m_per_deg=1.0)
    heading, _ = over.views(ROUTE)
    step = np.abs((np.diff(heading) + 180.0) % 360.0 - 180.0)
    assert step.max() <= MAX_STEP_DEG, "the look-at heading flips 180 degrees right above it"


def _line_node(landmark: str | None, move: int, reverse: bool, x0: float) -> Node:
    pts = np.c_[np.linspace(x0, x0 + 10.0, 11), np.zeros(11), np.full(11, 40.0)]
    if landmark is None:
        pts = pts[:1]
    n = len(pts)
    return Node(landmark, move, reverse, pts, np.zeros(n), np.full(n, -10.0), 0.5 if landmark else 0.0)


def test_edge_pairs_join_different_landmarks_only_and_respect_start_and_end():
    nodes = [_line_node(None, -1, False, 0.0), _line_node(None, -1, False, 500.0)]
    for landmark, n_moves in (("A", 2), ("B", 1)):
        for j in range(n_moves):
            for rev in (False, True):
                nodes.append(_line_node(landmark, j, rev, 100.0 * len(nodes)))
    pairs = edge_pairs(nodes)
    assert len(set(pairs)) == len(pairs)
    assert all(v != 0 for _, v in pairs), "an edge into the start view"
    assert all(u != 1 for u, _ in pairs), "an edge out of the end view"
    assert (0, 1) not in pairs, "start straight to end would skip every landmark"
    assert all(nodes[u].landmark != nodes[v].landmark for u, v in pairs if u > 1 and v > 1)
    a_nodes, b_nodes = range(2, 6), range(6, 8)
    expected = ({(0, v) for v in range(2, 8)} | {(u, 1) for u in range(2, 8)}
                | {(u, v) for u in a_nodes for v in b_nodes} | {(v, u) for u in a_nodes for v in b_nodes})
    assert set(pairs) == expected


def test_edge_pairs_without_landmarks_is_start_to_end():
    nodes = [_line_node(None, -1, False, 0.0), _line_node(None, -1, False, 500.0)]
    assert edge_pairs(nodes) == [(0, 1)]


# ---- the transition table ------------------------------------------------------------------


@pytest.fixture(scope="module")
def walled_end_table():
    """Every edge from the start reaches the tower, no edge reaches the end."""
    scene = walled_end_scene()
    safety = Safety.of(scene)
    field = compute_field(scene, "Tower", safety)
    moves = plan_moves(scene, "Tower", field, safety)
    nodes = [Node.of_pose(scene.request.start), Node.of_pose(scene.request.end)]
    nodes += [Node.of_move(m, j, rev) for j, m in enumerate(moves.candidates) for rev in (False, True)]
    n = len(nodes)
    points = np.array([nd.exit for nd in nodes] + [nd.entry for nd in nodes])
    endpoint_of = {(i, "exit"): i for i in range(n)} | {(i, "entry"): n + i for i in range(n)}
    planner = RoutePlanner(ZoneGraphs(safety, REGION), points)
    pairs = edge_pairs(nodes)
    return safety, nodes, pairs, transition_table(nodes, {"Tower": field}, planner, endpoint_of, pairs)


def test_transition_costs_finite_where_reachable_and_inf_where_not(walled_end_table):
    _, _, pairs, table = walled_end_table
    into_tower = [(u, v) for u, v in pairs if u == 0]
    into_end = [(u, v) for u, v in pairs if v == 1]
    assert into_tower and into_end
    assert all(np.isfinite(table.cost[p]) for p in into_tower)
    assert all(table.cost[p] == np.inf for p in into_end)
    assert set(table.routes) == set(into_tower)
    off_edges = np.ones_like(table.cost, dtype=bool)
    off_edges[tuple(np.array(into_tower).T)] = False
    assert np.all(table.cost[off_edges] == np.inf), "a finite cost on a pair that is not an edge"


def test_the_landmarks_looked_at_are_their_fields_at_the_samples_within_reach():
    """Q of the landmark a transition leaves (row 0) and approaches (row 1) at its samples: the
    field where the sample is within its viewing space (plus two voxels), 0 elsewhere or where
    the route has no landmark at that end; the same values as sampling route by route."""
    from planner.chain.transitions import _looked_at

    scene = walled_end_scene()
    field = compute_field(scene, "Tower", Safety.of(scene))
    rng = np.random.default_rng(5)
    counts = np.array([40, 25, 60, 2])
    pts = field.centroid_m + rng.normal(0.0, field.max_distance_m, (counts.sum(), 3))
    src, dst = np.array([0, -1, 0, -1]), np.array([-1, 0, -1, 0])
    q_src, q_dst = _looked_at(pts, counts, src, dst, ["Tower"], {"Tower": field})
    reach = field.max_distance_m + 2.0 * field.voxel_m
    for rows, s, d in zip(np.split(np.arange(len(pts)), np.cumsum(counts)[:-1]), src, dst):
        near = np.linalg.norm(pts[rows] - field.centroid_m, axis=1) <= reach
        want = np.where(near, field.sample(pts[rows]), 0.0)
        np.testing.assert_array_equal(q_src[rows], want if s == 0 else 0.0)
        np.testing.assert_array_equal(q_dst[rows], want if d == 0 else 0.0)
    assert (q_src > 0).any() and (q_dst > 0).any()


def test_transition_cost_is_the_sum_of_its_terms_and_routes_are_safe(walled_end_table):
    safety, nodes, _, table = walled_end_table
    for (u, v), route in table.routes.items():
        assert_sound_route(safety, route, nodes[u].exit, nodes[v].entry)
        eq, er, et = table.e_quality[u, v], table.e_rot[u, v], table.e_turn[u, v]
        assert table.cost[u, v] == pytest.approx(eq + er + et)  # eq. (6)
        assert 0.0 <= eq <= 1.0 and 0.0 <= et <= 1.0 and er >= 0.0


def test_the_pan_rate_limit_is_numpys_step_by_step_filter_bit_for_bit():
    """The rate-limited heading (worked in Python floats) is what wrapping and clipping each step
    with numpy gives, to the bit: signed zeros, ties at the limit and zero-length steps included;
    no step turns more than its limit."""
    from planner.chain.transitions import _rate_limited, _wrap

    rng = np.random.default_rng(7)
    for trial in range(400):
        n = int(rng.integers(1, 40))
        heading = rng.uniform(-400.0, 400.0, n)
        if trial % 3 == 0:
            heading = np.round(heading)  # turns that meet the limit exactly
        steps = rng.choice([0.0, 0.5, 1.0, rng.uniform(0.0, 10.0)], n - 1)
        s = np.r_[0.0, np.cumsum(steps)]
        rate = float(rng.choice([0.0, 0.37, 1.0, 3.0]))
        start = float(rng.choice([0.0, -0.0, 180.0, rng.uniform(-180.0, 180.0)]))
        if trial % 4 == 1:
            heading[:] = start  # no turn at all: zero turns against zero limits
        want = np.array(heading, dtype=float)
        want[0] = start
        limit = rate * np.diff(s)
        for i in range(1, n):
            want[i] = want[i - 1] + np.clip(_wrap(heading[i] - want[i - 1]), -limit[i - 1], limit[i - 1])
        got = _rate_limited(heading, s, rate, start)
        assert got.tobytes() == want.tobytes()
        assert (np.abs(np.diff(got)) <= limit + 1e-9).all()
