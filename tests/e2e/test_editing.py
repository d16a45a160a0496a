"""Editing comforts in a real headless Chromium: find a building by name, hover names, shift-click
grouping, and undo / redo by buttons and keyboard. One studio and one page for the whole module."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from app.studio.history import EditState
from app.studio.scene import overview_camera
from planner import Role, load_scene, save_scene
from tests.e2e.conftest import SCENES
from tests.e2e.harness import TIMINGS, Session, has_node, label_text, wait_for

pytestmark = pytest.mark.e2e
FOUND = "Le Millefiori"  # the names given to two Sea World obstacles
NEIGHBOUR = "Résidence Héliotrope"


def obstacles_by_height(scene) -> list[int]:
    return sorted((i for i, s in enumerate(scene.structures) if s.role is Role.OBSTACLE),
                  key=lambda i: -scene.structures[i].height_m)


@pytest.fixture(scope="module")
def session(start_module_studio, browser, tmp_path_factory):
    """Sea World with its two tallest obstacles named (the sample names only its landmarks)."""
    scene = load_scene(SCENES / "sea_world.geojson")
    first, second = obstacles_by_height(scene)[:2]
    items = list(scene.structures)
    items[first] = dataclasses.replace(items[first], name=FOUND)
    items[second] = dataclasses.replace(items[second], name=NEIGHBOUR)
    path = tmp_path_factory.mktemp("scenes") / "named.geojson"
    save_scene(scene.with_structures(tuple(items)), path)
    s = Session(start_module_studio(path), browser)
    yield s
    s.close()


def members(s: Session, name: str) -> tuple[int, ...]:
    lms = {lm.name: lm.members for lm in s.studio.project.scene.landmarks}
    return lms.get(name, ())


def index_of(s: Session, name: str) -> int:
    return next(i for i, st in enumerate(s.studio.project.scene.structures) if st.name == name)


def wall_point(s: Session, index: int) -> np.ndarray:
    st = s.studio.project.scene.structures[index]
    c = st.footprint.centroid
    return np.array([c.x, c.y, st.height_m * 0.6])


def test_search_finds_a_building_flies_to_it_and_makes_it_a_landmark(session):
    s = session
    i = index_of(s, FOUND)
    s.aim(*overview_camera(s.studio.project.scene))  # from afar: flying to it is a real move
    stamp = s.client.camera.update_timestamp
    t0 = time.perf_counter()
    s.text_input("Find building").fill("millefiori")  # lower case, no article
    wait_for(lambda: s.client.camera.update_timestamp > stamp and
             np.linalg.norm(s.client.camera.look_at[:2] - wall_point(s, i)[:2]) < 5.0, 30,
             "the camera to fly to the found building")
    TIMINGS["Find building typed -> camera at the match"] = time.perf_counter() - t0
    caption = f"{FOUND} · {s.studio.project.scene.structures[i].height_m:.0f} m"
    wait_for(lambda: label_text(s.page, "/found") == f"🔎 {caption}", 15, "the label on the found building")
    s.text_input("Find building").fill("heliotrope")  # accents ignored
    j = index_of(s, NEIGHBOUR)
    wait_for(lambda: np.linalg.norm(s.client.camera.look_at[:2] - wall_point(s, j)[:2]) < 5.0, 30,
             "the camera to fly to the second building")
    s.text_input("Find building").fill("millefiori")
    wait_for(lambda: np.linalg.norm(s.client.camera.look_at[:2] - wall_point(s, i)[:2]) < 5.0, 30,
             "the camera to fly back")
    s.button("Make it a landmark").click()
    wait_for(lambda: members(s, FOUND) == (i,), 15, "the found building to become a landmark")
    s.wait_text(f"• {FOUND}")


def test_water_is_drawn_on_the_ground(session):
    assert has_node(session.page, "/context/water")  # Sea World's sea, flat (see test_studio_logic)


def test_hover_shows_the_name_and_height(session):
    s = session
    i = index_of(s, FOUND)
    st = s.studio.project.scene.structures[i]
    c = st.footprint.centroid
    s.aim((c.x, c.y - 300.0, 250.0), (c.x, c.y, st.height_m / 2))
    x, y = s.pixel(wall_point(s, i))
    text = f"{FOUND} · {st.height_m:.0f} m"
    for attempt in range(3):  # under heavy load a pointer move can be lost, like a click
        s.page.mouse.move(x - 30 - attempt, y)
        s.page.mouse.move(x, y + attempt, steps=5)
        t0 = time.perf_counter()
        try:
            wait_for(lambda: label_text(s.page, "/hover") == text, 8, "the hover label")
            TIMINGS["pointer rests on a building -> hover label"] = time.perf_counter() - t0
            break
        except AssertionError:
            if attempt == 2:
                raise
    s.text_input("Find building").hover()  # off the 3D view: the label goes
    wait_for(lambda: label_text(s.page, "/hover") is None, 15, "the hover label to go")


def test_shift_click_adds_a_building_to_the_selected_landmark(session):
    s = session
    if not members(s, FOUND):  # run on its own
        s.studio.project.make_landmark([index_of(s, FOUND)], FOUND)
        s.studio.edit_panel.select(FOUND)
    wait_for(lambda: s.studio.edit_panel.selected() == FOUND, 15, "the landmark to be selected")
    j = index_of(s, NEIGHBOUR)
    st = s.studio.project.scene.structures[j]
    c = st.footprint.centroid
    s.aim((c.x, c.y - 300.0, 250.0), (c.x, c.y, st.height_m / 2))
    s.page.keyboard.down("Shift")
    try:
        s.click_until(wall_point(s, j), lambda: j in members(s, FOUND),
                      "the shift-clicked building to join the landmark")
    finally:
        s.page.keyboard.up("Shift")
    assert len(members(s, FOUND)) == 2 and s.studio.project.scene.structures[j].group == FOUND
    assert NEIGHBOUR not in {lm.name for lm in s.studio.project.scene.landmarks}


def test_undo_and_redo_by_buttons_and_keys(session):
    s = session
    project = s.studio.project
    if project.can_undo_redo() == (False, False):  # run on its own: make two edits
        project.make_landmark([index_of(s, FOUND)], FOUND)
        project.add_to_landmark(index_of(s, NEIGHBOUR), FOUND)
    after = EditState.of(project.scene)
    project_before = project.revision
    s.button("Undo").click()
    wait_for(lambda: project.revision > project_before, 15, "the Undo button")
    one_back = EditState.of(project.scene)
    assert one_back != after
    s.page.evaluate("() => document.activeElement && document.activeElement.blur()")  # not in a text box
    rev = project.revision
    s.page.keyboard.press("Control+z")
    wait_for(lambda: project.revision > rev, 15, "Ctrl+Z")
    two_back = EditState.of(project.scene)
    assert two_back not in (one_back, after)
    rev = project.revision
    s.page.keyboard.press("Control+Shift+z")
    wait_for(lambda: project.revision > rev, 15, "Ctrl+Shift+Z")
    assert EditState.of(project.scene) == one_back
    s.button("Redo").click()
    wait_for(lambda: EditState.of(project.scene) == after, 15, "the Redo button")
    wait_for(lambda: s.button("Redo").is_disabled(), 15, "Redo to be disabled with nothing to redo")
    box = s.text_input("Find building")
    box.fill("tower")
    rev = project.revision
    box.press("Control+z")  # in a text box Ctrl+Z undoes the typing, not an edit
    wait_for(lambda: box.input_value() != "tower", 15, "the typing to be undone")
    assert project.revision == rev and EditState.of(project.scene) == after
