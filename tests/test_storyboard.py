"""The drone picture and the storyboard: the picture shows what the metrics measure, and the
storyboard has one row per move with six frames over it and the transition leading in."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from planner import DronePicture, Pose, ShotMeter, measure_flight
from planner.shots.storyboard import CAPTION_PX, PER_MOVE, film, panels, render_storyboard
from tests.planning_fixtures import block, constructed_scene
from tests.test_shots import CAM, orbit_flight


def landmark_share(picture: np.ndarray) -> float:
    """Share of the pixels painted in the landmark's red (any shade)."""
    rgb = picture.astype(int)
    return float(np.mean((rgb[..., 0] > 1.6 * rgb[..., 1]) & (rgb[..., 0] > 1.6 * rgb[..., 2])))


@pytest.mark.parametrize("pose", [Pose(CAM, 0.0, 0.0), Pose((60.0, -80.0, 50.0), -35.0, -20.0),
                                  Pose((90.0 * 0.785, -100.0, 20.0), 0.0, 0.0)])
def test_picture_shows_the_measured_coverage(pose: Pose) -> None:
    scene = constructed_scene([block(-10, -10, 10, 10, 40.0, "Box", landmark=True)])
    picture = DronePicture(scene, width=640).render(pose, thirds=False)
    assert picture.shape == (360, 640, 3) and picture.dtype == np.uint8
    f = ShotMeter(scene).frames("Box", np.array([pose.position]), pose.heading_deg, pose.tilt_deg)
    assert f.coverage[0] > 0.02
    assert landmark_share(picture) == pytest.approx(f.coverage[0], abs=0.01)


def test_panels_one_row_per_move_with_the_transition_leading_in() -> None:
    seg = np.array(["transition"] * 10 + ["move:A"] * 60 + ["transition"] * 10 + ["move:B"] * 30
                   + ["transition"] * 10)
    t = np.arange(len(seg)) * 0.5
    found = panels(seg, t)
    assert [(p.row, p.col) for p in found] == [(0, c) for c in range(PER_MOVE + 1)] + \
        [(1, c) for c in range(PER_MOVE + 1)] + [(2, 0)]
    assert [p.title for p in found if p.col == 0] == ["to A", "to B", "from B"]
    move_a = [p.sample for p in found if p.row == 0 and p.col > 0]
    assert move_a == [10 + round((k + 0.5) * 59 / PER_MOVE) for k in range(PER_MOVE)]  # evenly over the move
    assert all(b.t_s > a.t_s for a, b in zip(found, found[1:]))


def test_storyboard_of_an_orbit() -> None:
    scene = constructed_scene([block(-10, -10, 10, 10, 40.0, "Box", landmark=True)])
    flight = orbit_flight()
    board, shown = render_storyboard(scene, *flight.values(), width=160)
    assert board.shape == (2 * (90 + CAPTION_PX), (PER_MOVE + 1) * 160, 3)
    framed = [p for p in shown if p.col > 0]
    assert len(framed) == PER_MOVE and all(p.crop < 1e-9 and 0.02 < p.coverage < 0.2 for p in framed)
    assert "crop 0.00" in framed[0].caption
    cell = board[:90, 160:320]  # the first move frame: the box, in red, in the middle
    assert landmark_share(cell) == pytest.approx(framed[0].coverage, abs=0.02)


def test_transition_panel_reports_the_end_it_frames() -> None:
    # Box A ahead of the camera, box B behind it: mid-transition from A to B the frame holds A.
    scene = constructed_scene([block(-10, -10, 10, 10, 40.0, "A", landmark=True),
                               block(-10, -320, 10, -300, 40.0, "B", landmark=True)])
    seg = np.array(["move:A"] * 10 + ["transition"] * 10 + ["move:B"] * 10)
    n = len(seg)
    board, shown = render_storyboard(scene, np.tile(CAM, (n, 1)), np.zeros(n), np.zeros(n), seg,
                                     np.arange(n, dtype=float), width=160)
    (link,) = [p for p in shown if p.col == 0 and p.row == 1]
    assert link.title == "to B" and link.landmark == "A" and link.ends == ("A", "B")
    assert link.crop < 1e-9 and "A: crop 0.00" in link.caption
    assert all(p.landmark == "B" and p.crop == 1.0 for p in shown if p.row == 1 and p.col > 0)


def test_film_measures_as_a_meter_of_the_flight_region() -> None:
    """film() reuses the scene's meter (the move check's, every structure meshed): the same shots
    as a meter holding only the occluders in the flight's region, here a wall that hides the box
    from part of the orbit and a tower far outside it."""
    scene = constructed_scene([block(-10, -10, 10, 10, 40.0, "Box", landmark=True),
                               block(-60, -52, 0, -50, 30.0, "Wall"), block(900, 900, 920, 920, 80.0, "Far")])
    flight = orbit_flight()
    filmed = film(scene, SimpleNamespace(**flight))
    assert filmed.shots == measure_flight(scene, **flight, meter=ShotMeter(scene, flight["positions_m"]))
    assert 0.0 < filmed.shots["Box"]["occlusion_mean"] < 0.5  # the wall hides some frames
