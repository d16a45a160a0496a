"""Bad scene files through the CLI: exit status 2, one ``error:`` line naming file and problem.

Each kind of bad input is built in a temporary folder and run through ``flyby scene info``; one
test per kind checks the outcome. A hypothesis fuzzer then mutates valid scenes at random and
requires that loading raises SceneError and nothing else.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import osmium
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.cli import main as cli_main
from planner import SceneError, load_scene
from tests.scene_files import (
    RD_X,
    RD_Y,
    box_solid,
    building,
    cityjson,
    lonlat,
    osm_xml,
    polygon,
    scene_doc,
    small_scene,
    square,
    view,
    write_json,
)

REPO = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Case:
    file: str  # the name the bad file gets
    make: Callable[[Path], Any]  # writes it
    problem: str  # what the message must say
    feature: str = ""  # how the message must name the feature, when there is one


def doc_with(change: Callable[[dict], Any], **flyby: Any) -> Callable[[Path], Any]:
    """A writer of the small valid scene after ``change`` has mutated its document in place."""

    def make(path: Path) -> None:
        doc = small_scene(**flyby)
        change(doc)
        write_json(path, doc)

    return make


def text(content: str | bytes) -> Callable[[Path], Any]:
    return lambda p: p.write_bytes(content if isinstance(content, bytes) else content.encode())


def props(i: int, **values: Any) -> Callable[[dict], Any]:
    return lambda d: d["features"][i]["properties"].update(values)


def geometry(i: int, value: Any) -> Callable[[dict], Any]:
    return lambda d: d["features"][i].__setitem__("geometry", value)


def vertex(i: int, value: float) -> Callable[[dict], Any]:
    """Set the longitude of feature ``i``'s first vertex (json writes NaN and Infinity as such)."""
    return lambda d: d["features"][i]["geometry"]["coordinates"][0][0].__setitem__(0, value)


def add(*features: dict) -> Callable[[dict], Any]:
    return lambda d: d["features"].extend(features)


def truncated_pbf(path: Path) -> None:
    """The first half of a valid .osm.pbf of a hundred buildings (written by pyosmium)."""
    xml = path.with_name("whole.osm")
    xml.write_text(osm_xml([({"building": "yes", "height": "12"}, [square(30.0 * (i % 10), 30.0 * (i // 10), 20)])
                            for i in range(100)]), encoding="utf-8")
    whole = path.with_name("whole.osm.pbf")
    with osmium.SimpleWriter(str(whole)) as writer:
        for obj in osmium.FileProcessor(str(xml)):
            writer.add(obj)
    data = whole.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def city(change: Callable[[dict], Any] = lambda d: None, **kw: Any) -> Callable[[Path], Any]:
    def make(path: Path) -> None:
        v, faces = box_solid(RD_X, RD_Y, RD_X + 10, RD_Y + 10, 0.0, 9.0, 0)
        objects = {"b1": {"type": "Building", "geometry": [{"type": "Solid", "lod": "1", "boundaries": [faces]}]}}
        doc = cityjson(objects, v, **kw)
        change(doc)
        write_json(path, doc)

    return make


def far_apart(d: dict) -> None:
    d["features"].append(building(25_000, 0, 20, height=10))


LINE = {"type": "LineString", "coordinates": [lonlat(0, 0), lonlat(10, 10)]}
SQUARE = polygon(square(0, 0, 10))
FLAT = {"type": "Polygon", "coordinates": [[lonlat(0, 0), lonlat(10, 0), lonlat(20, 0), lonlat(0, 0)]]}

CASES: dict[str, Case] = {
    # files that are not scenes at all
    "missing file": Case("absent.geojson", lambda p: None, "file not found"),
    "unknown extension": Case("scene.txt", text("hello"), "unknown scene file type"),
    "directory": Case("folder.geojson", lambda p: p.mkdir(), "is not a file"),
    "empty file": Case("empty.geojson", text(""), "the file is empty"),
    "only whitespace": Case("blank.geojson", text("  \n\t\n"), "the file is empty"),
    "not JSON": Case("prose.geojson", text("this is not JSON"), "not valid JSON"),
    "truncated JSON": Case("cut.geojson", text('{"type": "FeatureCollection", "features": ['),
                           "not valid JSON"),
    "binary bytes": Case("binary.geojson", text(b"\xff\xfe\x00\x81garbage"), "invalid UTF-8"),
    "JSON array": Case("list.geojson", text("[1, 2, 3]"), "not a GeoJSON or CityJSON document"),
    "wrong top-level type": Case("topo.json", text('{"type": "Topology"}'), "FeatureCollection"),
    "features not a list": Case("f.geojson", text('{"type": "FeatureCollection", "features": 3}'),
                                '"features" must be a list'),
    "feature not a Feature": Case("f.geojson", doc_with(add(42)), "is not a GeoJSON Feature",
                                  "feature 6"),
    # geometry
    "landmark as a line": Case("line.geojson", doc_with(geometry(0, LINE)),
                               "a landmark must be a Polygon or MultiPolygon, not a LineString",
                               'feature 0 ("Tower")'),
    "start view as a polygon": Case("start.geojson", doc_with(geometry(4, SQUARE)),
                                    "a start must be a Point, not a Polygon", "feature 4"),
    "unknown geometry type": Case("g.geojson", doc_with(geometry(2, {"type": "Polygn", "coordinates": []})),
                                  "geometry type 'Polygn' is not a GeoJSON geometry", "feature 2"),
    "malformed polygon": Case("m.geojson", doc_with(geometry(2, {"type": "Polygon", "coordinates": [[[0, 0], [1, 1]]]})),
                              "malformed Polygon coordinates", "feature 2"),
    "NaN coordinate": Case("nan.geojson", doc_with(vertex(2, float("nan"))),
                           "coordinates contain NaN or infinity", "feature 2"),
    "infinite coordinate": Case("inf.geojson", doc_with(vertex(3, float("-inf"))),
                                "coordinates contain NaN or infinity", "feature 3"),
    "projected coordinates": Case("osgb.geojson", doc_with(geometry(2, {"type": "Polygon", "coordinates": [
        [[530000, 180000], [530100, 180000], [530100, 180100], [530000, 180000]]]})),
        "not WGS84 longitude/latitude", "feature 2"),
    "non-WGS84 crs member": Case("crs.geojson", doc_with(lambda d: d.update(
        crs={"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::27700"}})),
        "must be WGS84 longitude/latitude"),
    # structures
    "negative height": Case("neg.geojson", doc_with(props(2, height=-5)), "height is negative (-5 m)",
                            "feature 2"),
    "height not a length": Case("tall.geojson", doc_with(props(2, height="tall")),
                                "height 'tall' is not a length", "feature 2"),
    "base above top": Case("base.geojson", doc_with(props(3, min_height=30)),
                           "base 30 m must lie between 0 and the height (25 m)"),
    "zero-area landmark": Case("flat.geojson", doc_with(geometry(1, FLAT)), "landmark footprint has zero area",
                               'feature 1 ("Hall")'),
    "scene wider than 20 km": Case("wide.geojson", doc_with(far_apart), "km across; scenes may be at most 20 km"),
    "origin far from the scene": Case("origin.geojson", doc_with(lambda d: None, origin={"lat": 52.0, "lon": -0.1}),
                                      "km from the scene"),
    "origin not on Earth": Case("mars.geojson", doc_with(lambda d: None, origin={"lat": 95, "lon": 0}),
                                "is not a place on Earth", "origin"),
    "empty scene": Case("none.geojson", text('{"type": "FeatureCollection", "features": []}'),
                        "the scene has no buildings"),
    "views but no buildings": Case("views.geojson", text(json.dumps(scene_doc([view("start", 0, 0, altitude_m=40)]))),
                                   "the scene has no buildings"),
    "unknown role": Case("role.geojson", doc_with(props(2, **{"flyby:role": "tower"})),
                         'unknown flyby:role "tower"', "feature 2"),
    # landmarks and request
    "unknown landmark in order": Case("order.geojson", doc_with(lambda d: None, order=["Tower", "Nope"]),
                                      'unknown landmark "Nope" in the visiting order', "order"),
    "order repeats a landmark": Case("twice.geojson", doc_with(lambda d: None, order=["Tower", "Hall", "Tower"]),
                                     "lists Tower more than once", "order"),
    "order leaves one out": Case("short.geojson", doc_with(lambda d: None, order=["Tower"]),
                                 "leaves out Hall", "order"),
    "order not a list": Case("order.geojson", doc_with(lambda d: None, order="Tower, Hall"),
                             "order must be a list of landmark names"),
    "unknown landmark in key view": Case("kv.geojson", doc_with(add(view("keyview", -60, 60, landmark="Nope", altitude_m=70))),
                                         'unknown landmark "Nope"', "key view 1"),
    "key view without landmark": Case("kv.geojson", doc_with(add(view("keyview", -60, 60, altitude_m=70))),
                                      'a key view needs a "landmark" property', "feature 6"),
    "duplicate landmark names": Case("dup.geojson", doc_with(props(1, name="Tower")),
                                     'is a landmark with the same name "Tower"', 'feature 1 ("Tower")'),
    "name clashes with a group": Case("grp.geojson", doc_with(add(building(0, 300, 20, height=30, **{
        "flyby:role": "landmark", "flyby:landmark": "Tower"}))), 'landmark "Tower" is also a flyby:landmark group',
        'feature 0 ("Tower")'),
    "unnamed landmark": Case("anon.geojson", doc_with(props(2, **{"flyby:role": "landmark"})),
                             "landmark has no name", "feature 2"),
    "start inside a no-fly zone": Case("zone.geojson", doc_with(geometry(4, {"type": "Point", "coordinates": lonlat(25, 0)})),
                                       "is inside the no-fly zone of Tower", "start view"),
    "start below the floor": Case("low.geojson", doc_with(props(4, altitude_m=5)),
                                  "altitude 5 m is below the lowest flight altitude (20 m)", "start view"),
    "end above the ceiling": Case("high.geojson", doc_with(props(5, altitude_m=150)),
                                  "altitude 150 m is above the ceiling (120 m)", "end view"),
    "tilt out of gimbal range": Case("tilt.geojson", doc_with(props(4, tilt_deg=15)),
                                     "tilt 15 deg is outside the gimbal range [-90, 0]", "start view"),
    "view without altitude": Case("alt.geojson", doc_with(lambda d: d["features"][5]["properties"].pop("altitude_m")),
                                  "altitude_m (metres above ground) is missing", "feature 5"),
    "heading not a number": Case("hdg.geojson", doc_with(props(4, heading_deg="north")),
                                 "heading_deg must be a finite number", "feature 4"),
    "two start views": Case("two.geojson", doc_with(add(view("start", -150, 150, altitude_m=40))),
                            "the scene has more than one start view", "feature 6"),
    # settings
    "negative safety radius": Case("rs.geojson", doc_with(lambda d: None, safety_radius_m=-5),
                                   "safety_radius_m must be a positive number (got -5)", "settings"),
    "setting not a number": Case("ceil.geojson", doc_with(lambda d: None, ceiling_m="high"),
                                 "ceiling_m must be a finite number (got 'high')", "settings"),
    "ceiling below the floor": Case("floor.geojson", doc_with(lambda d: None, ceiling_m=15),
                                    "the lowest flight altitude (20 m) must lie between 0 and the ceiling (15 m)"),
    "camera field of view": Case("fov.geojson", doc_with(lambda d: None, camera={"fov_diag_deg": 200}),
                                 "camera fov_diag_deg must be between 0 and 180"),
    # OpenStreetMap
    "truncated PBF": Case("cut.osm.pbf", truncated_pbf, "may be truncated"),
    "garbage PBF": Case("noise.osm.pbf", text(b"\x00\x01garbage" * 20), "not readable as OpenStreetMap data"),
    "broken OSM XML": Case("broken.osm", text('<?xml version="1.0"?><osm><node id="1"'),
                           "not readable as OpenStreetMap data"),
    "OSM without buildings": Case("park.osm", text(osm_xml([({"leisure": "park"}, [square(0, 0, 50)])])),
                                  "the OpenStreetMap data has no buildings"),
    # CityJSON
    "CityJSON without CRS": Case("nocrs.city.json", city(reference=None), "metadata.referenceSystem is missing"),
    "CityJSON unknown CRS": Case("crs.city.json", city(reference="https://www.opengis.net/def/crs/EPSG/0/999999"),
                                 "unknown reference system"),
    "CityJSON vertex index out of range": Case("idx.city.json", city(lambda d: d["CityObjects"]["b1"]["geometry"][0][
        "boundaries"][0][0][0].__setitem__(0, 99)), "vertex index 99 is out of range", 'CityObject "b1"'),
    "CityJSON malformed boundaries": Case("bnd.city.json", city(lambda d: d["CityObjects"]["b1"]["geometry"][0].update(
        boundaries=[[1, 2, 3]])), "Solid boundaries are malformed", 'CityObject "b1"'),
    "CityJSON version": Case("v3.city.json", city(lambda d: d.update(version="3.0")),
                             "CityJSON version 3.0 is not supported"),
    "CityJSON vertices": Case("vtx.city.json", city(lambda d: d.update(vertices=[[1, 2]])),
                              '"vertices" must be a list of [x, y, z] triples'),
    "CityJSON without buildings": Case("roads.city.json", city(lambda d: d["CityObjects"]["b1"].update(type="Road")),
                                       "the CityJSON file has no buildings"),
}


# Every kind runs through the CLI's entry point in this process, and every third one also in a
# Python process of its own, as a user meets it (each process start costs a second of imports).
IN_A_PROCESS = list(CASES)[::3]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bad")
    out = {}
    for i, (name, case) in enumerate(CASES.items()):
        folder = root / f"case{i:02d}"
        folder.mkdir()
        out[name] = folder / case.file
        case.make(out[name])
    return out


@pytest.fixture(scope="module")
def processes(files: dict[str, Path]) -> dict[str, subprocess.CompletedProcess]:
    """``flyby scene info`` run on the chosen files, several processes at a time."""

    def run(path: Path) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "app.cli", "scene", "info", str(path)],
                              capture_output=True, text=True, cwd=REPO, timeout=300,
                              check=False)

    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        return dict(zip(IN_A_PROCESS, pool.map(run, [files[n] for n in IN_A_PROCESS])))


def assert_one_clear_error(name: str, path: Path, status: int, stdout: str, stderr: str) -> None:
    case = CASES[name]
    assert status == 2, (stdout, stderr)
    assert "Traceback" not in stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    (line,) = lines
    assert line.startswith(f"error: {path}")  # names the file first
    assert case.problem in line
    assert case.feature in line
    assert stdout == ""


def test_corpus_has_at_least_twenty_kinds() -> None:
    assert len({c.problem for c in CASES.values()}) >= 20
    assert len(IN_A_PROCESS) >= 20


@pytest.mark.parametrize("name", CASES)
def test_bad_input_is_one_clear_error(name: str, files: dict[str, Path], capsys) -> None:
    status = cli_main(["scene", "info", str(files[name])])
    out = capsys.readouterr()
    assert_one_clear_error(name, files[name], status, out.out, out.err)


@pytest.mark.parametrize("name", IN_A_PROCESS)
def test_bad_input_in_a_process(name: str, files: dict[str, Path], processes) -> None:
    result = processes[name]
    assert_one_clear_error(name, files[name], result.returncode, result.stdout, result.stderr)


def test_self_intersection_is_repaired_not_refused(tmp_path: Path) -> None:
    bowtie = {"type": "Polygon", "coordinates": [[lonlat(0, 0), lonlat(30, 30), lonlat(30, 0), lonlat(0, 30),
                                                  lonlat(0, 0)]]}
    doc = small_scene()
    doc["features"][2]["geometry"] = bowtie
    path = write_json(tmp_path / "bowtie.geojson", doc)
    result = subprocess.run([sys.executable, "-m", "app.cli", "scene", "info", "--json", str(path)],
                            capture_output=True, text=True, cwd=REPO, check=False)
    assert result.returncode == 0, result.stderr
    facts = json.loads(result.stdout)
    assert facts["structures"] == 5  # the bow-tie became two triangles
    assert facts["warnings"] == ["1 self-intersecting footprint was repaired with shapely.make_valid (feature 2)"]


# ---- fuzzing: whatever is wrong with a file, the reader says so with a SceneError -------------

JUNK = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                 st.text(max_size=8), st.lists(st.integers(-5, 5), max_size=3),
                 st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))


def paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every path (a tuple of keys and indices) to a value inside a JSON document."""
    out = [prefix]
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else []
    for key, child in items:
        out += paths(child, prefix + (key,))
    return out


def geojson_scene() -> dict:
    doc = small_scene(order=["Tower", "Hall"], origin={"lat": 51.5, "lon": -0.1},
                      camera={"fov_diag_deg": 80, "aspect": 1.5})
    doc["features"].append(view("keyview", -60, 60, landmark="Tower", altitude_m=70))
    doc["crs"] = {"type": "name", "properties": {"name": "urn:ogc:def:crs:OGC:1.3:CRS84"}}
    doc["attribution"] = "test"
    return doc


def cityjson_scene() -> dict:
    v1, f1 = box_solid(RD_X, RD_Y, RD_X + 10, RD_Y + 10, 0.0, 9.0, 0)
    v2, f2 = box_solid(RD_X + 20, RD_Y, RD_X + 30, RD_Y + 10, 1.0, 5.0, 8)
    semantics = {"surfaces": [{"type": "GroundSurface"}, {"type": "RoofSurface"}], "values": [[0, 1, 1, 1, 1, 1]]}
    objects = {"b": {"type": "Building", "children": ["p"], "attributes": {"name": "B"}},
               "p": {"type": "BuildingPart", "parents": ["b"],
                     "geometry": [{"type": "Solid", "lod": "2", "boundaries": [f1], "semantics": semantics}]},
               "w": {"type": "WaterBody", "geometry": [{"type": "MultiSurface", "lod": 1, "boundaries": f2}]}}
    return cityjson(objects, v1 + v2)


def mutate(doc: Any, data: st.DataObject) -> Any:
    """The document with one to three values replaced by junk or deleted."""
    for _ in range(data.draw(st.integers(1, 3))):
        where = data.draw(st.sampled_from(paths(doc)[1:]))
        parent = doc
        for key in where[:-1]:
            parent = parent[key]
        if data.draw(st.booleans()) and isinstance(parent, dict):
            parent.pop(where[-1])
        else:
            parent[where[-1]] = data.draw(JUNK)
        doc = copy.deepcopy(doc)
    return doc


@pytest.mark.parametrize("make, file", [(geojson_scene, "fuzz.geojson"), (cityjson_scene, "fuzz.city.json")])
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_scenes_fail_only_with_scene_errors(make: Callable[[], dict], file: str, data: st.DataObject,
                                                   tmp_path: Path) -> None:
    load_scene(write_json(tmp_path / file, make()))  # the unmutated document is valid
    path = write_json(tmp_path / file, mutate(make(), data))
    try:
        load_scene(path)
    except SceneError as exc:
        assert str(exc).startswith(str(path)) and "\n" not in str(exc)
