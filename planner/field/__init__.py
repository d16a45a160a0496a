"""The landmark-centric view-quality field (paper §4.1, eq. 1).

For each landmark: the viewing space around it (voxels outside the no-fly zones, between h_min
and the ceiling), the saliency of its surface (silhouette, vertical edges, roof skeleton), and
each voxel's view rendered with a z-buffer in which other structures occlude, weighted by the
composition map (centre and rule-of-thirds lines). Modules:

- :mod:`~planner.field.camera`: pinhole camera, look-at and view directions;
- :mod:`~planner.field.saliency`: salient surface samples of a landmark;
- :mod:`~planner.field.occlusion`: horizon maps of the other structures;
- :mod:`~planner.field.render`: low-resolution saliency renderer and composition weights;
- :mod:`~planner.field.quality`: :func:`compute_field` and :class:`ViewQualityField`.
"""

from planner.field.camera import Camera, look_at, view_direction
from planner.field.quality import ViewQualityField, compute_field, view_quality

__all__ = ["Camera", "ViewQualityField", "compute_field", "look_at", "view_direction", "view_quality"]
