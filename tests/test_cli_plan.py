"""``flyby plan`` as a user runs it: a subprocess per invocation, files read back from disk.

The subprocesses share the session's FLYBY_CACHE_DIR (tests/conftest.py), so they reuse the
view quality fields the in-process tests computed and never touch the user's cache.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np
import pytest

from planner import FORMATS, Pose, Safety, to_geographic
from planner.missions import ALL_FORMATS
from planner.shots.storyboard import CAPTION_PX, PER_MOVE, WIDTH
from tests.planning_fixtures import SCENES_DIR, pose_miss, sample_scene, steps_m

REPO = Path(__file__).resolve().parents[1]
TOWER = "Harbour Tower"
# sea_world with options replacing the file's request: three of its five landmarks, an order,
# a start and an end view (local metres; the end with heading and tilt)
SUBSET = ("Ocean Tower", "Aquarium", "Harbour Hotel")
ORDER = ("Harbour Hotel", "Ocean Tower", "Aquarium")
START, END = (-600.0, -650.0, 50.0), (600.0, -650.0, 55.0, 30.0, -10.0)
KEYVIEW = (55.0, -45.0, 60.0, -42.0, -20.0)  # single_tower: south-east of the tower, looking at it


def flyby_plan(*args: str, cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "FLYBY_CACHE_DIR": str(cache)}
    return subprocess.run([sys.executable, "-m", "app.cli", "plan", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=900, check=False)


def geo(scene_name: str, x: float, y: float, *rest: float) -> str:
    """LAT,LON,ALT[,...] of a local point, as the command line takes it."""
    lon, lat = to_geographic(sample_scene(scene_name).origin, np.array([x]), np.array([y]))
    return ",".join(repr(float(v)) for v in (lat[0], lon[0], *rest))


class Runs:
    """Each successful invocation run once per module: (process, output dir)."""

    SPECS: ClassVar[dict[str, tuple[str, list[str]]]] = {
        "single_tower": ("single_tower", []),
        "sea_world": ("sea_world", ["--quiet"]),
        "sea_world_options": ("sea_world", [
            "--quiet", "--landmarks", ",".join(SUBSET), "--order", ",".join(ORDER),
            "--start", geo("sea_world", *START), "--end", geo("sea_world", *END)]),
        "single_tower_keyview": ("single_tower", [
            "--quiet", "--keyview", f"{TOWER}:{geo('single_tower', *KEYVIEW)}"]),
    }

    def __init__(self, root: Path, cache: Path):
        self.root, self.cache, self.done = root, cache, {}

    def __call__(self, key: str) -> tuple[subprocess.CompletedProcess, Path]:
        if key not in self.done:
            scene, extra = self.SPECS[key]
            out = self.root / key
            proc = flyby_plan(str(SCENES_DIR / f"{scene}.geojson"), "--out", str(out), *extra, cache=self.cache)
            assert proc.returncode == 0, proc.stderr
            self.done[key] = (proc, out)
        return self.done[key]

    def plan_json(self, key: str) -> dict:
        return json.loads((self(key)[1] / "plan.json").read_text())


@pytest.fixture(scope="module")
def runs(tmp_path_factory, private_flyby_cache) -> Runs:
    return Runs(tmp_path_factory.mktemp("flyby-plan"), private_flyby_cache)


# ---- successful runs ---------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["single_tower", "sea_world"])
def test_plan_writes_a_complete_plan_json(runs, key):
    proc, out = runs(key)
    assert "Traceback" not in proc.stderr
    assert f"to {out}" in proc.stdout
    doc = runs.plan_json(key)
    scene = sample_scene(Runs.SPECS[key][0])
    assert doc["origin"] == {"lat": scene.origin.lat, "lon": scene.origin.lon, "alt_m": scene.origin.alt_m,
                             "ground_amsl_m": scene.origin.alt_m}
    assert doc["terrain"]["model"] == "flat"
    names = sorted(lm.name for lm in scene.landmarks)
    assert sorted(doc["landmarks"]) == names
    assert sorted(doc["candidates"]) == names and sorted(doc["chosen"]) == names
    for name, cands in doc["candidates"].items():
        assert 1 <= len(cands) <= 5
        for c in cands:
            assert np.isfinite(c["cost"]) and np.asarray(c["positions_m"]).shape[1] == 3
        assert 0 <= doc["chosen"][name] < len(cands)
    traj = doc["trajectory"]
    pos = np.asarray(traj["positions_m"])
    n = len(pos)
    assert pos.shape == (n, 3) and n > 100
    assert all(len(traj[k]) == n for k in ("heading_deg", "tilt_deg", "segment", "t_s"))
    t = np.asarray(traj["t_s"])
    assert t[0] == 0.0 and np.all(np.diff(t) > 0) and doc["duration_s"] == pytest.approx(t[-1], abs=1e-3)
    assert {f"move:{name}" for name in names} <= set(traj["segment"])
    assert doc["length_m"] == pytest.approx(steps_m(pos).sum(), rel=1e-3)
    assert doc["min_clearance_m"] >= scene.settings.safety_radius_m - 0.5
    assert set(doc["chain"]) >= {"solver", "optimal", "cost"} and np.isfinite(doc["chain"]["cost"])
    assert set(doc["timings_s"]) >= {"field", "moves", "transitions", "chain", "total"}
    assert Safety.of(scene).polyline_violation(pos) is None  # as written, rounded to the millimetre


@pytest.mark.parametrize("key", ["single_tower", "sea_world"])
def test_plan_writes_an_overview_and_every_mission_format(runs, key):
    _, out = runs(key)
    image = cv2.imread(str(out / "overview.png"), cv2.IMREAD_UNCHANGED)
    assert image is not None, "overview.png is not a readable PNG"
    assert image.ndim == 3 and image.shape[2] in (3, 4)
    assert 200 <= min(image.shape[:2]) and max(image.shape[:2]) <= 8000
    assert image.std() > 5.0, "the overview is blank"
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.startswith(".")], f"temporary files left: {names}"
    for fmt in ALL_FORMATS:
        files = [out / n for n in names if n.endswith(FORMATS[fmt].SUFFIX) and n != "plan.json"]
        assert files, f"no {fmt} mission in {names}"
        assert all(f.stat().st_size > 0 for f in files)
    assert sum(len(v) for v in runs.plan_json(key)["missions"].values()) >= 1


def test_options_override_the_scene_files_request(runs):
    doc = runs.plan_json("sea_world_options")
    assert doc["landmarks"] == list(ORDER)
    assert sorted(doc["candidates"]) == sorted(SUBSET)
    traj = doc["trajectory"]
    pos = np.asarray(traj["positions_m"])
    np.testing.assert_allclose(pos[0], START, atol=2e-3)  # JSON keeps millimetres
    np.testing.assert_allclose(pos[-1], END[:3], atol=2e-3)
    assert traj["heading_deg"][-1] == pytest.approx(END[3], abs=2e-3)
    assert traj["tilt_deg"][-1] == pytest.approx(END[4], abs=2e-3)
    segments = [s for s in traj["segment"] if s != "transition"]
    visits = [s for i, s in enumerate(segments) if i == 0 or segments[i - 1] != s]
    assert visits == [f"move:{n}" for n in ORDER]


def test_keyview_option_puts_the_view_on_the_flight(runs):
    traj = runs.plan_json("single_tower_keyview")["trajectory"]
    pose = Pose(KEYVIEW[:3], KEYVIEW[3], KEYVIEW[4])
    dist, d_heading, d_tilt = pose_miss(np.asarray(traj["positions_m"]), np.asarray(traj["heading_deg"]),
                                        np.asarray(traj["tilt_deg"]), pose)
    assert dist <= 1.0 and d_heading <= 2.0 and d_tilt <= 2.0, (dist, d_heading, d_tilt)


def flyby_review(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", "review", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=300, check=False)


def test_plan_measures_its_shots_and_review_measures_them_again(runs):
    proc, out = runs("sea_world")
    doc = runs.plan_json("sea_world")
    shots = doc["shots"]
    assert doc["scene_file"] == str(SCENES_DIR / "sea_world.geojson")
    assert list(shots) == [*doc["landmarks"], "flight"]  # visiting order, then the flight
    for name in doc["landmarks"]:
        stats = shots[name]
        assert stats["frames"] >= 10 and stats["duration_s"] > 0
        assert 0 <= stats["crop_median"] <= 1 and 0 < stats["coverage_median"] <= 1
        assert 0 <= stats["in_shot_fraction"] <= 1 and 0 <= stats["centred_fraction"] <= 1
        assert f"| {name}" in proc.stdout  # the table printed by `flyby plan`
    flight = shots["flight"]
    assert flight["heading_rate_max_deg_s"] <= 30.0 + 1e-6 and flight["tilt_rate_max_deg_s"] <= 30.0 + 1e-6
    assert 0 <= flight["transition_in_shot_fraction"] <= 1
    again = flyby_review(str(out), "--json")
    assert again.returncode == 0, again.stderr
    measured = json.loads(again.stdout)  # from the trajectory as written, rounded to millimetres
    assert list(measured) == list(shots)
    for name, stats in shots.items():
        for key, value in stats.items():
            assert measured[name][key] == pytest.approx(value, abs=0.2 if key.endswith("_deg_s") else 0.01), \
                (name, key)
    table = flyby_review(str(out))
    assert table.stdout.splitlines()[0].startswith("| landmark")


def test_plan_writes_a_storyboard_row_per_move(runs):
    _, out = runs("sea_world")
    board = cv2.imread(str(out / "storyboard.png"))
    assert board is not None, "storyboard.png is not a readable PNG"
    moves = len(runs.plan_json("sea_world")["landmarks"])
    cell_h = round(WIDTH / (16 / 9)) + CAPTION_PX
    assert board.shape[1] == (PER_MOVE + 1) * WIDTH
    assert board.shape[0] in (moves * cell_h, (moves + 1) * cell_h)  # + the way out after the last move
    for row in range(moves):
        frames = board[row * cell_h:row * cell_h + cell_h - CAPTION_PX, WIDTH:]
        assert frames.std() > 10.0, f"row {row} of the storyboard is blank"


def test_review_of_a_folder_without_a_plan_is_one_error_line(tmp_path):
    proc = flyby_review(str(tmp_path))
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.startswith("error: ") and "no plan.json" in proc.stderr
    (tmp_path / "plan.json").write_text('{"trajectory": {"positions_m": [[0, 0, 0]]}}')
    proc = flyby_review(str(tmp_path), "--scene", str(SCENES_DIR / "sea_world.geojson"))
    assert proc.returncode == 2 and "trajectory lacks heading_deg" in proc.stderr


# ---- refused options -----------------------------------------------------------------------------


def _tower_geo(alt: float, *view: float) -> str:
    return geo("single_tower", 0.0, 0.0, alt, *view)


BAD = {
    "unknown-landmark": (["--landmarks", "Nowhere"], 'unknown landmark "Nowhere"'),
    "unknown-in-order": (["--order", f"{TOWER},Nowhere"], 'unknown landmark "Nowhere"'),
    "start-not-numbers": (["--start", "49.289,abc,40"], '--start "49.289,abc,40": expected LAT,LON,ALT_M'),
    "start-four-numbers": (["--start", "49.289,-123.121,40,10"], "expected LAT,LON,ALT_M[,HEADING_DEG,TILT_DEG]"),
    "start-off-the-globe": (["--start", "95,-123.121,40"], "latitude 95"),
    "start-in-no-fly-zone": (["--start", _tower_geo(50.0)], "start view: is inside the no-fly zone of Harbour Tower"),
    "keyview-tilt-up": (["--keyview", f"{TOWER}:{geo('single_tower', *KEYVIEW[:4], 20.0)}"],
                        "tilt 20 deg is outside the gimbal range"),
    "keyview-no-landmark": (["--keyview", geo("single_tower", *KEYVIEW)], "expected LANDMARK:LAT,LON"),
    "keyview-unknown-landmark": (["--keyview", f"Nowhere:{geo('single_tower', *KEYVIEW)}"],
                                 'unknown landmark "Nowhere"'),
    "unknown-format": (["--format", "plan,kmzz"], '--format "plan,kmzz": known formats are'),
}


@pytest.mark.parametrize("key", list(BAD))
def test_bad_options_exit_2_with_one_error_line_and_write_nothing(key, tmp_path, private_flyby_cache):
    args, message = BAD[key]
    out = tmp_path / "out"
    proc = flyby_plan(str(SCENES_DIR / "single_tower.geojson"), "--quiet", "--out", str(out), *args,
                      cache=private_flyby_cache)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert message in lines[0]
    assert not out.exists() or not any(out.iterdir())
    assert proc.stdout == ""
