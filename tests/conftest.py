"""Session-wide test setup shared by every test module."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session", autouse=True)
def private_flyby_cache(tmp_path_factory):
    """Point FLYBY_CACHE_DIR at a session temp dir: no test reads or writes the user's cache.

    Set in os.environ, so the ``flyby`` subprocesses started by the CLI tests share it (and
    reuse the view quality fields the in-process tests computed).
    """
    path = tmp_path_factory.mktemp("flyby-cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FLYBY_CACHE_DIR", str(path))
        yield path


@pytest.fixture(scope="session")
def plans(private_flyby_cache):
    """The sample scenes, each planned at most once per session (tests/planning_fixtures.py)."""
    from tests.planning_fixtures import SamplePlans

    return SamplePlans()
