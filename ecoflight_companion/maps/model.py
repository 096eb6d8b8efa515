"""What a valid obstacle map is: the ObstacleMap, the checks its constructor runs, its limits.

A map is a 2.5-D height field: `heights[iy, ix]` is the top of whatever stands
in horizontal cell (ix, iy), in metres above the datum, and `ground[iy, ix]`
is the terrain under it. The local frame is ENU metres from the datum at the
south-west corner of cell [0, 0] (see docs/ARCHITECTURE.md, "Frames and
units"). Every map, however made (loaded, generated, imported), goes through
`validate`, so nothing downstream meets a malformed or absurd one.
"""

from __future__ import annotations

import math
from dataclasses import InitVar, dataclass, field

import numpy as np

from ecoflight_companion.errors import MapError

#: Refuse maps whose voxel lattice would exceed this many voxels.
MAX_VOXELS = 10**9
#: Refuse maps of more horizontal cells than this (checked from the file's headers
#: before any grid is read: 2e8 float32 cells are 800 MB; the imports refuse larger grids
#: before allocating them).
MAX_CELLS = 2 * 10**8
#: What a scalar key may hold, (low, high) inclusive, and its unit: 1 cm is finer than
#: any survey a flight needs and 1 km coarser than any obstacle; no multirotor flies
#: 10 km above the ground.
SCALAR_RANGES = {
    "resolution": (0.01, 1000.0, "metres per cell"),
    "vertical_resolution": (0.01, 1000.0, "metres per layer"),
    "ceiling_agl": (0.01, 10_000.0, "metres above the ground"),
}
#: heights and ground, metres above the datum: the Earth's relief spans less than
#: 20 km (Everest 8849 m, the Dead Sea shore -430 m), so a map spans less.
ELEVATION_RANGE_M = (-10_000.0, 10_000.0)
#: The origin's altitude, metres AMSL: the lowest dry land is -430 m, and 10 km is
#: above any place a multirotor can take off from.
ORIGIN_ALT_RANGE_M = (-1_000.0, 10_000.0)
DEFAULT_CEILING_AGL_M = 120.0


def validate(
    heights: np.ndarray,
    resolution: float,
    ground: np.ndarray | None = None,
    vertical_resolution: float | None = None,
    ceiling_agl: float = DEFAULT_CEILING_AGL_M,
    origin: tuple[float, float, float] | None = None,
    *,
    source: str = "map",
) -> tuple[np.ndarray, float, np.ndarray, float, float, tuple[float, float, float] | None]:
    """Check the fields of a map and return them normalised.

    Parameters
    ----------
    heights, resolution, ground, vertical_resolution, ceiling_agl, origin
        As in `ObstacleMap`; `ground` defaults to zeros, `vertical_resolution`
        to `resolution`.
    source : str
        What to call the map in messages (the file name when loading).

    Returns
    -------
    (heights, resolution, ground, vertical_resolution, ceiling_agl, origin)
        Read-only float32 copies of the grids, floats, and the origin as a
        tuple of three floats or None.

    Raises
    ------
    MapError
        One sentence naming `source`, the key, the value and what was expected.

    Example
    -------
    >>> h, *_ = validate(np.zeros((2, 3)), 1.0)
    >>> h.shape, h.dtype
    ((2, 3), dtype('float32'))
    """
    resolution = positive_scalar(resolution, "resolution", source)
    vertical_resolution = (
        resolution
        if vertical_resolution is None
        else positive_scalar(vertical_resolution, "vertical_resolution", source)
    )
    ceiling_agl = positive_scalar(ceiling_agl, "ceiling_agl", source)
    for key, number in (("resolution", resolution), ("vertical_resolution", vertical_resolution),
                        ("ceiling_agl", ceiling_agl)):
        _in_range(number, key, source)
    heights = _grid(heights, "heights", source)
    ny, nx = heights.shape
    if nx * ny > MAX_CELLS:
        raise MapError(
            f"{source}: key 'heights' has shape {heights.shape} = {nx * ny:.3g} cells, more "
            f"than the limit of {MAX_CELLS:.0e}."
        )
    if ground is None:
        ground = np.zeros_like(heights)
    else:
        ground = _grid(ground, "ground", source)
        if ground.shape != heights.shape:
            raise MapError(
                f"{source}: key 'ground' has shape {ground.shape} but 'heights' has "
                f"{heights.shape}; they must be equal."
            )
    nz = layer_count(float(ground.max()), ceiling_agl, vertical_resolution)
    if nx * ny * nz > MAX_VOXELS:
        raise MapError(
            f"{source}: the map is {nx} x {ny} x {nz} = {nx * ny * nz:.3g} voxels, "
            f"more than the limit of {MAX_VOXELS:.0e} (key 'ground' up to "
            f"{float(ground.max()):g} m plus 'ceiling_agl' {ceiling_agl:g} m in layers of "
            f"{vertical_resolution:g} m)."
        )
    below = heights < ground
    if below.any():
        iy, ix = (int(i) for i in np.argwhere(below)[0])
        raise MapError(
            f"{source}: key 'heights' is {heights[iy, ix]:g} at cell (ix={ix}, iy={iy}), "
            f"below the ground there ({ground[iy, ix]:g}); heights must be >= ground."
        )
    low_m, high_m = ELEVATION_RANGE_M
    for key, grid in (("heights", heights), ("ground", ground)):
        outside = (grid < low_m) | (grid > high_m)
        if outside.any():
            iy, ix = (int(i) for i in np.argwhere(outside)[0])
            raise MapError(
                f"{source}: key '{key}' is {grid[iy, ix]:g} at cell (ix={ix}, iy={iy}); "
                f"expected {low_m:g} to {high_m:g} m above the datum."
            )
    heights.setflags(write=False)
    ground.setflags(write=False)
    return heights, resolution, ground, vertical_resolution, ceiling_agl, _origin(origin, source)


def positive_scalar(value: object, key: str, source: str) -> float:
    """A finite number > 0 (a scalar or a one-element array), or MapError."""
    try:
        array = np.asarray(value, dtype=np.float64)
        number = float(array.reshape(-1)[0]) if array.size == 1 else None
    except (TypeError, ValueError):
        number = None
    if number is None or not math.isfinite(number) or number <= 0:
        raise MapError(f"{source}: key '{key}' is {_show(value)}; expected a finite number > 0.")
    return number


def _in_range(number: float, key: str, source: str) -> float:
    """`number` if within SCALAR_RANGES[key] (what a drone's map can mean), else MapError."""
    low, high, unit = SCALAR_RANGES[key]
    if not low <= number <= high:
        raise MapError(
            f"{source}: key '{key}' is {number:g}; expected {low:g} to {high:g} {unit}."
        )
    return number


def check_scalar(value: object, key: str, source: str = "map") -> float:
    """A scalar key ("resolution", "vertical_resolution", "ceiling_agl") checked as
    `validate` checks it (a finite number > 0 within SCALAR_RANGES), else MapError;
    for callers that compute with the value before a map exists."""
    return _in_range(positive_scalar(value, key, source), key, source)


def _grid(value: object, key: str, source: str) -> np.ndarray:
    """A finite 2-D float32 copy of a numeric array, or MapError."""
    array = np.asarray(value)
    if array.dtype.kind not in "biuf":
        raise MapError(
            f"{source}: key '{key}' has dtype {array.dtype}; expected numbers (float32)."
        )
    if array.ndim != 2 or 0 in array.shape:
        raise MapError(
            f"{source}: key '{key}' has shape {array.shape}; expected a non-empty 2-D "
            "array [ny, nx]."
        )
    array = np.array(array, dtype=np.float32)  # a private copy, made read-only by the caller
    bad = ~np.isfinite(array)
    if bad.any():
        iy, ix = (int(i) for i in np.argwhere(bad)[0])
        raise MapError(
            f"{source}: key '{key}' is {array[iy, ix]} at cell (ix={ix}, iy={iy}); "
            "expected finite numbers (no NaN or inf)."
        )
    return array


def _origin(value: object, source: str) -> tuple[float, float, float] | None:
    """(lat_deg, lon_deg, alt_amsl_m) of the datum, or None; MapError if malformed."""
    if value is None:
        return None
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        array = np.array([])
    if array.size != 3 or not np.isfinite(array).all():
        raise MapError(
            f"{source}: key 'origin' is {_show(value)}; expected three finite numbers "
            "(lat_deg, lon_deg, alt_amsl_m)."
        )
    lat, lon, alt = (float(v) for v in array)
    if not -90.0 <= lat <= 90.0:
        raise MapError(f"{source}: key 'origin' has latitude {lat:g}; expected -90 to 90 degrees.")
    if not -180.0 <= lon <= 180.0:
        raise MapError(
            f"{source}: key 'origin' has longitude {lon:g}; expected -180 to 180 degrees."
        )
    low_m, high_m = ORIGIN_ALT_RANGE_M
    if not low_m <= alt <= high_m:
        raise MapError(
            f"{source}: key 'origin' has altitude {alt:g}; expected {low_m:g} to {high_m:g} m AMSL."
        )
    return lat, lon, alt


def _guessed_grid(value: object, shape: tuple[int, int], source: str) -> np.ndarray:
    """The optional `guessed` layer as a read-only bool [ny, nx] copy (None -> all False)."""
    if value is None:
        grid = np.zeros(shape, dtype=bool)
    else:
        array = np.asarray(value)
        if array.dtype.kind not in "biu":
            raise MapError(
                f"{source}: key 'guessed' has dtype {array.dtype}; expected booleans (or 0/1)."
            )
        if array.shape != shape:
            raise MapError(
                f"{source}: key 'guessed' has shape {array.shape} but 'heights' has {shape}; "
                "they must be equal."
            )
        if array.dtype.kind != "b" and array.size and not np.isin(array, (0, 1)).all():
            raise MapError(f"{source}: key 'guessed' holds values other than 0 and 1; "
                           "expected booleans.")
        grid = array.astype(bool)  # a private copy
    grid.setflags(write=False)
    return grid


def _show(value: object) -> str:
    """A short rendering of a bad value for a message."""
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    return text if len(text) <= 60 else text[:57] + "..."


def layer_count(max_ground_m: float, ceiling_agl_m: float,
                vertical_resolution_m: float) -> int:
    """Number of voxel layers from the datum up to the highest allowed flight."""
    return max(1, math.ceil((max_ground_m + ceiling_agl_m) / vertical_resolution_m))


@dataclass(frozen=True, eq=False)
class ObstacleMap:
    """A city as a height field over a regular grid, with its datum.

    Parameters
    ----------
    heights : float32 [ny, nx]
        Top of what stands in each cell, metres above the datum (row = north
        index, column = east index); equal to `ground` where nothing stands.
    resolution : float
        Metres per cell, horizontally.
    ground : float32 [ny, nx], optional
        Terrain elevation above the datum (zeros by default).
    vertical_resolution : float, optional
        Metres per voxel layer (default: `resolution`).
    ceiling_agl : float
        Highest allowed flight, metres above the ground.
    origin : (lat_deg, lon_deg, alt_amsl_m), optional
        WGS84 position of the datum (SW corner of cell [0, 0]); a map without
        it can be planned on but not turned into a mission.
    source : str, init only
        What to call the map in error messages (the file name when loaded).
    guessed : bool [ny, nx], optional, keyword only
        Cells whose top comes from a building of guessed height (no height or
        levels tag; see `osm_heights`); None -> all False. Kept read-only, saved
        as the optional npz key `guessed`, read by `guessed_under`.

    The constructor validates (see `validate`) and keeps read-only float32
    copies of the grids.

    Raises
    ------
    MapError
        If a field is malformed.

    Example
    -------
    >>> m = ObstacleMap(np.zeros((3, 4), np.float32), 2.0)
    >>> m.nx, m.ny, m.nz, m.extent_m
    (4, 3, 60, (8.0, 6.0, 120.0))
    """

    heights: np.ndarray
    resolution: float
    ground: np.ndarray | None = None
    vertical_resolution: float | None = None
    ceiling_agl: float = DEFAULT_CEILING_AGL_M
    origin: tuple[float, float, float] | None = None
    source: InitVar[str] = "map"
    guessed: np.ndarray | None = field(default=None, kw_only=True)

    def __post_init__(self, source: str) -> None:
        fields = validate(
            self.heights,
            self.resolution,
            self.ground,
            self.vertical_resolution,
            self.ceiling_agl,
            self.origin,
            source=source,
        )
        names = ("heights", "resolution", "ground", "vertical_resolution", "ceiling_agl", "origin")
        for name, value in zip(names, fields, strict=True):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "guessed", _guessed_grid(self.guessed, self.heights.shape, source))

    @property
    def nx(self) -> int:
        """Cells east."""
        return int(self.heights.shape[1])

    @property
    def ny(self) -> int:
        """Cells north."""
        return int(self.heights.shape[0])

    @property
    def nz(self) -> int:
        """Voxel layers from the datum up to max(ground) + ceiling_agl."""
        return layer_count(float(self.ground.max()), self.ceiling_agl, self.vertical_resolution)

    @property
    def extent_m(self) -> tuple[float, float, float]:
        """(width_m east, depth_m north, height_m of the voxel lattice)."""
        return (
            self.nx * self.resolution,
            self.ny * self.resolution,
            self.nz * self.vertical_resolution,
        )
