"""Open terrain in a real headless Chromium (issue 12): the hill town opened flat, then stood on
its elevation model from the Scene panel; the browser then holds the shaded terrain mesh, the
buildings standing on it, and a planned path that stays above it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from app.studio.scene import TERRAIN_DROP_M
from planner import load_scene, save_scene
from tests.e2e.conftest import SCENES
from tests.e2e.harness import Session, wait_for
from tests.e2e.test_studio import PLAN_TIMEOUT_S

pytestmark = pytest.mark.e2e
HILL = SCENES / "hill_town.geojson"
DEM = SCENES / "hill_town_dem.tif"


def test_open_terrain_draws_the_ground_the_buildings_stand_on_and_the_path_clears(
        start_studio, browser, tmp_path):
    flat = tmp_path / "hill_town_flat.geojson"
    save_scene(load_scene(HILL).with_terrain(None), flat)
    studio = start_studio(flat)
    assert studio.project.scene.terrain is None
    s = Session(studio, browser)
    try:
        plate = s.node_points("/ground")["mesh"]
        assert np.ptp(plate[:, 2]) < 1e-3  # flat ground: one plate

        s.upload_input("Open terrain").set_input_files(str(DEM))
        s.wait_text("Terrain opened")
        scene = wait_for(lambda: studio.project.scene if studio.project.scene.terrain is not None else None,
                         30, "the scene to stand on the terrain")
        ground = wait_for(lambda: (p := s.node_points("/ground")) is not None and len(p["mesh"]) > 1000 and p,
                          60, "the terrain mesh in the browser")
        verts, colours = ground["mesh"], ground["colour"]
        relief = np.ptp(scene.ground(verts[:, :2]))
        assert relief > 30.0, "the hill town's DEM is not flat"
        # the mesh the browser draws is the DEM's surface (just below it), over the whole scene
        np.testing.assert_allclose(verts[:, 2] + TERRAIN_DROP_M, scene.ground(verts[:, :2]), atol=0.05)
        x0, y0, x1, y1 = scene.extent
        assert verts[:, 0].min() < x0 and verts[:, 0].max() > x1 and verts[:, 1].min() < y0 < y1 < verts[:, 1].max()
        assert len(colours) == len(verts) and colours.std(axis=0).max() > 0.02  # shaded, not one colour

        # every building drawn in the browser stands on that ground: its walls reach down to the
        # ground under them and no lower than the lowest ground under the footprint
        drawn = np.vstack([s.node_points(n)["mesh"] for n in studio.scene_view.nodes if n.startswith("/buildings/")])
        standing = [st for st in scene.structures if st.role.value != "ignored"]
        assert len(drawn) > 0 and np.ptp(drawn[:, 2]) > relief / 2  # bases follow the hill
        for st in standing:
            xy = np.asarray(st.footprint.exterior.coords if st.footprint.geom_type == "Polygon"
                            else st.footprint.geoms[0].exterior.coords)[:, :2]
            under = scene.ground(xy)
            assert st.base_m <= under.min() + 1e-6 and st.height_m >= under.max() + 1.0
            near = np.all(np.abs(drawn[:, :2] - xy[0]) < 1e-2, axis=1)  # the drawn corner column
            assert near.any() and np.isclose(drawn[near, 2].min(), st.base_m, atol=0.05), st.label

        before = studio.planned
        s.button("Plan flight").click()
        wait_for(lambda: studio.planned is not before, PLAN_TIMEOUT_S, "the plan over the terrain")
        s.wait_text("Flight:")
        floor = scene.settings.floor_m
        traj = studio.planned.flight.trajectory.positions_m
        assert (traj[:, 2] - scene.ground(traj[:, :2]) >= floor - 0.5).all()
        # the path as the browser draws it stays above the terrain too
        path = wait_for(lambda: (p := s.node_points("/plan/trajectory")) is not None and len(p["line"]) and p,
                        30, "the drawn path")["line"]
        gap, _ = cKDTree(traj).query(path)
        assert gap.max() < 0.01 and cKDTree(path).query(traj[[0, -1]])[0].max() < 0.01  # its own points, end to end
        assert (path[:, 2] - scene.ground(path[:, :2]) >= floor - 0.5).all()
        rises = traj[:, 2].max() - traj[:, 2].min()
        assert rises > relief / 3, "the path does not follow the hill at all"
    finally:
        s.close()
