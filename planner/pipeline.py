"""The whole method, stage by stage, with caching by inputs (DESIGN §1).

field -> moves -> transitions -> chain -> smoothing. A :class:`Planner` keeps every stage's
results keyed by exactly what they depend on, so that after one key view moves only that
landmark's moves and the transitions touching them are recomputed. In memory the results live
in one :class:`planner.cache.MemoryCache`, bounded by bytes, that keeps whatever the current
request uses, so a long editing session does not grow without end. On disk, fields are cached
by :mod:`planner.field.quality`, moves and transitions here, under keys that include a digest of
the code computing them: a restarted studio plans the same scene from disk.
"""

from __future__ import annotations

import dataclasses
import functools
import gc
import hashlib
import itertools
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import shapely

from planner import cache
from planner.chain.routes import LevelClearance, Route, RoutePlanner, ZoneGraphs
from planner.chain.set_tsp import ChainSolution, solve_set_tsp
from planner.chain.transitions import Node, edge_pairs, transition_camera, transition_table
from planner.errors import PlanningError, RequestError
from planner.field.quality import FIELD_CODE, ViewQualityField, compute_field, field_key
from planner.flight.smoothing import SmoothingError, assemble
from planner.flight.trajectory import Trajectory
from planner.moves.local import LocalMove, MoveSet, plan_moves
from planner.safety import PairDistance, Safety
from planner.scene import Pose, Role, Scene

Progress = Callable[[str, float], None]
_RETRIES = 6  # chain re-solves after a transition or move fails to smooth safely
CLEARANCE_REACH_M = 60.0  # structures farther from the flight than this do not set its clearance
CLEARANCE_BATCH = 64  # min_clearance measures every point of so few; pairs taken at a time
CLEARANCE_RUN = 32  # successive points whose nearby zones min_clearance looks up together
MEMORY_BUDGET_BYTES = 192 * 2**20  # results of earlier edits kept beyond what a plan uses
# code that moves and transitions depend on (and what it imports, which source_version follows):
# an edit to any of it invalidates their disk entries
_MOVES_CODE = ("planner.moves", *FIELD_CODE)
_EDGES_CODE = _MOVES_CODE + ("planner.chain.polylines", "planner.chain.routes", "planner.chain.transitions")
_ROUTES_CODE = ("planner.chain.routes",)  # the route graphs' distance maps and corners (and what it imports)


@dataclass(frozen=True)
class ChainInfo:
    solver: str
    optimal: bool
    cost: float


@dataclass(frozen=True)
class PlanResult:
    """Everything a plan produced, for the CLI, the studio and the exporters."""

    landmarks: tuple[str, ...]  # in visiting order
    fields: dict[str, ViewQualityField]
    moves: dict[str, MoveSet]
    chosen: dict[str, int]  # landmark -> index into its candidates
    reversed: dict[str, bool]  # landmark -> flown end to start
    transitions: tuple[np.ndarray, ...]  # the chosen routes before smoothing, in flying order
    trajectory: Trajectory
    min_clearance_m: float
    chain: ChainInfo
    timings_s: dict[str, float]
    warnings: tuple[str, ...] = ()

    @property
    def candidates(self) -> dict[str, tuple[LocalMove, ...]]:
        return {name: ms.candidates for name, ms in self.moves.items()}

    @property
    def length_m(self) -> float:
        return self.trajectory.length_m


def _digest(*parts: object) -> str:
    h = hashlib.sha1()
    for p in parts:
        h.update(p.tobytes() if isinstance(p, np.ndarray) else repr(p).encode())
    return h.hexdigest()


def scene_key(scene: Scene) -> str:
    """Hash of the geometry and settings every stage depends on (not the flight request)."""
    terrain = [scene.terrain.digest] if scene.terrain is not None else []
    return cache.hasher([repr(scene.settings), *terrain], _structures_hashed(scene.structures)).hexdigest()


_HASHED: list[tuple[tuple, object]] = []  # the last structure tuples hashed (held, so ids stay unique)


def _structures_hashed(st: tuple):
    """The digest state after what :func:`scene_key` hashes of the structures: footprints,
    heights, roles. An edit of the request keeps the scene's tuple of (frozen) structures, so
    the plans of an editing session do not encode and hash a city's thousands of footprints
    again (London: 15 ms, twice a plan; then 1-2 ms of hashing each time)."""
    for held, state in _HASHED:
        if held is st:
            return state
    footprints = shapely.to_wkb(np.array([s.footprint for s in st], dtype=object)) if st else []
    numbers = np.array([(s.height_m, s.base_m) for s in st], float)
    state = cache.hasher([*footprints, numbers.tobytes(), repr([(s.role.value, s.group) for s in st])])
    _HASHED[:] = [(st, state), *_HASHED[:1]]
    return state


@dataclass(frozen=True)
class EdgeBlock:
    """The chain edges from one node group to another (start view, end view, a landmark's moves)."""

    cost: np.ndarray  # (n_from, n_to), inf where there is no edge or no route
    routes: tuple[Route | None, ...]  # row-major over (from, to)
    switch_m: np.ndarray  # (n_from, n_to), where along each route the camera pans


_FROZEN: list[bool] = []  # whether freeze_imports ran in this process


def freeze_imports() -> None:
    """Once per process, for a process that plans edit after edit (the studio, ``flyby plan``, the
    benchmarks), after its imports: move every object the garbage collector tracks so far (the
    imported libraries' modules, classes and functions: 76,000 of the 80,000 a planning process
    holds) out of its collections (gc.freeze). A full collection scanned them all, 30-45 ms, in
    the middle of one key-view replan in ten or twenty (Sea World: 2 of 30 edits); without them
    it scans a few thousand (2-6 ms). They then live as long as the process; what was already
    garbage goes first (gc.collect). The collector's policy is the process's: a Planner does not
    set it, its caller does."""
    if not _FROZEN:
        _FROZEN.append(True)
        gc.collect()
        gc.freeze()


class Planner:
    """Plans flights for successive edits of a scene, reusing what an edit did not change."""

    def __init__(self, *, disk_cache: bool = True, memory_bytes: int = MEMORY_BUDGET_BYTES):
        self.disk_cache = disk_cache
        self.memory = cache.MemoryCache(memory_bytes)

    def safety(self, scene: Scene) -> Safety:
        key = ("safety", scene_key(scene))
        found = self.memory.get(key)
        return found if found is not None else self.memory.put(key, Safety.of(scene), grows=True)

    def plan(self, scene: Scene, progress: Progress | None = None) -> PlanResult:
        """Plan the scene's flight request; raises RequestError / PlanningError with a reason."""
        self.memory.begin()
        cache.begin_request()
        ahead: list[tuple[str, tuple, ZoneGraphs]] = []
        try:
            with cache.writes_held():  # written once the plan is out: they would slow it down
                result = self._plan(scene, progress or (lambda stage, fraction: None), ahead)
        finally:
            self.memory.settle()
        for skey, key, graphs in ahead:  # after the plan, so that it does not wait for them
            cache.run_later(functools.partial(self._build_ahead, skey, key, graphs))
        return result

    def _build_ahead(self, skey: str, key: tuple, graphs: ZoneGraphs) -> None:
        """The route levels an edit may need next (:meth:`ZoneGraphs.build_ahead`); the graphs
        and the scene's level clearance are measured again in the memory cache once built. Only
        speed depends on it: a graph is the same whether built here or on demand."""
        if graphs.build_ahead():
            self.memory.measure(key, graphs)
            self.memory.measure(("clearance", skey), graphs.clearance)

    def _plan(self, scene: Scene, report: Progress, ahead: list) -> PlanResult:
        t_total = time.perf_counter()
        timings: dict[str, float] = {}
        req = scene.request
        if req.start is None or req.end is None:
            raise RequestError("the flight needs a start view and an end view")
        names = [lm.name for lm in scene.landmarks]
        if not names:
            raise RequestError("the scene has no landmarks: mark at least one building as a landmark")
        order = list(req.order) if req.order else None
        if order is not None:
            for n in order:
                scene.landmark(n)
            if sorted(order) != sorted(names):
                missing = sorted(set(names) - set(order))
                raise RequestError(f"the visiting order must name every landmark once (missing: {', '.join(missing) or 'none'}; "
                                   f"given: {', '.join(order)})")
        skey = scene_key(scene)
        safety = self.safety(scene)
        for label, pose in (("start", req.start), ("end", req.end)):
            if not safety.flyable(pose.xyz[None])[0]:
                zone = safety.zone_index(pose.xyz[None])[0]
                why = f"inside the no-fly zone of {safety.structures[zone].label}" if zone >= 0 else \
                    f"outside the flight altitudes [{safety.floor_m:g}, {safety.ceiling_m:g}] m" \
                    if safety.terrain is None else safety.altitude_problem(pose.xyz)
                raise RequestError(f"the {label} view is {why}")

        t = time.perf_counter()
        fields = {}
        for i, name in enumerate(names):
            report("field", i / len(names))
            fields[name] = self._field(scene, skey, name, safety)
        timings["field"] = time.perf_counter() - t

        t = time.perf_counter()
        moves = {}
        for i, name in enumerate(names):
            report("moves", i / len(names))
            moves[name] = self._moves(scene, skey, name, fields[name], safety,
                                      tuple(k for k in req.keyviews if k.landmark == name))
        timings["moves"] = time.perf_counter() - t
        warnings: list[str] = [w for name in names for w in moves[name].warnings]

        report("transitions", 0.0)
        t = time.perf_counter()
        nodes = [Node.of_pose(req.start), Node.of_pose(req.end)]
        clusters = []
        for name in names:
            ids = []
            for j, mv in enumerate(moves[name].candidates):
                for rev in (False, True):
                    ids.append(len(nodes))
                    nodes.append(Node.of_move(mv, j, rev))
            clusters.append(ids)
        costs, routes, switch_m = self._transitions(scene, skey, safety, nodes, fields, names, ahead)
        timings["transitions"] = time.perf_counter() - t

        report("chain", 0.0)
        t = time.perf_counter()
        node_costs = np.array([n.cost for n in nodes])
        cluster_order = [names.index(n) for n in order] if order else None
        for _ in range(_RETRIES):
            solution = self._solve(costs, clusters, cluster_order, node_costs, names, nodes)
            chain_nodes = [nodes[i] for i in solution.path]
            chain_routes = [routes[(a, b)] for a, b in zip(solution.path[:-1], solution.path[1:])]
            cameras = [transition_camera(nodes[a], nodes[b], switch_m[a, b], fields,
                                         scene.settings.transition_speed_m_s)
                       for a, b in zip(solution.path[:-1], solution.path[1:])]
            try:
                trajectory = assemble(chain_nodes, chain_routes, cameras, safety)
                break
            except SmoothingError as exc:
                warnings.append(f"replanned: {exc}")
                if exc.piece % 2 == 1:
                    a, b = solution.path[exc.piece // 2], solution.path[exc.piece // 2 + 1]
                    costs[a, b] = np.inf
                else:
                    bad = nodes[solution.path[exc.piece // 2]]
                    for i, n in enumerate(nodes):
                        if n.landmark == bad.landmark and n.move == bad.move:
                            costs[i, :] = costs[:, i] = np.inf
        else:
            raise PlanningError("no safe smooth flight found: " + "; ".join(warnings[-2:]))
        timings["chain"] = time.perf_counter() - t

        report("clearance", 0.0)
        t = time.perf_counter()
        step = max(1, len(trajectory) // 2000)
        clearance = min_clearance(safety, trajectory.positions_m[::step])
        timings["clearance"] = time.perf_counter() - t
        timings["total"] = time.perf_counter() - t_total
        visit = [nodes[i] for i in solution.path[1:-1]]
        report("done", 1.0)
        return PlanResult(
            landmarks=tuple(n.landmark for n in visit),
            fields=fields,
            moves=moves,
            chosen={n.landmark: n.move for n in visit},
            reversed={n.landmark: n.reverse for n in visit},
            transitions=tuple(r.points for r in chain_routes),
            trajectory=trajectory,
            min_clearance_m=clearance,
            chain=ChainInfo(solution.solver, solution.optimal, solution.cost),
            timings_s=timings,
            warnings=tuple(warnings),
        )

    def _solve(self, costs, clusters, order, node_costs, names, nodes) -> ChainSolution:
        try:
            return solve_set_tsp(costs, clusters, start=0, end=1, order=order, node_costs=node_costs)
        except PlanningError as exc:
            unreachable = [n for n, ids in zip(names, clusters) if not np.isfinite(costs[:, ids]).any()]
            if unreachable:
                raise PlanningError(f"no safe route reaches landmark {', '.join(unreachable)} "
                                    "from the others or from the start view") from exc
            if not np.isfinite(costs[:, 1]).any():
                raise PlanningError("no safe route reaches the end view from any landmark "
                                    "(is it walled in by buildings above the ceiling?)") from exc
            raise

    def _recall(self, key: tuple, code: tuple[str, ...]) -> object | None:
        """The result stored under ``key`` in memory, else on disk (then kept in memory), else None."""
        found = self.memory.get(key)
        if found is None and self.disk_cache:
            disk_key = self._disk_key(key, code)
            found = cache.load_object(disk_key)
            if found is not None:
                self.memory.put(key, found, disk_key=disk_key)
        return found

    def _keep(self, key: tuple, value: object, code: tuple[str, ...]) -> object:
        if not self.disk_cache:
            return self.memory.put(key, value)
        disk_key = self._disk_key(key, code)
        cache.save_object_later(disk_key, value)
        return self.memory.put(key, value, disk_key=disk_key)

    @staticmethod
    def _disk_key(key: tuple, code: tuple[str, ...]) -> str:
        return f"{key[0]}-" + cache.digest([cache.source_version(*code), *key])[:32]

    def _field(self, scene: Scene, skey: str, name: str, safety: Safety) -> ViewQualityField:
        key = ("field", skey, name)
        found = self.memory.get(key)
        if found is None:
            found = self.memory.put(key, compute_field(scene, name, safety, cache=self.disk_cache),
                                    disk_key=field_key(scene, name) if self.disk_cache else None)
        return found

    def _moves(self, scene: Scene, skey: str, name: str, field: ViewQualityField, safety: Safety,
               mine: tuple) -> MoveSet:
        key = ("moves", skey, name, repr(mine))
        found = self._recall(key, _MOVES_CODE)
        if found is None:
            found = self._keep(key, plan_moves(scene, name, field, safety, mine), _MOVES_CODE)
        return found

    def _transitions(self, scene: Scene, skey: str, safety: Safety, nodes: list[Node],
                     fields: dict[str, ViewQualityField], names: list[str], ahead: list):
        """Cost matrix, routes and camera pans of every chain edge, reusing blocks whose node groups
        did not change.

        A group is the start view, the end view or one landmark's moves; the edges between two
        groups are cached (in memory and on disk) as one :class:`EdgeBlock`. The missing blocks'
        edges are routed together, in one batch. The route graphs used go to ``ahead`` (the
        levels next to theirs are built after the plan).
        """
        groups = [[0], [1]] + [[i for i, n in enumerate(nodes) if n.landmark == name] for name in names]
        group_of = {i: g for g, members in enumerate(groups) for i in members}
        keys = [_digest(n.landmark, n.positions_m, n.heading_deg, n.tilt_deg) for n in nodes]
        gkeys = [_digest(*(keys[i] for i in members)) for members in groups]
        pairs = edge_pairs(nodes)
        wanted = sorted({(group_of[u], group_of[v]) for u, v in pairs})
        block_key = {b: ("edges", skey, gkeys[b[0]], gkeys[b[1]]) for b in wanted}
        blocks = {b: self._recall(block_key[b], _EDGES_CODE) for b in wanted}
        missing = [b for b in wanted if blocks[b] is None]
        graphs_key, graphs = self._zone_graphs(scene, skey, safety, fields, build=bool(missing))
        if missing:
            todo = [(u, v) for u, v in pairs if blocks[(group_of[u], group_of[v])] is None]
            points = np.array([nodes[u].exit for u in range(len(nodes))] +
                              [nodes[v].entry for v in range(len(nodes))])
            endpoint_of = {(i, "exit"): i for i in range(len(nodes))}
            endpoint_of.update({(i, "entry"): len(nodes) + i for i in range(len(nodes))})
            table = transition_table(nodes, fields, RoutePlanner(graphs, points), endpoint_of, todo)
            ahead.append((skey, graphs_key, graphs))
            for b in missing:
                rows, cols = groups[b[0]], groups[b[1]]
                block = EdgeBlock(table.cost[np.ix_(rows, cols)].copy(),
                                  tuple(table.routes.get((u, v)) for u in rows for v in cols),
                                  table.switch_m[np.ix_(rows, cols)].copy())
                blocks[b] = self._keep(block_key[b], block, _EDGES_CODE)
        n = len(nodes)
        costs, switch_m = np.full((n, n), np.inf), np.full((n, n), np.nan)
        routes = {}
        for (gu, gv), block in blocks.items():  # a block holds every pair between its two groups
            rows, cols = groups[gu], groups[gv]
            costs[np.ix_(rows, cols)] = block.cost
            switch_m[np.ix_(rows, cols)] = block.switch_m
            routes.update((pair, r) for pair, r in zip(itertools.product(rows, cols), block.routes)
                          if r is not None)
        return costs, routes, switch_m

    def _zone_graphs(self, scene: Scene, skey: str, safety: Safety, fields: dict[str, ViewQualityField],
                     build: bool = True) -> tuple[tuple, ZoneGraphs | None]:
        """Route graphs over the area around the landmarks' viewing spaces and the views, with
        their memory cache key.

        With ``build=False`` only what is in memory (None if not), so that a plan whose edges
        are all cached still keeps its scene's graphs from being evicted.
        """
        req = scene.request
        pad = 300.0 + max((f.max_distance_m for f in fields.values()), default=0.0)
        pts = [req.start.xyz[:2], req.end.xyz[:2]] + [f.centroid_m[:2] for f in fields.values()]
        lo, hi = np.min(pts, axis=0) - pad, np.max(pts, axis=0) + pad
        key = ("graphs", _digest(skey, np.round(lo, -1), np.round(hi, -1)))
        clearance = self.memory.get(("clearance", skey))
        graphs = self.memory.get(key)
        if graphs is not None and graphs.clearance is clearance:
            return key, graphs
        if not build:
            return key, None
        if clearance is None:
            disk_key = self._disk_key(("clearance", skey), _ROUTES_CODE) if self.disk_cache else None
            clearance = self.memory.put(("clearance", skey), LevelClearance(safety, disk_key), grows=True)
        return key, self.memory.put(key, ZoneGraphs(safety, shapely.box(*np.round(lo, -1), *np.round(hi, -1)),
                                                    clearance), grows=True)


def min_clearance(safety: Safety, points: np.ndarray, reach_m: float = CLEARANCE_REACH_M) -> float:
    """``safety.clearance(points, reach_m).min()``, measuring only what could hold it: for the
    structures by :func:`_least_structure_clearance`, for the terrain by
    :meth:`Terrain.least_distance`."""
    pts = np.asarray(points, float).reshape(-1, 3)
    if len(pts) <= CLEARANCE_BATCH:
        return float(safety.clearance(pts, reach_m).min())
    best = _least_structure_clearance(safety, pts, reach_m)
    if safety.terrain is not None:
        best = min(best, safety.terrain.least_distance(pts, reach_m))
    return best


def _least_structure_clearance(safety: Safety, pts: np.ndarray, reach_m: float) -> float:
    """The least distance from the points (N,3) to a structure, at most ``reach_m``.

    The distance to a prism is at least the plan distance to its footprint's bounding box and
    the height above its top (or below its base). (point, structure) pairs are taken in the
    order of that bound, CLEARANCE_BATCH at a time, until it reaches the least distance found;
    in a batch, the pairs whose prism (footprint and height range) is nearer than that are
    measured, each against that structure alone. London's key-view replan has 50,000 pairs and
    measures 3 (it measured 64 points against a collision model of the 29 structures near
    them, 7 ms to build). A structure whose zone is farther than reach - r_s from a point in
    plan is farther than the reach from it, so the zones near runs of points
    (:func:`_near_runs`) hold every pair that can count. fcl's distance to a model is its least
    distance to a triangle: the same value whether the model holds one structure or many.
    """
    near_m = max(reach_m - safety.radius_m, 1.0)  # the reach Safety.clearance queries zones with
    runs, structures = _near_runs(safety, pts, near_m)
    bound = _lower_bounds(safety, pts, runs, structures).ravel()  # pair k * RUN + i: point i of run k
    left = np.flatnonzero(bound < reach_m)
    distance = PairDistance(safety)
    best = float(reach_m)
    while len(left):
        if len(left) > CLEARANCE_BATCH:  # the next least bounds, then the rest
            first = np.argpartition(bound[left], CLEARANCE_BATCH)[:CLEARANCE_BATCH]
            batch, left = left[first], np.delete(left, first)
        else:
            batch, left = left, left[:0]
        if bound[batch].min() >= best + _BOUND_SLACK_M:
            break
        point = runs[batch // CLEARANCE_RUN] * CLEARANCE_RUN + batch % CLEARANCE_RUN
        structure = structures[batch // CLEARANCE_RUN]
        prism = _prism_distances(safety, pts[point], structure) - _BOUND_SLACK_M
        for k in np.argsort(prism, kind="stable").tolist():
            if prism[k] >= best:
                break
            best = min(best, distance(pts[point[k]], int(structure[k])))
    return best


_BOUND_SLACK_M = 1e-6  # fcl's distances may fall short of the exact ones by rounding


def _prism_distances(safety: Safety, pts: np.ndarray, structures: np.ndarray) -> np.ndarray:
    """Distance from each point (N,3) to the prism of the structure paired with it (N,): exact
    outside the prism (0 inside), from the footprint's plan distance and the height range."""
    plan = shapely.distance(safety.footprints[structures], shapely.points(pts[:, 0], pts[:, 1]))
    base, top = safety.prism_bounds[structures, 4], safety.prism_bounds[structures, 5]
    return np.hypot(plan, np.maximum(np.maximum(pts[:, 2] - top, base - pts[:, 2]), 0.0))


def _near_runs(safety: Safety, pts: np.ndarray, near_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(run, structure) index pairs, run k being points k * CLEARANCE_RUN onwards: every zone
    whose bounding box is within ``near_m`` of a point of the run on both plan axes.

    The zone tree is queried with one box per run of successive points (a flight's samples are
    metres apart), not one per point (Sea World's 2,390 flight points: 9 -> 5.5 ms CPU for the
    least clearance). A zone that only the run's box reaches is more than ``near_m`` from the
    point on one axis, so its lower bound in :func:`_least_structure_clearance` is beyond the
    reach and bounds nothing.
    """
    starts = np.arange(0, len(pts), CLEARANCE_RUN)
    lo = np.minimum.reduceat(pts[:, :2], starts, axis=0) - near_m
    hi = np.maximum.reduceat(pts[:, :2], starts, axis=0) + near_m
    return safety.tree.query(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]))


def _lower_bounds(safety: Safety, pts: np.ndarray, runs: np.ndarray, structures: np.ndarray) -> np.ndarray:
    """(K, CLEARANCE_RUN): per (run, structure) pair and point of the run, at most the point's
    distance to the structure's prism (inf past the last point): the plan distance to its
    footprint's bounding box or the height above its top (below its base)."""
    padded = np.full((-(-len(pts) // CLEARANCE_RUN) * CLEARANCE_RUN, 3), np.nan)
    padded[:len(pts)] = pts
    x, y, z = (padded[:, a].reshape(-1, CLEARANCE_RUN)[runs] for a in range(3))
    box = safety.prism_bounds[structures].T[:, :, None]  # (6, K, 1)
    gx = np.maximum(np.maximum(box[0] - x, x - box[2]), 0.0)
    gy = np.maximum(np.maximum(box[1] - y, y - box[3]), 0.0)
    bound = np.maximum(np.hypot(gx, gy), np.maximum(z - box[5], box[4] - z))
    return np.where(np.isnan(bound), np.inf, bound)


def plan(scene: Scene, *, progress: Progress | None = None, planner: Planner | None = None) -> PlanResult:
    """Plan a scene's flight request in one call (a fresh :class:`Planner` unless one is given)."""
    return (planner or Planner()).plan(scene, progress)


def without_landmarks(scene: Scene, keep: list[str]) -> Scene:
    """The scene with only the named landmarks kept; the others become obstacles."""
    for n in keep:
        scene.landmark(n)
    structures = tuple(
        dataclasses.replace(s, role=Role.OBSTACLE, group="")
        if s.role is Role.LANDMARK and (s.group or s.label) not in keep else s
        for s in scene.structures
    )
    req = scene.request
    order = tuple(n for n in req.order if n in keep) if req.order else None
    return dataclasses.replace(scene, structures=structures, request=dataclasses.replace(
        req, order=order, keyviews=tuple(k for k in req.keyviews if k.landmark in keep)))


def with_default_views(scene: Scene) -> Scene:
    """Missing start and end views placed south-west and north-east of the landmarks, facing them.

    For files that carry no flight request (OSM, CityJSON): each view lies ``3 r_s`` beyond a
    corner of the landmarks' extent at ``h_min + 20 m``, moved outwards until no no-fly zone
    stands between it and the ground (the drone takes off below its first view); a RequestError
    asks for the views when no such place is found.
    """
    req = scene.request
    if req.start is not None and req.end is not None:
        return scene
    if not scene.landmarks:
        raise RequestError("the scene has no landmarks: mark at least one building as a landmark")
    safety = Safety.of(scene)
    x0, y0, x1, y1 = shapely.union_all([scene.landmark_footprint(lm.name) for lm in scene.landmarks]).bounds
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    alt = min(safety.floor_m + 20.0, safety.ceiling_m)
    column = np.linspace(0.0, alt, 8)

    def view(corner: np.ndarray, which: str) -> Pose:
        out = (corner - centre) / (np.linalg.norm(corner - centre) or 1.0)
        for step in range(3, 40):
            x, y = corner + out * step * safety.radius_m
            ground = float(scene.ground(np.array([[x, y]]))[0])  # 0 on flat ground
            points = np.column_stack([np.full_like(column, x), np.full_like(column, y), ground + column])
            if np.isfinite(ground) and (safety.zone_index(points) < 0).all() \
                    and not safety.out_of_altitude(points[-1:])[0]:
                dx, dy = centre - (x, y)
                return Pose((float(x), float(y), ground + alt), float(np.degrees(np.arctan2(dx, dy))),
                            -15.0)
        raise RequestError(f"no free place for the {which} view near the landmarks; give one")

    return scene.with_request(dataclasses.replace(
        req, start=req.start or view(np.array([x0, y0]), "start"),
        end=req.end or view(np.array([x1, y1]), "end")))
