"""Fixtures for the e2e tests: one headless Chromium per session, studios on free loopback ports
with their state and cache in temporary directories, and a timings report at the end."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.e2e.harness import CHROMIUM, TIMINGS, launch

SCENES = Path(__file__).resolve().parents[2] / "scenes"


@pytest.fixture(scope="module")
def browser():
    """Chromium for one test module: it ends with the module, so no page left open keeps
    software WebGL rendering (a core's worth of CPU) through the rest of the suite."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"the e2e tests need Chromium at {CHROMIUM} (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = launch(pw)
        yield b
        b.close()


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One planner cache for the session (view-quality fields are reused across studios)."""
    return tmp_path_factory.mktemp("cache")


StudioFactory = Callable[..., "Studio"]  # noqa: F821 - app.studio.server.Studio


def studios(state_dir: Path, cache_dir: Path, mp: pytest.MonkeyPatch) -> Iterator[StudioFactory]:
    """Start studios (the state dir shared, like restarts on one machine); stop them afterwards."""
    from app.studio.server import Studio, initial_scene

    mp.setenv("FLYBY_STATE_DIR", str(state_dir))
    mp.setenv("FLYBY_CACHE_DIR", str(cache_dir))
    started: list[Studio] = []

    def start(scene: Path | None = None) -> Studio:
        studio = Studio(initial_scene(str(scene) if scene else None), host="127.0.0.1", port=0)
        started.append(studio)
        return studio

    yield start
    for studio in started:
        studio.stop()


@pytest.fixture
def start_studio(tmp_path: Path, cache_dir: Path, monkeypatch: pytest.MonkeyPatch):
    yield from studios(tmp_path / "state", cache_dir, monkeypatch)


@pytest.fixture(scope="module")
def start_module_studio(tmp_path_factory: pytest.TempPathFactory, cache_dir: Path):
    with pytest.MonkeyPatch.context() as mp:
        yield from studios(tmp_path_factory.mktemp("state"), cache_dir, mp)


def pytest_terminal_summary(terminalreporter) -> None:
    if not TIMINGS:
        return
    terminalreporter.section("studio timings (s)")
    load = os.getloadavg()
    terminalreporter.write_line(f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
                                f"(1 / 5 / 15 min) on {os.cpu_count()} cores: timings grow with it")
    for name, seconds in TIMINGS.items():
        terminalreporter.write_line(f"{name:45s} {seconds:8.2f}")
    out = os.environ.get("FLYBY_E2E_TIMINGS")
    if out:
        Path(out).write_text(json.dumps(TIMINGS, indent=2))
