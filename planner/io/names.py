"""Structures by name: listing, searching and marking landmarks in files that tag none.

Raw OpenStreetMap and CityJSON files carry names (OSM ``name``, GeoJSON ``name``, the CityJSON
``name`` attribute) but no ``flyby:role``. Every structure with the same exact name is one
landmark (St Paul's is 107 ``building:part`` areas), unless the name belongs to separate sites
(a chain of shops): such a name is ambiguous and a site is chosen by its id (``way/123``).
The folding used for search ignores case and accents, so "millefiori" finds "Le Millefiori".
"""

from __future__ import annotations

import dataclasses
import difflib
import unicodedata
from collections.abc import Iterable
from dataclasses import dataclass

import shapely

from planner.errors import RequestError
from planner.scene import Role, Scene

SITE_GAP_M = 50.0  # structures of one name closer than this form one site
CLOSEST = 5  # names listed when a name is unknown or ambiguous
_QUOTES = str.maketrans({"\u2019": "'", "\u2018": "'", "\u02bc": "'", "`": "'", "\u201c": '"', "\u201d": '"'})


@dataclass(frozen=True)
class NamedStructures:
    """Every structure of the scene that carries one name, in one or more separate sites."""

    name: str
    members: tuple[int, ...]  # indices into Scene.structures
    height_m: float  # of the tallest member
    sites: tuple[tuple[int, ...], ...]  # members grouped by place, largest first
    landmark: str  # the landmark the members belong to, "" when none


def fold(text: str) -> str:
    """``text`` for comparison: case, accents, typographic quotes and spacing ignored."""
    decomposed = unicodedata.normalize("NFKD", text.translate(_QUOTES))
    bare = "".join(c for c in decomposed if not unicodedata.combining(c))
    return " ".join(bare.casefold().split())


def named_structures(scene: Scene) -> tuple[NamedStructures, ...]:
    """Named buildings (not context areas), tallest first, then by name."""
    groups: dict[str, list[int]] = {}
    for i, s in enumerate(scene.structures):
        if s.name and s.role is not Role.IGNORED:
            groups.setdefault(s.name, []).append(i)
    out = []
    for name, members in groups.items():
        roles = {scene.structures[i].group or scene.structures[i].label
                 for i in members if scene.structures[i].role is Role.LANDMARK}
        out.append(NamedStructures(
            name=name, members=tuple(members),
            height_m=max(scene.structures[i].height_m for i in members),
            sites=_sites(scene, members), landmark=next(iter(roles)) if len(roles) == 1 else ""))
    return tuple(sorted(out, key=lambda n: (-n.height_m, n.name)))


def search(scene: Scene, query: str, limit: int = 20) -> tuple[NamedStructures, ...]:
    """Names containing ``query`` (accents and case ignored): exact first, then prefixes, then taller."""
    q = fold(query)
    if not q:
        return ()
    hits = [(0 if fold(n.name) == q else 1 if fold(n.name).startswith(q) else 2, k, n)
            for k, n in enumerate(named_structures(scene)) if q in fold(n.name)]
    return tuple(n for _, _, n in sorted(hits, key=lambda h: h[:2])[:limit])


def closest_names(scene: Scene, text: str, n: int = CLOSEST) -> list[str]:
    """Landmark and structure names nearest to ``text``: containing it first, then by difflib."""
    names = list(dict.fromkeys([lm.name for lm in scene.landmarks]
                               + [s.name for s in named_structures(scene)]))
    folded: dict[str, str] = {}
    for name in names:
        folded.setdefault(fold(name), name)
    q = fold(text)
    containing = [name for key, name in folded.items() if q and q in key]
    similar = difflib.get_close_matches(q, list(folded), n=n, cutoff=0.6)
    return list(dict.fromkeys(containing[:n] + [folded[k] for k in similar]))[:n]


def mark_landmarks(scene: Scene, names: Iterable[str], option: str) -> tuple[Scene, tuple[str, ...]]:
    """The scene with each name a landmark, and the landmark names the given names stand for.

    A name is, in this order: a landmark of the scene; the exact name of structures (all of them
    become one landmark); a structure id (``way/123``); a name equal when case and accents are
    ignored. A name matching nothing, several names, or several separate sites is a RequestError
    naming ``option`` and listing the closest names.
    """
    resolved = []
    for text in names:
        scene, name = _mark(scene, text, option)
        resolved.append(name)
    return scene, tuple(resolved)


def _mark(scene: Scene, text: str, option: str) -> tuple[Scene, str]:
    if any(lm.name == text for lm in scene.landmarks):
        return scene, text
    named = {n.name: n for n in named_structures(scene)}
    entry = named.get(text)
    if entry is None:
        by_id = [i for i, s in enumerate(scene.structures) if s.source_id == text and s.role is not Role.IGNORED]
        if by_id:
            return _as_landmark(scene, _site_of(scene, named, by_id), text, option), text
        folded = [n for n in named.values() if fold(n.name) == fold(text)]
        folded += [lm for lm in scene.landmarks if fold(lm.name) == fold(text) and lm.name not in named]
        if len(folded) > 1:
            listed = ", ".join(f'"{n.name}"' for n in folded[:CLOSEST])
            raise RequestError(f'{option}: "{text}" is ambiguous: it matches {listed}; give the exact name')
        if not folded:
            closest = ", ".join(f'"{n}"' for n in closest_names(scene, text)) or "none"
            raise RequestError(f'{option}: unknown landmark "{text}": no landmark or structure has '
                               f"this name (closest names in this scene: {closest})")
        if not isinstance(folded[0], NamedStructures):
            return scene, folded[0].name
        entry = folded[0]
    if entry.landmark:
        return scene, entry.landmark
    if len(entry.sites) > 1:
        firsts = [scene.structures[site[0]] for site in entry.sites]
        ids = ", ".join(s.source_id or "at ({:.0f}, {:.0f}) m".format(*s.footprint.centroid.coords[0])
                        for s in firsts[:CLOSEST])
        how = ("give one of these ids instead" if all(s.source_id for s in firsts)
               else "give the features ids or distinct names")
        raise RequestError(f'{option}: "{text}" is ambiguous: {len(entry.sites)} separate sites have '
                           f"this name ({ids}); {how}")
    return _as_landmark(scene, list(entry.members), entry.name, option), entry.name


def _as_landmark(scene: Scene, members: list[int], group: str, option: str) -> Scene:
    """Members made landmark ``group``; taking a structure from another landmark is an error."""
    items = list(scene.structures)
    for i in members:
        s = items[i]
        if s.role is Role.LANDMARK and (s.group or s.label) != group:
            raise RequestError(f'{option}: "{group}" includes {s.label}, which is part of landmark '
                               f'"{s.group or s.label}"; name that landmark instead')
        items[i] = dataclasses.replace(s, role=Role.LANDMARK, group=group)
    return scene.with_structures(tuple(items))


def _sites(scene: Scene, members: list[int]) -> tuple[tuple[int, ...], ...]:
    """Members grouped by place: footprints within SITE_GAP_M of each other share a site."""
    if len(members) == 1:
        return (tuple(members),)
    grown = [scene.structures[i].footprint.buffer(SITE_GAP_M / 2) for i in members]
    merged = shapely.get_parts(shapely.union_all(grown))
    tree = shapely.STRtree(merged)
    site_of = [int(tree.query(g.representative_point(), predicate="intersects")[0]) for g in grown]
    sites: dict[int, list[int]] = {}
    for i, k in zip(members, site_of):
        sites.setdefault(k, []).append(i)
    return tuple(sorted((tuple(v) for v in sites.values()), key=len, reverse=True))


def _site_of(scene: Scene, named: dict[str, NamedStructures], chosen: list[int]) -> list[int]:
    """The structures with id ``chosen`` and, when named, the rest of their site."""
    entry = named.get(scene.structures[chosen[0]].name)
    site = next((site for site in entry.sites if chosen[0] in site), ()) if entry else ()
    return sorted(set(chosen) | set(site))
