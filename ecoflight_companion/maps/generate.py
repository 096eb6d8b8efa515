"""Random cities of the paper, and the obstacle density they are made to.

`random_city` draws rectangular blocks until a target share of the volume is
filled; `density` measures that share on any map.
"""

from __future__ import annotations

import numpy as np

from ecoflight_companion.errors import MapError
from ecoflight_companion.maps.model import MAX_VOXELS, ObstacleMap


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
