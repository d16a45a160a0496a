"""The README screenshot: the studio with a planned Sea World flight, from a real headless Chromium.

    python -m tests.e2e.screenshot static/screenshot.png

Starts a studio on a free loopback port (state and cache in a temporary directory), opens it,
clicks "Plan flight", scrubs the preview to mid-flight so the drone camera shows a landmark, and
saves a 1280x720 screenshot.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from playwright.sync_api import sync_playwright

from tests.e2e.harness import Session, launch, wait_for

SCENE = Path(__file__).resolve().parents[2] / "scenes" / "sea_world.geojson"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="PNG file to write")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="flyby-shot-") as tmp:
        os.environ["FLYBY_STATE_DIR"] = str(Path(tmp) / "state")
        os.environ.setdefault("FLYBY_CACHE_DIR", str(Path(tmp) / "cache"))
        from app.studio.server import Studio
        from planner.io import load_scene

        studio = Studio(load_scene(SCENE), host="127.0.0.1", port=0)
        try:
            with sync_playwright() as pw:
                browser = launch(pw)
                s = Session(studio, browser)
                s.button("Plan flight").click()
                wait_for(lambda: studio.planned, 600, "the plan")
                s.wait_text("Flight:")
                preview = studio.previews[s.client.client_id]
                preview.timeline.value = 0.42 * preview.flight.duration_s  # mid-flight, over a landmark
                preview.t = float(preview.timeline.value)
                preview.toggle()
                preview.toggle()  # one frame of playback draws the drone and its picture there
                time.sleep(2.0)
                s.aim(*overview(studio), settle_s=2.0)
                s.dismiss_notifications()
                s.screenshot(args.out)
                browser.close()
        finally:
            studio.stop()
    print(f"wrote {args.out}")


def overview(studio) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """A three-quarter view over the scene from the south-west."""
    xmin, ymin, xmax, ymax = studio.project.scene.extent
    cx, cy, w = (xmin + xmax) / 2, (ymin + ymax) / 2, max(xmax - xmin, ymax - ymin)
    return (cx - 0.35 * w, cy - 0.85 * w, 0.55 * w), (cx + 0.08 * w, cy, 0.0)


if __name__ == "__main__":
    main()
