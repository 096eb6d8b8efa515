"""Waypoints -> MAVLink mission items (ecoflight_companion.vehicle.mission)."""

import math

import numpy as np
import pymap3d
import pytest
from pymavlink import mavutil

from ecoflight_companion import maps
from ecoflight_companion.errors import MissionError
from ecoflight_companion.maps import ObstacleMap
from ecoflight_companion.vehicle.mission import DEFAULT_MAX_ITEMS, Mission, build_mission
from ecoflight_companion.vehicle.mission_item import MissionItem, mission_item, to_dege7

mav = mavutil.mavlink
ORIGIN = (47.397742, 8.545594, 488.0)
RES_M = 5.0
HOME_ENU = (12.5, 12.5)          # cell (2, 2), ground 3 m above the datum
HOME_GROUND_M = 3.0
NORTH_GROUND_M = 8.0             # a terrace: rows 30.. (y >= 150 m) stand 8 m above the datum
WAYPOINTS = [(12.0, 13.0, 10.0), (100.0, 200.0, 40.0), (150.0, 250.0, 45.5)]
SPEED_MPS = 7.5


def city(origin=ORIGIN) -> ObstacleMap:
    """300 m x 300 m, terraced ground, one 30 m building at x, y 50..70 m."""
    ground = np.full((60, 60), HOME_GROUND_M, np.float32)
    ground[30:, :] = NORTH_GROUND_M
    heights = ground.copy()
    heights[10:14, 10:14] += 30.0
    return ObstacleMap(heights, RES_M, ground=ground, ceiling_agl=100.0, origin=origin)


@pytest.fixture(scope="module")
def the_map() -> ObstacleMap:
    return city()


@pytest.fixture(scope="module")
def home(the_map):
    lat, lon, alt = maps.enu_to_geodetic(the_map, *HOME_ENU, HOME_GROUND_M)
    # The vehicle's GPS altitude is off by 0.7 m: relative altitudes must not depend on it.
    return (lat, lon, alt + 0.7)


def latlon_e7(x, y, z):
    lat, lon, _ = pymap3d.enu2geodetic(x, y, z, *ORIGIN)
    return to_dege7(float(lat)), to_dege7(float(lon))


def shape(mission: Mission):
    return [(item.command, item.frame) for item in mission.items]


NAN = "nan"


def params(item: MissionItem):
    return tuple(NAN if math.isnan(p) else p for p in item.params)


# --------------------------------------------------------------------------- item sequences

T = mav.MAV_CMD_NAV_TAKEOFF
S = mav.MAV_CMD_DO_CHANGE_SPEED
W = mav.MAV_CMD_NAV_WAYPOINT
REL = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NOPOS = mav.MAV_FRAME_MISSION
ENDS = {
    "land": (mav.MAV_CMD_NAV_LAND, REL),
    "loiter": (mav.MAV_CMD_NAV_LOITER_UNLIM, REL),
    "rtl": (mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, NOPOS),
}


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize("end", ["land", "loiter", "rtl"])
def test_item_sequence_item_by_item(the_map, home, flavour, end):
    mission = build_mission(WAYPOINTS, the_map, home, SPEED_MPS, end=end, flavour=flavour,
                            acceptance_radius_m=3.0)
    expected = [(T, REL), (S, NOPOS), (W, REL), (W, REL), (W, REL), ENDS[end]]
    if flavour == "ardupilot":
        expected = [(W, mav.MAV_FRAME_GLOBAL)] + expected
    assert shape(mission) == expected
    assert mission.flavour == flavour
    assert [item.seq for item in mission.items] == list(range(len(expected)))
    assert [item.current for item in mission.items] == [1] + [0] * (len(expected) - 1)
    assert all(item.autocontinue == 1 and item.mission_type == 0 for item in mission.items)

    items = list(mission.items)
    home_lat, home_lon = to_dege7(home[0]), to_dege7(home[1])
    if flavour == "ardupilot":
        placeholder = items.pop(0)
        # ArduPilot's item 0: home, altitude AMSL as the vehicle reports it.
        assert (placeholder.x, placeholder.y) == (home_lat, home_lon)
        assert placeholder.z == pytest.approx(home[2], abs=1e-4)
        assert params(placeholder) == (0, 0, 0, 0)
    take_off, speed, *waypoints, last = items

    assert (take_off.x, take_off.y) == (home_lat, home_lon)          # straight up above home
    assert take_off.z == pytest.approx(WAYPOINTS[0][2] - HOME_GROUND_M)
    assert params(take_off) == (0, 0, 0, NAN)                          # yaw: keep heading

    assert params(speed) == (mav.SPEED_TYPE_GROUNDSPEED, SPEED_MPS, -1, 0)
    assert (speed.x, speed.y, speed.z) == (0, 0, 0)

    for item, (x, y, z) in zip(waypoints, WAYPOINTS, strict=True):
        assert (item.x, item.y) == latlon_e7(x, y, z)
        assert item.z == pytest.approx(z - HOME_GROUND_M, abs=1e-5)
        assert params(item) == (0, 3.0, 0, NAN)

    x, y, z = WAYPOINTS[-1]
    if end == "land":
        assert (last.x, last.y) == latlon_e7(x, y, z)
        assert last.z == pytest.approx(NORTH_GROUND_M - HOME_GROUND_M)  # the ground there
        assert params(last) == (0, 0, 0, NAN)
    elif end == "loiter":
        assert (last.x, last.y) == latlon_e7(x, y, z)
        assert last.z == pytest.approx(z - HOME_GROUND_M, abs=1e-5)
        # ArduPilot refuses NaN outside param4 of WAYPOINT/LAND/TAKEOFF: yaw 0 there.
        assert params(last) == (0, 0, 0, NAN if flavour == "px4" else 0)
    else:
        assert (last.x, last.y, last.z) == (0, 0, 0)
        assert params(last) == (0, 0, 0, 0)


def test_airborne_mission_has_no_take_off(the_map, home):
    mission = build_mission(WAYPOINTS[1:], the_map, home, SPEED_MPS, on_ground=False,
                            end="rtl", flavour="px4")
    assert shape(mission) == [(S, NOPOS), (W, REL), (W, REL), ENDS["rtl"]]


def test_airborne_mission_may_start_away_from_home(the_map, home):
    mission = build_mission([(200.0, 100.0, 50.0)], the_map, home, SPEED_MPS, on_ground=False,
                            flavour="ardupilot", end="loiter")
    assert shape(mission) == [(W, mav.MAV_FRAME_GLOBAL), (S, NOPOS), (W, REL), ENDS["loiter"]]


# --------------------------------------------------------------------------- coordinates


def test_100_m_east_200_m_north_is_where_pymap3d_puts_it(the_map, home):
    mission = build_mission([WAYPOINTS[0], (100.0, 200.0, 40.0)], the_map, home, SPEED_MPS)
    item = mission.items[3]
    lat, lon, _ = pymap3d.enu2geodetic(100.0, 200.0, 40.0, *ORIGIN)
    assert abs(item.x / 1e7 - lat) <= 1e-7
    assert abs(item.y / 1e7 - lon) <= 1e-7
    # 200 m north is about 1.8e-3 degrees: a sanity check on the direction, not on pymap3d.
    assert item.x / 1e7 - ORIGIN[0] == pytest.approx(200.0 / 111_200, rel=0.01)
    # Relative to the ground under home (3 m), not to the terrace below the waypoint (8 m)
    # nor to the GPS altitude of home.
    assert item.z == pytest.approx(40.0 - HOME_GROUND_M, abs=1e-5)


def test_summary_carries_the_plan(the_map, home):
    mission = build_mission(WAYPOINTS, the_map, home, SPEED_MPS, energy_j=12_345.0,
                            duration_s=67.0)
    summary = mission.summary
    length_m = float(np.linalg.norm(np.diff(np.array(WAYPOINTS), axis=0), axis=1).sum())
    assert summary.distance_m == pytest.approx(length_m, abs=0.01)
    assert (summary.energy_j, summary.duration_s) == (12_345.0, 67.0)
    assert summary.cruise_speed_mps == SPEED_MPS
    assert (summary.waypoint_count, summary.item_count) == (3, 6)


# --------------------------------------------------------------------------- items


def test_item_holds_what_the_wire_holds():
    a = MissionItem(seq=0, frame=6, command=16, current=1, autocontinue=1, param1=0.0,
                    param2=2.0, param3=0.0, param4=float("nan"), x=473977420, y=85455940, z=30.1)
    b = mission_item(16, frame=6, current=1, param1=0, param2=2, param3=0, param4=float("nan"),
                     x=473977420.0, y=85455940, z=30.1)
    assert a.z == float(np.float32(30.1)) != 30.1
    assert a == b and hash(a) == hash(b) and isinstance(b.x, int)
    assert a != mission_item(16, frame=6, current=1, param2=2.0, x=473977420, y=85455940, z=30.1)


def test_home_is_rounded_as_mavlink_carries_it(the_map, home):
    mission = build_mission(WAYPOINTS, the_map, home, SPEED_MPS)
    assert mission.home == (to_dege7(home[0]) / 1e7, to_dege7(home[1]) / 1e7,
                            float(np.float32(home[2])))


# --------------------------------------------------------------------------- refusals


def refused(match, *args, **kwargs):
    with pytest.raises(MissionError, match=match):
        build_mission(*args, **kwargs)


def test_refuses_waypoint_outside_the_map(the_map, home):
    refused(r"waypoint 1 \(x=300\.00, y=20\.00\) m is outside the map, which spans "
            r"x 0\.\.300 and y 0\.\.300 m\.",
            [WAYPOINTS[0], (300.0, 20.0, 30.0)], the_map, home, SPEED_MPS)
    refused(r"waypoint 1 \(x=-0\.50, y=20\.00\) m is outside the map",
            [WAYPOINTS[0], (-0.5, 20.0, 30.0)], the_map, home, SPEED_MPS)


def test_refuses_waypoint_above_the_ceiling(the_map, home):
    refused(r"waypoint 2 is at z=108\.50 m, above the ceiling of 108\.00 m "
            r"\(100 m above the ground there\)\.",
            [WAYPOINTS[0], (100.0, 100.0, 103.0), (100.0, 200.0, 108.5)], the_map, home, SPEED_MPS)


def test_refuses_waypoint_below_the_ground(the_map, home):
    refused(r"waypoint 1 is at z=5\.00 m, below the ground there \(8\.00 m\)\.",
            [WAYPOINTS[0], (100.0, 200.0, 5.0)], the_map, home, SPEED_MPS)


def test_refuses_nan_waypoint(the_map, home):
    refused(r"waypoint 1 is \(100\.0, nan, 30\.0\) m; coordinates must be finite numbers\.",
            [WAYPOINTS[0], (100.0, float("nan"), 30.0)], the_map, home, SPEED_MPS)


def test_refuses_waypoints_of_the_wrong_shape(the_map, home):
    refused(r"waypoints_m must be an \[N, 3\] array of metres with N >= 1, got shape \(2, 2\)\.",
            [(1.0, 2.0), (3.0, 4.0)], the_map, home, SPEED_MPS)
    refused(r"got shape \(0,\)", [], the_map, home, SPEED_MPS)


def test_refuses_home_outside_the_map(the_map):
    lat, lon, alt = pymap3d.enu2geodetic(-40.0, 120.0, 0.0, *ORIGIN)
    refused(rf"home \({lat:.7f}, {lon:.7f}\) lies at x=-40\.0, y=120\.0 m from the map's origin, "
            r"outside the map \(x 0\.\.300, y 0\.\.300 m\)\.",
            WAYPOINTS, the_map, (lat, lon, alt), SPEED_MPS)


def test_refuses_nonsense_home(the_map):
    refused(r"home \(91\.0, 8\.5, 488\.0\) must be finite, with \|lat\| <= 90",
            WAYPOINTS, the_map, (91.0, 8.5, 488.0), SPEED_MPS)
    refused(r"home 'north' must be three numbers", WAYPOINTS, the_map, "north", SPEED_MPS)


def test_refuses_a_map_without_origin(home):
    refused(r"the map has no 'origin' \(lat_deg, lon_deg, alt_amsl_m\), so a mission",
            WAYPOINTS, city(origin=None), home, SPEED_MPS)


def test_refuses_more_items_than_the_limit(the_map, home):
    # take-off, speed, N waypoints, land: N + 3 items
    path = [WAYPOINTS[0]] + [(20.0 + i * 0.5, 20.0, 30.0) for i in range(DEFAULT_MAX_ITEMS - 3)]
    refused(rf"the mission needs {DEFAULT_MAX_ITEMS + 1} items, more than the limit of "
            rf"{DEFAULT_MAX_ITEMS} \(max_items\)\.", path, the_map, home, SPEED_MPS)
    refused(r"the mission needs 7 items, more than the limit of 6 \(max_items\)\.",
            WAYPOINTS, the_map, home, SPEED_MPS, flavour="ardupilot", max_items=6)
    assert len(build_mission(WAYPOINTS, the_map, home, SPEED_MPS, max_items=6).items) == 6


def test_refuses_take_off_from_a_roof(the_map):
    lat, lon, alt = maps.enu_to_geodetic(the_map, 60.0, 60.0, 33.0)
    refused(r"home stands on an obstacle 30\.0 m tall \(map cell ix=12, iy=12\); take off from "
            r"open ground", [(60.0, 60.0, 40.0), (100.0, 100.0, 40.0)], the_map,
            (lat, lon, alt), SPEED_MPS)


def test_refuses_take_off_away_from_the_path_start(the_map, home):
    refused(r"the path starts 87\.5 m from home, but the take-off climbs straight up above "
            r"home; start the path above home \(within 5 m\)\.",
            [(100.0, 12.5, 30.0)], the_map, home, SPEED_MPS)


def test_refuses_take_off_to_the_ground(the_map, home):
    refused(r"the path's first waypoint is at z=3\.00 m, not above the ground under home "
            r"\(3\.00 m\)", [(12.5, 12.5, 3.0), (100.0, 100.0, 30.0)], the_map, home, SPEED_MPS)


def test_refuses_bad_choices_and_speeds(the_map, home):
    refused(r"end 'hover' is not one of land, loiter, rtl\.",
            WAYPOINTS, the_map, home, SPEED_MPS, end="hover")
    refused(r"flavour 'inav' is not one of px4, ardupilot\.",
            WAYPOINTS, the_map, home, SPEED_MPS, flavour="inav")
    refused(r"cruise speed 0\.0 m/s must be a positive number\.", WAYPOINTS, the_map, home, 0.0)
    refused(r"acceptance radius -1\.0 m must be a number >= 0\.",
            WAYPOINTS, the_map, home, SPEED_MPS, acceptance_radius_m=-1.0)
