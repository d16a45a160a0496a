"""GTSPLIB reader for the chain-solver tests and benchmark.

GTSPLIB = TSPLIB95 plus a ``GTSP_SET_SECTION``. Distances follow TSPLIB95 exactly (the known
optima depend on its integer rounding), so this reader is the oracle's half of every GTSPLIB
assertion and is kept independent of ``planner``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tests.shared import GTSPLIB_DIR as SHARED_GTSPLIB_DIR

# The instances live in the shared data folder; FLYBY_GTSPLIB_DIR names another folder, such
# as the full GTSPLIB collection for the benchmark.
GTSPLIB_DIR = Path(os.environ.get("FLYBY_GTSPLIB_DIR") or SHARED_GTSPLIB_DIR)

# Known optimal closed-tour costs of the files in shared/gtsplib, from its README.md.
OPTIMA = {
    "3burma14": 1805,
    "4br17": 31,
    "4ulysses16": 4539,
    "5gr24": 334,
    "5ulysses22": 5307,
    "6bayg29": 707,
    "6fri26": 481,
    "7ftv33": 476,
    "8ftv35": 525,
    "9dantzig42": 417,
    "10att48": 5394,
    "11eil51": 174,
    "11berlin52": 4040,
    "12brazil58": 15332,
    "14st70": 316,
    "16eil76": 209,
    "20kroA100": 9711,
    "20rat99": 497,
    "21eil101": 249,
    "40kroA200": 13406,
}

# More of the full collection (benchmark only): optima from Helsgaun 2015 / Fischetti et al.
# 1997, or the exact DP where no literature value was found (marked), as tabulated in
# shared/reference/set_tsp_solvers.md section 4.3.
MORE_OPTIMA = {
    "4gr17": 1309,  # DP; Helsgaun's table misprints 1389
    "5gr21": 1740,  # DP; Helsgaun's table misprints 4539
    "6bays29": 822,
    "8ftv38": 511,
    "9swiss42": 630,  # DP
    "9p43": 5563,  # DP
    "9ftv44": 510,  # DP
    "10ftv47": 569,  # DP
    "10ry48p": 6284,  # DP
    "10gr48": 1834,
    "10hk48": 6386,
    "11ft53": 2648,  # DP
    "12ftv55": 689,  # DP
    "13ftv64": 708,  # DP
    "14ft70": 7707,  # DP
    "15ftv70": 594,  # DP
    "16pr76": 64925,
    "20gr96": 29440,
    "20kroB100": 10328,
    "20kroC100": 9554,
    "20kroD100": 9450,
    "20kroE100": 9523,
    "20rd100": 3650,
    "20kro124p": 11203,  # DP
    "21lin105": 8213,
    "22pr107": 27898,
    "35si175": 5564,
    "35ftv170": 1205,  # GLNS 2017, Table A7
    "36brg180": 4420,
    "39rat195": 854,
    "40d198": 10557,
    "40kroB200": 13111,
}
KNOWN = OPTIMA | MORE_OPTIMA


@dataclass(frozen=True)
class Instance:
    name: str
    costs: np.ndarray  # (n, n) float64, asymmetric for AGTSP; diagonal set to inf
    clusters: list[list[int]]  # 0-based node indices

    @property
    def optimum(self) -> int:
        return KNOWN[self.name]


def _nint(x: float) -> int:
    return int(x + 0.5)


def _geo_radians(x: float) -> float:
    # TSPLIB95 GEO: coordinates are DDD.MM (degrees, minutes); truncation, not nint, for DDD.
    pi = 3.141592
    deg = int(x)
    return pi * (deg + 5.0 * (x - deg) / 3.0) / 180.0


def _coord_costs(kind: str, xy: np.ndarray) -> np.ndarray:
    n = len(xy)
    d = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            if kind == "EUC_2D":
                d[i, j] = _nint(math.hypot(xy[i, 0] - xy[j, 0], xy[i, 1] - xy[j, 1]))
            elif kind == "ATT":
                r = math.sqrt(((xy[i, 0] - xy[j, 0]) ** 2 + (xy[i, 1] - xy[j, 1]) ** 2) / 10.0)
                t = _nint(r)
                d[i, j] = t + 1 if t < r else t
            elif kind == "GEO":
                lat_i, lon_i = _geo_radians(xy[i, 0]), _geo_radians(xy[i, 1])
                lat_j, lon_j = _geo_radians(xy[j, 0]), _geo_radians(xy[j, 1])
                q1 = math.cos(lon_i - lon_j)
                q2 = math.cos(lat_i - lat_j)
                q3 = math.cos(lat_i + lat_j)
                d[i, j] = int(6378.388 * math.acos(0.5 * ((1 + q1) * q2 - (1 - q1) * q3)) + 1.0)
            else:
                raise ValueError(f"unsupported EDGE_WEIGHT_TYPE {kind}")
    return d


def _explicit_costs(fmt: str, n: int, values: list[float]) -> np.ndarray:
    d = np.zeros((n, n))
    if fmt == "FULL_MATRIX":
        cells = [(i, j) for i in range(n) for j in range(n)]
    elif fmt == "LOWER_DIAG_ROW":
        cells = [(i, j) for i in range(n) for j in range(i + 1)]
    elif fmt == "UPPER_ROW":
        cells = [(i, j) for i in range(n) for j in range(i + 1, n)]
    elif fmt == "UPPER_DIAG_ROW":
        cells = [(i, j) for i in range(n) for j in range(i, n)]
    else:
        raise ValueError(f"unsupported EDGE_WEIGHT_FORMAT {fmt}")
    if len(values) != len(cells):
        raise ValueError(f"{fmt}: expected {len(cells)} weights, got {len(values)}")
    for (i, j), w in zip(cells, values):
        d[i, j] = w
        if fmt != "FULL_MATRIX":
            d[j, i] = w
    return d


def read_gtsplib(path: Path) -> Instance:
    """Parse one ``.gtsp`` file into a cost matrix (diagonal = inf) and 0-based clusters."""
    header: dict[str, str] = {}
    sections: dict[str, list[str]] = {}
    current: list[str] | None = None
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line == "EOF":
            continue
        key = line.split(":")[0].strip().upper()
        if key.endswith("_SECTION"):
            current = sections.setdefault(key, [])
        elif current is not None and not line[0].isalpha():
            current.extend(line.split())
        else:
            current = None
            name, _, value = line.partition(":")
            header[name.strip().upper()] = value.strip()

    n = int(header["DIMENSION"])
    kind = header["EDGE_WEIGHT_TYPE"]
    if kind == "EXPLICIT":
        values = [float(v) for v in sections["EDGE_WEIGHT_SECTION"]]
        costs = _explicit_costs(header["EDGE_WEIGHT_FORMAT"], n, values)
    else:
        tokens = sections["NODE_COORD_SECTION"]
        xy = np.array([[float(tokens[3 * i + 1]), float(tokens[3 * i + 2])] for i in range(n)])
        costs = _coord_costs(kind, xy)
    np.fill_diagonal(costs, np.inf)  # AGTSP files put 9999 or 0 there; it is never an edge

    clusters: list[list[int]] = []
    tokens = iter(int(t) for t in sections["GTSP_SET_SECTION"])
    for _set_id in tokens:
        members = []
        for v in tokens:
            if v == -1:
                break
            members.append(v - 1)
        clusters.append(members)
    if len(clusters) != int(header["GTSP_SETS"]):
        raise ValueError(f"{path.name}: expected {header['GTSP_SETS']} sets, got {len(clusters)}")
    return Instance(name=path.stem, costs=costs, clusters=clusters)


def load(name: str) -> Instance:
    return read_gtsplib(GTSPLIB_DIR / f"{name}.gtsp")


def tour_cost(costs: np.ndarray, tour: list[int]) -> float:
    """Closed-tour cost, independent of the solver's own evaluation."""
    return float(sum(costs[tour[i], tour[(i + 1) % len(tour)]] for i in range(len(tour))))
