"""What a plan looks like in the scene: the flight, candidate moves, transitions, the field.

Colours (DESIGN §9): candidate moves yellow, transitions blue, the chosen trajectory a thick
green line on top; the view-quality field of one landmark as points coloured by quality
(viridis), only those at or above a threshold.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum

import cv2
import numpy as np
import viser

from planner import PlanResult, ViewQualityField

DRAWN_TOLERANCE_M = 0.3  # paths are drawn through a subset of their points, off by at most this
TRAJECTORY_RGB = (40, 200, 70)
CANDIDATE_RGB = (245, 200, 0)
TRANSITION_RGB = (40, 110, 235)


class Layer(str, Enum):
    """The overlays a user can switch on and off."""

    TRAJECTORY = "trajectory"
    CANDIDATES = "candidates"
    TRANSITIONS = "transitions"
    FIELD = "field"


def simplify_path(points: np.ndarray, tolerance_m: float = DRAWN_TOLERANCE_M) -> np.ndarray:
    """The points of a 3D polyline that keep it within ``tolerance_m`` of every dropped point
    (Douglas-Peucker): a flight sampled every few centimetres is drawn with a few hundred
    segments instead of thousands, which software WebGL redraws in every frame."""
    p = np.asarray(points, float)
    if len(p) < 3:
        return p
    keep = np.zeros(len(p), bool)
    keep[[0, -1]] = True
    spans = [(0, len(p) - 1)]
    while spans:
        i, j = spans.pop()
        if j - i < 2:
            continue
        a, d = p[i], p[j] - p[i]
        rel = p[i + 1:j] - a
        length2 = float(d @ d)
        if length2 > 0:
            t = np.clip(rel @ d / length2, 0.0, 1.0)
            off = np.linalg.norm(rel - t[:, None] * d, axis=1)
        else:
            off = np.linalg.norm(rel, axis=1)
        k = int(np.argmax(off))
        if off[k] > tolerance_m:
            m = i + 1 + k
            keep[m] = True
            spans += [(i, m), (m, j)]
    return p[keep]


def polyline_segments(paths: Iterable[np.ndarray]) -> np.ndarray:
    """(M, 2, 3) straight segments joining consecutive points of each path."""
    parts = [np.stack([p[:-1], p[1:]], axis=1) for p in (np.asarray(q, float) for q in paths) if len(p) > 1]
    return np.concatenate(parts) if parts else np.zeros((0, 2, 3))


def quality_colors(values: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 viridis colours of qualities in [0, 1]."""
    levels = np.clip(np.asarray(values, float) * 255, 0, 255).astype(np.uint8).reshape(-1, 1)
    return cv2.applyColorMap(levels, cv2.COLORMAP_VIRIDIS)[:, 0, ::-1].copy()


class Overlays:
    """Scene nodes drawn from a planning result, each layer with its own visibility."""

    def __init__(self, server: viser.ViserServer):
        self.server = server
        self.visible = {layer: layer is not Layer.FIELD for layer in Layer}
        self.nodes: dict[Layer, viser.SceneNodeHandle] = {}

    def clear(self, layers: Iterable[Layer] = tuple(Layer)) -> None:
        for layer in layers:
            if layer in self.nodes:
                self.nodes.pop(layer).remove()

    def show_plan(self, result: PlanResult) -> None:
        """Draw the trajectory, candidate moves and transitions of a pipeline PlanResult."""
        self.clear([Layer.TRAJECTORY, Layer.CANDIDATES, Layer.TRANSITIONS])
        candidates = [m.positions_m for moves in result.candidates.values() for m in moves]
        self._lines(Layer.CANDIDATES, candidates, CANDIDATE_RGB, 2.0)
        self._lines(Layer.TRANSITIONS, result.transitions, TRANSITION_RGB, 2.5)
        self._lines(Layer.TRAJECTORY, [result.trajectory.positions_m], TRAJECTORY_RGB, 5.0)

    def show_field(self, field: ViewQualityField, threshold: float) -> None:
        """Draw a landmark's view-quality field, keeping points of quality >= ``threshold``."""
        self.clear([Layer.FIELD])
        points, values = np.asarray(field.points(), float), np.asarray(field.values(), float)
        keep = values >= threshold
        if not keep.any():
            return
        self.nodes[Layer.FIELD] = self.server.scene.add_point_cloud(
            "/plan/field", points[keep].astype(np.float32), quality_colors(values[keep]),
            point_size=0.6 * float(field.voxel_m), point_shape="circle", precision="float32",
            visible=self.visible[Layer.FIELD])

    def set_visible(self, layer: Layer, on: bool) -> None:
        self.visible[layer] = on
        if layer in self.nodes:
            self.nodes[layer].visible = on

    def _lines(self, layer: Layer, paths: Iterable[np.ndarray], rgb: tuple[int, int, int],
               px: float) -> None:
        segments = polyline_segments(simplify_path(p) for p in paths)
        if len(segments):
            self.nodes[layer] = self.server.scene.add_line_segments(
                f"/plan/{layer.value}", segments.astype(np.float32), colors=rgb, thickness=px,
                thickness_units="screen", visible=self.visible[layer])
