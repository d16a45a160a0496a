"""The drone camera's picture of a scene, drawn with OpenCV: one picture for every consumer.

The studio's preview, the storyboard and a rendered video all show the same frame, so what the
shot metrics measure is what the user sees. The scene's prisms are projected through the pinhole
camera of :mod:`planner.field.camera` at the drone's pose and painted far to near (walls
back-face culled, roofs last), over a sky and ground split at the horizon, with the
rule-of-thirds lines on top. It needs no GPU, so it also works headless.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import shapely
from shapely.geometry.polygon import orient

from planner.field.camera import camera_axes, fov_deg
from planner.field.saliency import polygons
from planner.scene import CameraSpec, Pose, Role, Scene, Structure, Surface

OBSTACLE_RGB = (165, 165, 170)
LANDMARK_RGB = (215, 45, 40)
CONTEXT_RGB = (190, 210, 225)
SURFACE_RGB = {Surface.UNKNOWN: CONTEXT_RGB, Surface.WATER: (125, 170, 215), Surface.GREEN: (150, 195, 125),
               Surface.PAVED: (205, 203, 196)}  # context areas by what they are on the ground
SKY_RGB = (176, 205, 235)
GROUND_RGB = (196, 200, 180)
_NEAR_M = 0.5
_SUN = np.array([0.45, -0.6, 0.66])  # direction towards the light, for wall shading


def structure_rgb(s: Structure) -> tuple[int, int, int]:
    """Colour of a structure: landmarks red, obstacles grey, context areas by surface."""
    if s.role is Role.IGNORED:
        return SURFACE_RGB[s.surface]
    return LANDMARK_RGB if s.role is Role.LANDMARK else OBSTACLE_RGB


class DronePicture:
    """Renders RGB pictures of a scene from camera poses (DESIGN §2 poses, drone camera spec).

    Every wall and roof ring of the scene is held in flat arrays, so a picture projects them all
    in a few array operations; only the painting (one OpenCV call per polygon, in painter's
    order: prisms far to near, each prism's walls far to near, then its roof) loops. Prisms whose
    bounding sphere lies outside the view frustum are skipped before that: in a city most are.
    """

    def __init__(self, scene: Scene, *, width: int = 320, camera: CameraSpec | None = None):
        spec = camera or scene.settings.camera
        self.width = width
        self.height = round(width / spec.aspect)
        self.focal = (self.height / 2) / math.tan(math.radians(fov_deg(spec)[1]) / 2)
        self.range_m = 3000.0
        prisms = [(orient(poly), s.base_m, max(s.height_m, s.base_m + 0.1), structure_rgb(s))
                  for s in scene.structures for poly in polygons(s.footprint) if poly.area > 0]
        self.base = np.array([p[1] for p in prisms], float)
        self.top = np.array([p[2] for p in prisms], float)
        self.color = np.array([p[3] for p in prisms], float).reshape(-1, 3)
        rings = [[np.asarray(r.coords)[:, :2] for r in (p[0].exterior, *p[0].interiors)] for p in prisms]
        self.roofs = [r[0][:-1] for r in rings]  # exterior rings, for the roofs
        sizes = [len(r) for r in self.roofs]
        self.roof_xy = np.concatenate(self.roofs) if prisms else np.empty((0, 2))
        self.roof_start = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        self.roof_z = np.repeat(self.top, sizes)
        self.rgb = [tuple(int(c) for c in rgb) for rgb in self.color]
        walls = [(np.concatenate([x[:-1] for x in r]), np.concatenate([x[1:] for x in r])) for r in rings]
        self.wall_a = np.concatenate([w[0] for w in walls]) if walls else np.empty((0, 2))
        self.wall_b = np.concatenate([w[1] for w in walls]) if walls else np.empty((0, 2))
        self.wall_prism = np.repeat(np.arange(len(walls)), [len(w[0]) for w in walls]).astype(int)
        d = self.wall_b - self.wall_a
        normals = np.column_stack([d[:, 1], -d[:, 0]])  # outward for a CCW shell and CW holes
        self.wall_normal = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        cxy = shapely.get_coordinates(shapely.centroid(np.array([p[0] for p in prisms], dtype=object)))
        self.centres = np.column_stack([cxy.reshape(-1, 2), (self.base + self.top) / 2])
        corner = np.array([np.max(np.linalg.norm(r - c, axis=1)) for r, c in zip(self.roofs, cxy)])
        self.radii = np.hypot(corner, (self.top - self.base) / 2)

    def render(self, pose: Pose, *, thirds: bool = True) -> np.ndarray:
        """(H, W, 3) uint8 RGB picture seen from ``pose``, with the rule-of-thirds lines if asked."""
        img = np.empty((self.height, self.width, 3), np.uint8)
        right, up, forward = (a[0] for a in camera_axes(pose.heading_deg, pose.tilt_deg))
        rot = np.column_stack([right, -up, forward])  # columns: image x right, y down, depth
        eye = pose.xyz
        horizon = self.height / 2 + self.focal * math.tan(math.radians(max(pose.tilt_deg, -89.9)))
        split = int(np.clip(round(horizon), 0, self.height))
        img[:split] = SKY_RGB
        img[split:] = GROUND_RGB
        order = self._visible(eye, rot)
        walls, starts = self._walls(order, eye)
        quads = self._quads(walls) - eye
        cam = quads @ rot
        front = (cam[..., 2] >= _NEAR_M).all(axis=1)
        pixels = self._pixels(np.where(front[:, None, None], cam, 1.0))
        light = 0.6 + 0.4 * np.maximum(self.wall_normal[walls] @ _SUN[:2], 0.0)
        shade = [tuple(c) for c in (self.color[self.wall_prism[walls]] * light[:, None]).astype(int).tolist()]
        roofs = self._roofs(order[eye[2] > self.top[order]], eye, rot)
        for n, k in enumerate(order.tolist()):
            for w in range(starts[n], starts[n + 1]):
                poly = pixels[w] if front[w] else self._project(cam[w])
                if poly is not None:
                    cv2.fillPoly(img, [poly], shade[w], cv2.LINE_AA, shift=4)
            poly = roofs.get(k)
            if poly is not None:
                cv2.fillPoly(img, [poly], self.rgb[k], cv2.LINE_AA, shift=4)
        if thirds:
            _draw_thirds(img)
        return img

    def _visible(self, eye: np.ndarray, rot: np.ndarray) -> np.ndarray:
        """Prisms in range and in the view frustum (by bounding sphere), far to near."""
        rel = self.centres - eye
        dist = np.linalg.norm(rel, axis=1)
        cam = rel @ rot
        inside = (dist - self.radii < self.range_m) & (cam[:, 2] + self.radii > _NEAR_M)
        for axis, half in ((0, self.width / 2), (1, self.height / 2)):  # the four side planes
            t = half / self.focal
            reach = self.radii * math.sqrt(1 + t * t)  # sphere radius measured along the axis
            inside &= np.abs(cam[:, axis]) - t * cam[:, 2] < reach
        keep = np.flatnonzero(inside)
        return keep[np.argsort(-dist[keep], kind="stable")]

    def _roofs(self, prisms: np.ndarray, eye: np.ndarray, rot: np.ndarray) -> dict[int, np.ndarray]:
        """Pixel polygons of the roofs of ``prisms`` (those seen from above), projected in one go."""
        if not len(prisms):
            return {}
        lo, hi = self.roof_start[prisms], self.roof_start[prisms + 1]
        idx = np.concatenate([np.arange(a, b) for a, b in zip(lo.tolist(), hi.tolist())])
        pts = np.column_stack([self.roof_xy[idx], self.roof_z[idx]]) - eye
        cam = pts @ rot
        cuts = np.cumsum(hi - lo)[:-1]
        front = np.minimum.reduceat(cam[:, 2], np.concatenate([[0], cuts])) >= _NEAR_M
        pixels = np.split(self._pixels(np.where(cam[:, 2:3] >= _NEAR_M, cam, 1.0)), cuts)
        out = {}
        for k, ok, poly, part in zip(prisms.tolist(), front.tolist(), pixels, np.split(cam, cuts)):
            poly = poly if ok else self._project(part)
            if poly is not None:
                out[k] = poly
        return out

    def _walls(self, order: np.ndarray, eye: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The facing walls of the prisms in ``order``, grouped by prism in that order and far to
        near within each; and where each prism's walls start (len(order) + 1,)."""
        rank = np.full(len(self.top), -1)
        rank[order] = np.arange(len(order))
        mid = (self.wall_a + self.wall_b) / 2
        r = rank[self.wall_prism]
        facing = np.flatnonzero((r >= 0) & (np.einsum("ij,ij->i", self.wall_normal, eye[:2] - mid) > 0))
        dist = np.linalg.norm(mid[facing] - eye[:2], axis=1)
        walls = facing[np.lexsort((-dist, r[facing]))]
        starts = np.searchsorted(r[walls], np.arange(len(order) + 1))
        return walls, starts

    def _quads(self, walls: np.ndarray) -> np.ndarray:
        """World corners (F,4,3) of walls: bottom a, bottom b, top b, top a."""
        a, b = self.wall_a[walls], self.wall_b[walls]
        lo, hi = self.base[self.wall_prism[walls]][:, None], self.top[self.wall_prism[walls]][:, None]
        return np.stack([np.hstack([a, lo]), np.hstack([b, lo]), np.hstack([b, hi]), np.hstack([a, hi])], axis=1)

    def _pixels(self, cam: np.ndarray) -> np.ndarray:
        """Fixed-point (shift 4) pixel coordinates (..., P, 2) of camera-frame points in front."""
        uv = self.focal * cam[..., :2] / cam[..., 2:3] + [self.width / 2, self.height / 2]
        return np.round(np.clip(uv, -1e5, 1e5) * 16).astype(np.int32)

    def _project(self, cam: np.ndarray) -> np.ndarray | None:
        """Pixel polygon of a planar camera-frame polygon, clipped at the near plane; None if behind."""
        cam = _clip_near(cam)
        return self._pixels(cam) if len(cam) >= 3 else None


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
