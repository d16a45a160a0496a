"""``flyby render PLAN_DIR``: the planned flight as a video through the drone camera."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from app.cli.review import planned_scene, read_plan, scene_path
from planner import load_scene


def register(p: argparse.ArgumentParser) -> None:
    p.description = ("Render a plan folder written by `flyby plan` as a preview video: the drone "
                     "camera's picture (as in the studio) at every frame of the timed flight, with the landmark "
                     "filmed and the time written in. H.264 when PyAV is installed, else MPEG-4 part 2.")
    p.add_argument("plan_dir", metavar="PLAN_DIR", help="a folder holding plan.json")
    p.add_argument("--out", metavar="FILE.mp4", help="the video to write (default: PLAN_DIR/preview.mp4)")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    p.add_argument("--width", type=int, default=1280, help="frame width in pixels (default 1280; "
                   "the height follows the camera's aspect)")
    p.add_argument("--scene", metavar="SCENE", help="the scene file (default: plan.json's scene_file)")
    p.add_argument("--no-overlay", action="store_true", help="leave out the landmark name and time")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    folder = Path(args.plan_dir)
    doc = read_plan(folder)  # a wrong folder is told before the renderer loads
    from planner.shots.video import Timeline, render_video

    timeline = Timeline.from_plan(doc["trajectory"])
    scene = planned_scene(load_scene(scene_path(doc, args.scene, folder)), doc)
    out = Path(args.out) if args.out else folder / "preview.mp4"
    bar = None if args.quiet else _Bar()
    info = render_video(scene, timeline, out, fps=args.fps, width=args.width,
                        overlay=not args.no_overlay, progress=bar)
    if bar:
        bar.finish()
    print(f"wrote {info.path}: {info.frames} frames, {info.width}x{info.height} at {info.fps:g} fps, "
          f"{info.codec.upper()}, {timeline.duration_s:.1f} s of flight")
    return 0


class _Bar:
    """A progress bar on stderr with the time taken and left (one line per tenth when not a tty)."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()
        self.shown = -1

    def __call__(self, fraction: float) -> None:
        spent = time.perf_counter() - self.t0
        left = spent / fraction - spent if fraction > 0 else float("nan")
        bar = "#" * int(30 * fraction) + "-" * (30 - int(30 * fraction))
        line = f"[{bar}] {fraction:4.0%}  {spent:5.0f} s, {left:4.0f} s left"
        if self.tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        elif int(fraction * 10) > self.shown:
            self.shown = int(fraction * 10)
            print(line, file=sys.stderr, flush=True)

    def finish(self) -> None:
        if self.tty:
            print(file=sys.stderr)
