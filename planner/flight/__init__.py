"""From the chosen chain to what the drone flies (paper §5.1 smoothing, §6 flight).

- :mod:`~planner.flight.trajectory`: :class:`Trajectory`, the sampled camera path;
- :mod:`~planner.flight.smoothing`: one quintic B-spline over the whole chain, re-checked;
- :mod:`~planner.flight.timelaw`: :func:`compute_flight`, speed/acceleration/yaw/gimbal limits;
- :mod:`~planner.flight.waypoints`: :func:`sample_waypoints`, straight legs within tolerance and
  outside every no-fly zone, per target's waypoint limit.
"""

from planner.flight.timelaw import Flight, FlightLimits, compute_flight
from planner.flight.trajectory import Trajectory
from planner.flight.waypoints import Mission, sample_waypoints

__all__ = ["Flight", "FlightLimits", "Mission", "Trajectory", "compute_flight", "sample_waypoints"]
