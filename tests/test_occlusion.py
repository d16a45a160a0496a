"""Horizon maps (planner.field.occlusion) against a direct march through the height map."""

from __future__ import annotations

import math

import numpy as np
from shapely.geometry import box

from planner import Structure
from planner.field.occlusion import HorizonOcclusion, _height_map


def test_horizon_is_the_running_maximum_of_the_slope_along_each_azimuth() -> None:
    """Every entry of the maps equals max over the first j + 1 steps of (H - z) / r, marched cell
    by cell from the probe's cell along the azimuth (the definition, one probe at a time)."""
    blocks = [Structure(box(10, -5, 20, 5), 30.0), Structure(box(-30, 8, -22, 30), 55.0),
              Structure(box(-6, -40, 6, -28), 12.0)]
    probes = np.array([[0.0, 0.0, 5.0], [3.3, -7.1, 20.0], [-12.0, 4.0, 40.0]])
    occ = HorizonOcclusion(blocks, probes, 60.0, n_azimuth=36)
    n_radii, n_probes, n_az = occ.horizon.shape
    assert (n_radii, n_probes, n_az) == (30, 3, 37)
    margin = (n_radii + 2) * occ.cell_m
    heights = _height_map(blocks, occ.origin, probes[:, :2].max(axis=0) + margin, occ.cell_m)
    for p, (x, y, z) in enumerate(probes):
        ci, cj = (int(math.floor((v - o) / occ.cell_m)) for v, o in zip((x, y), occ.origin))
        for a in range(n_az):
            theta = 2.0 * math.pi * a / (n_az - 1) - math.pi
            best = -np.inf
            for j in range(n_radii):
                r = occ.cell_m * (j + 1)
                di, dj = (round(v * r / occ.cell_m) for v in (math.cos(theta), math.sin(theta)))
                slope = (np.float32(heights[cj + dj, ci + di]) - np.float32(z)) * np.float32(1.0 / r)
                best = max(best, slope)
                assert occ.horizon[j, p, a] == np.float32(best), (p, a, j)
    # seen from 40 m east, the 30 m block 10 m from the first probe rises at slope 2.5: a viewer
    # below that line is hidden, one above it sees the probe
    low, high = np.array([[40.0, 0.0, 95.0]]), np.array([[40.0, 0.0, 115.0]])
    assert not occ.visible(low)[0, 0] and occ.visible(high)[0, 0]
