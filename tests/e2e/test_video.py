"""The preview video from the studio's Export panel, in a real headless Chromium: the button, its
progress bar, and the downloaded file read back frame by frame with OpenCV."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from tests.e2e.conftest import SCENES
from tests.e2e.harness import Session, wait_for

pytestmark = pytest.mark.e2e
SINGLE_TOWER = SCENES / "single_tower.geojson"  # a 2 min 18 s flight: quick to render
PLAN_TIMEOUT_S = 240.0
RENDER_TIMEOUT_S = 900.0


def progress_values(s: Session) -> list[float]:
    """Values of the progress bars the page shows."""
    return s.page.eval_on_selector_all(
        "[role=progressbar]", "bars => bars.map(b => parseFloat(b.getAttribute('aria-valuenow') || '0'))")


def test_download_preview_video(start_studio, browser, tmp_path):
    s = Session(start_studio(SINGLE_TOWER), browser)
    studio = s.studio
    s.button("Download preview video").click()
    s.wait_text("plan a flight first: there is no preview video to download yet")
    s.button("Plan flight").click()
    wait_for(lambda: studio.planned is not None, PLAN_TIMEOUT_S, "the plan")
    s.wait_text("Flight:")
    wait_for(lambda: not progress_values(s), 30, "the planning progress bar to go")
    studio.panels.video_size.value = "640 x 360"
    time.sleep(0.3)
    seen: list[float] = []
    with s.page.expect_download(timeout=RENDER_TIMEOUT_S * 1000) as info:
        s.button("Download preview video").click()
        wait_for(lambda: seen.extend(v for v in progress_values(s) if 0 < v < 100) or seen, 120,
                 "the video's progress bar")
    path = tmp_path / info.value.suggested_filename
    info.value.save_as(path)
    assert path.name.endswith("-preview.mp4")
    wait_for(lambda: not progress_values(s), 30, "the video's progress bar to go")

    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened(), "OpenCV cannot open the downloaded video"
    frames, sizes, reds = 0, set(), []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        sizes.add(bgr.shape)
        if frames % 300 == 0:
            b, g, r = (bgr[..., k].astype(int) for k in range(3))
            reds.append(float(np.mean((r > 120) & (r > 2 * g) & (r > 2 * b))))
        frames += 1
    expected = studio.planned.flight.duration_s * 30.0
    assert abs(frames - expected) <= 0.02 * expected, (frames, expected)
    assert sizes == {(360, 640, 3)}
    assert max(reds) > 0.01, "the landmark (red) is never in the picture"
