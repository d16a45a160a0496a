"""Planning and exporting over an elevation model (issue 12, DESIGN §2).

The terrain model is checked against the analytic ground it was sampled from; the hill town (a
scene on a GeoTIFF in UTM with a hill between two landmarks) is planned and its missions are read
back by independent readers (pymavlink, litchi_wp, fastkml, lxml) and replayed leg by leg against
a dense sampling of the terrain surface and the structures' no-fly zones.
"""

from __future__ import annotations

import dataclasses
import io
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import box

from planner import (
    FlightRequest,
    GeoOrigin,
    Pose,
    Safety,
    Scene,
    SceneError,
    Structure,
    UnsafeMissionError,
    export_mission,
    fly,
    mission_files,
    to_local,
)
from planner.io import load_scene, load_terrain, save_scene
from planner.pipeline import Planner, without_landmarks
from planner.terrain import NO_FLY_M, Terrain, TerrainError

REPO = Path(__file__).resolve().parents[1]
HILL = REPO / "scenes" / "hill_town.geojson"
R_S = 20.0


def _generator():
    import importlib.util

    spec = importlib.util.spec_from_file_location("scenes_generate_terrain", REPO / "scenes" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules[spec.name]
    return module


GEN = _generator()


def plane(x0=-100.0, y0=-100.0, n=41, cell=5.0, a=0.1, b=-0.05, c=50.0) -> Terrain:
    """A tilted plane z = a x + b y + c AMSL on a node grid."""
    gx, gy = np.meshgrid(x0 + cell * np.arange(n), y0 + cell * np.arange(n))
    return Terrain(x0=x0, y0=y0, cell=cell, amsl=a * gx + b * gy + c, source="plane")


# ---- the model ---------------------------------------------------------------------------------

def test_bilinear_sampling_is_exact_on_a_plane_and_no_data_is_an_error():
    t = plane()
    rng = np.random.default_rng(1)
    xy = rng.uniform(-99, 99, (500, 2))
    np.testing.assert_allclose(t.amsl_at(xy), 0.1 * xy[:, 0] - 0.05 * xy[:, 1] + 50.0, atol=1e-9)
    assert np.isnan(t.amsl_at(np.array([[500.0, 0.0]])))[0]
    holes = t.amsl.copy()
    holes[20, 20] = np.nan
    t2 = dataclasses.replace(t, amsl=holes)
    with pytest.raises(TerrainError, match="no data under the start view"):
        t2.require(np.array([[1.0, 1.0]]), "the start view")
    low, high = t.range_under(box(0, 0, 20, 10), "a house")
    assert low == pytest.approx(50.0 - 0.5) and high == pytest.approx(52.0)


def test_grids_sampled_together_are_each_sampled_alone_by_its_four_nodes():
    """bilinear_grids (one set of cells and weights for several grids) against the textbook
    formula on each grid's [j, i] nodes, bit for bit: inside, on the last row and column, and
    off the grid (the fills)."""
    from planner.terrain import bilinear_grids

    t = plane()
    rng = np.random.default_rng(4)
    ny, nx = t.amsl.shape
    other = rng.uniform(-5.0, 5.0, (ny, nx))
    far = t.x0 + t.cell * (nx - 1), t.y0 + t.cell * (ny - 1)
    xy = np.vstack([rng.uniform([t.x0 - 20, t.y0 - 20], [far[0] + 20, far[1] + 20], (4000, 2)),
                    np.c_[np.full(ny, far[0]), np.linspace(t.y0, far[1], ny)],  # the last column
                    np.c_[np.linspace(t.x0, far[0], nx), np.full(nx, far[1])]])  # the last row
    got = bilinear_grids(t, (t.amsl, other), xy, (np.nan, -7.0))
    u, v = (xy[:, 0] - t.x0) / t.cell, (xy[:, 1] - t.y0) / t.cell
    i, j = np.clip(np.floor(u).astype(int), 0, nx - 2), np.clip(np.floor(v).astype(int), 0, ny - 2)
    fu, fv = np.clip(u - i, 0, 1), np.clip(v - j, 0, 1)
    off = (u < 0) | (v < 0) | (u > nx - 1) | (v > ny - 1)
    assert 0.1 < off.mean() < 0.5
    for grid, fill, value in zip((t.amsl, other), (np.nan, -7.0), got):
        expected = ((grid[j, i] * (1 - fu) + grid[j, i + 1] * fu) * (1 - fv)
                    + (grid[j + 1, i] * (1 - fu) + grid[j + 1, i + 1] * fu) * fv)
        np.testing.assert_array_equal(value, np.where(off, fill, expected))


@pytest.mark.parametrize("tol", [1e-6, 0.0, 0.5])
@pytest.mark.parametrize("slope", [0.1, 0.0], ids=["tilted", "flat"])
def test_altitude_limits_decide_as_their_bilinear_surfaces_also_next_to_them(tol, slope):
    """TerrainLimits.outside (most points settled by their node's 3x3 bounds) against the
    bilinear limits themselves: points a hair above, on and below either limit (on flat ground
    the bounds are the limits), over a hole in the data, and off the model."""
    from planner.terrain import TerrainLimits, bilinear_grids

    t = plane(a=slope, b=-slope / 2)
    holes = t.amsl.copy()
    holes[30:33, 10:14] = np.nan
    t = dataclasses.replace(t, amsl=holes)
    limits = TerrainLimits(t, radius_m=10.0, floor_m=20.0, ceiling_m=120.0)
    rng = np.random.default_rng(6)
    ny, nx = t.amsl.shape
    xy = rng.uniform([t.x0 - 20, t.y0 - 20], [t.x0 + t.cell * nx + 20, t.y0 + t.cell * ny + 20], (60000, 2))
    low, high = bilinear_grids(t, (limits.low, limits.high), xy, (NO_FLY_M, -NO_FLY_M))
    near = np.where(rng.random(len(xy)) < 0.5, low, high)
    z = np.where(np.abs(near) < NO_FLY_M, near, 50.0) + rng.choice([0.0, 1e-9, -1e-9, 1e-6, -1e-6, 1e-4, -1e-4, 0.5, -0.5, 30.0], len(xy))
    pts = np.column_stack([xy, z])
    expected = (z < low - tol) | (z > high + tol)
    np.testing.assert_array_equal(limits.outside(pts, tol), expected)
    assert 0.2 < expected.mean() < 0.8


def test_geotiff_in_utm_is_reprojected_into_the_local_frame(tmp_path):
    scene = GEN.synthetic(GEN.HILL_TOWN, GEN.SEED + 100)
    GEN.write_hill_dem(scene, tmp_path / "dem.tif")
    standing = load_terrain(tmp_path / "dem.tif", scene)
    t = standing.terrain
    rng = np.random.default_rng(2)
    xy = rng.uniform(-600, 600, (2000, 2))
    truth = GEN.hill_ground(xy[:, 0], xy[:, 1])
    err = np.abs(t.amsl_at(xy) - truth)
    assert np.nanmax(err) < 1.0 and np.median(err) < 0.2  # 10 m UTM cells resampled bilinearly
    assert t.datum_amsl_m == pytest.approx(GEN.hill_ground(*np.array(GEN.HILL_TOWN.start[:2])), abs=0.3)


def test_unreadable_or_uncovering_dem_is_a_clear_error(tmp_path):
    scene = load_scene(REPO / "scenes" / "single_tower.geojson")
    bad = tmp_path / "bad.tif"
    bad.write_text("not a tiff")
    with pytest.raises(SceneError, match="not a readable elevation model"):
        load_terrain(bad, scene)
    with pytest.raises(SceneError, match="not found"):
        load_terrain(tmp_path / "missing.tif", scene)
    far = GEN.synthetic(GEN.HILL_TOWN, GEN.SEED + 100)
    GEN.write_hill_dem(far, tmp_path / "elsewhere.tif")  # the hill town's DEM, in France
    with pytest.raises(SceneError, match="does not cover the scene"):
        load_terrain(tmp_path / "elsewhere.tif", scene)


def test_structures_stand_on_the_terrain_and_files_keep_heights_above_ground(tmp_path):
    t = plane()
    house = Structure(box(0, 0, 20, 10), 12.0, name="House")
    deck = Structure(box(-60, -60, -40, -40), 30.0, base_m=25.0, name="Deck")
    scene = Scene((house, deck), GeoOrigin(45.0, 7.0), name="slope").with_request(
        FlightRequest(start=Pose((-80.0, 80.0, 30.0)), end=Pose((80.0, -80.0, 40.0))))
    standing = scene.with_terrain(t)
    datum = 0.1 * -80 - 0.05 * 80 + 50.0
    assert standing.terrain.datum_amsl_m == pytest.approx(datum)
    h = standing.structures[0]
    assert h.base_m == pytest.approx(49.5 - datum) and h.height_m == pytest.approx(52.0 - datum + 12.0)
    assert standing.request.start.position[2] == pytest.approx(30.0)  # z = 0 at the start's ground
    end_ground = 0.1 * 80 + 0.05 * 80 + 50.0 - datum
    assert standing.request.end.position[2] == pytest.approx(40.0 + end_ground)
    safety = Safety.of(standing)
    assert np.isneginf(safety.bottoms[0]) and safety.bottoms[1] > -np.inf  # the deck floats
    # flat again: the same scene as before
    assert standing.with_terrain(None).structures[0] == dataclasses.replace(house)
    assert standing.with_terrain(None).request.end.position[2] == pytest.approx(40.0)


def test_safety_over_terrain_keeps_r_s_from_the_surface_in_every_direction():
    """Points the model calls flyable are >= r_s from a dense sampling of the terrain surface."""
    hill = Terrain(x0=-200, y0=-200, cell=5.0, amsl=np.zeros((81, 81)))
    gx, gy = np.meshgrid(-200 + 5.0 * np.arange(81), -200 + 5.0 * np.arange(81))
    hill = dataclasses.replace(hill, amsl=80.0 * np.exp(-(gx**2 + gy**2) / 60.0**2))
    hill = hill.with_datum(0.0)
    safety = Safety((), radius_m=R_S, floor_m=R_S, ceiling_m=120.0, terrain=hill)
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-150, 150, (20000, 2)), rng.uniform(0, 200, 20000)])
    ok = ~safety.out_of_altitude(pts)
    sx, sy = np.meshgrid(np.linspace(-180, 180, 721), np.linspace(-180, 180, 721))
    surface = np.column_stack([sx.ravel(), sy.ravel(), hill.ground(np.column_stack([sx.ravel(), sy.ravel()]))])
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(surface).query(pts[ok])
    assert ok.sum() > 1000 and dist.min() >= R_S - 0.3  # 0.5 m surface sampling
    agl = pts[:, 2] - hill.ground(pts[:, :2])
    assert not ok[agl > 120.0].any() and not ok[agl < R_S].any()
    # a straight leg through the hill between two flyable points is refused
    a, b = np.array([[-150.0, 0.0, 60.0]]), np.array([[150.0, 0.0, 60.0]])
    assert not safety.out_of_altitude(np.vstack([a, b])).any()
    assert safety.segment_out_of_altitude(a, b)[0]
    assert not safety.segment_out_of_altitude(a + [0, 0, 50], b + [0, 0, 50])[0]


# ---- the hill town -----------------------------------------------------------------------------

def test_hill_town_is_what_the_generator_writes(tmp_path):
    scene = GEN.hill_town(tmp_path)
    save_scene(scene, tmp_path / "hill_town.geojson")
    assert (tmp_path / "hill_town.geojson").read_text() == HILL.read_text()
    assert (tmp_path / GEN.HILL_DEM).read_bytes() == (REPO / "scenes" / GEN.HILL_DEM).read_bytes()


def test_hill_town_landmarks_stand_on_different_slopes_with_a_hill_between_two():
    scene = load_scene(HILL)
    assert scene.terrain is not None and Path(scene.terrain.source).name == "hill_town_dem.tif"
    ground = {lm.name: min(scene.structures[i].ground_low_m for i in lm.members)
              for lm in scene.landmarks}
    spread = {lm.name: max(scene.structures[i].ground_high_m - scene.structures[i].ground_low_m
                           for i in lm.members) for lm in scene.landmarks}
    assert len({round(g / 10) for g in ground.values()}) == 3  # three different levels
    assert all(s > 0.5 for s in spread.values())  # each on a slope
    a, b = (scene.landmark_footprint(n).centroid for n in ("Harbour Hall", "Bell Tower"))
    line = np.column_stack([np.linspace(a.x, b.x, 200), np.linspace(a.y, b.y, 200)])
    between = scene.ground(line).max()
    assert between > max(ground["Harbour Hall"], ground["Bell Tower"]) + 60.0


def _dense_surface(scene: Scene, lo, hi, step=2.0) -> np.ndarray:
    sx, sy = np.meshgrid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step))
    xy = np.column_stack([sx.ravel(), sy.ravel()])
    return np.column_stack([xy, scene.ground(xy)])


def _assert_clear_of_terrain(scene: Scene, points: np.ndarray, what: str) -> np.ndarray:
    """Every point >= r_s from the terrain surface, AGL in [h_min, ceiling]; returns the AGL."""
    from scipy.spatial import cKDTree

    lo, hi = points[:, :2].min(axis=0) - 40, points[:, :2].max(axis=0) + 40
    surface = _dense_surface(scene, lo, hi)
    dist, _ = cKDTree(surface).query(points)
    agl = points[:, 2] - scene.ground(points[:, :2])
    assert dist.min() >= R_S - 1.0, f"{what} comes {dist.min():.1f} m from the terrain"
    assert agl.min() >= R_S - 1e-6 and agl.max() <= 120.0 + 1e-6, what
    return agl


@pytest.fixture(scope="module")
def hill_plan():
    scene = load_scene(HILL)
    planner = Planner()
    result = planner.plan(scene)
    flight = fly(scene, result.trajectory)
    return scene, planner.safety(scene), result, flight


def test_hill_town_flight_keeps_clear_of_terrain_and_structures(hill_plan):
    scene, safety, result, flight = hill_plan
    pos = result.trajectory.positions_m
    assert safety.polyline_clear(pos)
    agl = _assert_clear_of_terrain(scene, pos, "the trajectory")
    assert np.ptp(scene.ground(pos[:, :2])) > 60.0  # it really flies over the hills
    assert agl.max() <= 120.0
    # the time law holds the climb and descent rates up and down the slopes
    p, t = flight.trajectory.positions_m, flight.trajectory.t_s
    rate = np.diff(p[:, 2]) / np.maximum(np.diff(t), 1e-9)
    lim = flight.limits
    assert rate.max() <= lim.climb_speed_m_s * 1.02 and -rate.min() <= lim.descent_speed_m_s * 1.02
    assert np.ptp(p[:, 2]) > 80.0


@pytest.mark.parametrize("lower_m", [0.0, 20.0, 45.0, -30.0, -200.0])
def test_least_distance_to_the_terrain_is_that_of_every_point(hill_plan, lower_m):
    """The pruned least distance is the least of measuring every point (to the half-diagonal of
    the surface samples: the two measures' grids differ): the flight as planned, lowered
    towards the slopes and below the start view's ground, and raised (200 m: beyond the reach
    everywhere, the reach)."""
    scene, _, result, _ = hill_plan
    points = result.trajectory.positions_m[::3] - [0.0, 0.0, lower_m]
    every = float(scene.terrain.distance(points).min())
    assert scene.terrain.least_distance(points) == pytest.approx(every, abs=0.5 * scene.terrain.cell)


@pytest.mark.parametrize("spread", ["flight", "few", "scattered"])
def test_distance_to_the_terrain_is_to_the_nearest_sample_of_the_whole_box(hill_plan, spread):
    """Sampling the surface only within reach of the points gives the distances of sampling all
    of their bounding box (the same grid; a sample beyond the reach cannot be the nearest)."""
    from scipy.spatial import cKDTree

    scene, _, result, _ = hill_plan
    t, reach = scene.terrain, 60.0
    points = {"flight": result.trajectory.positions_m[::3], "few": result.trajectory.positions_m[:40],
              "scattered": result.trajectory.positions_m[::5] + np.random.default_rng(3).normal(0, 40, (1, 3))}[spread]
    lo, hi = points[:, :2].min(axis=0) - reach, points[:, :2].max(axis=0) + reach
    step = max(t.cell / 4.0, np.sqrt(np.prod(hi - lo) / 1e6))
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + step, step), np.arange(lo[1], hi[1] + step, step))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    z = t.ground(xy)
    whole, _ = cKDTree(np.column_stack([xy, z])[np.isfinite(z)]).query(points, distance_upper_bound=reach)
    got = t.distance(points, reach)
    assert np.array_equal(got, np.minimum(whole, reach))
    assert (got < reach).any()


@pytest.mark.parametrize("lower_m", [0.0, 20.0, 45.0, -30.0])
def test_least_distance_searches_only_samples_that_can_be_nearest_and_finds_the_same(hill_plan, lower_m, monkeypatch):
    """Sampling only within the lowest point's distance to a sample next to it finds, bit for
    bit, what sampling every point's whole reach finds."""
    from planner.terrain import Terrain

    scene, _, result, _ = hill_plan
    points = result.trajectory.positions_m[::3] - [0.0, 0.0, lower_m]
    pruned = scene.terrain.least_distance(points)
    samples = Terrain._samples
    monkeypatch.setattr(Terrain, "_samples", lambda self, pts, grid, within_m: samples(self, pts, grid, 60.0))
    assert scene.terrain.least_distance(points) == pruned


def test_least_distance_over_a_slope_is_across_it_not_straight_down():
    """Over a 45-degree slope the nearest ground is h / sqrt(2) away, not the height h."""
    slope = plane(a=1.0, b=0.0, c=200.0)
    xy = np.array([[-50.0, 0.0], [0.0, 10.0], [40.0, -20.0]])
    points = np.column_stack([xy, slope.ground(xy) + [30.0, 12.0, 25.0]])
    assert slope.least_distance(points) == pytest.approx(12.0 / np.sqrt(2.0), abs=0.5)


def test_least_distance_over_a_slope_searches_the_samples_beside_a_point_too(monkeypatch):
    """Over steep ground the nearest sample lies beside the point, not under it: sampling only
    within the lowest point's distance to a sample next to it still finds, bit for bit, what
    sampling every point's whole reach finds."""
    from planner.terrain import Terrain

    slope = plane(a=2.0, b=0.0, c=300.0)
    xy = np.array([[-50.0, 0.0], [0.0, 10.0], [40.0, -20.0], [20.0, 30.0]])
    points = np.column_stack([xy, slope.ground(xy) + [30.0, 40.0, 25.0, 33.0]])
    pruned = slope.least_distance(points)
    samples = Terrain._samples
    monkeypatch.setattr(Terrain, "_samples", lambda self, pts, grid, within_m: samples(self, pts, grid, 60.0))
    assert slope.least_distance(points) == pruned
    assert pruned == pytest.approx(25.0 / np.sqrt(5.0), abs=0.5)


def test_a_ridge_hides_a_landmark_from_the_field():
    """Probes on a tower's wall: a viewer beyond a ridge sees them only without the terrain."""
    from planner.field.occlusion import HorizonOcclusion

    gx, gy = np.meshgrid(-300 + 5.0 * np.arange(121), -300 + 5.0 * np.arange(121))
    ridge = Terrain(x0=-300, y0=-300, cell=5.0, amsl=100.0 + 60.0 * np.exp(-((gx - 100.0) / 20.0) ** 2))
    ridge = ridge.with_datum(100.0)
    tower = Structure(box(-10, -10, 10, 10), 30.0, name="Tower").on_ground(0.0, 0.0)
    probes = np.array([[11.0, 0.0, z] for z in (5.0, 15.0, 25.0)])
    viewer = np.array([[220.0, 0.0, 40.0]])  # 40 m up, east of the 60 m ridge at x = 100
    flat = HorizonOcclusion([tower], probes, 300.0)
    hilly = HorizonOcclusion([tower], probes, 300.0, terrain=ridge)
    assert flat.visible(viewer).all()
    assert not hilly.visible(viewer).any()
    assert hilly.visible(np.array([[220.0, 0.0, 160.0]])).all()  # high enough to look over it


def test_route_over_or_around_the_hill_between_two_landmarks():
    """Harbour Hall and Bell Tower only: the hill stands between them; the transition clears it."""
    scene = without_landmarks(load_scene(HILL), ["Harbour Hall", "Bell Tower"])
    scene = scene.with_request(dataclasses.replace(scene.request, order=("Harbour Hall", "Bell Tower")))
    result = Planner().plan(scene)
    traj = result.trajectory
    seg = np.array([str(s) for s in traj.segment])
    last_hall = np.flatnonzero(seg == "move:Harbour Hall").max()
    first_tower = np.flatnonzero(seg == "move:Bell Tower").min()
    between = traj.positions_m[last_hall:first_tower + 1]
    assert len(between) > 10
    _assert_clear_of_terrain(scene, between, "the transition between the landmarks")
    # the straight line between its ends at the lower end's height would go into the hill
    a, b = between[0], between[-1]
    line = a + np.linspace(0, 1, 400)[:, None] * (b - a)
    assert (line[:, 2] < scene.ground(line[:, :2]) + R_S).any()
    hill_top = np.array([10.0, -150.0])
    over = between[np.linalg.norm(between[:, :2] - hill_top, axis=1) < 120]
    around = np.linalg.norm(between[:, :2] - hill_top, axis=1).min() > 120
    assert around or (over[:, 2] - scene.ground(over[:, :2]) >= R_S).all()


# ---- exports ----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def hill_files(hill_plan):
    scene, safety, _, flight = hill_plan
    rel = mission_files(flight, safety, scene)
    amsl = mission_files(flight, safety, scene, ("plan", "waypoints"), altitude_frame="amsl")
    return rel, amsl


def _home_amsl(scene: Scene, lon: float, lat: float) -> float:
    x, y = to_local(scene.origin, np.array([lon]), np.array([lat]))
    return float(scene.terrain.amsl_at(np.column_stack([x, y]))[0])


def _amsl_of(scene: Scene, m, lon, lat) -> np.ndarray:
    """The planned AMSL of the mission's waypoints matched to read-back positions."""
    x, y = to_local(scene.origin, np.asarray(lon, float), np.asarray(lat, float))
    assert np.hypot(x - m.x, y - m.y).max() < 0.01
    return m.z + scene.terrain.datum_amsl_m


def test_mavlink_altitudes_are_amsl_minus_home_amsl(hill_plan, hill_files, tmp_path):
    from pymavlink import mavwp

    scene = hill_plan[0]
    rel, amsl = hill_files
    (m,) = rel.missions["mavlink"]
    for files, frame in ((rel.files, 3), (amsl.files, 0)):
        path = tmp_path / f"m{frame}.waypoints"
        path.write_bytes(files["mission.waypoints"])
        loader = mavwp.MAVWPLoader()
        loader.load(str(path))
        items = [loader.wp(i) for i in range(loader.count())]
        home = items[0]
        assert home.frame == 0 and home.z == pytest.approx(_home_amsl(scene, home.y, home.x), abs=0.1)
        wps = [w for w in items[1:] if w.command == 16]
        assert {w.frame for w in wps} == {frame}
        want = _amsl_of(scene, m, [w.y for w in wps], [w.x for w in wps])
        got = np.array([w.z for w in wps])
        np.testing.assert_allclose(got, want - (home.z if frame == 3 else 0.0), atol=0.1)
        plan = json.loads(files["mission.plan"])
        home_plan = plan["mission"]["plannedHomePosition"]
        assert home_plan[2] == pytest.approx(home.z, abs=0.01)
        nav = [i for i in plan["mission"]["items"] if i["command"] == 16]
        assert {i["frame"] for i in nav} == {frame}
        assert plan["mission"]["globalPlanAltitudeMode"] == (1 if frame == 3 else 2)
        np.testing.assert_allclose([i["params"][6] for i in nav], got, atol=1e-3)


def test_litchi_dji_and_kml_altitudes(hill_plan, hill_files, tmp_path):
    from fastkml import KML
    from lxml import etree

    litchi_wp = pytest.importorskip("litchi_wp.waypoint")
    scene = hill_plan[0]
    rel, _ = hill_files
    # Litchi: above the take-off point (below the first row)
    (m,) = rel.missions["litchi"]
    path = tmp_path / "m.csv"
    path.write_bytes(rel.files["mission.csv"])
    rows = litchi_wp.Waypoint.from_file(str(path))
    assert len(rows) == len(m)
    lon, lat = [w.lon for w in rows], [w.lat for w in rows]
    assert {w.altitude.mode.value for w in rows} == {0}  # relative to the take-off point
    home = _home_amsl(scene, lon[0], lat[0])
    np.testing.assert_allclose([w.altitude.value for w in rows], _amsl_of(scene, m, lon, lat) - home,
                               atol=0.1)
    # DJI WPML: relative to the start point, whose AMSL is in takeOffRefPoint
    (d,) = rel.missions["dji"]
    ns = {"kml": "http://www.opengis.net/kml/2.2", "wpml": "http://www.dji.com/wpmz/1.0.2"}
    with zipfile.ZipFile(io.BytesIO(rel.files["mission.kmz"])) as kmz:
        waylines = etree.fromstring(kmz.read("wpmz/waylines.wpml"))
        template = etree.fromstring(kmz.read("wpmz/template.kml"))
    assert waylines.findtext(".//wpml:executeHeightMode", namespaces=ns) == "relativeToStartPoint"
    assert template.findtext(".//wpml:heightMode", namespaces=ns) == "relativeToStartPoint"
    ref_lat, ref_lon, ref_alt = (float(v) for v in template.findtext(
        ".//wpml:takeOffRefPoint", namespaces=ns).split(","))
    assert ref_alt == pytest.approx(_home_amsl(scene, ref_lon, ref_lat), abs=0.1)
    pms = waylines.findall(".//kml:Placemark", ns)
    coords = np.array([[float(v) for v in p.findtext("kml:Point/kml:coordinates", namespaces=ns).split(",")]
                       for p in pms])
    heights = np.array([float(p.findtext("wpml:executeHeight", namespaces=ns)) for p in pms])
    np.testing.assert_allclose(heights, _amsl_of(scene, d, coords[:, 0], coords[:, 1]) - ref_alt, atol=0.1)
    # KML: absolute, AMSL
    (k,) = rel.missions["preview"]
    doc = KML.from_string(rel.files["mission.kml"]).features[0]
    line = next(f for f in doc.features if f.id == "path").geometry
    lon, lat, alt = np.array(line.coords).T
    np.testing.assert_allclose(alt, _amsl_of(scene, k, lon, lat), atol=0.1)
    root = etree.fromstring(rel.files["mission.kml"])
    assert {e.text for e in root.iter("{http://www.opengis.net/kml/2.2}altitudeMode")} == {"absolute"}


def _replay_legs(scene: Scene, safety: Safety, data: bytes, tmp_path: Path) -> np.ndarray:
    """Fly a .waypoints file as a vehicle would (pymavlink reads it): take-off climb at home,
    straight legs between waypoints, return home; every metre of it, in the local frame."""
    from pymavlink import mavwp

    path = tmp_path / "replay.waypoints"
    path.write_bytes(data)
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    items = [loader.wp(i) for i in range(loader.count())]
    home = items[0]
    hx, hy = (float(v[0]) for v in to_local(scene.origin, np.array([home.y]), np.array([home.x])))
    base = home.z - scene.terrain.datum_amsl_m  # take-off ground, local z
    takeoff = next(w for w in items if w.command == 22)
    pts = [[hx, hy, base + takeoff.z]]
    for w in items[1:]:
        if w.command == 16:
            x, y = to_local(scene.origin, np.array([w.y]), np.array([w.x]))
            pts.append([float(x[0]), float(y[0]), base + w.z])
    if items[-1].command == 20:
        pts.append([hx, hy, pts[-1][2]])
    pts = np.array(pts)
    dense = [a + np.linspace(0, 1, max(int(np.linalg.norm(b - a)), 1) + 1)[:, None] * (b - a)
             for a, b in zip(pts[:-1], pts[1:])]
    return np.vstack(dense)


def test_replayed_waypoints_stay_r_s_from_terrain_and_structures(hill_plan, hill_files, tmp_path):
    """SITL-style: the exported .waypoints, flown leg by leg, is >= r_s from everything."""
    scene, safety, _, _ = hill_plan
    rel, _ = hill_files
    flown = _replay_legs(scene, safety, rel.files["mission.waypoints"], tmp_path)
    assert len(flown) > 500
    assert (safety.zone_index(flown) < 0).all()  # outside every structure's no-fly zone
    assert (safety.clearance(flown[::5]) >= R_S - 1e-6).all()
    _assert_clear_of_terrain(scene, flown, "the flown mission")


def _fly_stored(scene: Scene, stored: list[dict]) -> np.ndarray:
    """Every metre of what a vehicle flies from its stored mission (MISSION_ITEM_INT fields):
    climb at home, straight legs through the waypoints in their frame, return home."""
    home = stored[0]
    hx, hy = (float(v[0]) for v in to_local(scene.origin, np.array([home["y"] / 1e7]),
                                             np.array([home["x"] / 1e7])))
    datum = scene.terrain.datum_amsl_m

    def local_z(item) -> float:
        return item["z"] - datum if item["frame"] == 0 else item["z"] + home["z"] - datum

    takeoff = next(it for it in stored if it["command"] == 22)
    pts = [[hx, hy, local_z(takeoff)]]
    for it in stored[1:]:
        if it["command"] == 16:
            x, y = to_local(scene.origin, np.array([it["y"] / 1e7]), np.array([it["x"] / 1e7]))
            pts.append([float(x[0]), float(y[0]), local_z(it)])
    if stored[-1]["command"] == 20:
        pts.append([hx, hy, pts[-1][2]])
    pts = np.array(pts)
    return np.vstack([a + np.linspace(0, 1, max(int(np.linalg.norm(b - a)), 1) + 1)[:, None] * (b - a)
                      for a, b in zip(pts[:-1], pts[1:])])


@pytest.mark.parametrize("frame", ["relative", "amsl"])
def test_mission_uploaded_to_the_test_vehicle_flies_clear(hill_plan, hill_files, tmp_path, frame):
    """The .plan goes through the MAVLink mission protocol to the ArduPilot-like test vehicle; what
    it stores, flown leg by leg, stays >= r_s from the terrain and the structures."""
    from app.upload import upload_plan
    from tests.fake_vehicle import FakeVehicle

    scene, safety, _, _ = hill_plan
    files = hill_files[0 if frame == "relative" else 1].files
    path = tmp_path / "hill.plan"
    path.write_bytes(files["mission.plan"])
    with FakeVehicle() as vehicle:
        report = upload_plan(path, vehicle.url, timeout_s=10, fence=False)
        stored = vehicle.items()
    assert report.mismatches == ()
    assert {it["frame"] for it in stored if it["command"] == 16 and it is not stored[0]} == \
        {3 if frame == "relative" else 0}
    flown = _fly_stored(scene, stored)
    assert (safety.zone_index(flown) < 0).all()
    _assert_clear_of_terrain(scene, flown, f"the uploaded mission ({frame})")


def test_a_flat_ground_plan_of_the_hill_town_is_refused_once_the_dem_is_given(hill_plan):
    scene, safety, _, _ = hill_plan
    flat = scene.with_terrain(None)
    planner = Planner()
    result = planner.plan(flat)
    flat_files = mission_files(fly(flat, result.trajectory), planner.safety(flat), flat, ("waypoints",))
    (m,) = flat_files.missions["mavlink"]
    with pytest.raises(UnsafeMissionError, match="terrain|no-fly zone"):
        export_mission(m, "waypoints", safety)  # the same bytes, gated over the DEM


def test_cli_plan_with_terrain_option_and_scene_info(tmp_path):
    scene = GEN.synthetic(GEN.HILL_TOWN, GEN.SEED + 100)
    save_scene(scene, tmp_path / "flat.geojson")
    GEN.write_hill_dem(scene, tmp_path / "dem.tif")
    run = lambda *a: subprocess.run([sys.executable, "-m", "app.cli", *a], capture_output=True,
                                    text=True, cwd=REPO, check=False)
    info = run("scene", "info", "--json", str(tmp_path / "flat.geojson"))
    assert json.loads(info.stdout)["terrain"]["model"] == "flat"
    assert "terrain:    flat" in run("scene", "info", str(tmp_path / "flat.geojson")).stdout
    save_scene(load_terrain(tmp_path / "dem.tif", scene), tmp_path / "hills.geojson")
    facts = json.loads(run("scene", "info", "--json", str(tmp_path / "hills.geojson")).stdout)
    assert facts["terrain"]["model"] == "elevation"
    assert 0.0 < facts["terrain"]["no_data_fraction"] < 0.1  # corners of the turned UTM raster
    assert facts["start"]["above_ground_m"] == pytest.approx(GEN.HILL_TOWN.start[2])
    assert facts["end"]["above_ground_m"] == pytest.approx(GEN.HILL_TOWN.end[2])
    out = tmp_path / "plan"
    proc = run("plan", str(tmp_path / "flat.geojson"), "--terrain", str(tmp_path / "dem.tif"),
               "--landmarks", "Bell Tower", "--out", str(out), "--format", "waypoints", "--quiet")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "plan.json").read_text())
    assert doc["terrain"]["model"] == "elevation"
    t = load_terrain(tmp_path / "dem.tif", scene).terrain
    assert doc["origin"]["ground_amsl_m"] == pytest.approx(t.datum_amsl_m)
    pos = np.array(doc["trajectory"]["positions_m"])
    np.testing.assert_allclose(doc["trajectory"]["amsl_m"], pos[:, 2] + t.datum_amsl_m, atol=2e-3)
    np.testing.assert_allclose(doc["trajectory"]["agl_m"], pos[:, 2] - t.ground(pos[:, :2]), atol=2e-3)
    bad = run("plan", str(tmp_path / "flat.geojson"), "--terrain", str(tmp_path / "none.tif"),
              "--out", str(tmp_path / "x"), "--quiet")
    assert bad.returncode == 2 and bad.stderr.startswith("error:") and "Traceback" not in bad.stderr
    assert not (tmp_path / "x").exists()


def test_cityjson_tinrelief_becomes_the_terrain(tmp_path):
    from tests.scene_files import RD_X, RD_Y, cityjson, write_json

    # a house (RD New) on a TIN sloping 1 m per 10 m eastwards
    x0, y0 = 85000.0, 446000.0
    v = [[x0, y0, 0.0], [x0 + 10, y0, 0.0], [x0 + 10, y0 + 10, 0.0], [x0, y0 + 10, 0.0],
         [x0, y0, 9.0], [x0 + 10, y0, 9.0], [x0 + 10, y0 + 10, 9.0], [x0, y0 + 10, 9.0]]
    assert (x0, y0) != (RD_X, RD_Y)
    tin = [[x0 - 200, y0 - 200, 5.0], [x0 + 200, y0 - 200, 45.0], [x0 + 200, y0 + 200, 45.0],
           [x0 - 200, y0 + 200, 5.0]]
    objects = {
        "house": {"type": "Building", "geometry": [{"type": "MultiSurface", "lod": "1",
                  "boundaries": [[[0, 1, 2, 3]], [[4, 5, 6, 7]]]}]},
        "ground": {"type": "TINRelief", "geometry": [{"type": "CompositeSurface", "lod": "1",
                   "boundaries": [[[8, 9, 10]], [[8, 10, 11]]]}]},
    }
    scene = load_scene(write_json(tmp_path / "t.city.json", cityjson(objects, v + tin)))
    assert scene.terrain is not None and "TINRelief" in scene.terrain.source
    c = scene.structures[0].footprint.centroid
    assert scene.terrain.amsl_at(np.array([[c.x, c.y]]))[0] == pytest.approx(25.5, abs=0.6)


def test_saved_scene_points_at_its_dem_from_anywhere(tmp_path):
    scene = load_scene(HILL)
    (tmp_path / "deep").mkdir()
    save_scene(scene, tmp_path / "deep" / "copy.geojson")
    doc = json.loads((tmp_path / "deep" / "copy.geojson").read_text())
    assert not Path(doc["flyby"]["terrain"]).is_absolute()
    again = load_scene(tmp_path / "deep" / "copy.geojson")
    assert again.terrain.digest == scene.terrain.digest
    np.testing.assert_allclose([s.height_m for s in again.structures], [s.height_m for s in scene.structures],
                               atol=1e-6)
    assert again.request.end.position[2] == pytest.approx(scene.request.end.position[2], abs=1e-6)


def test_studio_draws_the_terrain_under_the_buildings():
    import trimesh

    from app.studio.glb import SUN
    from app.studio.scene import TERRAIN_DROP_M, terrain_colours, terrain_mesh

    scene = load_scene(HILL)
    verts, faces = terrain_mesh(scene)
    normals = trimesh.Trimesh(verts, faces, process=False).vertex_normals
    rgb = terrain_colours(verts, normals)
    assert rgb.shape == (len(verts), 3) and rgb.dtype == np.uint8
    lit = normals @ SUN
    assert rgb[lit > np.quantile(lit, 0.9)].mean() > rgb[lit < np.quantile(lit, 0.1)].mean()
    assert len(faces) > 10000 and faces.max() < len(verts)
    np.testing.assert_allclose(verts[:, 2] + TERRAIN_DROP_M, scene.ground(verts[:, :2]), atol=1e-3)
    x0, y0, x1, y1 = scene.extent
    assert verts[:, 0].min() < x0 and verts[:, 0].max() > x1 and verts[:, 1].min() < y0
    for s in scene.structures:  # every building's base is at or below the drawn ground under it
        c = s.footprint.centroid
        assert s.base_m <= float(scene.ground(np.array([[c.x, c.y]]))[0]) + 1e-6


def test_studio_open_terrain_keeps_the_dem_beside_the_project(tmp_path, monkeypatch):
    """Open terrain: the scene stands on the upload, the DEM stays in the state folder (so the
    autosaved project reopens on it), and a bad upload replaces nothing."""
    from types import SimpleNamespace

    from app.studio.server import Studio
    from app.studio.state import Project

    monkeypatch.setenv("FLYBY_STATE_DIR", str(tmp_path / "state"))
    scene = GEN.synthetic(GEN.HILL_TOWN, GEN.SEED + 100)
    GEN.write_hill_dem(scene, tmp_path / "dem.tif")
    studio = SimpleNamespace(project=Project(scene))
    notes = []
    client = SimpleNamespace(add_notification=lambda *a, **k: notes.append(a))
    good = (tmp_path / "dem.tif").read_bytes()
    Studio.open_terrain(studio, client, "dem.tif", good)
    opened = studio.project.scene
    assert opened.terrain is not None and notes[-1][0] == "Terrain opened"
    kept = tmp_path / "state" / "terrain" / "dem.tif"
    assert kept.read_bytes() == good and Path(opened.terrain.source) == kept.resolve()
    save_scene(opened, tmp_path / "state" / "project.geojson")
    reopened = load_scene(tmp_path / "state" / "project.geojson").terrain  # what a restart reads
    assert Path(reopened.source) == kept.resolve()
    np.testing.assert_allclose(reopened.amsl, opened.terrain.amsl, atol=1e-6)
    assert reopened.datum_amsl_m == pytest.approx(opened.terrain.datum_amsl_m, abs=1e-3)
    with pytest.raises(SceneError, match="dem.tif.*not a readable elevation model"):
        Studio.open_terrain(studio, client, "dem.tif", b"garbage")
    with pytest.raises(SceneError, match="empty"):
        Studio.open_terrain(studio, client, "dem.tif", b"")
    assert kept.read_bytes() == good and list(kept.parent.iterdir()) == [kept]
    assert studio.project.scene is opened


def test_no_data_is_never_ground_at_zero(tmp_path):
    """A hole in the DEM: under a landmark it is an error naming it; elsewhere nothing flies over it."""
    import rasterio

    scene = GEN.synthetic(GEN.HILL_TOWN, GEN.SEED + 100)
    GEN.write_hill_dem(scene, tmp_path / "dem.tif")
    with rasterio.open(tmp_path / "dem.tif") as src:
        profile, heights, inv = src.profile, src.read(1), ~src.transform

    def holed(at_lonlat: tuple[float, float], name: str) -> Path:
        from pyproj import Transformer

        e, n = Transformer.from_crs("EPSG:4326", GEN.HILL_DEM_CRS, always_xy=True).transform(*at_lonlat)
        col, row = (int(v) for v in inv @ (e, n))
        data = heights.copy()
        data[row - 3:row + 4, col - 3:col + 4] = profile["nodata"]
        with rasterio.open(tmp_path / name, "w", **profile) as dst:
            dst.write(data, 1)
        return tmp_path / name

    from planner.geodesy import to_geographic

    castle = scene.landmark_footprint("Castle").centroid
    lon, lat = to_geographic(scene.origin, np.array([castle.x]), np.array([castle.y]))
    with pytest.raises(SceneError, match="no data under Castle"):
        load_terrain(holed((float(lon[0]), float(lat[0])), "castle_hole.tif"), scene)
    # a hole in open ground south of the hill: unflyable at any height, and so are legs over it
    lon, lat = to_geographic(scene.origin, np.array([0.0]), np.array([-400.0]))
    standing = load_terrain(holed((float(lon[0]), float(lat[0])), "open_hole.tif"), scene)
    safety = Safety.of(standing)
    over = np.array([[0.0, -400.0, z] for z in (30.0, 80.0, 200.0)])
    assert np.isnan(standing.ground(over[:, :2])).all()
    assert safety.out_of_altitude(over).all()
    a, b = np.array([[-100.0, -400.0, 60.0]]), np.array([[100.0, -400.0, 60.0]])
    assert not safety.out_of_altitude(np.vstack([a, b])).any() and safety.segment_out_of_altitude(a, b)[0]
    assert "no data" in safety.altitude_problem(over[0])
