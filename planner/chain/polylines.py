"""Many polylines as one array, for the route and transition stages that handle thousands at once.

A batch is the polylines' vertices stacked, with ``offsets`` (len + 1) marking where each starts;
arc lengths, resampling and splitting then cost a few numpy calls instead of one loop per route.
"""

from __future__ import annotations

import numpy as np


def stack(polylines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The vertices of every polyline in one array, and the offsets where each one starts."""
    offsets = np.r_[0, np.cumsum([len(p) for p in polylines])].astype(np.int64)
    return np.concatenate(polylines), offsets


def split(points: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    """The polylines of a batch again (views into ``points``)."""
    return np.split(points, offsets[1:-1])


def arc_lengths(points: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Distance along its own polyline to every vertex of a batch (0 at each first vertex)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    seg[offsets[1:-1] - 1] = 0.0  # no segment from one polyline's last vertex to the next's first
    run = np.r_[0.0, np.cumsum(seg)]
    return run - np.repeat(run[offsets[:-1]], np.diff(offsets))


def resample(polylines: list[np.ndarray], step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every polyline resampled about every ``step`` m, ends included, as one array.

    Returns the samples, the polyline of each sample, the sample count per polyline (at least
    2) and each sample's distance along its polyline.
    """
    seg_a = np.concatenate([p[:-1] for p in polylines])
    seg_d = np.concatenate([p[1:] for p in polylines]) - seg_a  # each segment's step
    n_seg = [len(p) - 1 for p in polylines]
    seg_len = np.linalg.norm(seg_d, axis=1)
    total = np.bincount(np.repeat(np.arange(len(polylines)), n_seg), weights=seg_len, minlength=len(polylines))
    counts = np.maximum(np.ceil(total / step).astype(np.int64) + 1, 2)
    owner = np.repeat(np.arange(len(polylines)), counts)
    first = np.repeat(np.r_[0, np.cumsum(counts)[:-1]], counts)
    s = (np.arange(counts.sum()) - first) / np.repeat(counts - 1, counts) * np.repeat(total, counts)
    # locate each sample's segment: offsets of the segments along their own polyline
    seg_start = np.cumsum(seg_len) - seg_len
    seg_start -= np.repeat(np.r_[0, np.cumsum(total)[:-1]], n_seg)
    seg_start[np.r_[0, np.cumsum(n_seg)[:-1]]] = 0.0  # no round-off
    seg_start = np.maximum(seg_start, 0.0)
    span = total.max() + 1
    key_seg = np.repeat(np.arange(len(polylines)) * span, n_seg) + seg_start
    key = np.repeat(np.arange(len(polylines)) * span, counts) + s
    k = np.clip(np.searchsorted(key_seg, key, side="right") - 1, 0, len(seg_a) - 1)
    f = np.clip((s - seg_start.take(k)) / np.maximum(seg_len, 1e-12).take(k), 0.0, 1.0)
    return seg_a.take(k, axis=0) + f[:, None] * seg_d.take(k, axis=0), owner, counts, s


def interp(owner: np.ndarray, s: np.ndarray, offsets: np.ndarray, table_s: np.ndarray,
           values: np.ndarray) -> np.ndarray:
    """``np.interp`` of each query (its polyline ``owner``, position ``s``) in its own polyline's
    table: ``table_s`` rising within each polyline of ``offsets``, ``values`` (n,) or (n, d)."""
    span = float(max(table_s.max(initial=0.0), s.max(initial=0.0))) + 1.0
    table_owner = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    i = np.searchsorted(table_owner * span + table_s, owner * span + s, side="right") - 1
    i = np.clip(i, offsets[owner], offsets[owner + 1] - 2)  # a knot and the next, of its own table
    width = table_s[i + 1] - table_s[i]
    f = np.clip((s - table_s[i]) / np.where(width > 0, width, 1.0), 0.0, 1.0)
    f = f.reshape(f.shape + (1,) * (values.ndim - 1))
    return values[i] + f * (values[i + 1] - values[i])
