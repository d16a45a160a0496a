"""Landmark surface samples and saliency (paper §4.1, Fig. 4): areas, normals, features, symmetry."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from shapely.geometry import Point, box

from planner import GeoOrigin, RequestError, Role, Scene, Structure
from planner.field.saliency import landmark_saliency, landmark_structures, landmark_surface


def scene_of(*structures: Structure) -> Scene:
    return Scene(structures=structures, origin=GeoOrigin(47.0, 8.0))


def part(footprint, height: float, name: str = "Tower") -> Structure:
    return Structure(footprint, height, role=Role.LANDMARK, group="Tower", name=name)


TOWER = scene_of(part(box(-15, -15, 15, 15), 60.0))


def test_samples_cover_walls_and_roof_with_outward_normals() -> None:
    s = landmark_saliency(TOWER, "Tower")
    assert s.area_m2.sum() == pytest.approx(30 * 30 + 4 * 30 * 60)
    assert 0.8 * 500 <= len(s.points) <= 1.25 * 500
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0)
    roof = s.normals[:, 2] > 0.5
    np.testing.assert_allclose(s.points[roof, 2], 60.0)
    step_out = s.points[~roof, :2] + 0.1 * s.normals[~roof, :2]
    assert not shapely.contains_xy(box(-15, -15, 15, 15), step_out[:, 0], step_out[:, 1]).any()
    assert np.all((s.saliency >= 0) & (s.saliency <= 1))


def test_edges_are_salient_and_wall_centres_are_not() -> None:
    wide = scene_of(part(box(-60, -10, 60, 10), 40.0))
    s = landmark_saliency(wide, "Tower")
    walls = s.normals[:, 2] < 0.5
    p, sal = s.points[walls], s.saliency[walls]
    corner = np.hypot(np.abs(p[:, 0]) - 60, np.abs(p[:, 1]) - 10) < s.spacing_m  # by a vertical edge
    assert sal[corner].min() > 0.9  # sharp vertical edges
    south = (p[:, 1] < -9.9) & (np.abs(p[:, 0]) < 20) & (np.abs(p[:, 2] - 20) < s.spacing_m)
    assert south.any() and sal[south].max() < 0.5  # middle of a long wall, halfway up
    top_row = (p[:, 1] < -9.9) & (p[:, 2] > 40 - s.spacing_m)
    assert sal[top_row].min() > 0.75  # along the roof outline


def test_roof_skeleton_is_salient_on_a_large_flat_landmark() -> None:
    hall = scene_of(part(box(-100, -50, 100, 50), 20.0))
    s = landmark_saliency(hall, "Tower")
    roof = s.normals[:, 2] > 0.5
    p, sal = s.points[roof], s.saliency[roof]
    spine = (np.abs(p[:, 1]) < s.spacing_m) & (np.abs(p[:, 0]) < 40)
    assert sal[spine].min() > 0.95  # the eroded rectangle is a strip along the long axis
    between = (np.abs(np.abs(p[:, 1]) - 30) < s.spacing_m / 2) & (np.abs(p[:, 0]) < 40)
    assert between.any() and sal[between].max() < sal[spine].min()


def test_curved_outline_has_no_sharp_vertical_edges() -> None:
    drum = scene_of(part(Point(0, 0).buffer(40, quad_segs=16), 50.0))
    s = landmark_saliency(drum, "Tower")
    mid = (s.normals[:, 2] < 0.5) & (np.abs(s.points[:, 2] - 25) < s.spacing_m)
    sal = s.saliency[mid]
    assert sal.max() < 0.5 and sal.max() - sal.min() < 0.05  # same all round, far from the rims


def test_square_tower_is_sampled_symmetrically() -> None:
    s = landmark_saliency(TOWER, "Tower")
    rotated = s.points @ np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]]).T  # +90 deg about z
    order = np.lexsort(np.round(s.points, 6).T)
    order_r = np.lexsort(np.round(rotated, 6).T)
    np.testing.assert_allclose(s.points[order], rotated[order_r], atol=1e-6)
    np.testing.assert_allclose(s.saliency[order], s.saliency[order_r], atol=1e-6)


def test_buried_surfaces_of_a_tower_on_its_podium_are_dropped() -> None:
    scene = scene_of(part(box(-40, -40, 40, 40), 15.0, "Podium"), part(box(-10, -10, 10, 10), 70.0, "Shaft"))
    s = landmark_saliency(scene, "Tower")
    under_tower = (np.abs(s.points[:, 0]) < 10) & (np.abs(s.points[:, 1]) < 10) & (s.points[:, 2] < 69)
    assert not under_tower.any()  # no podium roof below the shaft
    shaft_walls = (np.abs(np.max(np.abs(s.points[:, :2]), axis=1) - 10) < 1e-6) & (s.normals[:, 2] < 0.5)
    assert s.points[shaft_walls, 2].min() > 15  # no shaft wall inside the podium
    assert s.area_m2.sum() == pytest.approx(80 * 80 + 4 * 80 * 15 + 4 * 20 * 55, rel=0.05)


def test_surfaces_buried_in_a_neighbour_are_dropped() -> None:
    """A party wall against an attached neighbour, and the roof under a hall the map draws as a
    separate building, are not surface anyone can film (One London Wall in the real London file)."""
    neighbour = Structure(box(15, -15, 35, 15), 30.0, name="Next door")
    hall = Structure(box(-15, -15, -5, 15), 65.0, name="Hall")
    s = landmark_saliency(scene_of(part(box(-15, -15, 15, 15), 60.0), neighbour, hall), "Tower")
    party = (np.abs(s.points[:, 0] - 15) < 1e-6) & (s.normals[:, 0] > 0.5)
    assert s.points[party, 2].min() > 30  # the east wall only above the neighbour's roof
    roof = s.normals[:, 2] > 0.5
    assert s.points[roof, 0].min() > -5  # no roof under the hall
    assert s.area_m2.sum() == pytest.approx(20 * 30 + 30 * 30 + 3 * 30 * 60, rel=0.05)  # roof, east, W+N+S


def test_surface_alone_is_the_salient_surface_without_saliency() -> None:
    """landmark_surface (the shot metrics' rays) gives landmark_saliency's samples exactly, for a
    landmark of parts on a podium beside a neighbour, at the shot metrics' count and the field's."""
    neighbour = Structure(box(40, -15, 60, 15), 30.0, name="Next door")
    scene = scene_of(part(box(-40, -40, 40, 40), 15.0, "Podium"), part(box(-10, -10, 10, 10), 70.0, "Shaft"),
                     part(Point(25, 25).buffer(8), 40.0, "Drum"), neighbour)
    for samples in (200, 500):
        full, bare = landmark_saliency(scene, "Tower", samples=samples), landmark_surface(scene, "Tower", samples=samples)
        for name in ("points", "normals", "area_m2"):
            np.testing.assert_array_equal(getattr(bare, name), getattr(full, name))
        assert not hasattr(bare, "saliency")


def test_ends_below_is_searchsorted_within_each_ring() -> None:
    """The wall sampler finds each sample's edge for every ring in one sort: the same index as
    np.searchsorted in its own ring, ties (an arc length equal to an edge's end) included."""
    from planner.field.saliency import _ends_below, _Prisms

    scene = scene_of(part(box(-40, -40, 40, 40).difference(box(-10, -10, 10, 10)), 15.0, "Courtyard"),
                     part(Point(60, 0).buffer(8), 40.0, "Drum"), part(box(80, 0, 81, 3), 5.0, "Post"))
    sides = _Prisms(landmark_structures(scene, "Tower")).sides
    rng = np.random.default_rng(2)
    ring = np.repeat(np.arange(len(sides.ring_start)), 40)
    last = sides.end[sides.ring_start + sides.ring_edges - 1]
    arc = rng.uniform(0, 1.1, len(ring)) * last[ring]
    arc[::5] = sides.end[sides.ring_start[ring[::5]] + rng.integers(0, 3, len(ring[::5]))]  # on an end
    got = _ends_below(sides, arc, ring)
    for r in range(len(sides.ring_start)):
        ends = sides.end[sides.ring_start[r]:sides.ring_start[r] + sides.ring_edges[r]]
        np.testing.assert_array_equal(got[ring == r], np.searchsorted(ends, arc[ring == r]))


def test_unknown_landmark_is_a_request_error() -> None:
    with pytest.raises(RequestError, match="Tower"):
        landmark_saliency(TOWER, "Nope")
