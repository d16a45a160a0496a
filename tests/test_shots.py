"""Shot metrics against hand-computed cases: a 20 m box 100 m north of a level camera, seen
head-on, from behind, half out of the frame and hidden behind another box; and whole flights."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from planner import ShotMeter, compute_flight, measure_flight
from planner.field.camera import Camera
from planner.field.saliency import landmark_saliency
from planner.shots.frames import SURFACE_SAMPLES
from planner.shots.report import Bar, camera_rates, frame_samples, runs, shortfalls, shots_table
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
