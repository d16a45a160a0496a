"""Candidate local camera moves per landmark (paper §4.2, eqs. 2–5).

View cells around the landmark (sectors x layers, plus the top region), one key view per cell,
moves interpolated between key views and scored by E_local = E_quality + E_axis + E_rot; the
best move of each region-count category is kept. Module :mod:`~planner.moves.local` holds it all.
"""

from planner.moves.local import LocalMove, MoveSet, plan_moves

__all__ = ["LocalMove", "MoveSet", "plan_moves"]
