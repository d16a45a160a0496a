"""The scene model: structures with footprints and heights, landmark groups, and the flight request.

Everything is in the local ENU frame (metres, x east, y north, z up) around a geographic origin;
readers in :mod:`planner.io` convert from the files users have. Without a terrain model the ground
is flat at z = 0. With one (:mod:`planner.terrain`), z = 0 is the ground at the take-off point (the
start view's ground), structures stand on the terrain and view altitudes in files stay metres
above the ground below them (DESIGN §2).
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
from planner.terrain import Terrain, TerrainError


class Role(str, enum.Enum):
    """What a structure is to the planner."""

    LANDMARK = "landmark"
    OBSTACLE = "obstacle"
    IGNORED = "ignored"  # context only (water, piers): drawn, never a no-fly zone


class Surface(str, enum.Enum):
    """What a context area is on the ground, for drawing it (planner.io.surfaces reads it)."""

    UNKNOWN = ""
    WATER = "water"
    GREEN = "green"  # parks, gardens, woods
    PAVED = "paved"  # piers, bridges, quays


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
    # Ground under the footprint (local z): ``base_m`` is above the lowest, ``height_m`` above the
    # highest, so the prism is conservative on a slope. Both 0 on flat ground.
    ground_low_m: float = 0.0
    ground_high_m: float = 0.0
    surface: Surface = Surface.UNKNOWN  # of a context area (role IGNORED)

    @property
    def own_height_m(self) -> float:
        """Height above the ground, as in the scene file."""
        return self.height_m - self.ground_high_m

    @property
    def own_base_m(self) -> float:
        """Base above the ground (0: standing on it), as in the scene file."""
        return self.base_m - self.ground_low_m

    def on_ground(self, low_m: float, high_m: float) -> Structure:
        """The same structure standing on ground from ``low_m`` to ``high_m`` (local z)."""
        return dataclasses.replace(self, height_m=self.own_height_m + high_m,
                                   base_m=self.own_base_m + low_m, ground_low_m=low_m,
                                   ground_high_m=high_m)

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


SHOTS = ("wide", "medium", "close")  # shot sizes, widest first (planner.field.quality.SHOT_FILL)


@dataclass(frozen=True)
class Settings:
    """Planner settings that a scene file may override (``"flyby"`` member of a GeoJSON scene)."""

    safety_radius_m: float = 20.0
    ceiling_m: float = 120.0
    min_altitude_m: float | None = None  # None: equal to the safety radius (paper: h_min = r_s)
    camera: CameraSpec = field(default_factory=CameraSpec)
    move_speed_m_s: float = 6.0
    transition_speed_m_s: float = 10.0
    shot: str = "medium"  # one of SHOTS: how much of the frame a landmark should fill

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
    terrain: Terrain | None = None  # None: flat ground at z = 0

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

    def ground(self, xy: np.ndarray) -> np.ndarray:
        """Ground under local points as local z (N,); 0 on flat ground, NaN over no data."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.zeros(len(xy)) if self.terrain is None else self.terrain.ground(xy)

    @property
    def ground_amsl_m(self) -> float:
        """AMSL of z = 0: the take-off ground with a terrain model, else the origin's altitude."""
        return self.origin.alt_m if self.terrain is None else self.terrain.datum_amsl_m

    def with_terrain(self, terrain: Terrain | None) -> Scene:
        """The scene standing on ``terrain`` (None: flat), z = 0 at the start view's ground.

        Structures keep their own heights above the ground; views keep their heights above the
        ground below them. A TerrainError says what lies over no data.
        """
        req = self.request
        poses = [("the start view", req.start), ("the end view", req.end)]
        poses += [(f'the key view of "{k.landmark}"', k.pose) for k in req.keyviews]
        agl = {id(p): p.position[2] - float(self.ground(p.xyz[None, :2])[0])
               for _, p in poses if p is not None}
        if terrain is None:
            structures = tuple(s.on_ground(0.0, 0.0) for s in self.structures)
        else:
            anchor = req.start.xyz[:2] if req.start is not None else np.zeros(2)
            datum = float(terrain.with_datum(0.0).require(anchor[None], "the take-off point")[0])
            terrain = terrain.with_datum(datum)
            for what, p in poses:
                if p is not None:
                    terrain.require(p.xyz[None, :2], what)
            structures = tuple(_standing(s, terrain) for s in self.structures)

        def lift(p: Pose | None) -> Pose | None:
            if p is None:
                return None
            x, y, _ = p.position
            ground = 0.0 if terrain is None else float(terrain.ground(np.array([[x, y]]))[0])
            return dataclasses.replace(p, position=(x, y, agl[id(p)] + ground))

        request = dataclasses.replace(
            req, start=lift(req.start), end=lift(req.end),
            keyviews=tuple(dataclasses.replace(k, pose=lift(k.pose)) for k in req.keyviews))
        return dataclasses.replace(self, structures=structures, request=request, terrain=terrain)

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


def _standing(s: Structure, terrain: Terrain) -> Structure:
    """``s`` on the terrain; a context area (never a no-fly zone) may reach past the model."""
    try:
        return s.on_ground(*terrain.range_under(s.footprint, s.label))
    except TerrainError:
        if s.role is Role.IGNORED:
            return s.on_ground(0.0, 0.0)
        raise


def wrap_heading(deg: float | np.ndarray) -> float | np.ndarray:
    """Wrap a compass heading to (-180, 180]."""
    wrapped = -((-np.asarray(deg, dtype=float) + 180.0) % 360.0) + 180.0
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped
