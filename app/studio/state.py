"""The studio's one editing state: the scene with its landmarks, views, order and settings.

Every change goes through :class:`Project`, which replaces the immutable :class:`Scene`, bumps a
revision and tells its listeners what kind of thing changed. The revision is how a planning
result that arrives after its inputs changed is recognised and dropped (DESIGN §9).
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections.abc import Callable
from enum import Enum

import numpy as np

from app.studio.geometry import forward
from app.studio.history import EditState, History
from planner import FlightRequest, KeyView, Pose, RequestError, Role, Scene


class Change(str, Enum):
    """What an edit touched, so views redraw only that."""

    SCENE = "scene"  # a new scene: redraw everything
    LANDMARKS = "landmarks"  # roles of structures (and so order and key views)
    ORDER = "order"
    VIEWS = "views"  # start, end or key views added, moved or deleted


Listener = Callable[[Scene, int, Change], None]


def structure_name(scene: Scene, index: int) -> str:
    """The landmark name a structure gets when it is clicked: its own name, or a numbered one."""
    s = scene.structures[index]
    return s.name or s.source_id or f"Building {index + 1}"


def default_views(scene: Scene) -> FlightRequest:
    """Start and end views south-west and north-east of the scene, looking at its centre."""
    xmin, ymin, xmax, ymax = scene.extent
    margin = 2.0 * scene.settings.safety_radius_m
    alt = min(max(scene.settings.floor_m + 20.0, 40.0), scene.settings.ceiling_m)
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
    req = scene.request

    def looking_in(x: float, y: float) -> Pose:
        dx, dy = centre - (x, y)
        ground = float(np.nan_to_num(scene.ground(np.array([[x, y]]))[0]))  # 0 on flat ground
        return Pose((x, y, ground + alt), math.degrees(math.atan2(dx, dy)), -15.0)

    return dataclasses.replace(
        req,
        start=req.start or looking_in(xmin - margin, ymin - margin),
        end=req.end or looking_in(xmax + margin, ymax + margin),
    )


class Project:
    """Thread-safe holder of the scene being edited; callbacks from any thread may edit it."""

    def __init__(self, scene: Scene):
        self._lock = threading.RLock()
        self._listeners: list[Listener] = []
        self._scene = scene.with_request(default_views(scene))
        self._revision = 0
        self.history = History()

    # ---- reading ---------------------------------------------------------------------------

    def snapshot(self) -> tuple[Scene, int]:
        """The current scene and its revision, read together."""
        with self._lock:
            return self._scene, self._revision

    @property
    def scene(self) -> Scene:
        return self.snapshot()[0]

    @property
    def revision(self) -> int:
        return self.snapshot()[1]

    def subscribe(self, listener: Listener) -> None:
        """Call ``listener(scene, revision, change)`` after every edit (on the editing thread)."""
        self._listeners.append(listener)

    # ---- editing ---------------------------------------------------------------------------

    def _commit(self, scene: Scene, change: Change) -> None:
        with self._lock:
            self._scene = scene
            self._revision += 1
            revision = self._revision
        for listener in list(self._listeners):
            listener(scene, revision, change)

    def _edit(self, fn: Callable[[Scene], Scene], change: Change) -> Scene:
        """Apply ``fn``; an edit that changes something becomes an undo step."""
        with self._lock:
            before = self._scene
            scene = fn(before)
            state = EditState.of(before)
            if EditState.of(scene) != state:
                self.history.record(state)
            self._commit(scene, change)
            return scene

    def replace_scene(self, scene: Scene) -> None:
        """Start editing another scene (a bundled one, an upload, or a restored project)."""
        with self._lock:
            self.history.clear()
            self._commit(scene.with_request(default_views(scene)), Change.SCENE)

    def undo(self) -> bool:
        """Go back one edit; False when there is nothing to undo."""
        return self._step(self.history.undo)

    def redo(self) -> bool:
        """Do again the edit last undone; False when there is none."""
        return self._step(self.history.redo)

    def _step(self, move: Callable[[EditState], EditState | None]) -> bool:
        with self._lock:
            current = EditState.of(self._scene)
            target = move(current)
            if target is None:
                return False
            self._commit(target.applied_to(self._scene), change_between(current, target))
            return True

    def can_undo_redo(self) -> tuple[bool, bool]:
        """Whether there is something to undo, and something to redo."""
        with self._lock:
            return bool(self.history.undo_stack), bool(self.history.redo_stack)

    def history_json(self) -> dict:
        """The undo history as saved beside the autosaved project."""
        with self._lock:
            return self.history.to_json(self._scene)

    def restore_history(self, doc: dict) -> bool:
        """Take a saved history if it was saved for the scene being edited; whether it was."""
        with self._lock:
            return self.history.restore(doc, self._scene)

    def toggle_landmark(self, index: int) -> str:
        """Make structure ``index`` a landmark, or an obstacle again if it was one; returns its name."""
        def toggle(scene: Scene) -> Scene:
            s = scene.structures[index]
            if s.role is Role.LANDMARK:
                return scene.with_landmark(index, None)
            return scene.with_landmark(index, structure_name(scene, index))

        scene = self._edit(toggle, Change.LANDMARKS)
        return scene.structures[index].group or structure_name(scene, index)

    def add_to_landmark(self, index: int, name: str) -> str:
        """Shift-click: structure ``index`` joins landmark ``name`` (or leaves it, if a member).

        Returns the landmark the structure now belongs to ("" when it left)."""
        def apply(scene: Scene) -> Scene:
            s = scene.structures[index]
            if s.role is Role.LANDMARK and s.group == name:
                return scene.with_landmark(index, None)
            return scene.with_landmark(index, name)

        scene = self._edit(apply, Change.LANDMARKS)
        return scene.structures[index].group

    def make_landmark(self, indices: list[int], name: str) -> None:
        """Make the structures ``indices`` one landmark called ``name`` (a found building's parts)."""
        def apply(scene: Scene) -> Scene:
            for i in indices:
                scene = scene.with_landmark(i, name)
            return scene

        self._edit(apply, Change.LANDMARKS)

    def remove_landmark(self, name: str) -> None:
        """Make every structure of landmark ``name`` an obstacle again."""
        def apply(scene: Scene) -> Scene:
            for i in scene.landmark(name).members:
                scene = scene.with_landmark(i, None)
            return scene

        self._edit(apply, Change.LANDMARKS)

    def set_order_fixed(self, fixed: bool) -> None:
        """Fix the visiting order (as currently listed) or let the planner choose it."""
        def apply(scene: Scene) -> Scene:
            order = tuple(lm.name for lm in scene.landmarks) if fixed else None
            return scene.with_request(dataclasses.replace(scene.request, order=order))

        self._edit(apply, Change.ORDER)

    def set_shot(self, shot: str) -> None:
        """Set the shot size (the scene's ``shot`` setting); like an order change, it replans."""
        def apply(scene: Scene) -> Scene:
            return dataclasses.replace(scene, settings=dataclasses.replace(scene.settings, shot=shot))

        self._edit(apply, Change.ORDER)

    def move_in_order(self, name: str, step: int) -> None:
        """Move a landmark ``step`` places earlier (-1) or later (+1) in the fixed order."""
        def apply(scene: Scene) -> Scene:
            order = list(scene.request.order or (lm.name for lm in scene.landmarks))
            i = order.index(name)
            j = min(max(i + step, 0), len(order) - 1)
            order.insert(j, order.pop(i))
            return scene.with_request(dataclasses.replace(scene.request, order=tuple(order)))

        self._edit(apply, Change.ORDER)

    def set_view(self, view: str, pose: Pose) -> None:
        """Move the view called ``"start"``, ``"end"`` or ``"key:<i>"`` to ``pose``."""
        def apply(scene: Scene) -> Scene:
            req = scene.request
            if view in ("start", "end"):
                return scene.with_request(dataclasses.replace(req, **{view: pose}))
            i = key_index(view)
            keys = list(req.keyviews)
            keys[i] = dataclasses.replace(keys[i], pose=pose)
            return scene.with_request(dataclasses.replace(req, keyviews=tuple(keys)))

        self._edit(apply, Change.VIEWS)

    def add_keyview(self, pose: Pose) -> KeyView:
        """Add a key view at ``pose`` for the landmark nearest to its line of sight."""
        def apply(scene: Scene) -> Scene:
            landmark = nearest_landmark(scene, pose)
            keys = scene.request.keyviews + (KeyView(landmark, pose),)
            return scene.with_request(dataclasses.replace(scene.request, keyviews=keys))

        return self._edit(apply, Change.VIEWS).request.keyviews[-1]

    def delete_keyview(self, i: int) -> None:
        def apply(scene: Scene) -> Scene:
            keys = scene.request.keyviews[:i] + scene.request.keyviews[i + 1:]
            return scene.with_request(dataclasses.replace(scene.request, keyviews=keys))

        self._edit(apply, Change.VIEWS)


def change_between(a: EditState, b: EditState) -> Change:
    """What going from state ``a`` to ``b`` touches (landmarks redraw the views too)."""
    if a.landmarks != b.landmarks:
        return Change.LANDMARKS
    ra, rb = a.request, b.request
    if (ra.start, ra.end, ra.keyviews) != (rb.start, rb.end, rb.keyviews):
        return Change.VIEWS
    return Change.ORDER


def key_index(view: str) -> int:
    """Index of the key view called ``"key:<i>"``."""
    return int(view.split(":", 1)[1])


def nearest_landmark(scene: Scene, pose: Pose) -> str:
    """The landmark whose top centre is closest to the pose's line of sight (ahead of it)."""
    if not scene.landmarks:
        raise RequestError("click a building to make it a landmark before adding a key view")
    f = forward(pose.heading_deg, pose.tilt_deg)

    def miss(name: str) -> float:
        c = scene.landmark_footprint(name).centroid
        target = np.array([c.x, c.y, scene.landmark_height(name) / 2]) - pose.xyz
        along = max(float(target @ f), 0.0)
        return float(np.linalg.norm(target - along * f))

    return min((lm.name for lm in scene.landmarks), key=miss)
