"""Waypoints (local ENU metres) -> the MAVLink mission an autopilot flies.

A `Mission` is its items (`ecoflight_companion.vehicle.mission_item`), the
autopilot flavour they are laid out for, home and a summary.

`build_mission` lays out, in order:

======================  ===================================================
ArduPilot only          item 0: home (NAV_WAYPOINT at home, MAV_FRAME_GLOBAL,
                        altitude AMSL); ArduPilot keeps its home there and
                        overwrites it on upload, PX4 has no such item
``on_ground``           NAV_TAKEOFF straight up above home to the altitude
                        of the path's first waypoint
always                  DO_CHANGE_SPEED to the cruise speed
one per waypoint        NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
``end``                 NAV_LAND at the last waypoint, NAV_LOITER_UNLIM at
                        the last waypoint, or NAV_RETURN_TO_LAUNCH
======================  ===================================================

Altitudes are relative to home (the barometric zero a multicopter takes off
from): rel_alt = z - ground elevation under home, both in the map datum.

The files (.plan, .waypoints) are in `ecoflight_companion.vehicle.mission_files`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pymap3d

from ecoflight_companion import maps
from ecoflight_companion.errors import MissionError
from ecoflight_companion.maps import ObstacleMap
from ecoflight_companion.vehicle.mission_item import (
    RELATIVE_FRAMES,
    MissionItem,
    first_flown_seq,
    float32,
    mav,
    mission_item,
    to_dege7,
)

FLAVOURS = ("px4", "ardupilot")
ENDINGS = ("land", "loiter", "rtl")

#: Longest mission built unless told otherwise: well inside the smallest
#: ArduPilot boards' mission storage (about 700 items) and PX4's dataman.
DEFAULT_MAX_ITEMS = 500

#: A home cell whose obstacle top stands higher than this above the ground means
#: the vehicle sits on a roof (or inside a building): its barometric zero is then
#: not the map's ground, and every relative altitude would be wrong by that much.
HOME_OBSTACLE_TOLERANCE_M = 0.5


def check_choice(name: str, value: object, choices: Sequence[str]) -> None:
    """MissionError unless `value` is one of `choices`."""
    if value not in choices:
        raise MissionError(f"{name} {value!r} is not one of {', '.join(choices)}.")


@dataclass(frozen=True)
class MissionSummary:
    """What a mission plans: energy, distance, time, speed, counts.

    energy_j and duration_s come from the planner (None when not given, and
    after reading a file); distance_m is the length of the polyline through
    the NAV_WAYPOINT items; cruise_speed_mps is the first DO_CHANGE_SPEED's
    speed (None if there is none).
    """

    energy_j: float | None
    distance_m: float
    duration_s: float | None
    cruise_speed_mps: float | None
    waypoint_count: int
    item_count: int


@dataclass(frozen=True)
class Mission:
    """A mission: its items, the autopilot flavour they are laid out for, home, summary.

    home is (lat_deg, lon_deg, alt_amsl_m), rounded as MAVLink carries it
    (1e-7 degrees, float32 metres). For "ardupilot", items[0] is home.
    """

    items: tuple[MissionItem, ...]
    flavour: str
    home: tuple[float, float, float]
    summary: MissionSummary

    def __post_init__(self) -> None:
        check_choice("flavour", self.flavour, FLAVOURS)
        lat, lon, alt = self.home
        object.__setattr__(self, "items", tuple(self.items))
        object.__setattr__(
            self, "home", (to_dege7(lat) / 1e7, to_dege7(lon) / 1e7, float32(alt))
        )

    @property
    def first_flown_seq(self) -> int:
        """The first item the vehicle flies: 1 for ArduPilot (item 0 is home), else 0.

        A mission replacing another in flight is started here
        (MISSION_SET_CURRENT): ArduPilot otherwise goes on at its old index.
        """
        return first_flown_seq(self.flavour)


def home_item(home: tuple[float, float, float]) -> MissionItem:
    """ArduPilot's item 0: NAV_WAYPOINT at home, MAV_FRAME_GLOBAL, z = home altitude AMSL.

    This is what ArduPilot itself stores there (AP_Mission::write_home_to_storage)
    and what Mission Planner writes on line 0 of a .waypoints file.
    """
    lat, lon, alt = home
    return mission_item(mav.MAV_CMD_NAV_WAYPOINT, frame=mav.MAV_FRAME_GLOBAL, current=1,
                        x=to_dege7(lat), y=to_dege7(lon), z=alt)


def resequence(items: Sequence[MissionItem]) -> tuple[MissionItem, ...]:
    """The items numbered 0..n-1, item 0 marked current (as MAVSDK's importers do)."""
    return tuple(replace(item, seq=seq, current=1 if seq == 0 else 0)
                 for seq, item in enumerate(items))


def summarize(
    items: Sequence[MissionItem],
    home: tuple[float, float, float],
    *,
    energy_j: float | None = None,
    duration_s: float | None = None,
) -> MissionSummary:
    """The summary of a mission's items: distance through its waypoints, speed, counts.

    Parameters
    ----------
    items : sequence of MissionItem
    home : (lat_deg, lon_deg, alt_amsl_m)
        Reference for the waypoints' relative altitudes and the local frame
        the distance is measured in (pymap3d, WGS84).
    energy_j, duration_s : float, optional
        The planner's figures, carried as given.

    Returns
    -------
    MissionSummary
    """
    # Relative frames only: ArduPilot's home item (AMSL) is not a waypoint of the path.
    waypoints = [
        item for item in items
        if item.command == mav.MAV_CMD_NAV_WAYPOINT and item.frame in RELATIVE_FRAMES
    ]
    speeds = [item.param2 for item in items if item.command == mav.MAV_CMD_DO_CHANGE_SPEED]
    distance_m = 0.0
    if len(waypoints) > 1:
        lat = np.array([w.x for w in waypoints]) / 1e7
        lon = np.array([w.y for w in waypoints]) / 1e7
        alt = np.array([w.z for w in waypoints]) + home[2]
        east, north, up = pymap3d.geodetic2enu(lat, lon, alt, *home)
        steps = np.diff(np.column_stack([east, north, up]), axis=0)
        distance_m = float(np.linalg.norm(steps, axis=1).sum())
    return MissionSummary(
        energy_j=None if energy_j is None else float(energy_j),
        distance_m=distance_m,
        duration_s=None if duration_s is None else float(duration_s),
        cruise_speed_mps=speeds[0] if speeds else None,
        waypoint_count=len(waypoints),
        item_count=len(items),
    )


def _check_home(
    obstacle_map: ObstacleMap, home: Sequence[float]
) -> tuple[tuple[float, float, float], float, float, float]:
    """Home as three floats, its ENU (x, y) and the ground under it; MissionError if unusable."""
    if obstacle_map.origin is None:
        raise MissionError(
            "the map has no 'origin' (lat_deg, lon_deg, alt_amsl_m), so a mission "
            "(latitudes and longitudes) cannot be built on it."
        )
    try:
        lat, lon, alt = (float(v) for v in home)
    except (TypeError, ValueError):
        raise MissionError(
            f"home {home!r} must be three numbers (lat_deg, lon_deg, alt_amsl_m)."
        ) from None
    if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90 or abs(lon) > 180:
        raise MissionError(
            f"home ({lat}, {lon}, {alt}) must be finite, with |lat| <= 90 and |lon| <= 180 degrees."
        )
    x, y, _ = maps.geodetic_to_enu(obstacle_map, lat, lon, alt)
    width, depth, _ = obstacle_map.extent_m
    if not (0.0 <= x < width and 0.0 <= y < depth):
        raise MissionError(
            f"home ({lat:.7f}, {lon:.7f}) lies at x={x:.1f}, y={y:.1f} m from the map's origin, "
            f"outside the map (x 0..{width:g}, y 0..{depth:g} m)."
        )
    return (lat, lon, alt), x, y, maps.ground_at(obstacle_map, x, y)


def _check_waypoints(obstacle_map: ObstacleMap, waypoints_m) -> np.ndarray:
    """The waypoints as float64 [N, 3], or MissionError naming the first bad one."""
    try:
        points = np.asarray(waypoints_m, dtype=np.float64)
    except (TypeError, ValueError):
        raise MissionError("waypoints_m must be an [N, 3] array of numbers (metres).") from None
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise MissionError(
            f"waypoints_m must be an [N, 3] array of metres with N >= 1, got shape {points.shape}."
        )
    width, depth, _ = obstacle_map.extent_m
    for index, (x, y, z) in enumerate(points):
        if not np.isfinite((x, y, z)).all():
            raise MissionError(
                f"waypoint {index} is ({x}, {y}, {z}) m; coordinates must be finite numbers."
            )
        if not (0.0 <= x < width and 0.0 <= y < depth):
            raise MissionError(
                f"waypoint {index} (x={x:.2f}, y={y:.2f}) m is outside the map, which spans "
                f"x 0..{width:g} and y 0..{depth:g} m."
            )
        ground = maps.ground_at(obstacle_map, x, y)
        ceiling = ground + obstacle_map.ceiling_agl
        if z > ceiling:
            raise MissionError(
                f"waypoint {index} is at z={z:.2f} m, above the ceiling of {ceiling:.2f} m "
                f"({obstacle_map.ceiling_agl:g} m above the ground there)."
            )
        if z < ground:
            raise MissionError(
                f"waypoint {index} is at z={z:.2f} m, below the ground there ({ground:.2f} m)."
            )
    return points


def _check_take_off(
    obstacle_map: ObstacleMap, first_m: np.ndarray, home_x: float, home_y: float, ground_m: float
) -> float:
    """The take-off altitude (m above home) to the path's first waypoint, or MissionError."""
    ix, iy, _ = maps.enu_to_cell(obstacle_map, home_x, home_y, 0.0)
    standing_m = float(obstacle_map.heights[iy, ix]) - ground_m
    if standing_m > HOME_OBSTACLE_TOLERANCE_M:
        raise MissionError(
            f"home stands on an obstacle {standing_m:.1f} m tall (map cell ix={ix}, iy={iy}); "
            "take off from open ground, where the barometer's zero is the map's ground."
        )
    offset_m = math.hypot(first_m[0] - home_x, first_m[1] - home_y)
    if offset_m > obstacle_map.resolution:
        raise MissionError(
            f"the path starts {offset_m:.1f} m from home, but the take-off climbs straight up "
            f"above home; start the path above home (within {obstacle_map.resolution:g} m)."
        )
    take_off_m = float(first_m[2]) - ground_m
    if take_off_m <= 0.0:
        raise MissionError(
            f"the path's first waypoint is at z={first_m[2]:.2f} m, not above the ground "
            f"under home ({ground_m:.2f} m), so there is no altitude to take off to."
        )
    return take_off_m


def build_mission(
    waypoints_m,
    obstacle_map: ObstacleMap,
    home: Sequence[float],
    cruise_speed_mps: float,
    *,
    on_ground: bool = True,
    end: str = "land",
    flavour: str = "px4",
    acceptance_radius_m: float = 2.0,
    energy_j: float | None = None,
    duration_s: float | None = None,
    max_items: int = DEFAULT_MAX_ITEMS,
) -> Mission:
    """The MAVLink mission that flies `waypoints_m` from `home` on a PX4 or ArduPilot vehicle.

    Parameters
    ----------
    waypoints_m : array_like [N, 3]
        The path in the map's local ENU metres (x east, y north, z above the
        datum), first to last.
    obstacle_map : ObstacleMap
        The map the path was planned on; it needs an origin.
    home : (lat_deg, lon_deg, alt_amsl_m)
        The home position as the vehicle reports it (HOME_POSITION).
    cruise_speed_mps : float
        Horizontal speed between the waypoints (DO_CHANGE_SPEED).
    on_ground : bool
        Start with a take-off (the vehicle is landed at home).
    end : "land", "loiter" or "rtl"
        Land at the last waypoint, hold there (NAV_LOITER_UNLIM), or return home.
    flavour : "px4" or "ardupilot"
        ArduPilot missions start with the home item at index 0.
    acceptance_radius_m : float
        NAV_WAYPOINT param2: how close counts as reached (PX4 and ArduPlane
        read it; ArduCopter uses WPNAV_RADIUS instead).
    energy_j, duration_s : float, optional
        The planner's figures, kept in the summary.
    max_items : int
        Refuse a mission longer than this.

    Returns
    -------
    Mission

    Raises
    ------
    MissionError
        A waypoint outside the map, above the ceiling, below the ground or not
        finite; home outside the map (or a map without origin); a take-off
        that is not straight up from open ground; more items than `max_items`;
        an unknown `end` or `flavour`; a speed that is not positive.

    Notes
    -----
    How the autopilots read the parameters (MAVLink common.xml defines them):

    - DO_CHANGE_SPEED: param1 speed type, param2 speed m/s, param3 throttle %
      (-1 = no change), param4 0. We send type 1 (SPEED_TYPE_GROUNDSPEED).
      ArduPilot stores param1..3 (AP_Mission.cpp, mavlink_int_to_mission_cmd)
      and ArduCopter applies types 0 and 1 alike as the horizontal waypoint
      speed, 2 and 3 as climb and descent speed, only when param2 > 0, and
      ignores the throttle (ArduCopter/mode_auto.cpp, ModeAuto::do_change_speed).
      PX4 takes param2 as the cruise speed without telling ground from air
      speed, and falls back to the throttle only when no speed is given
      (navigator/mission_block.cpp, NAV_CMD_DO_CHANGE_SPEED).
    - NAV_TAKEOFF: param1 minimum pitch (fixed wing only, 0 here), param4 yaw
      (NaN = keep the current heading), x/y/z position and altitude.
      ArduCopter climbs straight up from where it is to z and ignores
      latitude and longitude; PX4 multicopters climb vertically too, to at
      least MIS_TAKEOFF_ALT (docs.px4.io, Takeoff mode). We give home's
      latitude and longitude so both read the same point.
    - NaN: ArduPilot accepts NaN only in param4 of NAV_WAYPOINT, NAV_LAND and
      NAV_TAKEOFF and rejects the item otherwise (AP_Mission::sanity_check_params),
      so NAV_LOITER_UNLIM's yaw is NaN for PX4 (hold heading) and 0 for ArduPilot.
    - NAV_LAND: lat/lon of the last waypoint, z = the ground there relative
      to home (0 on flat ground, as QGroundControl writes it).
    - Home (ArduPilot item 0): NAV_WAYPOINT, MAV_FRAME_GLOBAL, z AMSL; MAVSDK's
      QGroundControl import inserts the same item from plannedHomePosition
      for ArduPilot (MAVSDK mission_import.cpp).

    Example
    -------
    >>> m = ObstacleMap(np.zeros((50, 50), np.float32), 2.0, origin=(47.0, 8.0, 400.0))
    >>> home = maps.enu_to_geodetic(m, 1.0, 1.0, 0.0)
    >>> mission = build_mission([(1, 1, 10), (60, 80, 20)], m, home, 6.0)
    >>> [item.command for item in mission.items]
    [22, 178, 16, 16, 21]
    >>> mission.items[0].z, round(mission.summary.distance_m, 2)
    (10.0, 99.11)
    """
    check_choice("flavour", flavour, FLAVOURS)
    check_choice("end", end, ENDINGS)
    if not (math.isfinite(cruise_speed_mps) and cruise_speed_mps > 0):
        raise MissionError(f"cruise speed {cruise_speed_mps} m/s must be a positive number.")
    if not (math.isfinite(acceptance_radius_m) and acceptance_radius_m >= 0):
        raise MissionError(
            f"acceptance radius {acceptance_radius_m} m must be a number >= 0."
        )
    home, home_x, home_y, home_ground_m = _check_home(obstacle_map, home)
    points = _check_waypoints(obstacle_map, waypoints_m)
    lat, lon, _ = maps.enu_to_geodetic(obstacle_map, points[:, 0], points[:, 1], points[:, 2])
    lat_e7 = [to_dege7(v) for v in np.atleast_1d(lat)]
    lon_e7 = [to_dege7(v) for v in np.atleast_1d(lon)]
    rel_alt_m = points[:, 2] - home_ground_m
    relative = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    no_position = mav.MAV_FRAME_MISSION
    nan = float("nan")

    items = [home_item(home)] if flavour == "ardupilot" else []
    if on_ground:
        take_off_m = _check_take_off(obstacle_map, points[0], home_x, home_y, home_ground_m)
        items.append(mission_item(mav.MAV_CMD_NAV_TAKEOFF, frame=relative, param4=nan,
                                  x=to_dege7(home[0]), y=to_dege7(home[1]), z=take_off_m))
    items.append(mission_item(mav.MAV_CMD_DO_CHANGE_SPEED, frame=no_position,
                              param1=mav.SPEED_TYPE_GROUNDSPEED, param2=cruise_speed_mps,
                              param3=-1.0))
    items.extend(
        mission_item(mav.MAV_CMD_NAV_WAYPOINT, frame=relative, param2=acceptance_radius_m,
                     param4=nan, x=x, y=y, z=z)
        for x, y, z in zip(lat_e7, lon_e7, rel_alt_m, strict=True)
    )
    if end == "land":
        last = points[-1]
        land_m = maps.ground_at(obstacle_map, last[0], last[1]) - home_ground_m
        items.append(mission_item(mav.MAV_CMD_NAV_LAND, frame=relative, param4=nan,
                                  x=lat_e7[-1], y=lon_e7[-1], z=land_m))
    elif end == "loiter":
        items.append(mission_item(mav.MAV_CMD_NAV_LOITER_UNLIM, frame=relative,
                                  param4=nan if flavour == "px4" else 0.0,
                                  x=lat_e7[-1], y=lon_e7[-1], z=rel_alt_m[-1]))
    else:
        items.append(mission_item(mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=no_position))
    if len(items) > max_items:
        raise MissionError(
            f"the mission needs {len(items)} items, more than the limit of {max_items} (max_items)."
        )
    items = resequence(items)
    return Mission(
        items, flavour, home, summarize(items, home, energy_j=energy_j, duration_s=duration_s)
    )
