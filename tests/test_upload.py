"""``flyby upload`` against a vehicle that behaves like ArduCopter 4.6 (tests/fake_vehicle.py)."""

from __future__ import annotations

import io
import json
import math
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from app.cli import main
from app.cli.main import build_parser
from app.upload import UploadError, upload_plan
from app.upload.link import Wire
from app.upload.storage import difference, kept
from planner import Safety, compute_flight, export_mission, sample_waypoints, to_geographic
from planner.export.qgc_plan import read_items
from tests.fake_vehicle import FakeVehicle, free_port
from tests.flight_fixtures import ORIGIN, box_scene, helix

GIMBAL, SPEED, WAYPOINT = 1000, 178, 16


@pytest.fixture(scope="module")
def mission():
    scene = box_scene()
    safety = Safety.of(scene)
    (m,) = sample_waypoints(compute_flight(helix(), scene.settings), safety, ORIGIN, target="dji")
    return m, safety


@pytest.fixture(scope="module")
def plan_file(mission, tmp_path_factory):
    m, safety = mission
    path = tmp_path_factory.mktemp("upload") / "helix.plan"
    path.write_bytes(export_mission(m, "plan", safety))
    return path


def edited_plan(plan_file, tmp_path, edit) -> str:
    """A copy of the helix plan changed by ``edit(plan_dict)``."""
    plan = json.loads(plan_file.read_text())
    edit(plan)
    path = tmp_path / "edited.plan"
    path.write_text(json.dumps(plan))
    return str(path)


def square(east_m: float, side_m: float = 20.0) -> list[list[float]]:
    """A clockwise square (lat, lon) ring ``east_m`` east of the scene origin."""
    x = np.array([0, 0, side_m, side_m]) + east_m
    y = np.array([0, side_m, side_m, 0]) - side_m / 2
    lon, lat = to_geographic(ORIGIN, x, y)
    return [[float(a), float(b)] for a, b in zip(lat, lon)]


def test_upload_stores_the_mission_and_reads_it_back(plan_file):
    with FakeVehicle() as vehicle:
        report = upload_plan(plan_file, vehicle.url, timeout_s=5)
        stored = vehicle.items()
    (lat, lon, _), _, items = read_items(plan_file.read_bytes())
    assert report.mismatches == () and report.sent == report.stored == len(items) + 1
    assert stored[0]["command"] == 16  # planned home as item 0 (ArduPilot)
    assert (stored[0]["x"], stored[0]["y"]) == (round(lat * 1e7), round(lon * 1e7))
    assert [s["command"] for s in stored[1:]] == [it.command for it in items]
    for s, it in zip(stored[1:], items):
        if it.command == WAYPOINT:
            assert (s["x"], s["y"], s["frame"]) == (round(it.params[4] * 1e7),
                                                   round(it.params[5] * 1e7), 3)
            assert s["z"] == pytest.approx(it.params[6], abs=0.011)  # kept in centimetres
        if it.command == GIMBAL:  # flags travel raw in x; whole degrees are kept exactly
            assert s["x"] == 12 and s["frame"] == 0 and s["param1"] == it.params[0]


def test_booting_vehicle_gets_the_mission_once_it_is_ready(plan_file):
    with FakeVehicle(deaf_s=0.8, boot_s=2.0) as vehicle:
        report = upload_plan(plan_file, vehicle.url, timeout_s=5)
    assert vehicle.ignored_lists >= 1 and vehicle.refused_counts >= 1  # both stages were seen
    assert report.mismatches == () and vehicle.counts[0] == 1 and report.stored == report.sent


def test_vehicle_that_never_gets_ready_is_a_clear_error(plan_file, capsys):
    build_parser()  # imports every command module, so the timing below is the upload's own
    with FakeVehicle(deaf_s=math.inf) as vehicle:
        start = time.monotonic()
        assert main(["upload", str(plan_file), "--connect", vehicle.url, "--timeout", "1.5"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "mission protocol did not answer within 1.5 s" in err
    assert "MISSION_REQUEST_LIST" in err and time.monotonic() - start < 3


def test_count_refused_until_the_timeout_names_the_refusal(plan_file):
    refusal = r"rejected the mission: MAV_MISSION_NO_SPACE \(asked again for \d+ s\)"
    with FakeVehicle(boot_s=math.inf) as vehicle, pytest.raises(UploadError, match=refusal):
        upload_plan(plan_file, vehicle.url, timeout_s=1.5)
    assert vehicle.refused_counts >= 2


def test_gimbal_items_stored_compactly_are_no_mismatch(plan_file, tmp_path, capsys):
    """Also a plan written before whole-degree pitch: ArduPilot cuts -33.516 to -33."""
    def fractional(plan):
        for item in plan["mission"]["items"]:
            if item["command"] == GIMBAL:
                item["params"][0] -= 0.516

    legacy = edited_plan(plan_file, tmp_path, fractional)
    for path in (str(plan_file), legacy):
        with FakeVehicle() as vehicle:
            assert main(["upload", path, "--connect", vehicle.url]) == 0
            pitch = [s["param1"] for s in vehicle.items() if s["command"] == GIMBAL]
        assert len(pitch) > 10 and all(p == int(p) for p in pitch)
        out = capsys.readouterr().out
        assert "mismatch" not in out and "holds the mission as planned" in out


def test_vehicle_that_drops_an_item_is_a_mismatch(plan_file, capsys):
    with FakeVehicle(drop=7) as vehicle:
        assert main(["upload", str(plan_file), "--connect", vehicle.url]) == 1
        n = len(vehicle.items())
    out = capsys.readouterr().out
    assert f"mismatch: the vehicle holds {n} items, {n + 1} were sent" in out
    assert "mismatch: item 7 (MAV_CMD_" in out and "is missing on the vehicle" in out
    assert out.count("mismatch:") == 2  # the items after it are lined up, not all reported
    assert "check it before flying" in out


def test_moved_waypoint_is_a_mismatch(plan_file, capsys):
    def higher(m):
        if m.seq == 5:
            m.z += 25.0

    with FakeVehicle(tamper=higher) as vehicle:
        assert main(["upload", str(plan_file), "--connect", vehicle.url]) == 1
    out = capsys.readouterr().out
    assert "mismatch: item 5" in out and "altitude sent" in out and "check it before flying" in out


def test_changed_speed_is_a_mismatch(plan_file, capsys):
    def slower(m):
        if m.command == SPEED:
            m.param2 -= 0.5

    with FakeVehicle(tamper=slower) as vehicle:
        assert main(["upload", str(plan_file), "--connect", vehicle.url]) == 1
    out = capsys.readouterr().out
    assert "(MAV_CMD_DO_CHANGE_SPEED): param 2 sent" in out


@pytest.mark.parametrize(("sent", "stored", "same"), [
    ((GIMBAL, 2, -33.516, 0, 0, 0, 12, 0, 0), (GIMBAL, 0, -33.0, 0, 0, 0, 12, 0, 0), True),
    ((GIMBAL, 2, -33.516, 0, 0, 0, 12, 0, 0), (GIMBAL, 0, -34.0, 0, 0, 0, 12, 0, 0), False),
    ((GIMBAL, 2, -33.0, 0, 0, 0, 12, 0, 0), (GIMBAL, 0, -33.0, 0, 0, 0, 4, 0, 0), False),
    ((WAYPOINT, 3, 0, 0, 0, 90, 473769000, 85417000, 12.349),
     (WAYPOINT, 3, 0, 0, 0, 0, 473769000, 85417000, 12.34), True),  # yaw not kept, cm cut
    ((WAYPOINT, 3, 0, 0, 0, 90, 473769000, 85417000, 12.349),
     (WAYPOINT, 3, 0, 0, 0, 0, 473769001, 85417000, 12.34), False),  # 1 cm north
    ((WAYPOINT, 3, 0, 0, 0, 90, 473769000, 85417000, 12.349),
     (WAYPOINT, 0, 0, 0, 0, 0, 473769000, 85417000, 12.34), False),  # now above sea level
    ((SPEED, 2, 1, 5.25, -1, 0, 0, 0, 0), (SPEED, 0, 1, 5.25, -1, 0, 0, 0, 0), True),
])
def test_read_back_compares_what_ardupilot_keeps(sent, stored, same):
    def wire(c, f, p1, p2, p3, p4, x, y, z):
        return Wire(c, f, (p1, p2, p3, p4), x, y, z)

    assert (difference("item 1", wire(*sent), wire(*stored), ardupilot=True) is None) == same


def test_storage_casts_follow_c():
    assert kept(-33.516, "i8") == -33.0 and kept(33.9, "u8") == 33.0
    assert kept(12.349, "cm") == 12.34 and kept(-1.005, "cm") == -1.0


def test_fence_and_rally_uploaded_and_read_back(plan_file, tmp_path):
    def add(plan):
        plan["geoFence"]["polygons"].append({"polygon": square(-300, 700), "inclusion": True,
                                             "version": 1})
        plan["geoFence"]["circles"].append({"circle": {"center": square(150)[0], "radius": 12.5},
                                            "inclusion": False, "version": 1})
        plan["rallyPoints"]["points"].append([*square(-100)[0], 30.7])

    path = edited_plan(plan_file, tmp_path, add)
    fence = json.loads(Path(path).read_text())["geoFence"]
    with FakeVehicle() as vehicle:
        report = upload_plan(path, vehicle.url, timeout_s=5)
        held, rally = vehicle.items(1), vehicle.items(2)
    assert report.mismatches == () and report.warnings == ()
    own, inclusion = fence["polygons"][0]["polygon"], fence["polygons"][1]["polygon"]
    assert report.fence_sent == report.fence_stored == len(own) + 4 + 1 == len(held)
    assert [h["command"] for h in held] == [5001] * 4 + [5002] * len(own) + [5004]  # incl. first
    assert [(h["x"], h["y"]) for h in held[:4]] == [(round(a * 1e7), round(b * 1e7))
                                                    for a, b in inclusion]
    assert [(h["x"], h["y"]) for h in held[4:-1]] == [(round(a * 1e7), round(b * 1e7))
                                                      for a, b in own]
    assert held[-1]["param1"] == 12.5 and all(h["param1"] == len(own) for h in held[4:-1])
    assert report.rally_sent == report.rally_stored == 1 and rally[0]["z"] == 30.0  # int16 m


@pytest.mark.parametrize("refusal", ["count", "bytes"])
def test_small_fence_storage_gets_the_zones_nearest_the_flight(plan_file, tmp_path, capsys,
                                                               refusal):
    """Three squares 200, 400, 600 m east; room for the plan's own zone and one square."""
    def add(plan):
        for east in (600, 200, 400):
            plan["geoFence"]["polygons"].append({"polygon": square(east), "inclusion": False,
                                                 "version": 1})

    path = edited_plan(plan_file, tmp_path, add)
    own = json.loads(plan_file.read_text())["geoFence"]["polygons"][0]["polygon"]
    n0 = len(own)
    # "count": a count over storage/8 is refused; "bytes": the count passes, the packed fence
    # (4 + 2 per polygon + 8 per vertex) does not, refused after the last item
    size = 8 * (n0 + 4) + 8 + 10 if refusal == "count" else 8 * (n0 + 8) + 5
    with FakeVehicle(fence_bytes=size) as vehicle:
        assert main(["upload", path, "--connect", vehicle.url]) == 0
        held = vehicle.items(1)
    captured = capsys.readouterr()
    assert "warning: the vehicle's fence storage holds only 2 of the 4 geofence zones" in \
        captured.err and "2 farthest from the flight are left out" in captured.err
    assert "holds the mission as planned" in captured.out
    assert [(h["x"], h["y"]) for h in held] == [(round(a * 1e7), round(b * 1e7))
                                                for a, b in own + square(200)]


def test_polygon_too_big_for_ardupilot_is_left_out_with_a_warning(plan_file, tmp_path, capsys):
    def add(plan):
        a = np.linspace(0, 2 * np.pi, 300, endpoint=False)
        lon, lat = to_geographic(ORIGIN, 400 + 30 * np.sin(a), 30 * np.cos(a))
        plan["geoFence"]["polygons"].append(
            {"polygon": [[float(p), float(q)] for p, q in zip(lat, lon)], "inclusion": False,
             "version": 1})

    path = edited_plan(plan_file, tmp_path, add)
    with FakeVehicle() as vehicle:
        assert main(["upload", path, "--connect", vehicle.url]) == 0
        held = vehicle.items(1)
    own = json.loads(plan_file.read_text())["geoFence"]["polygons"][0]["polygon"]
    assert len(held) == len(own)
    assert "warning: 1 geofence zone(s) of more than 255 vertices left out" in \
        capsys.readouterr().err


def test_vehicle_without_a_fence_protocol_says_the_mission_went_up(plan_file):
    refusal = (r"rejected the geofence: MAV_MISSION_UNSUPPORTED \(the mission itself was "
               r"uploaded; --no-fence")
    with FakeVehicle() as vehicle:
        vehicle.fence_protocol = False
        with pytest.raises(UploadError, match=refusal):
            upload_plan(plan_file, vehicle.url, timeout_s=2)
        assert vehicle.counts[0] == 1


def test_no_fence_leaves_the_vehicles_fence_alone(plan_file, capsys):
    with FakeVehicle() as vehicle:
        vehicle.fence = [(5003, 500.0, 473769000, 85417000)]
        assert main(["upload", str(plan_file), "--connect", vehicle.url, "--no-fence"]) == 0
        assert vehicle.fence == [(5003, 500.0, 473769000, 85417000)]
        assert vehicle.counts == {0: 1, 1: 0, 2: 0}
    assert "geofence" not in capsys.readouterr().out


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_per_item_on_a_terminal(plan_file, monkeypatch):
    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    with FakeVehicle() as vehicle:
        assert main(["upload", str(plan_file), "--connect", vehicle.url]) == 0
    n = len(read_items(plan_file.read_bytes())[2]) + 1
    shown = term.getvalue()
    assert all(f"\ruploading mission: item {k}/{n}" in shown for k in range(1, n + 1))
    assert f"\rreading back mission: item {n}/{n}\n" in shown
    assert "uploading geofence: item" in shown


def test_error_after_progress_starts_on_its_own_line(plan_file, monkeypatch):
    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    with FakeVehicle(reject={GIMBAL}) as vehicle:
        assert main(["upload", str(plan_file), "--connect", vehicle.url]) == 2
    assert "\ruploading mission: item 2/" in term.getvalue()
    assert "\nerror: the vehicle rejected the mission" in term.getvalue()


def test_no_progress_when_not_a_terminal(plan_file, capsys):
    with FakeVehicle() as vehicle:
        assert main(["upload", str(plan_file), "--connect", vehicle.url]) == 0
    assert "item 1/" not in capsys.readouterr().err


def test_rejected_item_is_reported(plan_file):
    refusal = (r"rejected the mission: MAV_MISSION_UNSUPPORTED at item \d+ "
               r"\(MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW\)")
    with FakeVehicle(reject={GIMBAL}) as vehicle, pytest.raises(UploadError, match=refusal):
        upload_plan(plan_file, vehicle.url, timeout_s=5)


def test_connection_refused_is_a_clear_error(plan_file, capsys):
    url = f"tcp:127.0.0.1:{free_port()}"
    start = time.monotonic()
    assert main(["upload", str(plan_file), "--connect", url, "--timeout", "2"]) == 2
    assert "error: cannot connect to" in capsys.readouterr().err
    assert time.monotonic() - start < 5


def test_silent_peer_times_out(plan_file):
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        url = f"tcp:127.0.0.1:{server.getsockname()[1]}"
        with pytest.raises(UploadError, match="no MAVLink heartbeat"):
            upload_plan(plan_file, url, timeout_s=1)


def test_missing_plan_file(tmp_path):
    with pytest.raises(UploadError, match="cannot read"):
        upload_plan(tmp_path / "none.plan", "tcp:127.0.0.1:1", timeout_s=1)
