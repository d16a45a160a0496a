"""Draws the scene in viser: ground, water and parks, buildings batched into a few meshes, labels.

The ground is a flat plate, or over an elevation model a smoothly shaded terrain mesh (at most
:data:`TERRAIN_NODES` nodes a side) just under the buildings, which stand on it.

Obstacles are merged into chunks of :data:`CHUNK` structures, landmarks into one red mesh, so a
city of thousands of buildings is a dozen scene nodes. Toggling a landmark redraws only the
chunks whose membership changed. Which building a click hit is found in Python (:class:`Picker`).
Every mesh is an unlit glTF with the light baked in (:mod:`app.studio.glb`): the scene has no
lights, so software WebGL draws plain colours and opens a city in a fraction of the time.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import trimesh
import viser

from app.studio.geometry import Mesh, Picker, flat_mesh, merge_meshes, structure_mesh
from app.studio.glb import lit_colours, unlit_glb
from app.studio.notify import errors_to
from planner.scene import Role, Scene, Surface
from planner.shots.picture import (  # the drone picture's colours
    LANDMARK_RGB,
    OBSTACLE_RGB,
    SURFACE_RGB,
)

CHUNK = 256
GROUND_RGB = (222, 226, 214)
TERRAIN_NODES = 180
TERRAIN_DROP_M = 0.3  # below the true ground, so building bases do not flicker into it
LOW_GROUND_RGB, HIGH_GROUND_RGB = (236, 242, 226), (236, 214, 170)  # terrain tint by height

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


def terrain_mesh(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of the terrain over the scene's extent plus a margin; cells without data are left out."""
    t = scene.terrain
    xmin, ymin, xmax, ymax = scene.extent
    pad = 0.3 * scene_size(scene)
    step = max(t.cell, (max(xmax - xmin, ymax - ymin) + 2 * pad) / (TERRAIN_NODES - 1))
    xs = np.arange(xmin - pad, xmax + pad + step / 2, step)
    ys = np.arange(ymin - pad, ymax + pad + step / 2, step)
    gx, gy = np.meshgrid(xs, ys)
    z = t.ground(np.column_stack([gx.ravel(), gy.ravel()]))
    verts = np.column_stack([gx.ravel(), gy.ravel(), np.nan_to_num(z) - TERRAIN_DROP_M])
    nx = len(xs)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(len(ys) - 1))
    a = (j * nx + i).ravel()
    quads = np.stack([a, a + 1, a + nx + 1, a + nx], axis=1)
    quads = quads[np.isfinite(z[quads]).all(axis=1)]
    faces = np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return verts.astype(np.float32), faces.astype(np.uint32)


def terrain_colours(verts: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Lit vertex colours (:func:`~app.studio.glb.lit_colours`): tinted by height and shaded by
    the sun through smooth normals, so slopes read at a glance."""
    z = verts[:, 2]
    f = ((z - z.min()) / max(float(np.ptp(z)), 1e-9))[:, None]
    tint = (1.0 - f) * np.array(LOW_GROUND_RGB) + f * np.array(HIGH_GROUND_RGB)
    return lit_colours(tint, normals)


class SceneView:
    """The building and ground nodes of the shared scene, and building picking."""

    def __init__(self, server: viser.ViserServer, on_pick: PickHandler, on_shift_pick: PickHandler):
        # No lights, no shadows, no environment map: the meshes carry their light (module docstring)
        server.scene.configure_default_lights(enabled=False)
        server.scene.configure_environment_map(hdri=None)
        self.server = server
        self.on_pick = on_pick
        self.on_shift_pick = on_shift_pick  # shift-click: add to the selected landmark
        self.scene: Scene | None = None
        self.meshes: list[Mesh] = []
        self.picker: Picker | None = None
        self.nodes: dict[str, viser.SceneNodeHandle] = {}

    def show(self, scene: Scene) -> None:
        """Draw a new scene from scratch and point every camera at it."""
        for handle in self.nodes.values():
            handle.remove()
        self.nodes.clear()
        self.scene = scene
        self.meshes = [flat_mesh(s) if s.role is Role.IGNORED else structure_mesh(s) for s in scene.structures]
        solid = [i for i, s in enumerate(scene.structures) if s.role is not Role.IGNORED]
        self.picker = Picker(scene.structures, solid)
        self._draw_ground(scene)
        for surface in Surface:  # water, parks and piers: flat on the ground
            context = [i for i, s in enumerate(scene.structures) if s.role is Role.IGNORED and s.surface is surface]
            self._draw_mesh(f"/context/{surface.value or 'other'}", context, SURFACE_RGB[surface], clickable=False)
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
        if scene.terrain is not None:
            verts, faces = terrain_mesh(scene)
            colours = terrain_colours(verts, trimesh.Trimesh(verts, faces, process=False).vertex_normals)
        else:  # a plate just below the context sheets, seen only from above
            half = 0.8 * scene_size(scene)
            x, y, _ = scene_centre(scene)
            verts = np.array([[x - half, y - half, -0.05], [x + half, y - half, -0.05],
                              [x + half, y + half, -0.05], [x - half, y + half, -0.05]])
            faces = np.array([[0, 1, 2], [0, 2, 3]])
            colours = lit_colours(GROUND_RGB, np.tile([0.0, 0.0, 1.0], (4, 1)))
        self.nodes["/ground"] = self._add_glb("/ground", verts, faces, colours)

    def _add_glb(self, name: str, verts: np.ndarray, faces: np.ndarray, colours: np.ndarray) -> viser.GlbHandle:
        return self.server.scene.add_glb(name, unlit_glb(verts, faces, colours), cast_shadow=False,
                                         receive_shadow=False)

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
        verts, faces, normals = merge_meshes([self.meshes[i] for i in members])
        if len(faces) == 0:
            return
        handle = self._add_glb(name, verts, faces, lit_colours(color, normals))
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
