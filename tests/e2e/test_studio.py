"""The studio in a real headless Chromium: render, click, plan, play, drag, download, upload, restore."""

from __future__ import annotations

import csv
import io
import json
import time
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import viser.transforms as tf
from lxml import etree
from pymavlink import mavwp

from app.studio.geometry import body_wxyz
from planner import Role, load_scene, save_scene
from tests.e2e.conftest import SCENES
from tests.e2e.harness import TIMINGS, Session, has_node, wait_for

pytestmark = pytest.mark.e2e
SEA_WORLD = SCENES / "sea_world.geojson"
PLAN_TIMEOUT_S = 240.0


def tallest_obstacle(scene) -> int:
    return max((i for i, s in enumerate(scene.structures) if s.role is Role.OBSTACLE),
               key=lambda i: scene.structures[i].height_m)


def click_building(s: Session, index: int) -> None:
    """Look at structure ``index`` from the south and click its wall."""
    st = s.studio.project.scene.structures[index]
    c = st.footprint.centroid
    s.aim((c.x, c.y - 300.0, 250.0), (c.x, c.y, st.height_m / 2))
    s.click_world((c.x, c.y, st.height_m * 0.6))


def poses(scene) -> list[list[float]]:
    req = scene.request
    views = [req.start, req.end] + [k.pose for k in req.keyviews]
    return [[*v.position, v.heading_deg, v.tilt_deg] for v in views]


def plan_and_wait(s: Session) -> float:
    """Click "Plan flight"; seconds until the summary line shows."""
    before = s.studio.planned
    t0 = time.perf_counter()
    s.button("Plan flight").click()
    wait_for(lambda: s.studio.planned is not before, PLAN_TIMEOUT_S, "the plan")
    s.wait_text("Flight:")
    return time.perf_counter() - t0


class TestSeaWorld:
    """One Sea World studio driven through a whole session, in order: render, click, plan, play,
    drag, download, save, a broken upload, and a restart (one page open per step is too slow
    under software WebGL)."""

    @pytest.fixture(scope="class")
    @classmethod
    def session(cls, start_module_studio, browser):
        s = Session(start_module_studio(SEA_WORLD), browser)
        TIMINGS["open page -> scene visible, Sea World"] = s.scene_visible_s
        yield s
        s.close()

    def test_page_renders_the_scene(self, session):
        for node in ("/ground", "/buildings/chunk_0", "/buildings/landmarks", "/views/start", "/views/end"):
            assert has_node(session.page, node), node
        assert "WebGL unavailable" not in session.body_text()
        png = session.page.screenshot(timeout=120_000)
        shot = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        view = shot[150:650, 350:900]
        assert view.std() > 10, "the 3D view is blank"
        red = (view[..., 2] > 150) & (view[..., 1] < 90) & (view[..., 0] < 90)
        assert red.sum() > 50, "no red landmark pixels in the view"

    def test_clicking_a_building_toggles_a_landmark_in_every_tab(self, session, browser):
        studio = session.studio
        other = Session(studio, browser, timeout_s=120)
        i = tallest_obstacle(studio.project.scene)
        click_building(session, i)
        wait_for(lambda: studio.project.scene.structures[i].role is Role.LANDMARK, 15, "the landmark")
        name = studio.project.scene.structures[i].group
        other.wait_text(f"• {name}")  # the second tab sees the same project ...
        assert other.client.camera.position.tolist() != session.client.camera.position.tolist()  # ... its own camera
        other.close()
        click_building(session, i)
        wait_for(lambda: studio.project.scene.structures[i].role is Role.OBSTACLE, 15, "the obstacle again")

    def test_plan_flight_shows_the_summary(self, session):
        # fields warmed in the background since the studio opened (app.studio.warm)
        TIMINGS["Plan flight -> summary, Sea World (fields warmed)"] = plan_and_wait(session)
        text = session.body_text()
        assert "Flight:" in text and " m, " in text and "Clearance" in text
        wait_for(lambda: has_node(session.page, "/plan/trajectory"), 30, "the path, drawn after the summary")
        TIMINGS["Plan flight -> summary, Sea World (cached)"] = plan_and_wait(session)

    def test_play_moves_the_drone(self, session):
        wait_for(lambda: session.node_position("/preview/drone"), 30, "the drone frustum")
        before = session.node_position("/preview/drone")
        session.button("Play").click()
        wait_for(lambda: np.linalg.norm(np.subtract(session.node_position("/preview/drone"), before)) > 2.0,
                 30, "the drone to move")
        session.button("Pause").click()
        session.button("Play").wait_for(timeout=30_000)

    def test_gizmo_drag_changes_the_plan(self, session):
        studio = session.studio
        if studio.planned is None:  # run on its own
            plan_and_wait(session)
        start = studio.project.scene.request.start
        scale = studio.views.scale
        up = tf.SO3(body_wxyz(start.heading_deg, start.tilt_deg)).as_matrix()[:, 2]
        body = tf.SO3(body_wxyz(start.heading_deg, 0.0)).as_matrix()
        side = body[:, 0] + body[:, 1] + 0.3 * body[:, 2]  # oblique: no rotation ring seen edge-on
        grab = start.xyz + 0.3 * scale * up  # on the up arrow, below where the rings cross it
        session.aim(grab + 8 * scale * side / np.linalg.norm(side), grab)
        before = studio.planned
        moved_up = lambda: studio.project.scene.request.start.position[2] > start.position[2] + 20  # noqa: E731
        for attempt in range(3):  # a heavily loaded page can miss the press on the gizmo
            session.drag_world(grab, grab + 40.0 * up)
            t0 = time.perf_counter()
            try:
                wait_for(moved_up, 10 if attempt < 2 else 30, "the start view to move up")
                break
            except AssertionError:
                if attempt == 2:
                    raise
        moved = studio.project.scene.request.start
        wait_for(lambda: studio.planned is not before, PLAN_TIMEOUT_S, "the new plan")
        TIMINGS["gizmo release -> updated path"] = time.perf_counter() - t0
        first = studio.planned.flight.trajectory.positions_m[0]
        assert np.linalg.norm(first - moved.xyz) < 1.0

    @pytest.mark.parametrize("fmt", ["waypoints", "plan", "kmz", "litchi", "kml"])
    def test_download_mission(self, session, fmt, tmp_path):
        session.studio.panels.format.value = fmt
        time.sleep(0.3)
        with session.page.expect_download(timeout=60_000) as info:
            session.button("Download mission").click()
        path = tmp_path / info.value.suggested_filename
        info.value.save_as(path)
        READERS[fmt](path)

    def test_save_scene_round_trip(self, session, tmp_path):
        with session.page.expect_download(timeout=60_000) as info:
            session.button("Save scene").click()
        path = tmp_path / info.value.suggested_filename
        info.value.save_as(path)
        saved, current = load_scene(path), session.studio.project.scene
        assert [s.role for s in saved.structures] == [s.role for s in current.structures]
        assert saved.request.order == current.request.order
        assert [k.landmark for k in saved.request.keyviews] == [k.landmark for k in current.request.keyviews]
        for a, b in zip(poses(saved), poses(current), strict=True):  # GeoJSON keeps 0.1 mm
            assert np.allclose(a, b, atol=1e-3)
        again = tmp_path / "again.geojson"
        save_scene(saved, again)
        assert again.read_bytes() == path.read_bytes(), "a saved scene reopens unchanged"

    def test_key_view_is_added_at_the_camera_and_deleted(self, session):
        studio = session.studio
        scene = studio.project.scene
        name = scene.landmarks[0].name
        c = scene.landmark_footprint(name).centroid
        h = scene.landmark_height(name)
        session.aim((c.x, c.y - 220.0, h + 40.0), (c.x, c.y, h / 2))
        before = studio.planned
        session.button("Add key view").click()
        wait_for(lambda: studio.project.scene.request.keyviews, 15, "the key view")
        key = studio.project.scene.request.keyviews[0]
        assert key.landmark == name and -90.0 <= key.pose.tilt_deg <= 0.0
        wait_for(lambda: has_node(session.page, "/views/key_0"), 15, "the pink frustum")
        wait_for(lambda: studio.planned is not before or "Cannot do that" in session.body_text(),
                 PLAN_TIMEOUT_S, "a replan (or a message why not)")
        session.button("Delete key view").click()
        wait_for(lambda: not studio.project.scene.request.keyviews, 15, "the key view to go")
        wait_for(lambda: not has_node(session.page, "/views/key_0"), 15, "the frustum to go")

    def test_broken_upload_shows_an_error_and_the_studio_goes_on(self, session, tmp_path):
        studio = session.studio
        broken = tmp_path / "broken.geojson"
        broken.write_text('{"type": "FeatureCollection", "features": [')
        session.upload_input("Open scene").set_input_files(str(broken))
        session.wait_text("broken.geojson: not valid JSON")
        assert studio.project.scene.name.startswith("Sea World")
        good = SCENES / "single_tower.geojson"
        session.upload_input("Open scene").set_input_files(str(good))
        wait_for(lambda: studio.project.scene.name == load_scene(good).name, 30, "the good upload to open")
        session.wait_text("Scene opened")

    def test_restart_restores_the_project(self, session, start_module_studio, browser):
        studio = session.studio
        i = tallest_obstacle(studio.project.scene)
        click_building(session, i)
        wait_for(lambda: studio.project.scene.structures[i].role is Role.LANDMARK, 15, "the landmark")
        name = studio.project.scene.structures[i].group
        studio.stop()
        restarted = start_module_studio()  # no scene given: the autosaved project
        assert restarted.project.scene.structures[i].role is Role.LANDMARK
        again = Session(restarted, browser, timeout_s=120)
        again.wait_text(f"• {name}")
        again.close()  # an open page keeps software WebGL busy through the tests after it


def test_restarted_studio_plans_from_disk_and_stays_responsive(start_studio, browser, tmp_path, monkeypatch):
    """A cold plan leaves fields, moves and transitions on disk; while it runs the camera still
    answers; a restarted studio on the same scene plans the same flight from disk alone."""
    from planner import pipeline

    monkeypatch.setenv("FLYBY_CACHE_DIR", str(tmp_path / "cache"))  # nothing planned yet
    first = Session(start_studio(SEA_WORLD), browser)
    before = first.studio.planned
    t0 = time.perf_counter()
    first.button("Plan flight").click()
    wait_for(lambda: first.studio.panels.progress.visible or first.studio.planned is not before, 30,
             "planning to start")
    cam = first.client.camera
    t1 = time.perf_counter()
    first.aim(cam.position + np.array([30.0, 0.0, 10.0]), cam.look_at, settle_s=0.0)
    if first.studio.planned is before:  # the camera answered while the plan was running
        TIMINGS["camera move while planning (round trip)"] = time.perf_counter() - t1
    wait_for(lambda: first.studio.planned is not before, PLAN_TIMEOUT_S, "the plan")
    first.wait_text("Flight:")
    # clicked as the panels come up, when the field warmer has barely begun
    TIMINGS["Plan flight -> summary, Sea World (no cache)"] = time.perf_counter() - t0
    planned = first.studio.planned.result
    first.close()
    first.studio.stop()

    computed = []
    real_moves, real_table = pipeline.plan_moves, pipeline.transition_table
    monkeypatch.setattr(pipeline, "plan_moves", lambda *a: computed.append("moves") or real_moves(*a))
    monkeypatch.setattr(pipeline, "transition_table", lambda *a: computed.append("routes") or real_table(*a))
    again = Session(start_studio(SEA_WORLD), browser)  # a new Planner: its memory is empty
    TIMINGS["restart -> Plan flight -> summary, Sea World"] = plan_and_wait(again)
    again.close()
    assert computed == [], "the restarted studio recomputed moves or transitions"
    replanned = again.studio.planned.result
    assert replanned.landmarks == planned.landmarks
    assert np.array_equal(replanned.trajectory.positions_m, planned.trajectory.positions_m)


def test_london_opens_batched(start_studio, browser):
    studio = start_studio(SCENES / "london.geojson")
    s = Session(studio, browser, timeout_s=180)
    TIMINGS["open page -> scene visible, London"] = s.scene_visible_s
    n = len(studio.project.scene.structures)
    chunks = [name for name in studio.scene_view.nodes if name.startswith("/buildings/")]
    assert n > 2000 and len(chunks) < n / 100, "buildings are not batched"


def read_waypoints(path: Path) -> None:
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(path)) > 5


def read_plan(path: Path) -> None:
    doc = json.loads(path.read_text())
    assert doc["fileType"] == "Plan" and len(doc["mission"]["items"]) > 5


def read_kmz(path: Path) -> None:
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        wpml = next(n for n in names if n.endswith("waylines.wpml"))
        root = etree.fromstring(z.read(wpml))
    assert len(root.findall(".//{http://www.opengis.net/kml/2.2}Placemark")) > 5


def read_litchi(path: Path) -> None:
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    assert len(rows) > 5 and {"latitude", "longitude"} <= set(rows[0])


def read_kml(path: Path) -> None:
    root = etree.fromstring(path.read_bytes())
    assert root.tag.endswith("kml")


READERS = {"waypoints": read_waypoints, "plan": read_plan, "kmz": read_kmz, "litchi": read_litchi,
           "kml": read_kml}
