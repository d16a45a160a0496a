"""The public API: ``from planner import ...`` names resolve, and the README's example runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import planner

ROOT = Path(__file__).resolve().parents[1]


def test_every_public_name_resolves():
    for name in planner.__all__:
        assert getattr(planner, name) is not None, name
    assert {"load_scene", "save_scene", "plan", "Planner", "PlanResult", "compute_field", "plan_moves",
            "solve_set_tsp", "compute_flight", "mission_files"} <= set(planner.__all__)


def test_an_unknown_name_is_an_attribute_error():
    try:
        planner.no_such_thing  # noqa: B018
    except AttributeError as exc:
        assert "no_such_thing" in str(exc)
    else:
        raise AssertionError("planner.no_such_thing resolved")


def test_the_readme_example_writes_a_plan_file(tmp_path, monkeypatch):
    readme = (ROOT / "README.md").read_text()
    section = readme[readme.index("## Python API"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    code = code.replace('"scenes/', f'"{ROOT}/scenes/')
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    written = json.loads((tmp_path / "mission.plan").read_text())
    items = written["mission"]["items"]
    assert written["fileType"] == "Plan" and len(items) > 10
