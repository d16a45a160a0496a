"""The landmarks' view-quality fields computed ahead of "Plan flight", in a low-priority worker.

The field stage (§4.1) is the planner's costliest on a cold start (Sea World: about 1.1 of its
2.4 s) and depends on the scene alone, not on the flight request, so the studio starts it as
soon as a scene with landmarks is open or its landmarks change. It goes through the planner's
own public entry points (:meth:`Planner.safety`, :func:`compute_field` with its disk cache),
so "Plan flight" finds each field on disk under the key it would have stored it under and
loads it instead of computing it. The rules that keep it out of the way:

- **low priority**: the worker's thread runs at nice 10, below the page, the planner and the
  viser server; it waits while a tab is opening (from its connection until it has drawn the
  scene), since that is when the page needs both cores, and the studio holds it until its first
  tab has drawn the scene (:class:`~app.studio.server.Studio`): a low-priority thread can hold
  the GIL while the system runs others, and the page's first messages would wait for it;
- **superseded**: the newest scene wins; work for an older one stops at the next landmark (a
  field in progress is not interrupted: it is at most one landmark's work);
- **handed over**: a plan pauses it for as long as it runs, dropping what is pending, and waits
  for the field in progress (the worker's own thread raised back to normal priority where the
  system allows it; the renderer's low-priority pool, which draws the field's views, stays at
  nice 10) so that the two never compute the same field;
- **bounded**: fields go to the disk cache (bounded by ``FLYBY_CACHE_MAX_MB``), the safety
  zones to the planner's memory cache (bounded by bytes); the worker holds only the scene it
  works on and the cache keys of its fields.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Callable, Hashable, Iterator

from planner import Planner, Scene
from planner.field.quality import compute_field, field_key

LOW_PRIORITY = 10  # nice value of background work (the shot metrics, this worker)


def yield_cpu(nice: int = LOW_PRIORITY) -> None:
    """Set the calling thread's CPU priority (Linux; elsewhere nothing): work beside the page
    comes after it. Raising it back needs a privilege most users lack: then it stays."""
    with contextlib.suppress(AttributeError, OSError):
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)


Compute = Callable[[Scene, str], object]


class FieldWarmer:
    """One daemon worker that computes the fields of the newest requested scene."""

    def __init__(self, planner: Planner, *, enabled: bool = True, compute: Compute | None = None):
        self.enabled = enabled and planner.disk_cache  # the plan reads warmed fields from disk
        self._compute = compute or (lambda scene, name: compute_field(scene, name, planner.safety(scene)))
        self._cond = threading.Condition()
        self._scene: Scene | None = None  # the scene being warmed
        self._todo: list[str] = []  # its landmarks not yet started
        self._busy: str | None = None  # the landmark being computed now
        self._holds: set[Hashable] = set()  # tabs opening
        self._pauses = 0  # plans running
        self._closed = False
        self._thread_id: int | None = None
        self.warmed: list[str] = []  # field keys of the current scene done here, in order
        if self.enabled:
            threading.Thread(target=self._loop, name="flyby-warm", daemon=True).start()

    def request(self, scene: Scene) -> None:
        """Warm ``scene``'s fields (nothing when it has no landmarks); older work is dropped."""
        if not self.enabled:
            return
        with self._cond:
            self._scene = scene
            self._todo = [lm.name for lm in scene.landmarks]
            self.warmed = []
            self._cond.notify_all()

    def hold(self, key: Hashable) -> None:
        """Start no field while ``key`` (a tab opening) holds the worker."""
        with self._cond:
            self._holds.add(key)

    def release(self, key: Hashable) -> None:
        with self._cond:
            self._holds.discard(key)
            self._cond.notify_all()

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """For a plan: nothing pending, the field in progress finished, no new one until the end."""
        with self._cond:
            self._pauses += 1
            self._scene, self._todo = None, []
            if self._busy is not None and self._thread_id is not None:
                with contextlib.suppress(OSError):  # the plan waits on it: let it have a core
                    os.setpriority(os.PRIO_PROCESS, self._thread_id, 0)
            while self._busy is not None:
                self._cond.wait()
        try:
            yield
        finally:
            with self._cond:
                self._pauses -= 1
                self._cond.notify_all()

    def idle(self) -> bool:
        """Nothing in progress or pending (for tests and the benchmark)."""
        with self._cond:
            return self._busy is None and not (self._todo and self._pauses == 0)

    def close(self, timeout_s: float = 30.0) -> None:
        """Stop the worker, after the field in progress (it writes to the disk cache: a studio
        stopped and another started on a new cache folder must not find it there)."""
        with self._cond:
            self._closed = True
            self._scene, self._todo = None, []
            self._cond.notify_all()
            self._cond.wait_for(lambda: self._busy is None, timeout_s)

    def _loop(self) -> None:
        self._thread_id = threading.get_native_id()
        while True:
            with self._cond:
                while not self._closed and (not self._todo or self._holds or self._pauses):
                    self._cond.wait()
                if self._closed:
                    return
                scene, name = self._scene, self._todo.pop(0)
                self._busy = name
            yield_cpu()
            try:
                self._compute(scene, name)
                done = field_key(scene, name)
            except Exception:  # noqa: BLE001 - Plan flight computes it again and reports the problem
                done = None
            with self._cond:
                self._busy = None
                if done is not None and scene is self._scene:
                    self.warmed.append(done)
                self._cond.notify_all()
