"""The drone camera's picture for the preview, drawn server-side with OpenCV.

The scene's prisms are projected through a pinhole camera at the drone's pose and painted far to
near (walls back-face culled, roofs last), over a sky and ground split at the horizon, with the
rule-of-thirds lines on top. It needs no browser GPU, so it also works headless.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import shapely
import viser.transforms as tf
from shapely.geometry.polygon import orient

from app.studio.geometry import camera_wxyz, polygons, vertical_fov_rad
from app.studio.scene import CONTEXT_RGB, LANDMARK_RGB, OBSTACLE_RGB
from planner.scene import CameraSpec, Pose, Role, Scene

SKY_RGB = (176, 205, 235)
GROUND_RGB = (196, 200, 180)
_NEAR_M = 0.5
_SUN = np.array([0.45, -0.6, 0.66])  # direction towards the light, for wall shading


class DroneCamera:
    """Renders RGB pictures of a scene from camera poses (DESIGN §2 poses, drone camera spec)."""

    def __init__(self, scene: Scene, *, width: int = 320, camera: CameraSpec | None = None):
        spec = camera or scene.settings.camera
        self.width = width
        self.height = round(width / spec.aspect)
        self.focal = (self.height / 2) / math.tan(vertical_fov_rad(spec) / 2)
        self.range_m = 3000.0
        colors = {Role.LANDMARK: LANDMARK_RGB, Role.OBSTACLE: OBSTACLE_RGB, Role.IGNORED: CONTEXT_RGB}
        self.prisms: list[_Prism] = []
        for s in scene.structures:
            for poly in polygons(s.footprint):
                if poly.area > 0:
                    self.prisms.append(_Prism(orient(poly), s.base_m, s.height_m, colors[s.role]))
        self.centres = np.array([p.centre for p in self.prisms]).reshape(-1, 3)
        self.radii = np.array([p.radius for p in self.prisms])

    def render(self, pose: Pose) -> np.ndarray:
        """(H, W, 3) uint8 RGB picture seen from ``pose``."""
        img = np.empty((self.height, self.width, 3), np.uint8)
        rot = tf.SO3(camera_wxyz(pose.heading_deg, pose.tilt_deg)).as_matrix()
        eye = pose.xyz
        horizon = self.height / 2 + self.focal * math.tan(math.radians(max(pose.tilt_deg, -89.9)))
        split = int(np.clip(round(horizon), 0, self.height))
        img[:split] = SKY_RGB
        img[split:] = GROUND_RGB
        for k in self._visible(eye, rot):
            self._draw_prism(img, self.prisms[k], eye, rot)
        _draw_thirds(img)
        return img

    def _visible(self, eye: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Prisms in range and in front of the camera, far to near."""
        if len(self.prisms) == 0:
            return np.zeros(0, np.int64)
        rel = self.centres - eye
        dist = np.linalg.norm(rel, axis=1)
        ahead = rel @ rot[:, 2]
        keep = np.flatnonzero((dist - self.radii < self.range_m) & (ahead + self.radii > _NEAR_M))
        return keep[np.argsort(-dist[keep])]

    def _project(self, pts: np.ndarray, eye: np.ndarray, rot: np.ndarray) -> np.ndarray | None:
        """Pixel polygon of a planar world polygon, clipped at the near plane; None if behind."""
        cam = (pts - eye) @ rot
        cam = _clip_near(cam)
        if len(cam) < 3:
            return None
        uv = self.focal * cam[:, :2] / cam[:, 2:3] + [self.width / 2, self.height / 2]
        return np.round(np.clip(uv, -1e5, 1e5) * 16).astype(np.int32)

    def _draw_prism(self, img: np.ndarray, prism: _Prism, eye: np.ndarray, rot: np.ndarray) -> None:
        a, b, normals = prism.edges
        facing = np.flatnonzero(np.einsum("ij,ij->i", normals, eye[:2] - (a + b) / 2) > 0)
        mid = (a[facing] + b[facing]) / 2
        for j in facing[np.argsort(-np.linalg.norm(mid - eye[:2], axis=1))]:
            quad = np.array([[*a[j], prism.base], [*b[j], prism.base], [*b[j], prism.top], [*a[j], prism.top]])
            poly = self._project(quad, eye, rot)
            if poly is not None:
                light = 0.6 + 0.4 * max(float(np.append(normals[j], 0.0) @ _SUN), 0.0)
                cv2.fillPoly(img, [poly], tuple(int(c * light) for c in prism.color), cv2.LINE_AA, shift=4)
        if eye[2] > prism.top:
            roof = np.column_stack([prism.ring, np.full(len(prism.ring), prism.top)])
            poly = self._project(roof, eye, rot)
            if poly is not None:
                cv2.fillPoly(img, [poly], prism.color, cv2.LINE_AA, shift=4)


class _Prism:
    """One footprint polygon extruded from ``base`` to ``top``, prepared for drawing."""

    def __init__(self, poly, base: float, top: float, color: tuple[int, int, int]):
        self.ring = np.asarray(poly.exterior.coords)[:-1]
        self.base, self.top, self.color = float(base), float(max(top, base + 0.1)), color
        rings = [np.asarray(poly.exterior.coords)] + [np.asarray(r.coords) for r in poly.interiors]
        a = np.concatenate([r[:-1] for r in rings])
        b = np.concatenate([r[1:] for r in rings])
        d = b - a
        normals = np.column_stack([d[:, 1], -d[:, 0]])  # outward for a CCW shell and CW holes
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        self.edges = (a, b, normals)
        c = shapely.centroid(poly)
        self.centre = np.array([c.x, c.y, (self.base + self.top) / 2])
        corner = np.max(np.linalg.norm(self.ring - [c.x, c.y], axis=1))
        self.radius = float(math.hypot(corner, (self.top - self.base) / 2))


def _clip_near(cam: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon against the plane z = near."""
    inside = cam[:, 2] >= _NEAR_M
    if inside.all():
        return cam
    out = []
    for i in range(len(cam)):
        p, q = cam[i], cam[(i + 1) % len(cam)]
        if inside[i]:
            out.append(p)
        if inside[i] != inside[(i + 1) % len(cam)]:
            t = (_NEAR_M - p[2]) / (q[2] - p[2])
            out.append(p + t * (q - p))
    return np.array(out).reshape(-1, 3)


def _draw_thirds(img: np.ndarray) -> None:
    """Rule-of-thirds guide lines, blended over the picture."""
    h, w = img.shape[:2]
    overlay = img.copy()
    for k in (1, 2):
        cv2.line(overlay, (w * k // 3, 0), (w * k // 3, h), (255, 255, 255), 1, cv2.LINE_AA)
        cv2.line(overlay, (0, h * k // 3), (w, h * k // 3), (255, 255, 255), 1, cv2.LINE_AA)
    cv2.addWeighted(overlay, 0.6, img, 0.4, 0, dst=img)
