"""The time law along a camera trajectory: when the drone is where (DESIGN §8).

The paper flew at one constant speed. A real drone also has to slow down in curves, cannot climb,
descend, yaw or tilt its gimbal arbitrarily fast, and accelerates gradually. So each sample gets a
speed cap from all of those limits and a forward-backward pass over the arc-length samples then
limits acceleration and deceleration (the classic time-optimal profile along a fixed path), starting
and ending at rest.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from planner.errors import PlanningError, RequestError
from planner.flight.trajectory import Trajectory
from planner.scene import Settings, wrap_heading


@dataclass(frozen=True)
class FlightLimits:
    """Kinematic limits of the flight; every field can be set.

    Defaults are cinematic values inside the envelope of a DJI Phantom 4 Pro in P-mode (spec sheet:
    14 m/s, climb 5 m/s, descent 3 m/s, yaw 150 deg/s, gimbal pitch 90 deg/s, about 30 min of
    flight): slow yaw and gimbal rates keep the footage calm, 2 m/s^2 keeps starts and stops soft.
    """

    move_speed_m_s: float = 6.0  # cruise speed while filming a landmark
    transition_speed_m_s: float = 10.0  # cruise speed between landmarks
    accel_m_s2: float = 2.0  # along the path, speeding up and slowing down
    lateral_accel_m_s2: float = 2.0  # v^2 * curvature in curves
    climb_speed_m_s: float = 5.0
    descent_speed_m_s: float = 3.0
    yaw_rate_deg_s: float = 30.0
    gimbal_rate_deg_s: float = 30.0
    battery_budget_min: float = 25.0  # usable flight time per battery, with reserve

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (np.isfinite(value) and value > 0):
                raise RequestError(f"flight limit {f.name} must be a positive number, "
                                   f"not {value!r}")

    @classmethod
    def from_settings(cls, settings: Settings, **overrides: float) -> FlightLimits:
        """Defaults with the scene's move and transition speeds."""
        speeds = {"move_speed_m_s": settings.move_speed_m_s,
                  "transition_speed_m_s": settings.transition_speed_m_s}
        return cls(**{**speeds, **overrides})


@dataclass(frozen=True, eq=False)
class Flight:
    """A trajectory with its time law and what a pilot wants to know about it."""

    trajectory: Trajectory  # with t_s filled in
    speed_m_s: np.ndarray  # (N,) speed along the path at each sample
    limits: FlightLimits
    duration_s: float  # from the first to the last sample
    distance_m: float
    airborne_s: float  # estimate including take-off below the start and the way back: battery
    warnings: tuple[str, ...] = ()

    @property
    def t_s(self) -> np.ndarray:
        return self.trajectory.t_s


def compute_flight(traj: Trajectory, settings: Settings,
                   limits: FlightLimits | None = None) -> Flight:
    """Time the trajectory within ``limits`` (default: :meth:`FlightLimits.from_settings`)."""
    lim = limits or FlightLimits.from_settings(settings)
    pos = np.asarray(traj.positions_m, dtype=float).reshape(-1, 3)
    heading = np.asarray(traj.heading_deg, dtype=float)
    tilt = np.asarray(traj.tilt_deg, dtype=float)
    if len(pos) < 2:
        raise PlanningError("the trajectory needs at least two samples to be flown")
    if not (np.isfinite(pos).all() and np.isfinite(heading).all() and np.isfinite(tilt).all()):
        raise PlanningError("the trajectory contains NaN or infinite values")

    step = np.diff(pos, axis=0)
    ds = np.linalg.norm(step, axis=1)
    dyaw = np.abs(wrap_heading(np.diff(heading)))
    dtilt = np.abs(np.diff(tilt))
    cap = _sample_caps(pos, ds, step[:, 2], dyaw, dtilt, np.asarray(traj.segment), lim)
    v = _accel_limited(cap, ds, lim.accel_m_s2)

    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.where(ds > 0, 2.0 * ds / (v[:-1] + v[1:]), 0.0)
    # Rotating on the spot (no distance) still takes time.
    dt = np.maximum.reduce([dt, dyaw / lim.yaw_rate_deg_s, dtilt / lim.gimbal_rate_deg_s])
    t = np.concatenate([[0.0], np.cumsum(dt)])

    duration, distance = float(t[-1]), float(ds.sum())
    airborne = duration + _overhead_s(pos, lim)
    warnings = []
    if airborne > lim.battery_budget_min * 60.0:
        warnings.append(
            f"the flight needs about {airborne / 60:.1f} min in the air (with take-off and the way "
            f"back), more than the {lim.battery_budget_min:g} min battery budget: plan fewer "
            "landmarks or fly it as several missions")
    return Flight(dataclasses.replace(traj, t_s=t), v, lim, duration, distance, airborne,
                  tuple(warnings))


def _sample_caps(pos: np.ndarray, ds: np.ndarray, dz: np.ndarray, dyaw: np.ndarray,
                 dtilt: np.ndarray, segment: np.ndarray, lim: FlightLimits) -> np.ndarray:
    """Highest allowed speed at each sample, from its two adjacent segments and the curvature.

    A segment's cap bounds both its end speeds, so the mean speed over it (and hence its yaw,
    gimbal and vertical rates) respects the limits too.
    """
    moving = np.char.startswith(segment.astype(str), "move:")
    filming = moving[:-1] | moving[1:]
    seg_cap = np.where(filming, lim.move_speed_m_s, lim.transition_speed_m_s)
    with np.errstate(divide="ignore", invalid="ignore"):
        for rate, change in ((lim.yaw_rate_deg_s, dyaw), (lim.gimbal_rate_deg_s, dtilt),
                             (lim.climb_speed_m_s, np.maximum(dz, 0.0)),
                             (lim.descent_speed_m_s, np.maximum(-dz, 0.0))):
            seg_cap = np.minimum(seg_cap, np.where(change > 0, rate * ds / change, np.inf))
    cap = np.full(len(pos), np.inf)
    cap[:-1] = seg_cap
    cap[1:] = np.minimum(cap[1:], seg_cap)
    kappa = curvature(pos)
    with np.errstate(divide="ignore"):
        cap = np.minimum(cap, np.sqrt(lim.lateral_accel_m_s2 / kappa))
    cap[0] = cap[-1] = 0.0  # take off from and come back to a hover
    return cap


def curvature(pos: np.ndarray) -> np.ndarray:
    """Menger curvature (1/m) at each sample from its neighbours; 0 at the ends (N,).

    Four times the triangle area over the product of its sides: 1/R of the circle through
    three consecutive samples.
    """
    pos = np.asarray(pos, dtype=float).reshape(-1, 3)
    out = np.zeros(len(pos))
    if len(pos) < 3:
        return out
    a, b = pos[1:-1] - pos[:-2], pos[2:] - pos[1:-1]
    sides = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) * np.linalg.norm(a + b, axis=1)
    twice_area = np.linalg.norm(np.cross(a, b), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        out[1:-1] = np.where(sides > 0, 2.0 * twice_area / sides, 0.0)
    return out


def _accel_limited(cap: np.ndarray, ds: np.ndarray, accel: float) -> np.ndarray:
    """Largest speed profile under ``cap`` with |d(v^2)/ds| <= 2 a (forward, then backward)."""
    # sequential passes in Python floats (numpy's calls on scalars cost microseconds a sample);
    # ** 2 and sqrt are the C library's pow and sqrt, as numpy's on scalars: the same bits
    v, gain, sqrt = cap.tolist(), (2.0 * accel * np.asarray(ds, dtype=float)).tolist(), math.sqrt
    for i, g in enumerate(gain):
        reach = sqrt(v[i] ** 2 + g)
        if reach < v[i + 1]:
            v[i + 1] = reach
    for i in range(len(gain) - 1, -1, -1):
        reach = sqrt(v[i + 1] ** 2 + gain[i])
        if reach < v[i]:
            v[i] = reach
    return np.array(v)


def _overhead_s(pos: np.ndarray, lim: FlightLimits) -> float:
    """Time to climb to the start from the ground below it, fly back there and land."""
    back = float(np.linalg.norm(pos[-1, :2] - pos[0, :2]))
    return (max(pos[0, 2], 0.0) / lim.climb_speed_m_s + back / lim.transition_speed_m_s
            + max(pos[-1, 2], 0.0) / lim.descent_speed_m_s)
