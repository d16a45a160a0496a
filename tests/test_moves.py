"""Local camera moves around one landmark (paper §4.2, Figs. 6, 7, 11, eqs. 2–5; DESIGN §6).

The sample scenes' moves come from the session's plans (tests/planning_fixtures.py); the
landmark frame, the cost terms and the refusals are checked on small constructed cases.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from planner import KeyView, Planner, PlanningError, Pose, RequestError, Safety, compute_field
from planner.field.camera import Camera, look_at, view_direction
from planner.moves import framing
from planner.moves.local import (
    CELL_POINTS_BETWEEN,
    COARSE_STEP_M,
    ESTIMATE_FROM,
    INTERMEDIATE,
    LAYERS,
    MIN_CELLS,
    MIN_COARSE_SAMPLES,
    SECTORS,
    LandmarkFrame,
    _candidate_anchors,
    _coarse,
    _cells_seen,
    _generate,
    _generate_groups,
    _regions_seen,
    _score,
    e_axis,
    e_quality,
    e_rot,
    fit_layers,
    plan_moves,
    select_key_views,
)
from planner.scene import Scene
from tests.planning_fixtures import (
    REAL,
    SCENES_DIR,
    SYNTHETIC,
    TERRAIN,
    assert_path_safe,
    assert_view_angles_valid,
    azimuth_sweep_deg,
    block,
    constructed_scene,
    pose_miss,
    ring_of_blocks,
    sample_scene,
    scene_params,
    spacing_excess_m,
    steps_m,
)

TOWER = "Harbour Tower"  # single_tower: an octagon 38 m across, 82 m high


def candidates_of(plans, name):
    """(landmark, LocalMove) for every candidate of every landmark of a planned sample scene."""
    return [(lm, m) for lm, ms in plans.result(name).moves.items() for m in ms.candidates]


@pytest.fixture(scope="module")
def tower(plans):
    """Scene, safety, field and automatic MoveSet of the single-tower scene."""
    result = plans.result("single_tower")
    return sample_scene("single_tower"), plans.safety("single_tower"), result.fields[TOWER], result.moves[TOWER]


# ---- the moves of the sample scenes -----------------------------------------------------------


def test_single_tower_has_a_spiral_move(tower):
    """Fig. 11: around the tower by at least a quarter turn while climbing or descending."""
    scene, _, _, moves = tower
    centre = LandmarkFrame.of(scene, TOWER).centroid
    spirals = [m for m in moves.candidates
               if abs(azimuth_sweep_deg(m.positions_m, centre)) >= 90.0 and np.ptp(m.positions_m[:, 2]) >= 10.0]
    summary = [(round(azimuth_sweep_deg(m.positions_m, centre)), round(np.ptp(m.positions_m[:, 2]), 1))
               for m in moves.candidates]
    assert spirals, f"no spiral among the candidates (sweep deg, altitude change m): {summary}"


@pytest.mark.parametrize("name", scene_params())
def test_every_candidate_is_collision_free(plans, name):
    """Each sample flyable and each straight leg between samples clear of every zone."""
    safety = plans.safety(name)
    for landmark, move in candidates_of(plans, name):
        assert_path_safe(safety, move.positions_m, f"{landmark} move of {move.regions} regions")


def test_candidates_are_sampled_at_most_1m_apart(plans):
    excess = {(name, lm, m.regions): spacing_excess_m(m.positions_m)
              for name in SYNTHETIC for lm, m in candidates_of(plans, name)}
    over = {k: round(v, 4) for k, v in excess.items() if v > 1e-9}
    assert not over, f"gaps wider than 1 m by (m): {over}"


@pytest.mark.parametrize("name", scene_params())
def test_candidates_come_from_distinct_categories(plans, name):
    scene = sample_scene(name)
    for landmark, ms in plans.result(name).moves.items():
        frame = LandmarkFrame.of(scene, landmark)
        assert 1 <= len(ms.candidates) <= SECTORS + 1
        categories = [m.regions for m in ms.candidates]
        assert len(set(categories)) == len(categories), f"{landmark}: categories {categories}"
        for m in ms.candidates:
            cells = frame.cells(m.positions_m)
            regions = frame.region_of(cells)
            assert m.regions == len(set(regions[regions >= 0])), landmark
            assert m.cells == len(set(cells[cells >= 0])) >= MIN_CELLS, landmark


@pytest.mark.parametrize("name", scene_params())
def test_candidate_views_and_altitudes_in_range(plans, name):
    settings = sample_scene(name).settings
    for landmark, m in candidates_of(plans, name):
        assert_view_angles_valid(m.heading_deg, m.tilt_deg, landmark)
        z = m.positions_m[:, 2]
        assert z.min() >= settings.floor_m - 1e-6 and z.max() <= settings.ceiling_m + 1e-6, landmark


def test_automatic_moves_keep_the_camera_on_the_landmark(tower):
    """Without key views every pose looks at the landmark centre C_m (the default view): the
    tilt exactly, the heading nearly (it is averaged over a few metres of path so that it cannot
    spin when the camera looks nearly straight down), so C_m stays at the frame's centre."""
    scene, _, field, moves = tower
    camera = Camera(scene.settings.camera, 1600, 900)
    for m in moves.candidates:
        heading, tilt = look_at(m.positions_m, field.centroid_m)
        np.testing.assert_allclose(m.tilt_deg, tilt, atol=1e-6)
        uv = np.array([camera.project(field.centroid_m[None], p[None], h, t)[0][0, 0]
                       for p, h, t in zip(m.positions_m, m.heading_deg, m.tilt_deg)])
        off = np.abs(uv - [800.0, 450.0]) / [800.0, 450.0]  # of the half frame
        off[tilt == 0.0, 1] = 0.0  # C_m above the camera: the gimbal is level, C_m above the centre
        assert off.max() < 0.1, f"C_m {off.max():.2f} of the half frame off centre in the {m.regions}-region move"


def test_key_views_one_per_cell_and_farther_apart_than_the_safety_radius(tower):
    scene, _, _, moves = tower
    frame = LandmarkFrame.of(scene, TOWER)
    keys = moves.key_positions_m
    assert len(keys) >= 2
    assert len(set(moves.key_cells.tolist())) == len(keys)
    np.testing.assert_array_equal(frame.cells(keys), moves.key_cells)
    gaps = [np.linalg.norm(a - b) for a, b in itertools.combinations(keys, 2)]
    assert min(gaps) > scene.settings.safety_radius_m


# ---- cost terms (eqs. 2–5) ---------------------------------------------------------------------


def test_e_quality_hand_computed():
    assert float(e_quality(np.array([0.2, 0.4, 0.9]))) == pytest.approx(1.0 - 1.5 / 3.0)
    # weighted: (0.2 + 2 * 0.4 + 0.8) / 4 = 0.45
    assert float(e_quality(np.array([0.2, 0.4, 0.8]), np.array([1.0, 2.0, 1.0]))) == pytest.approx(0.55)


def test_e_axis_hand_computed():
    # chord (3, 4, 0) of length 5 against D_m = (10, 0, 0): 1 - 30 / max(25, 100)
    assert float(e_axis(np.zeros(3), np.array([3.0, 4.0, 0.0]), np.array([10.0, 0.0, 0.0]))) == pytest.approx(0.7)
    # chord (0, 20, 5) longer than D_m = (0, 4, 0): 1 - 80 / max(425, 16)
    assert float(e_axis(np.zeros(3), np.array([0.0, 20.0, 5.0]), np.array([0.0, 4.0, 0.0]))) == pytest.approx(
        1.0 - 80.0 / 425.0)
    # across the axis: no alignment at all
    assert float(e_axis(np.zeros(3), np.array([0.0, 7.0, 0.0]), np.array([10.0, 0.0, 0.0]))) == pytest.approx(1.0)


def test_e_rot_hand_computed():
    north, east = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])
    assert float(e_rot(north, east, 50.0)) == pytest.approx(1.0 / 50.0)  # a quarter turn over 50 m
    assert float(e_rot(north, -north, 100.0)) == pytest.approx(2.0 / 100.0)  # a reversal over 100 m
    assert float(e_rot(north, north, 10.0)) == pytest.approx(0.0)


def test_move_costs_are_eq2_of_the_moves_own_samples(tower):
    """E_local = E_quality + E_axis + E_rot, each term recomputed from the move's samples."""
    scene, _, field, moves = tower
    frame = LandmarkFrame.of(scene, TOWER)
    for m in moves.candidates:
        assert m.cost == pytest.approx(m.e_quality + m.e_axis + m.e_rot, abs=1e-12)
        np.testing.assert_allclose(m.quality, field.sample(m.positions_m), atol=1e-9)
        step = steps_m(m.positions_m)
        weights = np.r_[step[0], step[:-1] + step[1:], step[-1]] / 2.0  # arc length per sample
        assert m.e_quality == pytest.approx(1.0 - np.average(m.quality, weights=weights))
        assert m.e_axis == pytest.approx(float(e_axis(m.positions_m[0], m.positions_m[-1], frame.axis)))
        q = view_direction(m.heading_deg[[0, -1]], m.tilt_deg[[0, -1]])
        assert m.e_rot == pytest.approx(float(e_rot(q[0], q[1], m.length_m)))
        assert 0.0 <= m.e_quality <= 1.0 and 0.0 <= m.e_axis <= 1.0 and m.e_rot >= 0.0


# ---- the landmark's frame (Fig. 6b) ------------------------------------------------------------

SLAB = block(-30, -10, 30, 10, 130.0, "Slab", landmark=True)  # long along x; layers of 30 m


@pytest.fixture(scope="module")
def slab_frame():
    return LandmarkFrame.of(constructed_scene([SLAB]), "Slab")


def test_frame_axis_centroid_and_layers(slab_frame):
    f = slab_frame
    np.testing.assert_allclose(f.centroid, [0.0, 0.0, 65.0], atol=1e-9)
    np.testing.assert_allclose(np.abs(f.axis), [60.0, 0.0, 0.0], atol=1e-9)  # length = extent along it
    assert abs(f.axis_heading_deg) == pytest.approx(90.0)
    # its no-fly zone (150 m) is above the 120 m ceiling: five layers fill [20, 120] m, no top region
    assert f.floor_m == 20.0 and f.layer_m == pytest.approx(20.0) and not f.has_top_region


@pytest.mark.parametrize("no_fly_top, ceiling, layer, top", [
    (50.0, 300.0, 20.0, 20.0),  # the paper's stack fits: max(h_min, 50 / 5), 7 layers up to 160 m
    (50.0, 120.0, 100 / 7, 100 / 7),  # shrunk alike until the two top layers fit under the ceiling
    (100.0, 120.0, 16.0, 10.0),  # radial layers still reach the no-fly top; the top gets the 20 m left
    (112.0, 120.0, 18.4, 0.0),  # 8 m left above the no-fly top: less than a layer, no top region
    (131.0, 120.0, 20.0, 0.0),  # no-fly top above the ceiling: five layers fill [20, 120] m
])
def test_layers_fit_between_floor_and_ceiling(no_fly_top, ceiling, layer, top):
    assert fit_layers(no_fly_top, 20.0, ceiling) == pytest.approx((layer, top))


def test_top_region_exists_when_the_sky_allows_and_is_warned_about_otherwise(plans):
    """Default settings: an 80 m tower (no-fly top 100 m) and the 82 m Harbour Tower get a top
    region; a 95 m tower (115 m) cannot, and the moves' warnings say why."""
    frame = LandmarkFrame.of(constructed_scene([block(-15, -15, 15, 15, 80.0, "T", landmark=True)]), "T")
    assert frame.has_top_region and frame.top_base_m == pytest.approx(100.0)
    ring = np.radians(frame.axis_heading_deg + 90.0 * np.arange(4))
    xy = np.c_[100 * np.sin(ring), 100 * np.cos(ring)]
    low = frame.cells(np.c_[xy, np.full(4, 25.0)])
    np.testing.assert_array_equal(frame.cells(np.c_[xy, np.full(4, 105.0)]), low + LAYERS * SECTORS)
    np.testing.assert_array_equal(frame.cells(np.c_[xy, np.full(4, 115.0)]), low + (LAYERS + 1) * SECTORS)
    moves = plans.result("single_tower").moves[TOWER]
    assert SECTORS in set(LandmarkFrame.region_of(moves.key_cells)), "no key view in the top region"
    assert not moves.warnings and len(moves.candidates) == SECTORS + 1  # K = 5
    tall = constructed_scene([block(-15, -15, 15, 15, 95.0, "T", landmark=True)], name="tall")
    safety = Safety.of(tall)
    warned = plan_moves(tall, "T", compute_field(tall, "T", safety, cache=False), safety)
    assert warned.warnings == ('no top view region above "T": its no-fly zone reaches 115 m, less than '
                               "one layer (19 m) below the 120 m ceiling",)
    assert max(c.regions for c in warned.candidates) <= SECTORS and len(warned.candidates) <= SECTORS  # K <= 4


def test_cells_and_regions(slab_frame):
    f = slab_frame
    around = np.radians(f.axis_heading_deg + 90.0 * np.arange(4))  # along and across the axis
    ring = np.c_[100 * np.sin(around), 100 * np.cos(around)]

    def at(z):
        return f.cells(np.c_[ring, np.full(4, z)])

    bottom, third = at(20.0 + 10.0), at(20.0 + 2 * 20.0 + 10.0)
    assert sorted(bottom) == [0, 1, 2, 3]  # four sectors in layer 0
    np.testing.assert_array_equal(third, bottom + 2 * SECTORS)
    np.testing.assert_array_equal(f.region_of(bottom), bottom)
    np.testing.assert_array_equal(f.region_of(third), bottom)  # a sector is a region at any layer
    assert set(f.region_of(bottom + LAYERS * SECTORS)) == {SECTORS}  # the top layers are one region
    assert set(at(19.0)) == {-1} and set(at(121.0)) == {-1}
    assert f.region_of(np.array([-1]))[0] == -1
    # straight above C_m the azimuth is 0 (north), as a point a hair north of it; sectors are
    # half-open, counted clockwise from the axis heading - 45 degrees
    c = f.centroid
    assert f.cells(np.array([c[0], c[1], 30.0]))[()] == f.cells(np.array([c[0], c[1] + 1e-6, 30.0]))[()]
    start = np.radians(f.axis_heading_deg - 45.0)
    edges = c[:2] + 100 * np.c_[np.sin(start + np.radians(90.0) * np.arange(4)),
                                 np.cos(start + np.radians(90.0) * np.arange(4))]
    assert sorted(f.cells(np.c_[edges, np.full(4, 30.0)])) == [0, 1, 2, 3]


@pytest.mark.parametrize("top", [True, False], ids=["top-region", "no-top-region"])
def test_cells_and_regions_seen_along_rows_are_the_distinct_ones(slab_frame, tower, top):
    """The cell sets (bits) or-ed along each row count what the distinct labels of the row are:
    view cells, and their regions, never a cell -1 (outside the layers)."""
    f = LandmarkFrame.of(tower[0], TOWER) if top else slab_frame
    assert f.has_top_region == top
    rng = np.random.default_rng(3)
    rows = f.centroid + rng.uniform([-150, -150, -50], [150, 150, 90], (300, 40, 3))
    rows[:5, :, 2] = 5.0  # rows wholly below h_min: no cell at all
    cells = f.cells(rows)
    assert (cells == -1).any() and (cells >= LAYERS * SECTORS).any() == top
    seen, = _cells_seen(f, [rows])
    for row, bits, regions in zip(cells, seen, _regions_seen(seen)):
        assert int(bits).bit_count() == len(set(row[row >= 0]))
        assert regions == len(set(f.region_of(row[row >= 0])))
    assert (np.bitwise_count(seen[:5]) == 0).all()


@pytest.mark.parametrize("top", [True, False], ids=["top-region", "no-top-region"])
def test_cells_seen_between_samples_are_those_of_every_point_between(slab_frame, tower, top):
    """The points between successive samples are looked up only where the two samples are not
    steadily in one cell: the same sets as looking every one up, also for rows that cut cell
    corners, run along a sector's edge or a layer's boundary, or pass within a hair of them."""
    f = LandmarkFrame.of(tower[0], TOWER) if top else slab_frame
    rng = np.random.default_rng(5)
    turn = np.radians(f.axis_heading_deg - 45.0)
    edge = np.array([np.sin(turn), np.cos(turn)])  # a sector edge's direction in plan
    t = np.linspace(0.0, 1.0, 30)
    rows = []
    for _ in range(400):
        a, b = f.centroid + rng.uniform([-120, -120, -40], [120, 120, 90], (2, 3))
        if rng.random() < 0.5:  # along or across a sector's edge, a hair or nothing off it
            along = rng.uniform(-100, 100, 2)
            off = rng.choice([0.0, 1e-9, -1e-7, 2e-6, 0.5])
            normal = np.array([-edge[1], edge[0]])
            a[:2], b[:2] = f.centroid[:2] + along[:, None] * edge + off * normal
        if rng.random() < 0.3:  # on a layer boundary
            a[2] = b[2] = f.floor_m + f.layer_m * rng.integers(0, LAYERS + 1)
        rows.append(a + t[:, None] * (b - a))
    # steep rows of three samples, from below h_min to over the layers and down: layers between
    steep = f.centroid[:2] + rng.uniform(-120, 120, (200, 1, 2))
    z = np.array([f.floor_m - 5.0, f.top_base_m + 30.0, f.floor_m + f.layer_m * 2.5])
    steep = np.concatenate([np.broadcast_to(steep, (200, 3, 2)), np.broadcast_to(z[:, None], (200, 3, 1))], axis=2)
    rows = np.array(rows)
    for batch in (rows, steep):
        mids = batch[:, :-1] + 0.5 * np.diff(batch, axis=1)
        expected, = _cells_seen(f, [np.concatenate([batch, mids], axis=1)])
        np.testing.assert_array_equal(_cells_seen(f, [batch], 1)[0], expected)
        assert (expected != _cells_seen(f, [batch])[0]).sum() > 5  # the points between do add cells
    # batches of other lengths (and an empty one) looked up together: each as alone
    together = _cells_seen(f, [rows[:50], steep, rows[:0], rows[50:, ::2]], 1)
    for batch, seen in zip((rows[:50], steep, rows[:0], rows[50:, ::2]), together):
        np.testing.assert_array_equal(seen, _cells_seen(f, [batch], 1)[0])
    _, steady = f._cells(rows, steady=True)
    assert 0.3 < steady.mean() < 0.99


def test_polar_round_trip(slab_frame):
    rng = np.random.default_rng(7)
    psi, phi, dist = rng.uniform(-179, 179, 40), rng.uniform(-20, 70, 40), rng.uniform(5, 60, 40)
    pts = slab_frame.from_polar(psi, phi, dist)
    back = slab_frame.polar(pts)
    np.testing.assert_allclose(back[0], psi, atol=1e-4)
    np.testing.assert_allclose(back[1], phi, atol=1e-4)
    np.testing.assert_allclose(back[2], dist, atol=1e-3)
    assert slab_frame.surface_distance(np.array([[0.0, 0.0, 50.0], [0.0, 25.0, 100.0]])).tolist() == [0.0, 0.0]


# ---- mandatory key views ---------------------------------------------------------------------


def test_mandatory_key_view_lies_on_every_candidate(tower):
    scene, safety, field, _ = tower
    position = np.array([55.0, -45.0, 60.0])
    assert safety.flyable(position[None])[0]
    heading, tilt = look_at(position[None], field.centroid_m)
    kv = KeyView(TOWER, Pose(tuple(position), float(heading[0]) + 8.0, float(tilt[0]) - 5.0))
    moves = plan_moves(scene, TOWER, field, safety, (kv,))
    np.testing.assert_allclose(moves.key_positions_m[0], position)  # mandatory key views first
    assert moves.candidates
    for m in moves.candidates:
        dist, d_heading, d_tilt = pose_miss(m.positions_m, m.heading_deg, m.tilt_deg, kv.pose)
        assert dist <= 1.0 and d_heading <= 2.0 and d_tilt <= 2.0, (m.regions, dist, d_heading, d_tilt)
        assert_path_safe(safety, m.positions_m, f"move of {m.regions} regions through the key view")
        assert_view_angles_valid(m.heading_deg, m.tilt_deg, "move through the key view")


def _moved_key_view(plans, name: str) -> tuple[Scene, str, KeyView]:
    """A key view on the first landmark's chosen move, 5 m outwards (bench_plan's gizmo drag)."""
    result = plans.result(name)
    landmark = result.landmarks[0]
    move = result.moves[landmark].candidates[result.chosen[landmark]]
    i = len(move.positions_m) // 2
    p = move.positions_m[i].copy()
    out = p[:2] - result.fields[landmark].centroid_m[:2]
    p[:2] += 5.0 * out / np.linalg.norm(out)
    return sample_scene(name), landmark, KeyView(landmark, Pose(tuple(p), float(move.heading_deg[i]),
                                                                float(move.tilt_deg[i])))


@pytest.mark.parametrize("name", ["single_tower", "sea_world", "fig1_three_landmarks"])
def test_a_replan_through_a_key_view_costs_the_cheapest_candidates_of_each_category(plans, name):
    """The estimate keeps fewer candidates through a key view (REPLAN_KEEP): still the dozen
    cheapest of every category that costing every one of them finds, the only ones the
    shot check can try (framing.TRIES)."""
    scene, landmark, kv = _moved_key_view(plans, name)
    field, safety = plans.result(name).fields[landmark], plans.safety(name)
    frame = LandmarkFrame.of(scene, landmark)
    keys, _ = select_key_views(frame, field, scene.settings.safety_radius_m, np.array([kv.pose.xyz]))
    views = np.column_stack(look_at(keys, frame.centroid))
    views[0] = kv.pose.heading_deg, kv.pose.tilt_deg
    rows = _candidate_anchors(keys, 1)
    through = _generate(frame, keys, views, rows[(rows >= 0).all(axis=1)])  # [i, key view, j]
    assert len(through.controls) >= ESTIMATE_FROM, "a group the estimate is used for"
    step = max(COARSE_STEP_M, field.voxel_m / 2.0)
    every = {k: np.empty(len(through.controls)) for k in ("cost", "regions", "cells", "flyable")}
    for idx, c in _score(frame, field, safety, through, step, MIN_COARSE_SAMPLES, True, CELL_POINTS_BETWEEN):
        for k in every:
            every[k][idx] = c[k]
    kept, _, _ = _coarse(frame, field, safety, through, step, replan=True)
    costed = {a.tobytes() for b in kept for a in b.controls}
    assert len(costed) <= len(through.controls) / 2
    ok = (every["flyable"] == 1) & (every["cells"] >= MIN_CELLS)
    for regions in np.unique(every["regions"][ok]):
        sel = np.flatnonzero(ok & (every["regions"] == regions))
        cheapest = sel[np.argsort(every["cost"][sel])][:framing.TRIES]
        missed = [i for i in cheapest if through.controls[i].tobytes() not in costed]
        assert not missed, f"{regions} regions: the cheapest {[int(np.flatnonzero(cheapest == i)[0]) for i in missed]} not costed"


def test_candidates_through_a_key_view_generated_together_are_those_generated_alone(plans):
    """Groups of candidates (from or to the key view, and through it) share their pieces: placed
    once for all, each group's control points are still the ones it gets alone, bit for bit,
    the anchors among them exactly."""
    scene, landmark, kv = _moved_key_view(plans, "sea_world")
    field = plans.result("sea_world").fields[landmark]
    frame = LandmarkFrame.of(scene, landmark)
    keys, _ = select_key_views(frame, field, scene.settings.safety_radius_m, np.array([kv.pose.xyz]))
    views = np.column_stack(look_at(keys, frame.centroid))
    rows = _candidate_anchors(keys, 1)
    width = (rows >= 0).sum(axis=1)
    groups = [rows[width == 2][:, :2], rows[width == 3]]
    together = _generate_groups(frame, keys, views, groups)
    for rows_, alone, both in zip(groups, (_generate(frame, keys, views, g) for g in groups), together):
        assert len(both.controls) == 2 * len(rows_)  # either way round
        np.testing.assert_array_equal(both.controls, alone.controls)
        np.testing.assert_array_equal(both.views, alone.views)
        np.testing.assert_array_equal(both.controls[:, ::INTERMEDIATE + 1], keys[np.tile(rows_, (2, 1))])
    # a piece's poses: (ψ, φ, d) interpolated between its key views, ψ swept the row's way round
    f = np.arange(1, INTERMEDIATE + 1) / (INTERMEDIATE + 1)
    psi, phi, dist = frame.polar(keys)
    for c in (0, 7, len(groups[1]), len(groups[1]) + 7):  # rows 0 and 7, swept one way then the other
        row = groups[1][c % len(groups[1])]
        for k, (a, b) in enumerate(zip(row[:-1], row[1:])):
            sweep = (psi[b] - psi[a]) % 360.0 - (360.0 if c >= len(groups[1]) else 0.0)
            poses = frame.from_polar(psi[a] + f * sweep, phi[a] + f * (phi[b] - phi[a]), dist[a] + f * (dist[b] - dist[a]))
            span = slice(k * (INTERMEDIATE + 1) + 1, (k + 1) * (INTERMEDIATE + 1))
            np.testing.assert_array_equal(together[1].controls[c, span], poses)
    # the piece from the key view to j is the same in [key, j] and in [i, key, j]
    j = groups[1][0, 2]
    start = np.flatnonzero((groups[0][:, 0] == 0) & (groups[0][:, 1] == j))[0]
    for way in (0, 1):  # the first rows of either way round
        np.testing.assert_array_equal(together[0].controls[way * len(groups[0]) + start],
                                      together[1].controls[way * len(groups[1]), INTERMEDIATE + 1:])


@pytest.mark.parametrize("name", ["sea_world", "fig1_three_landmarks"])
def test_each_candidate_is_sampled_once_at_most_a_step_apart(plans, name):
    """The estimate raises the sample count of a candidate whose parameter steps are too long and
    samples it again: each candidate comes back once, in one batch, no step longer than asked
    (a raised count equal to one still to be sampled in the same pass had it sampled twice)."""
    scene, landmark, kv = _moved_key_view(plans, name)
    field, safety = plans.result(name).fields[landmark], plans.safety(name)
    frame = LandmarkFrame.of(scene, landmark)
    keys, _ = select_key_views(frame, field, scene.settings.safety_radius_m, np.array([kv.pose.xyz]))
    views = np.column_stack(look_at(keys, frame.centroid))
    rows = _candidate_anchors(keys, 1)
    through = _generate(frame, keys, views, rows[(rows >= 0).all(axis=1)])
    step = 3.0 * max(COARSE_STEP_M, field.voxel_m / 2.0)
    scored = _score(frame, field, safety, through, step, 32, True, CELL_POINTS_BETWEEN)
    idx = np.concatenate([i for i, _ in scored])
    assert np.array_equal(np.sort(idx), np.arange(len(through.controls)))
    for _, c in scored:
        assert np.linalg.norm(np.diff(c["positions"], axis=1), axis=2).max() <= step


def test_a_candidate_scores_as_it_would_alone_and_an_unflyable_one_is_not_costed(plans):
    """Scoring a batch gives each flyable candidate the scores it gets alone, bit for bit (but for
    the rounding of E_axis's dot product); one that is not flyable (a sample in a no-fly zone or
    out of altitude) has no cells and no costs."""
    scene, landmark, kv = _moved_key_view(plans, "sea_world")
    field, safety = plans.result("sea_world").fields[landmark], plans.safety("sea_world")
    frame = LandmarkFrame.of(scene, landmark)
    keys, _ = select_key_views(frame, field, scene.settings.safety_radius_m, np.array([kv.pose.xyz]))
    views = np.column_stack(look_at(keys, frame.centroid))
    rows = _candidate_anchors(keys, 1)
    through = _generate(frame, keys, views, rows[(rows >= 0).all(axis=1)])
    some = through.take(np.arange(0, len(through.controls), 9))
    step = max(COARSE_STEP_M, field.voxel_m / 2.0)
    batches = _score(frame, field.sampler(), safety, some, step, MIN_COARSE_SAMPLES, True, CELL_POINTS_BETWEEN)
    flyable = np.concatenate([c["flyable"] for _, c in batches])
    assert 0 < flyable.sum() < len(flyable)
    for idx, c in batches:
        for k, i in enumerate(idx):
            (_, alone), = _score(frame, field, safety, some.take(np.array([i])), step, MIN_COARSE_SAMPLES, True,
                                 CELL_POINTS_BETWEEN)
            assert bool(alone["flyable"][0]) == bool(c["flyable"][k])
            if c["flyable"][k]:
                for key in ("positions", "quality", "cells", "regions", "e_quality", "e_rot"):
                    np.testing.assert_array_equal(c[key][k], alone[key][0], err_msg=key)
                for key in ("e_axis", "cost"):  # the chord's dot product with the axis: BLAS, by batch
                    np.testing.assert_allclose(c[key][k], alone[key][0], rtol=1e-14, err_msg=key)
            else:
                assert c["cells"][k] == c["regions"][k] == 0 and np.isnan(c["cost"][k])


@pytest.mark.parametrize("pose, problem", [
    (Pose((0.0, 30.0, 50.0), 180.0, -10.0), "inside the no-fly zone of Harbour Tower"),
    (Pose((55.0, -45.0, 60.0), -50.0, 20.0), "tilt 20° is outside the gimbal range"),
    (Pose((55.0, -45.0, 60.0), -50.0, -91.0), "tilt -91° is outside the gimbal range"),
    (Pose((55.0, -45.0, 130.0), -50.0, -20.0), "outside the flight altitudes"),
], ids=["in-zone", "tilt-up", "tilt-past-nadir", "above-ceiling"])
def test_unflyable_key_view_is_refused(tower, pose, problem):
    scene, safety, field, _ = tower
    with pytest.raises(RequestError, match=problem) as info:
        plan_moves(scene, TOWER, field, safety, (KeyView(TOWER, pose),))
    assert TOWER in str(info.value)


# ---- landmarks with no room for a move ---------------------------------------------------------

CHAPEL = block(-5, -5, 5, 5, 15.0, "Little Chapel", landmark=True)


@pytest.mark.parametrize("inner_m, why", [
    (20.0, "has no flyable viewing space"),  # the walls' zones cover all of it
    (50.0, "no safe route reaches landmark"),  # a courtyard with room to film, none to get in
], ids=["walled-in", "courtyard"])
def test_landmark_enclosed_by_taller_buildings_fails_naming_it(inner_m, why):
    walls = ring_of_blocks(0.0, 0.0, inner_m, 200.0, "Wall")  # zones up to 220 m, ceiling 120 m
    scene = constructed_scene([CHAPEL, *walls], start=(-300.0, 0.0, 40.0), end=(300.0, 0.0, 40.0))
    with pytest.raises(PlanningError, match=why) as info:
        Planner().plan(scene)
    assert "Little Chapel" in str(info.value)


def test_sample_scene_lists_cover_the_scenes_folder():
    assert sorted(SYNTHETIC + REAL + TERRAIN) == sorted(p.name.split(".")[0] for p in SCENES_DIR.glob("*.geojson"))
