"""The picture ``flyby field`` writes: horizontal slices of a landmark's view quality field at four
altitudes, north up, with the footprints drawn and a colour bar."""

from __future__ import annotations

import cv2
import numpy as np

from planner import Role, Scene, ViewQualityField
from planner.field.saliency import polygons

PANEL_PX = 300
SLICES = 4
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_OUTSIDE = (225, 225, 225)
_LANDMARK = (40, 40, 220)  # BGR red
_CUT = (90, 90, 90)  # structures taller than the slice
_LOWER = (150, 150, 150)  # structures below the slice, outline only


def field_picture(scene: Scene, field: ViewQualityField) -> np.ndarray:
    """Slices of the field side by side with a title and a colour bar (BGR image)."""
    layers = np.flatnonzero(field.inside.any(axis=(0, 1)))
    picks = np.unique(np.rint(np.linspace(layers[0], layers[-1], SLICES)).astype(int))
    panels = [_slice_panel(scene, field, int(k)) for k in picks]
    body = np.hstack([np.pad(p, ((0, 0), (8, 8), (0, 0)), constant_values=255) for p in panels])
    body = np.hstack([body, _colour_bar(body.shape[0])])
    head = np.full((64, body.shape[1], 3), 255, np.uint8)
    cv2.putText(head, f"View quality field: {field.landmark}", (10, 24), _FONT, 0.65, (0, 0, 0), 2, cv2.LINE_AA)
    cv2.putText(head, f"{int(field.inside.sum())} voxels of {field.voxel_m:g} m, max viewing distance "
                f"{field.max_distance_m:.0f} m. North up. Grey: outside the viewing space; dark: "
                "structures above the slice; red: the landmark.", (10, 50), _FONT, 0.42, (60, 60, 60), 1, cv2.LINE_AA)
    return np.vstack([head, body])


def _slice_panel(scene: Scene, field: ViewQualityField, k: int) -> np.ndarray:
    """One horizontal slice at layer k: colour-mapped quality, footprints, altitude label."""
    q, inside = field.quality[:, :, k], field.inside[:, :, k]
    nx, ny = q.shape
    scale = max(1, PANEL_PX // max(nx, ny))
    img = cv2.applyColorMap(np.rint(q.T[::-1] * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    img[~inside.T[::-1]] = _OUTSIDE
    img = cv2.resize(img, (nx * scale, ny * scale), interpolation=cv2.INTER_NEAREST)
    z = field.grid_origin_m[2] + k * field.voxel_m
    lo = field.grid_origin_m[:2] - field.voxel_m / 2.0
    top = lo[1] + ny * field.voxel_m

    def to_px(xy: np.ndarray) -> np.ndarray:
        px = np.column_stack([(xy[:, 0] - lo[0]), (top - xy[:, 1])]) / field.voxel_m * scale
        return np.rint(px * 16).astype(np.int32)  # 4 fractional bits

    for s in scene.structures:
        if s.role is Role.IGNORED:
            continue
        for poly in polygons(s.footprint):
            ring = to_px(np.asarray(poly.exterior.coords))
            if s.role is Role.LANDMARK and s.group == field.landmark:
                cv2.polylines(img, [ring], True, _LANDMARK, 2, cv2.LINE_AA, shift=4)
            elif s.height_m >= z:
                cv2.fillPoly(img, [ring], _CUT, cv2.LINE_AA, shift=4)
            else:
                cv2.polylines(img, [ring], True, _LOWER, 1, cv2.LINE_AA, shift=4)
    c = to_px(field.centroid_m[None, :2])[0] // 16
    cv2.drawMarker(img, (int(c[0]), int(c[1])), (255, 255, 255), cv2.MARKER_CROSS, 10, 1)
    label = np.full((30, img.shape[1], 3), 255, np.uint8)
    cv2.putText(label, f"altitude {z:.0f} m", (4, 21), _FONT, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([label, img, _scale_bar(img.shape[1], scale / field.voxel_m)])


def _scale_bar(width: int, px_per_m: float) -> np.ndarray:
    """A strip with a bar of a round length in metres."""
    strip = np.full((26, width, 3), 255, np.uint8)
    metres = next(m for m in (10, 20, 50, 100, 200, 500, 1000, 2000) if m * px_per_m >= width / 5)
    length = round(metres * px_per_m)
    cv2.line(strip, (4, 8), (4 + length, 8), (0, 0, 0), 2)
    cv2.putText(strip, f"{metres} m", (8 + length, 14), _FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return strip


def _colour_bar(height: int) -> np.ndarray:
    """A vertical viridis bar from quality 0 (bottom) to 1 (top), labelled."""
    bar = np.full((height, 90, 3), 255, np.uint8)
    top, bottom = 40, height - 40
    ramp = np.linspace(255, 0, bottom - top).astype(np.uint8)[:, None].repeat(20, axis=1)
    bar[top:bottom, 10:30] = cv2.applyColorMap(ramp, cv2.COLORMAP_VIRIDIS)
    for value in (0.0, 0.5, 1.0):
        y = round(bottom - value * (bottom - top))
        cv2.putText(bar, f"{value:g}", (36, y + 5), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(bar, "quality", (8, top - 14), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return bar
