"""Caches of stage results: on disk by content hash (DESIGN §1), and in memory bounded by bytes.

Disk entries are ``<key>.npz`` files in :func:`cache_dir` (the user cache directory, or
``$FLYBY_CACHE_DIR`` when set, as tests do). Writes are atomic (temporary file + rename), so a
crash or a concurrent writer never leaves a half-written entry; an unreadable entry is a miss.
The folder is kept within :func:`size_limit` by the background writer, least recently used
entries first (a read touches its file), never removing what the current request used: see
:func:`begin_request`. Several processes may share the folder: an entry another one removed is a
miss.
:func:`save_object` stores the planner's result dataclasses there too; :func:`source_version`
makes keys change with the code that computed an entry. :class:`MemoryCache` keeps a planning
session's results within a memory budget.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import enum
import hashlib
import importlib
import importlib.util
import json
import math
import os
import queue
import re
import tempfile
import threading
import time
import warnings
import zipfile
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from collections.abc import Callable, Hashable, Iterable, Iterator, Mapping
from pathlib import Path

import numpy as np
import platformdirs
import shapely

ENV_VAR = "FLYBY_CACHE_DIR"
LIMIT_VAR = "FLYBY_CACHE_MAX_MB"
DEFAULT_LIMIT_MB = 300.0  # thousands of studio edits (sea_world: 56 KB each, bench_memory)
RESCAN_SHARE = 0.1  # the folder is listed again after this share of the limit was written here
PRUNE_TO = 0.9  # a prune goes down to this share of the limit, so a full folder is not listed per write
STALE_TMP_S = 3600.0  # a temporary file this old was left by a killed writer


def cache_dir() -> Path:
    """The cache directory (created on demand): ``$FLYBY_CACHE_DIR`` or the user cache dir; for
    work run later (:func:`run_later`), the one it was when the work was queued."""
    later = getattr(_LATER, "directory", None)
    if later is not None:
        return later
    path = Path(os.environ.get(ENV_VAR) or platformdirs.user_cache_dir("flyby-studio"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def digest(parts: Iterable[bytes | str]) -> str:
    """A hex SHA-256 over ``parts``, each length-prefixed so that concatenations cannot collide."""
    return hasher(parts).hexdigest()


def hasher(parts: Iterable[bytes | str], after: hashlib._Hash | None = None) -> hashlib._Hash:
    """The SHA-256 state of :func:`digest` over ``parts``, continuing ``after``'s (which stays
    as it was): ``hasher(b, hasher(a)).hexdigest() == digest([*a, *b])``, so a digest of many
    parts can be kept part way and finished with different last parts."""
    h = hashlib.sha256() if after is None else after.copy()
    for part in parts:
        data = part.encode() if isinstance(part, str) else bytes(part)
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h


def _path(key: str, directory: Path | None = None) -> Path:
    if not key or any(c in key for c in "/\\") or key.startswith("."):
        raise ValueError(f"bad cache key {key!r}")
    return (directory or cache_dir()) / f"{key}.npz"


def load(key: str) -> dict[str, np.ndarray] | None:
    """The arrays saved under ``key``, or None when there is no readable entry.

    A hit touches the file (its modification time is the last use the pruning goes by) and
    keeps the entry for the current request.
    """
    path = _path(key)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError):
        return None
    with _USAGE_LOCK:
        _USED.add(path.name)
    try:
        os.utime(path)
    except OSError:
        pass  # removed meanwhile by another process: the arrays are read already
    return arrays


def save(key: str, arrays: Mapping[str, np.ndarray], directory: Path | None = None) -> Path:
    """Store ``arrays`` under ``key`` atomically (in ``directory``, else :func:`cache_dir`)."""
    path = _path(key, directory)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{key}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **{name: np.asarray(a) for name, a in arrays.items()})
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _written(path)
    return path


# ---- size bound ------------------------------------------------------------------------------


@dataclasses.dataclass
class _Usage:
    """What this process knows of one cache folder's size."""

    total: int | None = None  # bytes at the last listing plus what this process wrote since
    since_listing: int = 0  # bytes this process wrote since the last listing
    queued: bool = False  # a prune is waiting for the writer thread


_USAGE: dict[Path, _Usage] = {}
_USED: set[str] = set()  # file names the current request read or wrote: never pruned
_USAGE_LOCK = threading.Lock()
_PRUNE_LOCK = threading.Lock()


def size_limit() -> int:
    """The cache folder's bound in bytes: ``$FLYBY_CACHE_MAX_MB`` megabytes, else 300 MB."""
    text = os.environ.get(LIMIT_VAR, "").strip()
    if text:
        try:
            mb = float(text)
            if 0.0 <= mb < float("inf"):
                return int(mb * 2**20)
        except ValueError:
            pass
        warnings.warn(f"{LIMIT_VAR}={text!r} is not a number of megabytes: the cache keeps "
                      f"{DEFAULT_LIMIT_MB:g} MB", stacklevel=2)
    return int(DEFAULT_LIMIT_MB * 2**20)


def touch(key: str) -> None:
    """Mark the disk entry ``key`` used now (its value was used from memory), if it is there."""
    path = _path(key)
    with _USAGE_LOCK:
        _USED.add(path.name)
    try:
        os.utime(path)
    except OSError:
        pass  # not written yet, or pruned: nothing to keep


def begin_request() -> None:
    """A new request: the entries the last one read or wrote may now be pruned.

    Until this is called again, what is read or written is kept even above the limit, so a
    request always finds what it stored (as :meth:`MemoryCache.begin` in memory).
    """
    with _USAGE_LOCK:
        _USED.clear()


def _written(path: Path) -> None:
    """Count a new entry, and queue a prune when the folder may be over its limit."""
    try:
        size = path.stat().st_size
    except OSError:
        size = 0  # pruned meanwhile by another process
    limit = size_limit()
    with _USAGE_LOCK:
        _USED.add(path.name)
        usage = _USAGE.setdefault(path.parent, _Usage())
        usage.since_listing += size
        if usage.total is not None:
            usage.total += size
            if usage.total <= limit and usage.since_listing <= RESCAN_SHARE * limit:
                return
        if usage.queued:
            return
        usage.queued = True
    try:
        _WRITER.submit(prune, path.parent)
    except RuntimeError:  # the interpreter is exiting: the next process prunes
        pass


def prune(directory: Path) -> int:
    """Remove the least recently used entries of ``directory`` down to ``PRUNE_TO`` of the limit.

    Runs on the writer thread, off the request path. Files another process removes meanwhile
    are skipped; temporary files of killed writers go too. Returns the bytes left.
    """
    with _PRUNE_LOCK:  # one at a time in this process, so that each listing settles the count
        limit = size_limit()
        with _USAGE_LOCK:
            usage = _USAGE.setdefault(directory, _Usage())
            usage.queued = False  # a write from now on may need another prune
            written_before = usage.since_listing
            used = set(_USED)
        entries = _listing(directory)
        total = sum(size for _, _, size in entries)
        for _, name, size in sorted(entries) if total > limit else ():
            if total <= PRUNE_TO * limit:
                break
            if name not in used and _remove(directory / name):
                total -= size
        with _USAGE_LOCK:
            usage.since_listing -= written_before
            usage.total = total + usage.since_listing
        return total


def _listing(directory: Path) -> list[tuple[float, str, int]]:
    """(last use, file name, bytes) of each entry in ``directory``; stale temporary files go."""
    entries = []
    now = time.time()
    try:
        with os.scandir(directory) as listing:
            for entry in listing:
                try:
                    stat = entry.stat()
                    if entry.name.endswith(".npz"):
                        entries.append((stat.st_mtime, entry.name, stat.st_size))
                    elif entry.name.endswith(".tmp") and now - stat.st_mtime > STALE_TMP_S:
                        os.unlink(entry.path)
                except OSError:
                    continue  # gone between the listing and now
    except OSError:
        return []  # the folder itself is gone
    return entries


def _remove(path: Path) -> bool:
    """Delete an entry; False when it cannot be (another process holds it open on Windows)."""
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass  # another process pruned it first
    except OSError:
        return False
    return True


# ---- code versions -------------------------------------------------------------------------

_SOURCE_DIGESTS: dict[tuple[str, ...], str] = {}
_IMPORTS: dict[Path, list[Path]] = {}  # file -> the files of its package's modules it imports


def source_version(*modules: str) -> str:
    """A digest of the named modules' source files (packages: every ``.py`` file in them) and of
    every module of their top package that these import, directly or not.

    Part of the keys of cached stage results, so that any edit to the code that computes them
    invalidates the entries: nobody has to remember to bump a version constant, nor to list
    what a stage calls.
    """
    names = tuple(sorted(modules))
    if names not in _SOURCE_DIGESTS:
        _SOURCE_DIGESTS[names] = digest([p.read_bytes() for p in _source_files(names)])[:16]
    return _SOURCE_DIGESTS[names]


def _source_files(modules: Iterable[str]) -> list[Path]:
    """The files of ``modules`` and of every module of their top package that they import."""
    todo: list[tuple[Path, Path]] = []  # (file, the directory its top package lives in)
    for name in modules:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ValueError(f"no source for module {name!r}")
        origin = Path(spec.origin)
        home = origin.parents[name.count(".") + (origin.name == "__init__.py")]
        todo += [(f, home) for f in (sorted(origin.parent.rglob("*.py")) if origin.name == "__init__.py"
                                     else [origin])]
    files: set[Path] = set()
    while todo:
        file, home = todo.pop()
        if file not in files:
            files.add(file)
            todo += [(f, home) for f in _imported_files(file, home)]
    return sorted(files)


def _imported_files(file: Path, home: Path) -> list[Path]:
    """The files under ``home`` of the modules ``file`` imports (``from P import m``: module m if
    there is one, else P), absolute or relative imports alike."""
    if file not in _IMPORTS:
        top = home / file.relative_to(home).parts[0]
        found = []
        for node in _import_statements(file.read_text()):
            if isinstance(node, ast.Import):
                candidates = [[home, *a.name.split(".")] for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = [home] if not node.level else [file.parents[node.level - 1]]
                base += node.module.split(".") if node.module else []
                candidates = [[*base, a.name] for a in node.names]
                candidates = [c if _module_file(c) else base for c in candidates]
            else:
                continue
            found += [f for c in candidates if (f := _module_file(c)) and f.is_relative_to(top)]
        _IMPORTS[file] = found
    return _IMPORTS[file]


# an import statement at the start of a line (a parenthesised one over several lines)
_IMPORT_LINE = re.compile(r"^[ \t]*(?:from[ \t]+[\w.]+[ \t]+import[ \t]*\([^)]*\)|(?:from|import)[ \t][^\n]*)",
                          re.M)


def _import_statements(source: str) -> list[ast.stmt]:
    """The import statements of a module's source, parsed one by one (parsing whole files is ten
    times slower). A docstring line that only looks like one does not parse, or at worst adds a
    file to the digest: a key that changes more often than needed, never a stale one."""
    found = []
    for match in _IMPORT_LINE.finditer(source):
        try:
            found += ast.parse(match.group(0).strip()).body
        except SyntaxError:
            continue
    return found


def _module_file(parts: list) -> Path | None:
    path = Path(*parts)
    for candidate in (path.with_name(path.name + ".py"), path / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


# ---- objects on disk -------------------------------------------------------------------------


def save_object(key: str, obj: object, directory: Path | None = None) -> Path:
    """Store a tree of frozen dataclasses, tuples, dicts, arrays and scalars under ``key``.

    The structure is a JSON document; the arrays' bytes go one after the other into a single
    array beside it (an entry holds a hundred small route arrays: written one npz member each,
    the members' headers took most of the time, Sea World's edges 2 -> 0.5 ms each). Only
    dataclasses of this package are rebuilt on loading (no pickle: the cache directory is just
    files).
    """
    arrays: list[tuple[int, np.ndarray]] = []  # (where its bytes start, array)
    tree = _encode(obj, arrays)
    data = np.zeros(_end(arrays), np.uint8)
    for start, a in arrays:
        data[start:start + a.nbytes] = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
    return save(key, {"__tree__": np.array(json.dumps(tree, allow_nan=True)), "__data__": data}, directory)


_ALIGN = 16  # each array's bytes start at a multiple of this in the data, so loaded views are aligned


def _end(arrays: list[tuple[int, np.ndarray]]) -> int:
    """Where the next array's bytes start."""
    if not arrays:
        return 0
    start, last = arrays[-1]
    return start + -(-last.nbytes // _ALIGN) * _ALIGN


_PENDING: dict[str, object] = {}  # key -> object queued for the writer thread
_PENDING_LOCK = threading.Lock()
_WRITER = ThreadPoolExecutor(1, thread_name_prefix="flyby-cache-writer")  # finishes its queue at exit


def save_object_later(key: str, obj: object) -> None:
    """:func:`save_object` on a background thread, so that a plan does not wait for the disk.

    Until it is written, :func:`load_object` in this process returns the object itself. A failed
    write (disk full) only loses the entry.
    """
    directory = cache_dir()  # where the cache is now, not when the writer gets to it

    def write() -> None:
        try:
            save_object(key, obj, directory)
        except OSError:
            pass
        finally:
            with _PENDING_LOCK:
                if _PENDING.get(key) is obj:
                    del _PENDING[key]

    with _PENDING_LOCK:
        _PENDING[key] = obj
        if _HOLDS:
            _HELD.append(write)
            return
    _WRITER.submit(write)


_HELD: list[Callable[[], None]] = []  # writes queued while held, in order
_HOLDS = 0  # writes_held blocks open


@contextlib.contextmanager
def writes_held() -> Iterator[None]:
    """Queue :func:`save_object_later`'s writes until the block (a plan) ends, then start them.

    The writer shares the interpreter lock with the plan: a Sea World key-view replan writes
    ten entries (10 ms CPU) while its chain is smoothed, and each time the plan hands the lock
    over it waits for the writer's switch interval: chain 0.02-0.04 -> 0.012 s held. Objects
    are found by :func:`load_object` as soon as they are queued; :func:`flush_writes` writes
    what is held too.
    """
    global _HOLDS
    with _PENDING_LOCK:
        _HOLDS += 1
    try:
        yield
    finally:
        with _PENDING_LOCK:
            _HOLDS -= 1
        _release_held(force=False)


def _release_held(force: bool) -> None:
    """Start the held writes, unless a block still holds them (``force``: even then)."""
    with _PENDING_LOCK:
        if _HOLDS and not force:
            return
        writes = _HELD[:]
        _HELD.clear()
    for write in writes:
        _WRITER.submit(write)


_LATER = threading.local()  # .directory: the cache folder of the work run_later is running
_LATER_QUEUE: queue.Queue = queue.Queue()
_LATER_LOCK = threading.Lock()
_LATER_STARTED: list[threading.Thread] = []


def run_later(work: Callable[[], None]) -> None:
    """Run ``work`` on a background thread, one piece after another: work a plan's next edit may
    need, done ahead while the user is busy. It reads and writes the cache folder of now, not
    of when it runs (a test or studio may have moved on to another). The thread is a daemon: a
    process that ends (a CLI plan) does not wait for work that only a next edit would use;
    what the work queued for the writer is still written."""
    directory = cache_dir()

    def run() -> None:
        _LATER.directory = directory
        try:
            work()
        finally:
            _LATER.directory = None

    with _LATER_LOCK:
        if not _LATER_STARTED:
            _LATER_STARTED.append(threading.Thread(target=_run_queued, name="flyby-later", daemon=True))
            _LATER_STARTED[0].start()
    _LATER_QUEUE.put(run)


def _run_queued() -> None:
    while True:
        work = _LATER_QUEUE.get()
        try:
            work()
        except Exception:  # noqa: BLE001 - work done ahead only saves time; the edit does it again
            pass
        finally:
            _LATER_QUEUE.task_done()


def flush_writes() -> None:
    """Wait until every :func:`run_later` and :func:`save_object_later` so far is done, its
    writes on disk and pruned to the limit."""
    _LATER_QUEUE.join()
    _release_held(force=True)  # what a plan (in another thread) holds goes now
    for _ in range(2):  # the second wait covers the prunes that the writes queued
        _WRITER.submit(lambda: None).result()


def load_object(key: str) -> object | None:
    """What :func:`save_object` stored under ``key``, or None when there is no usable entry."""
    with _PENDING_LOCK:
        if key in _PENDING:
            return _PENDING[key]
    arrays = load(key)
    if arrays is None or "__tree__" not in arrays or "__data__" not in arrays:
        return None
    try:
        return _decode(json.loads(str(arrays["__tree__"])), arrays["__data__"])
    except (KeyError, TypeError, ValueError, AttributeError, ImportError):
        return None  # written by other code: a miss


_FIELDS: dict[type, tuple[str, ...]] = {}  # a dataclass's fields set by its constructor


def _encode(obj: object, arrays: list[tuple[int, np.ndarray]]) -> object:
    """A JSON tree of ``obj``: scalars as they are, containers, arrays and dataclasses as dicts
    saying which (arrays by where their bytes are: appended to ``arrays``)."""
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError("cannot store an array of objects in the cache")
        arrays.append((_end(arrays), obj))
        return {"array": [arrays[-1][0], obj.dtype.str, list(obj.shape)]}
    if isinstance(obj, (tuple, list)):
        return {"tuple" if isinstance(obj, tuple) else "list": [_encode(v, arrays) for v in obj]}
    cls = type(obj)
    if cls not in _FIELDS and dataclasses.is_dataclass(cls):
        _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(cls) if f.init)
    if cls in _FIELDS:
        return {"class": f"{cls.__module__}:{cls.__qualname__}",
                "fields": {name: _encode(getattr(obj, name), arrays) for name in _FIELDS[cls]}}
    if isinstance(obj, dict):
        return {"dict": [[_encode(k, arrays), _encode(v, arrays)] for k, v in obj.items()]}
    if isinstance(obj, np.generic) and isinstance(value := obj.item(), (bool, int, float, str)):
        return value
    raise TypeError(f"cannot store a {type(obj).__name__} in the cache")


_CLASSES: dict[str, type] = {}  # "module:qualname" -> the class, once looked up


def _decode(tree: object, data: np.ndarray) -> object:
    """The object :func:`_encode` described; its arrays are views of ``data``."""
    if not isinstance(tree, dict):
        return tree
    if "array" in tree:
        start, dtype, shape = tree["array"]
        dt = np.dtype(dtype)
        return data[start:start + dt.itemsize * math.prod(shape)].view(dt).reshape(shape)
    if "class" in tree:
        return _class(tree["class"])(**{k: _decode(v, data) for k, v in tree["fields"].items()})
    if "tuple" in tree:
        return tuple(_decode(v, data) for v in tree["tuple"])
    if "list" in tree:
        return [_decode(v, data) for v in tree["list"]]
    if "dict" in tree:
        return {_hashable(_decode(k, data)): _decode(v, data) for k, v in tree["dict"]}
    raise ValueError(f"not a stored object: {sorted(tree)}")


def _class(name: str) -> type:
    """The class named ``module:qualname``, only from this package."""
    if name not in _CLASSES:
        module, _, qualname = name.partition(":")
        if module.split(".")[0] != __name__.split(".")[0]:
            raise ValueError(f"refusing to build {name}")
        cls: object = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
        _CLASSES[name] = cls  # type: ignore[assignment]
    return _CLASSES[name]


def _hashable(key: object) -> object:
    return tuple(key) if isinstance(key, list) else key


# ---- memory ----------------------------------------------------------------------------------


class MemoryCache:
    """An in-memory LRU cache bounded by bytes that never evicts what the current request uses.

    :meth:`begin` starts a request; every entry it reads or writes is pinned until the next
    one, so a request always finds the results it produced and reused, even above the budget.
    Values that grow after they are stored (lazily built graphs) are measured again by
    :meth:`settle`. An entry also kept on disk (``disk_key``) has its file touched when it is
    read here, so that the disk's pruning, which sees only file times, keeps what is in use.
    Thread-safe: the studio plans in a worker while the UI reads results.
    """

    def __init__(self, budget_bytes: int):
        self.budget_bytes = int(budget_bytes)
        self.nbytes = 0
        self.evictions = 0
        self._entries: OrderedDict[Hashable, list] = OrderedDict()  # key -> [value, bytes, request, grows, disk_key]
        self._request = 0
        self._lock = threading.RLock()

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def begin(self) -> None:
        """A new request: entries the last one pinned may now be evicted, by the next :meth:`put`
        or :meth:`settle`; not here, before this request has touched (pinned) what it reuses:
        over the budget that evicted a scene's safety zones and clearance just before the replan
        of a moved key view needed them (London: 3 s to rebuild)."""
        with self._lock:
            self._request += 1

    def get(self, key: Hashable, default: object = None) -> object:
        with self._lock:
            entry = self._entries.get(key)
            if entry is None:
                return default
            self._entries.move_to_end(key)
            entry[2] = self._request
        if entry[4] is not None:
            touch(entry[4])
        return entry[0]

    def put(self, key: Hashable, value: object, *, grows: bool = False, disk_key: str | None = None) -> object:
        """Store ``value`` (pinned for this request) and return it; ``disk_key``: where it is on disk."""
        size = nbytes_of(value)
        with self._lock:
            old = self._entries.pop(key, None)
            if old is not None:
                self.nbytes -= old[1]
            self._entries[key] = [value, size, self._request, grows, disk_key]
            self.nbytes += size
            self._evict()
        return value

    def settle(self) -> None:
        """Measure again the growing values this request used, then evict down to the budget."""
        with self._lock:
            for entry in self._entries.values():
                if entry[3] and entry[2] == self._request:
                    size = nbytes_of(entry[0])
                    self.nbytes += size - entry[1]
                    entry[1] = size
            self._evict()

    def measure(self, key: Hashable, value: object) -> None:
        """Measure ``value`` again if it is still the entry under ``key`` (it grew after the
        request that used it was settled: work done ahead, in the background)."""
        with self._lock:
            entry = self._entries.get(key)
            if entry is not None and entry[0] is value:
                size = nbytes_of(value)
                self.nbytes += size - entry[1]
                entry[1] = size
                self._evict()

    def _evict(self) -> None:
        while self.nbytes > self.budget_bytes and self._entries:
            key, entry = next(iter(self._entries.items()))
            if entry[2] == self._request:
                return  # everything left is pinned (entries are in order of last use)
            del self._entries[key]
            self.nbytes -= entry[1]
            self.evictions += 1


_UNCOUNTED = (bool, int, float, type, enum.Enum, type(None))  # no bytes of their own (shared, small)
_SCALARS = frozenset({bool, int, float, type(None)})  # the common ones, told by their exact type
_BULK = 16  # containers at least this long are looked at by kinds of values first
_LAYOUTS: dict[type, tuple[frozenset, tuple]] = {}  # class -> (attributes not owned, slots)


def nbytes_of(obj: object) -> int:
    """Bytes an object holds: numpy buffers (each counted once), geometry coordinates, and a
    rough per-object overhead; attributes a class lists in ``_NOT_OWNED`` are references to
    things owned (and counted) elsewhere.

    Long containers of only numbers or only geometries (a city's zones: thousands) are taken in
    one step, not value by value: the same count, several times faster (:meth:`MemoryCache.settle`
    measures a scene's growing values after every plan).
    """
    seen: set[int] = set()
    total = 0
    geometries: dict[int, shapely.Geometry] = {}  # by id: each counted once
    stack = [obj]

    def push(values: Iterable) -> None:
        if len(values) >= _BULK:  # type: ignore[arg-type]
            kinds = set(map(type, values))
            if all(issubclass(k, _UNCOUNTED) for k in kinds):
                return
            if all(issubclass(k, shapely.Geometry) for k in kinds):
                geometries.update(zip(map(id, values), values))
                return
        stack.extend(values)

    while stack:
        o = stack.pop()
        if type(o) in _SCALARS:
            continue
        if isinstance(o, np.ndarray):
            while isinstance(o.base, np.ndarray):
                o = o.base
            if id(o) not in seen:
                seen.add(id(o))
                total += o.nbytes + 112
                if o.dtype == object:
                    push(o.ravel().tolist())
            continue
        if isinstance(o, _UNCOUNTED) or id(o) in seen:
            continue
        if isinstance(o, shapely.Geometry):
            geometries[id(o)] = o
            continue
        seen.add(id(o))
        if isinstance(o, (str, bytes)):
            total += 49 + len(o)
        elif isinstance(o, dict):
            total += 64 + 48 * len(o)
            push(o.keys())
            push(o.values())
        elif isinstance(o, (tuple, list, set, frozenset)):
            total += 56 + 8 * len(o)
            push(o)
        elif hasattr(o, "__dict__") or hasattr(type(o), "__slots__"):
            if type(o) not in _LAYOUTS:
                _LAYOUTS[type(o)] = (frozenset(getattr(type(o), "_NOT_OWNED", ())),
                                     tuple(getattr(type(o), "__slots__", ())))
            skip, slots = _LAYOUTS[type(o)]
            attrs = vars(o) if hasattr(o, "__dict__") else {}
            if slots:
                attrs = {**attrs, **{name: getattr(o, name) for name in slots if hasattr(o, name)}}
            total += 56
            stack.extend(attrs.values() if not skip else (v for k, v in attrs.items() if k not in skip))
        else:
            total += 64
    if geometries:
        coords = shapely.get_num_coordinates(np.fromiter(geometries.values(), object, len(geometries)))
        total += 100 * len(geometries) + 16 * int(coords.sum())
    return total
