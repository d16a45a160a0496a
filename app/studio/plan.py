"""Planning off the UI thread: one worker, the newest request wins, stale results are dropped.

A request carries the project revision it was made from. While a job runs, its progress
callback aborts it as soon as a newer request is waiting; a result whose revision is no longer
the project's is thrown away instead of being drawn (DESIGN §9).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from planner import Scene

R = TypeVar("R")
Progress = Callable[[str, float], None]
PlanFn = Callable[[Scene, Progress], R]


class Superseded(Exception):
    """Raised inside a planning job whose inputs have changed since it started."""


@dataclass(frozen=True)
class Outcome(Generic[R]):
    """A finished plan for one revision of the project, with how long it took."""

    result: R
    revision: int
    seconds: float


class PlanRunner(Generic[R]):
    """Runs ``plan(scene, progress)`` in a daemon thread for the latest requested revision."""

    def __init__(self, plan: PlanFn, *, is_current: Callable[[int], bool],
                 on_progress: Callable[[str, float], None], on_done: Callable[[Outcome[R]], None],
                 on_error: Callable[[Exception], None]):
        self.plan = plan
        self.is_current = is_current
        self.on_progress = on_progress
        self.on_done = on_done
        self.on_error = on_error
        self._wake = threading.Condition()
        self._pending: tuple[Scene, int] | None = None
        self._closed = False
        threading.Thread(target=self._loop, name="flyby-planner", daemon=True).start()

    def request(self, scene: Scene, revision: int) -> None:
        """Plan ``scene``; an older job still running gives up at its next progress report."""
        with self._wake:
            self._pending = (scene, revision)
            self._wake.notify()

    def close(self) -> None:
        """Stop the worker; a running job gives up at its next progress report."""
        with self._wake:
            self._closed = True
            self._pending = None
            self._wake.notify_all()

    def _loop(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closed:
                    self._wake.wait()
                if self._closed:
                    return
                (scene, revision), self._pending = self._pending, None
            self._run(scene, revision)

    def _run(self, scene: Scene, revision: int) -> None:
        def progress(stage: str, fraction: float) -> None:
            if self._stale(revision):
                raise Superseded(stage)
            self.on_progress(stage, fraction)

        start = time.perf_counter()
        try:
            result: Any = self.plan(scene, progress)
        except Superseded:
            return
        except Exception as exc:  # noqa: BLE001 - shown to the user by on_error
            if not self._stale(revision):
                self.on_error(exc)
            return
        if not self._stale(revision):
            self.on_done(Outcome(result, revision, time.perf_counter() - start))

    def _stale(self, revision: int) -> bool:
        with self._wake:
            waiting = self._pending is not None or self._closed
        return waiting or not self.is_current(revision)
