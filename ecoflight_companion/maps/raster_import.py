"""Obstacle maps from elevation rasters: a GeoTIFF surface model, and a terrain model.

The input: a digital surface model (tops of buildings, trees, terrain) and
optionally a digital terrain model (bare ground), elevations in metres, in
any projected or geographic CRS. They are reprojected onto the local grid
with rasterio (DSM: the maximum of the source pixels in each cell, so
coarsening never lowers an obstacle; DTM: bilinear). Nodata, and the wedges
of the grid outside the raster's footprint, are filled: DSM cells with the
DTM's ground where a DTM is given, else with the nearest valid DSM cell;
DTM cells with the nearest valid DTM cell. The datum altitude is the lowest
ground (the DTM's minimum, or the DSM's without a DTM), so every height is
>= 0 above it; without a DTM the ground is flat at that datum.

The grid and its frame are `local_grid`'s.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from ecoflight_companion.errors import MapError
from ecoflight_companion.maps.local_grid import (
    check_resolutions,
    grid_shape,
    local_frame_proj,
    north_up_transform,
    require_geo,
)
from ecoflight_companion.maps.model import DEFAULT_CEILING_AGL_M, ObstacleMap


@dataclass(frozen=True)
class RasterReport:
    """What a GeoTIFF conversion did.

    Attributes
    ----------
    datum_amsl_m : float
        Elevation of the datum (the lowest ground), in the rasters' vertical units (metres).
    dsm_filled_from_dtm, dsm_filled_nearest, dtm_filled_nearest : int
        Cells that had no data (nodata, or outside a raster) and how they were filled.
    """

    datum_amsl_m: float
    dsm_filled_from_dtm: int
    dsm_filled_nearest: int
    dtm_filled_nearest: int

    def summary(self) -> str:
        """One line for a person."""
        return (
            f"datum {self.datum_amsl_m:.2f} m (lowest ground); nodata cells filled: "
            f"{self.dsm_filled_from_dtm} DSM from DTM, {self.dsm_filled_nearest} DSM nearest, "
            f"{self.dtm_filled_nearest} DTM nearest"
        )


def _open_raster(rasterio, path: str | os.PathLike, role: str):
    """Open a georeferenced raster, or MapError naming the file."""
    name = str(path)
    if not Path(path).is_file():
        raise MapError(f"{name}: no such {role} file.")
    try:
        dataset = rasterio.open(path)
    except rasterio.errors.RasterioIOError as error:
        raise MapError(f"{name}: not a readable GeoTIFF {role} ({error}).") from None
    if dataset.crs is None:
        dataset.close()
        raise MapError(
            f"{name}: the {role} has no CRS (coordinate reference system); expected a "
            "georeferenced GeoTIFF."
        )
    return dataset


def _reproject(rasterio, dataset, frame: str, transform, shape, resampling) -> np.ndarray:
    """Band 1 of `dataset` on the local grid, NaN where it has no data (south-up rows)."""
    grid = np.full(shape, np.nan, dtype=np.float32)
    nodata = dataset.nodata
    if nodata is None and np.dtype(dataset.dtypes[0]).kind == "f":
        nodata = np.nan  # a float raster without a declared nodata marks gaps with NaN
    rasterio.warp.reproject(
        source=rasterio.band(dataset, 1), destination=grid, src_nodata=nodata,
        dst_transform=transform, dst_crs=frame, dst_nodata=np.nan, resampling=resampling)
    return np.flipud(grid)


def _fill_nearest(grid: np.ndarray) -> int:
    """Replace NaN cells by the nearest valid cell, in place; return how many."""
    missing = np.isnan(grid)
    count = int(missing.sum())
    if count:
        index = ndimage.distance_transform_edt(missing, return_distances=False, return_indices=True)
        grid[missing] = grid[tuple(index)][missing]
    return count


def geotiff_to_map(
    dsm_path: str | os.PathLike,
    dtm_path: str | os.PathLike | None = None,
    *,
    resolution_m: float = 1.0,
    vertical_resolution_m: float | None = None,
    ceiling_agl_m: float = DEFAULT_CEILING_AGL_M,
) -> tuple[ObstacleMap, RasterReport]:
    """Resample a surface model (and a terrain model) onto a local obstacle map.

    Parameters
    ----------
    dsm_path : path
        Digital surface model GeoTIFF (band 1, metres), any CRS.
    dtm_path : path, optional
        Digital terrain model GeoTIFF giving `ground`; any CRS and extent.
    resolution_m : float
        Metres per cell of the output grid.
    vertical_resolution_m : float, optional
        Metres per voxel layer (default `resolution_m`).
    ceiling_agl_m : float
        Highest allowed flight above the ground.

    Returns
    -------
    (ObstacleMap, RasterReport)
        The grid covers the DSM's footprint; origin = (lat, lon) of the SW
        corner of its latitude/longitude bounds and the lowest ground as altitude.

    Raises
    ------
    MapError
        A file missing or not a raster, a raster without a CRS, a DSM with no
        valid cell, a DTM that does not overlap the DSM, a grid too large.
    InputError
        A bad parameter, or the geo extra is not installed.

    Example
    -------
    >>> city, report = geotiff_to_map("dsm.tif", "dtm.tif", resolution_m=2)  # doctest: +SKIP
    """
    rasterio, _, _ = require_geo("from-geotiff")
    vres = check_resolutions(resolution_m, vertical_resolution_m, ceiling_agl_m)
    name = str(dsm_path)
    with _open_raster(rasterio, dsm_path, "DSM") as dsm_src:
        west, south, _, _ = rasterio.warp.transform_bounds(
            dsm_src.crs, "EPSG:4326", *dsm_src.bounds, densify_pts=21)
        frame = local_frame_proj(south, west)
        _, _, right, top = rasterio.warp.transform_bounds(
            dsm_src.crs, frame, *dsm_src.bounds, densify_pts=21)
        ny, nx = grid_shape(name, right, top, resolution_m, vres, ceiling_agl_m)
        transform = north_up_transform(rasterio, ny, resolution_m)
        dsm = _reproject(rasterio, dsm_src, frame, transform, (ny, nx), rasterio.enums.Resampling.max)
    if np.isnan(dsm).all():
        raise MapError(f"{name}: the DSM has no valid (non-nodata) cells.")

    dtm = None
    dtm_filled = dsm_from_dtm = 0
    if dtm_path is not None:
        with _open_raster(rasterio, dtm_path, "DTM") as dtm_src:
            dtm = _reproject(rasterio, dtm_src, frame, transform, (ny, nx),
                             rasterio.enums.Resampling.bilinear)
        if np.isnan(dtm).all():
            raise MapError(f"{dtm_path}: the DTM has no valid cells over the area of the DSM {name}.")
        dtm_filled = _fill_nearest(dtm)
        gaps = np.isnan(dsm)
        dsm_from_dtm = int(gaps.sum())
        dsm[gaps] = dtm[gaps]
        np.maximum(dsm, dtm, out=dsm)  # a surface below the terrain is noise
    dsm_nearest = _fill_nearest(dsm)

    datum = float((dtm if dtm is not None else dsm).min())
    heights = dsm - np.float32(datum)
    ground = None if dtm is None else dtm - np.float32(datum)
    obstacle_map = ObstacleMap(
        heights=heights,
        resolution=resolution_m,
        ground=ground,
        vertical_resolution=vres,
        ceiling_agl=ceiling_agl_m,
        origin=(float(south), float(west), datum),
        source=name,
    )
    return obstacle_map, RasterReport(datum, dsm_from_dtm, dsm_nearest, dtm_filled)
