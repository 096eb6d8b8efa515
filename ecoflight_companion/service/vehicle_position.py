"""The vehicle's positions in the map's frame: pure.

Vehicles hold altitude relative to where they took off (the barometer), and
missions carry it so; `height_m` turns such a height into the map's z.
`start_from_vehicle` is where a plan from the vehicle leaves from (for a
vehicle on the ground: over home, in the lowest layer it may fly in, where
its take-off item takes it); `return_goal_m` is where a planned return home
ends (its LAND goes straight down from there).
"""

from __future__ import annotations

import numpy as np

from ecoflight_companion import maps
from ecoflight_companion.errors import PlanInputError
from ecoflight_companion.planning import replan
from ecoflight_companion.vehicle import link

_EDGE_M = 1e-6  # positions this close outside the map's edge count as on it


def height_m(obstacle_map: maps.ObstacleMap, home: tuple[float, float, float],
             alt_rel_m: float | np.ndarray) -> float | np.ndarray:
    """The map's z (metres above its datum) of a height `alt_rel_m` above `home`.

    Vehicles hold altitude relative to where they took off (the barometer),
    and missions carry it so: z = the ground at home + alt_rel. Never GPS
    altitude minus the map origin's altitude, which may be in another datum
    (OSM imports default it to 0 m). A home off the map takes the ground at
    the nearest edge.

    Example
    -------
    >>> city = maps.load("missions/city.npz")
    >>> home = maps.enu_to_geodetic(city, 4.5, 4.5, 0.0)  # on the ground, 181 m AMSL
    >>> round(home[2], 1), height_m(city, home, 10.0)  # the map's ground there is 0 m
    (181.0, 10.0)
    """
    return home_ground_m(obstacle_map, home) + alt_rel_m


def home_ground_m(obstacle_map: maps.ObstacleMap, home: tuple[float, float, float]) -> float:
    """The map's ground at `home` (at the nearest edge for a home off the map): what
    `height_m` adds heights above home to.

    Example
    -------
    >>> city = maps.load("missions/city.npz")
    >>> float(home_ground_m(city, maps.enu_to_geodetic(city, 4.5, 4.5, 0.0)))
    0.0
    """
    home_x, home_y, _ = maps.geodetic_to_enu(obstacle_map, *home)
    width_m, depth_m, _ = obstacle_map.extent_m
    return maps.ground_at(obstacle_map, min(max(home_x, 0.0), width_m - _EDGE_M),
                          min(max(home_y, 0.0), depth_m - _EDGE_M))


def start_from_vehicle(
    obstacle_map: maps.ObstacleMap, occ: maps.Occupancy, state: link.VehicleState,
) -> tuple[tuple[float, float, float], bool]:
    """Where to plan from for the vehicle in `state`, and whether it is on the ground
    (then: the lowest free layer above it, where it takes off to).

    The height is the one the vehicle flies by: the ground at home (in the
    map's datum) plus the vehicle's height above home, not GPS altitude minus
    the map origin's altitude, which may be in another datum (or 0).

    Raises PlanInputError if the vehicle is outside the map.
    """
    x, y, _ = maps.geodetic_to_enu(obstacle_map, *state.position)
    # pymap3d gives -1e-10 m for a vehicle standing exactly on the map's corner.
    x, y = (0.0 if -_EDGE_M < v < 0.0 else v for v in (x, y))
    width_m, depth_m, _ = obstacle_map.extent_m
    if not (0.0 <= x < width_m and 0.0 <= y < depth_m):
        raise PlanInputError(
            f"the vehicle is at x={x:.1f}, y={y:.1f} m, outside the map, which spans "
            f"x 0..{width_m:g} and y 0..{depth_m:g} m; give --start or move the vehicle."
        )
    z = height_m(obstacle_map, state.home, state.relative_alt_m)
    on_ground = state.on_ground
    if on_ground:
        # Take-off brings the vehicle straight up above home (the mission's NAV_TAKEOFF),
        # to the lowest layer it may fly in. Home, not the position: the two are separate
        # GPS readings (PX4 SIH's differ by decimetres), and the path must start over home.
        home_x, home_y, _ = maps.geodetic_to_enu(obstacle_map, *state.home)
        if 0.0 <= home_x < width_m and 0.0 <= home_y < depth_m:
            x, y = home_x, home_y
        z = _lowest_free_z(obstacle_map, occ, x, y)
    return (float(x), float(y), float(z)), on_ground


def _lowest_free_z(obstacle_map: maps.ObstacleMap, occ: maps.Occupancy, x: float,
                   y: float) -> float:
    """The centre height of the lowest voxel a drone may occupy over (x, y)."""
    ix, iy, _ = maps.enu_to_cell(obstacle_map, x, y, 0.0)
    return float(maps.cell_to_enu(obstacle_map, ix, iy, int(occ.min_free_iz[iy, ix]))[2])


def return_goal_m(obstacle_map: maps.ObstacleMap, home: tuple[float, float, float], *,
                  clearance_m: float = 2.0, margin_m: float = 1.0) -> tuple[float, float, float]:
    """Where a planned return ends: over `home`, in the lowest layer the clearance and
    margin allow (its LAND goes straight down from there).

    Parameters
    ----------
    obstacle_map : maps.ObstacleMap
        With an origin.
    home : (lat_deg, lon_deg, alt_amsl_m)
    clearance_m, margin_m : as the return is planned with.

    Raises
    ------
    PlanInputError
        Home is off the map, or no drone may be over it (a building or its margin).

    Example
    -------
    >>> city = maps.load("missions/city.npz")
    >>> x, y, z = return_goal_m(city, maps.enu_to_geodetic(city, 4.5, 4.5, 0.0))
    >>> round(x, 6), round(y, 6), z
    (4.5, 4.5, 2.5)
    """
    x, y, _ = maps.geodetic_to_enu(obstacle_map, *home)
    width_m, depth_m, _ = obstacle_map.extent_m
    if not (0.0 <= x < width_m and 0.0 <= y < depth_m):
        raise PlanInputError(f"home is at x={x:.1f}, y={y:.1f} m, outside the map, which spans "
                             f"x 0..{width_m:g} and y 0..{depth_m:g} m: no return to it can "
                             "be planned.")
    occ = replan.kept_occupancy(obstacle_map, clearance_m, margin_m)
    ix, iy, _ = maps.enu_to_cell(obstacle_map, x, y, 0.0)
    if occ.min_free_iz[iy, ix] > occ.max_free_iz[iy, ix]:
        raise PlanInputError(f"home (x={x:.1f}, y={y:.1f} m) lies in a building or within "
                             f"the {margin_m:g} m margin of one: no return to it can be "
                             "planned.")
    return float(x), float(y), _lowest_free_z(obstacle_map, occ, x, y)


__all__ = ["height_m", "home_ground_m", "start_from_vehicle", "return_goal_m"]
