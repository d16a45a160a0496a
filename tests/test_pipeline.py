"""The chain end to end (paper §5, DESIGN §7): every sample scene planned through
planner.pipeline.Planner, and the flight checked against the request and the no-fly zones.

Each scene is planned once per session (the ``plans`` fixture); London and New York are
marked slow but run by default.
"""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely
from scipy.spatial import cKDTree

from planner import KeyView, PlanningError, Pose, RequestError, Trajectory, cache, fly, pipeline
from planner.field.camera import Camera
from planner.field.quality import compute_field
from planner.cache import flush_writes
from planner.chain import routes
from planner.pipeline import without_landmarks
from tests.planning_fixtures import (
    angle_diff_deg,
    assert_path_safe,
    assert_view_angles_valid,
    pose_miss,
    sample_scene,
    scene_params,
    steps_m,
    walled_end_scene,
    with_request,
)

ALL = scene_params()
JOIN_M = 2.0  # arc length at each end of a move where smoothing into the transition may cut it


def move_blocks(traj: Trajectory) -> list[tuple[str, int, int]]:
    """(landmark, first, last + 1) of each run of "move:NAME" samples, in flying order."""
    runs = []
    for label, group in itertools.groupby(enumerate(traj.segment), key=lambda e: e[1]):
        idx = [i for i, _ in group]
        if label != "transition":
            assert label.startswith("move:"), f"unexpected segment label {label!r}"
            runs.append((label[len("move:"):], idx[0], idx[-1] + 1))
    return runs


def _misses(points: np.ndarray, path: np.ndarray) -> tuple[float, float]:
    """Largest distance from ``points`` to ``path``: away from the ends of ``points``, and overall."""
    miss = cKDTree(path).query(points)[0]
    s = np.r_[0.0, np.cumsum(steps_m(points))]
    inner = (s > JOIN_M) & (s < s[-1] - JOIN_M)
    return float(miss[inner].max()), float(miss.max())


@pytest.mark.parametrize("name", ALL)
def test_each_landmark_is_filmed_once_by_its_chosen_candidate(plans, name):
    result, scene = plans.result(name), sample_scene(name)
    traj = result.trajectory
    blocks = move_blocks(traj)
    assert [b[0] for b in blocks] == list(result.landmarks), "one contiguous block per landmark, in order"
    assert sorted(result.landmarks) == sorted(lm.name for lm in scene.landmarks)
    assert set(result.chosen) == set(result.landmarks) == set(result.reversed)
    for landmark, i0, i1 in blocks:
        move = result.moves[landmark].candidates[result.chosen[landmark]]
        flown = traj.positions_m[i0:i1]
        # the candidate and the block follow each other to within 1 m; only near their ends,
        # where the one spline over the chain rounds off the joins to the transitions, may
        # they part by a little more
        for what, points, path in (("candidate not flown", move.positions_m, traj.positions_m),
                                   ("block strays from the candidate", flown, move.positions_m)):
            inner, overall = _misses(points, path)
            assert inner <= 1.0, f"{landmark}: {what} ({inner:.2f} m off)"
            assert overall <= 2.0, f"{landmark}: a join cuts {overall:.2f} m off"
        ends = move.positions_m[[-1, 0]] if result.reversed[landmark] else move.positions_m[[0, -1]]
        assert np.linalg.norm(flown[0] - ends[0]) < np.linalg.norm(flown[0] - ends[1]), \
            f"{landmark}: flown the wrong way round"


@pytest.mark.parametrize("name", ALL)
def test_flight_is_continuous_and_collision_free(plans, name):
    traj, safety = plans.result(name).trajectory, plans.safety(name)
    assert steps_m(traj.positions_m).max() <= 1.0
    assert_path_safe(safety, traj.positions_m, name)
    assert safety.polyline_violation(traj.positions_m) is None
    assert plans.result(name).min_clearance_m >= safety.radius_m - 0.5


@pytest.mark.parametrize("name", ALL)
def test_flight_views_within_the_gimbal_range(plans, name):
    traj = plans.result(name).trajectory
    assert_view_angles_valid(traj.heading_deg, traj.tilt_deg, name)
    assert np.abs(np.diff(traj.tilt_deg)).max() < 10.0, "the gimbal snaps between samples 0.5 m apart"


@pytest.mark.parametrize("name", ALL)
def test_camera_heading_turns_smoothly(plans, name):
    traj = plans.result(name).trajectory
    turn = angle_diff_deg(traj.heading_deg[1:], traj.heading_deg[:-1])  # wraps at ±180
    assert turn.max() < 10.0, f"heading turns {turn.max():.1f} deg in 0.5 m at sample {turn.argmax()}"


@pytest.mark.parametrize("name", ALL)
def test_transitions_keep_a_landmark_in_frame_and_pan_gently(plans, name):
    """DESIGN §7: the camera keeps the landmark it leaves, then the one it approaches, in shot."""
    result = plans.result(name)
    flight = fly(sample_scene(name), result.trajectory)
    traj = flight.trajectory
    on = traj.segment == "transition"
    camera = Camera(sample_scene(name).settings.camera)
    centres = np.array([result.fields[n].centroid_m for n in result.landmarks])
    uv, depth = camera.project(centres, traj.positions_m[on], traj.heading_deg[on], traj.tilt_deg[on])
    margin = 0.05 * np.array([camera.width, camera.height])
    framed = (depth > 0) & np.all((uv >= margin) & (uv <= np.array([camera.width, camera.height]) - margin), axis=-1)
    dt = np.gradient(traj.t_s)[on]
    share = float((dt * framed.any(axis=1)).sum() / dt.sum())
    assert share >= 0.8, f"a landmark centre is in frame during only {share:.0%} of the transitions"
    rate = angle_diff_deg(traj.heading_deg[1:], traj.heading_deg[:-1]) / np.diff(traj.t_s)
    pan = rate[on[1:] & on[:-1]]
    assert np.percentile(pan, 95) <= 15.0 and pan.max() <= 30.0, (np.percentile(pan, 95), pan.max())


@pytest.mark.parametrize("name", ALL)
def test_flight_starts_at_the_start_view_and_ends_at_the_end_view(plans, name):
    traj, req = plans.result(name).trajectory, sample_scene(name).request
    for i, pose in ((0, req.start), (-1, req.end)):
        assert np.linalg.norm(traj.positions_m[i] - pose.xyz) <= 1e-6
        assert angle_diff_deg(traj.heading_deg[i], pose.heading_deg) < 0.01
        assert abs(traj.tilt_deg[i] - pose.tilt_deg) < 0.01


@pytest.mark.parametrize("name", ALL)
def test_timings_cover_every_stage(plans, name):
    timings = plans.result(name).timings_s
    stages = ("field", "moves", "transitions", "chain")
    assert set(stages) | {"total"} <= set(timings)
    assert all(timings[s] >= 0.0 for s in stages)
    assert sum(timings[s] for s in stages) <= timings["total"] + 1e-6


def test_a_plans_fields_are_the_fields_a_lone_compute_field_gives(plans):
    """The plan's fields, rendered on the shared pool of render threads and kept in the caches,
    hold every value a lone compute_field gives (bit for bit)."""
    scene, result = sample_scene("sea_world"), plans.result("sea_world")
    assert len(result.fields) == 5
    for name, got in result.fields.items():
        want = compute_field(scene, name, plans.safety("sea_world"), cache=False)
        assert got.quality.tobytes() == want.quality.tobytes() and (got.inside == want.inside).all()
        assert got.scale == want.scale


def test_freeze_imports_takes_the_imported_libraries_out_of_garbage_collections_once():
    """A full collection during a replan scans only what planning made, not the libraries'
    76,000 objects, once the process froze them (the studio and `flyby plan` do, a second call
    does not again); a Planner alone leaves the process's collector as it is."""
    code = ("import gc, planner.pipeline as p\n"
            "p.Planner(); alone = gc.get_freeze_count()\n"
            "p.freeze_imports(); frozen = gc.get_freeze_count()\n"
            "junk = [[i] for i in range(5000)]\n"
            "p.freeze_imports()\n"
            "print(alone, frozen, gc.get_freeze_count(), len(gc.get_objects()))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[1],
                         capture_output=True, text=True, check=True).stdout
    alone, frozen, again, tracked = map(int, out.split())
    assert alone == 0 and frozen > 20_000 and again == frozen
    assert tracked < 0.2 * frozen


def test_scene_key_is_the_digest_of_the_structures_and_settings_whichever_tuple_holds_them():
    scene = sample_scene("single_tower")
    st = scene.structures
    parts = [*shapely.to_wkb(np.array([s.footprint for s in st], dtype=object)),
             np.array([(s.height_m, s.base_m) for s in st], float).tobytes(),
             repr([(s.role.value, s.group) for s in st]), repr(scene.settings)]
    want = cache.digest(parts)
    assert pipeline.scene_key(scene) == want
    assert pipeline.scene_key(scene) == want, "again, from the kept structures' digest"
    assert pipeline.scene_key(dataclasses.replace(scene, structures=tuple(list(st)))) == want
    other = dataclasses.replace(scene, settings=dataclasses.replace(scene.settings, safety_radius_m=7.0))
    assert pipeline.scene_key(other) != want
    assert pipeline.scene_key(dataclasses.replace(scene, structures=st[1:])) != want


@pytest.mark.parametrize("name", ["sea_world", "single_tower"])
@pytest.mark.parametrize("lower_m", [-30.0, 0.0, 15.0, 60.0])
def test_min_clearance_is_the_least_clearance_of_every_point(plans, name, lower_m):
    """The pruned least clearance equals measuring every point: the flight as planned, raised
    30 m (a least clearance beyond the zone query's reach: single_tower's planned one is, too),
    and lowered nearer the buildings (or into them: 60 m down, where the least clearance is 0)."""
    safety = plans.safety(name)
    points = plans.result(name).trajectory.positions_m[::3] - [0.0, 0.0, lower_m]
    assert pipeline.min_clearance(safety, points) == float(safety.clearance(points).min())


def test_near_runs_hold_every_zone_near_each_point_and_only_far_extras(plans):
    """The zones looked up per run of points include every zone a box around each point reaches,
    and any other pair is beyond the reach on a plan axis (so it bounds no clearance)."""
    safety, near_m = plans.safety("sea_world"), 40.0
    pts = plans.result("sea_world").trajectory.positions_m[::2]
    runs, si = pipeline._near_runs(safety, pts, near_m)
    run = pipeline.CLEARANCE_RUN
    got = {(k * run + i, s) for k, s in zip(runs.tolist(), si.tolist()) for i in range(run) if k * run + i < len(pts)}
    want = set(zip(*(a.tolist() for a in safety.tree.query(shapely.box(
        pts[:, 0] - near_m, pts[:, 1] - near_m, pts[:, 0] + near_m, pts[:, 1] + near_m)))))
    assert want and want <= got
    extra = np.array(sorted(got - want)).reshape(-1, 2)
    box = shapely.bounds(np.array([s.footprint for s in safety.structures], dtype=object))[extra[:, 1]]
    xy = pts[extra[:, 0], :2]
    assert (np.maximum(box[:, :2] - xy, xy - box[:, 2:]).max(axis=1) > near_m).all()
    bounds = pipeline._lower_bounds(safety, pts, runs, si)
    last = len(pts) - runs.max() * run  # points in the last run
    assert bounds.shape == (len(runs), run) and np.isinf(bounds[runs == runs.max(), last:]).all()
    assert np.isfinite(bounds[:, :last]).all() and (bounds[:, :last] >= 0.0).all()


# ---- the request: order, key views, refusals ------------------------------------------------


@pytest.mark.parametrize("name", ["city_bay", "sunny_beach"])
def test_the_scene_files_order_is_followed(plans, name):
    order = sample_scene(name).request.order
    result = plans.result(name)
    assert order and result.landmarks == order
    assert result.chain.solver == "layered-dp"


def test_a_user_order_is_followed_and_costs_no_less_than_the_free_chain(plans):
    free = plans.result("sea_world")
    order = tuple(reversed(free.landmarks))
    scene = with_request(sample_scene("sea_world"), order=order)
    ordered = plans.planner("sea_world").plan(scene)
    assert ordered.landmarks == order
    assert [b[0] for b in move_blocks(ordered.trajectory)] == list(order)
    assert ordered.chain.solver == "layered-dp"
    assert free.chain.optimal and ordered.chain.cost >= free.chain.cost - 1e-9
    assert plans.safety("sea_world").polyline_violation(ordered.trajectory.positions_m) is None


def _key_view_on(move, fraction: float, d_heading: float, d_tilt: float) -> Pose:
    """A pose on a candidate move (so it is flyable), turned a little from the move's view."""
    i = int(fraction * (len(move.positions_m) - 1))
    return Pose(tuple(move.positions_m[i]), float(move.heading_deg[i]) + d_heading,
                float(np.clip(move.tilt_deg[i] + d_tilt, -90.0, 0.0)))


def test_changing_one_key_view_replans_only_that_landmark(plans, monkeypatch):
    planner, base = plans.planner("sea_world"), plans.result("sea_world")
    scene = sample_scene("sea_world")
    landmark = "Ocean Tower"
    candidates = base.moves[landmark].candidates
    first = KeyView(landmark, _key_view_on(candidates[0], 0.4, 6.0, -3.0))
    second = KeyView(landmark, _key_view_on(candidates[-1], 0.6, -6.0, -2.0))

    planned_moves, routed_pairs = [], []
    real_plan_moves, real_table = pipeline.plan_moves, pipeline.transition_table

    def spy_moves(scene, name, *args):
        planned_moves.append(name)
        return real_plan_moves(scene, name, *args)

    def spy_table(nodes, fields, route_planner, endpoint_of, pairs):
        routed_pairs.extend((nodes[u].landmark, nodes[v].landmark) for u, v in pairs)
        return real_table(nodes, fields, route_planner, endpoint_of, pairs)

    monkeypatch.setattr(pipeline, "plan_moves", spy_moves)
    monkeypatch.setattr(pipeline, "transition_table", spy_table)
    results = []
    for kv in (first, second):
        planned_moves.clear()
        routed_pairs.clear()
        result = planner.plan(with_request(scene, keyviews=(kv,)))
        results.append(result)
        assert planned_moves == [landmark], "only the edited landmark's moves are recomputed"
        assert routed_pairs and all(landmark in pair for pair in routed_pairs), \
            "only transitions touching the edited landmark are recomputed"
        for other in set(base.moves) - {landmark}:
            assert result.moves[other] is base.moves[other]
        traj = result.trajectory
        dist, d_heading, d_tilt = pose_miss(traj.positions_m, traj.heading_deg, traj.tilt_deg, kv.pose)
        assert dist <= 1.0 and d_heading <= 2.0 and d_tilt <= 2.0, (dist, d_heading, d_tilt)
        assert plans.safety("sea_world").polyline_violation(traj.positions_m) is None
    assert results[0].moves[landmark] is not results[1].moves[landmark]
    assert results[0].moves[landmark] is not base.moves[landmark]


def test_a_restarted_planner_routes_a_key_view_edit_on_the_route_graphs_on_disk(plans, monkeypatch):
    """A new Planner (a restarted studio) builds no distance map and no corner graph for its
    first edit: the session's are on disk. Its flight is the one the session's planner routes
    on the graphs it holds in memory."""
    scene, base = sample_scene("sea_world"), plans.result("sea_world")
    landmark = "Ocean Tower"
    kv = KeyView(landmark, _key_view_on(base.moves[landmark].candidates[0], 0.3, 4.0, -2.0))
    flush_writes()  # what the session planned is on disk
    built = []
    real_distances, real_corners = routes.LevelClearance._distances, routes._convex_corners
    monkeypatch.setattr(routes.LevelClearance, "_distances",
                        lambda self, level: built.append(level) or real_distances(self, level))
    monkeypatch.setattr(routes, "_convex_corners", lambda geom: built.append(geom) or real_corners(geom))
    restarted = pipeline.Planner().plan(with_request(scene, keyviews=(kv,)))
    assert not built, "the restarted planner rebuilt route graphs"
    real_recall = pipeline.Planner._recall
    monkeypatch.setattr(pipeline.Planner, "_recall",  # the edit's moves and edges routed again
                        lambda self, key, code: None if key[0] in ("moves", "edges") else real_recall(self, key, code))
    session = plans.planner("sea_world").plan(with_request(scene, keyviews=(kv,)))
    np.testing.assert_array_equal(restarted.trajectory.positions_m, session.trajectory.positions_m)
    np.testing.assert_allclose(restarted.trajectory.heading_deg, session.trajectory.heading_deg, atol=1e-9)
    assert plans.safety("sea_world").polyline_violation(restarted.trajectory.positions_m) is None


def test_an_edit_flies_the_same_whatever_was_planned_before_it(tmp_path, monkeypatch):
    """Caches may only make a plan faster. The same edit, planned by: a session's Planner that
    began from another process's plan on disk and planned another drag first; a restarted
    Planner, after yet another drag was written to disk; a new Planner with nothing cached.
    One flight."""
    monkeypatch.setenv("FLYBY_CACHE_DIR", str(tmp_path / "history"))
    scene = sample_scene("sea_world")
    base = pipeline.Planner().plan(scene)  # an earlier process
    flush_writes()
    landmark = base.landmarks[0]
    candidates = base.moves[landmark].candidates
    drag = {f: with_request(scene, keyviews=(KeyView(landmark, _key_view_on(candidates[-1], f, 3.0, -1.0)),))
            for f in (0.2, 0.8)}
    request = with_request(scene, keyviews=(KeyView(landmark, _key_view_on(candidates[0], 0.5, -4.0, -2.0)),))
    session = pipeline.Planner()
    session.plan(scene)
    session.plan(drag[0.2])
    edited = session.plan(request)
    session.plan(drag[0.8])  # the last plan on disk is another one
    flush_writes()
    restarted = pipeline.Planner().plan(request)  # a studio restarted on its autosaved edit
    monkeypatch.setenv("FLYBY_CACHE_DIR", str(tmp_path / "empty"))
    fresh = pipeline.Planner().plan(request)
    flush_writes()
    for result in (edited, restarted):
        assert result.chosen == fresh.chosen
        assert result.chain.cost == pytest.approx(fresh.chain.cost, rel=1e-12)  # summed in another order
        np.testing.assert_array_equal(result.trajectory.positions_m, fresh.trajectory.positions_m)
        np.testing.assert_allclose(result.trajectory.heading_deg, fresh.trajectory.heading_deg, atol=1e-9)
        np.testing.assert_allclose(result.trajectory.tilt_deg, fresh.trajectory.tilt_deg, atol=1e-9)


def test_route_levels_an_edit_may_need_are_built_ahead_and_route_as_built_on_demand(plans, monkeypatch):
    """After a plan, the route level below the lowest it used is built in the background: fig1's
    key view moved 5 m outwards (bench_plan's edit) lowers a move's ends to the 20 m level, and
    the session's edit then builds no graph. It flies what a planner building that level on
    demand flies (moves, edges and route graphs all computed again)."""
    from tests.bench.bench_plan import _moved_keyview

    scene = sample_scene("fig1_three_landmarks")
    planner, base = plans.planner("fig1_three_landmarks"), plans.result("fig1_three_landmarks")
    flush_writes()  # the plan's work done after it
    (graphs,) = [v[0] for k, v in planner.memory._entries.items() if k[0] == "graphs"]
    assert (20.0, False) in graphs._levels, "the level below the plan's lowest (40 m) is built"
    built, searched = [], []
    real_distances, real_corners = routes.LevelClearance._distances, routes._convex_corners
    monkeypatch.setattr(routes.LevelClearance, "_distances",
                        lambda self, level: built.append(level) or real_distances(self, level))
    monkeypatch.setattr(routes, "_convex_corners", lambda geom: built.append(geom) or real_corners(geom))
    real_search = routes.RoutePlanner._search
    monkeypatch.setattr(routes.RoutePlanner, "_search",
                        lambda self, level, *a: searched.append(level) or real_search(self, level, *a))
    edited = _moved_keyview(scene, base, 5.0)[0]
    session = planner.plan(edited)
    assert 20.0 in searched and not built, "the edit routed on the level built ahead"
    real_recall = pipeline.Planner._recall
    monkeypatch.setattr(pipeline.Planner, "_recall",
                        lambda self, key, code: None if key[0] in ("moves", "edges") else real_recall(self, key, code))
    monkeypatch.setattr(routes.LevelClearance, "recall", lambda self, what, key: None)
    on_demand = pipeline.Planner().plan(edited)
    assert 20.0 in built, "built on demand this time"
    np.testing.assert_array_equal(on_demand.trajectory.positions_m, session.trajectory.positions_m)
    np.testing.assert_array_equal(on_demand.trajectory.heading_deg, session.trajectory.heading_deg)
    assert on_demand.chain.cost == session.chain.cost


@pytest.mark.parametrize("change, message", [
    (dict(start=None), "needs a start view and an end view"),
    (dict(end=None), "needs a start view and an end view"),
    (dict(order=("Atlantis",)), 'unknown landmark "Atlantis"'),
    (dict(order=("Ocean Tower", "Aquarium")), r"must name every landmark once \(missing: .*Cruise Ship"),
    (dict(start=Pose((0.0, 0.0, 1000.0))), r"start view is outside the flight altitudes \[20, 120\] m"),
], ids=["no-start", "no-end", "unknown-in-order", "order-incomplete", "start-above-ceiling"])
def test_unplannable_requests_raise_request_error(change, message):
    with pytest.raises(RequestError, match=message):
        pipeline.Planner().plan(with_request(sample_scene("sea_world"), **change))


def test_start_view_inside_a_no_fly_zone_is_refused():
    scene = sample_scene("single_tower")
    with pytest.raises(RequestError, match="the start view is inside the no-fly zone of Harbour Tower"):
        pipeline.Planner().plan(with_request(scene, start=Pose((0.0, 0.0, 50.0))))


def test_a_scene_without_landmarks_raises_request_error():
    scene = without_landmarks(sample_scene("sea_world"), [])
    assert scene.landmarks == ()
    with pytest.raises(RequestError, match="no landmarks"):
        pipeline.Planner().plan(scene)


def test_an_unreachable_end_view_is_named_in_the_error():
    with pytest.raises(PlanningError, match="no safe route reaches the end view"):
        pipeline.Planner().plan(walled_end_scene())
