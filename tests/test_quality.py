"""View quality field (paper §4.1, eq. 1): viewing space, default views, composition, occlusion,
symmetry, normalisation, disk cache, and the ``flyby field`` command."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from shapely.geometry import box

from app.cli import main as flyby
from planner import cache as disk_cache
from planner import GeoOrigin, RequestError, Role, Safety, Scene, Settings, Structure
from planner.field import quality, render
from planner.field.camera import Camera, look_at, view_direction
from planner.field.occlusion import HorizonOcclusion
from planner.field.quality import compute_field, max_viewing_distance, view_quality
from planner.field.render import BASE_WEIGHT, composition_weights

TOWER = Structure(box(-15, -15, 15, 15), 60.0, role=Role.LANDMARK, group="Tower", name="Tower")
BLOCK = Structure(box(40, -25, 55, 25), 90.0, name="Block")  # taller neighbour, east of the tower


def scene_of(*structures: Structure, **settings) -> Scene:
    return Scene(structures=structures, origin=GeoOrigin(47.0, 8.0), settings=Settings(**settings))


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("FLYBY_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.fixture(scope="module")
def tower() -> tuple[Scene, quality.ViewQualityField]:
    scene = scene_of(TOWER)
    return scene, compute_field(scene, "Tower", cache=False)


@pytest.fixture(scope="module")
def shadowed() -> tuple[Scene, quality.ViewQualityField]:
    scene = scene_of(TOWER, BLOCK)
    return scene, compute_field(scene, "Tower", cache=False)


def test_viewing_space_is_the_flyable_ball_around_the_landmark(shadowed) -> None:
    scene, field = shadowed
    pts = field.points()
    assert 8_000 <= len(pts) <= 16_000
    assert Safety.of(scene).flyable(pts).all()  # outside every no-fly zone, between floor and ceiling
    assert pts[:, 2].min() >= scene.settings.floor_m and pts[:, 2].max() <= scene.settings.ceiling_m
    assert np.linalg.norm(pts - field.centroid_m, axis=1).max() <= field.max_distance_m + 1e-9
    grid = field.grid_origin_m + field.voxel_m * np.indices(field.inside.shape).reshape(3, -1).T
    ball = np.linalg.norm(grid - field.centroid_m, axis=1) <= field.max_distance_m
    should = ball & Safety.of(scene).flyable(grid)
    np.testing.assert_array_equal(should, field.inside.ravel())  # and nothing flyable is left out
    assert np.all(field.quality[~field.inside] == 0)


def test_ceiling_and_floor_bound_the_viewing_space() -> None:
    scene = scene_of(TOWER, ceiling_m=70.0, min_altitude_m=30.0)
    pts = compute_field(scene, "Tower", cache=False).points()
    assert pts[:, 2].min() >= 30.0 and pts[:, 2].max() <= 70.0


def test_max_viewing_distance_reaches_beyond_the_target_fill(tower) -> None:
    _, field = tower
    cam = Camera()
    tan_v = math.tan(math.radians(42.0)) * 9 / math.hypot(16, 9)
    tan_h = math.tan(math.radians(42.0)) * 16 / math.hypot(16, 9)
    diameter = 30 * math.sqrt(2)
    far = quality.SHOT_FILL["medium"] / quality.FAR_RATIO
    expected = max(60 / tan_v, diameter / tan_h) / (2 * far)
    assert field.max_distance_m == pytest.approx(expected)
    assert max_viewing_distance(diameter, 60, cam, far) == pytest.approx(expected)
    # at that distance the tower's height spans the target fill / FAR_RATIO of the frame height
    assert 60 / (2 * expected * tan_v) == pytest.approx(far)


def test_small_landmark_keeps_a_shell_of_flyable_space() -> None:
    kiosk = Structure(box(-5, -5, 5, 5), 10.0, role=Role.LANDMARK, group="Kiosk", name="Kiosk")
    field = compute_field(scene_of(kiosk), "Kiosk", cache=False, voxel_m=5.0)
    assert field.max_distance_m == pytest.approx(5 * math.sqrt(2) + 2 * 20.0)
    assert field.inside.sum() > 500


def test_default_views_aim_at_the_centroid_or_level_towards_it(tower) -> None:
    _, field = tower
    pts = field.points()
    heading, tilt = field.default_views(pts)
    assert np.all((tilt >= -90) & (tilt <= 0))
    above = pts[:, 2] > field.centroid_m[2]
    to_c = field.centroid_m - pts
    np.testing.assert_allclose(view_direction(heading[above], tilt[above]),
                               to_c[above] / np.linalg.norm(to_c[above], axis=1, keepdims=True), atol=1e-9)
    level = to_c[~above] * [1, 1, 0]
    np.testing.assert_array_equal(tilt[~above], 0.0)
    np.testing.assert_allclose(view_direction(heading[~above], tilt[~above]),
                               level / np.linalg.norm(level, axis=1, keepdims=True), atol=1e-9)


def test_quality_is_normalised_to_one_over_the_field(tower) -> None:
    _, field = tower
    q = field.values()
    assert q.dtype == np.float32 and q.min() >= 0 and q.max() == pytest.approx(1.0)
    assert np.count_nonzero(q) > 0.9 * len(q)  # an open tower is seen from almost everywhere


def test_square_tower_gives_a_symmetric_field(tower) -> None:
    _, field = tower
    q = field.quality
    assert q.shape[0] == q.shape[1]
    np.testing.assert_array_equal(field.inside, np.rot90(field.inside, 1, axes=(0, 1)))
    for turned in (np.rot90(q, 1, axes=(0, 1)), q[::-1], q[:, ::-1], q.transpose(1, 0, 2)):
        assert np.abs(turned - q).max() < 0.02


def test_a_taller_neighbour_hides_the_landmark(shadowed) -> None:
    _, field = shadowed
    for z in (30.0, 50.0, 70.0):
        behind, open_side = field.sample(np.array([[90.0, 0.0, z], [-90.0, 0.0, z]]))
        assert open_side > 0.05
        assert behind < 0.5 * open_side, (z, behind, open_side)
    # north and south of the tower are not shadowed by the block
    north, south = field.sample(np.array([[0.0, 80.0, 50.0], [0.0, -80.0, 50.0]]))
    assert north == pytest.approx(south, rel=0.05)


def test_centred_salient_edges_beat_edges_at_the_frame_border() -> None:
    pole = Structure(box(-4, -4, 4, 4), 50.0, role=Role.LANDMARK, group="Pole", name="Pole")
    scene = scene_of(pole)
    pos = np.array([[-90.0, 0.0, 40.0]] * 3)
    heading, tilt = look_at(pos, np.array([0.0, 0.0, 25.0]))
    heading = heading + [0.0, 14.7, 34.0]  # centred, on the left third line, at the left border
    u = Camera().project(np.array([[0.0, 0.0, 25.0]]), pos, heading, tilt)[0][:, 0, 0] / Camera().width
    np.testing.assert_allclose(u, [0.5, 1 / 3, 0.08], atol=0.01)
    centred, third, border = view_quality(scene, "Pole", pos, heading, tilt)
    assert centred > 1.5 * border > 0
    assert third >= centred  # the rule of thirds: a line of the grid is as good as the centre


@pytest.mark.parametrize("occlusion", ["horizon maps and z-buffer", "z-buffer alone"])
def test_hidden_parts_of_the_landmark_do_not_count(occlusion, monkeypatch) -> None:
    """Two slabs of one landmark, one behind the other as seen from the west: silencing the back
    slab's saliency changes nothing from the west and halves the view from the south."""
    if occlusion == "z-buffer alone":
        monkeypatch.setattr(HorizonOcclusion, "visible", lambda self, v: np.ones((len(v), len(self.probes)), bool))
    front = Structure(box(-30, -20, -20, 20), 40.0, role=Role.LANDMARK, group="Pair", name="Front")
    back = Structure(box(20, -20, 30, 20), 40.0, role=Role.LANDMARK, group="Pair", name="Back")
    renderer = quality.make_renderer(quality._Setup.of(scene_of(front, back), "Pair", None))
    pos = np.array([[-110.0, 0.0, 25.0], [0.0, -110.0, 25.0]])
    heading, tilt = look_at(pos, np.array([0.0, 0.0, 20.0]))
    both = renderer.terms(pos, heading, tilt).framed  # eq. 1's sum, before it is divided
    renderer.value[renderer.surface.points[:, 0] > 0] = 0.0
    front_only = renderer.terms(pos, heading, tilt).framed
    assert front_only[0] == pytest.approx(both[0], rel=1e-6)
    assert front_only[1] == pytest.approx(both[1] / 2, rel=0.05)


def test_apparent_extent_is_the_larger_projected_side_of_the_landmark() -> None:
    """The tower (30 m square, 60 m tall) seen level from the south at its mid-height: its near
    face spans 60 / (d - 15) of the tangent range vertically and 30 / (d - 15) horizontally; a
    view with the tower partly behind the camera has an unbounded extent; one pose in a chunk of
    many gives what it gives alone."""
    renderer = quality.make_renderer(quality._Setup.of(scene_of(TOWER), "Tower", None))
    camera = renderer.camera
    tan_h, tan_v = (math.tan(math.radians(f) / 2.0) for f in (camera.hfov, camera.vfov))
    d = np.array([80.0, 120.0, 200.0])
    pos = np.column_stack([np.zeros(3), -d, np.full(3, 30.0)])
    fill = renderer.terms(pos, np.zeros(3), np.zeros(3)).fill
    want = np.maximum(60.0 / (d - 15.0) / (2 * tan_v), 30.0 / (d - 15.0) / (2 * tan_h))
    np.testing.assert_allclose(fill, want, rtol=1e-9)
    inside = np.array([[0.0, 0.0, 30.0], [0.0, -10.0, 100.0]])  # corners behind / beside the camera
    assert np.isinf(renderer.terms(inside, np.zeros(2), np.zeros(2)).fill).all()
    many = np.vstack([pos, inside] * 40)
    alone = renderer.terms(pos[1:2], np.zeros(1), np.zeros(1)).fill
    assert renderer.terms(many, np.zeros(len(many)), np.zeros(len(many))).fill[1] == alone[0]


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="thread priorities are a Linux feature")
def test_render_threads_run_at_their_callers_priority(monkeypatch) -> None:
    """Renders share one pool of threads per caller priority: a low-priority caller (the studio's
    field warmer) renders on low-priority threads, then the planner on its own, equal values."""
    monkeypatch.setattr(render, "WORKERS", 2)
    monkeypatch.setattr(render, "_WORKERS", {})
    renderer = quality.make_renderer(quality._Setup.of(scene_of(TOWER), "Tower", None))
    pos = np.column_stack([np.linspace(-150, 150, 1200), np.full(1200, -120.0), np.full(1200, 40.0)])
    heading, tilt = look_at(pos, np.array([0.0, 0.0, 30.0]))
    seen: dict[str, set[tuple[int, int]]] = {"low": set(), "own": set()}
    phase = ["low"]
    real = render.SaliencyRenderer._render

    def spy(self, *args):
        me = threading.get_native_id()
        seen[phase[0]].add((me, os.getpriority(os.PRIO_PROCESS, me)))
        return real(self, *args)

    monkeypatch.setattr(render.SaliencyRenderer, "_render", spy)
    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    out = {}

    def low() -> None:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), own + 5)
        out["low"] = renderer.raw_quality(pos, heading, tilt)

    worker = threading.Thread(target=low)
    worker.start()
    worker.join()
    phase[0] = "own"
    out["own"] = renderer.raw_quality(pos, heading, tilt)
    assert {nice for _, nice in seen["low"]} == {own + 5} and {nice for _, nice in seen["own"]} == {own}
    assert not {t for t, _ in seen["low"]} & {t for t, _ in seen["own"]}  # two pools
    assert out["low"].tobytes() == out["own"].tobytes()


def test_composition_weights_favour_centre_and_thirds() -> None:
    aspect = 16 / 9
    w = composition_weights(np.array([0.5, 1 / 3, 0.5, 0.05, 0.2]), np.array([0.5, 0.8, 2 / 3, 0.05, 0.1]), aspect)
    assert w[0] == pytest.approx(1.0) and w[1] == pytest.approx(1.0) and w[2] == pytest.approx(1.0)
    assert w[3] == pytest.approx(BASE_WEIGHT) and w[4] < 0.5


def test_view_quality_at_voxels_matches_the_field(tower) -> None:
    scene, field = tower
    pts = field.points()[::97]
    heading, tilt = field.default_views(pts)
    q = view_quality(scene, "Tower", pts, heading, tilt)
    np.testing.assert_allclose(q, field.sample(pts), rtol=1e-4, atol=1e-6)


def test_sample_interpolates_inside_and_is_zero_outside(tower) -> None:
    _, field = tower
    pts = field.points()[::50]
    np.testing.assert_allclose(field.sample(pts), field.values()[::50], rtol=1e-6)
    outside = np.array([[0.0, 0.0, 70.0], [10.0, 0.0, 30.0], [500.0, 0.0, 50.0], [0.0, 0.0, 5.0]])
    np.testing.assert_array_equal(field.sample(outside), 0.0)  # zone, zone, too far, below h_min
    pts = field.points()
    i = int(np.flatnonzero(np.all(np.isclose(np.diff(pts, axis=0), [0, 0, field.voxel_m]), axis=1))[0])
    a, b = pts[i], pts[i + 1]  # neighbours: the first voxel with one straight above it
    mid = field.sample(((a + b) / 2)[None])[0]
    lo, hi = sorted(field.sample(np.stack([a, b])))
    assert lo - 1e-6 <= mid <= hi + 1e-6


def test_sample_is_scipys_trilinear_interpolation_renormalised_over_the_inside_corners(tower) -> None:
    """The one-pass sample against two map_coordinates (order 1, zeros beyond the grid), at
    random points in and around the grid (a voxel past every side) and at voxel centres."""
    from scipy.ndimage import map_coordinates

    _, field = tower
    rng = np.random.default_rng(7)
    shape = np.array(field.inside.shape)
    pts = rng.uniform(field.grid_origin_m - 2 * field.voxel_m, field.grid_origin_m + (shape + 1) * field.voxel_m,
                      (20000, 3))
    pts = np.vstack([pts, field.points()[::7]])
    idx = ((pts - field.grid_origin_m) / field.voxel_m).T
    num = map_coordinates(field.quality.astype(float), idx, order=1, mode="grid-constant", cval=0.0)
    den = map_coordinates(field.inside.astype(float), idx, order=1, mode="grid-constant", cval=0.0)
    near = np.rint(idx).astype(np.int64)
    ok = np.all((near >= 0) & (near < shape[:, None]), axis=0)
    ok[ok] = field.inside[tuple(near[:, ok])]
    with np.errstate(divide="ignore", invalid="ignore"):
        expected = np.where(ok & (den > 0), num / den, 0.0)
    got = field.sample(pts)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(got == 0.0, expected == 0.0)
    assert 0.1 < (expected > 0).mean() < 0.9


def test_a_kept_sampler_gives_the_fields_samples_bit_for_bit(tower) -> None:
    """The sampler the moves keep (a table of the cells whose corners are all inside, whose
    points skip the inside grid) against the field's own sample, bit for bit: at points around
    the voxel centres (whole cells and cells at S(m)'s edges in one batch), and at points in and
    around the grid (mostly edges: sampled the general way)."""
    _, field = tower
    sampler = field.sampler()
    rng = np.random.default_rng(11)
    near = field.points() + rng.uniform(-0.5, 0.5, (len(field.points()), 3)) * field.voxel_m
    shape = np.array(field.inside.shape)
    around = rng.uniform(field.grid_origin_m - 2 * field.voxel_m, field.grid_origin_m + (shape + 1) * field.voxel_m,
                         (20000, 3))
    for pts in (near, around):
        np.testing.assert_array_equal(sampler.sample(pts), field.sample(pts))
    low = np.floor((near - field.grid_origin_m) / field.voxel_m).astype(int) + 1  # padded corner (0, 0, 0)
    whole = sampler.whole.reshape(shape + 2)[tuple(low.T)]
    assert 0.5 < whole.mean() < 0.95, whole.mean()  # both kinds of cell in a batch sampled the fast way
    padded = np.pad(field.inside, 1)
    corners = [padded[tuple((low + [dx, dy, dz]).T)] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
    np.testing.assert_array_equal(whole, np.all(corners, axis=0))


def test_cache_hit_returns_identical_arrays_fast(private_cache, monkeypatch) -> None:
    scene = scene_of(TOWER, BLOCK)
    start = time.perf_counter()
    cold = compute_field(scene, "Tower", voxel_m=8.0)
    cold_s = time.perf_counter() - start
    assert list(private_cache.glob("*.npz"))
    monkeypatch.setattr(quality, "_compute", lambda *a: pytest.fail("the field was recomputed"))
    start = time.perf_counter()
    hot = compute_field(scene, "Tower", voxel_m=8.0)
    hot_s = time.perf_counter() - start
    assert hot_s < min(0.2, cold_s / 5)
    for name in ("quality", "inside", "grid_origin_m", "centroid_m"):
        np.testing.assert_array_equal(getattr(hot, name), getattr(cold, name))
    assert (hot.voxel_m, hot.max_distance_m, hot.scale) == (cold.voxel_m, cold.max_distance_m, cold.scale)
    far = Structure(box(2000, 2000, 2010, 2010), 30.0, name="Far away")
    compute_field(scene.with_structures(scene.structures + (far,)), "Tower", voxel_m=8.0)  # still a hit


@pytest.mark.parametrize("change", ["move neighbour", "settings", "voxel"])
def test_cache_misses_when_an_input_changes(change, monkeypatch) -> None:
    scene = scene_of(TOWER, BLOCK)
    compute_field(scene, "Tower", voxel_m=8.0)
    voxel = 8.0
    if change == "move neighbour":
        scene = scene_of(TOWER, Structure(box(45, -25, 60, 25), 90.0, name="Block"))
    elif change == "settings":
        scene = scene.with_settings(Settings(safety_radius_m=25.0))
    else:
        voxel = 9.0
    monkeypatch.setattr(quality, "_compute", lambda *a: (_ for _ in ()).throw(LookupError("miss")))
    with pytest.raises(LookupError, match="miss"):
        compute_field(scene, "Tower", voxel_m=voxel)


@pytest.mark.parametrize("source", ["planner/field/render.py", "planner/field/occlusion.py", "planner/terrain.py"])
def test_cache_misses_when_the_code_of_the_field_changes(source, monkeypatch) -> None:
    scene = scene_of(TOWER, BLOCK)
    compute_field(scene, "Tower", voxel_m=8.0)
    read_bytes = Path.read_bytes
    edited = lambda path: read_bytes(path) + (b"# edited" if path.as_posix().endswith(source) else b"")
    monkeypatch.setattr(Path, "read_bytes", edited)
    monkeypatch.setattr(disk_cache, "_SOURCE_DIGESTS", {})  # as a new process after the edit
    monkeypatch.setattr(quality, "_compute", lambda *a: (_ for _ in ()).throw(LookupError("miss")))
    with pytest.raises(LookupError, match="miss"):
        compute_field(scene, "Tower", voxel_m=8.0)


def test_the_same_code_gives_the_same_field_key_in_another_process() -> None:
    probe = ("from tests.test_quality import TOWER, BLOCK, scene_of; from planner.field import quality; "
             "print(quality._Setup.of(scene_of(TOWER, BLOCK), 'Tower', 8.0).key)")
    other = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                           cwd=Path(__file__).parents[1])
    assert other.stdout.strip() == quality._Setup.of(scene_of(TOWER, BLOCK), "Tower", 8.0).key


def test_bad_requests_are_request_errors(tower) -> None:
    scene, _ = tower
    with pytest.raises(RequestError, match="unknown landmark"):
        compute_field(scene, "Nope")
    with pytest.raises(RequestError, match="voxel"):
        compute_field(scene, "Tower", voxel_m=0.0)


def _geojson_tower(path: Path) -> Path:
    dx, dy = 30 / (111_320 * math.cos(math.radians(47.0))), 30 / 110_950
    ring = [[8.0, 47.0], [8.0 + dx, 47.0], [8.0 + dx, 47.0 + dy], [8.0, 47.0 + dy], [8.0, 47.0]]
    doc = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {"name": "Tower", "height": 60, "flyby:role": "landmark"},
         "geometry": {"type": "Polygon", "coordinates": [ring]}}]}
    path.write_text(json.dumps(doc))
    return path


def test_cli_writes_points_quality_and_a_picture(tmp_path, capsys) -> None:
    scene_file = _geojson_tower(tmp_path / "tower.geojson")
    assert flyby(["field", str(scene_file), "--landmark", "Tower", "--out", str(tmp_path / "out"), "--voxel", "8"]) == 0
    printed = capsys.readouterr().out
    assert "voxels" in printed and " s" in printed
    data = np.load(tmp_path / "out" / "field.npz")
    assert data["points_m"].shape == (len(data["quality"]), 3) and len(data["quality"]) > 2000
    assert data["quality"].min() >= 0 and data["quality"].max() == pytest.approx(1.0)
    picture = cv2.imread(str(tmp_path / "out" / "field.png"))
    assert picture is not None and picture.shape[1] > 1000 and picture.std() > 20
    assert flyby(["field", str(scene_file), "--landmark", "Nope", "--out", str(tmp_path)]) == 2
    assert "unknown landmark" in capsys.readouterr().err
    assert flyby(["field", str(scene_file), "--landmark", "Tower", "--voxel", "-1"]) == 2


def test_one_landmark_centre_for_field_and_moves() -> None:
    """A tower on a wide podium: C_m is the footprint union's centroid at mid height of the whole
    group (not the volume centroid, low in the podium), and field and moves share it."""
    from planner.field.saliency import landmark_centre
    from planner.moves.local import LandmarkFrame

    podium = Structure(box(-60, -20, 60, 20), 15.0, role=Role.LANDMARK, group="Hall", name="Podium")
    spire = Structure(box(30, -10, 50, 10), 90.0, role=Role.LANDMARK, group="Hall", name="Spire")
    scene = scene_of(podium, spire)
    centre = landmark_centre((podium, spire))
    np.testing.assert_allclose(centre, [0.0, 0.0, 45.0], atol=1e-9)
    np.testing.assert_array_equal(compute_field(scene, "Hall", cache=False, voxel_m=8.0).centroid_m, centre)
    np.testing.assert_array_equal(LandmarkFrame.of(scene, "Hall").centroid, centre)
