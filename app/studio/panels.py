"""The studio's shared control panel: scene, landmarks, views, plan and export.

Widgets here belong to the project (``server.gui``), so every tab sees the same ones; each
callback runs inside :func:`errors_to`, so a failure becomes a notification. What the buttons do
is the :class:`Actions` of the studio; simple edits go straight to the :class:`Project`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import viser

from app.studio.notify import errors_to
from app.studio.overlays import Layer
from app.studio.state import Project
from planner.scene import SHOTS, Scene, Settings

UPLOAD_SUFFIXES = ".geojson, .json, .osm, .pbf, .city.json"
PICK_SAMPLE = "Open a sample…"
NO_PLAN = "No flight planned yet."
VIDEO_SIZES = {"1280 x 720": 1280, "640 x 360": 640, "1920 x 1080": 1920}  # 30 fps, the camera's 16:9


class Actions(Protocol):
    """What the panel's buttons ask the studio to do (``client`` is who clicked)."""

    def open_bundled(self, client: viser.ClientHandle, name: str) -> None: ...
    def open_upload(self, client: viser.ClientHandle, filename: str, content: bytes) -> None: ...
    def open_terrain(self, client: viser.ClientHandle, filename: str, content: bytes) -> None: ...
    def save_scene(self, client: viser.ClientHandle) -> None: ...
    def add_keyview(self, client: viser.ClientHandle) -> None: ...
    def plan(self) -> None: ...
    def download(self, client: viser.ClientHandle, fmt: str) -> None: ...
    def download_video(self, client: viser.ClientHandle, width: int) -> None: ...
    def show_layer(self, layer: Layer, on: bool) -> None: ...
    def show_field(self) -> None: ...


def format_duration(seconds: float) -> str:
    """``"3 min 05 s"`` (or ``"42 s"``) for a flight time."""
    s = round(seconds)
    return f"{s // 60} min {s % 60:02d} s" if s >= 60 else f"{s} s"


class Panels:
    """Builds the shared GUI and keeps its lists in step with the project."""

    def __init__(self, server: viser.ViserServer, project: Project, actions: Actions,
                 *, bundled: list[str], formats: list[str]):
        self.server = server
        self.project = project
        self.actions = actions
        self._rows: list[viser.GuiButtonGroupHandle] = []
        gui = server.gui
        gui.configure_theme(control_width="medium", show_share_button=False, brand_color=(40, 110, 170))
        gui.set_panel_label("Flyby Studio")

        with gui.add_folder("Scene", order=1):
            self.scene_choice = gui.add_dropdown("Sample", (PICK_SAMPLE, *bundled),
                                                 hint="Open one of the bundled sample scenes")
            self.upload = gui.add_upload_button("Open scene", icon=viser.Icon.UPLOAD,
                                                hint=f"GeoJSON, OpenStreetMap or CityJSON ({UPLOAD_SUFFIXES})")
            self.terrain = gui.add_upload_button("Open terrain", icon=viser.Icon.UPLOAD,
                                                 hint="A GeoTIFF elevation model (any CRS, metres "
                                                 "above sea level) for the scene to stand on")
            self.save = gui.add_button("Save scene", icon=viser.Icon.DEVICE_FLOPPY,
                                       hint="GeoJSON with landmarks, views, order and settings")
            self.scene_info = gui.add_markdown("")
        with gui.add_folder("Landmarks", order=2):
            gui.add_markdown("Click a building to make it a landmark, click again to take it back; "
                             "shift-click adds it to the landmark chosen under Edit.")
            self.fixed_order = gui.add_checkbox("Fixed order", False,
                                                hint="Visit the landmarks in the listed order")
            self.landmark_list = gui.add_folder("Visiting order")
        with gui.add_folder("Views", order=3):
            self.add_key = gui.add_button("Add key view", icon=viser.Icon.PLUS,
                                          hint="A key view at your current camera, for the landmark you look at")
            self.key_choice = gui.add_dropdown("Key view", ("(none)",))
            self.delete_key = gui.add_button("Delete key view", icon=viser.Icon.TRASH, disabled=True)
        with gui.add_folder("Plan", order=4):
            self.shot = gui.add_dropdown("Shot", SHOTS, initial_value=Settings.shot,
                                         hint="How much of the frame each landmark fills (close may crop)")
            self.plan = gui.add_button("Plan flight", icon=viser.Icon.ROUTE, color="green")
            self.progress = gui.add_progress_bar(0.0, animated=False, visible=False)
            self.status = gui.add_markdown("")
            self.summary = gui.add_markdown(NO_PLAN)
            self.notes_folder = gui.add_folder("Planner notes", expand_by_default=False, visible=False)
            with self.notes_folder:
                self.notes = gui.add_markdown("")
            self.layers = {
                Layer.TRAJECTORY: gui.add_checkbox("Trajectory", True),
                Layer.CANDIDATES: gui.add_checkbox("Candidate moves", True),
                Layer.TRANSITIONS: gui.add_checkbox("Transitions", True),
                Layer.FIELD: gui.add_checkbox("View-quality field", False),
            }
            self.field_of = gui.add_dropdown("Field of", ("(none)",))
            self.threshold = gui.add_slider("Quality at least", min=0.0, max=1.0, step=0.05, initial_value=0.5)
        with gui.add_folder("Export", order=6):
            self.format = gui.add_dropdown("Format", formats or ("(none)",))
            self.download = gui.add_button("Download mission", icon=viser.Icon.DOWNLOAD,
                                           disabled=not formats)
            self.video_size = gui.add_dropdown("Video size", tuple(VIDEO_SIZES),
                                               hint="Frame size of the preview video (30 fps)")
            self.video = gui.add_button("Download preview video", icon=viser.Icon.MOVIE,
                                        hint="The flight through the drone camera, as an H.264 .mp4")
            self.video_progress = gui.add_progress_bar(0.0, animated=False, visible=False)
        self._wire()

    def _wire(self) -> None:
        a = self.actions

        def on(handle: viser.GuiInputHandle, fn: Callable[[viser.GuiEvent], None]) -> None:
            """Run ``fn`` for the user's events of ``handle``, errors shown to that user."""
            def callback(event: viser.GuiEvent) -> None:
                if event.client is None:  # the studio itself set the value
                    return
                with errors_to(event.client, self.server):
                    fn(event)

            register = handle.on_click if isinstance(handle, viser.GuiButtonHandle) else handle.on_update
            register(callback)

        on(self.scene_choice, lambda e: self._sample_chosen(e.client))
        self.upload.on_upload(lambda e: self._uploaded(e))
        self.terrain.on_upload(lambda e: self._terrain_uploaded(e))
        on(self.save, lambda e: a.save_scene(e.client))
        on(self.fixed_order, lambda e: self.project.set_order_fixed(self.fixed_order.value))
        on(self.add_key, lambda e: a.add_keyview(e.client))
        on(self.delete_key, lambda e: self._delete_key())
        on(self.shot, lambda e: self.project.set_shot(self.shot.value))
        on(self.plan, lambda e: a.plan())
        for layer, box in self.layers.items():
            on(box, lambda e, layer=layer, box=box: a.show_layer(layer, box.value))
        on(self.field_of, lambda e: a.show_field())
        on(self.threshold, lambda e: a.show_field())
        on(self.download, lambda e: a.download(e.client, self.format.value))
        on(self.video, lambda e: a.download_video(e.client, VIDEO_SIZES[self.video_size.value]))

    def _sample_chosen(self, client: viser.ClientHandle) -> None:
        choice = self.scene_choice.value
        self.scene_choice.value = PICK_SAMPLE
        if choice != PICK_SAMPLE:
            self.actions.open_bundled(client, choice)

    def _uploaded(self, event: viser.GuiEvent) -> None:
        with errors_to(event.client, self.server):
            file = self.upload.value
            self.actions.open_upload(event.client, file.name, file.content)

    def _terrain_uploaded(self, event: viser.GuiEvent) -> None:
        with errors_to(event.client, self.server):
            file = self.terrain.value
            self.actions.open_terrain(event.client, file.name, file.content)

    def _delete_key(self) -> None:
        choice = self.key_choice.options.index(self.key_choice.value)
        self.project.delete_keyview(choice)

    # ---- kept in step with the project -----------------------------------------------------

    def refresh(self, scene: Scene) -> None:
        """Lists and labels that depend on the scene: landmarks, key views, field choice."""
        n = sum(1 for s in scene.structures if s.role.value != "ignored")
        info = f"**{scene.name or 'Untitled scene'}**: {n} buildings, {len(scene.landmarks)} landmarks."
        if scene.attribution:
            info += f"  \n<small>{scene.attribution}</small>"
        self.scene_info.content = info
        self.fixed_order.value = scene.request.order is not None
        self.shot.value = scene.settings.shot
        self._landmark_rows(scene)
        keys = [f"{i + 1}. {k.landmark}" for i, k in enumerate(scene.request.keyviews)]
        self.key_choice.options = keys or ("(none)",)
        self.delete_key.disabled = not keys
        names = [lm.name for lm in scene.landmarks]
        self.field_of.options = names or ("(none)",)

    def _landmark_rows(self, scene: Scene) -> None:
        for row in self._rows:
            row.remove()
        self._rows.clear()
        fixed = scene.request.order is not None
        names = list(scene.request.order) if fixed else [lm.name for lm in scene.landmarks]
        with self.landmark_list:
            for k, name in enumerate(names):
                label = f"{k + 1}. {name}" if fixed else f"• {name}"
                row = self.server.gui.add_button_group(label, ("↑", "↓", "✕") if fixed else ("✕",))
                row.on_click(lambda e, name=name: self._row_clicked(e, name))
                self._rows.append(row)

    def _row_clicked(self, event: viser.GuiEvent, name: str) -> None:
        with errors_to(event.client, self.server):
            choice = event.target.value
            if choice == "✕":
                self.project.remove_landmark(name)
            else:
                self.project.move_in_order(name, -1 if choice == "↑" else 1)

    def show_summary(self, text: str, notes: tuple[str, ...] = ()) -> None:
        """The plan's summary line, and the planner's warnings folded away below it."""
        self.summary.content = text + (f"  \n⚠ {len(notes)} planner note(s) below" if notes else "")
        self.notes.content = "\n".join(f"- {n}" for n in notes)
        self.notes_folder.visible = bool(notes)

    def set_video_progress(self, fraction: float | None) -> None:
        """Show how much of the preview video is rendered (None hides the bar)."""
        self.video_progress.visible = fraction is not None
        self.video_progress.value = 100.0 * min(max(fraction or 0.0, 0.0), 1.0)

    def set_progress(self, stage: str | None, fraction: float = 0.0) -> None:
        """Show planning progress (``stage`` None hides the bar)."""
        self.progress.visible = stage is not None
        self.progress.value = 100.0 * min(max(fraction, 0.0), 1.0)
        self.status.content = f"Planning: {stage}…" if stage else ""
