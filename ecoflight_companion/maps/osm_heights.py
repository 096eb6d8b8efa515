"""The height of an OpenStreetMap building: from its tags, or guessed from the file's others.

- Height of a feature: the ``height`` tag (metres, or with a unit: "12",
  "12 m", "12.5m", "40 ft", "40'", "40'6\\""), else ``building:height``,
  else (``building:levels`` + ``roof:levels``) x level height. A height tag
  that cannot be read, or is not in (0, 1000] m, falls back to the levels
  and is counted in the report.
- A building with neither gets a guessed height, learnt from the same file
  (`guess_heights`): the median height of the tagged buildings of its kind
  (``building=*`` value) when there are at least `MIN_TAGGED_PER_TYPE`,
  else the median of every known height in the file, else
  `FALLBACK_HEIGHT_M` (20 m); or one fixed ``default_height_m`` if the
  caller gives it. The report lists each guess and its basis, and the map's
  ``guessed`` layer marks the cells whose top is a guess (`maps.guessed_under`
  tells how many of them a route crosses, and at what clearance).
"""

from __future__ import annotations

import math
import re
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

#: Highest believable building height; larger tags are treated as typos.
MAX_BUILDING_HEIGHT_M = 1000.0
#: Fewest buildings of one `building=*` kind with a known height whose median the untagged
#: buildings of that kind take (with fewer: the median of every known height in the file).
MIN_TAGGED_PER_TYPE = 3
#: Height of an untagged building when the file has fewer than MIN_TAGGED_PER_TYPE known
#: heights to learn from: a six-storey block, high on purpose, since a guess that is too
#: low is what puts a drone into a roof (the old flat default was 9 m).
FALLBACK_HEIGHT_M = 20.0
DEFAULT_LEVEL_HEIGHT_M = 3.2

_FEET_M = 0.3048
_INCH_M = 0.0254
_NUMBER = r"(\d+(?:\.\d*)?|\.\d+)"
_METRES = re.compile(rf"^{_NUMBER}\s*(m|metres?|meters?)?$", re.IGNORECASE)
_FEET = re.compile(rf"^{_NUMBER}\s*(ft|feet|foot|')$", re.IGNORECASE)
_FEET_INCHES = re.compile(rf"^{_NUMBER}\s*'\s*{_NUMBER}\s*(\"|in)$", re.IGNORECASE)


class Building(NamedTuple):
    """One footprint to rasterise, as `osm_buildings.collect_buildings` finds it (its
    height, or NaN until `guess_heights` fills it in)."""

    shape: Any  # shapely (Multi)Polygon, lon/lat degrees (local metres once projected)
    height_m: float  # top above the ground; NaN until guessed when source is "guessed"
    is_part: bool  # a building:part (parts decide over the outline where they stand)
    source: str  # "height", "levels" or "guessed"
    kind: str  # the building=* (or building:part=*) value, e.g. "apartments"
    osm_id: str  # "way/1", "relation/2", ... as far as the export tells ("" if not)
    unreadable: bool = False  # a height tag was there but could not be used
    min_height_m: float = 0.0  # where a part starts above the ground


@dataclass(frozen=True)
class HeightGuess:
    """The height given to the buildings of one kind that had no height or levels tag.

    Attributes
    ----------
    kind : str
        The ``building=*`` value (``building:part=*`` for parts), e.g. "apartments".
    buildings : int
        How many buildings of that kind got this height.
    height_m : float
        The guessed height.
    basis : str
        "type": the median of the buildings of this kind with a known height;
        "all": too few of this kind, the median of every known height in the file;
        "fallback": too few known heights in the file, `FALLBACK_HEIGHT_M`;
        "given": the caller's fixed `default_height_m`.
    samples : int
        How many known heights the median is of (0 for "fallback" and "given").
    """

    kind: str
    buildings: int
    height_m: float
    basis: str
    samples: int

    def why(self) -> str:
        """e.g. "median of 187 tagged"."""
        return {
            "type": f"median of {self.samples} tagged",
            "all": f"median of all {self.samples} tagged",
            "fallback": f"fallback: fewer than {MIN_TAGGED_PER_TYPE} tagged in the file",
            "given": "--default-height",
        }[self.basis]

    def describe(self) -> str:
        """e.g. "apartments 368 at 16 m (median of 187 tagged)"."""
        return f"{self.kind} {self.buildings} at {round(self.height_m, 1):g} m ({self.why()})"


def parse_height_m(text: object) -> float | None:
    """A height tag in metres, or None if it cannot be read.

    Plain numbers are metres (OSM's default unit); "m", "ft", "'" and
    feet-and-inches (6'7") are understood.

    Example
    -------
    >>> [parse_height_m(t) for t in ("12", "12 m", "12.5m", "40 ft", "40'", "x")]
    [12.0, 12.0, 12.5, 12.192, 12.192, None]
    """
    if isinstance(text, bool):
        return None
    if isinstance(text, (int, float)):
        return float(text) if math.isfinite(text) else None
    if not isinstance(text, str):
        return None
    text = text.strip()
    if match := _METRES.match(text):
        return float(match.group(1))
    if match := _FEET.match(text):
        return float(match.group(1)) * _FEET_M
    if match := _FEET_INCHES.match(text):
        return float(match.group(1)) * _FEET_M + float(match.group(2)) * _INCH_M
    return None


def _levels(value: object) -> float | None:
    """A levels tag as a number >= 0, or None."""
    try:
        levels = float(str(value).strip())
    except ValueError:
        return None
    return levels if math.isfinite(levels) and levels >= 0 else None


def building_height_m(tags: Mapping[str, Any], *, level_height_m: float = DEFAULT_LEVEL_HEIGHT_M,
                      default_height_m: float = FALLBACK_HEIGHT_M) -> tuple[float, str, bool]:
    """Height of one building from its OSM tags.

    Parameters
    ----------
    tags : mapping
        The feature's OSM tags.
    level_height_m, default_height_m : float
        Metres per level, and the height when no tag tells.

    Returns
    -------
    (height_m, source, unreadable)
        `source` is "height", "levels" or "default"; `unreadable` is True when
        a height tag was present but could not be used.

    Example
    -------
    >>> building_height_m({"building:levels": "3", "roof:levels": "1"})
    (12.8, 'levels', False)
    >>> building_height_m({"height": "40 ft"})
    (12.192, 'height', False)
    """
    unreadable = False
    for key in ("height", "building:height"):
        if key in tags and tags[key] is not None:
            height = parse_height_m(tags[key])
            if height is not None and 0 < height <= MAX_BUILDING_HEIGHT_M:
                return height, "height", False
            unreadable = True
    levels = _levels(tags.get("building:levels"))
    if levels is not None:
        total = levels + (_levels(tags.get("roof:levels")) or 0.0)
        if total > 0:
            return total * level_height_m, "levels", unreadable
    return default_height_m, "default", unreadable


def base_height_m(tags: Mapping[str, Any], level_height_m: float) -> float:
    """Where a building or part starts above the ground (min_height, else
    building:min_level), metres."""
    if (value := parse_height_m(tags.get("min_height"))) is not None:
        return value
    return (_levels(tags.get("building:min_level")) or 0.0) * level_height_m


def tagged_height_m(tags: Mapping[str, Any], level_height_m: float) -> tuple[float, str, bool]:
    """(height or NaN, "height" | "levels" | "guessed", unreadable) from the tags."""
    height, source, unreadable = building_height_m(tags, level_height_m=level_height_m,
                                                   default_height_m=math.nan)
    return height, ("guessed" if source == "default" else source), unreadable


#: building=* values that name no type of building: their guesses learn from the whole file.
_NO_TYPE = {"yes", "", "true", "1"}


def guess_heights(buildings: list[Building], default_height_m: float | None = None
                  ) -> tuple[list[Building], tuple[HeightGuess, ...]]:
    """Give every building without a height tag a height learnt from the same file.

    The guess for a building of kind K (its ``building=*`` value) is the median height
    of the buildings of kind K with a known height (height or levels tag), when there
    are at least `MIN_TAGGED_PER_TYPE` of them; else the median of every known height
    in the file (again at least `MIN_TAGGED_PER_TYPE`); else `FALLBACK_HEIGHT_M`.
    ``building=yes`` names no type (the small sheds that mappers tag with levels are
    no guide to the untagged blocks), so it always takes the median of the whole file.
    A `default_height_m` given by the caller replaces all of that with one fixed height.

    Example
    -------
    >>> box = None  # shapes do not matter here
    >>> known = [Building(box, h, False, "height", "apartments", "") for h in (15, 16, 20)]
    >>> done, guesses = guess_heights(known + [Building(box, math.nan, False, "guessed", "apartments", "")])
    >>> done[-1].height_m, guesses[0].describe()
    (16.0, 'apartments 1 at 16 m (median of 3 tagged)')
    """
    known: dict[str, list[float]] = {}
    for b in buildings:
        if b.source != "guessed":
            known.setdefault(b.kind, []).append(b.height_m)
    everything = [h for heights in known.values() for h in heights]
    rule: dict[str, tuple[float, str, int]] = {}

    def guess(kind: str) -> tuple[float, str, int]:
        if kind not in rule:
            if default_height_m is not None:
                rule[kind] = (float(default_height_m), "given", 0)
            elif kind not in _NO_TYPE and len(known.get(kind, ())) >= MIN_TAGGED_PER_TYPE:
                rule[kind] = (float(np.median(known[kind])), "type", len(known[kind]))
            elif len(everything) >= MIN_TAGGED_PER_TYPE:
                rule[kind] = (float(np.median(everything)), "all", len(everything))
            else:
                rule[kind] = (FALLBACK_HEIGHT_M, "fallback", 0)
        return rule[kind]

    done, counts = [], Counter()
    for b in buildings:
        if b.source == "guessed":
            b = b._replace(height_m=guess(b.kind)[0])
            counts[b.kind] += 1
        done.append(b)
    guesses = tuple(HeightGuess(kind, n, *rule[kind]) for kind, n in counts.most_common())
    return done, guesses
