"""The planner's caches: the byte-bounded memory LRU, objects on disk, the disk folder's bound
and code-versioned keys.

The 500-edit memory figure and the timings are benchmarks (tests/bench/bench_memory.py,
bench_plan.py); here the bound's bookkeeping and the disk round trips are checked, fast.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import shapely

from planner import MoveSet, Pose, cache, pipeline
from planner.chain.routes import Route
from tests.planning_fixtures import sample_scene, with_request

MB = 2**20


def _array(mb: float) -> np.ndarray:
    return np.zeros(int(mb * MB) // 8)


def test_memory_cache_counts_bytes_and_evicts_least_recently_used():
    memo = cache.MemoryCache(3.5 * MB)
    for k in "abc":
        memo.begin()
        memo.put(k, _array(1))
    assert memo.nbytes == sum(cache.nbytes_of(_array(1)) for _ in range(3))
    assert 3 * MB < memo.nbytes < 3 * MB + 4096
    memo.begin()
    assert memo.get("a") is not None  # a is now the most recently used
    memo.put("d", _array(1))
    assert "b" not in memo and {"a", "c", "d"} <= set(memo._entries)
    assert memo.evictions == 1 and memo.nbytes <= memo.budget_bytes


def test_memory_cache_keeps_what_the_current_request_uses_even_over_budget():
    memo = cache.MemoryCache(1 * MB)
    memo.begin()
    memo.put("old", _array(0.5))
    memo.begin()
    memo.put("x", _array(2))
    memo.put("y", _array(2))
    assert "old" not in memo, "an entry of an earlier request goes first"
    assert memo.get("x") is not None and memo.get("y") is not None, "this request's entries stay"
    assert memo.nbytes > memo.budget_bytes
    memo.begin()  # the next request may evict them, once it has taken what it reuses
    assert memo.get("y") is not None
    memo.settle()
    assert set(memo._entries) == {"y"}


def test_memory_cache_keeps_what_the_next_request_reuses_even_over_budget():
    memo = cache.MemoryCache(1 * MB)
    memo.begin()
    memo.put("scene", _array(2))
    memo.put("edit", _array(0.5))
    memo.begin()  # a replan of the same scene: reuses "scene", not "edit"
    assert memo.get("scene") is not None, "not evicted before the request could reuse it"
    memo.put("new edit", _array(0.5))
    assert set(memo._entries) == {"scene", "new edit"} and memo.evictions == 1


def test_memory_cache_measures_growing_values_again():
    memo = cache.MemoryCache(10 * MB)
    memo.begin()
    grows: dict[str, np.ndarray] = {}
    memo.put("g", grows, grows=True)
    small = memo.nbytes
    grows["level"] = _array(4)
    memo.settle()
    assert memo.nbytes >= small + 4 * MB


def test_memory_cache_measures_a_value_grown_after_its_request_again():
    """Work done ahead in the background grows a value its request has settled: measured
    again only while it is still the entry under its key."""
    memo = cache.MemoryCache(10 * MB)
    memo.begin()
    grown: dict[str, np.ndarray] = {}
    memo.put("g", grown, grows=True)
    memo.settle()
    memo.begin()
    grown["level"] = _array(1)
    memo.measure("g", grown)
    assert memo.nbytes == cache.nbytes_of(grown) > MB
    memo.put("g", {})
    memo.measure("g", grown)  # replaced meanwhile: not measured, not put back
    assert memo.get("g") == {} and memo.nbytes == cache.nbytes_of({})


def test_nbytes_counts_shared_buffers_once_and_skips_what_is_not_owned():
    a = _array(1)

    class Holder:
        _NOT_OWNED = ("borrowed",)

        def __init__(self):
            self.mine, self.view, self.borrowed = a, a[10:], _array(5)

    assert MB < cache.nbytes_of(Holder()) < 1.01 * MB


def test_nbytes_takes_long_runs_of_geometries_and_numbers_alike_and_once():
    boxes = [shapely.box(i, 0.0, i + 1.0, 1.0) for i in range(40)]  # 5 coordinates each
    zones = np.empty(len(boxes), dtype=object)
    zones[:] = boxes

    class Holder:
        def __init__(self):
            self.boxes, self.zones, self.numbers = boxes, zones, [float(i) for i in range(40)]
            self.mixed = [*boxes[:20], np.zeros(3), "a"]  # not all geometries: one by one

    want = (56 + 8 * 40) + (zones.nbytes + 112) + (56 + 8 * 40) + (56 + 8 * 22) + (24 + 112) + (49 + 1) \
        + 40 * (100 + 16 * 5) + 56
    assert cache.nbytes_of(Holder()) == want, "each box once, whichever container holds it"
    assert cache.nbytes_of(boxes) == (56 + 8 * 40) + 40 * (100 + 16 * 5)


def test_nbytes_reads_slots_and_skips_what_a_class_does_not_own_either_way():
    class Slotted:
        __slots__ = ("mine", "borrowed", "unset")
        _NOT_OWNED = ("borrowed",)

        def __init__(self):
            self.mine, self.borrowed = _array(1), _array(5)

    class Plain:
        def __init__(self):
            self.mine, self.number, self.slotted = _array(2), 3.0, Slotted()

    one = cache.nbytes_of(_array(1))
    assert cache.nbytes_of(Slotted()) == 56 + one
    assert cache.nbytes_of(Plain()) == 56 + cache.nbytes_of(_array(2)) + 56 + one


def test_stored_arrays_keep_dtype_shape_and_values_and_objects_are_refused():
    arrays = {"f": np.linspace(0.0, 1.0, 7).reshape(7, 1), "t": np.arange(12.0).reshape(3, 4).T,
              "b": np.array([True, False, True]), "i": np.arange(5, dtype=np.int16), "u": np.array(["move:a", "x"]),
              "scalar": np.array(2.5), "empty": np.zeros((0, 3)), "big": np.arange(10_000, dtype=np.uint16),
              "nan": np.array([np.nan, np.inf])}
    cache.save_object("test-arrays", {"all": arrays, "n": np.float64(1.5), "k": np.int64(3)})
    back = cache.load_object("test-arrays")
    assert back["n"] == 1.5 and back["k"] == 3
    for name, a in arrays.items():
        got = back["all"][name]
        assert got.dtype == a.dtype and got.shape == a.shape, name
        assert np.array_equal(got, a, equal_nan=a.dtype.kind == "f"), name
        assert got.flags.aligned, name
    with pytest.raises(TypeError, match="array of objects"):
        cache.save_object("test-objects", np.array([None, 1], dtype=object))


def test_objects_round_trip_through_the_disk_cache(plans):
    moves = plans.result("single_tower").moves
    name, original = next(iter(moves.items()))
    cache.save_object("test-moves", original)
    loaded = cache.load_object("test-moves")
    assert isinstance(loaded, MoveSet) and loaded.landmark == name
    assert loaded.considered == original.considered and loaded.warnings == original.warnings
    for a, b in zip(loaded.candidates, original.candidates, strict=True):
        for f in dataclasses.fields(b):
            assert np.array_equal(getattr(a, f.name), getattr(b, f.name)), f.name
    route = Route(np.arange(12.0).reshape(4, 3), 3.5, 40.0, True)
    cache.save_object("test-route", {"r": (route, None)})
    back = cache.load_object("test-route")
    assert back["r"][1] is None and back["r"][0].climbs and np.array_equal(back["r"][0].points, route.points)


def test_objects_written_in_the_background_are_found_before_and_after():
    route = Route(np.arange(6.0).reshape(2, 3), 1.7, 20.0, False)
    cache.save_object_later("test-later", route)
    assert cache.load_object("test-later") is not None  # queued or written: found either way
    cache.flush_writes()
    assert not cache._PENDING
    back = cache.load_object("test-later")
    assert back is not route, "read back from the file"
    assert np.array_equal(back.points, route.points)
    assert (back.length_m, back.level_m, back.climbs) == (1.7, 20.0, False)


def test_writes_held_by_a_plan_start_when_it_ends_and_are_found_meanwhile(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path))
    route = Route(np.arange(6.0).reshape(2, 3), 1.7, 20.0, False)
    with cache.writes_held():
        cache.save_object_later("test-held", route)
        assert cache.load_object("test-held") is route, "found while held"
        time.sleep(0.05)
        assert not (tmp_path / "test-held.npz").exists(), "not written while held"
        with cache.writes_held():  # a nested hold does not release the outer one's writes
            cache.save_object_later("test-held-inner", route)
        time.sleep(0.05)
        assert not (tmp_path / "test-held-inner.npz").exists()
    cache.flush_writes()
    assert (tmp_path / "test-held.npz").exists() and (tmp_path / "test-held-inner.npz").exists()
    with cache.writes_held():
        cache.save_object_later("test-flushed", route)
        cache.flush_writes()  # as a bench or the studio's exit does, while a plan holds writes
        assert (tmp_path / "test-flushed.npz").exists()


def test_a_plans_disk_writes_start_after_it_is_planned(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path))
    written, planned = [], []
    save, plan = cache.save_object, pipeline.Planner._plan
    monkeypatch.setattr(cache, "save_object", lambda *a: (written.append(time.perf_counter()), save(*a))[1])
    monkeypatch.setattr(pipeline.Planner, "_plan", lambda *a: (plan(*a), planned.append(time.perf_counter()))[0])
    pipeline.Planner().plan(sample_scene("single_tower"))
    cache.flush_writes()
    assert written and planned and min(written) > planned[0]
    assert list(tmp_path.glob("moves-*.npz")) and list(tmp_path.glob("edges-*.npz"))


def test_a_background_write_goes_to_the_folder_of_when_it_was_queued(tmp_path, monkeypatch):
    first, second = tmp_path / "first", tmp_path / "second"
    monkeypatch.setenv(cache.ENV_VAR, str(first))
    cache.save_object_later("test-queued-here", Route(np.zeros((2, 3)), 1.0, 20.0, False))
    monkeypatch.setenv(cache.ENV_VAR, str(second))  # a bench's next temporary cache
    cache.flush_writes()
    assert (first / "test-queued-here.npz").exists()
    assert not (second / "test-queued-here.npz").exists()


def test_disk_cache_refuses_classes_from_elsewhere():
    cache.save_object("test-foreign", np.arange(3))
    arrays = cache.load("test-foreign")
    arrays["__tree__"] = np.array('{"class": "subprocess:Popen", "fields": {"args": {"value": "ls"}}}')
    cache.save("test-foreign", arrays)
    assert cache.load_object("test-foreign") is None
    with pytest.raises(TypeError, match="cannot store a object"):
        cache.save_object("test-bad", object())


def test_a_digest_kept_part_way_finishes_as_the_whole():
    first, last = ["footprint", b"\x00\x01", ""], ["settings"]
    kept = cache.hasher(first)
    assert cache.hasher(last, kept).hexdigest() == cache.digest([*first, *last])
    assert kept.hexdigest() == cache.digest(first), "the kept state is left as it was"
    assert cache.hasher(["a", "b"]).hexdigest() != cache.hasher(["ab"]).hexdigest()


def test_source_version_follows_the_code(tmp_path, monkeypatch):
    (tmp_path / "probe_mod.py").write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cache, "_SOURCE_DIGESTS", {})
    before = cache.source_version("probe_mod")
    cache._SOURCE_DIGESTS.clear()
    (tmp_path / "probe_mod.py").write_text("X = 2\n")
    assert cache.source_version("probe_mod") != before
    assert cache.source_version("planner.moves") != cache.source_version("planner.chain.routes")


def test_source_version_follows_what_the_code_imports(tmp_path, monkeypatch):
    pkg = tmp_path / "probe_pkg"
    (pkg / "sub").mkdir(parents=True)
    files = {"__init__.py": "", "a.py": "import numpy\nfrom probe_pkg import b\nfrom .sub.c import (\n    X,\n)\n",
             "b.py": '"""from probe_pkg import d (only a docstring)"""\n', "sub/__init__.py": "",
             "sub/c.py": "import probe_pkg.sub.e as e\nX = 1\n", "sub/e.py": "", "d.py": ""}
    for name, text in files.items():
        (pkg / name).write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(cache, "_IMPORTS", {})
    found = {p.relative_to(pkg).as_posix() for p in cache._source_files(["probe_pkg.a"])}
    assert found == {"a.py", "b.py", "sub/c.py", "sub/e.py"}, "imports are followed, absolute and relative"
    moves = {p.relative_to(Path(__file__).parents[1]).as_posix()
             for p in cache._source_files(pipeline._MOVES_CODE)}
    assert {"planner/shots/frames.py", "planner/field/render.py", "planner/terrain.py"} <= moves


def _start_moved(scene, k: int):
    s = scene.request.start
    return with_request(scene, start=Pose(tuple(np.array(s.xyz) + [-23.0 * k, -14.0 * k, 0.0]),
                                          s.heading_deg, s.tilt_deg))


def test_planner_memory_stays_within_budget_and_plans_do_not_change(plans):
    scene = sample_scene("single_tower")
    bounded = pipeline.Planner(memory_bytes=2 * MB)
    unbounded = plans.planner("single_tower")
    for k in range(5):
        edited = _start_moved(scene, k)
        got = bounded.plan(edited)
        want = unbounded.plan(edited)
        assert np.array_equal(got.trajectory.positions_m, want.trajectory.positions_m)
        memo = bounded.memory
        cache.flush_writes()  # the route levels built ahead after the plan are measured too
        # over this small budget, what is left after a request is what it used, nothing older
        assert all(entry[2] == memo._request for entry in memo._entries.values())
        assert memo.nbytes == sum(entry[1] for entry in memo._entries.values())
        assert memo.nbytes == sum(cache.nbytes_of(entry[0]) for entry in memo._entries.values())
    assert bounded.memory.evictions > 0


def test_a_restarted_planner_plans_from_disk(plans, monkeypatch):
    scene = sample_scene("sea_world")
    first = plans.result("sea_world")
    calls = []
    monkeypatch.setattr(pipeline, "plan_moves", lambda *a: calls.append("moves"))
    monkeypatch.setattr(pipeline, "transition_table", lambda *a: calls.append("transitions"))
    cache.flush_writes()
    cache._PENDING.clear()  # nothing from this process's memory: only the files
    again = pipeline.Planner().plan(scene)  # a new process would find the same files
    assert calls == [], "moves and transitions come from the disk cache"
    assert np.array_equal(again.trajectory.positions_m, first.trajectory.positions_m)
    assert again.landmarks == first.landmarks and again.chosen == first.chosen


def test_what_a_planner_uses_from_memory_stays_fresh_on_disk(plans):
    scene = sample_scene("single_tower")
    planner = plans.planner("single_tower")
    planner.plan(scene)
    cache.flush_writes()
    memo = planner.memory
    kept = {entry[4] for entry in memo._entries.values() if entry[4] is not None and entry[2] == memo._request}
    assert {k.split("-")[0] for k in kept} >= {"field", "moves", "edges"}
    files = [cache.cache_dir() / f"{k}.npz" for k in kept]
    long_ago = time.time() - 10_000
    for path in files:
        os.utime(path, (long_ago, long_ago))
    planner.plan(scene)  # all from memory: no file is read
    stale = [p.name for p in files if p.stat().st_mtime < long_ago + 1]
    assert not stale, "entries used from memory are touched on disk, so pruning keeps them"


def test_disk_entries_of_other_code_are_not_used(plans, monkeypatch):
    scene = sample_scene("single_tower")
    plans.result("single_tower")
    real = cache.source_version
    monkeypatch.setattr(cache, "source_version", lambda *modules: "edited-" + real(*modules))
    calls = []
    real_moves = pipeline.plan_moves
    monkeypatch.setattr(pipeline, "plan_moves", lambda *a: calls.append("moves") or real_moves(*a))
    pipeline.Planner().plan(scene)
    assert calls == ["moves"], "a code change invalidates the stored moves"


# ---- the disk cache's size bound -------------------------------------------------------------


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """A private cache folder of this test, with the limit set through the environment (once
    the work earlier tests left to the background writer is done: under this test's limit, its
    writes would prune their folder)."""
    cache.flush_writes()
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "cache"))
    monkeypatch.setattr(cache, "_USED", set())
    return cache.cache_dir()


def _entry(i: int) -> dict[str, np.ndarray]:
    return {"a": np.full(5000, float(i))}  # 40 KB


def _sizes(folder) -> dict[str, int]:
    return {p.stem: p.stat().st_size for p in folder.glob("*.npz")}


def test_the_disk_cache_stays_within_its_limit_and_removes_the_least_recently_used(folder, monkeypatch):
    monkeypatch.setenv(cache.LIMIT_VAR, "4")
    now = time.time()
    for i in range(30):
        path = cache.save(f"e{i:02d}", _entry(i))
        os.utime(path, (now - 1000 + i, now - 1000 + i))  # e00 is the oldest
    cache.flush_writes()
    assert len(_sizes(folder)) == 30, "within the limit nothing goes"
    cache.begin_request()
    assert cache.load("e00")["a"][0] == 0.0 and cache.load_object("e01") is None  # both read: touched
    monkeypatch.setenv(cache.LIMIT_VAR, "0.5")
    cache.begin_request()
    cache.save("new", _entry(99))
    cache.flush_writes()
    left = _sizes(folder)
    assert sum(left.values()) <= 0.5 * MB
    assert {"new", "e00", "e01"} <= set(left), "the most recently used entries stay"
    kept = sorted(int(k[1:]) for k in left if k.startswith("e") and k not in ("e00", "e01"))
    assert kept and kept == list(range(30 - len(kept), 30)), "the older entries went first"


def test_work_run_later_writes_to_the_cache_folder_it_was_queued_for(folder, tmp_path, monkeypatch):
    """Work a plan queued for later (route levels built ahead) keeps to that plan's cache
    folder, though the process has moved on to another by the time it runs."""
    started, release = threading.Event(), threading.Event()
    cache.run_later(lambda: started.set() or release.wait(10))  # holds the writer
    started.wait(10)
    cache.run_later(lambda: cache.save_object_later("ahead", {"a": np.arange(3.0)}))
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "next"))
    release.set()
    cache.flush_writes()
    assert "ahead" in _sizes(folder) and not (tmp_path / "next").exists()


def test_many_writes_stay_within_the_limit_but_never_lose_what_the_request_wrote(folder, monkeypatch):
    monkeypatch.setenv(cache.LIMIT_VAR, "0.25")
    cache.begin_request()
    for i in range(10):  # one request writing 400 KB: all of it stays for now
        cache.save_object_later(f"req-{i}", Route(np.full((1600, 3), float(i)), 1.0, 20.0, False))
    cache.flush_writes()
    assert len(_sizes(folder)) == 10
    for r in range(60):  # then many requests of one entry each
        cache.begin_request()
        cache.save(f"later-{r:02d}", _entry(r))
    cache.flush_writes()
    left = _sizes(folder)
    assert sum(left.values()) <= 0.25 * MB
    assert "later-59" in left and not any(k.startswith("req-") for k in left)


def test_a_file_removed_by_another_process_is_a_miss_not_an_error(folder, monkeypatch):
    for i in range(8):
        cache.save(f"f{i}", _entry(i))
    cache.flush_writes()
    real_scandir = os.scandir

    class StaleListing:  # what a listing says after another process removed half of it
        def __init__(self, path):
            with real_scandir(path) as it:
                self.entries = list(it)
            for entry in self.entries[::2]:
                os.unlink(entry.path)

        def __enter__(self):
            return iter(self.entries)

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(os, "scandir", StaleListing)
    monkeypatch.setenv(cache.LIMIT_VAR, "0")
    cache.begin_request()
    assert cache.prune(folder) == 0
    monkeypatch.setattr(os, "scandir", real_scandir)
    assert all(cache.load(f"f{i}") is None and cache.load_object(f"f{i}") is None for i in range(8))


_HAMMER = """
import random, sys
import numpy as np
from planner import cache
me, other = sys.argv[1], sys.argv[2]
for i in range(250):
    cache.begin_request()
    cache.save(f"p{me}-{i}", {"a": np.full(2500, float(i))})
    j = random.randrange(i + 1)
    for key in (f"p{me}-{j}", f"p{other}-{j}"):
        got = cache.load(key)
        assert got is None or got["a"][0] == j, key
    if i % 10 == 0:
        cache.prune(cache.cache_dir())
cache.flush_writes()
print("ok")
"""


def test_two_processes_share_a_small_cache_folder(folder, monkeypatch):
    monkeypatch.setenv(cache.LIMIT_VAR, "0.2")
    root = Path(__file__).parents[1]
    runs = [subprocess.Popen([sys.executable, "-c", _HAMMER, a, b], cwd=root, text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE) for a, b in ("ab", "ba")]
    for run in runs:
        out, err = run.communicate(timeout=120)
        assert run.returncode == 0 and out.strip() == "ok", err
    assert sum(_sizes(folder).values()) <= (1 + 2 * cache.RESCAN_SHARE) * 0.2 * MB
    assert not list(folder.glob(".*.tmp"))


def test_a_bad_cache_limit_is_named_and_the_default_used(monkeypatch):
    for bad in ("lots", "-1", "inf"):
        monkeypatch.setenv(cache.LIMIT_VAR, bad)
        with pytest.warns(UserWarning, match=f"FLYBY_CACHE_MAX_MB='{bad}' is not a number of megabytes"):
            assert cache.size_limit() == cache.DEFAULT_LIMIT_MB * MB
    monkeypatch.setenv(cache.LIMIT_VAR, "12.5")
    assert cache.size_limit() == 12.5 * MB
