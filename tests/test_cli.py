"""The ``flyby`` command line itself: its commands, and that it loads only what a command needs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from app.cli.main import COMMANDS, build_parser, main

REPO = Path(__file__).resolve().parents[1]
LIBRARIES = ("numpy", "scipy", "shapely", "cv2", "trimesh", "planner.scene", "viser", "pymavlink")
STAGES = ("planner.pipeline", "planner.shots", "trimesh", "scipy.ndimage", "cv2", "pymavlink")


def _run_in_a_process(argv: list[str], watched: tuple[str, ...]) -> tuple[int, str, list[str]]:
    """Exit status, stderr and which of ``watched`` were imported, of ``flyby ARGV`` in a fresh process."""
    probe = ("import json, sys\nfrom app.cli.main import main\n"
             f"try:\n    code = main({argv!r})\nexcept SystemExit as exc:\n    code = exc.code\n"
             f"print(json.dumps([code, [m for m in {watched!r} if m in sys.modules]]))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=60)
    code, loaded = json.loads(done.stdout.strip().splitlines()[-1])
    return code, done.stderr, loaded


@pytest.mark.parametrize("argv", [["--help"], ["studio", "--help"], ["nonsense"]])
def test_help_and_a_mistyped_command_load_no_library(argv):
    code, err, loaded = _run_in_a_process(argv, LIBRARIES)
    assert loaded == [], f"flyby {' '.join(argv)} imported {loaded}"
    assert code == (2 if argv == ["nonsense"] else 0)
    assert argv != ["nonsense"] or "invalid choice: 'nonsense'" in err


@pytest.mark.parametrize("argv", [["plan", "--help"], ["plan", "missing.geojson"], ["review", "--help"],
                                  ["review", "missing_plan"], ["render", "--help"], ["render", "missing_plan"],
                                  ["field", "--help"], ["upload", "--help"]])
def test_a_commands_help_and_an_unreadable_input_load_no_planning_stage(argv, tmp_path):
    argv = [str(tmp_path / a) if a.startswith("missing") else a for a in argv]
    code, err, loaded = _run_in_a_process(argv, STAGES)
    assert loaded == [], f"flyby {' '.join(argv)} imported {loaded}"
    assert code == (2 if "--help" not in argv else 0)
    assert "--help" in argv or err.startswith("error: ") and "missing" in err


def test_the_help_lists_every_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for name, (_, help_text) in COMMANDS.items():
        assert name in out and help_text.split()[0] in out


def test_every_command_has_its_own_options():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMANDS)
    for name, command in sub.choices.items():
        assert command.description, f"flyby {name} has no description"
        assert command.get_default("handler") or name == "scene", f"flyby {name} has no handler"
    assert "--landmarks" in sub.choices["plan"].format_help()
