"""The flight model (what the autopilot does with a mission) and the vehicle's limits.

Figures are worked by hand here (kinematics of a trapezoid with a jerk
delay, the arc through a corner, a two-stage landing), not taken from the
module: a check that shares the code it checks proves nothing. How close the
model comes to real autopilots is measured by benchmarks/sitl_flights.py.
"""

import dataclasses
import math

import pytest

from ecoflight_companion.energy import G_MPS2, energy_model, load_profile
from ecoflight_companion.energy.flight_model import TOUCHDOWN_S, corner_speed_mps, mission_flight
from ecoflight_companion.energy.vehicle_limits import (
    VehicleLimits,
    ardupilot_limits,
    limited_profile,
    px4_limits,
    vehicle_limits,
)

SITL = load_profile("arducopter-sitl")
MODEL = energy_model("rotorcraft", SITL)
COPTER_PARAMS = {"ANGLE_MAX": 3000.0, "WPNAV_SPEED": 1000.0, "WPNAV_SPEED_UP": 250.0,
                 "WPNAV_SPEED_DN": 150.0, "WPNAV_ACCEL": 250.0, "WPNAV_JERK": 1.0,
                 "WPNAV_RADIUS": 200.0, "LAND_SPEED": 50.0, "LAND_SPEED_HIGH": 0.0,
                 "LAND_ALT_LOW": 1000.0}
LIMITS = ardupilot_limits(COPTER_PARAMS, SITL)


def test_ardupilot_limits_come_from_its_parameters_in_its_units():
    # Lean limit by hand: T sin(30) = drag, T cos(30) = weight (SITL's frame drag area).
    draggy = dataclasses.replace(SITL, frontal_area_m2=0.26, max_speed_mps=12.0)
    lean = math.sqrt(2 * draggy.mass_kg * G_MPS2 * math.tan(math.radians(30))
                     / (draggy.air_density_kg_m3 * draggy.drag_coefficient * 0.26))
    leaning = ardupilot_limits(COPTER_PARAMS, draggy)
    assert leaning.max_speed_mps == pytest.approx(lean) and 10.0 < lean < 10.6
    assert leaning.speed_limited_by == "ANGLE_MAX 30 deg (lean limit)"
    assert LIMITS.autopilot == "ardupilot"
    assert (LIMITS.max_climb_mps, LIMITS.max_descent_mps) == (2.5, 1.5)
    assert (LIMITS.accel_mps2, LIMITS.jerk_mps3, LIMITS.acceptance_radius_m) == (2.5, 1.0, 2.0)
    # LAND_SPEED_HIGH 0 means "at WPNAV_SPEED_DN" above LAND_ALT_LOW.
    assert (LIMITS.land_speed_mps, LIMITS.land_alt_low_m, LIMITS.land_speed_high_mps) == (
        0.5, 10.0, 1.5)


def test_a_tighter_profile_wins_and_a_silent_vehicle_leaves_the_profile():
    slow = limited_profile(SITL, VehicleLimits(6.0, "test", 1.0, "test", 0.8, "test"))
    limits = ardupilot_limits({"ANGLE_MAX": 4500.0, "WPNAV_SPEED_UP": 500.0}, slow)
    assert (limits.max_speed_mps, limits.speed_limited_by) == (6.0, "profile")
    assert (limits.max_climb_mps, limits.climb_limited_by) == (1.0, "profile")
    silent = vehicle_limits("ardupilot", {}, SITL)
    assert (silent.max_speed_mps, silent.speed_limited_by) == (SITL.max_speed_mps, "profile")


def test_px4_missions_climb_at_the_auto_rates_where_the_firmware_has_them():
    iris = load_profile("iris")
    limits = px4_limits({"MPC_XY_VEL_MAX": 8.0, "MPC_Z_V_AUTO_UP": 2.0, "MPC_Z_VEL_MAX_UP": 3.0,
                         "MPC_Z_V_AUTO_DN": 0.9, "MPC_LAND_SPEED": 0.7}, iris)
    assert (limits.max_speed_mps, limits.speed_limited_by) == (8.0, "MPC_XY_VEL_MAX")
    assert (limits.max_climb_mps, limits.climb_limited_by) == (2.0, "MPC_Z_V_AUTO_UP")
    assert (limits.max_descent_mps, limits.descent_limited_by) == (0.9, "MPC_Z_V_AUTO_DN")
    older = px4_limits({"MPC_Z_VEL_MAX_UP": 2.5}, iris)
    assert (limits.land_speed_mps, older.climb_limited_by) == (0.7, "MPC_Z_VEL_MAX_UP")


def _legs_s(flight):
    return sum(p.duration_s for p in flight.phases if p.name == "leg")


def test_a_level_leg_is_a_jerk_limited_trapezoid():
    flight = mission_flight([(0, 0, 20), (200, 0, 20)], 10.0, LIMITS, MODEL)
    # 0 -> 10 m/s at 2.5 m/s^2 with jerk 1 m/s^3: 10 / 2.5 + 2.5 / 1 = 6.5 s over
    # 32.5 m (mean 5 m/s), the same to stop; 135 m at 10 m/s between.
    assert flight.duration_s == pytest.approx(6.5 + 13.5 + 6.5)
    assert flight.energy_j == pytest.approx(sum(p.energy_j for p in flight.phases))
    assert flight.energy_j == pytest.approx(
        2 * 6.5 * MODEL.power_w(5.0, 0.0) + 13.5 * MODEL.power_w(10.0, 0.0))


def test_the_speed_asked_above_the_vehicles_limit_is_flown_at_the_limit():
    asked = mission_flight([(0, 0, 20), (2000, 0, 20)], 12.0, LIMITS, MODEL)
    capped = mission_flight([(0, 0, 20), (2000, 0, 20)], LIMITS.max_speed_mps, LIMITS, MODEL)
    assert asked.duration_s == pytest.approx(capped.duration_s)


def test_straight_on_waypoints_cost_nothing_and_corners_slow_the_vehicle():
    line = mission_flight([(0, 0, 20), (200, 0, 20)], 10.0, LIMITS, MODEL)
    through = mission_flight([(0, 0, 20), (100, 0, 20), (200, 0, 20)], 10.0, LIMITS, MODEL)
    assert through.duration_s == pytest.approx(line.duration_s)
    # A right angle with a 2 m radius: the arc of radius 2 / tan(45 deg) = 2 m at
    # 2.5 m/s^2 sideways, sqrt(5) m/s.
    assert corner_speed_mps(math.pi / 2, 2.5, 2.0) == pytest.approx(math.sqrt(5.0))
    assert corner_speed_mps(0.0, 2.5, 2.0) == math.inf
    assert corner_speed_mps(math.pi, 2.5, 2.0) == 0.0
    turned = mission_flight([(0, 0, 20), (100, 0, 20), (100, 100, 20)], 10.0, LIMITS, MODEL)
    # Two legs of 100 m, each from/to sqrt(5) m/s at the corner: slower than the line.
    assert turned.duration_s > line.duration_s + 2.0


def test_a_steep_leg_is_flown_at_the_climb_limit():
    flight = mission_flight([(0, 0, 0), (10, 0, 10)], 10.0, LIMITS, MODEL)
    # 10 m up at no more than 2.5 m/s: at least 4 s at the top speed along the leg.
    assert _legs_s(flight) > 10 / 2.5
    down = mission_flight([(0, 0, 10), (10, 0, 0)], 10.0, LIMITS, MODEL)
    assert _legs_s(down) > max(10 / 1.5, _legs_s(flight))  # descent is slower still


def test_take_off_and_landing_follow_the_vehicles_rates():
    flight = mission_flight([(0, 0, 30)], 10.0, LIMITS, MODEL, takeoff_from_z_m=0.0,
                            land_to_z_m=0.0)
    phases = {p.name: 0.0 for p in flight.phases}
    for p in flight.phases:
        phases[p.name] += p.duration_s
    # Up 30 m at 2.5 m/s: 12 s plus the jerk-limited ends (2 sqrt(2.5 / 1) = 3.16 s each
    # way, at half speed on average).
    assert phases["take-off"] == pytest.approx(30 / 2.5 + 2 * math.sqrt(2.5) / 2 * 2, rel=0.05)
    # Down 20 m at WPNAV_SPEED_DN, the last LAND_ALT_LOW = 10 m at LAND_SPEED 0.5 m/s.
    assert phases["landing"] == pytest.approx(10 / 0.5)
    assert 20 / 1.5 < phases["descent"] < 20 / 1.5 + 3.0
    assert phases["touchdown"] == TOUCHDOWN_S
    assert not [p for p in flight.phases if p.name == "leg"]


def test_a_bad_speed_is_refused():
    with pytest.raises(ValueError, match="cruise speed"):
        mission_flight([(0, 0, 20), (10, 0, 20)], 0.0, LIMITS, MODEL)


def test_px4_slows_its_landing_between_its_two_landing_heights():
    iris = load_profile("px4-sih")
    limits = px4_limits({"MPC_Z_V_AUTO_DN": 1.5, "MPC_LAND_SPEED": 0.7, "MPC_LAND_ALT1": 10.0,
                         "MPC_LAND_ALT2": 5.0}, iris)
    flight = mission_flight([(0, 0, 30)], 5.0, limits, energy_model("rotorcraft", iris),
                            land_to_z_m=0.0)
    landing = [p.duration_s for p in flight.phases if p.name == "landing"]
    # From 10 m to 5 m the speed falls linearly in height from 1.5 to 0.7 m/s:
    # t = ln(1.5 / 0.7) / ((1.5 - 0.7) / 5 m); then 5 m at 0.7 m/s.
    assert landing == pytest.approx([math.log(1.5 / 0.7) / (0.8 / 5.0), 5.0 / 0.7])


PX4_PARAMS = {"MPC_XY_VEL_MAX": 12.0, "MPC_ACC_HOR": 3.0, "MPC_JERK_AUTO": 4.0,
              "NAV_ACC_RAD": 2.0, "MPC_XY_TRAJ_P": 0.5, "MPC_TKO_SPEED": 1.5,
              "MPC_TKO_RAMP_T": 3.0, "MPC_LAND_ALT1": 10.0, "MPC_Z_V_AUTO_UP": 3.0}


def test_px4_brakes_on_its_own_curve_and_stops_within_the_acceptance_radius():
    sih = load_profile("px4-sih")
    limits = px4_limits(PX4_PARAMS, sih)
    flight = mission_flight([(0, 0, 20), (200, 0, 20)], 8.0, limits,
                            energy_model("rotorcraft", sih))
    # Up: 8 / 3 + 3 / 4 s at 4 m/s mean. Down on v^2 + b v = 2 a x (b = 4 a^2 / j = 9)
    # to the speed 2 m before the point, v_r^2 + 9 v_r = 12, then 2 m at v_r / 2.
    up_s, up_m = 8 / 3 + 3 / 4, 4 * (8 / 3 + 3 / 4)
    v_r = (-9 + math.sqrt(81 + 48)) / 2
    down_m = (64 - v_r**2 + 9 * (8 - v_r)) / 6
    down_s = (2 * (8 - v_r) + 9 * math.log(8 / v_r)) / 6
    cruise_s = (200 - up_m - down_m - 2) / 8
    assert _legs_s(flight) == pytest.approx(up_s + cruise_s + down_s + 4 / v_r)
    # ArduCopter's symmetric S-curve with the same limits stops sooner.
    scurve = dataclasses.replace(limits, autopilot="ardupilot")
    assert _legs_s(mission_flight([(0, 0, 20), (200, 0, 20)], 8.0, scurve, MODEL)) < (
        _legs_s(flight) - 3.0)


def test_px4_corners_use_a_share_of_its_acceleration_and_take_off_slowly():
    sih = load_profile("px4-sih")
    limits = px4_limits(PX4_PARAMS, sih)
    model = energy_model("rotorcraft", sih)
    # A right angle: sqrt(MPC_XY_TRAJ_P * MPC_ACC_HOR * NAV_ACC_RAD * tan(45 deg)).
    assert limits.corner_accel_scale == 0.5
    assert corner_speed_mps(math.pi / 2, 0.5 * 3.0, 2.0) == pytest.approx(math.sqrt(3.0))
    corner = [(0, 0, 20), (100, 0, 20), (100, 100, 20)]
    full = dataclasses.replace(limits, corner_accel_scale=1.0)
    assert mission_flight(corner, 8.0, limits, model).duration_s > mission_flight(
        corner, 8.0, full, model).duration_s
    # Take-off to 20 m: 10 m at MPC_TKO_SPEED 1.5 m/s (reached over 3 s), then at 3 m/s.
    flight = mission_flight([(0, 0, 20)], 5.0, limits, model, takeoff_from_z_m=0.0)
    takeoff_s = sum(p.duration_s for p in flight.phases if p.name == "take-off")
    assert 10 / 1.5 + 10 / 3.0 < takeoff_s < 10 / 1.5 + 10 / 3.0 + 3.0 + 2.0


def test_ardupilot_missions_with_a_short_leg_are_priced_and_ranked_as_sitl_flew_them():
    # Flown on ArduCopter SITL (its default parameters, COPTER_PARAMS; 10 m/s asked, take-off
    # from and landing to the ground at z 0): the same trip as 3 waypoints, and as 5 with an
    # 8.3 m leg between gentle corners, which SITL crossed at 2.2-2.4 m/s (AC_WPNav plans
    # every leg as an S-curve ending at rest). Battery energy counted, and duration.
    flown = {
        ((4.5, 4.5, 2.5), (67.5, 10.5, 22.5), (230.5, 212.5, 30.5)): (30_500.0, 88.5),
        ((4.5, 4.5, 2.5), (61.5, 8.5, 17.5), (68.5, 12.5, 19.5), (128.5, 79.5, 27.5),
         (230.5, 212.5, 30.5)): (31_900.0, 93.5),
    }
    predicted = {}
    for waypoints, (energy_j, duration_s) in flown.items():
        flight = mission_flight(waypoints, 10.0, LIMITS, MODEL, takeoff_from_z_m=0.0,
                                land_to_z_m=0.0)
        assert flight.energy_j == pytest.approx(energy_j, rel=0.03)
        assert flight.duration_s == pytest.approx(duration_s, rel=0.03)
        predicted[len(waypoints)] = flight.energy_j
    assert predicted[5] > predicted[3]  # as SITL: the short leg costs more than it saves
