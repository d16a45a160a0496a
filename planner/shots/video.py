"""A preview video of a planned flight, seen through the drone camera (issue 11).

Frames are pictures of :class:`~planner.shots.picture.DronePicture`, the studio's drone camera,
at poses interpolated from the timed trajectory at the video's frame times. H.264 is written
through PyAV (FFmpeg's libx264) when it is installed, else MPEG-4 part 2 through OpenCV, which
every installation can write. Frames are painted in worker processes while the parent encodes,
because painting a dense city is what takes the time. The file appears whole or not at all.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from planner.errors import RequestError
from planner.scene import Pose, Scene, wrap_heading
from planner.shots.picture import DronePicture

Progress = Callable[[float], None]
_CHUNK = 16  # frames a worker paints per task: large enough to amortise the pickling


@dataclass(frozen=True)
class Timeline:
    """The flight to film: samples of a timed trajectory (plan.json's ``trajectory``)."""

    t_s: np.ndarray  # (N,) non-decreasing
    positions_m: np.ndarray  # (N, 3)
    heading_deg: np.ndarray
    tilt_deg: np.ndarray
    segment: np.ndarray  # (N,) "transition" or "move:NAME"

    @classmethod
    def from_plan(cls, trajectory: dict) -> Timeline:
        """From plan.json's ``trajectory``; a RequestError says what is wrong with it."""
        try:
            t, pos, heading, tilt = (np.asarray(trajectory[k], float)
                                     for k in ("t_s", "positions_m", "heading_deg", "tilt_deg"))
            segment = np.asarray(trajectory["segment"], str)
            ok = pos.ndim == 2 and pos.shape[1] == 3 and len(pos) >= 2 and \
                all(a.shape == (len(pos),) for a in (t, heading, tilt, segment))
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok or not (np.isfinite(pos).all() and np.isfinite(t).all()) or np.any(np.diff(t) < 0) \
                or t[-1] <= t[0]:
            raise RequestError("plan.json: the trajectory needs N >= 2 positions (x, y, z) with N "
                               "headings, tilts, segments and increasing times t_s")
        return cls(t - t[0], pos, heading, tilt, segment)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def frame_times(self, fps: float) -> np.ndarray:
        """Times of the frames of a video at ``fps``: 0, 1/fps, ... up to the end of the flight."""
        return np.arange(math.floor(self.duration_s * fps + 1e-9) + 1) / fps

    def poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (F, 3), headings and tilts at ``times``: linear in time, headings unwrapped."""
        pos = np.column_stack([np.interp(times, self.t_s, self.positions_m[:, k]) for k in range(3)])
        heading = wrap_heading(np.interp(times, self.t_s, np.unwrap(self.heading_deg, period=360.0)))
        return pos, np.atleast_1d(heading), np.interp(times, self.t_s, self.tilt_deg)

    def captions(self, times: np.ndarray) -> list[str]:
        """What the overlay names at each time: the landmark filmed, or the one flown to next."""
        k = np.clip(np.searchsorted(self.t_s, times, side="right") - 1, 0, len(self.t_s) - 1)
        names = [s.removeprefix("move:") if s.startswith("move:") else "" for s in self.segment.tolist()]
        upcoming = [""] * len(names)
        for i in range(len(names) - 2, -1, -1):
            upcoming[i] = names[i + 1] or upcoming[i + 1]
        return [names[i] or (f"to {upcoming[i]}" if upcoming[i] else "") for i in k.tolist()]


@dataclass(frozen=True)
class VideoInfo:
    """What was written: the frame count and codec, for the caller's message."""

    path: Path
    frames: int
    fps: float
    width: int
    height: int
    codec: str  # "h264" or "mpeg4"
    cpu_s: float  # CPU seconds of painting and encoding, over every process


def render_video(scene: Scene, timeline: Timeline, path: str | os.PathLike[str], *, fps: float = 30.0,
                 width: int = 1280, overlay: bool = True, workers: int | None = None,
                 progress: Progress | None = None) -> VideoInfo:
    """Write the flight as seen by the drone camera to ``path`` (.mp4), ``progress`` in [0, 1].

    ``workers`` processes paint the frames (default: one per core, at most two; 1 paints here).
    """
    if not (math.isfinite(fps) and 1 <= fps <= 120):
        raise RequestError(f"--fps {fps:g}: give a frame rate between 1 and 120")
    if not 64 <= width <= 3840:
        raise RequestError(f"--width {width}: give a width between 64 and 3840 pixels")
    target = Path(path)
    if target.suffix.lower() != ".mp4":
        raise RequestError(f"{target}: the preview video is written as .mp4")
    width -= width % 2  # H.264 in 4:2:0 needs even sizes
    height = round(width / scene.settings.camera.aspect / 2) * 2
    times = timeline.frame_times(fps)
    report = progress or (lambda fraction: None)
    partial = target.with_name(f".{target.stem}.partial.mp4")
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        start, painters = time.process_time(), []
        with _Encoder(partial, fps, width, height) as encoder:
            for n, frame in enumerate(paint_frames(scene, timeline, times, width, height, overlay, workers,
                                                   painters), 1):
                encoder.write(frame)
                if n % _CHUNK == 0 or n == len(times):
                    report(n / len(times))
        cpu_s = time.process_time() - start + sum(painters)
        os.replace(partial, target)
    finally:
        partial.unlink(missing_ok=True)
    return VideoInfo(target, len(times), fps, width, height, encoder.codec, cpu_s)


def paint_frames(scene: Scene, timeline: Timeline, times: np.ndarray, width: int, height: int,
                 overlay: bool, workers: int | None, spent: list[float] | None = None) -> Iterator[np.ndarray]:
    """RGB frames in order, painted here or by worker processes in chunks.

    The workers' CPU seconds are appended to ``spent`` (this process's own are its own to measure).
    """
    spent = [] if spent is None else spent
    pos, heading, tilt = timeline.poses(times)
    captions = timeline.captions(times) if overlay else [""] * len(times)
    stamps = [_clock(t) + " / " + _clock(timeline.duration_s) for t in times] if overlay else captions
    jobs = [(pos[i:i + _CHUNK], heading[i:i + _CHUNK], tilt[i:i + _CHUNK], captions[i:i + _CHUNK],
             stamps[i:i + _CHUNK]) for i in range(0, len(times), _CHUNK)]
    n = workers or min(2, os.cpu_count() or 1)
    if n <= 1 or len(jobs) < 2:
        _start_painter(scene, width, height)
        for job in jobs:
            yield from _paint(job)[0]
        return
    methods = multiprocessing.get_all_start_methods()
    context = multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")
    with context.Pool(n, initializer=_start_painter, initargs=(scene, width, height)) as pool:
        pending: deque = deque()
        for job in jobs:  # a few chunks ahead of the encoder, never the whole video in memory
            pending.append(pool.apply_async(_paint, (job,)))
            if len(pending) > 2 * n:
                frames, cpu = pending.popleft().get()
                spent.append(cpu)
                yield from frames
        while pending:
            frames, cpu = pending.popleft().get()
            spent.append(cpu)
            yield from frames


_painter: tuple[DronePicture, int] | None = None  # this process's camera, made once per worker


def _start_painter(scene: Scene, width: int, height: int) -> None:
    global _painter
    _painter = (DronePicture(scene, width=width), height)


def _paint(job: tuple) -> tuple[list[np.ndarray], float]:
    """The frames of one chunk, and the CPU seconds they took."""
    start = time.process_time()
    camera, height = _painter
    frames = []
    for p, h, t, caption, stamp in zip(*job):
        img = camera.render(Pose(p, h, t), thirds=False)
        if img.shape[0] != height:
            img = cv2.resize(img, (img.shape[1], height), interpolation=cv2.INTER_AREA)
        if caption or stamp:
            _caption(img, caption, stamp)
        frames.append(img)
    return frames, time.process_time() - start


def _caption(img: np.ndarray, caption: str, stamp: str) -> None:
    """The landmark name bottom left and the time bottom right, white on a dark outline."""
    h, w = img.shape[:2]
    scale = max(w / 1280.0, 0.3)
    thick = max(1, round(2 * scale))
    font = cv2.FONT_HERSHEY_SIMPLEX
    margin = round(24 * scale)
    for text, right in ((caption, False), (stamp, True)):
        if not text:
            continue
        text = text.encode("ascii", "replace").decode()  # Hershey fonts draw ASCII only
        (tw, _), _ = cv2.getTextSize(text, font, scale, thick)
        org = (w - margin - tw if right else margin, h - margin)
        cv2.putText(img, text, org, font, scale, (20, 20, 20), thick + max(1, round(2 * scale)), cv2.LINE_AA)
        cv2.putText(img, text, org, font, scale, (255, 255, 255), thick, cv2.LINE_AA)


def _clock(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    return f"{m}:{s:02d}"


class _Encoder:
    """H.264 through PyAV where it is installed with libx264, else MPEG-4 part 2 through OpenCV."""

    def __init__(self, path: Path, fps: float, width: int, height: int):
        self.path, self.fps, self.size = path, fps, (width, height)
        self.codec = "h264" if _has_x264() else "mpeg4"

    def __enter__(self) -> _Encoder:
        w, h = self.size
        if self.codec == "h264":
            import av

            self._container = av.open(str(self.path), "w", format="mp4")
            self._stream = self._container.add_stream("libx264", rate=_rate(self.fps))
            self._stream.width, self._stream.height, self._stream.pix_fmt = w, h, "yuv420p"
            self._stream.options = {"preset": "superfast", "crf": "23"}  # encoding keeps pace with 2 painters
            self._frame = av.VideoFrame
        else:
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
            if not self._writer.isOpened():
                raise RequestError(f"{self.path}: OpenCV cannot write an MPEG-4 video here")
        return self

    def write(self, rgb: np.ndarray) -> None:
        if self.codec == "h264":
            for packet in self._stream.encode(self._frame.from_ndarray(rgb, format="rgb24")):
                self._container.mux(packet)
        else:
            self._writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))

    def __exit__(self, *exc: object) -> None:
        if self.codec == "h264":
            if exc[0] is None:
                for packet in self._stream.encode():
                    self._container.mux(packet)
            self._container.close()
        else:
            self._writer.release()


def _has_x264() -> bool:
    try:
        import av
    except ImportError:
        return False
    return "libx264" in av.codecs_available


def _rate(fps: float):
    from fractions import Fraction

    return Fraction(fps).limit_denominator(1001)
