"""Pinhole camera: field of view from the diagonal, compass/gimbal conventions, projection by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner import CameraSpec
from planner.field.camera import Camera, look_at, view_direction


def test_fov_from_84_degree_diagonal_and_16_9() -> None:
    cam = Camera()
    th, tv = math.tan(math.radians(cam.hfov) / 2), math.tan(math.radians(cam.vfov) / 2)
    assert th / tv == pytest.approx(16 / 9)
    assert math.hypot(th, tv) == pytest.approx(math.tan(math.radians(42.0)))
    assert cam.hfov == pytest.approx(76.25, abs=0.01)
    assert cam.vfov == pytest.approx(47.64, abs=0.01)
    square = Camera(CameraSpec(fov_diag_deg=90.0, aspect=1.0))
    assert square.hfov == pytest.approx(square.vfov)
    assert math.tan(math.radians(square.hfov) / 2) == pytest.approx(1 / math.sqrt(2))


@pytest.mark.parametrize("heading, tilt, expected", [
    (0, 0, (0, 1, 0)),  # north
    (90, 0, (1, 0, 0)),  # east
    (-90, 0, (-1, 0, 0)),  # west
    (180, -45, (0, -math.sqrt(0.5), -math.sqrt(0.5))),  # south, half down
    (37, -90, (0, 0, -1)),  # straight down, whatever the heading
])
def test_view_direction_conventions(heading: float, tilt: float, expected: tuple) -> None:
    d = view_direction(np.array([heading]), np.array([tilt]))
    assert d.shape == (1, 3)
    np.testing.assert_allclose(d[0], expected, atol=1e-12)


def test_view_direction_is_the_cameras_forward_axis_bit_for_bit() -> None:
    from planner.field.camera import camera_axes

    rng = np.random.default_rng(8)
    heading, tilt = rng.uniform(-180, 180, 500), rng.uniform(-90, 0, 500)
    np.testing.assert_array_equal(view_direction(heading, tilt), camera_axes(heading, tilt)[2])
    np.testing.assert_array_equal(view_direction(30.0, tilt), camera_axes(30.0, tilt)[2])  # broadcast


def test_view_direction_is_unit_and_vectorised() -> None:
    rng = np.random.default_rng(1)
    d = view_direction(rng.uniform(-180, 180, 50), rng.uniform(-90, 0, 50))
    assert d.shape == (50, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)


def test_look_at_points_the_camera_at_targets_below() -> None:
    rng = np.random.default_rng(2)
    pos = rng.uniform(-100, 100, (40, 3)) + [0, 0, 150]
    target = rng.uniform([-100, -100, 0], [100, 100, 45], (40, 3))
    heading, tilt = look_at(pos, target)
    assert np.all((heading > -180) & (heading <= 180))
    assert np.all((tilt >= -90) & (tilt <= 0))
    want = (target - pos) / np.linalg.norm(target - pos, axis=1, keepdims=True)
    np.testing.assert_allclose(view_direction(heading, tilt), want, atol=1e-9)


def test_look_at_clamps_tilt_to_the_gimbal_range() -> None:
    heading, tilt = look_at(np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 50.0]]), np.array([0.0, -30.0, 40.0]))
    assert tilt[0] == 0.0  # target above: level, facing it
    assert heading[0] == pytest.approx(180.0)  # due south
    assert tilt[1] == pytest.approx(-math.degrees(math.atan2(10, 30)))
    _, down = look_at(np.array([[5.0, 5.0, 80.0]]), np.array([5.0, 5.0, 0.0]))
    assert down[0] == pytest.approx(-90.0)


def test_projection_matches_a_hand_computed_case() -> None:
    """Camera at (0,0,10) facing east, level; a point 20 m ahead, 5 m to its left, 2 m up."""
    cam = Camera(width=32, height=18)
    f_px = 16 / (math.tan(math.radians(42.0)) * 16 / math.hypot(16, 9))  # W/2 / tan(hfov/2)
    uv, depth = cam.project(np.array([[20.0, 5.0, 12.0]]), np.array([[0.0, 0.0, 10.0]]),
                            np.array([90.0]), np.array([0.0]))
    assert uv.shape == (1, 1, 2) and depth.shape == (1, 1)
    assert depth[0, 0] == pytest.approx(20.0)
    assert uv[0, 0, 0] == pytest.approx(16 - f_px * 5 / 20)  # north of an east-facing camera is left
    assert uv[0, 0, 1] == pytest.approx(9 - f_px * 2 / 20)  # above the horizon is up (smaller v)
    assert cam.focal_px[0] == pytest.approx(f_px) and cam.focal_px[1] == pytest.approx(f_px)


def test_projection_looking_down_and_behind_the_camera() -> None:
    cam = Camera(width=48, height=27)
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 200.0]])
    uv, depth = cam.project(pts, np.array([[0.0, 0.0, 100.0]]), np.array([0.0]), np.array([-90.0]))
    np.testing.assert_allclose(uv[0, 0], (24.0, 13.5))  # the nadir is the frame centre
    assert uv[0, 1, 1] < 13.5  # north is the top of the frame when heading north
    np.testing.assert_allclose(depth[0, :2], 100.0)
    assert depth[0, 2] < 0 and np.isnan(uv[0, 2]).all()


def test_projection_is_vectorised_over_poses() -> None:
    cam = Camera()
    rng = np.random.default_rng(3)
    pts = rng.uniform(-50, 50, (7, 3))
    pos = rng.uniform(-200, 200, (5, 3)) + [0, 0, 100]
    heading, tilt = look_at(pos, np.zeros(3))
    uv, depth = cam.project(pts, pos, heading, tilt)
    assert uv.shape == (5, 7, 2) and depth.shape == (5, 7)
    for v in range(5):  # one pose at a time gives the same answer
        uv1, d1 = cam.project(pts, pos[v:v + 1], heading[v:v + 1], tilt[v:v + 1])
        np.testing.assert_allclose(uv1[0], uv[v])
        np.testing.assert_allclose(d1[0], depth[v])
    centre, _ = cam.project(np.zeros((1, 3)), pos, heading, tilt)
    np.testing.assert_allclose(centre[:, 0], np.tile([cam.width / 2, cam.height / 2], (5, 1)), atol=1e-9)
