"""What a context area is on the ground (water, green, paved), from OpenStreetMap-style tags.

Context areas (role ignored) are never no-fly zones; their surface only says how the studio and
the drone picture draw them, so that a city has its river and its parks.
"""

from __future__ import annotations

from collections.abc import Mapping

from planner.scene import Surface

# key -> values (None: any value) that make an area context, by surface; the first match wins
SURFACE_TAGS: dict[Surface, dict[str, set[str] | None]] = {
    Surface.WATER: {
        "natural": {"water", "bay"},
        "water": None,
        "waterway": {"riverbank", "dock", "canal", "river"},
        "landuse": {"basin", "reservoir"},
    },
    Surface.GREEN: {
        "leisure": {"park", "garden", "pitch", "common", "nature_reserve", "golf_course", "playground"},
        "landuse": {"grass", "forest", "meadow", "recreation_ground", "village_green", "cemetery",
                    "allotments", "orchard"},
        "natural": {"wood", "scrub", "grassland", "heath"},
    },
    Surface.PAVED: {
        "man_made": {"pier", "bridge", "pontoon", "breakwater", "groyne", "quay"},
    },
}
CONTEXT_KEYS = tuple(dict.fromkeys(k for tags in SURFACE_TAGS.values() for k in tags))


def surface_of(tags: Mapping[str, object]) -> Surface | None:
    """The surface the tags describe, or None when they describe no context area."""
    for surface, keys in SURFACE_TAGS.items():
        for key, values in keys.items():
            value = tags.get(key)
            if value is not None and (values is None or value in values):
                return surface
    return None
