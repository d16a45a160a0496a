"""Pinhole model of the drone camera, vectorised over many poses (DESIGN §2).

A pose is a position plus compass ``heading_deg`` (0 = north = +y, 90 = east = +x, clockwise) and
gimbal ``tilt_deg`` (0 = horizon, -90 = straight down); roll is always 0. Image coordinates are
pixels with u to the right and v downwards, (0, 0) the top-left corner of the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner.scene import CameraSpec

TILT_MIN_DEG = -90.0
TILT_MAX_DEG = 0.0


def view_direction(heading_deg: np.ndarray, tilt_deg: np.ndarray) -> np.ndarray:
    """Unit viewing directions (N,3) of poses with the given heading and tilt: the forward axis of
    :func:`camera_axes`, alone (the moves ask for it some hundred times a replan)."""
    h, t = _angles_rad(heading_deg, tilt_deg)
    ct = np.cos(t)
    return np.stack([np.sin(h) * ct, np.cos(h) * ct, np.sin(t)], axis=-1)


def _angles_rad(heading_deg: np.ndarray, tilt_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading and tilt in radians, at least 1-d, broadcast together."""
    h = np.radians(np.atleast_1d(np.asarray(heading_deg, dtype=float)))
    t = np.radians(np.atleast_1d(np.asarray(tilt_deg, dtype=float)))
    return np.broadcast_arrays(h, t)


def camera_axes(heading_deg: np.ndarray, tilt_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right, up and forward unit vectors (each (N,3)) of a roll-free camera."""
    h, t = _angles_rad(heading_deg, tilt_deg)
    sh, ch, st, ct = np.sin(h), np.cos(h), np.sin(t), np.cos(t)
    right = np.stack([ch, -sh, np.zeros_like(h)], axis=-1)
    up = np.stack([-sh * st, -ch * st, ct], axis=-1)
    forward = np.stack([sh * ct, ch * ct, st], axis=-1)
    return right, up, forward


def look_at(positions: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading and tilt (degrees, (N,) each) that aim cameras at ``positions`` towards ``targets``.

    The tilt is clamped to the gimbal range [-90, 0]: a target above the camera is looked at
    horizontally. Heading is in (-180, 180]; straight down keeps heading 0 (north up in the frame).
    """
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    d = np.broadcast_to(np.asarray(targets, dtype=float), p.shape) - p
    heading = np.degrees(np.arctan2(d[:, 0], d[:, 1]))
    heading = np.where(heading <= -180.0, 180.0, heading)
    tilt = np.degrees(np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1])))
    return heading, np.clip(tilt, TILT_MIN_DEG, TILT_MAX_DEG)


def fov_deg(spec: CameraSpec) -> tuple[float, float]:
    """Horizontal and vertical field of view (degrees) from the diagonal one and the aspect."""
    half_diag = math.tan(math.radians(spec.fov_diag_deg) / 2.0)
    diag = math.hypot(spec.aspect, 1.0)
    hfov = 2.0 * math.degrees(math.atan(half_diag * spec.aspect / diag))
    vfov = 2.0 * math.degrees(math.atan(half_diag / diag))
    return hfov, vfov


@dataclass(frozen=True)
class Camera:
    """The drone camera of a :class:`CameraSpec`, rendered at ``width`` x ``height`` pixels."""

    spec: CameraSpec = field(default_factory=CameraSpec)
    width: int = 32
    height: int = 18

    @property
    def hfov(self) -> float:
        """Horizontal field of view, degrees."""
        return fov_deg(self.spec)[0]

    @property
    def vfov(self) -> float:
        """Vertical field of view, degrees."""
        return fov_deg(self.spec)[1]

    @property
    def focal_px(self) -> tuple[float, float]:
        """Focal lengths (fx, fy) in pixels of this resolution."""
        fx = self.width / 2.0 / math.tan(math.radians(self.hfov) / 2.0)
        fy = self.height / 2.0 / math.tan(math.radians(self.vfov) / 2.0)
        return fx, fy

    @staticmethod
    def extrinsics(positions: np.ndarray, heading_deg: np.ndarray, tilt_deg: np.ndarray) -> np.ndarray:
        """World-to-camera affine maps (V,3,4): rows give (right, up, depth) of a homogeneous point."""
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        rot = np.stack(camera_axes(heading_deg, tilt_deg), axis=1)  # (V,3,3)
        rot = np.broadcast_to(rot, (len(pos), 3, 3))
        return np.concatenate([rot, -np.einsum("vij,vj->vi", rot, pos)[..., None]], axis=2)

    def to_camera(self, points: np.ndarray, positions: np.ndarray, heading_deg: np.ndarray,
                  tilt_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera-frame coordinates (right, up, depth), each (V,P), of P points seen from V poses.

        One stacked (V,3,4) x (4,P) product for all poses.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        cam = self.extrinsics(positions, heading_deg, tilt_deg) @ np.vstack([pts.T, np.ones(len(pts))])
        return cam[:, 0], cam[:, 1], cam[:, 2]

    def project(self, points: np.ndarray, positions: np.ndarray, heading_deg: np.ndarray,
                tilt_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (V,P,2) and depth along the optical axis (V,P) of points in V views.

        Points behind the camera (depth <= 0) get NaN pixel coordinates.
        """
        x, y, z = self.to_camera(points, positions, heading_deg, tilt_deg)
        fx, fy = self.focal_px
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 0, 1.0 / z, np.nan)
        uv = np.stack([self.width / 2.0 + fx * x * inv, self.height / 2.0 - fy * y * inv], axis=-1)
        return uv, z
