"""The camera trajectory every stage after the chain passes around: poses as arrays, not objects."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """A densely sampled camera path in the local frame.

    ``segment[i]`` says what sample i belongs to: ``"transition"`` or ``"move:<landmark>"``.
    ``t_s`` is filled in by the time law (:mod:`planner.flight.timelaw`); None before that.
    """

    positions_m: np.ndarray  # (N, 3)
    heading_deg: np.ndarray  # (N,) compass, (-180, 180]
    tilt_deg: np.ndarray  # (N,) gimbal pitch, [-90, 0]
    segment: np.ndarray  # (N,) str
    t_s: np.ndarray | None = None  # (N,)

    def __post_init__(self) -> None:
        n = len(self.positions_m)
        for name in ("heading_deg", "tilt_deg", "segment"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"trajectory {name} has {len(getattr(self, name))} samples, expected {n}")

    def __len__(self) -> int:
        return len(self.positions_m)

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(np.diff(self.positions_m, axis=0), axis=1).sum())

    def arc_length(self) -> np.ndarray:
        """Cumulative distance along the path at each sample (N,)."""
        steps = np.linalg.norm(np.diff(self.positions_m, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(steps)])
