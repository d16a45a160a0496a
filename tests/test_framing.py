"""Framing (issue 10, item 2): the field prefers views that show the landmark whole and composed,
and the planned flights over every sample scene and the real OpenStreetMap files meet the shot
targets by default, measured frame by frame by planner.shots on the timed flight."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner import RequestError, SceneError, fly, measure_flight, shortfalls
from planner.field import quality
from planner.field.camera import look_at
from planner.io import geojson, load_scene
from planner.io.names import mark_landmarks
from planner.pipeline import Planner, with_default_views
from planner.scene import SHOTS
from tests.planning_fixtures import block, constructed_scene, sample_scene, scene_params
from tests.scene_files import building, scene_doc, write_json
from tests.shared import REAL, needs

TOWER = block(-15, -15, 15, 15, 60.0, "Tower", landmark=True)

REAL_LANDMARKS = {"london_city_thames__london.osm.pbf": ("St Paul's Cathedral", "One London Wall", "Cromwell Tower"),
                  "nyc_west_village__nyc.osm.pbf": ("Superior Ink", "St. Veronica's Church")}


def with_shot(scene, shot: str):
    return dataclasses.replace(scene, settings=dataclasses.replace(scene.settings, shot=shot))


def tower_renderer(shot: str = "medium"):
    scene = with_shot(constructed_scene([TOWER]), shot)
    field = quality.compute_field(scene, "Tower", cache=False)
    return field, quality.make_renderer(quality._Setup.of(scene, "Tower", field.voxel_m))


# ---- the field ---------------------------------------------------------------------------------


def test_a_view_that_cuts_the_landmark_scores_below_one_that_frames_it_whole():
    """From 40 m the 60 m tower overflows the frame: a bigger picture, but a worse view than from
    where it spans about the target share of the frame (eq. 1 alone preferred the close one)."""
    field, renderer = tower_renderer()
    near, far = np.array([[0.0, -40.0, 30.0], [0.0, -140.0, 30.0]])
    heading, tilt = look_at(np.stack([near, far]), field.centroid_m)
    terms = renderer.terms(np.stack([near, far]), heading, tilt)
    framed, fill = terms.framed, terms.fill
    assert framed[0] > framed[1]  # the close view's plain eq. 1 sum is the larger
    assert fill[0] > 1.0 > fill[1]  # it overflows the frame; the far one fits
    q_near, q_far = renderer.raw_quality(np.stack([near, far]), heading, tilt)
    assert q_far > 2.0 * q_near


@pytest.mark.parametrize("shot", SHOTS)
def test_best_views_fill_about_the_target_share_of_the_frame(shot):
    field, renderer = tower_renderer(shot)
    pts = field.points()
    best = pts[field.values() >= np.quantile(field.values(), 0.98)]
    fill = renderer.terms(best, *field.default_views(best)).fill
    target = quality.SHOT_FILL[shot]
    assert 0.75 * target <= np.median(fill) <= 1.25 * target, (shot, np.median(fill))


def test_wider_shots_put_the_best_views_farther_away():
    distance = {}
    for shot in SHOTS:
        field, _ = tower_renderer(shot)
        best = field.points()[field.values() >= np.quantile(field.values(), 0.98)]
        distance[shot] = float(np.median(np.linalg.norm(best - field.centroid_m, axis=1)))
    assert distance["wide"] > 1.3 * distance["medium"] > 1.3 * 1.3 * distance["close"], distance


def test_shot_setting_is_read_written_and_checked(tmp_path):
    tower = building(0, 0, 30, name="T", height=40, **{"flyby:role": "landmark"})
    assert load_scene(write_json(tmp_path / "default.geojson", scene_doc([tower]))).settings.shot == "medium"
    scene = load_scene(write_json(tmp_path / "wide.geojson", scene_doc([tower], shot="wide")))
    assert scene.settings.shot == "wide"
    assert geojson.write(scene)["flyby"]["shot"] == "wide"
    with pytest.raises(SceneError, match='shot "extreme close-up" is not a shot size: use one of wide, medium, close'):
        load_scene(write_json(tmp_path / "bad.geojson", scene_doc([tower], shot="extreme close-up")))
    with pytest.raises(RequestError, match='unknown shot size "huge"'):
        quality.target_fill("huge")


# ---- whole flights -----------------------------------------------------------------------------


def _measure(scene, result) -> dict:
    path = fly(scene, result.trajectory).trajectory
    return measure_flight(scene, path.positions_m, path.heading_deg, path.tilt_deg, path.segment, path.t_s)


@pytest.mark.parametrize("name", scene_params())
def test_sample_scene_flights_frame_every_landmark(plans, name):
    result = plans.result(name)
    shots = _measure(sample_scene(name), result)
    assert not shortfalls(shots), shortfalls(shots)  # issue 10's bar for a medium shot


@pytest.mark.slow
@needs(REAL)
@pytest.mark.parametrize("file", sorted(REAL_LANDMARKS))
def test_real_osm_flights_frame_every_landmark(file):
    scene, _ = mark_landmarks(load_scene(REAL / file), REAL_LANDMARKS[file], "--landmarks")
    scene = with_default_views(scene)
    result = Planner().plan(scene)
    shots = _measure(scene, result)
    assert not shortfalls(shots), shortfalls(shots)  # issue 10's bar for a medium shot


def test_close_shots_fill_more_of_the_frame_than_wide_ones(plans):
    """single_tower planned wide and close: the shot setting moves the coverage band."""
    base = sample_scene("single_tower")
    coverage = {}
    for shot in ("wide", "close"):
        scene = with_shot(base, shot)
        result = plans.planner("single_tower").plan(scene)
        coverage[shot] = _measure(scene, result)["Harbour Tower"]["coverage_median"]
    assert coverage["close"] > 2.0 * coverage["wide"], coverage
