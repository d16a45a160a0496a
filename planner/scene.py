"""The scene model: structures with footprints and heights, landmark groups, and the flight request.

Everything is in the local ENU frame (metres, x east, y north, z up, ground at z = 0) around a
geographic origin; readers in :mod:`planner.io` convert from the files users have.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import shapely
from shapely.geometry import Polygon

from planner.errors import RequestError


class Role(str, enum.Enum):
    """What a structure is to the planner."""

    LANDMARK = "landmark"
    OBSTACLE = "obstacle"
    IGNORED = "ignored"  # context only (water, piers): drawn, never a no-fly zone


@dataclass(frozen=True)
class GeoOrigin:
    """Geographic origin of the local frame: WGS84 latitude/longitude and ground altitude (m)."""

    lat: float
    lon: float
    alt_m: float = 0.0


@dataclass(frozen=True)
class Structure:
    """One extruded footprint: a building, a building part, or a context area."""

    footprint: Polygon
    height_m: float
    base_m: float = 0.0
    name: str = ""
    source_id: str = ""
    role: Role = Role.OBSTACLE
    group: str = ""  # landmark name when role is LANDMARK (several structures may share it)
    height_from_data: bool = True

    @property
    def label(self) -> str:
        """A human-readable identifier for messages."""
        return self.name or self.source_id or "unnamed structure"


@dataclass(frozen=True)
class Landmark:
    """A named group of structures filmed as one subject (a tower and its podium, ...)."""

    name: str
    members: tuple[int, ...]  # indices into Scene.structures


@dataclass(frozen=True)
class Pose:
    """A camera pose: position (local m), compass heading and gimbal tilt in degrees (DESIGN §2)."""

    position: tuple[float, float, float]
    heading_deg: float = 0.0
    tilt_deg: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", tuple(float(v) for v in self.position))
        object.__setattr__(self, "heading_deg", wrap_heading(self.heading_deg))
        object.__setattr__(self, "tilt_deg", float(self.tilt_deg))

    @property
    def xyz(self) -> np.ndarray:
        return np.asarray(self.position, dtype=float)


@dataclass(frozen=True)
class KeyView:
    """A mandatory view the flight must pass through while filming ``landmark`` (paper Fig. 15)."""

    landmark: str
    pose: Pose


@dataclass(frozen=True)
class CameraSpec:
    """The drone camera: diagonal field of view and frame aspect (DJI Phantom 4 Pro by default)."""

    fov_diag_deg: float = 84.0
    aspect: float = 16.0 / 9.0
    name: str = "DJI Phantom 4 Pro"


@dataclass(frozen=True)
class Settings:
    """Planner settings that a scene file may override (``"flyby"`` member of a GeoJSON scene)."""

    safety_radius_m: float = 20.0
    ceiling_m: float = 120.0
    min_altitude_m: float | None = None  # None: equal to the safety radius (paper: h_min = r_s)
    camera: CameraSpec = field(default_factory=CameraSpec)
    move_speed_m_s: float = 6.0
    transition_speed_m_s: float = 10.0

    @property
    def floor_m(self) -> float:
        """Lowest flight altitude h_min."""
        return self.safety_radius_m if self.min_altitude_m is None else self.min_altitude_m


@dataclass(frozen=True)
class FlightRequest:
    """What the user asks for: start and end views, mandatory key views and an optional order."""

    start: Pose | None = None
    end: Pose | None = None
    keyviews: tuple[KeyView, ...] = ()
    order: tuple[str, ...] | None = None  # landmark names; None = the planner chooses


@dataclass(frozen=True)
class Scene:
    """A 2.5D scene with its flight request; immutable, edited by the ``with_*`` methods."""

    structures: tuple[Structure, ...]
    origin: GeoOrigin
    request: FlightRequest = field(default_factory=FlightRequest)
    settings: Settings = field(default_factory=Settings)
    name: str = ""
    attribution: str = ""
    warnings: tuple[str, ...] = ()

    @cached_property
    def landmarks(self) -> tuple[Landmark, ...]:
        """Landmark groups in order of first appearance."""
        groups: dict[str, list[int]] = {}
        for i, s in enumerate(self.structures):
            if s.role is Role.LANDMARK:
                groups.setdefault(s.group or s.label, []).append(i)
        return tuple(Landmark(name, tuple(idx)) for name, idx in groups.items())

    def landmark(self, name: str) -> Landmark:
        """The landmark called ``name``; a RequestError lists the known names otherwise."""
        for lm in self.landmarks:
            if lm.name == name:
                return lm
        known = ", ".join(lm.name for lm in self.landmarks) or "none"
        raise RequestError(f'unknown landmark "{name}" (landmarks in this scene: {known})')

    def landmark_footprint(self, name: str) -> Polygon:
        """Union of the footprints of a landmark's structures."""
        lm = self.landmark(name)
        return shapely.union_all([self.structures[i].footprint for i in lm.members])

    def landmark_height(self, name: str) -> float:
        return max(self.structures[i].height_m for i in self.landmark(name).members)

    @cached_property
    def extent(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of all footprints, in local metres."""
        if not self.structures:
            return (0.0, 0.0, 0.0, 0.0)
        return tuple(shapely.total_bounds([s.footprint for s in self.structures]).tolist())

    def with_structures(self, structures: tuple[Structure, ...]) -> Scene:
        return dataclasses.replace(self, structures=tuple(structures))

    def with_request(self, request: FlightRequest) -> Scene:
        return dataclasses.replace(self, request=request)

    def with_settings(self, settings: Settings) -> Scene:
        return dataclasses.replace(self, settings=settings)

    def with_landmark(self, index: int, group: str | None) -> Scene:
        """Make structure ``index`` part of landmark ``group``, or an obstacle when ``group`` is None."""
        s = self.structures[index]
        if group is None:
            new = dataclasses.replace(s, role=Role.OBSTACLE, group="")
        else:
            new = dataclasses.replace(s, role=Role.LANDMARK, group=group)
        items = list(self.structures)
        items[index] = new
        scene = self.with_structures(tuple(items))
        names = {lm.name for lm in scene.landmarks}
        req = scene.request
        order = None if req.order is None else tuple(n for n in req.order if n in names)
        if order is not None and group is not None and group not in order:
            order = order + (group,)
        keyviews = tuple(k for k in req.keyviews if k.landmark in names)
        return scene.with_request(dataclasses.replace(req, order=order, keyviews=keyviews))


def wrap_heading(deg: float | np.ndarray) -> float | np.ndarray:
    """Wrap a compass heading to (-180, 180]."""
    wrapped = -((-np.asarray(deg, dtype=float) + 180.0) % 360.0) + 180.0
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped
