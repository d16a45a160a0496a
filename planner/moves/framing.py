"""What a candidate move films, measured before it is kept (issue 10; beyond the paper).

The field scores each voxel's default view with a coarse model of occlusion (horizon maps
through probes a height-map cell off the surface, :mod:`planner.field.occlusion`): in a city
of attached buildings a probe in the gap between a wall and its neighbour sees the sky where
the wall itself is hidden below the neighbour's roof, so a move the field rates well can film
a landmark a third hidden. The paper has no occlusion by other structures at all. Here every
candidate that would be kept is first measured at ``FRAMES`` poses by :mod:`planner.shots`
(exact silhouettes, ray casting): it passes when its frames meet the videographer's bar
(:class:`planner.shots.report.Bar`: median crop, centred, in shot, mean occlusion; a close shot
may crop). Each category takes its cheapest candidate that passes, trying up to ``TRIES``;
when none does, the least short one is kept, its cost raised by its shortfall so that the chain
prefers any move that passes.
"""

from __future__ import annotations

import numpy as np
import shapely

from planner.field.quality import ViewQualityField
from planner.field.saliency import landmark_structures
from planner.scene import Scene
from planner.shots.frames import scene_meter
from planner.shots.report import Bar

FRAMES = 12  # poses measured per candidate, evenly along it
TRIES = 12  # candidates of one category measured before the least short one is kept
CROPPING_SHOTS = ("close",)  # shot sizes that may crop on purpose


class ShotCheck:
    """Measures candidate moves of one landmark against the bar."""

    def __init__(self, scene: Scene, landmark: str, bar: Bar = Bar(), field: ViewQualityField | None = None):
        self.landmark = landmark
        self.meter = scene_meter(scene)
        self.within = None if field is None else _plan_box(scene, landmark, field)
        self.bar = bar
        self.crop_limit = 1.0 if scene.settings.shot in CROPPING_SHOTS else bar.crop_move

    def shortfall(self, positions: np.ndarray, heading_deg: np.ndarray, tilt_deg: np.ndarray) -> float:
        """How far the move's frames fall short of the bar, summed relative to each limit (0: passes)."""
        idx = np.linspace(0, len(positions) - 1, FRAMES).round().astype(int)
        f = self.meter.frames(self.landmark, positions[idx], heading_deg[idx], tilt_deg[idx], coverage=False,
                              within=self.within)
        occluded = f.occlusion[np.isfinite(f.occlusion)]
        occlusion = float(occluded.mean()) if len(occluded) else 0.0
        b = self.bar
        return (max(0.0, float(np.median(f.crop)) - self.crop_limit) / self.crop_limit
                + max(0.0, occlusion - b.occlusion) / b.occlusion
                + max(0.0, b.in_shot - float(f.in_shot.mean())) / b.in_shot
                + max(0.0, b.centred - float(f.centred.mean())) / b.centred)


def _plan_box(scene: Scene, landmark: str, field: ViewQualityField) -> np.ndarray:
    """(2,2) plan box [lo, hi] of the field's grid and the landmark, a metre wider: the candidates
    fly in the grid, so the rays from them to the landmark's surface stay in the box."""
    lo = field.grid_origin_m[:2] - field.voxel_m / 2.0
    hi = lo + field.voxel_m * np.array(field.inside.shape[:2])
    foot = np.reshape(shapely.total_bounds([s.footprint for s in landmark_structures(scene, landmark)]), (2, 2))
    return np.array([np.minimum(lo, foot[0]) - 1.0, np.maximum(hi, foot[1]) + 1.0])
