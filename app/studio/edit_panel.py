"""The Edit panel: undo and redo (buttons, Ctrl+Z and Ctrl+Shift+Z), finding a building by name,
and the landmark that shift-clicked buildings join.

The shortcuts are viser commands (``gui.add_command`` with a hotkey), viser's own way to bind
keys; they do not fire while the user types in a text box, where Ctrl+Z undoes the typing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely
import viser

from app.studio.notify import errors_to, notify
from app.studio.scene import aim, scene_size
from app.studio.state import Project
from planner import Scene
from planner.io.names import search

NO_LANDMARK = "(a new landmark)"
FOUND_RGB = (255, 200, 0)


@dataclass(frozen=True)
class Match:
    """One place with the searched-for name: every structure of that name there."""

    name: str
    members: tuple[int, ...]
    height_m: float
    caption: str  # "Le Millefiori · 45 m", "· 3 parts", "· site 2 of 3"


def find(scene: Scene, query: str) -> list[Match]:
    """Buildings whose name contains ``query`` (:func:`planner.io.names.search`), one per site."""
    found = []
    for named in search(scene, query):
        for k, site in enumerate(named.sites):
            height = max(scene.structures[i].height_m for i in site)
            extra = f" · {len(site)} parts" if len(site) > 1 else ""
            if len(named.sites) > 1:
                extra += f" · site {k + 1} of {len(named.sites)}"
            found.append(Match(named.name, site, height, f"{named.name} · {height:.0f} m{extra}"))
    return found


def close_up(scene: Scene, members: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Camera position and look-at point that frame the structures ``members`` from the south."""
    footprint = shapely.union_all([scene.structures[i].footprint for i in members])
    height = max(scene.structures[i].height_m for i in members)
    x0, y0, x1, y1 = footprint.bounds
    size = max(math.hypot(x1 - x0, y1 - y0), height, 30.0)
    c = footprint.centroid
    target = np.array([c.x, c.y, height / 2])
    return target + np.array([0.0, -1.6 * size, 0.9 * size + height / 2]), target


class EditPanel:
    """Widgets of the Edit folder, shared by every tab (the camera flies only in the searching tab)."""

    def __init__(self, server: viser.ViserServer, project: Project, *, order: float):
        self.server = server
        self.project = project
        self._found: list[Match] = []  # what the search box found (shared, like the box)
        gui = server.gui
        with gui.add_folder("Edit", order=order):
            self.undo = gui.add_button("Undo", icon=viser.Icon.ARROW_BACK_UP, disabled=True,
                                       hint="Undo the last edit (Ctrl+Z)")
            self.redo = gui.add_button("Redo", icon=viser.Icon.ARROW_FORWARD_UP, disabled=True,
                                       hint="Redo what was undone (Ctrl+Shift+Z)")
            self.query = gui.add_text("Find building", "", hint="Part of a name; accents do not matter")
            self.matches = gui.add_dropdown("Matches", ("(none)",), disabled=True)
            self.found_note = gui.add_markdown("")
            self.make = gui.add_button("Make it a landmark", icon=viser.Icon.FLAG, disabled=True)
            self.join = gui.add_dropdown("Shift-click adds to", (NO_LANDMARK,),
                                         hint="Shift-click a building to add it to this landmark "
                                              "(or to take it out again)")
        self.commands = (gui.add_command("Undo", hotkey="Z", modifier="cmd/ctrl"),
                         gui.add_command("Redo", hotkey="Z", modifier="cmd/ctrl+shift"),
                         gui.add_command("Redo", hotkey="Y", modifier="cmd/ctrl"))
        self._wire()

    def _wire(self) -> None:
        def guarded(fn: Callable[[viser.ClientHandle], None]) -> Callable[[viser.GuiEvent], None]:
            """``fn(client)`` for a user's event, its errors shown to that user."""
            def callback(event: viser.GuiEvent) -> None:
                if event.client is None:  # the studio itself set a value
                    return
                with errors_to(event.client, self.server):
                    fn(event.client)
            return callback

        self.undo.on_click(guarded(self._undo))
        self.redo.on_click(guarded(self._redo))
        undo_key, *redo_keys = self.commands
        undo_key.on_trigger(guarded(self._undo))
        for key in redo_keys:
            key.on_trigger(guarded(self._redo))
        self.query.on_update(guarded(self._searched))
        self.matches.on_update(guarded(lambda client: self._fly(client, self._chosen())))
        self.make.on_click(guarded(self._make_landmark))

    # ---- undo ------------------------------------------------------------------------------

    def _undo(self, client: viser.ClientHandle) -> None:
        if not self.project.undo():
            notify([client], "Nothing to undo", "")

    def _redo(self, client: viser.ClientHandle) -> None:
        if not self.project.redo():
            notify([client], "Nothing to redo", "")

    # ---- finding buildings -----------------------------------------------------------------

    def _searched(self, client: viser.ClientHandle) -> None:
        query = self.query.value.strip()
        found = self._found = find(self.project.scene, query)
        self.matches.options = [m.caption for m in found] or ("(none)",)
        self.matches.disabled = self.make.disabled = not found
        if found:
            self._fly(client, found[0])
        self.found_note.content = (f"{len(found)} match{'es' if len(found) != 1 else ''}" if found
                                   else f"No building name contains “{query}”." if query else "")

    def clear_search(self) -> None:
        """Another scene is open: the matches were of the last one."""
        self._found = []
        self.query.value = ""
        self.matches.options = ("(none)",)
        self.matches.disabled = self.make.disabled = True
        self.found_note.content = ""

    def _chosen(self) -> Match | None:
        return next((m for m in self._found if m.caption == self.matches.value), None)

    def _fly(self, client: viser.ClientHandle, match: Match | None) -> None:
        """Point this tab's camera at ``match`` and label it."""
        if match is None:
            return
        scene = self.project.scene
        position, target = close_up(scene, match.members)
        aim(client, position, target, 20.0 * scene_size(scene))
        client.scene.add_label("/found", f"🔎 {match.caption}", position=(*target[:2], match.height_m + 5.0),
                               anchor="bottom-center")

    def _make_landmark(self, client: viser.ClientHandle) -> None:
        match = self._chosen()
        if match is None:
            return
        structures = self.project.scene.structures
        if all(structures[i].group == match.name for i in match.members):
            notify([client], "Already a landmark", match.name)
            return
        self.project.make_landmark(list(match.members), match.name)
        self.select(match.name)
        notify([client], "Landmark added", match.name)

    # ---- kept in step with the project -----------------------------------------------------

    def select(self, landmark: str) -> None:
        """Shift-clicks from now on add buildings to ``landmark``."""
        if landmark in self.join.options:
            self.join.value = landmark

    def selected(self) -> str | None:
        """The landmark shift-clicked buildings join (None: the next one starts a new landmark)."""
        value = self.join.value
        return None if value == NO_LANDMARK else value

    def refresh(self, scene: Scene) -> None:
        """Undo/redo availability and the landmark choice after an edit."""
        can_undo, can_redo = self.project.can_undo_redo()
        self.undo.disabled = not can_undo
        self.redo.disabled = not can_redo
        names = [lm.name for lm in scene.landmarks]
        current = self.join.value
        self.join.options = (*names, NO_LANDMARK)
        self.join.value = current if current in names else NO_LANDMARK
