"""Property tests of the no-fly zones against shapely distances (DESIGN §4), public API only.

The oracle: a point is *certainly inside* structure j's zone when its horizontal distance to the
footprint is below r_s and its height is between base - r_s and top + r_s (a little margin
either way); it is *certainly outside* when every structure is at least r_s away in 3D. Zones
may be drawn a little larger than the exact Minkowski sum (polygonised disks), never smaller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import box

from planner import GeoOrigin, Role, Safety, Scene, Settings, Structure
from planner.pipeline import min_clearance
from planner.safety import PairDistance

EPS = 1e-6
GROW = 1.02  # zones may exceed the exact dilation by this factor of r_s, not more


@st.composite
def structures(draw: st.DrawFn) -> Structure:
    """A rotated box, an L or a courtyard block, grounded or lifted, sometimes mere context."""
    x, y = draw(st.floats(-80, 80)), draw(st.floats(-80, 80))
    w, d = draw(st.floats(4, 60)), draw(st.floats(4, 60))
    shape = draw(st.sampled_from(["box", "L", "courtyard"]))
    poly = box(x - w / 2, y - d / 2, x + w / 2, y + d / 2)
    if shape == "L":
        poly = poly.difference(box(x, y, x + w, y + d))
    elif shape == "courtyard" and min(w, d) > 12:
        poly = poly.difference(box(x - w / 4, y - d / 4, x + w / 4, y + d / 4))
    poly = affinity.rotate(poly, draw(st.floats(0, 90)), origin=(x, y))
    lifted = draw(st.booleans()) and draw(st.booleans())
    base = draw(st.floats(45, 70)) if lifted else 0.0  # lifted well above r_s, or on the ground
    height = base + draw(st.floats(3, 60))
    role = Role.IGNORED if draw(st.integers(0, 7)) == 0 else Role.OBSTACLE
    return Structure(footprint=poly, height_m=height, base_m=base, role=role,
                     source_id=f"s{draw(st.integers(0, 10**6))}")


@dataclass(frozen=True)
class World:
    scene: Scene
    safety: Safety
    solid: list[Structure]

    @property
    def r(self) -> float:
        return self.scene.settings.safety_radius_m

    def horizontal(self, pts: np.ndarray) -> np.ndarray:
        """(N, S) horizontal distance from each point to each non-context footprint."""
        xy = shapely.points(pts[:, 0], pts[:, 1])
        return np.array([shapely.distance(s.footprint, xy) for s in self.solid]).reshape(-1, len(pts)).T

    def vertical(self, pts: np.ndarray) -> np.ndarray:
        """(N, S) vertical gap from each point to each structure's height range."""
        z = pts[:, 2:3]
        base = np.array([s.base_m for s in self.solid])
        top = np.array([s.height_m for s in self.solid])
        return np.maximum(0.0, np.maximum(z - top, base - z))

    def distance(self, pts: np.ndarray) -> np.ndarray:
        """(N, S) exact 3D distance from each point to each extruded footprint."""
        return np.hypot(self.horizontal(pts), self.vertical(pts))

    def certainly_inside(self, pts: np.ndarray, margin: float = 1e-3) -> np.ndarray:
        """(N,) points strictly inside the exact zone of some structure."""
        return ((self.horizontal(pts) < self.r - margin) & (self.vertical(pts) < self.r - margin)).any(axis=1)

    def possibly_inside(self, pts: np.ndarray, slack: float = 0.0) -> np.ndarray:
        """(N, S) where a zone drawn up to GROW x r_s wide and a prism in height may reach."""
        return (self.horizontal(pts) <= self.r * GROW + slack + EPS) & (self.vertical(pts) <= self.r + slack + EPS)


@st.composite
def worlds(draw: st.DrawFn) -> World:
    items = draw(st.lists(structures(), min_size=1, max_size=6))
    radius = draw(st.sampled_from([5.0, 12.5, 20.0, 30.0]))
    scene = Scene(structures=tuple(items), origin=GeoOrigin(0.0, 0.0),
                  settings=Settings(safety_radius_m=radius, ceiling_m=140.0))
    return World(scene, Safety.of(scene), [s for s in items if s.role is not Role.IGNORED])


@st.composite
def probe_points(draw: st.DrawFn, world: World, n: int = 300) -> np.ndarray:
    """Random points, half of them within a metre of some zone's wall or roof."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    free = np.column_stack([rng.uniform(-180, 180, n), rng.uniform(-180, 180, n), rng.uniform(0, 150, n)])
    if not world.solid:
        return free
    near = []
    for s in world.solid:
        ring = s.footprint.buffer(world.r).exterior
        t = rng.uniform(0, ring.length, n // (2 * len(world.solid)) + 1)
        xy = shapely.get_coordinates(shapely.line_interpolate_point(ring, t)) + rng.normal(0, 0.5, (len(t), 2))
        z = rng.uniform(0, s.height_m + world.r + 2, len(t))
        roof = rng.random(len(t)) < 0.3
        z[roof] = s.height_m + world.r + rng.normal(0, 0.5, roof.sum())
        near.append(np.column_stack([xy, z]))
    return np.vstack([free, *near])


@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_in_zone_agrees_with_distances(data: st.DataObject) -> None:
    world = data.draw(worlds())
    pts = data.draw(probe_points(world))
    inside = world.safety.in_zone(pts)
    if not world.solid:
        assert not inside.any()
        return
    # Reported outside: at least r_s from every structure in 3D.
    assert (world.distance(pts[~inside]) >= world.r - EPS).all()
    # Reported inside: some zone, drawn at most a little wide, really reaches the point.
    assert world.possibly_inside(pts[inside]).any(axis=1).all()
    # And nothing certainly inside is missed.
    assert inside[world.certainly_inside(pts)].all()


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_context_areas_have_no_zone(data: st.DataObject) -> None:
    world = data.draw(worlds())
    for s in world.scene.structures:
        if s.role is Role.IGNORED:
            c = s.footprint.representative_point()
            pts = np.array([[c.x, c.y, z] for z in (1.0, 30.0, 90.0)])
            others = world.possibly_inside(pts).any(axis=1) if world.solid else np.zeros(3, bool)
            assert not (world.safety.in_zone(pts) & ~others).any()


@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_flyable_is_outside_zones_and_between_floor_and_ceiling(data: st.DataObject) -> None:
    world = data.draw(worlds())
    pts = data.draw(probe_points(world))
    ok = world.safety.flyable(pts)
    floor, ceiling = world.scene.settings.floor_m, world.scene.settings.ceiling_m
    in_band = (pts[:, 2] >= floor - 1e-6) & (pts[:, 2] <= ceiling + 1e-6)  # out_of_altitude's tolerance
    assert not (ok & ~in_band).any()
    if world.solid:
        assert (world.distance(pts[ok]) >= world.r - EPS).all()
        assert not (ok & world.certainly_inside(pts)).any()


def segment_samples(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    return a[:, None, :] + (b - a)[:, None, :] * t


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_segments_agree_with_dense_sampling(data: st.DataObject) -> None:
    world = data.draw(worlds())
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    m, n = 40, 300
    a = np.column_stack([rng.uniform(-180, 180, m), rng.uniform(-180, 180, m), rng.uniform(0, 150, m)])
    b = np.column_stack([rng.uniform(-180, 180, m), rng.uniform(-180, 180, m), rng.uniform(0, 150, m)])
    b[: m // 3, 2] = a[: m // 3, 2]  # level legs, the common case in a flight
    hit = world.safety.segment_zone_index(a, b)
    if not world.solid:
        assert (hit == -1).all()
        return
    samples = segment_samples(a, b, n).reshape(-1, 3)
    h = world.horizontal(samples).reshape(m, n, -1)  # (m, n, S)
    v = world.vertical(samples).reshape(m, n, -1)
    crossed = ((h < world.r - 1e-3) & (v < world.r - 1e-3)).any(axis=(1, 2))  # certainly inside
    missed = np.flatnonzero(crossed & (hit < 0))
    assert not len(missed), f"segments {missed} cross a zone the check missed"
    step = (np.linalg.norm(b - a, axis=1) / (n - 1))[:, None, None]
    near = (h <= world.r * GROW + step + EPS) & (v <= world.r + step + EPS)
    for k in np.flatnonzero(hit >= 0):
        j = world.solid.index(world.safety.structures[hit[k]])
        assert near[k, :, j].any(), f"segment {k} reported in zone {j}, which is nowhere near"


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_short_legs_the_height_raster_clears_are_clear_by_the_exact_test(data: st.DataObject) -> None:
    """Legs within two raster cells each way (a flight's half-metre legs) higher than every zone
    meeting their cells skip the exact test: the same answer, leg by leg, as testing them all."""
    world = data.draw(worlds())
    if not world.solid:
        return
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    a = data.draw(probe_points(world))
    b = a + rng.normal(0.0, world.safety.raster.cell, a.shape)
    b[::3, 2] = a[::3, 2]  # level legs
    exact = Safety.of(world.scene)
    exact.raster.above_cells = lambda a, b: np.zeros(len(a), bool)  # every leg to the exact test
    cleared = world.safety.raster.above_cells(a, b)
    assert cleared.any() and not cleared.all()
    np.testing.assert_array_equal(world.safety.segment_zone_index(a, b), exact.segment_zone_index(a, b))
    assert (exact.segment_zone_index(a[cleared], b[cleared]) == -1).all()


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_polyline_violation_is_the_first_real_one(data: st.DataObject) -> None:
    world = data.draw(worlds())
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    pts = np.column_stack([rng.uniform(-150, 150, 8), rng.uniform(-150, 150, 8), rng.uniform(10, 150, 8)])
    safety, n = world.safety, 400
    found = safety.polyline_violation(pts)
    legs = segment_samples(pts[:-1], pts[1:], n)

    def leg_clear(k: int) -> bool:
        inside = world.certainly_inside(legs[k]) if world.solid else np.zeros(n, bool)
        return not inside.any() and not safety.out_of_altitude(legs[k][[0, -1]]).any()

    if found is None:
        assert safety.flyable(pts).all()
        assert all(leg_clear(k) for k in range(len(pts) - 1))
        return
    i = found.index
    assert safety.flyable(pts[:i]).all()
    assert all(leg_clear(k) for k in range(i - 1))
    vertex_bad = not safety.flyable(pts[i:i + 1])[0]
    leg_bad = i < len(pts) - 1 and safety.segment_zone_index(pts[i:i + 1], pts[i + 1:i + 2])[0] >= 0
    assert vertex_bad or leg_bad
    assert found.describe()


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_clearance_is_the_distance_to_the_nearest_structure(data: st.DataObject) -> None:
    world = data.draw(worlds())
    if not world.solid:
        return
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    pts = np.column_stack([rng.uniform(-150, 150, 40), rng.uniform(-150, 150, 40), rng.uniform(0, 140, 40)])
    distance = world.distance(pts)
    outside = (distance > 0.05).all(axis=1)
    reach = 80.0  # farther than this, clearance reports the reach itself
    got = world.safety.clearance(pts[outside], reach_m=reach)
    want = np.minimum(distance[outside].min(axis=1), reach)
    assert np.allclose(got, want, atol=0.01)


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_pair_distances_are_those_of_one_model_of_all_structures(data: st.DataObject) -> None:
    """Measured against one structure at a time, each distance is that of a model of that one
    alone, and the least over the structures is bit for bit that of one model of them all."""
    world = data.draw(worlds())
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    pts = np.column_stack([rng.uniform(-150, 150, 30), rng.uniform(-150, 150, 30), rng.uniform(0, 140, 30)])
    safety = world.safety
    pair = PairDistance(safety)
    every = np.arange(len(safety.structures))
    each = np.array([[pair(p, i) for i in every] for p in pts]).reshape(len(pts), -1)
    for i in every:
        assert np.array_equal(np.minimum(each[:, i], 1e9), safety.distance_to(pts, np.array([i]), 1e9))
    assert np.array_equal(np.minimum(each.min(axis=1, initial=np.inf), 80.0), safety.distance_to(pts, every, 80.0))


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_least_clearance_of_a_flight_is_that_of_every_point(data: st.DataObject) -> None:
    """min_clearance (lower bounds, pairs measured in their order) equals measuring every point
    of a wandering flight among the structures, near or beyond the reach."""
    world = data.draw(worlds())
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    steps = rng.normal(0.0, 4.0, (300, 3))
    pts = np.array([rng.uniform(-150, 150), rng.uniform(-150, 150), rng.uniform(0, 140)]) + np.cumsum(steps, axis=0)
    assert min_clearance(world.safety, pts) == float(world.safety.clearance(pts).min())


def test_zone_is_r_s_wide_and_r_s_above_the_roof() -> None:
    """A worked example with numbers a reader can check by hand."""
    tower = Structure(footprint=box(-10, -10, 10, 10), height_m=50.0)
    scene = Scene(structures=(tower,), origin=GeoOrigin(0.0, 0.0))
    safety = Safety.of(scene)
    r = scene.settings.safety_radius_m
    pts = np.array([[10 + r - 0.5, 0, 30], [10 + r + 0.5, 0, 30], [0, 0, 50 + r - 0.5],
                    [0, 0, 50 + r + 0.5], [10 + r / math.sqrt(2) + 1, 10 + r / math.sqrt(2) + 1, 30]])
    assert safety.in_zone(pts).tolist() == [True, False, True, False, False]
    a, b = np.array([[-60.0, 25.0, 30.0], [-60.0, 29.5, 30.0]]), np.array([[60.0, 25.0, 30.0], [60.0, 29.5, 30.0]])
    assert safety.segment_zone_index(a, b).tolist() == [0, 0]
    over = np.array([[-60.0, 0.0, 71.0]]), np.array([[60.0, 0.0, 71.0]])
    assert safety.segment_zone_index(*over).tolist() == [-1]
    assert safety.clearance(np.array([[40.0, 0.0, 20.0]]), reach_m=100.0)[0] == pytest.approx(30.0, abs=0.01)
    violation = safety.polyline_violation(np.array([[-60.0, 0, 30], [60.0, 0, 30]]))
    assert violation is not None and violation.index == 0 and violation.kind == "no-fly zone"
    assert safety.polyline_violation(np.array([[-60.0, 0, 71], [60.0, 0, 71]])) is None
    low = safety.polyline_violation(np.array([[-60.0, 0, 71], [-60.0, 0, 10]]))
    assert low is not None and low.index == 1 and low.kind == "below floor"


def test_height_raster_claims_only_what_the_zones_hold() -> None:
    """The raster's grids against exact point tests at every cell centre: a covered top belongs to
    a zone holding the whole cell centre column up to it, a cell outside every touched top is
    outside every zone, and the lifted grids exist only with a lifted zone."""
    courtyard = box(-40, -40, 40, 40).difference(box(-15, -15, 15, 15))
    parts = shapely.MultiPolygon([box(60, -10, 80, 10), box(90, -10, 110, 10)])
    grounded = (Structure(footprint=courtyard, height_m=30.0), Structure(footprint=parts, height_m=55.0),
                Structure(footprint=box(-20, 50, 20, 70), height_m=80.0))
    lifted = Structure(footprint=box(-100, -20, -70, 20), height_m=90.0, base_m=60.0)
    for items in (grounded, grounded + (lifted,)):
        safety = Safety.of(Scene(structures=items, origin=GeoOrigin(0.0, 0.0)))
        r = safety.raster
        assert (r.lifted_low is None) == (len(items) == len(grounded))
        jj, ii = np.indices(r.covered.shape)
        xy = np.column_stack([r.x0 + (ii.ravel() + 0.5) * r.cell, r.y0 + (jj.ravel() + 0.5) * r.cell])
        holding = np.array([[shapely.intersects_xy(z, *xy.T)] for z in safety.zones])[:, 0]  # (zones, cells)
        best = np.max(np.where(holding, safety.tops[:, None], -np.inf), axis=0)
        covered, touched = r.covered.ravel(), r.touched.ravel()
        assert np.isfinite(covered).sum() > 1000
        assert (covered <= np.where(np.isfinite(safety.bottoms)[:, None], -np.inf, best[None]).max(axis=0) + 1e-4).all()
        assert (touched >= best - 1e-4).all() and (touched >= covered).all() and (touched >= r.crossed.ravel()).all()
        inside, unsure = r.classify(np.column_stack([xy, np.full(len(xy), 20.0)]))
        assert not (inside & unsure).any() and (safety.zone_index(np.column_stack([xy, np.full(len(xy), 20.0)]))[inside] >= 0).all()
        if r.lifted_low is not None:
            over = np.array([[-85.0, 0.0, 75.0], [-85.0, 0.0, 30.0]])
            assert r.needs_exact(over).tolist() == [True, False] and safety.in_zone(over).tolist() == [True, False]
        # on and off the grid, the cell's own heights decide: covered at or below the covered top,
        # unsure up to the crossed top, between the lifted grids the exact test
        rng = np.random.default_rng(len(items))
        pts = np.column_stack([rng.uniform(r.x0 - 30, r.x0 + r.cell * (r.covered.shape[1] + 30), 50000),
                               rng.uniform(r.y0 - 30, r.y0 + r.cell * (r.covered.shape[0] + 30), 50000),
                               rng.uniform(0.0, 100.0, 50000)])
        i, j = np.floor((pts[:, 0] - r.x0) / r.cell).astype(int), np.floor((pts[:, 1] - r.y0) / r.cell).astype(int)
        on = (i >= 0) & (j >= 0) & (i < r.covered.shape[1]) & (j < r.covered.shape[0])
        assert 0.05 < 1 - on.mean() < 0.5
        ic, jc, z = np.where(on, i, 0), np.where(on, j, 0), pts[:, 2]
        inside, unsure = r.classify(pts)
        np.testing.assert_array_equal(inside, on & (z <= r.covered[jc, ic]))
        np.testing.assert_array_equal(unsure, on & (z > r.covered[jc, ic]) & (z <= r.crossed[jc, ic]))
        assert inside.any() and unsure.any()
        if r.lifted_low is not None:
            lifted = on & (z >= r.lifted_low[jc, ic]) & (z <= r.lifted_high[jc, ic])
            np.testing.assert_array_equal(r.needs_exact(pts), lifted)
            assert lifted.any()
        else:
            assert not r.needs_exact(pts).any()


# ---- prism meshes ---------------------------------------------------------------------------------

_COURTYARD = box(0, 0, 30, 20).difference(box(5, 5, 12, 15)).difference(box(18, 7, 25, 16))  # two holes
_MESH_POLYS = [box(0, 0, 10, 10), affinity.rotate(box(0, 0, 40, 10).union(box(0, 0, 10, 30)), 17.0),
               _COURTYARD, *shapely.MultiPolygon([box(50, 0, 60, 5), box(70, 0, 75, 40)]).geoms,
               shapely.Polygon(), box(-30, -30, -20, -5).difference(box(-27, -27, -23, -23))]


def test_prism_meshes_are_closed_and_cover_each_prism_surface() -> None:
    """Every polygon's part of the batch mesh is closed (each edge shared by exactly two of its
    triangles), its caps cover the footprint at the base and at the top, and its walls the
    perimeter times the height, holes included. (Winding follows the rings' orientation: ray
    casting and distances do not read it.)"""
    from planner.safety import prism_meshes

    base = np.arange(len(_MESH_POLYS), dtype=float)
    top = base + 7.5 + np.arange(len(_MESH_POLYS))
    verts, faces, part = prism_meshes(_MESH_POLYS, base, top)
    assert set(part.tolist()) == {i for i, p in enumerate(_MESH_POLYS) if not p.is_empty}
    for k, poly in enumerate(_MESH_POLYS):
        f = faces[part == k]
        if poly.is_empty:
            continue
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        _, shared = np.unique(edges, axis=0, return_counts=True)
        assert (shared == 2).all()
        tri = verts[f]
        area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) / 2.0
        z = tri[:, :, 2]
        for level in (base[k], top[k]):
            assert area[(z == level).all(axis=1)].sum() == pytest.approx(poly.area, rel=1e-9)
        wall = ~(z == z[:, :1]).all(axis=1)
        assert area[wall].sum() == pytest.approx(poly.length * (top[k] - base[k]), rel=1e-9)


def test_prism_meshes_of_many_is_each_one_in_turn() -> None:
    """The batch (one pass over every ring) equals the meshes of the polygons one at a time, each
    offset by the vertices before it: the same triangles in the same order."""
    from planner.safety import prism_meshes

    base, top = np.linspace(0, 5, len(_MESH_POLYS)), np.linspace(10, 40, len(_MESH_POLYS))
    verts, faces, part = prism_meshes(_MESH_POLYS, base, top)
    offset = 0
    for k, poly in enumerate(_MESH_POLYS):
        v, f, p = prism_meshes([poly], base[k:k + 1], top[k:k + 1])
        np.testing.assert_array_equal(faces[part == k], f + offset)
        np.testing.assert_array_equal(verts[offset:offset + len(v)], v)
        assert (p == 0).all()
        offset += len(v)
    assert offset == len(verts)
    empty = prism_meshes([], [], [])
    assert empty[0].shape == (0, 3) and empty[1].shape == (0, 3) and len(empty[2]) == 0
