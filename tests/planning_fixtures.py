"""Shared helpers for the planner tests: sample scenes planned once, small constructed scenes,
and the checks several test modules make on paths and poses.

Planning a sample scene takes seconds (London and New York much longer), so the ``plans``
fixture in conftest.py hands every test the same :class:`SamplePlans`, which plans each scene
once per session with one :class:`Planner` per scene (later variants of a scene reuse its
caches, as the studio does).
"""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import box

from planner import (
    FlightRequest,
    GeoOrigin,
    Planner,
    PlanResult,
    Pose,
    Role,
    Safety,
    Scene,
    Settings,
    Structure,
    load_scene,
)

SCENES_DIR = Path(__file__).resolve().parents[1] / "scenes"
SYNTHETIC = ("single_tower", "sea_world", "fig1_three_landmarks", "fig2_four_landmarks",
             "city_bay", "sunny_beach")
REAL = ("london", "new_york")  # OSM extracts: tens of seconds each
TERRAIN = ("hill_town",)  # on an elevation model: tested in test_terrain.py


def scene_params(names: tuple[str, ...] = SYNTHETIC + REAL) -> list:
    """pytest params over sample scenes; the real-city ones are marked slow (still run by default)."""
    return [pytest.param(n, marks=pytest.mark.slow) if n in REAL else n for n in names]


@cache
def sample_scene(name: str) -> Scene:
    return load_scene(SCENES_DIR / f"{name}.geojson")


class SamplePlans:
    """Each sample scene planned once; ``planner(name)`` is the Planner that did it."""

    def __init__(self) -> None:
        self._planners: dict[str, Planner] = {}
        self._results: dict[str, PlanResult] = {}

    def planner(self, name: str) -> Planner:
        if name not in self._planners:
            self._planners[name] = Planner()
        return self._planners[name]

    def result(self, name: str) -> PlanResult:
        if name not in self._results:
            self._results[name] = self.planner(name).plan(sample_scene(name))
        return self._results[name]

    def safety(self, name: str) -> Safety:
        return self.planner(name).safety(sample_scene(name))


# ---- constructed scenes -------------------------------------------------------------------

ORIGIN = GeoOrigin(lat=46.948, lon=7.447, alt_m=540.0)


def block(x0: float, y0: float, x1: float, y1: float, height_m: float, name: str,
          landmark: bool = False) -> Structure:
    """A box building; a landmark is its own group."""
    if landmark:
        return Structure(box(x0, y0, x1, y1), height_m, name=name, role=Role.LANDMARK, group=name)
    return Structure(box(x0, y0, x1, y1), height_m, name=name)


def ring_of_blocks(cx: float, cy: float, inner_m: float, height_m: float, name: str,
                   thickness_m: float = 20.0) -> list[Structure]:
    """Four walls enclosing the square of half-side ``inner_m`` around (cx, cy): a courtyard."""
    a, t = inner_m, thickness_m
    return [block(cx - a - t, cy - a - t, cx + a + t, cy - a, height_m, f"{name} south"),
            block(cx - a - t, cy + a, cx + a + t, cy + a + t, height_m, f"{name} north"),
            block(cx - a - t, cy - a, cx - a, cy + a, height_m, f"{name} west"),
            block(cx + a, cy - a, cx + a + t, cy + a, height_m, f"{name} east")]


def constructed_scene(structures: list[Structure], start: tuple[float, float, float] | None = None,
                      end: tuple[float, float, float] | None = None, name: str = "constructed") -> Scene:
    req = FlightRequest(start=Pose(start, 0.0, -15.0) if start else None,
                        end=Pose(end, 0.0, -15.0) if end else None)
    return Scene(tuple(structures), ORIGIN, request=req, settings=Settings(), name=name)


def walled_end_scene() -> Scene:
    """A lone 60 m tower, a start view in the open and an end view inside a courtyard walled
    above the ceiling: the tower can be reached from the start, the end from nowhere."""
    tower = block(-15, -15, 15, 15, 60.0, "Tower", landmark=True)
    courtyard = ring_of_blocks(400.0, 0.0, 60.0, 150.0, "Keep")
    return constructed_scene([tower, *courtyard], start=(-250.0, 40.0, 40.0), end=(400.0, 0.0, 40.0),
                             name="walled end")


def with_request(scene: Scene, **changes) -> Scene:
    return scene.with_request(dataclasses.replace(scene.request, **changes))


# ---- checks -------------------------------------------------------------------------------


def steps_m(positions: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(positions, axis=0), axis=1)


def assert_path_safe(safety: Safety, positions: np.ndarray, what: str) -> None:
    """Every sample flyable and every straight leg between samples clear (exact prism test)."""
    bad = np.flatnonzero(~safety.flyable(positions))
    assert len(bad) == 0, f"{what}: {len(bad)} samples not flyable, first at {positions[bad[0]]}"
    zones = safety.segment_zone_index(positions[:-1], positions[1:])
    hit = np.flatnonzero(zones >= 0)
    assert len(hit) == 0, (f"{what}: leg {hit[0] if len(hit) else ''} enters the no-fly zone of "
                           f"{safety.structures[zones[hit[0]]].label if len(hit) else ''}")


def spacing_excess_m(positions: np.ndarray, max_step_m: float = 1.0) -> float:
    """How far the widest gap between consecutive samples exceeds ``max_step_m`` (<= 0: none)."""
    return float(steps_m(positions).max() - max_step_m)


def assert_view_angles_valid(heading_deg: np.ndarray, tilt_deg: np.ndarray, what: str) -> None:
    assert np.all(np.isfinite(heading_deg)) and np.all(np.isfinite(tilt_deg)), what
    assert heading_deg.min() > -180.0 and heading_deg.max() <= 180.0, \
        f"{what}: heading in [{heading_deg.min():.3f}, {heading_deg.max():.3f}]"
    assert tilt_deg.min() >= -90.0 and tilt_deg.max() <= 0.0, \
        f"{what}: tilt in [{tilt_deg.min():.3f}, {tilt_deg.max():.3f}]"


def angle_diff_deg(a: float | np.ndarray, b: float | np.ndarray) -> np.ndarray:
    """|a - b| on the circle, in degrees."""
    return np.abs((np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0)


def pose_miss(positions: np.ndarray, heading_deg: np.ndarray, tilt_deg: np.ndarray,
              pose: Pose) -> tuple[float, float, float]:
    """(distance m, heading error deg, tilt error deg) at the sample nearest to ``pose``."""
    d = np.linalg.norm(positions - pose.xyz, axis=1)
    i = int(np.argmin(d))
    return float(d[i]), float(angle_diff_deg(heading_deg[i], pose.heading_deg)), \
        float(abs(tilt_deg[i] - pose.tilt_deg))


def azimuth_sweep_deg(positions: np.ndarray, centre: np.ndarray) -> float:
    """Total signed change of the bearing from ``centre`` to the path, unwrapped (degrees)."""
    rel = positions[:, :2] - centre[:2]
    az = np.unwrap(np.arctan2(rel[:, 0], rel[:, 1]))
    return float(np.degrees(az[-1] - az[0]))
