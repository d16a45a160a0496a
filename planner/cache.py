"""A small on-disk cache of numpy arrays, keyed by a content hash (DESIGN §1).

Entries are ``<key>.npz`` files in :func:`cache_dir` (the user cache directory, or
``$FLYBY_CACHE_DIR`` when set, as tests do). Writes are atomic (temporary file + rename), so a
crash or a concurrent writer never leaves a half-written entry; an unreadable entry is a miss.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import platformdirs

ENV_VAR = "FLYBY_CACHE_DIR"


def cache_dir() -> Path:
    """The cache directory (created on demand): ``$FLYBY_CACHE_DIR`` or the user cache dir."""
    path = Path(os.environ.get(ENV_VAR) or platformdirs.user_cache_dir("flyby-studio"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def digest(parts: Iterable[bytes | str]) -> str:
    """A hex SHA-256 over ``parts``, each length-prefixed so that concatenations cannot collide."""
    h = hashlib.sha256()
    for part in parts:
        data = part.encode() if isinstance(part, str) else bytes(part)
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()


def _path(key: str) -> Path:
    if not key or any(c in key for c in "/\\") or key.startswith("."):
        raise ValueError(f"bad cache key {key!r}")
    return cache_dir() / f"{key}.npz"


def load(key: str) -> dict[str, np.ndarray] | None:
    """The arrays saved under ``key``, or None when there is no readable entry."""
    try:
        with np.load(_path(key), allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return None


def save(key: str, arrays: Mapping[str, np.ndarray]) -> Path:
    """Store ``arrays`` under ``key`` atomically and return the entry's path."""
    path = _path(key)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{key}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **{name: np.asarray(a) for name, a in arrays.items()})
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
