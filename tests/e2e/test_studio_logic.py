"""The studio's logic without a browser: picking, view rotations, the editing state, the planning
worker's stale-result rule, the drone-camera picture and autosave (fast; not marked e2e)."""

from __future__ import annotations

import dataclasses
import io
import json
import threading

import numpy as np
import pytest
import shapely
from shapely.geometry import box

from app.studio.autosave import Autosave, history_path, read_history
from app.studio.edit_panel import find
from app.studio.geometry import (
    Picker,
    body_wxyz,
    camera_wxyz,
    flat_mesh,
    pose_from_body,
    pose_from_camera,
    structure_mesh,
)
from app.studio.glb import SUN, lit_colours, unlit_glb
from app.studio.overlays import simplify_path
from app.studio.plan import PlanRunner
from app.studio.preview import slider_end
from app.studio.state import Change, Project
from app.studio.warm import FieldWarmer
from planner import DronePicture, Planner, RequestError, load_scene, save_scene
from planner.field.quality import field_key
from planner.scene import GeoOrigin, Pose, Role, Scene, Structure, Surface


@pytest.fixture
def scene() -> Scene:
    blocks = [(0, 0, 60), (100, 0, 30), (0, 100, 90)]
    return Scene(tuple(Structure(box(x, y, x + 30, y + 30), h, name=f"B{i}")
                       for i, (x, y, h) in enumerate(blocks)), GeoOrigin(47.0, 8.0), name="blocks")


def test_picker_finds_the_first_prism_on_the_ray(scene):
    pick = Picker(scene.structures, [0, 1, 2]).pick
    assert pick(np.array([15, -200, 30.0]), np.array([0, 1, 0.0])) == 0  # wall of B0
    assert pick(np.array([15, -200, 75.0]), np.array([0, 1, 0.0])) == 2  # over B0, into B2
    assert pick(np.array([115, 15, 300.0]), np.array([0, 0, -1.0])) == 1  # straight down on a roof
    assert pick(np.array([-50, -50, 10.0]), np.array([-1, 0, 0.0])) is None


@pytest.mark.parametrize("heading, tilt", [(0, 0), (90, -30), (-135, -80), (179, -5)])
def test_view_rotations_round_trip(heading, tilt):
    for back, wxyz in ((pose_from_body, body_wxyz), (pose_from_camera, camera_wxyz)):
        pose = back(np.zeros(3), wxyz(heading, tilt))
        assert pose.heading_deg == pytest.approx(heading) and pose.tilt_deg == pytest.approx(tilt)


def test_tilt_is_clamped_to_the_gimbal():
    assert pose_from_camera(np.zeros(3), camera_wxyz(40.0, 30.0)).tilt_deg == 0.0  # looking up
    assert pose_from_body(np.zeros(3), body_wxyz(40.0, -30.0)).heading_deg == pytest.approx(40.0)


def test_project_edits_and_revisions(scene):
    project = Project(scene)
    seen: list[Change] = []
    project.subscribe(lambda _s, _r, change: seen.append(change))
    assert project.scene.request.start is not None and project.scene.request.end is not None
    assert project.toggle_landmark(0) == "B0"
    project.toggle_landmark(2)
    project.set_order_fixed(True)
    project.move_in_order("B2", -1)
    assert project.scene.request.order == ("B2", "B0")
    key = project.add_keyview(Pose((15, -100, 40), 0.0, -10.0))
    assert key.landmark == "B0"  # the landmark it looks at
    project.remove_landmark("B0")
    assert project.scene.request.keyviews == () and project.scene.request.order == ("B2",)
    assert project.revision == len(seen) == 6
    assert seen[:2] == [Change.LANDMARKS, Change.LANDMARKS]


def test_key_view_needs_a_landmark(scene):
    with pytest.raises(RequestError):
        Project(scene).add_keyview(Pose((0, -100, 40)))


def test_plan_runner_drops_results_whose_inputs_changed(scene):
    revision = [1]
    release = threading.Event()
    done: list[int] = []
    finished = threading.Event()

    def plan(s, progress):
        release.wait(5)
        progress("stage", 0.5)
        return s.name

    def on_done(outcome):
        done.append(outcome.revision)
        finished.set()

    runner = PlanRunner(plan, is_current=lambda r: r == revision[0], on_progress=lambda *_: None,
                        on_done=on_done, on_error=lambda exc: None)
    runner.request(scene, 1)
    revision[0] = 2  # an edit while planning revision 1
    runner.request(scene, 2)
    release.set()
    assert finished.wait(5)
    runner.close()
    assert done == [2]


def _landmarked(scene: Scene, *indices: int) -> Scene:
    project = Project(scene)
    for i in indices:
        project.toggle_landmark(i)
    return project.scene


class _Fields:
    """A stand-in field computation that records what it was asked and can be held at a landmark."""

    def __init__(self, block: str | None = None):
        self.done: list[tuple[str, str]] = []  # (scene name, landmark)
        self.block, self.blocked, self.go = block, threading.Event(), threading.Event()

    def __call__(self, scene: Scene, name: str) -> None:
        if name == self.block:
            self.blocked.set()
            assert self.go.wait(5)
        self.done.append((scene.name, name))


def _settle(warmer: FieldWarmer) -> None:
    for _ in range(200):
        if warmer.idle():
            return
        threading.Event().wait(0.02)
    raise AssertionError("the warmer did not settle")


def test_warmer_computes_every_landmark_and_an_edit_supersedes_the_rest(scene, tmp_path, monkeypatch):
    monkeypatch.setenv("FLYBY_CACHE_DIR", str(tmp_path))
    first = _landmarked(dataclasses.replace(scene, name="first"), 0, 1, 2)
    names = [lm.name for lm in first.landmarks]
    fields = _Fields(block=names[0])
    warmer = FieldWarmer(Planner(), compute=fields)
    warmer.request(first)
    assert fields.blocked.wait(5)
    edited = _landmarked(dataclasses.replace(scene, name="edited"), 2)
    warmer.request(edited)  # an edit while the first landmark's field is computed
    fields.go.set()
    _settle(warmer)
    warmer.close()
    # the field in progress ends; the rest of the old scene is dropped; the edit's fields are done
    assert fields.done == [("first", names[0]), ("edited", edited.landmarks[0].name)]
    assert warmer.warmed == [field_key(edited, edited.landmarks[0].name)]


def test_warmer_waits_for_an_opening_tab_and_hands_over_to_a_plan(scene, tmp_path, monkeypatch):
    monkeypatch.setenv("FLYBY_CACHE_DIR", str(tmp_path))
    landmarked = _landmarked(scene, 0, 1)
    names = [lm.name for lm in landmarked.landmarks]
    fields = _Fields(block=names[0])
    warmer = FieldWarmer(Planner(), compute=fields)
    warmer.hold("tab")
    warmer.request(landmarked)
    threading.Event().wait(0.2)
    assert fields.done == [] and not fields.blocked.is_set()  # nothing while the tab opens
    warmer.release("tab")
    assert fields.blocked.wait(5)
    entered = threading.Event()

    def plan() -> None:
        with warmer.paused():
            entered.set()
            threading.Event().wait(0.3)  # no field is started while a plan runs

    planning = threading.Thread(target=plan)
    planning.start()
    assert not entered.wait(0.2), "the plan did not wait for the field in progress"
    fields.go.set()
    assert entered.wait(5)
    planning.join(5)
    _settle(warmer)
    warmer.close()
    assert fields.done == [(scene.name, names[0])]  # the plan computes the rest itself


def test_warmer_is_off_without_the_disk_cache(scene):
    fields = _Fields()
    warmer = FieldWarmer(Planner(disk_cache=False), compute=fields)
    warmer.request(_landmarked(scene, 0))
    assert not warmer.enabled and warmer.idle() and fields.done == []


def test_drone_camera_sees_a_landmark(scene):
    scene = scene.with_landmark(0, "B0")
    picture = DronePicture(scene, width=320).render(Pose((15, -150, 40), 0.0, -5.0))
    assert picture.shape == (180, 320, 3) and picture.std() > 10
    red = (picture[..., 0] > 120) & (picture[..., 1] < 80) & (picture[..., 2] < 80)
    assert red[:, 120:200].sum() > 100  # the red landmark in the middle of the frame


def test_autosave_writes_a_scene_that_reopens(scene, tmp_path):
    path = tmp_path / "state" / "project.geojson"
    errors: list[Exception] = []
    saver = Autosave(save_scene, path, delay_s=0.01, on_error=errors.append)
    edited = scene.with_landmark(1, "B1")
    saver.schedule(edited)
    saver.flush()
    assert not errors
    restored = load_scene(path)
    assert [s.role for s in restored.structures] == [Role.OBSTACLE, Role.LANDMARK, Role.OBSTACLE]


def test_undo_and_redo_walk_every_edit_back_and_forth(scene):
    project = Project(scene)
    states = [project.scene]
    project.toggle_landmark(0)
    states.append(project.scene)
    project.add_to_landmark(1, "B0")  # shift-click: one landmark of two structures
    states.append(project.scene)
    project.set_view("start", Pose((-50, -50, 60), 45.0, -20.0))
    states.append(project.scene)
    project.set_order_fixed(True)
    states.append(project.scene)
    assert project.scene.landmark("B0").members == (0, 1)
    for expected in reversed(states[:-1]):
        assert project.undo()
        assert project.scene == expected
    assert not project.undo() and project.can_undo_redo() == (False, True)
    for expected in states[1:]:
        assert project.redo()
        assert project.scene == expected
    assert not project.redo()
    project.undo()
    project.toggle_landmark(2)  # a new edit forgets what was undone
    assert project.can_undo_redo() == (True, False)


def test_undo_keeps_at_least_a_hundred_steps(scene):
    project = Project(scene)
    first = project.scene
    for k in range(150):
        project.set_view("end", Pose((200 + k, 200, 60), 0.0, -10.0))
    undone = 0
    while project.undo():
        undone += 1
    assert undone >= 100
    assert undone == 150 and project.scene == first


def test_no_op_edits_are_not_undo_steps(scene):
    project = Project(scene)
    project.set_order_fixed(False)  # already free
    assert project.can_undo_redo() == (False, False)


def test_undo_history_survives_a_restart(scene, tmp_path):
    project = Project(scene)
    project.toggle_landmark(2)
    project.add_keyview(Pose((15, 0, 40), 0.0, -10.0))
    project.undo()
    saved = tmp_path / "project.geojson"
    save_scene(project.scene, saved)
    doc = json.loads(json.dumps(project.history_json()))
    restarted = Project(load_scene(saved))
    assert restarted.restore_history(doc)
    assert restarted.redo() and restarted.scene.request.keyviews[0].landmark == "B2"
    assert restarted.undo() and restarted.undo()
    assert not any(s.role is Role.LANDMARK for s in restarted.scene.structures)
    other = Project(scene.with_landmark(0, "B0"))  # another project: its history is not this one
    assert not other.restore_history(doc)
    renamed = Project(dataclasses.replace(load_scene(saved), name="another scene"))  # same edits
    assert not renamed.restore_history(doc)


def test_autosave_keeps_the_undo_history_beside_the_project(scene, tmp_path):
    path = tmp_path / "state" / "project.geojson"
    project = Project(scene)
    project.toggle_landmark(1)
    saver = Autosave(save_scene, path, delay_s=0.01, on_error=pytest.fail)
    saver.schedule(project.scene, project.history_json())
    saver.flush()
    restarted = Project(load_scene(path))
    assert restarted.restore_history(read_history(path))
    assert restarted.undo() and restarted.scene.landmarks == ()
    history_path(path).write_text("{not json")
    assert read_history(path) is None  # a damaged history: the studio starts a fresh one


def test_context_areas_are_flat_sheets_on_the_ground():
    lake = Structure(box(0, 0, 80, 40).difference(box(30, 10, 50, 30)), 0.0, role=Role.IGNORED,
                     surface=Surface.WATER)
    verts, faces, normals = flat_mesh(lake)
    assert np.ptp(verts[:, 2]) == 0 and 0 < verts[0, 2] < 0.1  # flat, just above the ground
    assert (normals == [0.0, 0.0, 1.0]).all()  # lit as ground, facing the sky
    a, b, c = (verts[faces[:, k]] for k in range(3))
    up = np.cross(b - a, c - a)[:, 2]
    assert (up > 0).all()  # every triangle faces up
    assert np.isclose(up.sum() / 2, lake.footprint.area)  # the hole is kept


def test_buildings_are_walls_and_a_roof_facing_out():
    court = Structure(box(0, 0, 40, 30).difference(box(10, 10, 30, 20)), 25.0, base_m=5.0)
    verts, faces, normals = structure_mesh(court)
    a, b, c = (verts[faces[:, k]] for k in range(3))
    cross = np.cross(b - a, c - a)
    facing = cross / np.linalg.norm(cross, axis=1, keepdims=True)
    np.testing.assert_allclose(facing, normals[faces[:, 0]], atol=1e-6)  # drawn side = shaded side
    centre = (a + b + c) / 3
    roof = np.isclose(facing[:, 2], 1.0)
    assert np.allclose(centre[roof, 2], 25.0) and not (facing[:, 2] < -0.5).any()  # a roof, no floor
    assert np.isclose(np.linalg.norm(cross[roof], axis=1).sum() / 2, court.footprint.area)
    walls = ~roof
    # each wall faces away from the solid: a step along its normal leaves the footprint
    out = shapely.points(centre[walls, :2] + 0.5 * facing[walls, :2])
    assert not shapely.contains(court.footprint, out).any()
    assert np.isclose(np.linalg.norm(cross[walls], axis=1).sum() / 2, court.footprint.length * 20.0)


def test_unlit_glb_reads_back_with_its_colours():
    import trimesh

    verts, faces, normals = structure_mesh(Structure(box(0, 0, 10, 10), 12.0))
    colours = lit_colours((215, 45, 40), normals)
    glb = unlit_glb(verts, faces, colours)
    assert b'"KHR_materials_unlit"' in glb  # three.js draws it with a MeshBasicMaterial
    mesh = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False, skip_materials=True)
    np.testing.assert_allclose(mesh.vertices, verts, atol=1e-5)
    np.testing.assert_array_equal(mesh.faces, faces)
    np.testing.assert_array_equal(mesh.visual.vertex_colors[:, :3], colours)
    sunny = colours[np.argmax(normals @ SUN)].astype(int)
    shaded = colours[np.argmin(normals @ SUN)].astype(int)
    assert sunny[0] > shaded[0] and sunny[0] > 2 * sunny[1]  # the sun side is lighter, still red


def test_paths_are_drawn_through_few_of_their_own_points():
    t = np.linspace(0.0, 4 * np.pi, 4000)
    helix = np.column_stack([60 * np.cos(t), 60 * np.sin(t), 3 * t])
    climb = np.vstack([np.column_stack([np.zeros(50), np.zeros(50), np.linspace(0, 50, 50)]),
                       np.column_stack([np.linspace(0, 80, 80), np.zeros(80), np.full(80, 50.0)])])
    for path in (helix, climb):
        kept = simplify_path(path, 0.3)
        idx = [int(np.flatnonzero((path == k).all(axis=1))[0]) for k in kept]  # its own points, in order
        assert idx[0] == 0 and idx[-1] == len(path) - 1 and idx == sorted(idx)
        for i, j in zip(idx[:-1], idx[1:]):  # every dropped point is within the tolerance
            d, rel = path[j] - path[i], path[i:j + 1] - path[i]
            along = np.clip(rel @ d / (d @ d), 0.0, 1.0)
            assert np.linalg.norm(rel - along[:, None] * d, axis=1).max() <= 0.3 + 1e-9
    assert len(simplify_path(helix, 0.3)) < len(helix) / 20
    assert [0.0, 0.0, 50.0] in simplify_path(climb, 0.3).tolist()  # the corner of the climb stays


@pytest.mark.parametrize("duration, shown", [(487.975895, 488.0), (12.0, 12.0), (12.01, 12.1), (0.0, 0.1)])
def test_time_slider_ends_on_a_round_number(duration, shown):
    assert slider_end(duration) == shown


def test_a_restarted_studio_undoes_the_last_session_s_edits(tmp_path, monkeypatch):
    from app.studio.server import (
        DEFAULT_SCENE,
        SCENES_DIR,
        Studio,
        bundled_scenes,
        initial_scene,
    )

    assert DEFAULT_SCENE.exists() and "sea_world" in bundled_scenes()  # the Sample list is not empty
    monkeypatch.setenv("FLYBY_STATE_DIR", str(tmp_path / "state"))
    monkeypatch.setenv("FLYBY_CACHE_DIR", str(tmp_path / "cache"))
    studio = Studio(initial_scene(str(SCENES_DIR / "single_tower.geojson")), port=0)
    i = next(k for k, s in enumerate(studio.project.scene.structures) if s.role is Role.OBSTACLE)
    studio.project.toggle_landmark(i)
    studio.stop()  # saves the project and its history
    again = Studio(initial_scene(None), port=0)  # the autosaved project
    try:
        assert again.project.scene.structures[i].role is Role.LANDMARK
        assert again.edit_panel.undo.disabled is False
        assert again.project.undo() and again.project.scene.structures[i].role is Role.OBSTACLE
    finally:
        again.stop()


def test_find_groups_a_name_by_site_and_ignores_accents():
    parts = [(box(0, 0, 20, 20), 45.0, "Le Millefiori"), (box(20, 0, 40, 20), 30.0, "Le Millefiori"),
             (box(100, 0, 120, 20), 20.0, "Résidence Héliotrope"),
             (box(300, 0, 310, 10), 8.0, "Shop"), (box(900, 0, 910, 10), 9.0, "Shop")]
    scene = Scene(tuple(Structure(f, h, name=n) for f, h, n in parts), GeoOrigin(47.0, 8.0))
    assert [(m.members, m.caption) for m in find(scene, "MILLEFIORI")] == [((0, 1), "Le Millefiori · 45 m · 2 parts")]
    assert [m.members for m in find(scene, "heliotrope")] == [(2,)]
    shops = find(scene, "shop")
    assert sorted(m.members for m in shops) == [(3,), (4,)] and all("site" in m.caption for m in shops)
    assert find(scene, "  ") == [] and find(scene, "zzz") == []


def test_shot_size_is_a_scene_setting_that_replans_and_is_saved(scene, tmp_path):
    project = Project(scene)
    seen: list[Change] = []
    project.subscribe(lambda _s, _r, change: seen.append(change))
    project.set_shot("close")
    assert project.scene.settings.shot == "close" and len(seen) == 1  # the planning worker listens
    path = tmp_path / "close.geojson"
    save_scene(project.scene, path)
    assert load_scene(path).settings.shot == "close"
