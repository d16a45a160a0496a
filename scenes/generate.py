"""Write the sample scenes in this folder. Deterministic: running it again reproduces the files.

    python scenes/generate.py

Six synthetic scenes model the test sites of Xie et al. 2018 (Figs. 1, 2, 11, 12, 13, 14): a
street grid of blocks 6-45 m high, with wide avenues the drone can pass along, around landmarks
that stand out. A seventh, the hill town, stands on a synthetic elevation model (a GeoTIFF in
UTM written beside it) with a hill between two of its landmarks. Their buildings are invented; the geographic origins are only plausible places
to put them. Two more scenes are real OpenStreetMap data (London, New York) converted from
``../shared/scenes/real/`` with landmarks and views added; see README.md for provenance.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry import Point, Polygon, box

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from planner.geodesy import to_local
from planner.io import load_scene, load_terrain, save_scene
from planner.safety import Safety
from planner.scene import (
    FlightRequest,
    GeoOrigin,
    Pose,
    Role,
    Scene,
    Structure,
    Surface,
)

SEED = 2018
REAL = HERE.parent.parent / "shared" / "scenes" / "real"
OSM_CREDIT = "© OpenStreetMap contributors, ODbL 1.0"
SYNTHETIC_CREDIT = "Synthetic scene made by scenes/generate.py (Flyby Studio, MIT); the buildings are not real"
CLEARANCE_M = 45.0  # no ordinary building this close to a landmark or a view
HEIGHTS_M = np.array([6, 9, 12, 15, 18, 21, 24, 30, 36, 45], dtype=float)
HEIGHT_WEIGHTS = np.array([8, 12, 14, 14, 12, 10, 8, 6, 4, 2], dtype=float)


# ---- shapes ---------------------------------------------------------------------------------


def rect(x: float, y: float, w: float, d: float, angle: float = 0.0) -> Polygon:
    """A w x d rectangle centred on (x, y), turned ``angle`` degrees anticlockwise."""
    return affinity.rotate(box(x - w / 2, y - d / 2, x + w / 2, y + d / 2), angle)


def ellipse(x: float, y: float, a: float, b: float, angle: float = 0.0) -> Polygon:
    return affinity.rotate(affinity.scale(Point(x, y).buffer(1.0, quad_segs=16), a, b), angle)


def ring(x: float, y: float, outer: tuple[float, float], inner: tuple[float, float]) -> Polygon:
    """An elliptical ring, like a stadium's stands around the pitch."""
    return ellipse(x, y, *outer).difference(ellipse(x, y, *inner))


def arc_hall(x: float, y: float, r_in: float, r_out: float, a0: float, a1: float) -> Polygon:
    """A curved hall: the band between two circles about (x, y), from angle a0 to a1 (degrees)."""
    t = np.radians(np.linspace(a0, a1, 40))
    outer = np.column_stack([x + r_out * np.cos(t), y + r_out * np.sin(t)])
    inner = np.column_stack([x + r_in * np.cos(t[::-1]), y + r_in * np.sin(t[::-1])])
    return Polygon(np.vstack([outer, inner]))


def ngon(x: float, y: float, r: float, n: int, angle: float = 0.0) -> Polygon:
    t = np.radians(angle + np.arange(n) * 360.0 / n)
    return Polygon(np.column_stack([x + r * np.cos(t), y + r * np.sin(t)]))


def cross(x: float, y: float, nave: float, transept: float, width: float, angle: float = 0.0) -> Polygon:
    """A Latin cross: the nave along x, the transept crossing it a third of the way along."""
    arm = rect(x + nave / 6, y, width, transept)
    return affinity.rotate(rect(x, y, nave, width).union(arm), angle, origin=(x, y))


# ---- scene assembly -------------------------------------------------------------------------


@dataclass(frozen=True)
class Part:
    footprint: Polygon
    height_m: float
    base_m: float = 0.0


@dataclass(frozen=True)
class Site:
    """One synthetic scene: where it is, its landmarks, its water and its two views."""

    file: str
    name: str
    origin: GeoOrigin
    half_m: tuple[float, float]  # the street grid covers [-hx, hx] x [-hy, hy]
    landmarks: dict[str, tuple[Part, ...]]
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    grid_angle_deg: float = 0.0
    block_m: float = 90.0
    water: Polygon | None = None
    order: tuple[str, ...] | None = None
    context: tuple[tuple[str, Polygon], ...] = ()  # named areas drawn but not avoided (piers)


def street_grid(site: Site, rng: np.random.Generator, keep_clear: shapely.Geometry) -> list[Structure]:
    """Blocks on a grid with 20 m streets and a 50 m avenue every fourth street; some are parks."""
    hx, hy = site.half_m
    reach = math.hypot(hx, hy)
    edges = []
    pos = -reach
    for k in range(1000):
        if pos > reach:
            break
        street = 50.0 if k % 4 == 0 else 20.0
        edges.append((pos + street, pos + street + site.block_m))
        pos += street + site.block_m
    frame = box(-hx, -hy, hx, hy)
    out = []
    for x0, x1 in edges:
        for y0, y1 in edges:
            if rng.random() < 0.18:
                continue  # a park or a square
            for lot in _lots(rng, x0, y0, x1, y1):
                lot = affinity.rotate(lot, site.grid_angle_deg, origin=(0, 0))
                if not frame.contains(lot) or lot.intersects(keep_clear):
                    continue
                height = float(rng.choice(HEIGHTS_M, p=HEIGHT_WEIGHTS / HEIGHT_WEIGHTS.sum()))
                height = float(np.clip(height + rng.integers(-2, 3), 6, 45))
                out.append(Structure(footprint=lot, height_m=height,
                                     source_id=f"block/{len(out) + 1}"))
    return out


def _lots(rng: np.random.Generator, x0: float, y0: float, x1: float, y1: float) -> list[Polygon]:
    """A block's buildings, set back from the street: a courtyard block, or one to three slabs."""
    inset = float(rng.uniform(4, 10))
    x0, y0, x1, y1 = x0 + inset, y0 + inset, x1 - inset, y1 - inset
    if rng.random() < 0.15:
        wing = float(rng.uniform(14, 20))
        return [box(x0, y0, x1, y1).difference(box(x0 + wing, y0 + wing, x1 - wing, y1 - wing))]
    n = int(rng.choice([1, 2, 3], p=[0.45, 0.4, 0.15]))
    gap = 12.0
    width = (x1 - x0 - gap * (n - 1)) / n
    return [box(x0 + i * (width + gap), y0, x0 + i * (width + gap) + width, y1) for i in range(n)]


def facing(frm: tuple[float, float, float], to: tuple[float, float]) -> Pose:
    """A pose at ``frm`` looking towards ``to``, tilted a little down."""
    heading = math.degrees(math.atan2(to[0] - frm[0], to[1] - frm[1]))
    return Pose(frm, heading_deg=heading, tilt_deg=-15.0)


def synthetic(site: Site, seed: int) -> Scene:
    landmarks = [Structure(footprint=p.footprint, height_m=p.height_m, base_m=p.base_m, name=name,
                           source_id=f"{_slug(name)}/{i + 1}", role=Role.LANDMARK, group=name)
                 for name, parts in site.landmarks.items() for i, p in enumerate(parts)]
    views = [Point(site.start[:2]), Point(site.end[:2])]
    clear = shapely.union_all([s.footprint for s in landmarks] + views).buffer(CLEARANCE_M)
    if site.water is not None:
        clear = clear.union(site.water)
    obstacles = street_grid(site, np.random.default_rng(seed), clear)
    water = (("Sea", site.water, Surface.WATER),) if site.water is not None else ()
    context = [Structure(footprint=g, height_m=0.0, name=n, source_id=f"{_slug(n)}/1", role=Role.IGNORED,
                         surface=surface)
               for n, g, surface in water + tuple((n, g, Surface.PAVED) for n, g in site.context)]
    scene = Scene(structures=tuple(landmarks + obstacles + context), origin=site.origin,
                  name=site.name, attribution=SYNTHETIC_CREDIT)
    return with_views(scene, site.start, site.end, site.order or tuple(site.landmarks), site.order)


def with_views(scene: Scene, start: tuple[float, float, float], end: tuple[float, float, float],
               names: Sequence[str], order: tuple[str, ...] | None = None) -> Scene:
    """Start facing the first of ``names`` (the landmarks in visiting order), end facing the last."""
    first, last = (scene.landmark_footprint(n).centroid for n in (names[0], names[-1]))
    return scene.with_request(FlightRequest(start=facing(start, (first.x, first.y)),
                                            end=facing(end, (last.x, last.y)), order=order))


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in name.lower()).strip("-")


# ---- the six synthetic sites ----------------------------------------------------------------

SITES = (
    Site(
        file="fig1_three_landmarks", name="Three landmarks (paper Fig. 1)",
        origin=GeoOrigin(38.7075, -9.1450), half_m=(750, 650), grid_angle_deg=8.0,
        landmarks={
            "Cathedral": (Part(cross(-330, 120, 100, 64, 26, 15), 32.0),
                          Part(Point(-313, 125).buffer(13, quad_segs=12), 62.0)),
            "Clock Tower": (Part(rect(140, 260, 16, 16, 8), 78.0),),
            "Museum": (Part(rect(330, -200, 120, 70, 8).difference(rect(330, -200, 56, 30, 8)), 24.0),),
        },
        water=box(-750, -650, 750, -470),
        start=(-600, -560, 45.0), end=(600, -560, 45.0),
    ),
    Site(
        file="fig2_four_landmarks", name="Four landmarks (paper Fig. 2)",
        origin=GeoOrigin(-33.8610, 151.2050), half_m=(700, 600), grid_angle_deg=-12.0,
        landmarks={
            "Twin Towers": (Part(rect(-300, -150, 30, 30), 92.0), Part(rect(-240, -150, 30, 30), 92.0),
                            Part(rect(-270, -150, 34, 12), 66.0, base_m=58.0)),
            "Opera House": (Part(ellipse(220, 330, 65, 38, 20), 34.0),),
            "Library": (Part(ngon(330, -180, 42, 6, 15), 28.0),),
            "Obelisk": (Part(rect(-40, 120, 9, 9), 52.0),),
        },
        water=box(-700, 480, 700, 600),
        start=(-620, 540, 50.0), end=(620, -520, 50.0),
    ),
    Site(
        file="city_bay", name="City Bay (paper Fig. 12)",
        origin=GeoOrigin(22.5080, 113.9400), half_m=(1000, 800), grid_angle_deg=5.0, block_m=120.0,
        landmarks={
            "Exhibition Hall": (Part(arc_hall(-350, -700, 200, 236, 35, 140), 22.0),),
            "Bay Tower": (Part(Point(300, 150).buffer(18, quad_segs=16), 98.0),),
            "Stadium": (Part(ring(-250, 420, (125, 100), (80, 58)), 30.0),),
        },
        water=box(-1000, -800, 1000, -600),
        start=(-900, -700, 40.0), end=(900, -700, 40.0),
        order=("Exhibition Hall", "Stadium", "Bay Tower"),
    ),
    Site(
        file="sunny_beach", name="Sunny Beach (paper Fig. 13)",
        origin=GeoOrigin(42.6950, 27.7070), half_m=(500, 1200), grid_angle_deg=0.0, block_m=100.0,
        landmarks={
            "Lighthouse": (Part(Point(395, 1050).buffer(5, quad_segs=12), 28.0),),
            "Grand Hotel": (Part(rect(250, 420, 62, 24, 90), 64.0),),
            "Beach Resort": (Part(rect(240, -250, 90, 330), 24.0),
                             Part(rect(180, -250, 40, 120), 40.0)),
            "Pier Pavilion": (Part(rect(470, -900, 30, 30), 12.0),),
        },
        water=box(380, -1200, 500, 1200).difference(box(380, 1030, 420, 1070)),
        context=(("Pier", rect(425, -900, 90, 8)),),
        start=(450, 1180, 50.0), end=(440, -1180, 50.0),
        order=("Lighthouse", "Grand Hotel", "Beach Resort", "Pier Pavilion"),
    ),
    Site(
        file="sea_world", name="Sea World (paper Fig. 14)",
        origin=GeoOrigin(22.4826, 113.9130), half_m=(750, 700), grid_angle_deg=-20.0,
        landmarks={
            "Cruise Ship": (Part(rect(-60, -420, 150, 26, 5), 30.0),),
            "Ocean Tower": (Part(rect(-200, -250, 20, 20), 86.0),),
            "Aquarium": (Part(Point(40, -230).buffer(34, quad_segs=16), 20.0),),
            "Sail Pavilion": (Part(Polygon([(-110, -90), (-40, -90), (-80, -30)]), 32.0),),
            "Harbour Hotel": (Part(rect(420, 380, 72, 30, 30), 56.0),),
        },
        water=box(-750, -700, 750, -470),
        start=(-650, -600, 45.0), end=(650, -600, 45.0),
    ),
    Site(
        file="single_tower", name="Single tower (paper Fig. 11)",
        origin=GeoOrigin(49.2890, -123.1210), half_m=(340, 320), grid_angle_deg=10.0, block_m=60.0,
        landmarks={"Harbour Tower": (Part(ngon(0, 0, 19, 8, 22.5), 82.0),)},
        water=box(-340, 220, 340, 320),
        start=(-180, 270, 40.0), end=(180, 270, 70.0),
    ),
)


# ---- the two real scenes --------------------------------------------------------------------


@dataclass(frozen=True)
class RealSite:
    file: str
    source: str
    name: str
    landmarks: tuple[str, ...]  # OSM names; building parts carry their outline's name
    start: tuple[float, float, float]
    end: tuple[float, float, float]


REAL_SITES = (
    RealSite("london", "london_city_thames__london.osm.pbf",
             "London: City and the Thames (OpenStreetMap)",
             ("St Paul's Cathedral", "London Stock Exchange", "Cromwell Tower"),
             start=(-450, -800, 60.0), end=(560, -760, 60.0)),
    RealSite("new_york", "nyc_west_village__nyc.osm.pbf",
             "New York: West Village and the High Line (OpenStreetMap)",
             ("The Memphis Downtown", "Superior Ink", "Church of the Village", "The Sequoia Building"),
             start=(-520, -1290, 60.0), end=(500, -380, 80.0)),
)


def real(site: RealSite) -> Scene:
    scene = load_scene(REAL / site.source)
    for name in site.landmarks:
        members = [i for i, s in enumerate(scene.structures) if s.name == name]
        if not members:
            raise SystemExit(f"{site.source}: no structure named {name!r}")
        for i in members:
            scene = scene.with_landmark(i, name)
    scene = with_views(scene, site.start, site.end, site.landmarks)
    return dataclasses.replace(scene, name=site.name, attribution=OSM_CREDIT, warnings=())


# ---- the hill town: a scene on an elevation model ------------------------------------------

HILL_TOWN = Site(
    file="hill_town", name="Hill town (terrain)",
    origin=GeoOrigin(43.7350, 7.4200), half_m=(650, 500), grid_angle_deg=10.0, block_m=110.0,
    landmarks={
        "Harbour Hall": (Part(rect(-430, -170, 70, 40, 10), 22.0),),
        "Castle": (Part(rect(-20, 330, 60, 40, -5), 26.0), Part(Point(10, 345).buffer(8, quad_segs=12), 40.0)),
        "Bell Tower": (Part(rect(430, -150, 14, 14, 10), 55.0),),
    },
    start=(-560, -420, 40.0), end=(560, -420, 40.0),
    order=("Harbour Hall", "Castle", "Bell Tower"),
)
HILL_DEM = "hill_town_dem.tif"
HILL_DEM_CRS = "EPSG:32632"  # UTM 32N, not the scene's frame: the reader reprojects it
HILL_DEM_CELL_M = 10.0


def hill_ground(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Ground AMSL (m) of the hill town in local metres: a shore rising inland, a 95 m hill between
    Harbour Hall and Bell Tower, and the castle's spur to the north."""
    shore = 2.0 + np.maximum(0.06 * (y + 400.0) + 0.02 * (x + 650.0), 0.0)
    hill = 95.0 * np.exp(-(((x - 10.0) / 150.0) ** 2 + ((y + 150.0) / 120.0) ** 2))
    spur = 45.0 * np.exp(-(((x + 20.0) / 160.0) ** 2 + ((y - 330.0) / 110.0) ** 2))
    return shore + hill + spur


def write_hill_dem(scene: Scene, path: Path) -> None:
    """The hill town's DEM as a float32 GeoTIFF in UTM, 10 m cells, covering the scene + 600 m."""
    import rasterio
    from pyproj import Transformer
    from affine import Affine

    to_utm = Transformer.from_crs("EPSG:4326", HILL_DEM_CRS, always_xy=True)
    from_utm = Transformer.from_crs(HILL_DEM_CRS, "EPSG:4326", always_xy=True)
    e0, n0 = to_utm.transform(scene.origin.lon, scene.origin.lat)
    half = np.array(HILL_TOWN.half_m) + 600.0
    left = math.floor((e0 - half[0]) / HILL_DEM_CELL_M) * HILL_DEM_CELL_M
    top = math.ceil((n0 + half[1]) / HILL_DEM_CELL_M) * HILL_DEM_CELL_M
    nx, ny = (int(2 * h / HILL_DEM_CELL_M) for h in half)
    east, north = np.meshgrid(left + HILL_DEM_CELL_M * (np.arange(nx) + 0.5),
                              top - HILL_DEM_CELL_M * (np.arange(ny) + 0.5))
    lon, lat = from_utm.transform(east.ravel(), north.ravel())
    x, y = to_local(scene.origin, lon, lat)
    heights = np.round(hill_ground(x, y), 2).reshape(ny, nx).astype(np.float32)
    profile = {"driver": "GTiff", "width": nx, "height": ny, "count": 1, "dtype": "float32",
               "crs": HILL_DEM_CRS, "transform": Affine(HILL_DEM_CELL_M, 0.0, left, 0.0, -HILL_DEM_CELL_M, top),
               "nodata": -9999.0, "compress": "deflate", "predictor": 3, "tiled": False}
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(heights, 1)
        dst.update_tags(AREA_OR_POINT="Area")


def hill_town(folder: Path = HERE) -> Scene:
    """The hill town standing on its DEM, written to ``folder``."""
    scene = synthetic(HILL_TOWN, SEED + 100)
    write_hill_dem(scene, folder / HILL_DEM)
    return load_terrain(folder / HILL_DEM, scene, HILL_DEM)


# ---- checks and output ----------------------------------------------------------------------


def check_reachable(scene: Scene) -> None:
    """Every landmark has flyable space beside it below the ceiling, not only above its neighbours."""
    safety = Safety.of(scene)
    for lm in scene.landmarks:
        outline = scene.landmark_footprint(lm.name).buffer(safety.radius_m + 15.0).exterior
        ground = np.array([outline.interpolate(t, normalized=True).coords[0] for t in np.linspace(0, 1, 72)])
        heights = np.linspace(safety.floor_m, safety.ceiling_m, 21)
        base = scene.ground(ground)  # 0 on flat ground
        pts = np.array([(x, y, g + z) for (x, y), g in zip(ground, base) for z in heights])
        if safety.flyable(pts).mean() < 0.2:
            raise SystemExit(f"{scene.name}: landmark {lm.name} is hemmed in")


def write(scene: Scene, file: str) -> None:
    check_reachable(scene)
    path = HERE / f"{file}.geojson"
    save_scene(scene, path)
    loaded = load_scene(path)  # validates start and end against the no-fly zones
    obstacles = sum(s.role is Role.OBSTACLE for s in loaded.structures)
    x0, y0, x1, y1 = loaded.extent
    print(f"{path.name}: {len(loaded.landmarks)} landmarks, {obstacles} obstacles, "
          f"{x1 - x0:.0f} x {y1 - y0:.0f} m")


def main() -> None:
    for k, site in enumerate(SITES):
        write(synthetic(site, SEED + k), site.file)
    write(hill_town(), HILL_TOWN.file)
    if REAL.is_dir():
        for site in REAL_SITES:
            write(real(site), site.file)
    else:
        print(f"{REAL} not found; the real scenes were not regenerated")


if __name__ == "__main__":
    main()
