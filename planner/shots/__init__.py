"""Shot metrics: what the drone camera films, measured frame by frame (issue 10).

:mod:`planner.shots.frames` measures a landmark in any camera poses (crop, coverage, centred,
in shot, occlusion); :mod:`planner.shots.report` turns a timed flight into plan.json's ``shots``;
:mod:`planner.shots.picture` draws the drone camera's picture (studio preview, storyboard,
video) and :mod:`planner.shots.storyboard` lays a flight's frames out with their metrics.
The package sits right above :mod:`planner.field` so that the moves and the chain may score what
they film with it.
"""

from planner.shots.frames import Frames, ShotMeter
from planner.shots.report import Bar, measure_flight, shortfalls, shots_table

__all__ = ["Bar", "Frames", "ShotMeter", "measure_flight", "shortfalls", "shots_table"]
