"""One browser tab's flight preview: playback along the trajectory, a drone frustum, ride-along,
and a picture-in-picture of the drone camera with rule-of-thirds lines.

Everything here is per client (``client.scene``, ``client.gui``), so each tab has its own
playhead and camera while sharing the project.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import viser

from app.studio.geometry import camera_wxyz, vertical_fov_rad
from app.studio.notify import errors_to
from planner import CameraSpec, DronePicture, Flight, Pose

SPEEDS = {"0.5×": 0.5, "1×": 1.0, "2×": 2.0, "4×": 4.0, "8×": 8.0}
DRONE_RGB = (30, 30, 30)
_FRAME_S = 1 / 10  # playback tick: drone frustum and ride-along camera
_REFRESH_S = 1 / 3  # drone-camera picture and timeline refresh while playing (cheap on the browser)


@dataclass(frozen=True)
class Playback:
    """A timed flight as the preview plays it: poses over time, headings unwrapped."""

    t_s: np.ndarray
    positions_m: np.ndarray
    heading_deg: np.ndarray
    tilt_deg: np.ndarray

    @classmethod
    def of(cls, flight: Flight) -> Playback:
        """From a flight with its time law (:func:`planner.flight.timelaw.compute_flight`)."""
        traj = flight.trajectory
        return cls(np.asarray(traj.t_s, float), np.asarray(traj.positions_m, float),
                   np.unwrap(np.asarray(traj.heading_deg, float), period=360.0),
                   np.asarray(traj.tilt_deg, float))

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    def pose_at(self, t: float) -> Pose:
        """Camera pose at time ``t`` (clamped to the flight)."""
        p = [np.interp(t, self.t_s, self.positions_m[:, k]) for k in range(3)]
        return Pose(tuple(p), float(np.interp(t, self.t_s, self.heading_deg)),
                    float(np.interp(t, self.t_s, self.tilt_deg)))


def slider_end(duration_s: float) -> float:
    """The time slider's end: the flight's duration rounded up to its 0.1 s step (shown to people)."""
    return max(math.ceil(round(duration_s * 10, 6)) / 10, 0.1)


class Preview:
    """Playback controls, drone frustum and drone-camera panel of one client."""

    def __init__(self, client: viser.ClientHandle, *, order: float):
        self.client = client
        self.flight: Playback | None = None
        self.camera: DronePicture | None = None
        self.spec = CameraSpec()
        self.frustum_scale = 20.0
        self.t = 0.0
        self._lock = threading.RLock()  # playhead, flight and drone node
        self._playing = threading.Event()
        self._closed = False
        self._saved_fov: float | None = None
        self.drone: viser.CameraFrustumHandle | None = None
        gui = client.gui
        with gui.add_folder("Preview", order=order):
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
            self.timeline = gui.add_slider("Time (s)", min=0.0, max=1.0, step=0.1, initial_value=0.0,
                                           disabled=True)
            self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1×")
            self.ride = gui.add_checkbox("Ride along", False, hint="The browser camera follows the drone camera")
            self.show_picture = gui.add_checkbox("Drone camera", True, hint="Picture-in-picture of the drone's view")
        self.panel = gui.add_panel(visible=False)
        with self.panel.add_tab("Drone camera", icon=viser.Icon.DRONE):
            self.picture = gui.add_image(np.zeros((180, 320, 3), np.uint8), format="jpeg")
        self.panel.float(x=15, y=-15, width=360, height=250)  # bottom left, clear of the controls
        self.play.on_click(self._guarded(lambda _: self.toggle()))
        self.timeline.on_update(self._guarded(self._scrubbed))
        self.ride.on_update(self._guarded(lambda _: self._ride_changed()))
        self.show_picture.on_update(self._guarded(lambda _: self._refresh_panel()))
        threading.Thread(target=self._loop, name=f"flyby-preview-{client.client_id}", daemon=True).start()

    # ---- driven by the studio -------------------------------------------------------------

    def set_flight(self, flight: Playback, camera: DronePicture, spec: CameraSpec,
                   frustum_scale: float) -> None:
        """Preview a new flight, keeping the playhead where it can."""
        with self._lock:
            self.flight, self.camera, self.spec = flight, camera, spec
            self.frustum_scale = frustum_scale
            self.t = min(self.t, flight.duration_s)
            self._remove_drone()
        self.timeline.max = slider_end(flight.duration_s)
        self.play.disabled = self.timeline.disabled = False
        self._refresh_panel()
        self._show(self.t, picture=True)

    def clear(self) -> None:
        """Nothing planned: stop, hide the drone and its picture."""
        self._set_playing(False)
        with self._lock:
            self.flight = self.camera = None
            self.t = 0.0
            self._remove_drone()
        self.play.disabled = self.timeline.disabled = True
        self._refresh_panel()

    def _remove_drone(self) -> None:
        if self.drone is not None:
            self.drone.remove()
            self.drone = None

    def toggle(self) -> None:
        """Play from the playhead (from the start when at the end), or pause."""
        if self._playing.is_set():
            self._set_playing(False)
            return
        if self.flight is None:
            return
        if self.t >= self.flight.duration_s - 1e-6:
            self.t = 0.0
        self._set_playing(True)

    def seek(self, t: float) -> None:
        """Pause and show flight time ``t`` (clamped to the flight)."""
        self._set_playing(False)
        with self._lock:
            if self.flight is None:
                return
            self.t = min(max(t, 0.0), self.flight.duration_s)
        self.timeline.value = round(self.t, 1)
        self._show(self.t, picture=True)

    def close(self) -> None:
        self._closed = True
        self._playing.set()

    # ---- internals -------------------------------------------------------------------------

    def _guarded(self, fn: Callable[[viser.GuiEvent], None]) -> Callable[[viser.GuiEvent], None]:
        """``fn`` with its errors shown in this tab."""
        def callback(event: viser.GuiEvent) -> None:
            with errors_to(self.client):
                fn(event)

        return callback

    def _set_playing(self, on: bool) -> None:
        if on:
            self._playing.set()
        else:
            self._playing.clear()
        self.play.label = "Pause" if on else "Play"
        self.play.icon = viser.Icon.PLAYER_PAUSE if on else viser.Icon.PLAYER_PLAY

    def _loop(self) -> None:
        last_refresh = 0.0
        while True:
            self._playing.wait()
            if self._closed:
                return
            with errors_to(self.client):
                try:
                    last_refresh = self._tick(last_refresh)
                except Exception:
                    self._set_playing(False)
                    raise

    def _tick(self, last_refresh: float) -> float:
        """Advance the playhead one frame; returns when the picture was last refreshed."""
        tick = time.monotonic()
        with self._lock:
            flight = self.flight
            if flight is None:
                self._playing.clear()
                return last_refresh
            self.t = min(self.t + _FRAME_S * SPEEDS[self.speed.value], flight.duration_s)
            t = self.t
        done = t >= flight.duration_s
        refresh = done or tick - last_refresh >= _REFRESH_S
        self._show(t, picture=refresh)
        if refresh:
            self.timeline.value = round(t, 1)
            last_refresh = tick
        if done:
            self._set_playing(False)
        time.sleep(max(0.0, _FRAME_S - (time.monotonic() - tick)))
        return last_refresh

    def _scrubbed(self, event: viser.GuiEvent) -> None:
        if event.client is None:  # our own playhead updates
            return
        self.t = float(self.timeline.value)
        self._show(self.t, picture=True)

    def _show(self, t: float, *, picture: bool) -> None:
        """Put the drone (and, if riding along, the browser camera) at the pose of time ``t``."""
        with self._lock:
            if self.flight is None:
                return
            pose = self.flight.pose_at(t)
            wxyz = camera_wxyz(pose.heading_deg, pose.tilt_deg)
            if self.drone is None:
                self.drone = self.client.scene.add_camera_frustum(
                    "/preview/drone", fov=vertical_fov_rad(self.spec), aspect=self.spec.aspect,
                    scale=self.frustum_scale, thickness=4.0, thickness_units="screen", color=DRONE_RGB,
                    wxyz=wxyz, position=pose.position)
            else:
                with self.client.atomic():
                    self.drone.position = pose.position
                    self.drone.wxyz = wxyz
            camera = self.camera
        if self.ride.value:
            with self.client.atomic():
                self.client.camera.position = pose.position
                self.client.camera.wxyz = wxyz
        if picture and camera is not None and self.show_picture.value:
            self.picture.image = camera.render(pose)

    def _ride_changed(self) -> None:
        cam = self.client.camera
        if self.ride.value:
            self._saved_fov = cam.fov
            cam.fov = vertical_fov_rad(self.spec)
            self._show(self.t, picture=False)
        elif self._saved_fov is not None:
            cam.fov = self._saved_fov

    def _refresh_panel(self) -> None:
        self.panel.visible = self.flight is not None and self.show_picture.value
