"""The import structure stays one-way: app above planner, later planner stages above earlier ones.

Imports are read with ``ast`` (every ``import`` in a file, also those inside functions and
``TYPE_CHECKING`` blocks: each is a dependency), so the test needs no module to be importable.
"""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Lowest first. A module belongs to the longest prefix listed; it may import only from its own
# rank or below.
PLANNER_LAYERS: tuple[tuple[str, ...], ...] = (
    ("planner.errors",),
    ("planner.terrain",),
    ("planner.scene",),
    ("planner.geodesy", "planner.cache"),
    ("planner.safety",),
    ("planner.io",),
    ("planner.field",),
    ("planner.shots",),
    ("planner.moves",),
    ("planner.chain",),
    ("planner.flight",),
    ("planner.export",),
    ("planner.missions",),
    ("planner.pipeline",),
    ("planner",),
)
APP_LAYERS: tuple[tuple[str, ...], ...] = (
    ("planner",),
    ("app.overview", "app.upload"),
    ("app.studio",),
    ("app.cli",),
    ("app",),
)


def module_files(root: Path, packages: tuple[str, ...]) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file under the given top-level packages."""
    found = {}
    for pkg in packages:
        for file in sorted((root / pkg).rglob("*.py")):
            parts = list(file.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = file
    return found


def imports_of(name: str, file: Path, known: set[str]) -> set[str]:
    """The project modules that ``file`` (module ``name``) imports, resolved to known modules."""
    tree = ast.parse(file.read_text(), filename=str(file))
    is_package = file.name == "__init__.py"
    targets: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            candidates = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                here = name.split(".") if is_package else name.split(".")[:-1]
                anchor = here[: len(here) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            candidates = [f"{base}.{alias.name}" for alias in node.names] + [base]
        else:
            continue
        for cand in candidates:
            while cand and cand not in known:
                cand = cand.rpartition(".")[0]
            if cand and cand != name:
                targets.add(cand)
                break
    return targets


def rank(module: str, layers: tuple[tuple[str, ...], ...]) -> int | None:
    best: tuple[int, int] | None = None  # (prefix length, rank)
    for level, prefixes in enumerate(layers):
        for prefix in prefixes:
            if module == prefix or module.startswith(prefix + "."):
                if best is None or len(prefix) > best[0]:
                    best = (len(prefix), level)
    return None if best is None else best[1]


def layer_violations(graph: dict[str, set[str]], layers: tuple[tuple[str, ...], ...]) -> list[str]:
    problems = []
    for module, deps in sorted(graph.items()):
        own = rank(module, layers)
        for dep in sorted(deps):
            theirs = rank(dep, layers)
            if own is not None and theirs is not None and theirs > own:
                problems.append(f"{module} imports {dep}, a later layer")
    return problems


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every import cycle found by depth-first search (one path per back edge)."""
    found, state, stack = [], {}, []

    def visit(node: str) -> None:
        state[node] = "open"
        stack.append(node)
        for dep in sorted(graph.get(node, ())):
            if state.get(dep) == "open":
                found.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return found


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    files = module_files(root, packages)
    known = set(files)
    return {name: imports_of(name, file, known) for name, file in files.items()}


def check(root: Path) -> list[str]:
    graph = import_graph(root, ("planner", "app"))
    problems = [f"planner module {m} imports {d}" for m, deps in sorted(graph.items())
                if m.startswith("planner") for d in sorted(deps) if d.startswith("app")]
    planner_graph = {m: d for m, d in graph.items() if m.split(".")[0] == "planner"}
    problems += layer_violations(planner_graph, PLANNER_LAYERS)
    app_graph = {m: d for m, d in graph.items() if m.split(".")[0] == "app"}
    problems += layer_violations(app_graph, APP_LAYERS)
    # Importing a package runs its __init__, which re-exports its modules: an __init__ -> module
    # edge is not a dependency a cycle can close through, so cycles are looked for without them.
    plain = {m: {d for d in deps if not d.startswith(m + ".")} for m, deps in graph.items()}
    problems += ["import cycle: " + " -> ".join(c) for c in cycles(plain)]
    return problems


def test_the_project_imports_one_way():
    assert check(ROOT) == []


def test_every_stage_package_says_what_it_implements():
    for pkg in ("field", "moves", "chain", "flight"):
        doc = ast.get_docstring(ast.parse((ROOT / "planner" / pkg / "__init__.py").read_text()))
        assert doc and "§" in doc, f"planner/{pkg}/__init__.py names no paper section"


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    for pkg in ("planner", "app"):
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


BASE = {
    "planner/scene.py": "from planner.errors import FlybyError\n",
    "planner/errors.py": "class FlybyError(Exception): ...\n",
    "planner/field/__init__.py": "from planner.field.quality import compute_field\n",
    "planner/field/quality.py": "from planner.scene import Scene\n",
    "planner/pipeline.py": "from planner.field import compute_field\n",
    "app/cli/plan.py": "from planner.pipeline import plan\n",
}


def test_a_clean_tree_passes(tmp_path):
    assert check(_tree(tmp_path, BASE)) == []


@pytest.mark.parametrize("rel, text, expected", [
    ("planner/field/quality.py", "from planner.pipeline import Planner\n", "a later layer"),
    ("planner/scene.py", "def f():\n    from planner.field.quality import x\n", "a later layer"),
    ("planner/scene.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                         "    from planner import pipeline\n", "a later layer"),
    ("planner/errors.py", "from app.cli import plan\n", "planner module planner.errors imports app"),
    ("planner/field/quality.py", "from . import render\n", "import cycle"),
])
def test_a_back_import_is_found(tmp_path, rel, text, expected):
    files = dict(BASE)
    files[rel] = files.get(rel, "") + text
    if "render" in text:  # a cycle inside one layer: quality -> render -> quality
        files["planner/field/render.py"] = "from planner.field.quality import compute_field\n"
    problems = check(_tree(tmp_path, files))
    assert any(expected in p for p in problems), problems
