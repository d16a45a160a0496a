"""No lost work: the project is saved shortly after every edit and restored on restart.

The undo history goes beside it (``project.history.json``), so undo works after a restart too.
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Callable
from pathlib import Path

import platformdirs

from planner import Scene
from planner.export import write_atomic

SaveFn = Callable[[Scene, Path], None]


def state_dir() -> Path:
    """Where the studio keeps its state: ``$FLYBY_STATE_DIR`` or the user data directory."""
    override = os.environ.get("FLYBY_STATE_DIR")
    return Path(override) if override else Path(platformdirs.user_data_dir("flyby-studio", appauthor=False))


def project_path() -> Path:
    """The autosaved project (a GeoJSON scene with its whole flight request)."""
    return state_dir() / "project.geojson"


def history_path(project: Path) -> Path:
    """The undo history saved with the project at ``project``."""
    return project.with_name(project.stem + ".history.json")


def read_history(project: Path) -> dict | None:
    """The saved undo history of ``project``, or None when there is none (or it is unreadable)."""
    try:
        doc = json.loads(history_path(project).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


class Autosave:
    """Writes the latest scene after ``delay_s`` of quiet, atomically (temp file, then rename)."""

    def __init__(self, save: SaveFn, path: Path, *, delay_s: float = 0.5,
                 on_error: Callable[[Exception], None]):
        self.save = save
        self.path = path
        self.delay_s = delay_s
        self.on_error = on_error
        self._lock = threading.Lock()
        self._pending: tuple[Scene, dict | None] | None = None
        self._timer: threading.Timer | None = None

    def schedule(self, scene: Scene, history: dict | None = None) -> None:
        """Save ``scene`` (and its undo ``history``) soon; a newer scene before then replaces it."""
        with self._lock:
            self._pending = (scene, history)
            if self._timer is not None:
                self._timer.cancel()
            self._timer = threading.Timer(self.delay_s, self.flush)
            self._timer.daemon = True
            self._timer.start()

    def flush(self) -> None:
        """Write the pending scene now, if there is one."""
        with self._lock:
            pending, self._pending = self._pending, None
            if pending is None:
                return
            scene, history = pending
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                tmp = self.path.with_name(self.path.stem + ".saving" + self.path.suffix)
                self.save(scene, tmp)
                tmp.replace(self.path)
                if history is not None:
                    write_atomic(history_path(self.path), json.dumps(history).encode())
            except Exception as exc:  # noqa: BLE001 - reported to the user, the studio goes on
                self.on_error(exc)
