"""No lost work: the project is saved shortly after every edit and restored on restart."""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from pathlib import Path

import platformdirs

from planner.scene import Scene

SaveFn = Callable[[Scene, Path], None]


def state_dir() -> Path:
    """Where the studio keeps its state: ``$FLYBY_STATE_DIR`` or the user data directory."""
    override = os.environ.get("FLYBY_STATE_DIR")
    return Path(override) if override else Path(platformdirs.user_data_dir("flyby-studio", appauthor=False))


def project_path() -> Path:
    """The autosaved project (a GeoJSON scene with its whole flight request)."""
    return state_dir() / "project.geojson"


class Autosave:
    """Writes the latest scene after ``delay_s`` of quiet, atomically (temp file, then rename)."""

    def __init__(self, save: SaveFn, path: Path, *, delay_s: float = 0.5,
                 on_error: Callable[[Exception], None]):
        self.save = save
        self.path = path
        self.delay_s = delay_s
        self.on_error = on_error
        self._lock = threading.Lock()
        self._pending: Scene | None = None
        self._timer: threading.Timer | None = None

    def schedule(self, scene: Scene) -> None:
        """Save ``scene`` soon; a newer scene before then replaces it."""
        with self._lock:
            self._pending = scene
            if self._timer is not None:
                self._timer.cancel()
            self._timer = threading.Timer(self.delay_s, self.flush)
            self._timer.daemon = True
            self._timer.start()

    def flush(self) -> None:
        """Write the pending scene now, if there is one."""
        with self._lock:
            scene, self._pending = self._pending, None
            if scene is None:
                return
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                tmp = self.path.with_name(self.path.stem + ".saving" + self.path.suffix)
                self.save(scene, tmp)
                tmp.replace(self.path)
            except Exception as exc:  # noqa: BLE001 - reported to the user, the studio goes on
                self.on_error(exc)
