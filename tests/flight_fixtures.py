"""Hand-built scenes and trajectories for the flight, waypoint and export tests.

The real pipeline (moves, transitions, chain) is tested elsewhere; these paths only need to be
smooth, flyable and known: a helix around a box building, a path threading between two towers.
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import box

from planner import Flight, Safety, Trajectory, compute_flight
from planner.scene import GeoOrigin, Role, Scene, Settings, Structure, wrap_heading

ORIGIN = GeoOrigin(lat=47.3769, lon=8.5417, alt_m=408.0)


def box_scene(height_m: float = 40.0, half_m: float = 20.0) -> Scene:
    """One square landmark centred on the origin; its no-fly zone reaches half + r_s = 40 m."""
    tower = Structure(box(-half_m, -half_m, half_m, half_m), height_m, name="Tower",
                      role=Role.LANDMARK, group="Tower")
    return Scene((tower,), ORIGIN, settings=Settings(), name="box")


def two_towers_scene() -> Scene:
    """Two tall towers 120 m apart (zones 40 m wide each) with a 40 m wide gap between them."""
    west = Structure(box(-80, -20, -40, 20), 150.0, name="West", role=Role.OBSTACLE)
    east = Structure(box(40, -20, 80, 20), 150.0, name="East", role=Role.OBSTACLE)
    return Scene((west, east), ORIGIN, settings=Settings(), name="towers")


def look_at(pos: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Compass heading and gimbal tilt (degrees) from each position towards ``target``."""
    d = target - pos
    heading = np.degrees(np.arctan2(d[:, 0], d[:, 1]))
    tilt = np.degrees(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))
    return wrap_heading(heading), np.clip(tilt, -90.0, 0.0)


def helix(radius_m: float = 70.0, z0: float = 30.0, z1: float = 90.0, turns: float = 1.25,
          n: int = 1500) -> Trajectory:
    """An orbit climbing around the box tower, camera on its top; transitions at both ends."""
    a = np.linspace(0.0, 2 * np.pi * turns, n)
    pos = np.column_stack([radius_m * np.sin(a), -radius_m * np.cos(a), np.linspace(z0, z1, n)])
    heading, tilt = look_at(pos, np.array([0.0, 0.0, 20.0]))
    segment = np.where((a > 0.5) & (a < a[-1] - 0.5), "move:Tower", "transition")
    return Trajectory(pos, heading, tilt, segment)


def threading_path(n: int = 800) -> Trajectory:
    """South to north through the gap between the two towers, with a gentle S-bend."""
    y = np.linspace(-200.0, 200.0, n)
    x = 6.0 * np.sin(y / 60.0)
    z = 35.0 + 10.0 * np.cos(y / 100.0)
    pos = np.column_stack([x, y, z])
    heading = wrap_heading(np.degrees(np.arctan2(np.gradient(x), np.gradient(y))))
    tilt = np.full(n, -10.0)
    return Trajectory(pos, heading, tilt, np.full(n, "transition"))


def timed(traj: Trajectory, scene: Scene) -> Flight:
    return compute_flight(traj, scene.settings)


def safety_of(scene: Scene) -> Safety:
    return Safety.of(scene)
