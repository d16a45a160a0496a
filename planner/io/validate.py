"""Checks every reader runs on a finished Scene, so that a bad file fails whole and never half-loads.

Format-specific problems (unreadable JSON, a broken tag) are caught by the readers, which know
the feature numbers; what is checked here is what any scene must satisfy, whatever its source.
"""

from __future__ import annotations

import math

import numpy as np

from planner.errors import SceneError
from planner.io.footprints import MIN_AREA_M2
from planner.safety import Safety
from planner.scene import Pose, Role, Scene, Settings

MAX_EXTENT_M = 20_000.0  # DESIGN §3: wider scenes are errors


def validate_scene(scene: Scene, path: str) -> None:
    """Raise a SceneError naming ``path`` unless structures, settings and request are all sound."""
    _check_structures(scene, path)
    _check_settings(scene.settings, path)
    validate_request(scene, path)


def validate_request(scene: Scene, path: str) -> None:
    """Raise a SceneError unless order, key views, start and end make a request the planner can fly."""
    names = [lm.name for lm in scene.landmarks]
    order = scene.request.order
    if order is not None:
        _check_order(order, names, path)
    for i, kv in enumerate(scene.request.keyviews, start=1):
        if kv.landmark not in names:
            known = ", ".join(names) or "none"
            raise SceneError(f'unknown landmark "{kv.landmark}" (landmarks in this scene: {known})',
                             path=path, feature=f"key view {i}")
    views = _views(scene)
    if not views:
        return
    safety = Safety.of(scene)
    points = np.array([pose.position for _, pose in views])
    zone = safety.zone_index(points)
    for (label, pose), z in zip(views, zone):
        problem = _view_problem(pose, safety, int(z))
        if problem:
            raise SceneError(problem, path=path, feature=label)


def _views(scene: Scene) -> list[tuple[str, Pose]]:
    req = scene.request
    views = [(f"{which} view", pose) for which, pose in (("start", req.start), ("end", req.end)) if pose]
    views += [(f"key view {i}", kv.pose) for i, kv in enumerate(req.keyviews, start=1)]
    return views


def _view_problem(pose: Pose, safety: Safety, zone: int) -> str | None:
    x, y, z = pose.position
    if not all(math.isfinite(v) for v in (x, y, z, pose.heading_deg, pose.tilt_deg)):
        return "position, heading and tilt must be finite numbers"
    if not -90.0 <= pose.tilt_deg <= 0.0:
        return f"tilt {pose.tilt_deg:g} deg is outside the gimbal range [-90, 0]"
    if safety.terrain is not None:
        if safety.out_of_altitude(pose.xyz[None])[0]:
            return f"is {safety.altitude_problem(pose.xyz)}"
    elif z < safety.floor_m:
        return f"altitude {z:g} m is below the lowest flight altitude ({safety.floor_m:g} m)"
    elif z > safety.ceiling_m:
        return f"altitude {z:g} m is above the ceiling ({safety.ceiling_m:g} m)"
    if zone >= 0:
        s = safety.structures[zone]
        return (f"is inside the no-fly zone of {s.label} (closer than {safety.radius_m:g} m "
                f"and below {s.height_m + safety.radius_m:g} m)")
    return None


def _check_order(order: tuple[str, ...], names: list[str], path: str) -> None:
    known = ", ".join(names) or "none"
    for name in order:
        if name not in names:
            raise SceneError(f'unknown landmark "{name}" in the visiting order '
                             f"(landmarks in this scene: {known})", path=path, feature="order")
    repeated = sorted({n for n in order if order.count(n) > 1})
    if repeated:
        raise SceneError(f"the visiting order lists {', '.join(repeated)} more than once",
                         path=path, feature="order")
    missing = [n for n in names if n not in order]
    if missing:
        raise SceneError(f"the visiting order leaves out {', '.join(missing)}; list every landmark "
                         "or give no order", path=path, feature="order")


def _check_structures(scene: Scene, path: str) -> None:
    if not any(s.role is not Role.IGNORED for s in scene.structures):
        raise SceneError("the scene has no buildings", path=path)
    for s in scene.structures:
        height, base = s.own_height_m, s.own_base_m
        if not (math.isfinite(height) and height >= 0):
            raise SceneError(f"height must be a length >= 0 m (got {height:g})",
                             path=path, feature=s.label)
        if not (math.isfinite(base) and 0 <= base <= height):
            raise SceneError(f"base {base:g} m must lie between 0 and the height "
                             f"({height:g} m)", path=path, feature=s.label)
    for lm in scene.landmarks:
        if scene.landmark_footprint(lm.name).area < MIN_AREA_M2:
            raise SceneError("landmark footprint has zero area", path=path, feature=lm.name)
    _check_extent(scene, path)


def _check_extent(scene: Scene, path: str) -> None:
    xy = [scene.extent[:2], scene.extent[2:]] + [pose.position[:2] for _, pose in _views(scene)]
    xy = np.asarray(xy, dtype=float)
    width = float((xy.max(axis=0) - xy.min(axis=0)).max())
    if width > MAX_EXTENT_M:
        raise SceneError(f"the scene is {width / 1000:.1f} km across; scenes may be at most "
                         f"{MAX_EXTENT_M / 1000:g} km wide", path=path)
    far = float(np.abs(xy).max())
    if far > MAX_EXTENT_M:
        raise SceneError(f"the origin is {far / 1000:.1f} km from the scene; put it inside the scene",
                         path=path)


def _check_settings(settings: Settings, path: str) -> None:
    def positive(value: float, what: str) -> None:
        if not (math.isfinite(value) and value > 0):
            raise SceneError(f"{what} must be a positive number (got {value:g})", path=path,
                             feature="settings")

    positive(settings.safety_radius_m, "safety_radius_m")
    positive(settings.ceiling_m, "ceiling_m")
    positive(settings.move_speed_m_s, "move_speed_m_s")
    positive(settings.transition_speed_m_s, "transition_speed_m_s")
    positive(settings.camera.aspect, "camera aspect")
    if not 0 < settings.camera.fov_diag_deg < 180:
        raise SceneError(f"camera fov_diag_deg must be between 0 and 180 (got "
                         f"{settings.camera.fov_diag_deg:g})", path=path, feature="settings")
    floor = settings.floor_m
    if not (math.isfinite(floor) and 0 <= floor < settings.ceiling_m):
        raise SceneError(f"the lowest flight altitude ({floor:g} m) must lie between 0 and the "
                         f"ceiling ({settings.ceiling_m:g} m)", path=path, feature="settings")
