"""``flyby render``: the preview video of a plan, read back with OpenCV frame by frame.

The plan is written by hand (a known trajectory around single_tower's landmark), so the frame
count, the poses at frame times and the pictures can be checked exactly against
:class:`~planner.shots.picture.DronePicture`, the studio's drone camera.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from planner import DronePicture, Pose, load_scene
from planner.shots import video
from planner.shots.video import Timeline, paint_frames, render_video

REPO = Path(__file__).resolve().parents[1]
SCENE = REPO / "scenes" / "single_tower.geojson"
TOWER = "Harbour Tower"
DURATION_S = 4.0


def orbit_plan(folder: Path) -> Path:
    """plan.json of a 4 s quarter orbit 150 m from the tower, looking at it, then turning away.

    Times are uneven (slow, then fast) so that the video's poses must come from ``t_s``.
    """
    scene = load_scene(SCENE)
    cx, cy = np.asarray(scene.landmark_footprint(TOWER).centroid.coords[0])
    u = np.linspace(0.0, 1.0, 81)
    angle = np.radians(200.0 + 90.0 * u)  # compass bearing from the tower to the drone
    pos = np.column_stack([cx + 150 * np.sin(angle), cy + 150 * np.cos(angle), np.full_like(u, 60.0)])
    heading = np.degrees(angle) - 180.0  # facing the tower
    segment = ["move:" + TOWER] * 60 + ["transition"] * 21
    heading[60:] += np.linspace(0.0, 180.0, 21)  # the transition turns away from the tower
    t = DURATION_S * u ** 2
    doc = {"landmarks": [TOWER], "scene_file": str(SCENE),
           "trajectory": {"positions_m": pos.tolist(), "heading_deg": heading.tolist(),
                          "tilt_deg": [-10.0] * len(u), "segment": segment, "t_s": t.tolist()}}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "plan.json").write_text(json.dumps(doc))
    return folder


def flyby_render(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "app.cli", "render", *args], cwd=REPO,
                          env=dict(os.environ), capture_output=True, text=True, timeout=600, check=False)


def read_video(path: Path) -> tuple[list[np.ndarray], float, str]:
    """RGB frames, frame rate and FourCC of a video file, decoded by OpenCV."""
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened(), f"OpenCV cannot open {path}"
    fps = cap.get(cv2.CAP_PROP_FPS)
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode(errors="replace")
    frames = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return frames, fps, fourcc


def red_share(img: np.ndarray) -> float:
    """Share of the picture in landmark red (walls shaded darker)."""
    r, g, b = (img[..., k].astype(int) for k in range(3))
    return float(np.mean((r > 120) & (r > 2 * g) & (r > 2 * b)))


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    folder = orbit_plan(tmp_path_factory.mktemp("render") / "plan")
    proc = flyby_render(str(folder), "--fps", "10", "--width", "320", "--no-overlay")
    return folder, proc


def test_render_writes_an_h264_video_of_every_frame_time(rendered):
    folder, proc = rendered
    assert proc.returncode == 0, proc.stderr
    path = folder / "preview.mp4"
    assert f"wrote {path}: 41 frames, 320x180 at 10 fps, H264" in proc.stdout
    assert "100%" in proc.stderr.splitlines()[-1]  # the progress bar reached its end
    frames, fps, fourcc = read_video(path)
    assert len(frames) == 41 and fps == pytest.approx(10.0) and fourcc in ("avc1", "h264")
    assert frames[0].shape == (180, 320, 3)
    assert [p.name for p in folder.iterdir() if p.name.startswith(".")] == []


def test_frames_are_the_drone_cameras_pictures_at_the_frame_times(rendered):
    folder, _ = rendered
    frames, _, _ = read_video(folder / "preview.mp4")
    doc = json.loads((folder / "plan.json").read_text())
    scene = load_scene(SCENE)
    camera = DronePicture(scene, width=320)
    timeline = Timeline.from_plan(doc["trajectory"])
    pos, heading, tilt = timeline.poses(np.arange(41) / 10.0)
    traj = doc["trajectory"]
    k = 60  # a sample at a known time: the frame there shows that sample's pose
    np.testing.assert_allclose(timeline.poses(np.array([traj["t_s"][k]]))[0][0], traj["positions_m"][k])
    for i in (0, 15, 25, 40):
        expected = camera.render(Pose(pos[i], heading[i], tilt[i]), thirds=False)
        assert np.abs(frames[i].astype(int) - expected).mean() < 4.0, i  # lossy coding only
    assert red_share(frames[5]) > 0.02  # filming the tower (landmark red) ...
    assert red_share(frames[40]) < 0.001  # ... and turned away from it at the end
    assert red_share(camera.render(Pose(pos[40], heading[40] + 180, tilt[40]))) > 0.02


def test_overlay_names_the_landmark_and_time(tmp_path):
    folder = orbit_plan(tmp_path / "plan")
    plain, with_text = tmp_path / "plain.mp4", tmp_path / "text.mp4"
    assert flyby_render(str(folder), "--fps", "2", "--width", "640", "--no-overlay", "--quiet",
                        "--out", str(plain)).returncode == 0
    proc = flyby_render(str(folder), "--fps", "2", "--width", "640", "--quiet", "--out", str(with_text))
    assert proc.returncode == 0 and proc.stderr == ""
    a, b = read_video(plain)[0], read_video(with_text)[0]
    assert len(a) == len(b) == 9
    diff = np.abs(a[1].astype(int) - b[1]).max(axis=2) > 60
    h, w = diff.shape
    assert diff[h * 3 // 4:, : w // 2].any() and diff[h * 3 // 4:, w // 2:].any()  # name, time
    assert not diff[: h // 2].any()  # nothing written over the picture itself


def test_two_painters_give_the_frames_of_one(tmp_path):
    folder = orbit_plan(tmp_path / "plan")
    timeline = Timeline.from_plan(json.loads((folder / "plan.json").read_text())["trajectory"])
    scene = load_scene(SCENE)
    times = timeline.frame_times(12.0)
    one = list(paint_frames(scene, timeline, times, 160, 90, True, 1))
    two = list(paint_frames(scene, timeline, times, 160, 90, True, 2))
    assert len(one) == len(two) == 49
    assert all(np.array_equal(x, y) for x, y in zip(one, two))  # same pictures, same order
    assert not np.array_equal(one[0], one[-1])


def test_without_pyav_the_video_is_mpeg4_part_2(tmp_path, monkeypatch):
    monkeypatch.setattr(video, "_has_x264", lambda: False)
    folder = orbit_plan(tmp_path / "plan")
    timeline = Timeline.from_plan(json.loads((folder / "plan.json").read_text())["trajectory"])
    info = render_video(load_scene(SCENE), timeline, tmp_path / "v.mp4", fps=5, width=320, workers=1)
    frames, fps, fourcc = read_video(info.path)
    assert info.codec == "mpeg4" and fourcc.lower() in ("mp4v", "fmp4") and len(frames) == info.frames == 21


@pytest.mark.parametrize("change, args, message", [
    ("no-plan", [], "no plan.json"),
    ("", ["--fps", "0"], "--fps 0: give a frame rate between 1 and 120"),
    ("", ["--width", "20"], "--width 20: give a width between 64 and 3840 pixels"),
    ("", ["--out", "x.avi"], "the preview video is written as .mp4"),
    ("no-times", [], "the trajectory needs N >= 2 positions"),
    ("unknown-landmark", [], 'unknown landmark "Atlantis"'),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, change, args, message):
    folder = orbit_plan(tmp_path / "plan")
    doc = json.loads((folder / "plan.json").read_text())
    if change == "no-plan":
        (folder / "plan.json").unlink()
    elif change == "no-times":
        doc["trajectory"]["t_s"] = [0.0] * len(doc["trajectory"]["t_s"])
    elif change == "unknown-landmark":
        doc["landmarks"] = ["Atlantis"]
    if change in ("no-times", "unknown-landmark"):
        (folder / "plan.json").write_text(json.dumps(doc))
    proc = flyby_render(str(folder), "--quiet", *[a if a != "x.avi" else str(tmp_path / a) for a in args])
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert message in lines[0]
    assert not (folder / "preview.mp4").exists() and not (tmp_path / "x.avi").exists()
    assert proc.stdout == ""


def test_frustum_culling_and_batched_roofs_leave_the_picture_unchanged(monkeypatch):
    """The painter skips prisms outside the view frustum: the pixels must be those of painting all."""
    scene = load_scene(REPO / "scenes" / "sea_world.geojson")
    camera = DronePicture(scene, width=480)
    rng = np.random.default_rng(7)
    x0, y0, x1, y1 = scene.extent
    poses = [Pose((rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(20, 120)), rng.uniform(-180, 180),
                  rng.uniform(-60, 0)) for _ in range(12)]
    culled = [camera.render(p) for p in poses]

    def everything_ahead(eye, rot):
        rel = camera.centres - eye
        dist = np.linalg.norm(rel, axis=1)
        keep = np.flatnonzero(rel @ rot[:, 2] + camera.radii > 0.5)
        return keep[np.argsort(-dist[keep], kind="stable")]

    monkeypatch.setattr(camera, "_visible", everything_ahead)
    for pose, picture in zip(poses, culled):
        assert np.array_equal(camera.render(pose), picture)
    assert sum(red_share(p) > 0.001 for p in culled) >= 2  # some views do show landmarks
