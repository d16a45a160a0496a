"""Start, end and key views in the 3D scene: camera frustums carried by transform gizmos.

A gizmo holds the view's body frame (x forward, y left, z up); its frustum hangs under it. When a
drag ends, the gizmo's pose (roll dropped, tilt clamped to the gimbal) goes back to the project,
which redraws the gizmo in that canonical pose.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from app.studio.geometry import (
    BODY_TO_CAMERA_WXYZ,
    body_wxyz,
    pose_from_body,
    vertical_fov_rad,
)
from app.studio.notify import errors_to
from app.studio.scene import scene_size
from planner import Pose, Scene

START_END_RGB = (139, 90, 43)
KEYVIEW_RGB = (240, 105, 180)
_FAR = 1e6

MoveHandler = Callable[[str, Pose], None]  # gets the view's id and its new pose


@dataclass
class _Drawn:
    gizmo: viser.TransformControlsHandle
    label: viser.LabelHandle


def gizmo_scale(scene: Scene) -> float:
    """Size (m) of view gizmos and frustums: visible at the scene's scale, never huge."""
    return float(np.clip(0.025 * scene_size(scene), 12.0, 60.0))


def view_names(scene: Scene) -> dict[str, tuple[str, Pose]]:
    """Every view of the flight request: id -> (caption, pose)."""
    req = scene.request
    views = {"start": ("Start", req.start), "end": ("End", req.end)}
    for i, k in enumerate(req.keyviews):
        views[f"key:{i}"] = (f"Key view {i + 1} ({k.landmark})", k.pose)
    return {vid: (caption, pose) for vid, (caption, pose) in views.items() if pose is not None}


class ViewsView:
    """The gizmo-and-frustum nodes of the flight request's views."""

    def __init__(self, server: viser.ViserServer, on_moved: MoveHandler):
        self.server = server
        self.on_moved = on_moved
        self.drawn: dict[str, _Drawn] = {}
        self.scale = 20.0

    def show(self, scene: Scene, *, rebuild: bool = False) -> None:
        """Bring the nodes in line with the scene's views, moving gizmos rather than re-adding."""
        if rebuild:
            self.clear()
            self.scale = gizmo_scale(scene)
        wanted = view_names(scene)
        for vid in [v for v in self.drawn if v not in wanted]:
            self._remove(vid)
        for vid, (caption, pose) in wanted.items():
            drawn = self.drawn.get(vid)
            if drawn is None:
                self.drawn[vid] = self._add(vid, caption, pose, scene)
                continue
            drawn.label.text = caption
            with self.server.atomic():
                drawn.gizmo.position = pose.position
                drawn.gizmo.wxyz = body_wxyz(pose.heading_deg, pose.tilt_deg)

    def clear(self) -> None:
        for vid in list(self.drawn):
            self._remove(vid)

    def _remove(self, vid: str) -> None:
        self.drawn.pop(vid).gizmo.remove()  # children (frustum, label) go with it

    def _add(self, vid: str, caption: str, pose: Pose, scene: Scene) -> _Drawn:
        base = f"/views/{vid.replace(':', '_')}"
        gizmo = self.server.scene.add_transform_controls(
            base, scale=self.scale, line_width=3.0, disable_sliders=True,
            translation_limits=((-_FAR, _FAR),) * 3, rotation_limits=((-_FAR, _FAR),) * 3,
            position=pose.position, wxyz=body_wxyz(pose.heading_deg, pose.tilt_deg))
        color = START_END_RGB if vid in ("start", "end") else KEYVIEW_RGB
        cam = scene.settings.camera
        self.server.scene.add_camera_frustum(
            f"{base}/frustum", fov=vertical_fov_rad(cam), aspect=cam.aspect, scale=self.scale,
            thickness=3.0, thickness_units="screen", color=color, wxyz=BODY_TO_CAMERA_WXYZ)
        # Below the gizmo: a label over its arrows would swallow the clicks that grab them.
        label = self.server.scene.add_label(f"{base}/label", caption, position=(0.0, 0.0, -0.3 * self.scale),
                                            anchor="top-center")

        @gizmo.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            if event.phase == "end":
                with errors_to(event.client, self.server):
                    self.on_moved(vid, pose_from_body(gizmo.position, gizmo.wxyz))

        return _Drawn(gizmo, label)
