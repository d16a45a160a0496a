"""Scene readers and writer: the real files in shared/, tagging rules, CityJSON, GeoJSON round trip."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import shapely

from planner import Safety, SceneError, load_scene, save_scene
from planner.scene import (
    CameraSpec,
    KeyView,
    Pose,
    Role,
    Scene,
    Settings,
    Structure,
    Surface,
)
from tests.scene_files import (
    LAT0,
    LON0,
    RD_X,
    RD_Y,
    box_solid,
    building,
    cityjson,
    osm_xml,
    polygon,
    scene_doc,
    small_scene,
    square,
    view,
    write_json,
)
from tests.shared import REAL, require

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO / "scenes"


def solid(scene: Scene) -> list[Structure]:
    return [s for s in scene.structures if s.role is not Role.IGNORED]


def by_source(scene: Scene, source_id: str) -> list[Structure]:
    return [s for s in scene.structures if s.source_id == source_id]


# ---- the real files in shared/scenes/real (README there gives the expected counts) -----------


@pytest.fixture(scope="module")
def real_scenes() -> dict[str, tuple[Scene, float]]:
    require(REAL)
    out = {}
    for key, name in [("london", "london_city_thames__london.osm.pbf"),
                      ("nyc", "nyc_west_village__nyc.osm.pbf"),
                      ("delft", "delft_lod1__delft.city.json")]:
        t = time.perf_counter()
        scene = load_scene(REAL / name)
        out[key] = (scene, time.perf_counter() - t)
    return out


def test_london_counts_after_outlines_hosting_parts_are_replaced(real_scenes) -> None:
    scene, seconds = real_scenes["london"]
    buildings = solid(scene)
    assert 2500 <= len(buildings) <= 2625  # 2625 footprints in the file, minus replaced outlines
    with_height = sum(s.height_from_data for s in buildings)
    assert 1400 <= with_height <= 1550
    assert len(scene.warnings) >= 1
    missing = [w for w in scene.warnings if "no height in the data" in w]
    assert missing == [f"{len(buildings) - with_height} buildings have no height in the data; 10 m assumed"]
    assert seconds < 20
    assert "OpenStreetMap contributors" in scene.attribution


def test_st_pauls_is_its_parts_not_its_outline(real_scenes) -> None:
    scene, _ = real_scenes["london"]
    assert by_source(scene, "way/369161987") == []  # the cathedral's outline, fully covered by parts
    parts = [s for s in scene.structures if s.name == "St Paul's Cathedral"]
    assert len(parts) > 50
    assert max(s.height_m for s in parts) == pytest.approx(111.0)
    assert any(s.base_m > 0 for s in parts)  # the dome's drum and lantern float on min_height
    assert all(s.base_m < s.height_m for s in solid(scene))


def test_outline_partly_covered_by_parts_is_kept(real_scenes) -> None:
    """Malmaison's 21 m outline hosts one 3 m part covering 1 % of it: dropping it would delete volume."""
    scene, _ = real_scenes["london"]
    (outline,) = by_source(scene, "way/502509266")
    assert outline.name == "Malmaison" and outline.height_m == pytest.approx(21.0)


def test_london_geometry_features(real_scenes) -> None:
    scene, _ = real_scenes["london"]
    assert any(s.source_id.startswith("relation/") for s in solid(scene))  # multipolygons
    assert any(len(s.footprint.interiors) > 0 for s in solid(scene))  # courtyards
    assert all(s.footprint.is_valid and s.footprint.area > 0 for s in scene.structures)
    thames = [s for s in scene.structures if s.name == "River Thames"]
    assert thames and all(s.role is Role.IGNORED for s in thames)
    assert max(s.height_m for s in scene.structures) == pytest.approx(123.0)  # Barbican towers
    x0, y0, x1, y1 = shapely.total_bounds([s.footprint for s in solid(scene)])
    assert 1500 < x1 - x0 < 2000 and 1500 < y1 - y0 < 2000
    assert abs(x0 + x1) < 1 and abs(y0 + y1) < 1  # centred on the buildings: OSM has no origin
    assert scene.extent[1] >= y0 - 100.5  # the Thames is clipped 100 m beyond them


def test_nyc_counts(real_scenes) -> None:
    scene, seconds = real_scenes["nyc"]
    buildings = solid(scene)
    assert 1540 <= len(buildings) <= 1568
    assert 1540 <= sum(s.height_from_data for s in buildings) <= 1560
    heights = [s.height_m for s in buildings if s.height_from_data]
    assert min(heights) == pytest.approx(2.7, abs=0.05) and max(heights) == pytest.approx(69.4, abs=0.5)
    assert seconds < 20


def test_delft_cityjson(real_scenes) -> None:
    scene, seconds = real_scenes["delft"]
    buildings = solid(scene)
    assert len({s.source_id for s in buildings}) == 160
    assert all(s.height_from_data for s in buildings)
    heights = np.array([s.height_m for s in buildings])
    assert heights.min() > 0.3 and heights.max() < 20  # terrain (NAP) subtracted: low old-town houses
    assert scene.origin.lat == pytest.approx(52.012, abs=0.01)
    assert scene.origin.lon == pytest.approx(4.36, abs=0.02)
    x0, y0, x1, y1 = shapely.total_bounds([s.footprint for s in buildings])
    # Centred on the extent in RD New, whose grid is turned ~0.8 deg from true north.
    assert abs(x0 + x1) < 3 and abs(y0 + y1) < 3
    assert 150 < x1 - x0 < 600  # the file's extent is 524 x 328 m in RD New
    assert seconds < 20


def test_real_scenes_print_counts(real_scenes, capsys) -> None:
    with capsys.disabled():
        for key, (scene, seconds) in real_scenes.items():
            b = solid(scene)
            print(f"\n{key}: {len(b)} structures, {sum(s.height_from_data for s in b)} with height, "
                  f"loaded in {seconds:.2f} s", end="")


# ---- OpenStreetMap tagging rules, on small .osm files ------------------------------------------


def test_osm_heights_units_levels_and_unknowns(tmp_path: Path) -> None:
    heights = {"12 m": 12.0, "40 ft": 12.192, "12,5": 12.5, "7": 7.0}
    areas = [({"building": "yes", "height": h, "name": f"h{i}"}, [square(60 * i, 0, 20)])
             for i, h in enumerate(heights)]
    areas += [({"building": "yes", "building:levels": "4", "roof:levels": "1", "name": "levels"},
               [square(0, 100, 20)]),
              ({"building": "yes", "height": "0", "building:levels": "3", "name": "zero"},
               [square(60, 100, 20)])]
    areas += [({"building": "yes", "height": "-9999", "name": f"unknown{i}"}, [square(60 * i, 200, 20)])
              for i in range(5)]
    areas += [({"natural": "water", "name": "Pond"}, [square(0, -100, 40)]),
              ({"waterway": "riverbank", "name": "River"}, [[[-30_000, -90], [30_000, -90],
                                                              [30_000, -60], [-30_000, -60],
                                                              [-30_000, -90]]]),
              ({"building": "no", "name": "not a building"}, [square(200, -100, 20)]),
              ({"landuse": "grass", "name": "Green"}, [square(300, -100, 20)]),
              ({"man_made": "pier", "name": "Pier"}, [square(100, -50, 20)])]
    path = tmp_path / "tags.osm"
    path.write_text(osm_xml(areas))
    scene = load_scene(path)
    got = {s.name: s for s in scene.structures}
    for i, h in enumerate(heights.values()):
        assert got[f"h{i}"].height_m == pytest.approx(h) and got[f"h{i}"].height_from_data
    assert got["levels"].height_m == 15.0
    assert got["zero"].height_m == 9.0  # height=0 means unknown: levels decide
    for i in range(5):
        assert got[f"unknown{i}"].height_m == 10.0 and not got[f"unknown{i}"].height_from_data
    assert got["Pond"].role is Role.IGNORED and got["River"].role is Role.IGNORED
    assert got["River"].footprint.bounds[2] < 400  # clipped near the buildings
    assert "not a building" not in got and len(scene.structures) == 15
    surfaces = {n: got[n].surface for n in ("Pond", "River", "Green", "Pier")}  # how the studio draws them
    assert surfaces == {"Pond": Surface.WATER, "River": Surface.WATER, "Green": Surface.GREEN, "Pier": Surface.PAVED}
    assert {got[n].role for n in surfaces} == {Role.IGNORED}
    assert scene.warnings == ("5 buildings have no height in the data; 10 m assumed",)
    # metres, not degrees (OSM stores 1e-7 degrees, about a centimetre)
    assert got["h0"].footprint.area == pytest.approx(400.0, rel=2e-3)
    assert got["h1"].footprint.centroid.x - got["h0"].footprint.centroid.x == pytest.approx(60.0, abs=0.01)


def test_osm_parts_replace_covering_outline_and_inherit_its_name(tmp_path: Path) -> None:
    areas = [
        ({"building": "church", "name": "Chapel", "height": "20"}, [square(0, 0, 40)]),
        ({"building:part": "yes", "height": "20"}, [[[-20, -20], [0, -20], [0, 20], [-20, 20], [-20, -20]]]),
        ({"building:part": "yes", "height": "45", "min_height": "20"}, [[[0, -20], [20, -20], [20, 20], [0, 20], [0, -20]]]),
        ({"building": "yes", "name": "Mall", "height": "18"}, [square(200, 0, 60)]),
        ({"building:part": "yes", "name": "Shop", "building:levels": "1"}, [square(185, -15, 10)]),
    ]
    path = tmp_path / "parts.osm"
    path.write_text(osm_xml(areas))
    scene = load_scene(path)
    names = [s.name for s in scene.structures]
    assert names.count("Chapel") == 2  # two parts, named after the outline they replace
    assert by_source(scene, "way/1") == []
    tower = by_source(scene, "way/3")[0]
    assert (tower.base_m, tower.height_m) == (20.0, 45.0)
    assert by_source(scene, "way/4")[0].name == "Mall"  # a shop part covers 3 %: the mall stays
    assert by_source(scene, "way/5")[0].height_m == 3.0


def test_osm_multipolygon_relation_with_courtyard(tmp_path: Path) -> None:
    areas = [({}, [square(0, 0, 80)]), ({}, [square(0, 0, 30)])]
    relations = [({"type": "multipolygon", "building": "yes", "height": "30", "name": "Block"},
                  [("outer", 1), ("inner", 2)])]
    path = tmp_path / "courtyard.osm"
    path.write_text(osm_xml(areas, relations))
    (block,) = load_scene(path).structures
    assert block.source_id == "relation/1" and block.name == "Block"
    assert len(block.footprint.interiors) == 1
    assert block.footprint.area == pytest.approx(80 * 80 - 30 * 30, rel=1e-3)


def test_osm_self_intersecting_way_is_repaired_and_missing_nodes_reported(tmp_path: Path) -> None:
    bowtie = [[0, 0], [30, 30], [30, 0], [0, 30], [0, 0]]
    xml = osm_xml([({"building": "yes", "height": "20"}, [bowtie]),
                   ({"building": "yes", "height": "12"}, [square(100, 0, 20)])])
    xml = xml.replace('<nd ref="6"/>', '<nd ref="999"/>')  # the second way loses a node
    path = tmp_path / "broken.osm"
    path.write_text(xml)
    scene = load_scene(path)
    assert [s.source_id for s in scene.structures] == ["way/1", "way/1"]  # two triangles
    assert sum(s.footprint.area for s in scene.structures) == pytest.approx(450, rel=2e-3)
    assert set(scene.warnings) == {
        "1 self-intersecting footprint was repaired with shapely.make_valid (way/1)",
        "1 OpenStreetMap area with missing nodes or broken rings was skipped (way/2)",
    }


# ---- CityJSON ----------------------------------------------------------------------------------


def test_cityjson_lod2_ground_surface_and_terrain_height(tmp_path: Path) -> None:
    v, faces = box_solid(RD_X, RD_Y, RD_X + 20, RD_Y + 10, 2.0, 14.0, 0)  # on terrain 2 m above NAP
    semantics = {"surfaces": [{"type": "GroundSurface"}, {"type": "RoofSurface"}, {"type": "WallSurface"}],
                 "values": [[0, 1, 2, 2, 2, 2]]}
    objects = {"house": {"type": "Building", "attributes": {"name": "Huis"},
                         "geometry": [{"type": "Solid", "lod": "2.2", "boundaries": [faces],
                                       "semantics": semantics}]}}
    scene = load_scene(write_json(tmp_path / "house.city.json", cityjson(objects, v)))
    (house,) = scene.structures
    assert house.name == "Huis" and house.source_id == "house"
    assert house.height_m == pytest.approx(12.0)
    assert house.footprint.area == pytest.approx(200.0, rel=2e-3)  # RD New scale is ~0.9999
    assert scene.origin.alt_m == pytest.approx(2.0)
    assert (scene.origin.lat, scene.origin.lon) == pytest.approx((52.0125, 4.3663), abs=0.005)


def test_cityjson_parts_replace_their_building_and_versions_1x(tmp_path: Path) -> None:
    v1, f1 = box_solid(RD_X, RD_Y, RD_X + 10, RD_Y + 10, 0.0, 30.0, 0)
    v2, f2 = box_solid(RD_X + 10, RD_Y, RD_X + 30, RD_Y + 10, 0.0, 8.0, 8)
    objects = {
        "b": {"type": "Building", "children": ["p1", "p2"],
              "geometry": [{"type": "MultiSurface", "lod": 0, "boundaries": f1[:1]}]},
        "p1": {"type": "BuildingPart", "parents": ["b"],
               "geometry": [{"type": "Solid", "lod": 1, "boundaries": [f1]}]},
        "p2": {"type": "BuildingPart", "parents": ["b"],
               "geometry": [{"type": "MultiSolid", "lod": 1, "boundaries": [[f2]]}]},
        "canal": {"type": "WaterBody", "geometry": [{"type": "MultiSurface", "lod": 0, "boundaries": f2[:1]}]},
    }
    doc = cityjson(objects, v1 + v2, version="1.0", reference="urn:ogc:def:crs:EPSG::7415")
    scene = load_scene(write_json(tmp_path / "parts.json", doc))  # plain .json: content decides
    heights = {s.source_id: s.height_m for s in scene.structures}
    assert heights == pytest.approx({"p1": 30.0, "p2": 8.0, "canal": 0.0})
    assert {s.source_id: s.role for s in scene.structures}["canal"] is Role.IGNORED


# ---- GeoJSON: request, grouping, repair, round trip --------------------------------------------


def test_geojson_request_and_settings(tmp_path: Path) -> None:
    doc = small_scene(origin={"lat": LAT0, "lon": LON0, "alt_m": 12.0}, safety_radius_m=15,
                      ceiling_m=100, order=["Hall", "Tower"], camera={"fov_diag_deg": 78.8})
    scene = load_scene(write_json(tmp_path / "s.geojson", doc))
    assert [lm.name for lm in scene.landmarks] == ["Tower", "Hall"]
    assert scene.request.order == ("Hall", "Tower")
    assert scene.settings.safety_radius_m == 15 and scene.settings.floor_m == 15
    assert scene.settings.camera.fov_diag_deg == 78.8 and scene.settings.camera.aspect == CameraSpec().aspect
    start = scene.request.start
    assert start.position == pytest.approx((-150, -150, 40), abs=0.01)
    assert (start.heading_deg, start.tilt_deg) == (45.0, -10.0)
    assert scene.origin.alt_m == 12.0
    tower = scene.structures[scene.landmark("Tower").members[0]]
    assert tower.footprint.centroid.coords[0] == pytest.approx((0, 0), abs=0.01)


def test_geojson_without_origin_is_centred_on_its_extent(tmp_path: Path) -> None:
    doc = scene_doc([building(1000, 500, 20, height=10), building(1400, 700, 20, height=10)])
    scene = load_scene(write_json(tmp_path / "s.geojson", doc))
    x0, y0, x1, y1 = scene.extent
    assert abs(x0 + x1) < 0.05 and abs(y0 + y1) < 0.05
    assert x1 - x0 == pytest.approx(420, abs=0.5)


def test_landmark_groups_multipolygons_and_repair(tmp_path: Path) -> None:
    bowtie = [[0, 0], [30, 30], [30, 0], [0, 30], [0, 0]]
    multi = {"type": "MultiPolygon", "coordinates": [polygon(square(300, 0, 20))["coordinates"],
                                                     polygon(square(340, 0, 20))["coordinates"]]}
    doc = scene_doc([
        building(0, 200, 20, name="North tower", height=80, **{"flyby:role": "landmark", "flyby:landmark": "Twins"}),
        building(60, 200, 20, name="South tower", height=80, **{"flyby:role": "landmark", "flyby:landmark": "Twins"}),
        {"type": "Feature", "properties": {"name": "Gate", "height": 12, "flyby:role": "landmark"},
         "geometry": multi},
        {"type": "Feature", "properties": {"height": 9}, "geometry": polygon(bowtie)},
    ])
    scene = load_scene(write_json(tmp_path / "s.geojson", doc))
    assert [(lm.name, len(lm.members)) for lm in scene.landmarks] == [("Twins", 2), ("Gate", 2)]
    repaired = [s for s in scene.structures if s.role is Role.OBSTACLE]
    assert len(repaired) == 2 and all(s.footprint.is_valid for s in repaired)  # two triangles
    assert sum(s.footprint.area for s in repaired) == pytest.approx(450, rel=1e-3)
    assert scene.warnings == ("1 self-intersecting footprint was repaired with shapely.make_valid (feature 3)",)


def test_many_missing_heights_give_one_warning(tmp_path: Path) -> None:
    doc = scene_doc([building(30 * (i % 40), 30 * (i // 40), 10) for i in range(1200)])
    scene = load_scene(write_json(tmp_path / "s.geojson", doc))
    assert scene.warnings == ("1200 buildings have no height in the data; 10 m assumed",)


def rich_scene(tmp_path: Path) -> Scene:
    """A scene using everything the format can hold, with non-default settings."""
    features = small_scene()["features"]
    features[0]["properties"]["flyby:landmark"] = "Tower"  # the deck below joins it
    features += [
        building(0, 300, 20, name="Deck", height=70, min_height=60,
                 **{"flyby:role": "landmark", "flyby:landmark": "Tower"}),
        {"type": "Feature", "id": 77, "properties": {"name": "Court", "height": "15 m"},
         "geometry": polygon(square(-200, 200, 60), square(-200, 200, 20))},
        building(-300, -300, 30, **{"flyby:assumed_height_m": 14}),
        building(-300, 300, 30),
        building(0, -300, 200, name="Harbour", **{"flyby:role": "ignored"}),
        view("keyview", 80, 80, landmark="Tower", altitude_m=90, heading_deg=180, tilt_deg=-30),
    ]
    doc = scene_doc(features, origin={"lat": LAT0, "lon": LON0, "alt_m": 3.5}, safety_radius_m=18,
                    ceiling_m=110, min_altitude_m=25, move_speed_m_s=4.5, transition_speed_m_s=9,
                    camera={"fov_diag_deg": 80, "aspect": 1.5, "name": "Test cam"},
                    order=["Tower", "Hall"])
    doc["name"], doc["attribution"] = "Rich", "© someone"
    return load_scene(write_json(tmp_path / "rich.geojson", doc))


def assert_same_scene(a: Scene, b: Scene, tol_m: float = 1e-3) -> None:
    assert (a.origin, a.settings, a.name, a.attribution) == (b.origin, b.settings, b.name, b.attribution)
    assert len(a.structures) == len(b.structures)
    for s, t in zip(a.structures, b.structures):
        assert dataclasses.replace(s, footprint=None) == dataclasses.replace(t, footprint=None)
        assert len(s.footprint.interiors) == len(t.footprint.interiors)
        assert shapely.hausdorff_distance(s.footprint, t.footprint) < tol_m
    ra, rb = a.request, b.request
    assert (ra.order, len(ra.keyviews)) == (rb.order, len(rb.keyviews))
    poses = [(ra.start, rb.start), (ra.end, rb.end)] + [(k.pose, l.pose) for k, l in zip(ra.keyviews, rb.keyviews)]
    for p, q in poses:
        assert (p is None) == (q is None)
        if p is not None:
            assert np.allclose(p.position, q.position, atol=tol_m)
            assert (p.heading_deg, p.tilt_deg) == (q.heading_deg, q.tilt_deg)
    assert [k.landmark for k in ra.keyviews] == [k.landmark for k in rb.keyviews]


def test_geojson_round_trip_is_lossless(tmp_path: Path) -> None:
    first = rich_scene(tmp_path)
    assert first.settings == Settings(safety_radius_m=18, ceiling_m=110, min_altitude_m=25,
                                      move_speed_m_s=4.5, transition_speed_m_s=9,
                                      camera=CameraSpec(80, 1.5, "Test cam"))
    assert [(lm.name, len(lm.members)) for lm in first.landmarks] == [("Tower", 2), ("Hall", 1)]
    court = next(s for s in first.structures if s.name == "Court")
    assert court.source_id == "77" and court.height_m == 15 and len(court.footprint.interiors) == 1
    assumed = [s.height_m for s in first.structures if not s.height_from_data]
    assert sorted(assumed) == [10.0, 14.0]
    save_scene(first, tmp_path / "again.geojson")
    second = load_scene(tmp_path / "again.geojson")
    assert_same_scene(first, second)
    assert second.warnings == first.warnings
    save_scene(second, tmp_path / "third.geojson")
    assert (tmp_path / "again.geojson").read_text() == (tmp_path / "third.geojson").read_text()


def test_round_trip_of_an_edited_scene(tmp_path: Path) -> None:
    """What the studio saves: a landmark added, a new key view, a changed setting."""
    scene = rich_scene(tmp_path)
    obstacle = next(i for i, s in enumerate(scene.structures) if s.role is Role.OBSTACLE)
    edited = scene.with_landmark(obstacle, "Depot")
    edited = edited.with_request(dataclasses.replace(
        edited.request, keyviews=edited.request.keyviews + (KeyView("Depot", Pose((120, 40, 60), 270, -45)),)))
    edited = edited.with_settings(dataclasses.replace(edited.settings, safety_radius_m=22))
    save_scene(edited, tmp_path / "edited.geojson")
    assert_same_scene(edited, load_scene(tmp_path / "edited.geojson"))


def test_round_trip_of_converted_osm(tmp_path: Path) -> None:
    path = tmp_path / "parts.osm"
    path.write_text(osm_xml([({"building": "yes", "height": "12,5", "name": "A"}, [square(0, 0, 30)]),
                             ({"building": "yes"}, [square(60, 0, 20)]),
                             ({"man_made": "pier"}, [square(0, -60, 10)])]))
    scene = load_scene(path)
    save_scene(scene, tmp_path / "parts.geojson")
    again = load_scene(tmp_path / "parts.geojson")
    assert_same_scene(scene, again)
    assert again.warnings == scene.warnings == ("1 building has no height in the data; 10 m assumed",)
    assert [s.surface for s in again.structures if s.role is Role.IGNORED] == [Surface.PAVED]
    assert json.loads((tmp_path / "parts.geojson").read_text())["attribution"].startswith("©")


def test_geojson_context_surfaces(tmp_path: Path) -> None:
    """A context area is drawn as its flyby:surface says, else as its OSM-style tags say."""
    doc = small_scene()
    doc["features"] += [building(300, 300, 50, name="Lake", height=0, **{"flyby:role": "ignored", "natural": "water"}),
                        building(400, 300, 50, name="Lawn", height=0, **{"flyby:role": "ignored",
                                                                        "flyby:surface": "green"}),
                        building(500, 300, 50, name="Yard", height=0, **{"flyby:role": "ignored"})]
    scene = load_scene(write_json(tmp_path / "s.geojson", doc))
    got = {s.name: s.surface for s in scene.structures if s.role is Role.IGNORED}
    assert got == {"Lake": Surface.WATER, "Lawn": Surface.GREEN, "Yard": Surface.UNKNOWN}
    doc["features"][-1]["properties"]["flyby:surface"] = "lava"
    with pytest.raises(SceneError, match='unknown flyby:surface "lava"'):
        load_scene(write_json(tmp_path / "bad.geojson", doc))


def test_save_refuses_other_formats(tmp_path: Path) -> None:
    scene = load_scene(write_json(tmp_path / "s.geojson", small_scene()))
    with pytest.raises(SceneError, match="GeoJSON"):
        save_scene(scene, tmp_path / "s.osm")


def test_failed_save_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = write_json(tmp_path / "s.geojson", small_scene())
    before = target.read_text()
    scene = load_scene(target).with_settings(Settings(safety_radius_m=25))

    def disk_full(*args: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("planner.io.os.replace", disk_full)
    with pytest.raises(SceneError, match="No space left on device"):
        save_scene(scene, target)
    assert target.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["s.geojson"]  # no partial file left behind


# ---- the sample scenes in scenes/ ---------------------------------------------------------------

SAMPLES = {"fig1_three_landmarks": 3, "fig2_four_landmarks": 4, "city_bay": 3, "sunny_beach": 4,
           "sea_world": 5, "single_tower": 1, "london": 3, "new_york": 4}


@pytest.mark.parametrize("name", SAMPLES)
def test_sample_scene(name: str) -> None:
    scene = load_scene(SCENES / f"{name}.geojson")
    assert len(scene.landmarks) == SAMPLES[name]
    x0, y0, x1, y1 = scene.extent
    assert 500 <= min(x1 - x0, y1 - y0) and max(x1 - x0, y1 - y0) <= 3000
    req = scene.request
    assert req.start is not None and req.end is not None
    points = np.array([req.start.position, req.end.position])
    assert Safety.of(scene).flyable(points).all()
    assert ((points[:, 2] >= 20) & (points[:, 2] <= 120)).all()
    assert scene.attribution
    buildings = [s for s in scene.structures if s.role is Role.OBSTACLE]
    if name in ("london", "new_york"):
        assert "OpenStreetMap contributors" in scene.attribution and len(buildings) > 1000
    else:
        assert 40 <= len(buildings) <= 300
        landmark_top = min(scene.landmark_height(lm.name) for lm in scene.landmarks)
        assert 6 <= min(s.height_m for s in buildings) and max(s.height_m for s in buildings) <= 47
        assert landmark_top >= 12


def test_default_scene_is_sea_world_with_four_close_landmarks() -> None:
    scene = load_scene(SCENES / "sea_world.geojson")
    centres = {lm.name: scene.landmark_footprint(lm.name).centroid for lm in scene.landmarks}
    close = [n for n in centres if sum(centres[n].distance(c) < 400 for c in centres.values()) >= 4]
    assert len(close) == 4


def test_samples_are_what_the_generator_writes(tmp_path: Path) -> None:
    """The committed files are the generator's output (it is deterministic)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("scenes_generate", SCENES / "generate.py")
    generate = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = generate  # dataclasses look their module up while the file runs
    try:
        spec.loader.exec_module(generate)
    finally:
        del sys.modules[spec.name]
    for k, site in enumerate(generate.SITES):
        scene = generate.synthetic(site, generate.SEED + k)
        save_scene(scene, tmp_path / f"{site.file}.geojson")
        assert (tmp_path / f"{site.file}.geojson").read_text() == (SCENES / f"{site.file}.geojson").read_text()


def test_cli_info_json_counts() -> None:
    out = subprocess.run([sys.executable, "-m", "app.cli", "scene", "info", "--json",
                          str(SCENES / "sea_world.geojson")], capture_output=True, text=True, cwd=REPO,
                         check=False)
    assert out.returncode == 0, out.stderr
    facts = json.loads(out.stdout)
    scene = load_scene(SCENES / "sea_world.geojson")
    assert facts["structures"] == len(solid(scene))
    assert facts["with_height"] == sum(s.height_from_data for s in solid(scene))
    assert facts["landmarks"] == [lm.name for lm in scene.landmarks]
    x0, y0, x1, y1 = scene.extent
    assert facts["extent_m"] == pytest.approx([x1 - x0, y1 - y0], abs=0.1)
    assert facts["warnings"] == []
    assert math.isclose(facts["origin"]["lat"], scene.origin.lat)
