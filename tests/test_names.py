"""Landmarks by name in files that tag none: planner.io.names, ``flyby plan`` and ``scene info --names``.

The real OpenStreetMap extracts in ../shared/scenes/real (README there) are planned by name as a
user would; names chosen from that README and ``flyby scene info --names``: St Paul's Cathedral
(107 ``building:part`` areas), One London Wall (3 parts), Superior Ink (7 parts).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner import RequestError, Role, Safety, load_scene, to_geographic
from planner.io.names import fold, mark_landmarks, named_structures, search
from tests.scene_files import building, scene_doc, write_json
from tests.shared import REAL, needs

REPO = Path(__file__).resolve().parents[1]


def untagged_doc() -> dict:
    """A city without flyby tags: a tower of two touching parts, a café, a chain shop at two sites."""
    return scene_doc([
        building(0, 0, 30, name="Le Millefiori", height=60),
        building(25, 0, 20, name="Le Millefiori", height=30),
        building(200, 0, 40, name="Café Flore", height=20),
        {**building(100, 150, 20, name="Pret", height=12), "id": "pret/1"},
        {**building(-300, -250, 20, name="Pret", height=12), "id": "pret/2"},
        building(100, -100, 20, name="Hall", height=25),
        building(-100, 100, 20, name="HALL", height=15),
        building(-150, 0, 20, height=18),
    ])


@pytest.fixture(scope="module")
def city_file(tmp_path_factory) -> Path:
    return write_json(tmp_path_factory.mktemp("names") / "city.geojson", untagged_doc())


@pytest.fixture(scope="module")
def city(city_file):
    return load_scene(city_file)


def flyby(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", *args], cwd=REPO, env=dict(os.environ),
                          capture_output=True, text=True, timeout=900, check=False)


# ---- the library ----------------------------------------------------------------------------------


def test_fold_ignores_case_accents_quotes_and_spacing():
    assert fold("  Café   FLORE ") == fold("cafe flore") == "cafe flore"
    assert fold("St John’s Church") == fold("st john's church")
    assert fold("Zürich") != fold("Zurich-Nord")


def test_named_structures_group_exact_names_tallest_first(city):
    found = named_structures(city)
    assert [n.name for n in found] == ["Le Millefiori", "Hall", "Café Flore", "HALL", "Pret"]
    tower = found[0]
    assert len(tower.members) == 2 and len(tower.sites) == 1 and tower.height_m == 60
    assert [len(n.sites) for n in found if n.name == "Pret"] == [2]
    assert all(not n.landmark for n in found)


def test_search_is_a_substring_match_without_accents(city):
    assert [n.name for n in search(city, "cafe")] == ["Café Flore"]
    assert [n.name for n in search(city, "MILLEF")] == ["Le Millefiori"]
    assert [n.name for n in search(city, "hall")] == ["Hall", "HALL"]  # equal folds, taller first
    assert search(city, "  ") == ()
    assert search(city, "nowhere") == ()


def test_mark_landmarks_groups_every_structure_of_the_name(city):
    scene, names = mark_landmarks(city, ["le millefiori", "Café Flore"], "--landmarks")
    assert names == ("Le Millefiori", "Café Flore")
    members = {lm.name: lm.members for lm in scene.landmarks}
    assert members == {"Le Millefiori": (0, 1), "Café Flore": (2,)}
    assert city.landmarks == ()  # the input scene is untouched
    again, same = mark_landmarks(scene, ["Le Millefiori"], "--order")  # a landmark already
    assert again is scene and same == ("Le Millefiori",)


@pytest.mark.parametrize("name, message", [
    ("Millefiori", 'unknown landmark "Millefiori": no landmark or structure has this name '
                   '(closest names in this scene: "Le Millefiori")'),
    ("Cafe Flor", '"Café Flore"'),
    ("Atlantis", "closest names in this scene: none"),
    ("hall", '"hall" is ambiguous: it matches "Hall", "HALL"'),
    ("Pret", '"Pret" is ambiguous: 2 separate sites have this name (pret/1, pret/2); give one '
             "of these ids instead"),
])
def test_unknown_or_ambiguous_names_list_the_closest(city, name, message):
    with pytest.raises(RequestError) as err:
        mark_landmarks(city, [name], "--landmarks")
    assert str(err.value).startswith("--landmarks: ") and message in str(err.value)


def test_a_site_is_chosen_by_its_id(city):
    site = next(n for n in named_structures(city) if n.name == "Pret").sites[1]
    sid = city.structures[site[0]].source_id
    scene, names = mark_landmarks(city, [sid], "--landmarks")
    assert sid == "pret/2" and names == (sid,) and scene.landmark(sid).members == site


# ---- the command line -----------------------------------------------------------------------------


def test_scene_info_names_lists_heights_tallest_first(city_file):
    proc = flyby("scene", "info", str(city_file), "--names", "--min-height", "20")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert [line.split(" m  ")[1].split("  (")[0] for line in lines] == ["Le Millefiori", "Hall", "Café Flore"]
    assert lines[0].strip() == "60.0 m  Le Millefiori  (2 structures)"
    as_json = json.loads(flyby("scene", "info", str(city_file), "--names", "--json").stdout)
    pret = next(n for n in as_json if n["name"] == "Pret")
    assert pret["structures"] == 2 and len(pret["sites"]) == 2 and pret["landmark"] is None
    assert [n["height_m"] for n in as_json] == sorted((n["height_m"] for n in as_json), reverse=True)


def test_plan_by_name_on_an_untagged_file(city_file, city, tmp_path):
    out = tmp_path / "plan"
    x, y = np.asarray(city.structures[0].footprint.centroid.coords[0]) + (0.0, -90.0)
    lon, lat = to_geographic(city.origin, np.array([x]), np.array([y]))  # south of the tower, facing it
    keyview = f"{float(lat[0])!r},{float(lon[0])!r},50,0,-15"
    proc = flyby("plan", str(city_file), "--quiet", "--out", str(out), "--format", "plan",
                 "--order", "cafe flore,le millefiori", "--keyview", f"LE MILLEFIORI:{keyview}")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "plan.json").read_text())
    assert doc["landmarks"] == ["Café Flore", "Le Millefiori"]
    pos = np.asarray(doc["trajectory"]["positions_m"])
    assert Safety.of(city).polyline_violation(pos) is None
    assert np.min(np.linalg.norm(pos - [x, y, 50.0], axis=1)) < 1.0  # the key view is flown


@pytest.mark.parametrize("args, message", [
    (["--landmarks", "Pret"], '--landmarks: "Pret" is ambiguous'),
    (["--landmarks", "Hall,Millefiori"], '--landmarks: unknown landmark "Millefiori"'),
    (["--landmarks", "Le Millefiori", "--order", "Café Flore,Le Millefiori"],
     '--order: "Café Flore" is not one of --landmarks (Le Millefiori)'),
    (["--keyview", "Atlantis:49,8,50,0,-10"], '--keyview: unknown landmark "Atlantis"'),
])
def test_bad_names_exit_2_with_one_error_line(city_file, tmp_path, args, message):
    out = tmp_path / "plan"
    proc = flyby("plan", str(city_file), "--quiet", "--out", str(out), *args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], proc.stderr
    assert not out.exists()


# ---- the real OpenStreetMap files (shared data) ----------------------------------------------------


@needs(REAL)
@pytest.mark.parametrize("file, option, names", [
    ("london_city_thames__london.osm.pbf", "--landmarks", ["St Paul's Cathedral", "One London Wall"]),
    ("nyc_west_village__nyc.osm.pbf", "--order", ["Superior Ink", "St. Veronica's Church"]),
])
def test_plan_real_osm_by_name(tmp_path, file, option, names):
    path = REAL / file
    out = tmp_path / "plan"
    proc = flyby("plan", str(path), "--quiet", "--out", str(out), "--format", "plan,kml", option, ",".join(names))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "plan.json").read_text())
    assert sorted(doc["landmarks"]) == sorted(names)
    if option == "--order":
        assert doc["landmarks"] == names
    scene = load_scene(path)
    for name in names:  # every structure of the name was filmed as one landmark
        assert len([s for s in scene.structures if s.name == name and s.role is not Role.IGNORED]) > 1
        assert f"move:{name}" in doc["trajectory"]["segment"]
    pos = np.asarray(doc["trajectory"]["positions_m"])
    assert Safety.of(scene).polyline_violation(pos) is None
    assert doc["min_clearance_m"] >= scene.settings.safety_radius_m - 0.5
    assert (out / "mission.plan").stat().st_size > 0 and (out / "mission.kml").stat().st_size > 0
