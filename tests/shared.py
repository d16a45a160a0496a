"""The shared data folder (real city files, GTSPLIB instances) and the skip for a clone without it.

CI clones the repository beside ``shared/``, so every test that needs it runs there; a clone
alone skips those tests with the reason. ``$FLYBY_SHARED_DIR`` names another place (a git
worktree sits elsewhere).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED = Path(os.environ.get("FLYBY_SHARED_DIR") or Path(__file__).resolve().parents[2] / "shared")
REAL = SHARED / "scenes" / "real"
GTSPLIB_DIR = SHARED / "gtsplib"


def needs(folder: Path) -> pytest.MarkDecorator:
    """Mark a test to skip unless ``folder`` (inside the shared data folder) exists."""
    return pytest.mark.skipif(not folder.is_dir(), reason=_absent(folder))


def require(folder: Path) -> None:
    """Skip the calling test or fixture unless ``folder`` exists."""
    if not folder.is_dir():
        pytest.skip(_absent(folder))


def _absent(folder: Path) -> str:
    return (f"{folder} is absent: it is in the shared data folder beside the repository (CI has it; "
            "$FLYBY_SHARED_DIR names another place)")
