"""``flyby upload`` against a MAVLink vehicle simulated in the test, on loopback."""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil

from app.cli import main
from app.upload import UploadError, upload_plan
from planner.export import export_mission
from planner.export.qgc_plan import read_items
from planner.flight.timelaw import compute_flight
from planner.flight.waypoints import sample_waypoints
from planner.safety import Safety
from tests.flight_fixtures import ORIGIN, box_scene, helix

MAV = mavutil.mavlink


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeVehicle(threading.Thread):
    """A vehicle's side of the MAVLink mission protocol: stores what it is sent, sends it back.

    ``reject`` holds commands it refuses with MAV_MISSION_UNSUPPORTED (ArduPilot aborts the whole
    upload on the first refused item); ``tamper`` changes an item's altitude as it is stored.
    """

    def __init__(self, reject: set[int] = frozenset(), tamper: int | None = None):
        super().__init__(daemon=True)
        port = free_port()
        self.url = f"tcp:127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(f"tcpin:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.reject, self.tamper = reject, tamper
        self.stored: list = []
        self.halt = threading.Event()

    def run(self) -> None:
        incoming, expected, last_beat = None, 0, 0.0
        while not self.halt.is_set():
            if time.monotonic() - last_beat > 0.3:
                self.conn.mav.heartbeat_send(MAV.MAV_TYPE_QUADROTOR,
                                             MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                             MAV.MAV_STATE_STANDBY)
                last_beat = time.monotonic()
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            kind = msg.get_type() if msg is not None else None
            if kind == "MISSION_COUNT":
                incoming, expected = [], msg.count
                self.conn.mav.mission_request_int_send(255, 190, 0)
            elif kind == "MISSION_ITEM_INT" and incoming is not None:
                if msg.command in self.reject:
                    self.conn.mav.mission_ack_send(255, 190, MAV.MAV_MISSION_UNSUPPORTED)
                    incoming = None
                    continue
                if msg.seq == self.tamper:
                    msg.z += 25.0
                incoming.append(msg)
                if len(incoming) < expected:
                    self.conn.mav.mission_request_int_send(255, 190, len(incoming))
                else:
                    self.stored, incoming = incoming, None
                    self.conn.mav.mission_ack_send(255, 190, MAV.MAV_MISSION_ACCEPTED)
            elif kind == "MISSION_REQUEST_LIST":
                self.conn.mav.mission_count_send(255, 190, len(self.stored))
            elif kind == "MISSION_REQUEST_INT" and msg.seq < len(self.stored):
                m = self.stored[msg.seq]
                self.conn.mav.mission_item_int_send(255, 190, m.seq, m.frame, m.command, m.current,
                                                    m.autocontinue, m.param1, m.param2, m.param3,
                                                    m.param4, m.x, m.y, m.z)

    def __enter__(self) -> FakeVehicle:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.halt.set()
        self.join(timeout=5)
        self.conn.close()


@pytest.fixture(scope="module")
def plan_file(tmp_path_factory):
    scene = box_scene()
    safety = Safety.of(scene)
    (m,) = sample_waypoints(compute_flight(helix(), scene.settings), safety, ORIGIN, target="dji")
    path = tmp_path_factory.mktemp("upload") / "helix.plan"
    path.write_bytes(export_mission(m, "plan", safety))
    return path


def test_upload_stores_the_mission_and_reads_it_back(plan_file):
    with FakeVehicle() as vehicle:
        report = upload_plan(plan_file, vehicle.url, timeout_s=5)
    (lat, lon, _), _, items = read_items(plan_file.read_bytes())
    assert report.mismatches == () and report.sent == report.stored == len(items) + 1
    stored = vehicle.stored
    assert stored[0].command == 16 and stored[0].frame == 0  # planned home as item 0 (ArduPilot)
    assert stored[0].x == round(lat * 1e7) and stored[0].y == round(lon * 1e7)
    assert [s.command for s in stored[1:]] == [it.command for it in items]
    for s, it in zip(stored[1:], items):
        if it.command == 16:
            assert (s.x, s.y) == (round(it.params[4] * 1e7), round(it.params[5] * 1e7))
            assert s.z == pytest.approx(it.params[6], abs=1e-3)
        assert np.isfinite([s.param1, s.param2, s.param3, s.param4]).all()
        if it.command == 1000:  # gimbal flags travel raw in x for MAV_FRAME_MISSION
            assert s.x == 12 and s.param1 == pytest.approx(it.params[0], abs=1e-4)


def test_rejected_item_is_reported(plan_file):
    with FakeVehicle(reject={MAV.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW}) as vehicle:
        with pytest.raises(UploadError, match=r"rejected the mission: MAV_MISSION_UNSUPPORTED at "
                                              r"item \d+ \(MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW\)"):
            upload_plan(plan_file, vehicle.url, timeout_s=5)


def test_changed_item_is_a_mismatch(plan_file, capsys):
    with FakeVehicle(tamper=5) as vehicle:
        assert main(["upload", str(plan_file), "--connect", vehicle.url]) == 1
    out = capsys.readouterr().out
    assert "mismatch: item 5" in out and "check it before flying" in out


def test_cli_upload_succeeds(plan_file, capsys):
    with FakeVehicle() as vehicle:
        assert main(["upload", str(plan_file), "--connect", vehicle.url]) == 0
    assert "holds the mission as planned" in capsys.readouterr().out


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
