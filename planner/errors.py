"""Exceptions whose messages are meant for the user, not for a traceback."""

from __future__ import annotations


class FlybyError(Exception):
    """Base of every error the CLI and the studio show as a one-line message."""


class SceneError(FlybyError):
    """A scene file or flight request is unreadable or invalid.

    The message names the file, the feature and the problem, e.g.
    ``scene.geojson: feature 3 ("Tower"): height is negative (-5 m)``.
    """

    def __init__(self, problem: str, *, path: str | None = None, feature: str | None = None):
        self.problem = problem
        self.path = path
        self.feature = feature
        parts = [p for p in (path, feature) if p]
        super().__init__(": ".join(parts + [problem]))


class RequestError(FlybyError):
    """A flight request that cannot be planned (bad view, unknown landmark, ...)."""


class PlanningError(FlybyError):
    """Planning failed for a reason the user can act on (e.g. an unreachable landmark)."""
