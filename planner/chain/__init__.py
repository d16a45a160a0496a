"""Transitions between moves and the global chain (paper §5).

- :mod:`~planner.chain.routes`: shortest safe routes around the no-fly zones (visibility graphs
  per altitude level);
- :mod:`~planner.chain.transitions`: transition energies E_trans (eqs. 6–9) for every pair of
  directed moves;
- :mod:`~planner.chain.reduced`: the Set-TSP in the packed form both solvers read;
- :mod:`~planner.chain.set_tsp`: :func:`solve_set_tsp`, exact (layered DP, Held–Karp) where it
  fits, else the local search of :mod:`~planner.chain.search` (§5.2) on both cores, with the
  moves of :mod:`~planner.chain.neighbourhoods`.
"""

from planner.chain.routes import Route, RoutePlanner
from planner.chain.set_tsp import ChainError, ChainSolution, solve_set_tsp
from planner.chain.transitions import Node, TransitionTable, transition_table

__all__ = ["ChainError", "ChainSolution", "Node", "Route", "RoutePlanner", "TransitionTable",
           "solve_set_tsp", "transition_table"]
