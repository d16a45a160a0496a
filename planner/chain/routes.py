"""Shortest collision-free routes between many points, around the no-fly zones (paper §5.1).

A 2.5D drone path either keeps between its endpoints' altitudes and goes around every zone that
reaches that high, or climbs to a cruise level, goes around what is taller still, and descends.
For each altitude level we build one visibility graph over the convex corners of the merged,
slightly grown zones plus every route endpoint, and run Dijkstra from all endpoints at once:
thousands of routes then cost one graph per level, not one search each. Over a terrain model the
ground that rises within r_s of a level, and the valleys where the level is above the ceiling,
are obstacles of that level too (:class:`_TerrainSight`), so a route goes around a hill or climbs
over it; every candidate leg is then checked against the terrain exactly.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
import shapely
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import Polygon

from planner import cache
from planner.chain.polylines import arc_lengths, interp, resample, split, stack
from planner.safety import Safety
from planner.terrain import TerrainLimits

LEVEL_STEP_M = 20.0  # altitude levels are multiples of this
MIN_STEP_CELLS = 1.8  # shortest step of the sight-line march, in raster cells
GRAPH_MARGIN_M = 4.0  # corners sit this far outside the zones, so smoothing has room
GRAPH_STUB_CELLS = 3.5  # a sight line's ends not traced (tested exactly): beyond an endpoint's dilated cells
HULL_BLOCK = 8  # samples merged into one step of a climb-over route's height profile
FREE_STEPS_PER_CELL = 16  # distance maps hold whole sixteenths of a cell (uint16, rounded down)
CORNER_GRAPHS_KEPT = 64  # corner graphs kept per scene for regions that meet the same zones
SCALAR_LINES = 8  # a trace steps its last few lines one by one (most of its steps, past zones)


@dataclass(frozen=True)
class Route:
    """A polyline route (P, 3) with its length, or None when no route exists at any level."""

    points: np.ndarray
    length_m: float
    level_m: float
    climbs: bool  # True when the route climbs to ``level_m`` and descends again


class _LevelGraph:
    """Visibility among the convex corners of the zones taller than one level, in a region.

    Corner-to-corner sight lines do not depend on the route endpoints, so they are built once;
    an endpoint's sight lines are cached by its coordinates. Without terrain, the graphs of
    regions that meet the same zones share all of that (:class:`_Sights`).
    """

    _NOT_OWNED = ("raster", "free_m")  # the safety's and the LevelClearance's (cache.nbytes_of)

    def __init__(self, safety: Safety, level_m: float, region: Polygon, clearance: LevelClearance,
                 terrain: bool = True):
        tall = np.flatnonzero((safety.tops >= level_m) & shapely.intersects(safety.zones, region)).tolist()
        self.terrain = (_TerrainSight(safety.limits, level_m, region)
                        if terrain and safety.limits is not None else None)
        self.raster = safety.raster
        self.free_m = clearance.free_m(level_m)
        self.free_unit_m = self.raster.cell / FREE_STEPS_PER_CELL
        self.stub_m = GRAPH_STUB_CELLS * self.raster.cell  # beyond the dilated cells next to an endpoint
        # regions meeting the same zones share corners and sight lines (the terrain is cut to the region)
        key = (level_m, tuple(tall)) if self.terrain is None else None
        if key is None or key not in clearance.corner_graphs:
            stored = clearance.recall("corners", key) if key is not None else None
            if stored is not None:
                self.shared = _Sights(stored["corners"], (stored["i"], stored["j"]))
            else:
                grown = shapely.union_all(clearance.grown[tall]) if tall else Polygon()
                grown = shapely.simplify(shapely.buffer(grown, 1.0, join_style="mitre"), 0.9)
                if self.terrain is not None:
                    grown = shapely.union_all([grown, self.terrain.outline])
                corners = _convex_corners(grown)
                i, j = np.triu_indices(len(corners), 1)
                ok = self.visible(corners[i], corners[j])
                self.shared = _Sights(corners, (i[ok], j[ok]))
                if key is not None:
                    clearance.keep("corners", key, dict(corners=corners, i=i[ok], j=j[ok]))
            if key is not None:
                clearance.corner_graphs[key] = self.shared
                while len(clearance.corner_graphs) > CORNER_GRAPHS_KEPT:
                    clearance.corner_graphs.popitem(last=False)
        else:
            self.shared = clearance.corner_graphs[key]
            clearance.corner_graphs.move_to_end(key)
        self.corners, self.corner_edges = self.shared.corners, self.shared.corner_edges

    def visible(self, a: np.ndarray, b: np.ndarray, skip_a: np.ndarray | float = 0.0,
                skip_b: np.ndarray | float = 0.0) -> np.ndarray:
        """True where the sight line a-b meets no cell touched by a zone of this level.

        Sphere tracing on the raster's distance-to-blocked: from a point with clearance c the
        next c metres are free, so open stretches take one step; near zones the step falls to
        MIN_STEP_CELLS, which the two-cell dilation makes conservative. The first
        ``skip_a`` and last ``skip_b`` metres are not looked at: a route endpoint may sit right
        beside a zone, and those stubs get the exact test instead.
        """
        return _visible_together([self], [a], [b], [skip_a], [skip_b])[0]

    def _clearance(self, xy: np.ndarray) -> np.ndarray:
        """Metres from each point's cell to the nearest blocked cell; 0 in a blocked cell.

        Every blocked cell lies on the grid, so a point off it is at least its distance to the
        grid's rectangle away (not infinitely: the sight line may cross the grid further on).
        """
        ci, cj, on = self.raster.cells_of(xy)
        ny, nx = self.free_m.shape
        if on.all():  # sight lines mostly stay on the grid
            return self.free_m.ravel().take(cj * nx + ci) * self.free_unit_m
        out = np.empty(len(xy))
        out[on] = self.free_m.ravel().take(cj[on] * nx + ci[on]) * self.free_unit_m
        r, off = self.raster, xy[~on]  # the rest measured apart
        dx = np.maximum(np.maximum(r.x0 - off[:, 0], off[:, 0] - (r.x0 + nx * r.cell)), 0.0)
        dy = np.maximum(np.maximum(r.y0 - off[:, 1], off[:, 1] - (r.y0 + ny * r.cell)), 0.0)
        out[~on] = np.maximum(np.hypot(dx, dy), 1e-3)  # off the grid is never blocked
        return out

    def _clearance_at(self, x: float, y: float) -> float:
        """:meth:`_clearance` of one point, in plain floats (the same operations)."""
        r = self.raster
        i, j = math.floor((x - r.x0) / r.cell), math.floor((y - r.y0) / r.cell)
        ny, nx = self.free_m.shape
        if 0 <= i < nx and 0 <= j < ny:
            return self.free_m.item(j, i) * self.free_unit_m
        return float(self._clearance(np.array([[x, y]]))[0])  # off the grid: rare

    def graph(self, ends: np.ndarray) -> tuple[csr_matrix, np.ndarray]:
        """The visibility graph over endpoints (first) and corners, and its node points."""
        return _graphs_together([self], ends)[0]

    def _graph_lines(self, ends: np.ndarray, keys: list[bytes]):
        """The sight lines :meth:`graph` has not traced before, from endpoints to corners and
        among the endpoints (a, b, skip_a, skip_b), and a function that makes the graph from
        their results. ``keys``: the endpoints' coordinates (:func:`_point_keys`)."""
        n_end, n_corner = len(ends), len(self.corners)
        ei, ej = np.triu_indices(n_end, 1)
        sight_a, sight_b, keep_sights = self._corner_lines(keys)
        mutual_a, mutual_b, mutual = self._mutual_lines(keys, ends, ei, ej)

        def finish(seen: np.ndarray) -> tuple[csr_matrix, np.ndarray]:
            sights = keep_sights(seen[:len(sight_a)])
            ok = mutual(seen[len(sight_a):])
            pts = np.vstack([ends, self.corners]) if n_corner else ends
            ci, cj = self.corner_edges
            seen_corners = np.array([sights[key] for key in keys]) if n_corner else np.zeros((n_end, 0), bool)
            k, corner = np.nonzero(seen_corners.reshape(n_end, n_corner))
            r = np.concatenate([ci + n_end, k, ei[ok]])
            c = np.concatenate([cj + n_end, corner + n_end, ej[ok]])
            w = np.linalg.norm(pts[r] - pts[c], axis=1)
            return coo_matrix((np.r_[w, w], (np.r_[r, c], np.r_[c, r])), shape=(len(pts), len(pts))).tocsr(), pts

        return (np.vstack([sight_a, mutual_a]), np.vstack([sight_b, mutual_b]), self.stub_m,
                np.r_[np.zeros(len(sight_a)), np.full(len(mutual_a), self.stub_m)], finish)

    def _corner_lines(self, keys: list[bytes]):
        """The sight lines to every corner from the points (by coordinates) not seen before, and
        a function that keeps their results and returns which corners each point sees."""
        known, n = self.shared.of_point, len(self.corners)
        new = [k for k in dict.fromkeys(keys) if k not in known] if n else []
        starts = np.array([np.frombuffer(k) for k in new]).reshape(-1, 2)

        def keep(seen: np.ndarray) -> dict[bytes, np.ndarray]:
            known.update(zip(new, seen.reshape(len(new), n)))
            return known

        return np.repeat(starts, n, axis=0), np.tile(self.corners, (len(new), 1)), keep

    def _mutual_lines(self, keys: list[bytes], ends: np.ndarray, ei: np.ndarray, ej: np.ndarray):
        """The sight lines ends[ei] -> ends[ej] to trace, and a function that takes their results
        and returns every pair's. Each line is traced once per pair of coordinates (a move's exit
        is the entry of it flown reversed: most endpoints come twice); those the last call traced
        are reused, so moving one view traces only the lines from its endpoints."""
        index: dict[bytes, int] = {}
        place = np.array([index.setdefault(k, len(index)) for k in keys], dtype=np.int64)
        n = len(index)
        pts = np.empty((n, 2))
        pts[place] = ends  # duplicates hold the same coordinates
        last = self.shared
        old = np.array([last.ends.get(k, -1) for k in index], dtype=np.int64)
        wanted = place[ei] * n + place[ej]
        lines = np.unique(wanted)
        li, lj = lines // n, lines % n
        oi, oj = old[li], old[lj]
        known = (oi >= 0) & (oj >= 0)
        known[known] = last.ends_traced[oi[known], oj[known]]
        seen = np.zeros(len(lines), dtype=bool)
        seen[known] = last.ends_seen[oi[known], oj[known]]
        new = ~known

        def results(traced: np.ndarray) -> np.ndarray:
            seen[new] = traced
            last.ends = index
            last.ends_traced = np.zeros((n, n), dtype=bool)
            last.ends_traced[li, lj] = True
            last.ends_seen = np.zeros((n, n), dtype=bool)
            last.ends_seen[li, lj] = seen
            return seen[np.searchsorted(lines, wanted)]

        return pts[li[new]], pts[lj[new]], results


class _Sights:
    """A level's corner graph and the sight lines traced to it: from points to the corners (by
    the point's coordinates) and among the last set of route endpoints."""

    def __init__(self, corners: np.ndarray, corner_edges: tuple[np.ndarray, np.ndarray]):
        self.corners = corners
        self.corner_edges = corner_edges
        self.of_point: dict[bytes, np.ndarray] = {}
        self.ends: dict[bytes, int] = {}  # the last call's endpoint coordinates, numbered ...
        self.ends_traced = np.zeros((0, 0), dtype=bool)  # ... the lines i -> j it traced ...
        self.ends_seen = np.zeros((0, 0), dtype=bool)  # ... and which of them were clear


class LevelClearance:
    """Per altitude level, metres from each raster cell to the nearest one a zone that tall
    touches, and the corner graphs: the same for every region, so the region graphs of a scene
    share them.

    With a ``disk_key`` (the scene's, with the code's version) both are also kept on disk: a
    restarted studio's first edit routes on them instead of building them again (London: 0.5 s
    of distance maps, unions and corner sight lines).
    """

    _NOT_OWNED = ("safety",)

    def __init__(self, safety: Safety, disk_key: str | None = None):
        self.safety = safety
        self.disk_key = disk_key
        # held while a level graph is built: the graphs of a scene's regions fill these maps, one
        # of them maybe in the background (ZoneGraphs.build_ahead)
        self.lock = threading.Lock()
        self._free: dict[float, np.ndarray] = {}
        # (level, zones met) -> corners and sight lines, for _LevelGraph
        self.corner_graphs: OrderedDict[tuple, _Sights] = OrderedDict()

    @cached_property
    def grown(self) -> np.ndarray:
        """Every structure's footprint grown by r_s and the graph margin, for the level graphs'
        corners. Mitred: a box building keeps 4 corners, each outside the round zone."""
        return shapely.buffer(self.safety.footprints, self.safety.radius_m + GRAPH_MARGIN_M, join_style="mitre",
                              mitre_limit=2.0)

    def free_m(self, level_m: float) -> np.ndarray:
        """Per raster cell, the clear distance to the zones reaching ``level_m``, in whole
        1/FREE_STEPS_PER_CELL of a cell (0: blocked): two bytes a cell, so that a city's levels
        stay in memory between edits (London, 3.5 M cells: 6.9 MB a level)."""
        # a cell's touched height is a zone top, so the levels between two tops block the same
        # cells and share one map (over terrain the levels reach far above every building)
        tops = self.safety.tops[self.safety.tops >= level_m]
        key = float(tops.min()) if len(tops) else np.inf
        if key not in self._free and len(tops):
            stored = self.recall("free", key)
            self._free[key] = stored["free"] if stored is not None else self._distances(level_m)
            if stored is None:
                self.keep("free", key, dict(free=self._free[key]))
        elif key not in self._free:
            self._free[key] = np.full(self.safety.raster.touched.shape, np.iinfo(np.uint16).max, dtype=np.uint16)
        return self._free[key]

    def _entry(self, what: str, key: object) -> str:
        return f"routes-{what}-" + cache.digest([self.disk_key, repr(key)])[:32]

    def recall(self, what: str, key: object) -> dict[str, np.ndarray] | None:
        """Arrays kept on disk under (what, key) for this scene, or None (also without a disk key)."""
        found = cache.load_object(self._entry(what, key)) if self.disk_key else None
        return found if isinstance(found, dict) else None

    def keep(self, what: str, key: object, arrays: dict[str, np.ndarray]) -> None:
        if self.disk_key:
            cache.save_object_later(self._entry(what, key), arrays)

    def _distances(self, level_m: float) -> np.ndarray:
        raster = self.safety.raster
        blocked = (raster.touched >= level_m).astype(np.uint8)
        # two cells of dilation cover sight lines that clip a cell between two samples taken
        # up to MIN_STEP_CELLS apart
        blocked = cv2.dilate(blocked, np.ones((5, 5), np.uint8))
        # distance from a free cell to the nearest blocked one, less a cell's half-diagonal
        # (the 5x5 mask overestimates true distances by under 2 %, hence the 0.97)
        free = cv2.distanceTransform(1 - blocked, cv2.DIST_L2, 5)
        free *= 0.97 * FREE_STEPS_PER_CELL
        free -= 0.75 * FREE_STEPS_PER_CELL
        np.clip(free, 1.0, np.iinfo(np.uint16).max, out=free)  # a free cell is never 0
        steps = free.astype(np.uint16)  # rounded down: never more clearance than there is
        steps[blocked == 1] = 0
        return steps


class _TerrainSight:
    """The terrain's obstacles at one level: nodes whose bounds put the level below the terrain
    clearance or above the ceiling, as outlines (for corners) and as a distance map (for sight
    lines, traced like the zones' raster)."""

    def __init__(self, limits: TerrainLimits, level_m: float, region: Polygon):
        t = limits.terrain
        self.t = t
        blocked = ((limits.low_bound >= level_m) | (limits.high_bound < level_m)).astype(np.uint8)
        free = cv2.distanceTransform(1 - blocked, cv2.DIST_L2, 5)
        # a point is safe where its nearest node is free; that node is within 0.71 cells of it
        self.free_m = np.where(blocked == 1, 0.0, 0.97 * free * t.cell - 1.5 * t.cell)
        contours, _ = cv2.findContours(blocked, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        rings = [np.array([t.x0, t.y0]) + t.cell * c[:, 0, :] for c in contours]
        polys = [shapely.make_valid(Polygon(r)) if len(r) >= 3 else shapely.MultiPoint(r) for r in rings]
        shape = shapely.union_all(polys) if polys else Polygon()
        # nodes stand for the square of a cell around them, plus the graph's margin
        shape = shapely.buffer(shape, 1.5 * t.cell + GRAPH_MARGIN_M, join_style="mitre", mitre_limit=2.0)
        self.outline = shapely.simplify(shape.intersection(region.buffer(2 * GRAPH_MARGIN_M)), t.cell)

    def clearance(self, xy: np.ndarray) -> np.ndarray:
        """Metres from each point to the terrain's blocked nodes at this level (<= 0: blocked)."""
        t = self.t
        ny, nx = self.free_m.shape
        i = np.rint((xy[:, 0] - t.x0) / t.cell).astype(np.int64)
        j = np.rint((xy[:, 1] - t.y0) / t.cell).astype(np.int64)
        on = (i >= 0) & (j >= 0) & (i < nx) & (j < ny)
        out = np.zeros(len(xy))  # off the model: blocked
        out[on] = self.free_m[j[on], i[on]]
        return out

    def clearance_at(self, x: float, y: float) -> float:
        """:meth:`clearance` of one point, in plain floats (round: to even, as np.rint)."""
        t = self.t
        ny, nx = self.free_m.shape
        i, j = round((x - t.x0) / t.cell), round((y - t.y0) / t.cell)
        return self.free_m.item(j, i) if 0 <= i < nx and 0 <= j < ny else 0.0


class ZoneGraphs:
    """The level graphs of one scene region, built on first use and kept for later plans."""

    _NOT_OWNED = ("safety", "clearance")

    def __init__(self, safety: Safety, region: Polygon, clearance: LevelClearance | None = None):
        self.safety = safety
        self.region = region
        self.clearance = clearance or LevelClearance(safety)
        self._levels: dict[tuple[float, bool], _LevelGraph] = {}

    def level(self, level_m: float, terrain: bool = True) -> _LevelGraph:
        """The graph of one level; ``terrain=False`` leaves the terrain out (zones only)."""
        key = (level_m, terrain and self.safety.limits is not None)
        found = self._levels.get(key)
        if found is None:
            with self.clearance.lock:  # built here or, meanwhile, by build_ahead
                found = self._levels.get(key)
                if found is None:
                    found = _LevelGraph(self.safety, level_m, self.region, self.clearance, key[1])
                    self._levels[key] = found
        return found

    @cached_property
    def climb_levels(self) -> np.ndarray:
        """The cruise levels a route may climb to: up to the ceiling (over the highest ground)."""
        top = self.safety.ceiling_m
        lowest = LEVEL_STEP_M
        if self.safety.terrain is not None:  # levels up to the ceiling over the highest ground
            ground = _ground_in(self.safety.terrain, self.region)
            top += float(ground.max())
            lowest = np.ceil(float(ground.min()) / LEVEL_STEP_M) * LEVEL_STEP_M + LEVEL_STEP_M
        return np.arange(lowest, top + 1e-9, LEVEL_STEP_M)

    def ahead(self) -> list[tuple[float, bool]]:
        """The levels next to those built (one below the lowest, one above the highest) that a
        route could use and that are not built: where an edit that lowers or raises a move ends
        up. A route's lowest level is its lower endpoint's, at or above the flight floor (over
        the lowest ground of the region)."""
        ground = _ground_in(self.safety.terrain, self.region).min() if self.safety.terrain is not None else 0.0
        lowest = np.floor((self.safety.floor_m + ground) / LEVEL_STEP_M) * LEVEL_STEP_M
        highest = self.climb_levels[-1] if len(self.climb_levels) else -np.inf
        keys = list(self._levels)  # at once: a plan may be adding levels meanwhile
        out = []
        for terrain in sorted({t for _, t in keys}):
            built = sorted(level for level, t in keys if t == terrain)
            out += [(level, terrain) for level in (built[0] - LEVEL_STEP_M, built[-1] + LEVEL_STEP_M)
                    if lowest <= level <= highest and (level, terrain) not in keys]
        return out

    def build_ahead(self) -> bool:
        """Build the :meth:`ahead` levels, in the background after a plan (the next edit then
        finds them ready; a graph is the same whenever it is built). True if any was built."""
        todo = self.ahead()
        for level, terrain in todo:
            self.level(level, terrain)
        return bool(todo)


class RoutePlanner:
    """Routes between any two of a fixed set of 3D endpoints."""

    def __init__(self, graphs: ZoneGraphs, endpoints: np.ndarray):
        self.graphs = graphs
        self.safety = graphs.safety
        self.endpoints = np.asarray(endpoints, float).reshape(-1, 3)
        self._graph: dict[tuple[float, bool], tuple[csr_matrix, np.ndarray]] = {}
        self._from: dict[tuple[float, bool], dict[int, tuple[np.ndarray, np.ndarray]]] = {}

    def _search(self, level: float, terrain: bool, sources) -> None:
        """Dijkstra over a level's graph from the sources not searched yet, all in one call
        (each source's search is its own: the same distances as searching from every endpoint)."""
        key = (level, terrain)
        self._build([key])
        done = self._from[key]
        todo = sorted({int(a) for a in sources} - done.keys())
        if todo:
            dist, pred = dijkstra(self._graph[key][0], directed=False, indices=todo, return_predecessors=True)
            done.update((a, (dist[i], pred[i])) for i, a in enumerate(todo))

    def _build(self, keys: list[tuple[float, bool]]) -> None:
        """The graphs of the (level, terrain) keys not built yet, their sight lines traced
        together (:func:`_graphs_together`)."""
        todo = [key for key in dict.fromkeys(keys) if key not in self._graph]
        built = _graphs_together([self.graphs.level(*key) for key in todo], self.endpoints[:, :2]) if todo else []
        for key, graph in zip(todo, built):
            self._graph[key] = graph
            self._from[key] = {}

    def _path(self, level: float, a: int, b: int, terrain: bool = True) -> np.ndarray | None:
        """2D polyline from endpoint a to b at a level, or None when unreachable there."""
        found = self._from.get((level, terrain), {}).get(a)  # a thousand calls a plan: no set per call
        if found is None:
            self._search(level, terrain, [a])
            found = self._from[(level, terrain)][a]
        dist, pred = found
        if not np.isfinite(dist[b]):
            return None
        nodes = [b]
        while nodes[-1] != a:
            nodes.append(int(pred[nodes[-1]]))
        return self._graph[(level, terrain)][1][nodes[::-1]]

    def routes(self, pairs: list[tuple[int, int]]) -> list[Route | None]:
        """The shortest safe route for each endpoint pair (a, b) found among the levels
        (:meth:`_routes`), each route between two points found once: the chain asks for both
        ways between two moves' ends (u's exit to v's entry, and reversed v's exit to reversed
        u's entry), and the way back is the route reversed."""
        _, place = np.unique(self.endpoints, axis=0, return_inverse=True)
        place = place.ravel()
        first: dict[tuple[int, int], int] = {}  # unordered pair of places -> its pair asked first
        own, twin_of = [], []
        for k, (a, b) in enumerate(pairs):
            found = first.setdefault((min(place[a], place[b]), max(place[a], place[b])), k)
            if found == k:
                own.append(k)
            twin_of.append(found)
        routed = dict(zip(own, self._routes([pairs[k] for k in own])))
        out = []
        for k, t in enumerate(twin_of):
            r = routed[t]
            same_way = r is None or place[pairs[k][0]] == place[pairs[t][0]]
            out.append(r if same_way else Route(r.points[::-1].copy(), r.length_m, r.level_m, r.climbs))
        return out

    def _routes(self, pairs: list[tuple[int, int]]) -> list[Route | None]:
        """The shortest safe route for each endpoint pair (a, b) found among the levels.

        First every pair tries the level of its lower endpoint, keeping between the two
        altitudes; pairs with no such route, or one much longer than the straight line, also
        try climbing to successive cruise levels, until a climb is safe or one could no longer
        be shorter than the route it would replace. Candidates are verified in one batch.
        """
        best: list[Route | None] = [None] * len(pairs)
        a, b = (np.array([p[i] for p in pairs], dtype=np.int64).reshape(-1) for i in (0, 1))
        za, zb = self.endpoints[a, 2], self.endpoints[b, 2]
        lows = np.floor(np.minimum(za, zb) / LEVEL_STEP_M) * LEVEL_STEP_M
        self._build([(float(low), True) for low in np.unique(lows)])
        for low in np.unique(lows):
            self._search(float(low), True, a[lows == low])
        found = [(k, path) for k in range(len(pairs))
                 for path in [self._path(float(lows[k]), a[k], b[k])] if path is not None]
        if found:
            ks = np.array([k for k, _ in found])
            ramps = split(*_ramps([path for _, path in found], za[ks], zb[ks]))
            self._keep_best(best, [(k, pts, float(lows[k]), False) for k, pts in zip(ks, ramps)])
        straight = np.linalg.norm(self.endpoints[b] - self.endpoints[a], axis=1)
        plan_2d = np.linalg.norm(self.endpoints[b, :2] - self.endpoints[a, :2], axis=1)
        pending = np.array([k for k in range(len(pairs))
                            if best[k] is None or best[k].length_m > 1.05 * straight[k]], dtype=np.int64)
        if self.safety.terrain is not None:  # first, so that fewer pairs need to climb below
            self._over_terrain(best, a, b, straight)
        for level in self.graphs.climb_levels:
            # a climb to this level is at least as long as its plan length and its climbs, so a
            # pair whose route is already shorter gains nothing here or higher up
            known = np.array([best[k].length_m if best[k] is not None else np.inf for k in pending])
            climb = np.maximum(level - za[pending], 0.0) + np.maximum(level - zb[pending], 0.0)
            pending = pending[np.hypot(plan_2d[pending], climb) < known]
            todo = pending[level > np.maximum(za[pending], zb[pending])]
            if not len(todo):
                if not len(pending):
                    break
                continue
            self._search(float(level), True, a[todo])
            climbs = []
            for k in todo:
                path = self._path(float(level), a[k], b[k])
                if path is not None:
                    pts = np.vstack([self.endpoints[a[k]], np.c_[path, np.full(len(path), level)],
                                     self.endpoints[b[k]]])
                    climbs.append((int(k), pts, float(level), True))
            done = self._keep_best(best, climbs)
            pending = pending[~np.isin(pending, list(done))]  # higher levels only add climbing
            if not len(pending):
                break
        return best

    def _over_terrain(self, best: list[Route | None], a: np.ndarray, b: np.ndarray,
                      straight: np.ndarray) -> None:
        """Routes that climb over the terrain: around the zones taller than a level in plan, with
        the lowest straight climbs and descents (the upper hull of the terrain and lower zones
        under the path) in height. Tried at the lower endpoint's level and the next cruise level,
        where the plan length alone does not already exceed the best route found."""
        known = np.array([r.length_m if r is not None else np.inf for r in best])
        pending = np.flatnonzero(known > 1.05 * straight)
        za, zb = self.endpoints[a, 2], self.endpoints[b, 2]
        tries = []
        for k in pending:
            low = float(np.floor(min(za[k], zb[k]) / LEVEL_STEP_M) * LEVEL_STEP_M)
            tries += [(k, level) for level in [low, *[float(v) for v in self.graphs.climb_levels
                                                      if v > max(za[k], zb[k])][:1]]]
        self._build([(level, False) for level in sorted({level for _, level in tries})])
        for level in sorted({level for _, level in tries}):
            self._search(level, False, [a[k] for k, at in tries if at == level])
        paths, owners, seen = [], [], set()
        for k, level in tries:
            dist = self._from[(level, False)][a[k]][0][b[k]]
            if not dist < known[k]:  # unreachable there, or already longer in plan
                continue
            path = self._path(level, a[k], b[k], terrain=False)
            if (k, path.tobytes()) not in seen:  # levels often share a path
                seen.add((k, path.tobytes()))
                paths.append(path)
                owners.append(k)
        if paths:
            hulls = self._hulls(paths, za[owners], zb[owners])
            self._keep_best(best, [(int(k), h, np.nan, True) for k, h in zip(owners, hulls)])

    def _hulls(self, paths: list[np.ndarray], za: np.ndarray, zb: np.ndarray) -> list[np.ndarray]:
        """Each 2D path given the lowest piecewise-straight height profile over what is under it,
        from ``za`` to ``zb``; all paths sampled and bounded together."""
        limits, raster = self.safety.limits, self.safety.raster
        xy, owner, counts, s = resample(paths, 0.5 * min(limits.terrain.cell, raster.cell * 4))
        first = np.r_[0, np.cumsum(counts)[:-1]]
        total = s[first + counts - 1]
        need = limits.bounds_at(xy)[0]
        ci, cj, on = raster.cells_of(xy)
        tops = np.full(len(xy), -np.inf)
        tops[on] = raster.touched[cj[on], ci[on]]
        stub = (s > GRAPH_MARGIN_M) & (s < total[owner] - GRAPH_MARGIN_M)  # endpoints may hug a zone
        need = np.maximum(need, np.where(stub, tops, -np.inf)) + 1.0
        hull_s, hull_z, hull_owner = _upper_hulls(
            *_blocks_above_chord(s, need, first, counts, total, za, zb), total, za, zb)
        corners, offsets = stack(paths)
        corner_s = arc_lengths(corners, offsets)
        corner_owner = np.repeat(np.arange(len(paths)), np.diff(offsets))
        # vertices where the path turns in plan or the profile in height, in order along each path
        owner = np.concatenate([corner_owner, hull_owner])
        at = np.concatenate([corner_s, hull_s])
        order = np.lexsort((at, owner))
        owner, at = owner[order], at[order]
        new = np.r_[True, (np.diff(owner) != 0) | (np.diff(at) > 1e-9)]
        owner, at = owner[new], at[new]
        hull_offsets = np.searchsorted(hull_owner, np.arange(len(paths) + 1))
        points = np.column_stack([interp(owner, at, offsets, corner_s, corners),
                                  interp(owner, at, hull_offsets, hull_s, hull_z)])
        return split(points, np.searchsorted(owner, np.arange(len(paths) + 1)))

    def _keep_best(self, best: list[Route | None], candidates: list) -> set[int]:
        """Verify candidate polylines in one batch; keep each safe one if shorter.

        Legs at or above the candidate's level are proven clear on that level's raster (every
        zone lower than the level is below them); a climb's vertical legs get the exact test.
        Returns the indices that got a safe candidate.
        """
        if not candidates:
            return set()
        pts, offsets = stack([c[1] for c in candidates])
        step = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.r_[True, step > 1e-6]  # repeated vertices go
        keep[offsets[:-1]] = True
        n = len(candidates)
        offsets = np.r_[0, np.cumsum(np.add.reduceat(keep, offsets[:-1]))]
        pts = pts[keep]
        vertex_owner = np.repeat(np.arange(n), np.diff(offsets))
        inner = np.ones(len(pts) - 1, dtype=bool)  # legs within one polyline
        inner[offsets[1:-1] - 1] = False
        legs_a, legs_b, leg_owner = pts[:-1][inner], pts[1:][inner], vertex_owner[:-1][inner]
        levels = np.array([c[2] for c in candidates], dtype=float)
        bad = np.zeros(n, dtype=bool)
        bad[vertex_owner[self.safety.out_of_altitude(pts)]] = True
        if self.safety.terrain is not None:  # every leg, exactly, against the terrain
            bad[leg_owner[self.safety.segment_out_of_altitude(legs_a, legs_b)]] = True
        exact = np.isnan(levels)[leg_owner]  # no level: all legs exact
        if exact.any():
            hit = self.safety.segment_zone_index(legs_a[exact], legs_b[exact])
            bad[leg_owner[exact][hit >= 0]] = True
        sel = np.flatnonzero(~exact)  # legs on a level: that level's sight lines, all levels together
        if len(sel):
            a, b, owner = legs_a[sel], legs_b[sel], leg_owner[sel]
            vertical = np.all(np.isclose(a[:, :2], b[:, :2]), axis=1)
            # the first and last level legs of each route leave and reach its endpoints
            idx = np.arange(len(a))
            first = np.full(n, len(a))
            np.minimum.at(first, owner, np.where(vertical, len(a), idx))
            last = np.full(n, -1)
            np.maximum.at(last, owner, np.where(vertical, -1, idx))
            at_a = np.zeros(len(a), dtype=bool)
            at_b = np.zeros(len(a), dtype=bool)
            at_a[first[first < len(a)]] = True
            at_b[last[last >= 0]] = True
            length = np.linalg.norm(b - a, axis=1)
            stub = np.minimum(GRAPH_STUB_CELLS * self.safety.raster.cell, length)
            clear = np.ones(len(a), dtype=bool)
            on = levels[owner]
            heights = np.unique(on[~vertical])
            rows = [np.flatnonzero(~vertical & (on == level)) for level in heights]
            seen = _visible_together([self.graphs.level(float(level)) for level in heights],
                                     [a[r, :2] for r in rows], [b[r, :2] for r in rows],
                                     [np.where(at_a, stub, 0.0)[r] for r in rows],
                                     [np.where(at_b, stub, 0.0)[r] for r in rows])
            for r, ok in zip(rows, seen):
                clear[r] = ok
            # exact tests, in one call: vertical legs, and the stubs next to route endpoints
            direction = (b - a) / np.maximum(length, 1e-9)[:, None]
            tests = [(vertical, a, b), (at_a, a, a + direction * stub[:, None]),
                     (at_b, b - direction * stub[:, None], b)]
            if any(ex.any() for ex, _, _ in tests):
                hits = np.split(self.safety.segment_zone_index(np.vstack([p0[ex] for ex, p0, _ in tests]),
                                                               np.vstack([p1[ex] for ex, _, p1 in tests])),
                                np.cumsum([ex.sum() for ex, _, _ in tests])[:-1])
                for (ex, _, _), hit in zip(tests, hits):
                    clear[ex] &= hit < 0
            bad[owner[~clear]] = True
        lengths = np.bincount(leg_owner, weights=np.linalg.norm(legs_b - legs_a, axis=1), minlength=n)
        done = set()
        for i in np.flatnonzero(~bad):
            k, _, level, climbs = candidates[i]
            if best[k] is None or lengths[i] < best[k].length_m:
                best[k] = Route(pts[offsets[i]:offsets[i + 1]].copy(), float(lengths[i]), level, climbs)
            done.add(k)
        return done


def _graphs_together(graphs: list[_LevelGraph], ends: np.ndarray) -> list[tuple[csr_matrix, np.ndarray]]:
    """:meth:`_LevelGraph.graph` of several levels, their new sight lines traced together."""
    keys = _point_keys(ends)
    parts = [g._graph_lines(ends, keys) for g in graphs]
    seen = _visible_together(graphs, *zip(*[part[:4] for part in parts]))
    return [part[4](s) for part, s in zip(parts, seen)]


def _point_keys(points: np.ndarray) -> list[bytes]:
    """Each 2D point's coordinates as bytes (what ``np.asarray(p, float).tobytes()`` gives), the
    key its sight lines are kept under."""
    raw = np.ascontiguousarray(points, dtype=float).tobytes()
    return [raw[k:k + 16] for k in range(0, len(raw), 16)]


def _visible_together(graphs: list[_LevelGraph], a, b, skip_a, skip_b) -> list[np.ndarray]:
    """:meth:`_LevelGraph.visible` of sight lines of several levels (``a[g]``, ``b[g]`` and their
    skips are level g's) in one trace for the zones and one for the terrain, each level's lines
    on its own distance map: a trace takes as many steps as its longest line, whatever the
    number of lines, so the levels a search needs at once cost about one trace, not one each.
    Of a line in the zones' trace, the first ``skip_a`` and last ``skip_b`` metres are not
    looked at (see :meth:`_LevelGraph.visible`); the terrain's looks at the whole line."""
    counts = [len(x) for x in a]
    group = np.repeat(np.arange(len(graphs)), counts)
    a, b = np.concatenate([np.asarray(x, float).reshape(-1, 2) for x in a]), \
        np.concatenate([np.asarray(x, float).reshape(-1, 2) for x in b])
    skip_a, skip_b = (np.concatenate([np.broadcast_to(np.asarray(s, float), (k,)) for s, k in zip(skips, counts)])
                      for skips in (skip_a, skip_b))
    end = np.maximum(np.linalg.norm(b - a, axis=1) - skip_b, 0.0)
    visible = _sphere_trace(a, b, np.minimum(skip_a, end), end, [(g._clearance, g._clearance_at) for g in graphs],
                            MIN_STEP_CELLS * graphs[0].raster.cell, group)
    over = [k for k, g in enumerate(graphs) if g.terrain is not None]
    if over:  # over a terrain model: the ground, on the lines clear of the zones
        live = np.flatnonzero(visible & np.isin(group, over))
        la, lb = a[live], b[live]
        visible[live] = _sphere_trace(la, lb, np.zeros(len(live)), np.linalg.norm(lb - la, axis=1),
                                      [(g.terrain.clearance, g.terrain.clearance_at) if g.terrain else None
                                       for g in graphs],
                                      0.5 * graphs[over[0]].terrain.t.cell, group[live])
    return np.split(visible, np.cumsum(counts)[:-1])


def _sphere_trace(a: np.ndarray, b: np.ndarray, start: np.ndarray, end: np.ndarray,
                  clearances: list, min_step: float, group: np.ndarray | None = None) -> np.ndarray:
    """True where the sight line a-b is free from ``start`` to ``end`` metres along it.

    From a point with clearance c the next c metres are free, so open stretches take one step;
    near obstacles the step falls to ``min_step``, which the callers' clearances allow for.
    ``clearances`` are (clearance of points, of one point in plain floats with the same
    operations) pairs; line k is measured by the ``group[k]``-th (ascending; all by the first
    without ``group``). The lines are stepped together; the last SCALAR_LINES, often the long
    tail of a trace (a line grazing a zone for hundreds of steps), each on its own in floats:
    the same steps, without the cost of array operations on one or two elements.
    """
    length = np.linalg.norm(b - a, axis=1)
    direction = (b - a) / np.maximum(length, 1e-9)[:, None]
    visible = np.ones(len(a), dtype=bool)
    # the lines still traced, and their state, kept packed (fewer gathers a step)
    line, a, t, end = np.arange(len(a)), np.asarray(a, float), np.array(start, dtype=float), np.asarray(end, float)
    group = np.zeros(len(a), dtype=np.int64) if group is None else np.asarray(group)
    while len(line):
        if len(line) <= SCALAR_LINES:
            for k, g, (ax, ay), (dx, dy), tk, ek in zip(line.tolist(), group.tolist(), a.tolist(),
                                                         direction.tolist(), t.tolist(), end.tolist()):
                visible[k] = _march(ax, ay, dx, dy, tk, ek, clearances[g][1], min_step)
            break
        c = _grouped(clearances, a + t[:, None] * direction, group)
        blocked = c <= 0.0
        visible[line[blocked]] = False
        going = ~(blocked | (t >= end))
        if not going.all():
            line, a, direction, t, end, c, group = (x[going] for x in (line, a, direction, t, end, c, group))
        t = np.minimum(t + np.maximum(c, min_step), end)
    return visible


def _grouped(clearances: list, xy: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Each point's clearance, by its group's function (groups ascending)."""
    if group[0] == group[-1]:
        return clearances[group[0]][0](xy)
    out = np.empty(len(xy))
    bounds = np.searchsorted(group, np.arange(group[0], group[-1] + 2))
    for g, lo, hi in zip(range(group[0], group[-1] + 1), bounds[:-1], bounds[1:]):
        if hi > lo:
            out[lo:hi] = clearances[g][0](xy[lo:hi])
    return out


def _march(ax: float, ay: float, dx: float, dy: float, t: float, end: float, clearance_at,
           min_step: float) -> bool:
    """One line of :func:`_sphere_trace` from ``t`` on, with the same operations in floats."""
    while True:
        c = clearance_at(ax + t * dx, ay + t * dy)
        if c <= 0.0:
            return False
        if t >= end:
            return True
        t = min(t + max(c, min_step), end)


def _blocks_above_chord(s: np.ndarray, z: np.ndarray, first: np.ndarray, counts: np.ndarray,
                        total: np.ndarray, za: np.ndarray, zb: np.ndarray,
                        block: int = HULL_BLOCK) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The points each profile's upper hull depends on, fewer of them, for many profiles at once.

    Profile p is (0, za[p]), its samples (s, z) between its first and last, (total[p], zb[p]).
    Runs of ``block`` inner samples become their highest z at both ends of the run (the hull over
    those is at least as high at every sample), and points under the chord from end to end
    cannot be hull vertices. Returns their s, z and profile, in profile and s order.
    """
    inner = np.maximum(counts - 2, 0)
    n_blocks = -(-inner // block)
    owner = np.repeat(np.arange(len(counts)), n_blocks)
    k = np.arange(n_blocks.sum()) - np.repeat(np.cumsum(n_blocks) - n_blocks, n_blocks)
    start = first[owner] + 1 + k * block
    end = np.minimum(start + block, (first + counts - 1)[owner])  # exclusive, never past the last
    if not len(start):
        return np.empty(0), np.empty(0), np.empty(0, np.int64)
    top = np.maximum.reduceat(z, np.column_stack([start, end]).ravel())[::2]
    bs = np.column_stack([s[start], s[end - 1]]).ravel()
    bz = np.repeat(top, 2)
    bo = np.repeat(owner, 2)
    single = np.column_stack([np.zeros(len(start), bool), end - start == 1]).ravel()  # one sample: one point
    above = ~single & (bz > za[bo] + (zb[bo] - za[bo]) * bs / np.maximum(total[bo], 1e-9))
    return bs[above], bz[above], bo[above]


def _upper_hulls(s: np.ndarray, z: np.ndarray, owner: np.ndarray, total: np.ndarray, za: np.ndarray,
                 zb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertices of the upper convex hull of each profile: (0, za[p]), its points (s, z) with
    ``owner`` p sorted by s, (total[p], zb[p]); returned as s, z and profile, in order.

    A vertex on or below the chord of its two neighbours is no hull vertex of the set, and
    removing points that are not hull vertices leaves the hull as it was, so every such vertex
    of every profile goes at once, pass after pass, until each profile turns only downwards.
    """
    n = len(total)
    s = np.concatenate([np.zeros(n), s, total])
    z = np.concatenate([za, z, zb])
    owner = np.concatenate([np.arange(n), owner, np.arange(n)])
    rank = np.concatenate([np.zeros(n), np.ones(len(owner) - 2 * n), np.full(n, 2.0)])
    order = np.lexsort((np.arange(len(s)), rank, owner))  # ends first and last, points by s
    s, z, owner = s[order], z[order], owner[order]
    while len(s) > 2:
        o, p, i = slice(None, -2), slice(1, -1), slice(2, None)
        inner = (owner[o] == owner[p]) & (owner[p] == owner[i])
        cross = (s[p] - s[o]) * (z[i] - z[o]) - (z[p] - z[o]) * (s[i] - s[o])
        drop = inner & (cross >= 0)
        if not drop.any():
            break
        keep = np.r_[True, ~drop, True]
        s, z, owner = s[keep], z[keep], owner[keep]
    return s, z, owner


def _ground_in(terrain, region: Polygon) -> np.ndarray:
    """Ground (local z) at the terrain nodes in the region's bounding box, no data left out."""
    x0, y0, x1, y1 = region.bounds
    i0, j0 = max(int((x0 - terrain.x0) / terrain.cell), 0), max(int((y0 - terrain.y0) / terrain.cell), 0)
    i1, j1 = int((x1 - terrain.x0) / terrain.cell) + 2, int((y1 - terrain.y0) / terrain.cell) + 2
    ground = terrain.amsl[j0:j1, i0:i1] - terrain.datum_amsl_m
    ground = ground[np.isfinite(ground)]
    return ground if len(ground) else np.zeros(1)


def _ramps(paths2d: list[np.ndarray], za: np.ndarray, zb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2D polylines given an altitude changing linearly with distance from za to zb, as a batch."""
    pts, offsets = stack(paths2d)
    s = arc_lengths(pts, offsets)
    n = np.diff(offsets)
    f = s / np.repeat(np.where(s[offsets[1:] - 1] > 0, s[offsets[1:] - 1], np.inf), n)
    return np.c_[pts, np.repeat(za, n) + f * np.repeat(zb - za, n)], offsets


def _convex_corners(geom) -> np.ndarray:
    """Vertices where an outline turns outward: the only places a shortest path bends."""
    out = []
    polys = [geom] if isinstance(geom, Polygon) else list(getattr(geom, "geoms", []))
    for poly in polys:
        if poly.is_empty:
            continue
        # Courtyards (holes) are left out: a transition has no business inside one.
        c = np.asarray(poly.exterior.coords)[:-1, :2]
        if len(c) < 3:
            continue
        ccw = 1.0 if shapely.is_ccw(poly.exterior) else -1.0
        prev, nxt = np.roll(c, 1, axis=0), np.roll(c, -1, axis=0)
        cross = (c[:, 0] - prev[:, 0]) * (nxt[:, 1] - c[:, 1]) - (c[:, 1] - prev[:, 1]) * (nxt[:, 0] - c[:, 0])
        out.append(c[cross * ccw > 0])
    return np.vstack(out) if out else np.empty((0, 2))
