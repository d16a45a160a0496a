"""Batched polyline helpers of the route stage against their one-polyline-at-a-time definitions."""

from __future__ import annotations

import numpy as np
import pytest

from planner.chain.polylines import arc_lengths, interp, resample, split, stack
from planner.chain.routes import _upper_hulls


def _polylines(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    return [np.cumsum(rng.normal(0.0, 20.0, (rng.integers(2, 7), 2)), axis=0) for _ in range(n)]


def _hull_by_definition(s: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Indices of points strictly above every chord between a point left and one right of them."""
    keep = []
    for k in range(len(s)):
        left, right = np.arange(k), np.arange(k + 1, len(s))
        if not len(left) or not len(right):
            keep.append(k)
            continue
        i, j = np.meshgrid(left, right, indexing="ij")
        chord = z[i] + (z[j] - z[i]) * (s[k] - s[i]) / (s[j] - s[i])
        if (z[k] > chord + 1e-9).all():
            keep.append(k)
    return np.array(keep)


@pytest.mark.parametrize("seed", range(5))
def test_upper_hulls_of_many_profiles_are_each_profiles_hull(seed):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(0, 30, 12)
    total = rng.uniform(50.0, 500.0, len(sizes))
    za, zb = rng.uniform(0.0, 80.0, len(sizes)), rng.uniform(0.0, 80.0, len(sizes))
    inner = [np.sort(rng.uniform(1.0, t - 1.0, k)) for k, t in zip(sizes, total)]
    heights = [rng.uniform(0.0, 120.0, k) for k in sizes]
    owner = np.repeat(np.arange(len(sizes)), sizes)
    hs, hz, ho = _upper_hulls(np.concatenate(inner), np.concatenate(heights), owner, total, za, zb)
    for p in range(len(sizes)):
        s = np.r_[0.0, inner[p], total[p]]
        z = np.r_[za[p], heights[p], zb[p]]
        want = _hull_by_definition(s, z)
        np.testing.assert_array_equal(hs[ho == p], s[want])
        np.testing.assert_array_equal(hz[ho == p], z[want])


def test_arc_lengths_resample_and_interp_match_each_polyline_alone():
    rng = np.random.default_rng(7)
    lines = _polylines(rng, 9)
    pts, offsets = stack(lines)
    s = arc_lengths(pts, offsets)
    for line, got, back in zip(lines, split(s, offsets), split(pts, offsets)):
        np.testing.assert_allclose(got, np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))],
                                   atol=1e-9)
        np.testing.assert_array_equal(back, line)
    samples, owner, counts, along = resample(lines, 5.0)
    assert (counts >= 2).all() and len(samples) == counts.sum()
    q_owner = np.repeat(np.arange(len(lines)), 40)
    q_s = rng.uniform(-5.0, 1.05, len(q_owner)) * s[offsets[1:] - 1][q_owner]
    got = interp(q_owner, q_s, offsets, s, pts)
    for p, line in enumerate(lines):
        ls = split(s, offsets)[p]
        sel = q_owner == p
        want = np.column_stack([np.interp(q_s[sel], ls, line[:, 0]), np.interp(q_s[sel], ls, line[:, 1])])
        np.testing.assert_allclose(got[sel], want, atol=1e-9)
        # resampled points lie on the polyline at their distance along it
        here = owner == p
        np.testing.assert_allclose(samples[here], interp(np.full(here.sum(), p), along[here], offsets, s, pts),
                                   atol=1e-6)
