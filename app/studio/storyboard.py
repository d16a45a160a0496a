"""The plan's storyboard and shot metrics in the side panel, shared by every tab.

The storyboard is the one ``flyby plan`` writes (:mod:`planner.shots.storyboard`), one image per
row (a move, with the transition leading in). viser's panel images take no clicks, so under
each row a button per frame, labelled with its flight time, moves the clicking tab's preview to
that frame.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from app.studio.notify import errors_to
from planner.shots.storyboard import Panel

WIDTH = 160  # pixels per storyboard frame in the panel

Seek = Callable[[viser.ClientHandle, float], None]


def shots_markdown(shots: dict[str, dict]) -> str:
    """One line per landmark: median crop and coverage, share of frames in shot; then the flight."""
    lines = ["**Shots** (median crop · coverage · in shot)"]
    for name, s in shots.items():
        if name != "flight" and s.get("crop_median") is not None:
            lines.append(f"{name}: {s['crop_median']:.2f} · {s['coverage_median']:.2f} · "
                         f"{s['in_shot_fraction']:.0%}")
    share = shots.get("flight", {}).get("transition_in_shot_fraction")
    if share is not None:
        lines.append(f"Transitions: a landmark in shot {share:.0%} of the time")
    return "  \n".join(lines)


def frame_labels(row: list[Panel]) -> tuple[str, ...]:
    """Button labels of a row's frames: their flight time (m:ss), made unique."""
    labels: list[str] = []
    for p in row:
        m, s = divmod(int(round(p.t_s)), 60)
        label = f"{m}:{s:02d}"
        while label in labels:
            label += "·"
        labels.append(label)
    return tuple(labels)


class StoryboardView:
    """A "Storyboard" folder: row images and frame buttons, replaced with every plan."""

    def __init__(self, server: viser.ViserServer, on_seek: Seek, *, order: float):
        self.server = server
        self.on_seek = on_seek
        self.folder = server.gui.add_folder("Storyboard", order=order, expand_by_default=False)
        with self.folder:
            self.empty = server.gui.add_markdown("Plan a flight to see its storyboard.")
        self._handles: list = []

    def show(self, board: np.ndarray, panels: list[Panel]) -> None:
        """Show a storyboard image (frames ``WIDTH`` wide) and its panels."""
        self.clear()
        self.empty.visible = False
        rows = sorted({p.row for p in panels})
        cell_h = board.shape[0] // max(len(rows), 1)
        with self.folder:
            for r in rows:
                row = sorted((p for p in panels if p.row == r), key=lambda p: p.col)
                right = (1 + max(p.col for p in row)) * WIDTH
                image = board[r * cell_h:(r + 1) * cell_h - 2, :right]
                self._handles.append(self.server.gui.add_image(np.ascontiguousarray(image), format="jpeg"))
                buttons = self.server.gui.add_button_group(row[-1].title if row[-1].col else row[0].title,
                                                          frame_labels(row))
                times = dict(zip(frame_labels(row), (p.t_s for p in row)))
                buttons.on_click(lambda e, times=times: self._clicked(e, times))
                self._handles.append(buttons)

    def clear(self) -> None:
        for h in self._handles:
            h.remove()
        self._handles.clear()
        self.empty.visible = True

    def _clicked(self, event: viser.GuiEvent, times: dict[str, float]) -> None:
        if event.client is None:
            return
        with errors_to(event.client, self.server):
            self.on_seek(event.client, times[event.target.value])

