"""The storyboard in the studio: shots in the plan summary, a row per move, and a click on a
frame's button moves that tab's preview to the frame."""

from __future__ import annotations

import numpy as np
import pytest

from app.studio.storyboard import frame_labels
from tests.e2e.conftest import SCENES
from tests.e2e.harness import Session, wait_for
from tests.e2e.test_studio import PLAN_TIMEOUT_S

pytestmark = pytest.mark.e2e


def test_storyboard_frame_click_moves_the_preview(start_studio, browser):
    studio = start_studio(SCENES / "single_tower.geojson")
    s = Session(studio, browser)
    try:
        s.button("Plan flight").click()
        wait_for(lambda: studio.planned is not None, PLAN_TIMEOUT_S, "the plan")
        wait_for(lambda: studio.filmed is not None, PLAN_TIMEOUT_S, "the shots, measured after the plan")
        name = studio.planned.result.landmarks[0]
        shots = studio.filmed.shots[name]
        s.wait_text(f"{name}: {shots['crop_median']:.2f} · {shots['coverage_median']:.2f}")  # in the summary
        s.page.get_by_text("Storyboard", exact=True).first.click()  # open the folder
        panels = studio.filmed.panels
        row = sorted((p for p in panels if p.row == 0), key=lambda p: p.col)
        assert [p.col for p in row] == list(range(len(row))) and len(row) == 7
        images = s.page.locator("img")
        wait_for(lambda: images.count() >= 2, 30, "the storyboard row images")  # + the drone camera
        target = row[4]
        label = frame_labels(row)[4]
        s.button(label).click()
        preview = studio.previews[s.client.client_id]
        wait_for(lambda: abs(preview.t - target.t_s) < 1e-6, 30, "the preview to jump to the frame")
        expected = studio.playback.pose_at(target.t_s).position
        wait_for(lambda: s.node_position("/preview/drone") is not None and
                 np.allclose(s.node_position("/preview/drone"), expected, atol=0.05), 30,
                 "the drone frustum at the frame's pose")
        np.testing.assert_allclose(expected, studio.planned.flight.trajectory.positions_m[target.sample], atol=0.5)
    finally:
        s.close()
