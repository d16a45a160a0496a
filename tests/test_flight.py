"""The time law: every limit holds on the timed samples, measured from positions and times only."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import make_interp_spline

from planner import FlightLimits, PlanningError, RequestError, Trajectory, compute_flight
from planner.scene import Settings, wrap_heading
from tests.flight_fixtures import helix, threading_path

EPS = 1e-6


def assert_within_limits(traj: Trajectory, flight, lim: FlightLimits) -> None:
    """Check the limits from finite differences of the timed samples, not from the solver's caps."""
    t, pos = flight.t_s, traj.positions_m
    dt = np.diff(t)
    ds = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    assert np.all(dt >= 0) and flight.duration_s == pytest.approx(t[-1])
    assert flight.distance_m == pytest.approx(traj.length_m)
    moving = dt > 0
    mean_speed = ds[moving] / dt[moving]
    filming = np.char.startswith(traj.segment.astype(str), "move:")
    cruise = np.where(filming[:-1] | filming[1:], lim.move_speed_m_s, lim.transition_speed_m_s)
    assert np.all(mean_speed <= cruise[moving] + EPS)
    v = flight.speed_m_s
    assert v[0] == 0 and v[-1] == 0
    assert np.all(v[:-1][ds > 0] <= cruise[ds > 0] + EPS)
    # Constant acceleration between samples: |v1^2 - v0^2| / (2 ds) is the acceleration.
    with np.errstate(divide="ignore", invalid="ignore"):
        accel = np.abs(v[1:] ** 2 - v[:-1] ** 2) / (2 * ds)
    assert np.all(accel[ds > 1e-9] <= lim.accel_m_s2 + 1e-6)
    # The drone takes (v0 + v1) / 2 over each step, consistent with the timestamps.
    assert np.allclose(((v[:-1] + v[1:]) / 2 * dt)[moving], ds[moving], rtol=1e-9, atol=1e-9)
    yaw = np.abs(wrap_heading(np.diff(traj.heading_deg)))
    assert np.all(yaw[moving] / dt[moving] <= lim.yaw_rate_deg_s + EPS)
    tilt = np.abs(np.diff(traj.tilt_deg))
    assert np.all(tilt[moving] / dt[moving] <= lim.gimbal_rate_deg_s + EPS)
    dz = np.diff(pos[:, 2])[moving] / dt[moving]
    assert dz.max() <= lim.climb_speed_m_s + EPS and -dz.min() <= lim.descent_speed_m_s + EPS


@pytest.mark.parametrize("make", [helix, threading_path])
def test_limits_hold_on_test_paths(make):
    traj = make()
    flight = compute_flight(traj, Settings())
    assert_within_limits(traj, flight, flight.limits)
    assert flight.trajectory.t_s is flight.t_s and len(flight.t_s) == len(traj)
    assert flight.warnings == ()


def test_curves_slow_the_drone_to_the_lateral_limit():
    """A flat circle of radius R: v <= sqrt(a_lat R), and the cruise speed is reached elsewhere."""
    radius = 15.0
    a = np.linspace(0, 2 * np.pi, 800)
    pos = np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full_like(a, 40.0)])
    straight = np.column_stack([np.full(300, radius), np.linspace(-300, -1, 300),
                                np.full(300, 40.0)])
    pos = np.vstack([straight, pos])
    n = len(pos)
    traj = Trajectory(pos, np.zeros(n), np.zeros(n), np.full(n, "transition"))
    lim = FlightLimits(yaw_rate_deg_s=1e6)
    flight = compute_flight(traj, Settings(), lim)
    on_circle = flight.speed_m_s[310:-80]  # before braking to the final hover
    assert on_circle.max() <= np.sqrt(lim.lateral_accel_m_s2 * radius) * (1 + 1e-3)
    assert on_circle.min() > 0.9 * np.sqrt(lim.lateral_accel_m_s2 * radius)
    assert flight.speed_m_s[:300].max() == pytest.approx(lim.transition_speed_m_s)


def test_rotation_on_the_spot_takes_time():
    """A pan with no movement: the drone stops, turns at the yaw rate, and goes on."""
    y = np.r_[np.linspace(0, 50, 100), np.full(60, 50.0), np.linspace(50, 100, 100)]
    heading = np.r_[np.zeros(100), np.linspace(0, 90, 60), np.full(100, 90.0)]
    pos = np.column_stack([np.zeros_like(y), y, np.full_like(y, 30.0)])
    traj = Trajectory(pos, heading, np.zeros_like(y), np.full(len(y), "move:A"))
    lim = FlightLimits()
    flight = compute_flight(traj, Settings(), lim)
    assert_within_limits(traj, flight, lim)
    pan = flight.t_s[159] - flight.t_s[100]
    assert pan == pytest.approx(90.0 / lim.yaw_rate_deg_s, rel=1e-6)
    assert np.all(flight.speed_m_s[99:161] == 0)


def test_settings_speeds_are_the_default_limits():
    traj = helix()
    flight = compute_flight(traj, Settings(move_speed_m_s=3.0, transition_speed_m_s=4.0))
    assert flight.limits.move_speed_m_s == 3.0 and flight.limits.transition_speed_m_s == 4.0
    assert flight.speed_m_s.max() <= 4.0 + EPS
    slow = compute_flight(traj, Settings(),
                          FlightLimits(move_speed_m_s=2.0, transition_speed_m_s=2.0))
    assert slow.duration_s > flight.duration_s


def test_battery_budget_warning():
    traj = threading_path()
    flight = compute_flight(traj, Settings(), FlightLimits(battery_budget_min=1.0))
    assert flight.airborne_s > flight.duration_s > 30
    assert any("battery budget" in w for w in flight.warnings)


def test_bad_input_is_refused():
    with pytest.raises(RequestError, match="accel_m_s2"):
        FlightLimits(accel_m_s2=0.0)
    with pytest.raises(RequestError, match="yaw_rate"):
        FlightLimits(yaw_rate_deg_s=float("nan"))
    traj = helix(n=50)
    bad = Trajectory(traj.positions_m.copy(), traj.heading_deg, traj.tilt_deg, traj.segment)
    bad.positions_m[10, 2] = np.nan
    with pytest.raises(PlanningError, match="NaN"):
        compute_flight(bad, Settings())
    with pytest.raises(PlanningError, match="two samples"):
        compute_flight(Trajectory(np.zeros((1, 3)), np.zeros(1), np.zeros(1), np.array(["move:A"])),
                       Settings())


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(-200, 200), st.floats(-200, 200), st.floats(25, 110),
                          st.floats(-180, 180), st.floats(-90, 0)), min_size=4, max_size=8),
       st.floats(0.5, 4.0), st.floats(5.0, 90.0))
def test_limits_hold_on_random_smooth_paths(controls, accel, yaw_rate):
    c = np.array(controls)
    u = np.linspace(0, 1, len(c))
    s = np.linspace(0, 1, 400)
    pos = make_interp_spline(u, c[:, :3], k=3)(s)
    heading = wrap_heading(make_interp_spline(u, np.unwrap(c[:, 3], period=360), k=3)(s))
    tilt = np.clip(make_interp_spline(u, c[:, 4], k=3)(s), -90, 0)
    segment = np.where(s < 0.5, "move:A", "transition")
    traj = Trajectory(pos, heading, tilt, segment)
    lim = FlightLimits(accel_m_s2=accel, yaw_rate_deg_s=yaw_rate)
    assert_within_limits(traj, compute_flight(traj, Settings(), lim), lim)


def test_the_speed_profile_is_numpys_forward_backward_pass_bit_for_bit():
    """The acceleration-limited profile (worked in Python floats) is what the pass over numpy
    scalars gives, to the bit, with infinite caps and zero-length steps; it stays under the caps
    and changes v^2 by at most 2 a ds per step."""
    from planner.flight.timelaw import _accel_limited

    rng = np.random.default_rng(11)
    for trial in range(200):
        n = int(rng.integers(2, 300))
        cap = rng.uniform(0.0, 15.0, n)
        cap[rng.random(n) < 0.3] = np.inf
        cap[0] = cap[-1] = 0.0
        ds = rng.choice([0.0, 0.5, rng.uniform(0.0, 3.0)], n - 1)
        accel = float(rng.uniform(0.5, 4.0))
        want = cap.copy()
        for i in range(len(ds)):
            want[i + 1] = min(want[i + 1], np.sqrt(want[i] ** 2 + 2.0 * accel * ds[i]))
        for i in range(len(ds) - 1, -1, -1):
            want[i] = min(want[i], np.sqrt(want[i + 1] ** 2 + 2.0 * accel * ds[i]))
        got = _accel_limited(cap, ds, accel)
        assert got.dtype == np.float64 and got.tobytes() == want.tobytes()
        assert (got <= cap).all() and (np.abs(np.diff(got ** 2)) <= 2.0 * accel * ds + 1e-9).all()
