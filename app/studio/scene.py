"""Draws the scene in viser: ground, buildings batched into a few meshes, landmark labels.

Obstacles are merged into chunks of :data:`CHUNK` structures, landmarks into one red mesh, so a
city of thousands of buildings is a dozen scene nodes. Toggling a landmark redraws only the
chunks whose membership changed. Which building a click hit is found in Python (:class:`Picker`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import viser

from app.studio.geometry import Picker, merge_meshes, structure_mesh
from app.studio.notify import errors_to
from planner.scene import Role, Scene
from planner.shots.picture import CONTEXT_RGB, LANDMARK_RGB, OBSTACLE_RGB  # the drone picture's colours

CHUNK = 256
GROUND_RGB = (222, 226, 214)

PickHandler = Callable[[int], object]  # gets the index of the clicked structure


def scene_size(scene: Scene) -> float:
    """Diagonal of the scene's extent (m), at least 100 m."""
    xmin, ymin, xmax, ymax = scene.extent
    return max(math.hypot(xmax - xmin, ymax - ymin), 100.0)


def scene_centre(scene: Scene) -> np.ndarray:
    xmin, ymin, xmax, ymax = scene.extent
    return np.array([(xmin + xmax) / 2, (ymin + ymax) / 2, 0.0])


def overview_camera(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Position and look-at point of a camera that sees the whole scene from the south."""
    size = scene_size(scene)
    centre = scene_centre(scene)
    return centre + np.array([0.0, -0.75 * size, 0.55 * size]), centre


class SceneView:
    """The building and ground nodes of the shared scene, and building picking."""

    def __init__(self, server: viser.ViserServer, on_pick: PickHandler, on_shift_pick: PickHandler):
        # Two plain lights, no shadows and no environment map: a city stays cheap to draw, even in
        # software WebGL; the sun from the south-west makes walls facing different ways distinct.
        server.scene.configure_default_lights(enabled=False)
        server.scene.configure_environment_map(hdri=None)
        server.scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255),
                                          ground_color=(150, 150, 140), intensity=1.6, position=(0, 0, 1))
        server.scene.add_light_directional("/lights/sun", intensity=1.4, position=(-0.5, -0.7, 1.0))
        self.server = server
        self.on_pick = on_pick
        self.on_shift_pick = on_shift_pick  # shift-click: add to the selected landmark
        self.scene: Scene | None = None
        self.meshes: list[tuple[np.ndarray, np.ndarray]] = []
        self.picker: Picker | None = None
        self.nodes: dict[str, viser.SceneNodeHandle] = {}

    def show(self, scene: Scene) -> None:
        """Draw a new scene from scratch and point every camera at it."""
        for handle in self.nodes.values():
            handle.remove()
        self.nodes.clear()
        self.scene = scene
        self.meshes = [structure_mesh(s) for s in scene.structures]
        solid = [i for i, s in enumerate(scene.structures) if s.role is not Role.IGNORED]
        self.picker = Picker(scene.structures, solid)
        self._draw_ground(scene)
        context = [i for i, s in enumerate(scene.structures) if s.role is Role.IGNORED]
        self._draw_mesh("/buildings/context", context, CONTEXT_RGB, clickable=False)
        for k in range(math.ceil(len(scene.structures) / CHUNK)):
            self._draw_chunk(scene, k)
        self._draw_landmarks(scene)
        self._aim_cameras(scene)

    def update_roles(self, scene: Scene) -> None:
        """Redraw the meshes and labels affected by landmark toggles."""
        old = self.scene
        self.scene = scene
        if old is None or len(old.structures) != len(scene.structures):
            self.show(scene)
            return
        changed = {i // CHUNK for i, (a, b) in enumerate(zip(old.structures, scene.structures))
                   if a.role is not b.role}
        for k in sorted(changed):
            self._draw_chunk(scene, k)
        self._draw_landmarks(scene)

    # ---- drawing ---------------------------------------------------------------------------

    def _draw_ground(self, scene: Scene) -> None:
        size = 1.6 * scene_size(scene)
        self.nodes["/ground"] = self.server.scene.add_box(
            "/ground", color=GROUND_RGB, dimensions=(size, size, 0.2),
            position=tuple(scene_centre(scene) - [0.0, 0.0, 0.15]), cast_shadow=False, receive_shadow=False)

    def _draw_chunk(self, scene: Scene, k: int) -> None:
        block = range(k * CHUNK, min((k + 1) * CHUNK, len(scene.structures)))
        members = [i for i in block if scene.structures[i].role is Role.OBSTACLE]
        self._draw_mesh(f"/buildings/chunk_{k}", members, OBSTACLE_RGB, clickable=True)

    def _draw_landmarks(self, scene: Scene) -> None:
        members = [i for lm in scene.landmarks for i in lm.members]
        self._draw_mesh("/buildings/landmarks", members, LANDMARK_RGB, clickable=True)
        for name in [n for n in self.nodes if n.startswith("/labels/")]:
            self.nodes.pop(name).remove()
        for j, lm in enumerate(scene.landmarks):
            c = scene.landmark_footprint(lm.name).centroid
            name = f"/labels/{j}"
            self.nodes[name] = self.server.scene.add_label(
                name, lm.name, position=(c.x, c.y, scene.landmark_height(lm.name) + 5.0),
                anchor="bottom-center")

    def _draw_mesh(self, name: str, members: list[int], color: tuple[int, int, int],
                   *, clickable: bool) -> None:
        if name in self.nodes:
            self.nodes.pop(name).remove()
        verts, faces = merge_meshes([self.meshes[i] for i in members])
        if len(faces) == 0:
            return
        handle = self.server.scene.add_mesh_simple(name, verts, faces, color=color, flat_shading=True,
                                                   cast_shadow=False, receive_shadow=False)
        if clickable:
            handle.on_click(lambda event: self._clicked(event, self.on_pick))
            handle.on_click(modifier="shift")(lambda event: self._clicked(event, self.on_shift_pick))
        self.nodes[name] = handle

    def _clicked(self, event: viser.SceneNodePointerEvent, handler: PickHandler) -> None:
        if self.picker is None or event.client is None:
            return
        with errors_to(event.client):
            index = self.picker.pick(np.asarray(event.ray_origin), np.asarray(event.ray_direction))
            if index is not None:
                handler(index)

    def _aim_cameras(self, scene: Scene) -> None:
        position, look_at = overview_camera(scene)
        far = 20.0 * scene_size(scene)
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.far = tuple(position), tuple(look_at), far
        for client in self.server.get_clients().values():
            aim(client, position, look_at, far)


def aim(client: viser.ClientHandle, position: np.ndarray, look_at: np.ndarray, far: float) -> None:
    """Point a browser camera from ``position`` at ``look_at`` (far plane ``far``)."""
    with client.atomic():
        client.camera.far = far
        client.camera.max_orbit_distance = far
        client.camera.position = tuple(position)
        client.camera.look_at = tuple(look_at)
