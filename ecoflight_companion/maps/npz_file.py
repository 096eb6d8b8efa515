"""The .npz map file: `load` (sizes checked from the array headers first) and `save`.

The format is DESIGN.md's "The map file": required keys `heights` and
`resolution`, optional `ground`, `vertical_resolution`, `ceiling_agl`,
`origin` and `guessed`. A file is untrusted input: pickled objects are never
loaded, and a header announcing an absurd grid is refused before the grid is
read.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ecoflight_companion.errors import MapError
from ecoflight_companion.maps.model import (
    DEFAULT_CEILING_AGL_M,
    MAX_CELLS,
    MAX_VOXELS,
    SCALAR_RANGES,
    ObstacleMap,
    check_scalar,
    positive_scalar,
)

#: A scalar key's array may hold this many numbers before it is refused unread.
_SMALL_ARRAY = 16

_FLOAT_KEYS = ("resolution", "vertical_resolution", "ceiling_agl")
_ARRAY_KEYS = ("heights", "ground")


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
    vres = positive_scalar(npz[vres_key], vres_key, name)
    ceiling = (
        positive_scalar(npz["ceiling_agl"], "ceiling_agl", name)
        if "ceiling_agl" in headers
        else DEFAULT_CEILING_AGL_M
    )
    for key, number in ((vres_key, vres), ("ceiling_agl", ceiling)):
        if number > SCALAR_RANGES[key][1]:
            check_scalar(number, key, name)  # a 1e308 m ceiling is refused as such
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
    >>> from ecoflight_companion import maps
    >>> save(maps.random_city(20, 20, 10, 0.3), "/tmp/c.npz")  # doctest: +SKIP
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
