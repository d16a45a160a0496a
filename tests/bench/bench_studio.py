"""Benchmark of the studio in headless Chromium (software WebGL): page open, and Plan flight.

Run: ``python -m tests.bench.bench_studio [--repeat N] [SCENE ...]``. Targets (issue 11), on a
quiet machine: Sea World visible in <= 1.5 s, London in <= 3 s; Plan flight -> summary <= 3 s
cold for Sea World. Each row opens a fresh Chromium, as each e2e module does, so shaders and
the client script start cold. "Visible" is the e2e harness's own measure (the frame after every
building node and the start view were drawn). On a shared machine the wall time says little, so
the row adds the page's own clock at that moment ("page ms", from navigation start) and its
main-thread long tasks until then (total ms / count), steadier than the wall time, the CPU
seconds Chromium's page (renderer) and GPU (SwiftShader) processes spent until the tab's panels
were up, and the load average. The plan columns time a click on "Plan flight", with caches that
were empty when the studio started, until the summary
is in the page, and the planner's own part of it: the rest is the studio's (drawing the result,
the page applying it); "chr cpu s" is the CPU Chromium (all its processes) spent meanwhile, the
share of the two cores the planner did not have. Each row is one of two studios ("fields"):
"plan", Plan flight computes every stage (the studio's field warmer off), clicked as soon as the
tab's panels are up; "warm", the studio computes the landmarks' fields in the background once
the tab has drawn the scene (app.studio.warm), and the click comes when they are done, "wait s"
after the tab had drawn the scene: the pause a user must take for Plan flight to find them all.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

SCENES = Path(__file__).resolve().parents[2] / "scenes"
DEFAULT = ("sea_world", "london")


def chromium_cpu_s() -> dict[str, float]:
    """CPU seconds of this process's descendants by Chromium process type (Linux /proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    procs: dict[int, tuple[int, str, float]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            args = Path(f"/proc/{entry}/cmdline").read_text().replace("\0", " ").split()
        except OSError:  # ended meanwhile
            continue
        kind = next((a.split("=", 1)[1] for a in args if a.startswith("--type=")), "browser")
        procs[int(entry)] = (int(stat[1]), kind, (int(stat[11]) + int(stat[12])) / tick)
    totals: dict[str, float] = {}
    parents = [os.getpid()]
    while parents:
        parent = parents.pop()
        for pid, (ppid, kind, cpu) in procs.items():
            if ppid == parent:
                totals[kind] = totals.get(kind, 0.0) + cpu
                parents.append(pid)
    return totals


_SUMMARY_SCRIPT = """() => { window.__flybySummary = null; const look = () => {
  if (document.body.innerText.includes("Flight:")) window.__flybySummary = performance.timeOrigin + performance.now();
  else setTimeout(look, 10); }; look(); }"""


def plan_cold(session) -> tuple[float, float, float]:
    """Seconds from a click on "Plan flight" (caches empty when the studio started) to the
    summary in the page, the planner's own seconds of it, and Chromium's CPU seconds meanwhile."""
    from tests.e2e.harness import wait_for

    studio = session.studio
    planner_s: list[float] = []
    plan = studio.planner.plan

    def timed(*args, **kwargs):
        t = time.perf_counter()
        try:
            return plan(*args, **kwargs)
        finally:
            planner_s.append(time.perf_counter() - t)

    studio.planner.plan = timed
    session.page.evaluate(_SUMMARY_SCRIPT)
    cpu0 = sum(chromium_cpu_s().values())
    t0 = time.time()
    session.button("Plan flight").click()
    shown = wait_for(lambda: session.page.evaluate("() => window.__flybySummary"), 600, "the summary")
    cpu = sum(chromium_cpu_s().values()) - cpu0
    wait_for(lambda: studio.filmed is not None, 600, "the shots")
    return shown / 1000 - t0, planner_s[-1], cpu


def _mark_ready_and_warmed(studio) -> dict[str, float]:
    """Times (perf_counter) when the first tab had drawn the scene, and when the warmer last
    finished a field: the pause a user needs for Plan flight to find every field warmed."""
    marks: dict[str, float] = {}
    add_panels, compute = studio._add_panels, studio.warmer._compute

    def ready(client):
        marks.setdefault("ready", time.perf_counter())
        return add_panels(client)

    def warmed(scene, name):
        try:
            return compute(scene, name)
        finally:
            marks["warmed"] = time.perf_counter()

    studio._add_panels, studio.warmer._compute = ready, warmed
    return marks


def run(names: list[str], repeat: int, plan: bool, variants: tuple[bool, ...]) -> None:
    from playwright.sync_api import sync_playwright

    from app.studio.server import Studio
    from planner.cache import flush_writes
    from planner.io import load_scene
    from tests.e2e.harness import Session, launch, wait_for

    header = (f"{'scene':12} {'bldg':>5} {'fields':>6} {'visible s':>9} {'page ms':>7} {'long ms':>10} "
              f"{'page cpu s':>10} {'gpu cpu s':>9} {'wait s':>6} {'plan s':>6} {'planner s':>9} {'chr cpu s':>9} {'load':>9}")
    print(header)
    print("-" * len(header))
    for _ in range(repeat):
        for name in names:
            scene = load_scene(SCENES / f"{name}.geojson")
            for warm in variants:
                with tempfile.TemporaryDirectory(prefix="flyby-bench-cold-") as cold:
                    os.environ["FLYBY_CACHE_DIR"] = cold  # empty caches as the studio starts
                    studio = Studio(scene, host="127.0.0.1", port=0, warm_fields=warm)
                    marks = _mark_ready_and_warmed(studio)
                    try:
                        with sync_playwright() as pw:
                            browser = launch(pw)
                            load0 = os.getloadavg()[0]
                            before = chromium_cpu_s()
                            session = Session(studio, browser)
                            after = chromium_cpu_s()
                            cpu = {k: after.get(k, 0.0) - before.get(k, 0.0) for k in after}
                            if warm:  # the user's pause after the page is up that warming needs
                                wait_for(studio.warmer.idle, 600, "the fields to be warmed")
                            wait = f"{marks['warmed'] - marks['ready']:5.2f}" if warm else "-"
                            plan_s, planner_s, chrome_s = plan_cold(session) if plan else (float("nan"),) * 3
                            tl = session.page_timeline
                            print(f"{name:12} {len(scene.structures):5d} {'warm' if warm else 'plan':>6} "
                                  f"{session.scene_visible_s:9.2f} {tl['shown_ms']:7.0f} {tl['long_ms']:6.0f}/{tl['long_n']:<3d} "
                                  f"{cpu.get('renderer', 0.0):10.2f} {cpu.get('gpu-process', 0.0):9.2f} {wait:>6} "
                                  f"{plan_s:6.2f} {planner_s:9.2f} {chrome_s:9.2f} {load0:4.1f}-{os.getloadavg()[0]:<4.1f}", flush=True)
                            session.close()
                            browser.close()
                    finally:
                        studio.stop()
                        flush_writes()  # the background writer still fills the folder about to go


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="*", default=list(DEFAULT), help="sample scene names")
    parser.add_argument("--repeat", type=int, default=1, help="rows per scene")
    parser.add_argument("--no-plan", action="store_true", help="page open only")
    parser.add_argument("--fields", choices=("both", "plan", "warm"), default="both",
                        help="plan: Plan flight computes the fields; warm: the studio computes them in the "
                             "background from the moment the scene is open (app.studio.warm); both: a row each")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="flyby-bench-studio-") as tmp:
        os.environ["FLYBY_STATE_DIR"] = str(Path(tmp) / "state")  # never the user's project
        variants = {"both": (False, True), "plan": (False,), "warm": (True,)}[args.fields]
        run(args.scenes, args.repeat, not args.no_plan, variants)


if __name__ == "__main__":
    main()
