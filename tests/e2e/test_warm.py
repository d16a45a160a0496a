"""The studio's field warmer in a real headless Chromium: fields computed in the background once
the page has drawn the scene serve Plan flight (its own module: no other studio of the same
module is running, whose background work could write to this test's cache folder)."""

from __future__ import annotations

import pytest

from planner import Role
from tests.e2e.harness import Session, wait_for
from tests.e2e.test_studio import (
    SEA_WORLD,
    click_building,
    plan_and_wait,
    tallest_obstacle,
)

pytestmark = pytest.mark.e2e


def test_fields_warmed_in_the_background_serve_plan_flight(start_studio, browser, tmp_path, monkeypatch):
    """With empty caches the studio computes every landmark's field in the background once the
    first tab has drawn Sea World, and again for a landmark a click adds; Plan flight then
    computes none."""
    from planner.field import quality

    monkeypatch.setenv("FLYBY_CACHE_DIR", str(tmp_path / "cache"))
    computed: list[str] = []
    opened: list[bool] = []  # whether a tab had drawn the scene when each field was started
    real = quality._compute

    def compute(setup, safety):
        computed.append(setup.landmark)
        opened.append(bool(studio.previews))
        return real(setup, safety)

    monkeypatch.setattr(quality, "_compute", compute)
    studio = start_studio(SEA_WORLD)
    s = Session(studio, browser)
    scene = studio.project.scene
    wait_for(studio.warmer.idle, 120, "the fields to be warmed")
    assert sorted(computed) == sorted(lm.name for lm in scene.landmarks)
    assert all(opened), "fields were warmed while the first page was opening"
    i = tallest_obstacle(scene)
    click_building(s, i)  # an edit: one more landmark
    wait_for(lambda: studio.project.scene.structures[i].role is Role.LANDMARK, 15, "the landmark")
    added = studio.project.scene.structures[i].group
    wait_for(lambda: studio.warmer.idle() and len(studio.warmer.warmed) == len(scene.landmarks) + 1, 120,
             "the new landmark's field")
    edited = studio.project.scene
    assert computed[len(scene.landmarks):] == [added]  # the others' fields were on disk already
    assert studio.warmer.warmed == [quality.field_key(edited, lm.name) for lm in edited.landmarks]
    del computed[:]
    plan_and_wait(s)
    s.close()
    assert computed == [], "Plan flight computed fields the studio had warmed"
    assert set(studio.planned.result.fields) == {lm.name for lm in edited.landmarks}
