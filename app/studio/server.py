"""The studio: one viser server, one editing state, planning in a worker, a preview per tab.

:class:`Studio` wires the parts together (DESIGN §9): the :class:`Project` holds every edit, the
scene, view and panel modules draw it, the :class:`PlanRunner` plans it off the UI thread, and
whatever the pipeline returns for the current revision is drawn; anything older is dropped.
"""

from __future__ import annotations

import contextlib
import dataclasses
import http.client
import io
import ipaddress
import re
import sys
import tempfile
import threading
import time
import urllib.request
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser
from viser._messages import GuiUpdateMessage

from app.studio.autosave import Autosave, project_path, read_history, state_dir
from app.studio.edit_panel import EditPanel
from app.studio.geometry import pose_from_camera
from app.studio.hover import Hover
from app.studio.notify import errors_to, notify, report
from app.studio.overlays import Layer, Overlays
from app.studio.panels import NO_PLAN, Panels, format_duration
from app.studio.plan import Outcome, PlanRunner
from app.studio.preview import Playback, Preview
from app.studio.scene import SceneView
from app.studio.state import Change, Project
from app.studio.storyboard import WIDTH as STORYBOARD_WIDTH
from app.studio.storyboard import StoryboardView, shots_markdown
from app.studio.views import ViewsView, gizmo_scale
from app.studio.warm import FieldWarmer, yield_cpu
from planner import (
    DronePicture,
    Flight,
    FlybyError,
    Planner,
    PlanResult,
    Role,
    Safety,
    Scene,
    SceneError,
    compute_flight,
    freeze_imports,
)
from planner.export import FORMATS, write_atomic
from planner.io import load_scene, load_terrain, save_scene
from planner.missions import mission_files as export_flight
from planner.shots.storyboard import Filmed, film
from planner.shots.video import Timeline, render_video

SCENES_DIR = Path(__file__).resolve().parents[2] / "scenes"  # the repository's scenes/
DEFAULT_SCENE = SCENES_DIR / "sea_world.geojson"
MAX_UPLOAD_BYTES = 64 * 1024 * 1024
WARM_AFTER_S = 10.0  # with no tab drawn by then (none opened, or a slow one), the fields are warmed anyway
_STARTING = "starting"  # the warmer's hold until the first tab has drawn the scene


def _check_upload(base: str, content: bytes, what: str) -> None:
    """Refuse an empty upload, or one too large for the studio, naming the file."""
    if len(content) > MAX_UPLOAD_BYTES:
        raise SceneError(f"the file is {len(content) / 2**20:.0f} MB; the studio opens {what} up to "
                         f"{MAX_UPLOAD_BYTES // 2**20} MB (use `flyby plan` for larger ones)", path=base)
    if not content:
        raise SceneError("the file is empty", path=base)


@dataclass(frozen=True)
class Planned:
    """What the worker hands back: the pipeline's result and its timed flight."""

    result: PlanResult
    flight: Flight
    camera: DronePicture  # draws the drone's picture of this scene


def bundled_scenes() -> dict[str, Path]:
    """Sample scenes shipped in ``scenes/``, by file stem."""
    return {p.stem: p for p in sorted(SCENES_DIR.glob("*.geojson"))}


class Studio:
    """A running studio on ``host:port`` (port 0: any free port, see :attr:`port`)."""

    def __init__(self, scene: Scene, *, host: str = "127.0.0.1", port: int = 8080, warm_fields: bool = True):
        self.server = viser.ViserServer(host=host, port=port, label="Flyby Studio", verbose=False)
        self.project = Project(scene)
        freeze_imports()  # an editing session: full collections scan what planning made, not the libraries
        self.planner = Planner()
        # the landmarks' fields computed ahead of Plan flight (app.studio.warm; off: the benchmark's
        # "Plan flight computes everything" row), from when the first tab has drawn the scene or
        # WARM_AFTER_S went by with none: not beside the first page open, where a low-priority thread
        # holding the GIL while the system runs others would hold back the page's first messages
        self.warmer = FieldWarmer(self.planner, enabled=warm_fields)
        self.warmer.hold(_STARTING)
        timer = threading.Timer(WARM_AFTER_S, self.warmer.release, args=(_STARTING,))
        timer.daemon = True
        timer.start()
        self.planned: Planned | None = None
        # shot metrics and storyboard of self.planned (frames STORYBOARD_WIDTH wide), measured
        # after the path is drawn so that an edit shows its new path at once
        self.filmed: Filmed | None = None
        self._filmer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="flyby-film", initializer=yield_cpu)
        self._stopped = False  # set by stop(): nothing more goes to the filmer
        self.planned_revision = -1  # the project revision self.planned was made for
        self.wants_plan = False  # after the first "Plan flight", every edit replans
        self.previews: dict[int, Preview] = {}
        self._rendering = False  # a preview video is being rendered
        self.hovers: dict[int, Hover] = {}
        self.playback: Playback | None = None  # what the previews play
        self._draw_lock = threading.RLock()
        self.scenes = bundled_scenes()
        self.scene_view = SceneView(self.server, self._picked, self._shift_picked)
        self.views = ViewsView(self.server, self.project.set_view)
        # The scene before the panels: viser replays the shared nodes and widgets to a new tab in
        # the order they were made, so the city's meshes are on their way (and decoding) first.
        self._draw_scene(scene)
        self.overlays = Overlays(self.server)
        # Every panel sits in one frameless folder, hidden for all and shown to each tab once the
        # tab has drawn the scene (_add_panels): the page's first frames go to the city, not to
        # mounting a hundred widgets.
        self.panel_root = self.server.gui.add_folder(None, visible=False)
        with self.panel_root:
            self.panels = Panels(self.server, self.project, self, bundled=list(self.scenes),
                                 formats=list(FORMATS))
            self.storyboard = StoryboardView(self.server, self.seek, order=4.5)
            self.edit_panel = EditPanel(self.server, self.project, order=1.5)
        self.autosave = Autosave(save_scene, project_path(),
                                 on_error=lambda exc: report(self._clients(), exc))
        history = read_history(project_path())
        if history is not None:
            self.project.restore_history(history)  # only if saved with this very project
        self.runner: PlanRunner = PlanRunner(
            self._run_pipeline, is_current=lambda rev: rev == self.project.revision,
            on_progress=self.panels.set_progress, on_done=self._planned, on_error=self._plan_failed)
        threading.Thread(target=fetch_page, args=(self.server,), name="flyby-page", daemon=True).start()
        self.server.on_client_connect(self._connected)
        self.server.on_client_disconnect(self._disconnected)
        self.project.subscribe(self._changed)
        self._refresh(*self.project.snapshot(), Change.SCENE)

    @property
    def port(self) -> int:
        return self.server.get_port()

    def stop(self) -> None:
        """Save pending edits, end the worker and the previews, and free the port."""
        self.runner.close()
        self.warmer.close()
        with self._draw_lock:  # a plan finishing now sees it and films nothing
            self._stopped = True
        self._filmer.shutdown(wait=False, cancel_futures=True)
        for preview in list(self.previews.values()):
            preview.close()
        self.autosave.flush()
        self.server.stop()

    def _clients(self) -> list[viser.ClientHandle]:
        return list(self.server.get_clients().values())

    # ---- project changes -> drawing --------------------------------------------------------

    def _changed(self, scene: Scene, revision: int, change: Change) -> None:
        if change is Change.SCENE:
            with self._draw_lock:
                self._draw_scene(scene)
        self._refresh(scene, revision, change)

    def _draw_scene(self, scene: Scene) -> None:
        self.scene_view.show(scene)
        self.views.show(scene, rebuild=True)

    def _refresh(self, scene: Scene, revision: int, change: Change) -> None:
        """Bring the panels (and the views and landmarks, on such edits) in line with ``scene``."""
        with self._draw_lock:
            if change is Change.SCENE:
                self.edit_panel.clear_search()
                self._forget_plan()
            elif change is Change.LANDMARKS:
                self.scene_view.update_roles(scene)
                self.views.show(scene)
            elif change is Change.VIEWS:
                self.views.show(scene)
            self.panels.refresh(scene)
            self.edit_panel.refresh(scene)
        self.autosave.schedule(scene, self.project.history_json())
        if change is not Change.SCENE and self.wants_plan:
            self.runner.request(scene, revision)
        elif change in (Change.SCENE, Change.LANDMARKS):  # fields depend on the landmarks alone
            self.warmer.request(scene)

    def _forget_plan(self) -> None:
        self.planned = self.filmed = None
        self.playback = None
        self.wants_plan = False
        self.overlays.clear()
        self.storyboard.clear()
        self.panels.show_summary(NO_PLAN)
        self.panels.set_progress(None)
        for preview in list(self.previews.values()):
            preview.clear()

    # ---- user actions (called by the panels) ------------------------------------------------

    def _picked(self, index: int) -> None:
        """A click toggles a landmark; a new one is where shift-clicks add buildings."""
        name = self.project.toggle_landmark(index)
        if self.project.scene.structures[index].role is Role.LANDMARK:
            self.edit_panel.select(name)

    def _shift_picked(self, index: int) -> None:
        """A shift-click adds the building to the selected landmark (or starts one)."""
        selected = self.edit_panel.selected()
        if selected is None:
            self._picked(index)
        else:
            self.project.add_to_landmark(index, selected)

    def open_bundled(self, client: viser.ClientHandle, name: str) -> None:
        self.project.replace_scene(load_scene(self.scenes[name]))
        notify([client], "Scene opened", name)

    def open_upload(self, client: viser.ClientHandle, filename: str, content: bytes) -> None:
        base = Path(filename).name or "upload.geojson"
        _check_upload(base, content, "scenes")
        with tempfile.TemporaryDirectory(prefix="flyby-upload-") as tmp:
            path = Path(tmp) / base
            path.write_bytes(content)
            try:
                scene = load_scene(path)
            except SceneError as exc:  # name the user's file, not our temporary copy
                raise SceneError(exc.problem, path=base, feature=exc.feature) from None
        self.project.replace_scene(scene)
        notify([client], "Scene opened", base)

    def open_terrain(self, client: viser.ClientHandle, filename: str, content: bytes) -> None:
        """Stand the scene on an uploaded DEM, kept in the state folder so the project reopens."""
        base = Path(filename).name or "terrain.tif"
        _check_upload(base, content, "elevation models")
        folder = state_dir() / "terrain"
        folder.mkdir(parents=True, exist_ok=True)
        trial = folder / f".{base}.trial"  # a bad file never replaces a DEM a project stands on
        write_atomic(trial, content)
        try:
            load_terrain(trial, self.project.scene, base)
        except BaseException:
            trial.unlink(missing_ok=True)
            raise
        trial.replace(folder / base)
        self.project.replace_scene(load_terrain(folder / base, self.project.scene, base))
        notify([client], "Terrain opened", f"{base}: the scene now stands on it")

    def save_scene(self, client: viser.ClientHandle) -> None:
        scene = self.project.scene
        with tempfile.TemporaryDirectory(prefix="flyby-save-") as tmp:
            path = Path(tmp) / f"{slug(scene.name)}.geojson"
            save_scene(scene, path)
            client.send_file_download(path.name, path.read_bytes(), save_immediately=True)

    def add_keyview(self, client: viser.ClientHandle) -> None:
        cam = client.camera
        pose = pose_from_camera(cam.position, cam.wxyz)
        settings = self.project.scene.settings
        x, y, z = pose.position
        ground = float(np.nan_to_num(self.project.scene.ground(np.array([[x, y]]))[0]))
        flyable_z = min(max(z, ground + settings.floor_m), ground + settings.ceiling_m)
        key = self.project.add_keyview(dataclasses.replace(pose, position=(x, y, flyable_z)))
        moved = (f" It was moved to {flyable_z - ground:.0f} m, within the flight altitudes."
                 if flyable_z != z else "")
        notify([client], "Key view added", f"for {key.landmark}; drag its pink gizmo to adjust it.{moved}")

    def plan(self) -> None:
        self.wants_plan = True
        self.panels.set_progress("starting", 0.0)
        self.runner.request(*self.project.snapshot())

    def download(self, client: viser.ClientHandle, fmt: str) -> None:
        scene, planned = self._current_plan("mission")
        files = mission_files(scene, planned.flight, fmt, self.planner.safety(scene))
        if len(files) == 1:
            (name, data), = files.items()
        else:
            name, data = f"{slug(scene.name)}-{fmt}.zip", zipped(files)
        client.send_file_download(name, data, save_immediately=True)

    def download_video(self, client: viser.ClientHandle, width: int) -> None:
        """Render the preview video in a thread (progress in the Export panel), then send it."""
        scene, planned = self._current_plan("preview video")
        with self._draw_lock:
            if self._rendering:
                raise FlybyError("a preview video is being rendered: wait for its download")
            self._rendering = True
        traj = planned.flight.trajectory
        timeline = Timeline(traj.t_s, traj.positions_m, traj.heading_deg, traj.tilt_deg, traj.segment)
        self.panels.set_video_progress(0.0)

        def render() -> None:
            try:
                with errors_to(client, self.server), tempfile.TemporaryDirectory(prefix="flyby-video-") as tmp:
                    path = Path(tmp) / f"{slug(scene.name)}-preview.mp4"
                    render_video(scene, timeline, path, width=width, progress=self.panels.set_video_progress)
                    client.send_file_download(path.name, path.read_bytes(), save_immediately=True)
            finally:
                self._rendering = False
                self.panels.set_video_progress(None)

        threading.Thread(target=render, name="flyby-video", daemon=True).start()

    def _current_plan(self, what: str) -> tuple[Scene, Planned]:
        """The scene and the plan drawn for it; a FlybyError when there is none or it is stale."""
        planned = self.planned
        scene, revision = self.project.snapshot()
        if planned is None:
            raise FlybyError(f"plan a flight first: there is no {what} to download yet")
        if revision != self.planned_revision:
            raise FlybyError("the flight shown is out of date after your last edit: wait for the new "
                             "plan (or click Plan flight) and download again")
        return scene, planned

    def seek(self, client: viser.ClientHandle, t: float) -> None:
        """Move that tab's preview to flight time ``t`` (a storyboard frame was clicked)."""
        if client.client_id in self.previews:
            self.previews[client.client_id].seek(t)

    def show_layer(self, layer: Layer, on: bool) -> None:
        self.overlays.set_visible(layer, on)
        if layer is Layer.FIELD and on:
            self.show_field()

    def show_field(self) -> None:
        fields = self.planned.result.fields if self.planned else {}
        name = self.panels.field_of.value
        if name in fields:
            self.overlays.show_field(fields[name], self.panels.threshold.value)

    # ---- planning --------------------------------------------------------------------------

    def _run_pipeline(self, scene: Scene, progress) -> Planned:
        with self.warmer.paused():  # fields warmed so far are on disk; the rest are computed here
            result = self.planner.plan(scene, progress)
        progress("timing", 1.0)
        flight = compute_flight(result.trajectory, scene.settings)
        return Planned(result, flight, DronePicture(scene))

    def _planned(self, outcome: Outcome[Planned]) -> None:
        with self._draw_lock:
            scene, revision = self.project.snapshot()
            if outcome.revision != revision:
                return
            planned = self.planned = outcome.result
            self.filmed = None
            self.planned_revision = revision
            self.playback = Playback.of(planned.flight)
            self.panels.set_progress(None)
            self.panels.show_summary(summary_line(planned, outcome.seconds, None),
                                     planned.result.warnings + planned.flight.warnings)
        # The summary goes out alone: panel-only updates are applied by the page at once, while the
        # path, the candidate moves and the preview below wait for a frame (seconds of software
        # WebGL work on a large plan) and would hold the summary back with them.
        self.server.flush()
        with self._draw_lock:
            if self.planned is not planned:
                return
            self.overlays.show_plan(planned.result)
            self.storyboard.clear()
            self.show_field()
            for preview in list(self.previews.values()):
                self._preview(preview, scene)
        notify(self._clients(), "Flight planned", summary_text(planned.flight))
        with self._draw_lock:
            if not self._stopped:
                self._filmer.submit(self._film, scene, planned, outcome.seconds)

    def _film(self, scene: Scene, planned: Planned, seconds: float) -> None:
        """Measure the shots and draw the storyboard of ``planned`` unless a newer plan came."""
        if self.planned is not planned:
            return
        try:
            filmed = film(scene, planned.flight.trajectory, width=STORYBOARD_WIDTH)
        except Exception as exc:  # noqa: BLE001 - shown to the user; the plan itself stands
            report(self._clients(), exc)
            return
        with self._draw_lock:
            if self.planned is not planned:
                return
            self.filmed = filmed
            self.storyboard.show(filmed.storyboard, filmed.panels)
            self.panels.show_summary(summary_line(planned, seconds, filmed),
                                     planned.result.warnings + planned.flight.warnings)

    def _plan_failed(self, exc: Exception) -> None:
        self.panels.set_progress(None)
        self.panels.show_summary("Planning failed; see the message.")
        report(self._clients(), exc)

    # ---- clients ---------------------------------------------------------------------------

    def _connected(self, client: viser.ClientHandle) -> None:
        self.warmer.hold(client.client_id)  # until the tab has drawn the scene (_add_panels)
        self.hovers[client.client_id] = Hover(client, lambda: (self.scene_view.scene, self.scene_view.picker),
                                              on_ready=lambda: self._add_panels(client))

    def _add_panels(self, client: viser.ClientHandle) -> None:
        """The tab has drawn the scene: give it its preview and show it the panels; then the field
        warmer may start (the panels are the tab's last start-up work)."""
        try:
            with self._draw_lock:
                if client.client_id not in self.hovers:  # the tab closed meanwhile
                    return
                with self.panel_root:
                    preview = Preview(client, order=5)
                self.previews[client.client_id] = preview
                if self.playback is not None:
                    self._preview(preview, self.project.scene)
                # to this tab alone (viser internals, as the hover script: test_studio guards them)
                client._websock_connection.queue_message(GuiUpdateMessage(self.panel_root._impl.uuid, {"visible": True}))
        finally:
            self.warmer.release(client.client_id)
            self.warmer.release(_STARTING)

    def _disconnected(self, client: viser.ClientHandle) -> None:
        self.warmer.release(client.client_id)
        with self._draw_lock:
            self.hovers.pop(client.client_id, None)
            preview = self.previews.pop(client.client_id, None)
        if preview is not None:
            preview.close()

    def _preview(self, preview: Preview, scene: Scene) -> None:
        """Give a tab's preview the current flight."""
        assert self.playback is not None and self.planned is not None
        try:
            preview.set_flight(self.playback, self.planned.camera, scene.settings.camera, gizmo_scale(scene))
        except RuntimeError:  # viser removed the widgets of a tab that closed meanwhile
            if preview.client.client_id in self.server.get_clients():
                raise


def fetch_page(server: viser.ViserServer) -> None:
    """Ask the server for its own page once, as a browser would (gzip): viser reads its 0.8 MB
    client page and compresses it on the first request (about 40 ms), then serves it from memory,
    so the user's first page open does not wait for that."""
    host = server.get_host()
    host = "127.0.0.1" if host in ("0.0.0.0", "::", "") else f"[{host}]" if ":" in host else host
    url = f"http://{host}:{server.get_port()}/"
    request = urllib.request.Request(url, headers={"Accept-Encoding": "gzip"})
    with contextlib.suppress(OSError, http.client.HTTPException), urllib.request.urlopen(request, timeout=10) as response:
        response.read()


def summary_text(flight: Flight) -> str:
    """``Flight: 1234 m, 3 min 05 s``."""
    return f"Flight: {flight.distance_m:.0f} m, {format_duration(flight.duration_s)}"


def summary_line(planned: Planned, seconds: float, filmed: Filmed | None) -> str:
    """The Plan panel's summary: length and duration, clearance, solver, then the shots."""
    result, chain = planned.result, planned.result.chain
    solver = f"{chain.solver} ({'optimal' if chain.optimal else 'not proven optimal'})"
    shots = shots_markdown(filmed.shots) if filmed else "*Measuring the shots…*"
    return (f"**{summary_text(planned.flight)}**  \nClearance {result.min_clearance_m:.1f} m · "
            f"solver {solver} · planned in {seconds:.1f} s  \n{shots}")


def slug(name: str) -> str:
    """A file-name-safe version of a scene name."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name or "scene").strip("_.") or "scene"


def mission_files(scene: Scene, flight: Flight, fmt: str, safety: Safety) -> dict[str, bytes]:
    """The mission file(s) of a flight in ``fmt``: the CLI's own export path and safety gate."""
    return export_flight(flight, safety, scene, (fmt,), name=slug(scene.name)).files


def zipped(files: dict[str, bytes]) -> bytes:
    """One zip archive of several files (a flight split into several missions)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def initial_scene(path: str | None) -> Scene:
    """The scene the studio opens: the one asked for, else the autosaved project, else the default."""
    if path:
        return load_scene(Path(path))
    saved = project_path()
    if saved.exists():
        try:
            return load_scene(saved)
        except FlybyError as exc:
            print(f"warning: could not restore the last project ({exc}); opening the default scene",
                  file=sys.stderr)
    return load_scene(DEFAULT_SCENE)


def run(scene_path: str | None, host: str, port: int) -> int:
    """Serve the studio until interrupted; prints its URL."""
    if not is_loopback(host):
        print(f"warning: the studio is reachable from other machines on {host}; "
              "it has no login, so anyone who can reach it can edit your project", file=sys.stderr)
    studio = Studio(initial_scene(scene_path), host=host, port=port)
    print(f"Flyby Studio running at http://{host}:{studio.port}  (Ctrl+C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    finally:
        studio.stop()
