"""Hover: the name and height of the building under the pointer, as a label on its roof.

viser 1.1 reports clicks but not pointer moves, so each tab gets a few lines of script that
report where the pointer rests (debounced, not while dragging) through a hidden GUI input, the
way the page reports any input. The studio casts that pixel's ray through the tab's camera and
picks the building with the same :class:`~app.studio.geometry.Picker` as clicks. The script is
sent as viser's ``RunJavascriptMessage`` (what viser itself uses to load plotly) and uses the
client's ``window.__viserMutable`` (canvas, ``sendMessage``): both are viser internals, so the
e2e test ``test_hover_shows_the_name_and_height`` guards them when viser is upgraded.

The same script says when the tab has drawn the scene (a first report of ``(-2, -2)``, "not over
the view" to the hover): the studio adds the tab's own panels only then, so that a page opens
with the city first and its widgets a moment later.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np
import viser
import viser.transforms as tf
from viser._messages import RunJavascriptMessage

from app.studio.geometry import Picker
from app.studio.notify import errors_to
from app.studio.state import structure_name
from planner import Scene

OFF = (-1.0, -1.0)  # the pointer is not over the 3D view
REST_MS = 120  # the pointer must rest this long before the studio is asked
READY_MAX_MS = 4000  # say "ready" by then even if the scene never finishes drawing

_SCRIPT = """(() => {
  const uuid = %(uuid)r, rest = %(rest)d, readyMax = %(ready_max)d, t0 = performance.now();
  let timer = null, last = "";
  const send = (x, y) => {
    const key = x.toFixed(4) + "," + y.toFixed(4);
    if (key === last) return;
    last = key;
    window.__viserMutable.sendMessage({type: "GuiUpdateMessage", uuid: uuid, updates: {value: [x, y]}});
  };
  const attach = () => {
    const m = window.__viserMutable, c = m && m.canvas;
    if (!c || !m.sendMessage) { setTimeout(attach, 250); return; }
    c.addEventListener("pointermove", (e) => {
      clearTimeout(timer);
      if (e.buttons) return;
      const r = c.getBoundingClientRect();
      const x = (e.clientX - r.left) / r.width, y = (e.clientY - r.top) / r.height;
      timer = setTimeout(() => send(x, y), rest);
    });
    c.addEventListener("pointerdown", () => clearTimeout(timer));
    c.addEventListener("pointerleave", () => { clearTimeout(timer); send(-1, -1); });
  };
  // Ready: every building and ground node holds its loaded mesh and two frames went by since.
  const drawn = () => {
    const refs = window.__viserMutable && window.__viserMutable.nodeRefFromName;
    if (!refs) return false;
    const names = Object.keys(refs).filter((n) => n.startsWith("/buildings/") || n === "/ground");
    return names.length > 0 && names.every((n) => {
      const node = refs[n] && (refs[n].current ?? refs[n]);
      let mesh = false;
      if (node && node.traverse) node.traverse((o) => { mesh = mesh || !!o.isMesh; });
      return mesh;
    });
  };
  const ready = (frames) => {
    if (frames === 0 && !drawn() && performance.now() - t0 < readyMax) { requestAnimationFrame(() => ready(0)); return; }
    if (frames < 2) { requestAnimationFrame(() => ready(frames + 1)); return; }
    if (window.__viserMutable && window.__viserMutable.sendMessage) send(-2, -2); else setTimeout(() => ready(2), 50);
  };
  attach();
  ready(0);
})();"""

SceneSource = Callable[[], tuple[Scene | None, Picker | None]]


def screen_ray(camera: viser.CameraHandle, u: float, v: float) -> tuple[np.ndarray, np.ndarray]:
    """World ray (origin, unit direction) through the point ``(u, v)`` of the view (0..1, top left)."""
    half = math.tan(camera.fov / 2)
    local = np.array([(2 * u - 1) * half * camera.aspect, (2 * v - 1) * half, 1.0])
    direction = tf.SO3(np.asarray(camera.wxyz)).as_matrix() @ local  # OpenCV camera frame
    return np.asarray(camera.position, float), direction / np.linalg.norm(direction)


def caption(scene: Scene, index: int) -> str:
    """``"Le Millefiori · 45 m"``; a landmark's member also names its landmark."""
    s = scene.structures[index]
    name = structure_name(scene, index)
    part = f" (landmark {s.group})" if s.group and s.group != name else ""
    return f"{name}{part} · {s.height_m:.0f} m"


class Hover:
    """The hover label of one tab."""

    def __init__(self, client: viser.ClientHandle, source: SceneSource, on_ready: Callable[[], None]):
        self.client = client
        self.source = source
        self._on_ready: Callable[[], None] | None = on_ready  # called once, when the tab drew the scene
        self._ready_lock = threading.Lock()
        self.shown: str | None = None  # the caption on screen, for tests and tools
        self.label: viser.LabelHandle | None = None
        self.probe = client.gui.add_vector2("pointer", OFF, visible=False)
        self.probe.on_update(self._moved)
        client._websock_connection.queue_message(  # viser internals: see the module docstring
            RunJavascriptMessage(_SCRIPT % {"uuid": self.probe._impl.uuid, "rest": REST_MS,
                                            "ready_max": READY_MAX_MS}))

    def _moved(self, event: viser.GuiEvent) -> None:
        with errors_to(self.client):
            u, v = self.probe.value
            with self._ready_lock:
                ready, self._on_ready = self._on_ready, None
            if ready is not None:  # the first report, whatever it says, means the page is up
                ready()
            scene, picker = self.source()
            index = None
            if scene is not None and picker is not None and 0 <= u <= 1 and 0 <= v <= 1:
                index = picker.pick(*screen_ray(self.client.camera, u, v))
            self._show(scene, index)

    def _show(self, scene: Scene | None, index: int | None) -> None:
        if scene is None or index is None:
            if self.label is not None:
                self.label.visible = False
            self.shown = None
            return
        s = scene.structures[index]
        c = s.footprint.centroid
        text = caption(scene, index)
        position = (c.x, c.y, s.height_m + 2.0)
        if self.label is None:
            self.label = self.client.scene.add_label("/hover", text, position=position,
                                                     anchor="bottom-center")
        else:
            self.label.text = text
            self.label.position = position
            self.label.visible = True
        self.shown = text
