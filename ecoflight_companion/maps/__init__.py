"""Obstacle maps: the .npz file, the blocked-voxel rule, frames and random cities.

A map is a 2.5-D height field: `heights[iy, ix]` is the top of whatever stands
in horizontal cell (ix, iy), in metres above the datum, and `ground[iy, ix]`
is the terrain under it. The local frame is ENU metres from the datum at the
south-west corner of cell [0, 0] (see docs/ARCHITECTURE.md, "Frames and
units"). Which voxels a drone may occupy is decided in one place,
`occupancy()`, and kept column-wise so a kilometre-square city at 1 m costs a
few megabytes, not a dense voxel array.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from dataclasses import InitVar, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pymap3d
from scipy import ndimage

from ecoflight_companion.errors import MapError, PlanInputError

#: Refuse maps whose voxel lattice would exceed this many voxels.
MAX_VOXELS = 10**9
#: Refuse maps of more horizontal cells than this (checked from the file's headers
#: before any grid is read: 2e8 float32 cells are 800 MB; geoimport.MAX_CELLS is the same).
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
#: A scalar key's array may hold this many numbers before it is refused unread.
_SMALL_ARRAY = 16
DEFAULT_CEILING_AGL_M = 120.0

_FLOAT_KEYS = ("resolution", "vertical_resolution", "ceiling_agl")
_ARRAY_KEYS = ("heights", "ground")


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
    resolution = _positive(resolution, "resolution", source)
    vertical_resolution = (
        resolution
        if vertical_resolution is None
        else _positive(vertical_resolution, "vertical_resolution", source)
    )
    ceiling_agl = _positive(ceiling_agl, "ceiling_agl", source)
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


def _positive(value: object, key: str, source: str) -> float:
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
    return _in_range(_positive(value, key, source), key, source)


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
        levels tag; see `geoimport`); None -> all False. Kept read-only, saved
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
        for name, value in zip(names, fields):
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


# --------------------------------------------------------------------------- files


def load(path: str | os.PathLike) -> ObstacleMap:
    """Read a map from an .npz file (format in DESIGN.md, "The map file").

    Parameters
    ----------
    path : str or PathLike
        The .npz file: required keys `heights`, `resolution`; optional
        `ground`, `vertical_resolution`, `ceiling_agl`, `origin`, `guessed`
        (bool [ny, nx]; absent -> all False).

    Returns
    -------
    ObstacleMap

    Raises
    ------
    MapError
        If the file is missing, not an npz, or any key is malformed; sizes are
        checked from the array headers before the grids are read, and pickled
        objects are never loaded.

    Example
    -------
    >>> m = load("missions/city.npz")
    >>> m.heights.shape, m.resolution
    ((600, 600), 1.0)
    """
    name = str(path)
    if not Path(path).exists():
        raise MapError(f"{name}: no such map file.")
    if not Path(path).is_file() or not zipfile.is_zipfile(path):
        raise MapError(
            f"{name}: not an .npz map (no complete zip archive: another format, or truncated)."
        )
    try:
        with zipfile.ZipFile(path) as archive, np.load(path, allow_pickle=False) as npz:
            headers = _headers(archive, name)
            for key in ("heights", "resolution"):
                if key not in headers:
                    raise MapError(f"{name}: key '{key}' is missing; an .npz map needs it.")
            _check_size_from_headers(npz, headers, name)
            if "guessed" in headers and headers["guessed"][0] != headers["heights"][0]:
                raise MapError(
                    f"{name}: key 'guessed' has shape {headers['guessed'][0]} but 'heights' has "
                    f"{headers['heights'][0]}; they must be equal."
                )
            keys = (*_ARRAY_KEYS, *_FLOAT_KEYS, "origin", "guessed")
            values = {key: npz[key] for key in keys if key in headers}
    except MapError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as error:
        raise MapError(f"{name}: the .npz archive is damaged or unreadable ({error}).") from None
    return ObstacleMap(
        heights=values["heights"],
        resolution=values["resolution"],
        ground=values.get("ground"),
        vertical_resolution=values.get("vertical_resolution"),
        ceiling_agl=values.get("ceiling_agl", DEFAULT_CEILING_AGL_M),
        origin=values.get("origin"),
        source=name,
        guessed=values.get("guessed"),
    )


_HEADER_READERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}


def _headers(archive: zipfile.ZipFile, name: str) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shape and dtype of every array in the archive, read from the .npy headers only."""
    headers = {}
    for member in archive.namelist():
        key = member.removesuffix(".npy")
        with archive.open(member) as stream:
            try:
                version = np.lib.format.read_magic(stream)
                read_header = _HEADER_READERS.get(version)
                if read_header is None:
                    raise ValueError(f"unsupported .npy format version {version}")
                shape, _, dtype = read_header(stream)
            except ValueError as error:
                raise MapError(f"{name}: key '{key}' is not a NumPy array ({error}).") from None
        if dtype.hasobject:
            raise MapError(
                f"{name}: key '{key}' holds Python objects (dtype {dtype}); maps hold numbers "
                "only and pickled objects are never loaded."
            )
        headers[key] = (shape, dtype)
    return headers


def _check_size_from_headers(npz, headers, name: str) -> None:
    """Refuse a malformed or absurd map from the .npy headers alone, before reading grids.

    `heights` must be a non-empty 2-D array of numbers; the scalar keys and the
    origin may hold only a handful of numbers; every other array (ground, any
    further grid) must be numbers of the shape of `heights`; and the lattice
    the shapes and scalars make is at most MAX_VOXELS voxels and MAX_CELLS
    cells. So a header announcing gigabytes is refused without reading them.
    """
    shape, dtype = headers["heights"]
    if dtype.kind not in "biuf":
        raise MapError(f"{name}: key 'heights' has dtype {dtype}; expected numbers (float32).")
    if len(shape) != 2 or 0 in shape:
        raise MapError(
            f"{name}: key 'heights' has shape {shape}; expected a non-empty 2-D array [ny, nx]."
        )
    for key, (other, other_dtype) in headers.items():
        if key == "heights" or math.prod(other) <= _SMALL_ARRAY:
            continue  # small: read, then checked with its value shown
        if key in _FLOAT_KEYS or key == "origin":
            expected = ("three numbers (lat_deg, lon_deg, alt_amsl_m)" if key == "origin"
                        else "one number")
            raise MapError(f"{name}: key '{key}' has shape {other}; expected {expected}.")
        if other_dtype.kind not in "biuf":
            raise MapError(
                f"{name}: key '{key}' has dtype {other_dtype}; expected numbers (float32)."
            )
        if other != shape:
            raise MapError(
                f"{name}: key '{key}' has shape {other} but 'heights' has {shape}; "
                "they must be equal."
            )
    cells = shape[0] * shape[1]
    vres_key = "vertical_resolution" if "vertical_resolution" in headers else "resolution"
    vres = _positive(npz[vres_key], vres_key, name)
    ceiling = (
        _positive(npz["ceiling_agl"], "ceiling_agl", name)
        if "ceiling_agl" in headers
        else DEFAULT_CEILING_AGL_M
    )
    for key, number in ((vres_key, vres), ("ceiling_agl", ceiling)):
        if number > SCALAR_RANGES[key][1]:
            _in_range(number, key, name)  # a 1e308 m ceiling is refused as such
    # Ground is not read yet; the ceiling alone gives a lower bound on the layers.
    # In floats: a layer of 1e-310 m must not overflow.
    per_column = ceiling / vres
    voxels = cells * max(1.0, float(math.ceil(per_column))) if per_column < 1e300 else math.inf
    if voxels > MAX_VOXELS:
        count = f"{voxels:.3g}" if math.isfinite(voxels) else "an unbounded number of"
        raise MapError(
            f"{name}: key 'heights' has shape {shape}, which with the ceiling makes "
            f"{count} voxels, more than the limit of {MAX_VOXELS:.0e} (ceiling_agl "
            f"{ceiling:g} m, {vres_key} {vres:g} m)."
        )
    if cells > MAX_CELLS:
        raise MapError(
            f"{name}: key 'heights' has shape {shape} = {cells:.3g} cells, more than the "
            f"limit of {MAX_CELLS:.0e}."
        )


def save(obstacle_map: ObstacleMap, path: str | os.PathLike) -> None:
    """Write a map as a compressed .npz that `load` reads back exactly.

    Parameters
    ----------
    obstacle_map : ObstacleMap
    path : str or PathLike
        Destination, written under exactly this name.

    Raises
    ------
    MapError
        If the file cannot be written.

    Example
    -------
    >>> save(random_city(20, 20, 10, 0.3), "/tmp/c.npz")  # doctest: +SKIP
    """
    m = obstacle_map
    arrays = {
        "heights": m.heights,
        "ground": m.ground,
        "resolution": np.float64(m.resolution),
        "vertical_resolution": np.float64(m.vertical_resolution),
        "ceiling_agl": np.float64(m.ceiling_agl),
    }
    if m.origin is not None:
        arrays["origin"] = np.array(m.origin, dtype=np.float64)
    if m.guessed.any():  # optional: a map without guessed heights stays as it always was
        arrays["guessed"] = m.guessed
    try:
        # Through a file object so NumPy does not append ".npz" to the name.
        with open(path, "wb") as stream:
            np.savez_compressed(stream, **arrays)
    except OSError as error:
        raise MapError(f"{path}: cannot write the map ({error.strerror}).") from None


# --------------------------------------------------------------------------- occupancy


@dataclass(frozen=True, eq=False)
class Occupancy:
    """Which voxels a drone may occupy, one free interval per column.

    Voxel (ix, iy, iz) is free iff min_free_iz[iy, ix] <= iz <= max_free_iz[iy, ix];
    a column with max_free_iz < min_free_iz is blocked entirely. Built by
    `occupancy()`, which holds the rule.
    """

    min_free_iz: np.ndarray  # int32 [ny, nx]
    max_free_iz: np.ndarray  # int32 [ny, nx]
    nz: int

    @property
    def nx(self) -> int:
        return int(self.min_free_iz.shape[1])

    @property
    def ny(self) -> int:
        return int(self.min_free_iz.shape[0])

    def is_free(self, ix, iy, iz):
        """Whether voxel(s) (ix, iy, iz) are free; False outside the grid.

        Takes scalars (returns bool) or broadcastable integer arrays (returns a
        bool array).
        """
        ix, iy, iz = np.asarray(ix), np.asarray(iy), np.asarray(iz)
        inside = (
            (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny) & (iz >= 0) & (iz < self.nz)
        )
        cx = np.where(inside, ix, 0)
        cy = np.where(inside, iy, 0)
        free = inside & (iz >= self.min_free_iz[cy, cx]) & (iz <= self.max_free_iz[cy, cx])
        return bool(free) if free.ndim == 0 else free


def dilated_tops(obstacle_map: ObstacleMap, margin_m: float) -> np.ndarray:
    """Heights dilated horizontally by a safety margin (float32 [ny, nx]).

    Cell (ix, iy) takes the maximum height of every cell whose square comes
    within `margin_m` (strictly) of the cell's centre, so a free voxel centre
    is at least `margin_m` horizontally from anything higher than it allows.
    `margin_m` = 0 leaves the heights unchanged.
    """
    if margin_m < 0 or not math.isfinite(margin_m):
        raise MapError(f"margin_m is {margin_m!r}; expected a finite number >= 0.")
    reach = math.ceil(margin_m / obstacle_map.resolution + 0.5)
    offsets = np.arange(-reach, reach + 1)
    # Distance from a cell centre to the nearest point of the square `offset` cells away.
    gap = np.maximum(np.abs(offsets) - 0.5, 0.0) * obstacle_map.resolution
    disc = np.hypot(gap[:, None], gap[None, :]) < margin_m
    disc[reach, reach] = True
    if disc.sum() == 1:
        return obstacle_map.heights
    return ndimage.maximum_filter(obstacle_map.heights, footprint=disc, mode="nearest")


def occupancy(
    obstacle_map: ObstacleMap, clearance_m: float = 2.0, margin_m: float = 1.0
) -> Occupancy:
    """The blocked-voxel rule of the whole project, per column.

    Voxel (ix, iy, iz), whose centre is at z = (iz + 0.5) * vertical_resolution,
    is free iff

        z >= dilated_top[iy, ix] + clearance_m   and   z <= ground[iy, ix] + ceiling_agl

    where `dilated_top = dilated_tops(map, margin_m)` (the heights dilated by a
    disc of radius `margin_m`). Everything else is blocked, as is anything
    outside the grid.

    Parameters
    ----------
    obstacle_map : ObstacleMap
    clearance_m : float
        Vertical clearance above the (dilated) top of what stands below, >= 0.
    margin_m : float
        Horizontal safety margin around obstacles, >= 0.

    Returns
    -------
    Occupancy
        int32 [ny, nx] bounds of the free interval of each column; no dense
        voxel array is built.

    Raises
    ------
    MapError
        If `clearance_m` or `margin_m` is negative or not finite.

    Example
    -------
    >>> m = ObstacleMap(np.array([[0.0, 10.0]], np.float32), 1.0, ceiling_agl=20.0)
    >>> occ = occupancy(m, clearance_m=2.0, margin_m=0.0)
    >>> occ.min_free_iz.tolist(), occ.max_free_iz.tolist()
    ([[2, 12]], [[19, 19]])
    """
    if clearance_m < 0 or not math.isfinite(clearance_m):
        raise MapError(f"clearance_m is {clearance_m!r}; expected a finite number >= 0.")
    m = obstacle_map
    vres = m.vertical_resolution
    floor_m = dilated_tops(m, margin_m).astype(np.float64) + clearance_m
    roof_m = m.ground.astype(np.float64) + m.ceiling_agl

    def centre(iz: np.ndarray) -> np.ndarray:
        return (iz + 0.5) * vres

    # Closed forms, then one correction step so that rounding never disagrees
    # with the rule as written on voxel centres.
    low = np.ceil(floor_m / vres - 0.5)
    low = np.where(centre(low - 1) >= floor_m, low - 1, low)
    low = np.where(centre(low) < floor_m, low + 1, low)
    high = np.floor(roof_m / vres - 0.5)
    high = np.where(centre(high + 1) <= roof_m, high + 1, high)
    high = np.where(centre(high) > roof_m, high - 1, high)
    nz = m.nz
    low = np.clip(low, 0, nz).astype(np.int32)
    high = np.clip(high, -1, nz - 1).astype(np.int32)
    return Occupancy(min_free_iz=low, max_free_iz=high, nz=nz)


# --------------------------------------------------------------------------- frames


def _result(values: tuple, scalar: bool) -> tuple:
    """Return plain Python numbers for scalar input, arrays otherwise."""
    return tuple(v.item() for v in values) if scalar else values


def _is_scalar(*values) -> bool:
    return all(np.ndim(v) == 0 for v in values)


def cell_to_enu(obstacle_map: ObstacleMap, ix, iy, iz) -> tuple:
    """ENU metres of voxel centres ((ix+.5)*res, (iy+.5)*res, (iz+.5)*vres).

    Scalars in, floats out; arrays in (broadcast), float64 arrays out.
    """
    res, vres = obstacle_map.resolution, obstacle_map.vertical_resolution
    x = (np.asarray(ix, dtype=np.float64) + 0.5) * res
    y = (np.asarray(iy, dtype=np.float64) + 0.5) * res
    z = (np.asarray(iz, dtype=np.float64) + 0.5) * vres
    return _result(np.broadcast_arrays(x, y, z), _is_scalar(ix, iy, iz))


def enu_to_cell(obstacle_map: ObstacleMap, x, y, z) -> tuple:
    """Indices (ix, iy, iz) of the voxel containing ENU point(s) (floor; not bounds-checked).

    Scalars in, ints out; arrays in (broadcast), int64 arrays out.
    """
    res, vres = obstacle_map.resolution, obstacle_map.vertical_resolution
    ix = np.floor(np.asarray(x, dtype=np.float64) / res).astype(np.int64)
    iy = np.floor(np.asarray(y, dtype=np.float64) / res).astype(np.int64)
    iz = np.floor(np.asarray(z, dtype=np.float64) / vres).astype(np.int64)
    return _result(np.broadcast_arrays(ix, iy, iz), _is_scalar(x, y, z))


def _require_origin(obstacle_map: ObstacleMap) -> tuple[float, float, float]:
    if obstacle_map.origin is None:
        raise MapError(
            "the map has no 'origin' (lat_deg, lon_deg, alt_amsl_m), so its local metres "
            "cannot be placed on the Earth."
        )
    return obstacle_map.origin


def enu_to_geodetic(obstacle_map: ObstacleMap, x, y, z) -> tuple:
    """WGS84 (lat_deg, lon_deg, alt_amsl_m) of ENU point(s), through pymap3d.

    The datum's altitude is taken as the ellipsoidal height of the ENU origin,
    so altitudes come out in the datum's (AMSL) sense; the geoid's slope over a
    city is negligible.

    Raises
    ------
    MapError
        If the map has no origin.
    """
    lat0, lon0, alt0 = _require_origin(obstacle_map)
    values = pymap3d.enu2geodetic(
        np.asarray(x, dtype=np.float64),
        np.asarray(y, dtype=np.float64),
        np.asarray(z, dtype=np.float64),
        lat0,
        lon0,
        alt0,
    )
    return _result(tuple(np.asarray(v, dtype=np.float64) for v in values), _is_scalar(x, y, z))


def geodetic_to_enu(obstacle_map: ObstacleMap, lat_deg, lon_deg, alt_amsl_m) -> tuple:
    """ENU metres of WGS84 point(s); the inverse of `enu_to_geodetic`.

    Raises
    ------
    MapError
        If the map has no origin.
    """
    lat0, lon0, alt0 = _require_origin(obstacle_map)
    values = pymap3d.geodetic2enu(
        np.asarray(lat_deg, dtype=np.float64),
        np.asarray(lon_deg, dtype=np.float64),
        np.asarray(alt_amsl_m, dtype=np.float64),
        lat0,
        lon0,
        alt0,
    )
    return _result(
        tuple(np.asarray(v, dtype=np.float64) for v in values),
        _is_scalar(lat_deg, lon_deg, alt_amsl_m),
    )


def ground_at(obstacle_map: ObstacleMap, x, y):
    """Ground elevation (m above datum) of the cell under ENU point(s) (x, y).

    Raises
    ------
    PlanInputError
        If a point lies outside the map.
    """
    m = obstacle_map
    ix, iy, _ = enu_to_cell(m, x, y, 0.0)
    ix, iy = np.asarray(ix), np.asarray(iy)
    outside = (ix < 0) | (ix >= m.nx) | (iy < 0) | (iy >= m.ny)
    if outside.any():
        width, depth, _ = m.extent_m
        raise PlanInputError(
            f"point (x={x}, y={y}) m is outside the map, which spans x 0..{width:g} and "
            f"y 0..{depth:g} m."
        )
    ground = m.ground[iy, ix].astype(np.float64)
    return float(ground) if ground.ndim == 0 else ground


class GuessedUnder(NamedTuple):
    """What a flight passes over whose height was guessed (see `guessed_under`)."""

    buildings: int  # groups of adjacent guessed cells (8-connected) the path crosses
    lowest_clearance_m: float | None  # least height of the path above their tops; None if none


def _cells_crossed(obstacle_map: ObstacleMap, points: np.ndarray) -> tuple[np.ndarray, ...]:
    """Every cell (ix, iy) whose square a polyline passes through (a segment of positive
    length inside it, or a lone point in it), with the lowest z of the polyline there."""
    res = obstacle_map.resolution
    cells_x, cells_y, lows = [], [], []
    if len(points) == 1:
        points = np.vstack([points, points])
    for p0, p1 in zip(points[:-1], points[1:]):
        d = p1 - p0
        # The parameters where the segment crosses a grid line, and its two ends.
        ts = [np.array([0.0, 1.0])]
        for axis in (0, 1):
            if d[axis] != 0.0:
                lo, hi = sorted((p0[axis] / res, p1[axis] / res))
                lines = np.arange(math.ceil(lo), math.floor(hi) + 1) * res
                ts.append((lines - p0[axis]) / d[axis])
        t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
        if len(t) == 1:  # a point: the cell it is in
            t = np.array([0.0, 0.0])
        # Each interval between crossings lies in one cell: the one holding its middle.
        centre = p0 + ((t[:-1] + t[1:]) / 2)[:, None] * d
        cells_x.append(np.floor(centre[:, 0] / res).astype(np.int64))
        cells_y.append(np.floor(centre[:, 1] / res).astype(np.int64))
        z = p0[2] + t * d[2]
        lows.append(np.minimum(z[:-1], z[1:]))  # z is linear along the interval
    return np.concatenate(cells_x), np.concatenate(cells_y), np.concatenate(lows)


def guessed_under(obstacle_map: ObstacleMap, points_m) -> GuessedUnder:
    """How many buildings of guessed height a flight passes over, and at what clearance.

    Parameters
    ----------
    obstacle_map : ObstacleMap
        Its `guessed` layer marks the cells whose top is a guess.
    points_m : float [N, 3]
        The flight as a polyline in the map's ENU metres (waypoints, N >= 1).

    Returns
    -------
    GuessedUnder(buildings, lowest_clearance_m)
        `buildings`: groups of adjacent (8-connected) guessed cells whose squares the
        polyline passes through, so a terrace of guessed houses counts once;
        `lowest_clearance_m`: the least height of the polyline above the top of any
        of those cells (None when it crosses none). Cells outside the map are ignored.

    Raises
    ------
    PlanInputError
        If `points_m` is not a non-empty [N, 3] array of finite numbers.

    Example
    -------
    >>> h = np.array([[0, 10, 10, 0]], np.float32)
    >>> m = ObstacleMap(h, 1.0, guessed=h > 0)
    >>> guessed_under(m, [(0.5, 0.5, 15.0), (3.5, 0.5, 12.0)])
    GuessedUnder(buildings=1, lowest_clearance_m=2.5)
    """
    try:
        points = np.array(points_m, dtype=np.float64)
    except (TypeError, ValueError):
        points = np.empty((0, 0))
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0 \
            or not np.isfinite(points).all():
        raise PlanInputError(
            f"guessed_under: points_m has shape {points.shape}; expected finite [N, 3] metres "
            "(N >= 1)."
        )
    m = obstacle_map
    if not m.guessed.any():
        return GuessedUnder(0, None)
    ix, iy, low = _cells_crossed(m, points)
    inside = (ix >= 0) & (ix < m.nx) & (iy >= 0) & (iy < m.ny)
    ix, iy, low = ix[inside], iy[inside], low[inside]
    over = m.guessed[iy, ix]
    if not over.any():
        return GuessedUnder(0, None)
    labels, _ = ndimage.label(m.guessed, structure=np.ones((3, 3), dtype=bool))
    groups = np.unique(labels[iy[over], ix[over]])
    clearance = low[over] - m.heights[iy[over], ix[over]].astype(np.float64)
    return GuessedUnder(int(len(groups)), float(clearance.min()))


# --------------------------------------------------------------------------- density, cities


def density(obstacle_map: ObstacleMap) -> float:
    """Share of the volume between the ground and the ceiling that buildings occupy.

    This is the paper's obstacle density ("30 % of the volume with
    obstacles"): sum over cells of min(heights - ground, ceiling_agl), divided
    by nx * ny * ceiling_agl. For a map from `random_city` the ceiling is the
    generator's box height, so this is the share of its nx x ny x nz box.
    """
    m = obstacle_map
    standing = np.minimum(m.heights.astype(np.float64) - m.ground, m.ceiling_agl)
    return float(standing.sum() / (m.nx * m.ny * m.ceiling_agl))


def random_city(
    nx: int,
    ny: int,
    nz: int,
    density: float,
    *,
    resolution: float = 1.0,
    seed: int = 0,
    vertical_resolution: float | None = None,
    footprint_cells: tuple[int, int] | None = None,
    origin: tuple[float, float, float] | None = None,
) -> ObstacleMap:
    """A paper-style random city: rectangular blocks until a target density.

    Blocks of random position, footprint (each side uniform in
    `footprint_cells`) and height (a whole number of layers, uniform in
    1..nz) are added, overlapping blocks keeping the taller top, until the
    share of the nx x ny x nz box they fill reaches `density`; the last block
    is lowered so the total lands on the target (within one layer of one
    block's footprint). Positions may hang over the edges, so coverage is
    even up to the border. The map's ceiling is the box height, so
    `maps.density(map)` measures exactly this share.

    Parameters
    ----------
    nx, ny, nz : int
        Cells east, north, and layers of the box (>= 1).
    density : float
        Target share of the box volume, 0 <= density <= 0.95.
    resolution : float
        Metres per cell.
    seed : int
        Same seed, same arguments -> identical arrays.
    vertical_resolution : float, optional
        Metres per layer (default `resolution`).
    footprint_cells : (min, max), optional
        Block side range in cells; default from min(nx, ny)/40 to min(nx, ny)/10.
    origin : (lat, lon, alt_amsl), optional

    Returns
    -------
    ObstacleMap
        Ground zeros, ceiling_agl = nz * vertical_resolution.

    Raises
    ------
    MapError
        If a size or the density is out of range.

    Example
    -------
    >>> from ecoflight_companion import maps
    >>> city = maps.random_city(100, 100, 30, 0.5, seed=1)
    >>> abs(maps.density(city) - 0.5) < 0.02
    True
    """
    for key, value in (("nx", nx), ("ny", ny), ("nz", nz)):
        if int(value) != value or value < 1:
            raise MapError(f"random_city: {key} is {value!r}; expected a whole number >= 1.")
    if not 0.0 <= density <= 0.95:
        raise MapError(f"random_city: density is {density!r}; expected 0 to 0.95.")
    vres = resolution if vertical_resolution is None else vertical_resolution
    if nx * ny * nz > MAX_VOXELS:
        raise MapError(f"random_city: {nx} x {ny} x {nz} voxels is more than {MAX_VOXELS:.0e}.")
    side = min(nx, ny)
    lo, hi = footprint_cells or (max(1, side // 40), max(1, side // 10))
    if not 1 <= lo <= hi:
        raise MapError(f"random_city: footprint_cells is {(lo, hi)!r}; expected 1 <= min <= max.")

    rng = np.random.default_rng(seed)
    layers = np.zeros((ny, nx), dtype=np.int32)  # block tops in whole layers
    target = density * nx * ny * nz
    filled = 0
    while filled < target:
        # Draw in batches: one generator call per thousand blocks, not per block.
        batch = 1024
        wx = rng.integers(lo, hi + 1, batch)
        wy = rng.integers(lo, hi + 1, batch)
        x0 = rng.integers(-wx + 1, nx)
        y0 = rng.integers(-wy + 1, ny)
        top = rng.integers(1, nz + 1, batch)
        for k in range(batch):
            window = layers[max(y0[k], 0) : y0[k] + wy[k], max(x0[k], 0) : x0[k] + wx[k]]
            gain = int(np.maximum(top[k] - window, 0).sum())
            if filled + gain > target:
                # Lower this last block to the height that lands nearest the target.
                candidates = np.arange(top[k] + 1)
                gains = np.maximum(candidates[:, None] - window.reshape(1, -1), 0).sum(axis=1)
                best = int(np.argmin(np.abs(filled + gains - target)))
                np.maximum(window, best, out=window)
                filled = target  # done
                break
            np.maximum(window, top[k], out=window)
            filled += gain
    return ObstacleMap(
        heights=layers.astype(np.float32) * np.float32(vres),
        resolution=resolution,
        vertical_resolution=vres,
        ceiling_agl=nz * vres,
        origin=origin,
        source="random_city",
    )
