"""Waypoint sampling: legs close to the smooth path, clear of the no-fly zones, within limits."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from shapely.geometry import box

from planner import PlanningError, RequestError, Safety, Trajectory, compute_flight, to_local
from planner.export.gate import FlownPath, UnsafeMissionError, check_flown_path
from planner.flight.waypoints import (
    FENCE_VERTEX_BUDGET,
    MIN_SPACING_M,
    SPEED_RANGE_M_S,
    Mission,
    sample_waypoints,
)
from planner.scene import Role, Scene, Settings, Structure, wrap_heading
from tests.flight_fixtures import ORIGIN, box_scene, helix, look_at, threading_path, two_towers_scene


def shot_indices(m: Mission, traj: Trajectory) -> np.ndarray:
    """Trajectory sample of each filmed waypoint (waypoints are samples, snapped to ~1 mm)."""
    dist, idx = cKDTree(traj.positions_m).query(m.xyz[m.shot])
    assert dist.max() < 0.01
    return idx


def assert_legs_follow(m: Mission, traj: Trajectory, tol_m: float, tol_deg: float) -> None:
    """Every sample between two filmed waypoints is within tolerance of their straight leg."""
    idx = shot_indices(m, traj)
    assert np.all(np.diff(idx) > 0)
    pos, s = traj.positions_m, traj.arc_length()
    for a, b in zip(idx[:-1], idx[1:]):
        p0, chord = pos[a], pos[b] - pos[a]
        q = pos[a:b + 1] - p0
        u = np.clip(q @ chord / (chord @ chord), 0, 1)
        assert np.linalg.norm(q - u[:, None] * chord, axis=1).max() <= tol_m + 0.01
        f = (s[a:b + 1] - s[a]) / (s[b] - s[a])
        lerp = traj.heading_deg[a] + f * wrap_heading(traj.heading_deg[b] - traj.heading_deg[a])
        assert np.abs(wrap_heading(traj.heading_deg[a:b + 1] - lerp)).max() <= tol_deg + 1e-6
        tilt = traj.tilt_deg[a] + f * (traj.tilt_deg[b] - traj.tilt_deg[a])
        assert np.abs(traj.tilt_deg[a:b + 1] - tilt).max() <= tol_deg + 1e-6


def assert_flyable(m: Mission, safety: Safety) -> None:
    assert safety.polyline_clear(m.xyz)
    spacing = np.linalg.norm(np.diff(m.xyz, axis=0), axis=1)
    assert spacing.min() >= MIN_SPACING_M
    assert np.all(np.diff(m.t_s) > 0)
    assert m.speed_m_s.min() >= SPEED_RANGE_M_S[0] and m.speed_m_s.max() <= SPEED_RANGE_M_S[1]
    path = FlownPath((m.home_lon, m.home_lat), np.column_stack([m.lon, m.lat, m.z]), m.returns_home)
    check_flown_path(path, safety, m.origin, m.name)


@pytest.mark.parametrize("scene, make", [(box_scene(), helix),
                                         (two_towers_scene(), threading_path)])
def test_legs_within_tolerance_and_clear(scene, make):
    traj = make()
    flight = compute_flight(traj, scene.settings)
    safety = Safety.of(scene)
    (m,) = sample_waypoints(flight, safety, ORIGIN, target="mavlink")
    assert_legs_follow(m, traj, 1.0, 5.0)
    assert_flyable(m, safety)
    assert m.returns_home and m.warnings == ()
    assert m.shot[0]  # take-off below the first view
    assert len(m) < len(traj) / 10


def test_tighter_tolerance_gives_more_waypoints():
    scene, traj = box_scene(), helix()
    flight = compute_flight(traj, scene.settings)
    safety = Safety.of(scene)
    (loose,) = sample_waypoints(flight, safety, ORIGIN, tolerance_m=3.0, angle_tolerance_deg=15)
    (tight,) = sample_waypoints(flight, safety, ORIGIN, tolerance_m=0.3, angle_tolerance_deg=2)
    assert len(tight) > len(loose)
    assert_legs_follow(tight, traj, 0.3, 2.0)


def test_legs_hugging_a_zone_are_split_until_clear():
    """An orbit just outside a round zone: long chords would cut into it, so legs get split."""
    mast = Structure(box(-1, -1, 1, 1), 60.0, name="Mast", role=Role.LANDMARK, group="Mast")
    scene = Scene((mast,), ORIGIN, settings=Settings())
    safety = Safety.of(scene)
    radius = 24.0  # the zone reaches about 1.4 + 20 m from the centre
    a = np.linspace(0, 2 * np.pi, 2000)
    pos = np.column_stack([radius * np.sin(a), -radius * np.cos(a), np.full_like(a, 40.0)])
    heading, tilt = look_at(pos, np.array([0.0, 0.0, 30.0]))
    traj = Trajectory(pos, heading, tilt, np.full(len(a), "move:Mast"))
    flight = compute_flight(traj, scene.settings)
    (m,) = sample_waypoints(flight, safety, ORIGIN, tolerance_m=30.0, angle_tolerance_deg=180.0)
    assert_flyable(m, safety)
    assert len(m) > 8  # tolerance alone would allow a handful of waypoints


def test_dji_and_litchi_limit_widens_then_splits():
    """A long wiggly flight needs too many waypoints for one 99-waypoint DJI or Litchi mission."""
    scene = Scene((), ORIGIN, settings=Settings())
    safety = Safety.of(scene)
    y = np.linspace(0, 2000, 8000)
    pos = np.column_stack([15 * np.sin(y / 12), y, 40 + 5 * np.sin(y / 30)])
    heading = wrap_heading(np.degrees(np.arctan2(np.gradient(pos[:, 0]), np.gradient(y))))
    traj = Trajectory(pos, heading, np.full(len(y), -20.0), np.full(len(y), "move:A"))
    flight = compute_flight(traj, scene.settings)
    plenty = sample_waypoints(flight, safety, ORIGIN, target="mavlink")
    assert len(plenty) == 1 and len(plenty[0]) > 99

    assert len(sample_waypoints(flight, safety, ORIGIN, target="litchi")) > 1
    missions = sample_waypoints(flight, safety, ORIGIN, target="dji", name="long")
    assert len(missions) > 1 and all(len(m) <= 99 for m in missions)
    count = len(missions)
    assert [m.name for m in missions] == [f"long-{i + 1}of{count}" for i in range(count)]
    assert "split into" in missions[0].warnings[0]
    for m in missions:
        assert_flyable(m, safety)
        assert_legs_follow(m, traj, 1.0, 5.0)
        assert m.returns_home
    for a, b in zip(missions[:-1], missions[1:]):  # consecutive missions share their boundary view
        assert np.allclose(a.xyz[a.shot][-1], b.xyz[b.shot][0])

    widened = sample_waypoints(flight, safety, ORIGIN, target="dji",
                               max_waypoints=len(plenty[0]) - 5)
    assert len(widened) == 1 and "widened" in widened[0].warnings[0]


def test_take_off_elsewhere_flies_over_the_building():
    scene, traj = box_scene(height_m=40.0), helix()
    safety = Safety.of(scene)
    flight = compute_flight(traj, scene.settings)
    (m,) = sample_waypoints(flight, safety, ORIGIN, home_xy=(0.0, 150.0))
    assert not m.shot[0] and not m.shot[-1]
    first_shot = m.record_start
    assert first_shot == 2  # climb at home, then level over the tower, then down to the view
    assert m.z[0] >= 40 + 20 + 1  # above the tower's zone
    assert np.allclose(m.xyz[0, :2], (0.0, 150.0), atol=0.01)
    assert_flyable(m, safety)
    assert len(m.geofence) == 0  # the flight crosses the tower's zone, above it


def test_unreachable_and_unsafe_requests():
    towers = two_towers_scene()
    safety = Safety.of(towers)
    flight = compute_flight(threading_path(), towers.settings)
    with pytest.raises(PlanningError, match="take-off point"):
        sample_waypoints(flight, safety, ORIGIN, home_xy=(-60.0, 0.0))  # inside West's zone
    with pytest.raises(PlanningError, match="ceiling"):
        sample_waypoints(flight, safety, ORIGIN, home_xy=(-60.0, 150.0))  # behind West (170 m zone)
    box_safety = Safety.of(box_scene())
    with pytest.raises(PlanningError, match="no-fly zone of Tower"):
        sample_waypoints(flight, box_safety, ORIGIN)  # the path runs through the box tower
    with pytest.raises(RequestError, match="target"):
        sample_waypoints(flight, safety, ORIGIN, target="mavic")


def test_no_way_home_ends_hovering_with_a_warning():
    """The flight ends between the towers; the way home crosses West, taller than the ceiling, and
    a shed, which the warning does not blame."""
    towers = two_towers_scene()
    towers = towers.with_structures(towers.structures + (Structure(box(-125, -5, -115, 5), 8.0, name="Shed"),))
    safety = Safety.of(towers)
    east = np.column_stack([np.linspace(-150, 0, 300), np.full(300, -60.0), np.full(300, 40.0)])
    north = np.column_stack([np.zeros(200), np.linspace(-59.5, 0, 200), np.full(200, 40.0)])
    pos = np.vstack([east, north])
    n = len(pos)
    traj = Trajectory(pos, np.zeros(n), np.full(n, -10.0), np.full(n, "transition"))
    (m,) = sample_waypoints(compute_flight(traj, towers.settings), safety, ORIGIN,
                            home_xy=(-150.0, 0.0))
    assert not m.returns_home and m.shot[-1]
    (warning,) = [w for w in m.warnings if "fly home by hand" in w]
    assert "West" in warning and "Shed" not in warning, warning
    assert_flyable(m, safety)
    path = FlownPath((m.home_lon, m.home_lat), np.column_stack([m.lon, m.lat, m.z]), True)
    with pytest.raises(UnsafeMissionError, match="return home crosses the no-fly zone of West"):
        check_flown_path(path, safety, m.origin, m.name)


def test_geofence_keeps_the_nearest_zones_within_the_vertex_budget():
    """A street lined with buildings: the fence holds the closest ones, within autopilot storage."""
    houses = tuple(Structure(box(x - 5, y - 5, x + 5, y + 5), 15.0, name=f"house {x}/{y}")
                   for x in (-44.0, 44.0, -60.0) for y in np.arange(-200.0, 201.0, 15.0))
    scene = Scene(houses, ORIGIN, settings=Settings())
    safety = Safety.of(scene)
    y = np.linspace(-200, 200, 400)
    pos = np.column_stack([np.zeros_like(y), y, np.full_like(y, 30.0)])
    traj = Trajectory(pos, np.zeros_like(y), np.full_like(y, -10.0), np.full(len(y), "move:A"))
    (m,) = sample_waypoints(compute_flight(traj, scene.settings), safety, ORIGIN)
    assert 0 < sum(len(r) for r in m.geofence) <= FENCE_VERTEX_BUDGET
    assert any("left out to fit autopilot fence storage" in w for w in m.warnings)
    x, _ = to_local(ORIGIN, np.concatenate(m.geofence)[:, 0], np.concatenate(m.geofence)[:, 1])
    assert np.abs(x).min() > 15 and np.abs(x).max() < 44 + 5 + 21  # the street-side rows only
