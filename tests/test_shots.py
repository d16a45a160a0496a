"""Shot metrics against hand-computed cases: a 20 m box 100 m north of a level camera, seen
head-on, from behind, half out of the frame and hidden behind another box; and whole flights."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from planner import ShotMeter, compute_flight, measure_flight
from planner.field.camera import Camera, look_at
from planner.field.saliency import landmark_saliency
from planner.shots.frames import SURFACE_SAMPLES, scene_meter
from planner.shots.report import Bar, camera_rates, frame_samples, runs, shortfalls, shots_table
from planner.scene import Role, Structure
from planner.terrain import Terrain
from tests.planning_fixtures import block, constructed_scene, sample_scene

CAM = (0.0, -100.0, 20.0)  # 90 m from the box's south wall, level with its middle
TX = math.tan(math.radians(Camera().hfov) / 2)  # frame half-width at unit depth
TY = math.tan(math.radians(Camera().vfov) / 2)


def meter(*extra) -> ShotMeter:
    """A 20 x 20 x 40 m landmark box on the origin, with optional other structures."""
    return ShotMeter(constructed_scene([block(-10, -10, 10, 10, 40.0, "Box", landmark=True), *extra]))


def test_box_head_on() -> None:
    f = meter().frames("Box", np.array([CAM]), 0.0, 0.0)
    # The south wall (20 x 40 m at 90 m) hides the north wall's smaller image: a rectangle of
    # half-sizes 10/90 by 20/90 in the unit-depth image plane, all inside the frame.
    assert f.crop[0] == pytest.approx(0.0, abs=1e-9)
    assert f.coverage[0] == pytest.approx((2 * 10 / 90) * (2 * 20 / 90) / (4 * TX * TY), rel=1e-6)
    assert f.centred[0] and f.in_shot[0]
    assert f.occlusion[0] == pytest.approx(0.0)


def test_box_from_behind_heading_flipped() -> None:
    f = meter().frames("Box", np.array([CAM]), 180.0, 0.0)
    assert f.crop[0] == 1.0 and f.coverage[0] == 0.0
    assert not f.centred[0] and not f.in_shot[0]
    assert np.isnan(f.occlusion[0])  # no landmark surface in the frame at all


def test_slab_half_outside_the_frame() -> None:
    # A 0.2 m thin slab whose middle sits on the frame's left border: half its image is outside.
    x0 = 90.0 * TX
    m = ShotMeter(constructed_scene([block(-10, -10, 10, -9.8, 40.0, "Slab", landmark=True)]))
    f = m.frames("Slab", np.array([(x0, -100.0, 20.0)]), 0.0, 0.0)
    assert f.crop[0] == pytest.approx(0.5, abs=0.01)
    assert f.coverage[0] == pytest.approx(0.5 * (2 * 10 / 90) * (2 * 20 / 90) / (4 * TX * TY), rel=0.02)
    assert not f.centred[0]  # the centre is on the border, inside the 5 % margin
    # Half the facing wall's area is in the frame: still in shot (>= 25 %).
    assert f.in_shot[0]


def test_box_hidden_behind_another_box() -> None:
    wall = block(-40, -52, 40, -50, 60.0, "Wall")
    f = meter(wall).frames("Box", np.array([CAM]), 0.0, 0.0)
    assert f.crop[0] == pytest.approx(0.0, abs=1e-9)  # the silhouette does not care about occluders
    assert f.centred[0]
    assert f.occlusion[0] == pytest.approx(1.0)
    assert not f.in_shot[0]


def test_box_half_hidden() -> None:
    # A wall ending at x = 0.5 halfway to the box: the rays to the south wall's samples west of
    # x = 0.5 * 90 / 48 (where a ray crosses the wall's far face) are blocked, the others not.
    m = meter(block(-60, -52, 0.5, -50, 60.0, "Wall"))
    f = m.frames("Box", np.array([CAM]), 0.0, 0.0)
    s = landmark_saliency(m.scene, "Box", samples=SURFACE_SAMPLES)
    south = s.normals[:, 1] < -0.5  # the only walls facing the camera; the roof is above it
    expected = s.area_m2[south & (s.points[:, 0] < 0.5 * 90 / 48)].sum() / s.area_m2[south].sum()
    assert 0.3 < expected < 0.7
    assert f.occlusion[0] == pytest.approx(expected, abs=1e-9)
    assert f.in_shot[0]


def test_box_hidden_behind_a_ridge_of_the_terrain() -> None:
    y = np.arange(-200.0, 201.0, 10.0)
    ridge = np.where(np.abs(y + 50.0) <= 5.0, 60.0, 0.0)  # 60 m high, along x, halfway to the box
    terrain = Terrain(-200.0, -200.0, 10.0, np.repeat(ridge[:, None], len(y), axis=1))
    scene = dataclasses.replace(meter().scene, terrain=terrain)
    f = ShotMeter(scene).frames("Box", np.array([CAM]), 0.0, 0.0)
    assert f.occlusion[0] == pytest.approx(1.0) and not f.in_shot[0]
    # From 110 m the ray to a wall point at height z crosses the ridge's crest (y = -50, 50 of the
    # 90 m) at 110 - (110 - z) * 5/9, under the 60 m crest when z < 20: the wall's lower half.
    # Seen: the roof (400 m2) and the upper half of the south wall (400 of 800 m2).
    above = ShotMeter(scene).frames("Box", np.array([(0.0, -100.0, 110.0)]), 0.0, -40.0)
    assert above.occlusion[0] == pytest.approx(400 / 1200, abs=0.02) and above.in_shot[0]


def test_camera_near_a_wall_looking_down_past_it() -> None:
    # Above the box's south edge looking north and down: the box runs out of the bottom of the
    # frame (vertices behind the camera are clipped, not dropped), so the crop is large.
    f = meter().frames("Box", np.array([(0.0, -12.0, 60.0)]), 0.0, -40.0)
    assert f.crop[0] > 0.4
    assert f.in_shot[0]


def test_vectorised_over_poses_matches_one_by_one() -> None:
    m = meter(block(-60, -52, 0, -50, 30.0, "Wall"))
    rng = np.random.default_rng(3)
    pos = np.c_[rng.uniform(-150, 150, 12), rng.uniform(-150, -40, 12), rng.uniform(10, 100, 12)]
    heading, tilt = rng.uniform(-60, 60, 12), rng.uniform(-60, 0, 12)
    many = m.frames("Box", pos, heading, tilt)
    for i in range(12):
        one = m.frames("Box", pos[i:i + 1], heading[i:i + 1], tilt[i:i + 1])
        for name in ("crop", "coverage", "centred", "in_shot", "occlusion"):
            np.testing.assert_allclose(getattr(one, name), getattr(many, name)[i:i + 1], atol=1e-12)


def pair(*extra) -> ShotMeter:
    """A landmark of two 0.2 m thin slabs 90 m north of CAM, overlapping in the image: x in
    [-30, -10] up to 40 m and x in [-20, 20] up to 20 m; and a part lifted on top of the first."""
    part = dict(role=Role.LANDMARK, group="Pair")
    return ShotMeter(constructed_scene([
        Structure(box(-30, -10, -10, -9.8), 40.0, name="A", **part),
        Structure(box(-20, -10, 20, -9.8), 20.0, name="B", **part),
        Structure(box(-28, -10, -26, -9.8), 46.0, base_m=40.0, name="Spire", **part), *extra]))


def test_landmark_of_several_parts_is_their_united_silhouette() -> None:
    # Head-on: A is 20 x 40 m, B 40 x 20 m (the camera at 20 m sees B below the centre), their
    # overlap 10 x 20 m, the spire 2 x 6 m over A: (800 + 800 - 200 + 12) / 90^2 at unit depth.
    f = pair().frames("Pair", np.array([CAM]), 0.0, 0.0)
    assert f.crop[0] == pytest.approx(0.0, abs=1e-9)
    assert f.coverage[0] == pytest.approx(1412 / 90**2 / (4 * TX * TY), rel=0.01)
    # Moved east until the frame's left border runs through x = -15 at the slabs: west of it are
    # A's 15 x 40 m (B's 5 x 20 m there lie in front of A) and the spire, 612 of the 1412.
    moved = pair().frames("Pair", np.array([(90.0 * TX - 15.0, -100.0, 20.0)]), 0.0, 0.0)
    assert moved.crop[0] == pytest.approx(612 / 1412, abs=0.01)


def test_convex_prisms_of_several_structures() -> None:
    """Each structure's prism over its footprint's convex hull: its hull points at the base and at
    the top, every vertex on three edges (two along its ring, one vertical), edges within it."""
    from shapely import affinity

    from planner.shots.frames import _convex_prisms

    ell = affinity.rotate(box(0, 0, 40, 10).union(box(0, 0, 10, 30)), 25.0)
    parts = [Structure(box(-10, -10, 10, 10), 40.0), Structure(ell, 25.0, base_m=5.0),
             Structure(box(50, 0, 52, 3), 70.0, base_m=40.0)]
    verts, edges, owner = _convex_prisms(parts)
    assert (owner[edges[:, 0]] == owner[edges[:, 1]]).all()
    assert (np.bincount(edges.ravel(), minlength=len(verts)) == 3).all()
    for k, s in enumerate(parts):
        v = verts[owner == k]
        hull = shapely.convex_hull(s.footprint)
        assert len(v) == 2 * (len(hull.exterior.coords) - 1)
        assert set(v[:, 2]) == {s.base_m, s.height_m}
        bottom = shapely.Polygon(v[v[:, 2] == s.base_m, :2])
        assert bottom.area == pytest.approx(hull.area) and bottom.equals(hull)
        vertical = edges[(owner[edges[:, 0]] == k) & (verts[edges[:, 0], 2] != verts[edges[:, 1], 2])]
        np.testing.assert_array_equal(verts[vertical[:, 0], :2], verts[vertical[:, 1], :2])


def test_crop_without_coverage_is_the_crop() -> None:
    """The move check's variant (coverage=False) unites silhouettes only in frames they leave: its
    crop is the full metrics' crop in every frame (in front, behind, across the near plane), and
    every other metric is the same."""
    m = pair(block(-60, -52, 0, -50, 30.0, "Wall"))
    rng = np.random.default_rng(5)
    n = 80
    pos = np.c_[rng.uniform(-200, 200, n), rng.uniform(-250, 20, n), rng.uniform(1, 120, n)]
    heading, tilt = rng.uniform(-120, 120, n), rng.uniform(-90, 0, n)
    full, check = m.frames("Pair", pos, heading, tilt), m.frames("Pair", pos, heading, tilt, coverage=False)
    assert 0 < (full.crop < 1e-9).sum() < n and (full.crop == 1.0).any()  # inside, across, away
    np.testing.assert_allclose(check.crop, full.crop, atol=1e-12)
    assert np.isnan(check.coverage).all()
    for name in ("centred", "in_shot", "occlusion"):
        np.testing.assert_array_equal(getattr(check, name), getattr(full, name))


def test_rays_within_a_box_meet_only_its_structures_and_hit_the_same() -> None:
    """frames(within=box) casts against the structures meeting the box (a wall inside it, a tower
    far outside left out): the same metrics as the whole mesh for poses in the box, and poses
    outside it (rays leaving the box) fall back to the whole mesh."""
    m = meter(block(-60, -52, 0, -50, 30.0, "Wall"), block(400, 400, 420, 420, 90.0, "Far"),
              block(-300, -60, -280, 60, 90.0, "West"))
    box_xy = np.array([[-200.0, -200.0], [200.0, 200.0]])
    rng = np.random.default_rng(9)
    inside = np.c_[rng.uniform(-190, 190, 30), rng.uniform(-190, -20, 30), rng.uniform(5, 100, 30)]
    outside = np.c_[rng.uniform(-500, -320, 10), rng.uniform(-40, 40, 10), rng.uniform(5, 60, 10)]
    for pos in (inside, outside):
        heading, tilt = look_at(pos, np.zeros(3))
        whole, boxed = m.frames("Box", pos, heading, tilt), m.frames("Box", pos, heading, tilt, within=box_xy)
        for name in ("crop", "coverage", "centred", "in_shot", "occlusion"):
            np.testing.assert_array_equal(getattr(boxed, name), getattr(whole, name))
    assert (whole.occlusion > 0.5).any()  # from the west the West block hides the box
    mesh, owner = m._mesh_within(box_xy)
    names = {m.scene.structures[i].name for i in np.unique(owner)}
    assert names == {"Box", "Wall"}


def test_one_meter_per_scene_until_what_it_measures_changes() -> None:
    scene = meter().scene
    m = scene_meter(scene)
    assert scene_meter(dataclasses.replace(scene, name="renamed")) is m  # same structures, terrain, camera
    wider = dataclasses.replace(scene, settings=dataclasses.replace(
        scene.settings, camera=dataclasses.replace(scene.settings.camera, fov_diag_deg=100.0)))
    assert scene_meter(wider) is not m and scene_meter(wider).camera.hfov > m.camera.hfov
    hilly = dataclasses.replace(scene, terrain=Terrain(-200.0, -200.0, 10.0, np.zeros((41, 41))))
    assert scene_meter(hilly) is not m and scene_meter(hilly).scene.terrain is hilly.terrain


def orbit_flight(radius: float = 100.0, seconds: float = 60.0) -> dict:
    """A transition from the south, a full circle around the box looking at it, and away."""
    t = np.linspace(0, seconds, 601)
    a = 2 * np.pi * t / seconds
    circle = np.c_[radius * np.sin(a + np.pi), radius * np.cos(a + np.pi), np.full_like(t, 30.0)]
    lead = np.c_[np.zeros(100), np.linspace(-300, -radius, 100, endpoint=False), np.full(100, 30.0)]
    pos = np.vstack([lead, circle, lead[::-1]])
    heading = np.degrees(np.arctan2(-pos[:, 0], -pos[:, 1]))
    tilt = -np.degrees(np.arctan2(10.0, np.hypot(pos[:, 0], pos[:, 1])))
    segment = np.array(["transition"] * 100 + ["move:Box"] * 601 + ["transition"] * 100)
    tt = np.r_[np.linspace(-10, 0, 100, endpoint=False), t, seconds + np.linspace(0, 10, 100)]
    return dict(positions_m=pos, heading_deg=heading, tilt_deg=tilt, segment=segment, t_s=tt)


def test_flight_orbit_frames_the_box_and_flipped_heading_loses_it() -> None:
    m, flight = meter(), orbit_flight()
    shots = measure_flight(m.scene, **flight, meter=m)
    box, total = shots["Box"], shots["flight"]
    assert box["crop_median"] == pytest.approx(0.0, abs=1e-9)
    assert box["centred_fraction"] == 1.0 and box["in_shot_fraction"] == 1.0
    assert 0.02 < box["coverage_median"] < 0.2
    assert box["duration_s"] == pytest.approx(60.0)
    assert total["transition_in_shot_fraction"] == pytest.approx(1.0)  # flying at it, then away facing it
    assert total["heading_rate_max_deg_s"] == pytest.approx(6.0, rel=0.02)  # 360 deg in 60 s
    flipped = dict(flight, heading_deg=flight["heading_deg"] + 180.0)
    shots = measure_flight(m.scene, **flipped, meter=m)
    assert shots["Box"]["in_shot_fraction"] == 0.0 and shots["Box"]["centred_fraction"] == 0.0
    assert shots["flight"]["transition_in_shot_fraction"] == 0.0
    assert "| Box" in shots_table(shots)


def test_runs_and_frames_in_time() -> None:
    seg = np.array(["transition", "transition", "move:A", "move:A", "transition", "move:B"])
    assert [(r.landmark, r.start, r.stop) for r in runs(seg)] == [
        (None, 0, 2), ("A", 2, 4), (None, 4, 5), ("B", 5, 6)]
    t = np.array([0.0, 0.1, 0.2, 1.4, 1.6, 3.0])
    np.testing.assert_array_equal(frame_samples(t, fps=1.0), [0, 3, 4, 5])  # nearest to 0, 1, 2, 3 s


def test_camera_rates_are_time_weighted() -> None:
    t = np.r_[np.linspace(0, 9, 91), 9.2]  # 9 s at 10 deg/s, then 40 deg in 0.2 s (2 % of the time)
    heading = np.r_[np.linspace(170, 260, 91), 300.0]
    heading = (heading + 180) % 360 - 180  # wrapped through +-180: rates must unwrap
    rates = camera_rates(heading, np.zeros_like(t), t)
    assert rates["heading_rate_p95_deg_s"] == pytest.approx(10.0)
    assert rates["heading_rate_max_deg_s"] == pytest.approx(200.0)
    assert rates["tilt_rate_max_deg_s"] == 0.0


def test_shortfalls_name_every_miss_of_the_bar() -> None:
    m, flight = meter(), orbit_flight()
    shots = measure_flight(m.scene, **flight, meter=m)
    assert shortfalls(shots) == []  # a whole box in the frame, filmed all the way
    flipped = measure_flight(m.scene, **dict(flight, heading_deg=flight["heading_deg"] + 180.0), meter=m)
    misses = shortfalls(flipped)
    assert "Box: median crop 1.000 (wanted <= 0.25)" in misses
    assert any(s.startswith("Box: in shot 0.000") for s in misses)
    assert any(s.startswith("flight: landmark in shot during transitions 0.000") for s in misses)
    assert shortfalls(shots, Bar(coverage=(0.3, 0.6)))[0].startswith("Box: median coverage")


@pytest.mark.parametrize("name", ["single_tower", "sea_world"])
def test_planned_flight_heading_flipped_loses_every_landmark(plans, name) -> None:
    scene = sample_scene(name)
    traj = compute_flight(plans.result(name).trajectory, scene.settings).trajectory
    views = dict(positions_m=traj.positions_m, tilt_deg=traj.tilt_deg, segment=traj.segment, t_s=traj.t_s)
    meter = ShotMeter(scene, traj.positions_m)
    shots = measure_flight(scene, heading_deg=traj.heading_deg, meter=meter, **views)
    flipped = measure_flight(scene, heading_deg=traj.heading_deg + 180.0, meter=meter, **views)
    for lm in scene.landmarks:
        assert shots[lm.name]["in_shot_fraction"] >= 0.8, lm.name  # the moves film their landmark
        assert flipped[lm.name]["in_shot_fraction"] <= 0.05, lm.name
        assert flipped[lm.name]["crop_median"] == 1.0 and flipped[lm.name]["coverage_median"] == 0.0
    assert flipped["flight"]["transition_in_shot_fraction"] < 0.5 * shots["flight"]["transition_in_shot_fraction"]
