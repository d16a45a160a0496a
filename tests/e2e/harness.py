"""Drive the studio in a real headless Chromium (Debian's, no Playwright browser download).

Used by the e2e tests and the README screenshot script: start a :class:`Studio` on a free
loopback port, open it in a page, wait until the scene is there, and click world points by
projecting them through the browser camera the studio reports.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser
import viser.transforms as tf
from playwright.sync_api import Browser, Page, Playwright
from playwright.sync_api import Error as PlaywrightError

from app.studio.scene import aim
from app.studio.server import Studio

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1280, "height": 720}
TIMINGS: dict[str, float] = {}  # name -> seconds, reported at the end of an e2e run

# Runs in every page before viser's client: notes when the scene is on screen, that is the
# animation frame after the first frame in which three.js drew every building node and the
# start view (each mesh's onAfterRender says it was drawn, not merely in the scene tree).
_DRAWN_SCRIPT = """(() => {
  const seen = window.__flybyScene = {shownAt: null, longTasks: []};
  try {  // the page's own timeline, for the benchmark: main-thread tasks over 50 ms
    new PerformanceObserver((l) => { for (const e of l.getEntries()) seen.longTasks.push([e.startTime, e.duration]); })
      .observe({type: "longtask", buffered: true});
  } catch (e) { /* no long-task timing in this browser */ }
  const wanted = (m) => Object.keys(m.nodeRefFromName || {})
    .filter((n) => n.startsWith("/buildings/") || n === "/views/start");
  const install = () => {
    const m = window.__viserMutable;
    if (!m || !m.scene) { setTimeout(install, 10); return; }
    let drawn = new Set();
    const before = m.scene.onBeforeRender, after = m.scene.onAfterRender;
    m.scene.onBeforeRender = function (...args) {
      drawn = new Set();
      for (const name of wanted(m)) {
        const ref = m.nodeRefFromName[name], node = ref && (ref.current ?? ref);
        if (!node || !node.traverse) continue;
        node.traverse((o) => {
          if (!o.isMesh || o.__flybyNode !== undefined) return;
          o.__flybyNode = name;
          const prev = o.onAfterRender;
          o.onAfterRender = function (...a) { drawn.add(this.__flybyNode); return prev.apply(this, a); };
        });
      }
      return before.apply(this, args);
    };
    m.scene.onAfterRender = function (...args) {
      const names = wanted(m);
      if (seen.shownAt === null && names.includes("/views/start") && names.length > 1 &&
          names.every((n) => drawn.has(n)))
        requestAnimationFrame(() => { if (seen.shownAt === null) seen.shownAt = performance.now(); });
      return after.apply(this, args);
    };
  };
  install();
})();"""


def launch(pw: Playwright) -> Browser:
    return pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)


def wait_for(predicate: Callable[[], object], timeout_s: float, what: str, step_s: float = 0.05):
    """Poll ``predicate`` until it returns something truthy; AssertionError naming ``what``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(step_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def has_node(page: Page, name: str) -> bool:
    """Whether the browser's scene tree holds a node called ``name``."""
    return page.evaluate(
        "n => { const m = window.__viserMutable; return !!(m && m.nodeRefFromName && m.nodeRefFromName[n]); }",
        name)


def label_text(page: Page, name: str) -> str | None:
    """Text of the label node ``name`` as the browser shows it (None if absent or hidden)."""
    return page.evaluate(
        "n => { const e = window.__viserSceneTree.getState()[n];"
        " return e && e.effectiveVisibility ? e.message.props.text : null; }", name)

_POINTS_SCRIPT = """n => {
  const refs = window.__viserMutable.nodeRefFromName, ref = (k) => refs[k] && (refs[k].current ?? refs[k]);
  const root = ref(n), base = ref("");  // viser's root node turns its +z up into three.js's +y up
  if (!root || !root.traverse || !base) return null;
  base.updateWorldMatrix(true, true);
  const b = base.matrixWorld.elements;  // rigid: world -> scene frame is its transpose
  const out = {mesh: [], colour: [], line: []};
  const put = (m, x, y, z, into) => {
    const e = m.matrixWorld.elements;
    const wx = e[0] * x + e[4] * y + e[8] * z + e[12] - b[12], wy = e[1] * x + e[5] * y + e[9] * z + e[13] - b[13],
          wz = e[2] * x + e[6] * y + e[10] * z + e[14] - b[14];
    into.push(b[0] * wx + b[1] * wy + b[2] * wz, b[4] * wx + b[5] * wy + b[6] * wz, b[8] * wx + b[9] * wy + b[10] * wz);
  };
  root.traverse((m) => {
    const g = m.geometry;
    if (!m.isMesh || !g || !g.attributes) return;
    const a = g.attributes, start = a.instanceStart, end = a.instanceEnd;
    if (start && end) {  // fat line segments
      for (let i = 0; i < start.count; i++) {
        put(m, start.getX(i), start.getY(i), start.getZ(i), out.line);
        put(m, end.getX(i), end.getY(i), end.getZ(i), out.line); }
    } else if (a.position) {
      for (let i = 0; i < a.position.count; i++) put(m, a.position.getX(i), a.position.getY(i), a.position.getZ(i), out.mesh);
      if (a.color) for (let i = 0; i < a.color.count; i++) out.colour.push(a.color.getX(i), a.color.getY(i), a.color.getZ(i));
    }
  });
  return out;
}"""


class Session:
    """One browser tab on a studio, with the studio's handle for that tab."""

    def __init__(self, studio: Studio, browser: Browser, *, timeout_s: float = 120.0):
        known = set(studio.server.get_clients())
        self.studio = studio
        self.context = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
        self.context.add_init_script(script=_DRAWN_SCRIPT)
        self.page = self.context.new_page()
        t0 = time.time()
        self.page.goto(f"http://127.0.0.1:{studio.port}/", wait_until="domcontentloaded")
        self.client: viser.ClientHandle = wait_for(
            lambda: next((c for i, c in studio.server.get_clients().items() if i not in known), None),
            timeout_s, "the page to connect")
        wait_for(lambda: self.client.camera.update_timestamp, timeout_s, "the first camera report")
        self.page.wait_for_function("() => !document.body.innerText.includes('Connecting')",
                                    timeout=timeout_s * 1000)
        shown = self.page.wait_for_function(
            "() => window.__flybyScene.shownAt !== null && performance.timeOrigin + window.__flybyScene.shownAt",
            timeout=timeout_s * 1000).json_value()
        # by the page's clock (the same wall clock): Playwright's own polling is not counted
        self.scene_visible_s = shown / 1000 - t0
        # the same moment on the page's own clock (from navigation start), and its long tasks until then
        self.page_timeline: dict = self.page.evaluate(
            "() => { const s = window.__flybyScene, t = s.longTasks.filter(([a]) => a < s.shownAt);"
            " return {shown_ms: s.shownAt, long_ms: t.reduce((a, [, d]) => a + d, 0), long_n: t.length}; }")
        # the tab's own panels come once it has drawn the scene (Studio._connected)
        wait_for(lambda: self.client.client_id in studio.previews, timeout_s, "the tab's preview")
        self.dismiss_notifications()

    def close(self) -> None:
        self.context.close()

    def dismiss_notifications(self) -> None:
        """Close toasts (the software-WebGL one swallows clicks in the top left)."""
        buttons = self.page.locator(".mantine-Notification-root button")
        for _ in range(10):
            if buttons.count() == 0:
                return
            with contextlib.suppress(PlaywrightError):  # a toast that closed itself meanwhile
                buttons.first.click(timeout=5000)
            time.sleep(0.3)

    def aim(self, position, look_at, settle_s: float = 1.0) -> None:
        """Point this tab's camera and wait until the browser reports the new pose."""
        self.page.bring_to_front()  # hidden tabs do not render, so they report no camera
        cam = self.client.camera
        if np.allclose(cam.position, position, atol=1e-3) and np.allclose(cam.look_at, look_at, atol=1e-3):
            return  # already there: the browser would report nothing new
        stamp = cam.update_timestamp
        aim(self.client, np.asarray(position, float), np.asarray(look_at, float), 1e5)
        wait_for(lambda: self.client.camera.update_timestamp > stamp, 30, "the camera to move")
        time.sleep(settle_s)

    def pixel(self, world) -> tuple[float, float]:
        """Page coordinates of a world point, through the camera the browser reports."""
        cam = self.client.camera
        pc = tf.SO3(cam.wxyz).as_matrix().T @ (np.asarray(world, float) - cam.position)
        assert pc[2] > 0, "point is behind the camera"
        # The canvas's page size, not cam.image_width/height: under load viser renders (and
        # reports) fewer pixels than the canvas shows.
        box = self.page.locator("canvas").first.bounding_box()
        f = (box["height"] / 2) / np.tan(cam.fov / 2)
        return (box["x"] + box["width"] / 2 + f * pc[0] / pc[2],
                box["y"] + box["height"] / 2 + f * pc[1] / pc[2])

    def click_world(self, world) -> None:
        x, y = self.pixel(world)
        self.page.mouse.click(x, y)
        time.sleep(0.35)  # clicks closer together get dropped by the client

    def click_until(self, world, done: Callable[[], object], what: str, tries: int = 3,
                    wait_s: float = 8.0) -> None:
        """Click a world point until ``done()``: under heavy load the client can drop a click."""
        for attempt in range(tries):
            self.click_world(world)
            try:
                wait_for(done, wait_s, what)
                return
            except AssertionError:
                if attempt == tries - 1:
                    raise

    def drag_world(self, start, end, steps: int = 15) -> None:
        """Drag with the mouse from one world point to another, at a pace a loaded page follows.

        The gizmo is picked on the frame rendered after the pointer arrives, so the pointer
        hovers before pressing, and moves in steps that each get a frame.
        """
        x0, y0 = self.pixel(start)
        x1, y1 = self.pixel(end)
        self.page.mouse.move(x0, y0)
        time.sleep(0.3)
        self.page.mouse.down()
        time.sleep(0.2)
        for f in np.linspace(0.0, 1.0, steps + 1)[1:]:
            self.page.mouse.move(x0 + f * (x1 - x0), y0 + f * (y1 - y0))
            time.sleep(0.03)
        self.page.mouse.up()

    def node_position(self, name: str) -> list[float] | None:
        """Position of a scene node as the browser holds it (None if it is not there)."""
        return self.page.evaluate(
            "n => { const r = window.__viserMutable.nodeRefFromName[n]; const o = r && (r.current ?? r);"
            " return o && o.position ? o.position.toArray() : null; }", name)

    def node_points(self, name: str) -> dict[str, np.ndarray] | None:
        """World points the browser holds under node ``name``: ``"mesh"`` (N,3) vertices of its
        meshes, ``"colour"`` (N,3) their vertex colours, ``"line"`` (M,3) ends of its line
        segments; None while the node is not there."""
        got = self.page.evaluate(_POINTS_SCRIPT, name)
        if got is None:
            return None
        return {k: np.asarray(v, float).reshape(-1, 3) for k, v in got.items()}

    def wait_text(self, text: str, timeout_s: float = 30.0) -> None:
        """Wait until ``text`` shows anywhere in the page (panel, notification)."""
        self.page.get_by_text(text, exact=False).first.wait_for(timeout=timeout_s * 1000)

    def text_input(self, label: str):
        """The text box of the panel labelled ``label``."""
        return self.page.locator(f"xpath=//*[normalize-space(text())='{label}']/following::input[1]")

    def upload_input(self, label: str):
        """The file input of the upload button ``label`` (viser puts it just before the button)."""
        return self.page.locator(
            f"xpath=//button[normalize-space()='{label}']/preceding-sibling::input[@type='file']")

    def button(self, name: str):
        return self.page.get_by_role("button", name=name, exact=True)

    def body_text(self) -> str:
        return self.page.inner_text("body")

    def screenshot(self, path: Path) -> None:
        self.page.screenshot(path=str(path), timeout=90_000)
