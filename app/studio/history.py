"""Undo and redo: the editing states a project went through, small enough to keep hundreds.

An edit never changes a scene's geometry, only which structures form which landmark and the
flight request, so a step stores just those (:class:`EditState`). The history is written beside
the autosaved project as JSON and restored with it, so undo survives a restart.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.scene import FlightRequest, KeyView, Pose, Role, Scene, wrap_heading

STEPS = 200  # undo steps kept (the oldest go first)
FORMAT = "flyby-history/1"


@dataclass(frozen=True)
class EditState:
    """What an edit can change: landmark membership (structure index -> name) and the request."""

    landmarks: tuple[tuple[int, str], ...]
    request: FlightRequest

    @classmethod
    def of(cls, scene: Scene) -> EditState:
        members = tuple((i, lm.name) for lm in scene.landmarks for i in lm.members)
        return cls(tuple(sorted(members)), scene.request)

    def applied_to(self, scene: Scene) -> Scene:
        """``scene`` with this state's landmarks and request (other structures become obstacles)."""
        groups = dict(self.landmarks)
        items = list(scene.structures)
        for i, s in enumerate(items):
            if s.role is Role.IGNORED:
                continue
            group = groups.get(i)
            role = Role.OBSTACLE if group is None else Role.LANDMARK
            if s.role is not role or s.group != (group or ""):
                items[i] = dataclasses.replace(s, role=role, group=group or "")
        return scene.with_structures(tuple(items)).with_request(self.request)


class History:
    """Undo and redo stacks of :class:`EditState` (not thread-safe: the project locks it)."""

    def __init__(self, steps: int = STEPS):
        self.undo_stack: deque[EditState] = deque(maxlen=steps)
        self.redo_stack: list[EditState] = []

    def record(self, before: EditState) -> None:
        """An edit left ``before`` behind: it can be undone, and what was undone is gone."""
        self.undo_stack.append(before)
        self.redo_stack.clear()

    def undo(self, current: EditState) -> EditState | None:
        """The state to go back to (``current`` becomes redoable), or None when there is none."""
        if not self.undo_stack:
            return None
        self.redo_stack.append(current)
        return self.undo_stack.pop()

    def redo(self, current: EditState) -> EditState | None:
        if not self.redo_stack:
            return None
        self.undo_stack.append(current)
        return self.redo_stack.pop()

    def clear(self) -> None:
        self.undo_stack.clear()
        self.redo_stack.clear()

    # ---- on disk ---------------------------------------------------------------------------

    def to_json(self, scene: Scene) -> dict[str, Any]:
        """The history with the scene and state it leads to, so it is only restored onto those."""
        return {"format": FORMAT, "scene": scene_key(scene), "current": state_json(EditState.of(scene)),
                "undo": [state_json(s) for s in self.undo_stack],
                "redo": [state_json(s) for s in self.redo_stack]}

    def restore(self, doc: dict[str, Any], scene: Scene) -> bool:
        """Take the stacks of ``doc`` if it was saved at ``scene`` as it is now; whether it was."""
        try:
            if (doc.get("format") != FORMAT or doc.get("scene") != scene_key(scene)
                    or not same_state(state_from_json(doc["current"]), EditState.of(scene))):
                return False
            undo = [state_from_json(s) for s in doc["undo"]]
            redo = [state_from_json(s) for s in doc["redo"]]
        except (KeyError, TypeError, ValueError):
            return False  # a damaged history file: start a fresh one
        self.clear()
        self.undo_stack.extend(undo)
        self.redo_stack.extend(redo)
        return True


def scene_key(scene: Scene) -> list[Any]:
    """What tells one scene from another across a save: name, size and extent (to the metre)."""
    return [scene.name, len(scene.structures), [round(v) for v in scene.extent]]


def same_state(a: EditState, b: EditState, tol: float = 1e-3) -> bool:
    """Equal up to what a saved GeoJSON keeps (poses to about 0.1 mm and 0.001 degrees)."""
    ra, rb = a.request, b.request
    views_a = [ra.start, ra.end, *(k.pose for k in ra.keyviews)]
    views_b = [rb.start, rb.end, *(k.pose for k in rb.keyviews)]
    if (a.landmarks != b.landmarks or ra.order != rb.order or len(views_a) != len(views_b)
            or [k.landmark for k in ra.keyviews] != [k.landmark for k in rb.keyviews]):
        return False
    return all(_close(p, q, tol) for p, q in zip(views_a, views_b))


def _close(p: Pose | None, q: Pose | None, tol: float) -> bool:
    if p is None or q is None:
        return p is q
    return (bool(np.allclose(p.position, q.position, atol=tol)) and abs(p.tilt_deg - q.tilt_deg) <= tol
            and abs(wrap_heading(p.heading_deg - q.heading_deg)) <= tol)


def _pose_json(pose: Pose | None) -> list[float] | None:
    return None if pose is None else [*pose.position, pose.heading_deg, pose.tilt_deg]


def _pose(doc: list[float] | None) -> Pose | None:
    if doc is None:
        return None
    x, y, z, heading, tilt = (float(v) for v in doc)
    return Pose((x, y, z), heading, tilt)


def state_json(state: EditState) -> dict[str, Any]:
    req = state.request
    return {"landmarks": [[i, name] for i, name in state.landmarks],
            "start": _pose_json(req.start), "end": _pose_json(req.end),
            "keyviews": [[k.landmark, _pose_json(k.pose)] for k in req.keyviews],
            "order": None if req.order is None else list(req.order)}


def state_from_json(doc: dict[str, Any]) -> EditState:
    request = FlightRequest(
        start=_pose(doc["start"]), end=_pose(doc["end"]),
        keyviews=tuple(KeyView(str(name), _pose(pose)) for name, pose in doc["keyviews"]),
        order=None if doc["order"] is None else tuple(str(n) for n in doc["order"]))
    return EditState(tuple((int(i), str(name)) for i, name in doc["landmarks"]), request)
