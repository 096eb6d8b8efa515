"""What the autopilot will really fly: its speed, climb, descent and landing limits.

A mission asks for a cruise speed (DO_CHANGE_SPEED); the autopilot flies it
only within its own limits, and climbs, descends and lands at rates set by
its parameters, not by the mission. Planning with a faster speed than the
vehicle flies under-predicts the flight's duration and energy, so the
planner takes the profile's limits tightened by the vehicle's.

Where each limit comes from:

========================  =================================  ==============================
limit                     ArduCopter                         PX4 (multicopter)
========================  =================================  ==============================
cruise speed              ANGLE_MAX (lean limit, see below)  MPC_XY_VEL_MAX, MPC_TILTMAX_AIR
climb rate                WPNAV_SPEED_UP                     MPC_Z_V_AUTO_UP (MPC_Z_VEL_MAX_UP)
descent rate              WPNAV_SPEED_DN                     MPC_Z_V_AUTO_DN (MPC_Z_VEL_MAX_DN)
take-off                  WPNAV_SPEED_UP                     MPC_TKO_SPEED below
                                                             MPC_LAND_ALT1 (MPC_TKO_RAMP_T)
acceleration              WPNAV_ACCEL                        MPC_ACC_HOR
jerk                      WPNAV_JERK                         MPC_JERK_AUTO
waypoint radius           WPNAV_RADIUS                       NAV_ACC_RAD
corner acceleration       WPNAV_ACCEL                        MPC_XY_TRAJ_P x MPC_ACC_HOR
landing                   LAND_SPEED below LAND_ALT_LOW,     MPC_LAND_SPEED below
                          LAND_SPEED_HIGH (0: WPNAV_SPEED_DN) MPC_LAND_ALT2, slowing
                          above it                           to it from MPC_LAND_ALT1
========================  =================================  ==============================

ArduCopter takes a DO_CHANGE_SPEED above WPNAV_SPEED as it is (AC_WPNav
clamps only from below), so its cruise is capped by physics: in level
flight at lean angle theta the rotors' thrust T holds the weight W
(T cos theta = W) and its horizontal part the drag (T sin theta =
1/2 rho Cd A v^2), so the fastest level flight is
v = sqrt(2 W tan(theta_max) / (rho Cd A)). With ArduPilot SITL's default
quad (its frame model's drag area, 0.26 m^2) and ANGLE_MAX = 30 deg that is
10.3 m/s, the 10.0-10.3 m/s it was seen to cruise at when asked for 12 (the
shipped profiles/arducopter-sitl.toml, fitted to SITL's battery power, has a
smaller power-equivalent drag area and stops at the 10 m/s of its log). PX4 flies the mission speed up to MPC_XY_VEL_MAX, and
tilts at most MPC_TILTMAX_AIR: PX4 SIH's quad (1 kg, linear drag SIH_KDV
1 N/(m/s)) at 45 deg cruises at 9.8 m/s, which profiles/px4-sih.toml plans with.

This module is pure: parameter values in (as the autopilot reports them,
in its own units), limits out.

Example
-------
>>> from ecoflight_companion.energy import load_profile, shipped_profile_path
>>> iris = load_profile(shipped_profile_path("iris"))
>>> limits = vehicle_limits("ardupilot", {"ANGLE_MAX": 1000.0, "WPNAV_SPEED_UP": 250.0}, iris)
>>> round(limits.max_speed_mps, 1), limits.speed_limited_by
(9.0, 'ANGLE_MAX 10 deg (lean limit)')
>>> limits.max_climb_mps, limits.climb_limited_by
(2.5, 'WPNAV_SPEED_UP')
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

from ecoflight_companion.energy import DroneProfile

#: The parameters each flavour is asked for (names as the autopilot spells them).
ARDUPILOT_PARAMS = ("ANGLE_MAX", "WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN",
                    "WPNAV_ACCEL", "WPNAV_JERK", "WPNAV_RADIUS", "LAND_SPEED",
                    "LAND_SPEED_HIGH", "LAND_ALT_LOW")
PX4_PARAMS = ("MPC_XY_VEL_MAX", "MPC_XY_CRUISE", "MPC_TILTMAX_AIR", "MPC_Z_V_AUTO_UP",
              "MPC_Z_V_AUTO_DN", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_LAND_SPEED",
              "MPC_LAND_ALT1", "MPC_LAND_ALT2", "MPC_ACC_HOR", "MPC_JERK_AUTO", "NAV_ACC_RAD",
              "MPC_TKO_SPEED", "MPC_TKO_RAMP_T", "MPC_XY_TRAJ_P")
PARAMS = {"ardupilot": ARDUPILOT_PARAMS, "px4": PX4_PARAMS}
PROFILE = "profile"  # the name of the source when the vehicle did not say
#: PX4 from touchdown to disarmed, s: the land detector's three stages
#: (LNDMC_TRIG_TIME 1 s when every condition holds) and COM_DISARM_LAND 2 s
#: would be 3 s; PX4 SIH took 9-10.5 s from reaching the ground to disarmed (its
#: height estimate settles for seconds after the touchdown before the detector
#: agrees, and the last metres come in slower than MPC_LAND_SPEED). Measured, not derived.
PX4_TOUCHDOWN_S = 9.0


@dataclass(frozen=True)
class VehicleLimits:
    """The limits the vehicle flies a mission within, each with where it came from.

    Speeds in m/s, acceleration in m/s^2, lengths in m. A ``*_limited_by`` is
    the parameter that set the figure, or "profile" where the profile's own
    limit was the tighter one (or the vehicle did not report). The landing
    figures are None where the vehicle did not report them.
    """

    max_speed_mps: float
    speed_limited_by: str
    max_climb_mps: float
    climb_limited_by: str
    max_descent_mps: float
    descent_limited_by: str
    accel_mps2: float | None = None
    jerk_mps3: float | None = None
    acceptance_radius_m: float | None = None
    land_speed_mps: float | None = None
    land_alt_low_m: float | None = None
    land_speed_high_mps: float | None = None
    #: Where the landing starts slowing from the high to the low speed (PX4
    #: MPC_LAND_ALT1); None: at land_alt_low_m, in one step (ArduCopter).
    land_alt_slow_m: float | None = None
    #: Whose trajectory rules `flight_model` applies: "ardupilot" (S-curves,
    #: symmetric), "px4" (PX4's braking distance and corner rule) or "profile".
    autopilot: str = PROFILE
    #: PX4's take-off: MPC_TKO_SPEED below MPC_LAND_ALT1 above the ground, reached
    #: over MPC_TKO_RAMP_T; None: the take-off climbs at max_climb_mps (ArduCopter).
    takeoff_speed_mps: float | None = None
    takeoff_slow_height_m: float | None = None
    takeoff_ramp_s: float | None = None
    #: PX4 MPC_XY_TRAJ_P: the share of the acceleration limit used sideways in corners.
    corner_accel_scale: float | None = None
    #: On the ground: from the arm command to lift-off, and from touchdown to
    #: disarmed (None: flight_model's LIFTOFF_S, TOUCHDOWN_S).
    liftoff_s: float | None = None
    touchdown_s: float | None = None

    def as_dict(self) -> dict:
        """JSON-ready, for summaries."""
        return dataclasses.asdict(self)


def lean_limited_speed_mps(profile: DroneProfile, tilt_max_deg: float) -> float:
    """The fastest level flight in still air at a lean angle of at most `tilt_max_deg`.

    v = sqrt(2 W tan(theta) / (rho Cd A)), from thrust balancing weight and
    drag (module docstring); m/s.
    """
    drag_area_m2 = profile.drag_coefficient * profile.frontal_area_m2
    tilt_rad = math.radians(min(max(tilt_max_deg, 0.0), 89.0))
    return math.sqrt(2.0 * profile.weight_n * math.tan(tilt_rad)
                     / (profile.air_density_kg_m3 * drag_area_m2))


def _tightest(profile_value: float, candidates: list[tuple[float, str]]) -> tuple[float, str]:
    """The smallest of the profile's figure and the vehicle's (positive, finite) ones."""
    best = (profile_value, PROFILE)
    for value, name in candidates:
        if math.isfinite(value) and 0.0 < value <= best[0]:  # a tie: the vehicle says so
            best = (value, name)
    return best


def _given(params: Mapping[str, float], name: str, scale: float = 1.0) -> float | None:
    value = params.get(name)
    if value is None or not math.isfinite(value) or value <= 0.0:
        return None
    return float(value) * scale


def profile_limits(profile: DroneProfile) -> VehicleLimits:
    """The profile's own limits (no vehicle, or one that reports none)."""
    return VehicleLimits(profile.max_speed_mps, PROFILE, profile.max_climb_mps, PROFILE,
                         profile.max_descent_mps, PROFILE)


def ardupilot_limits(params: Mapping[str, float], profile: DroneProfile) -> VehicleLimits:
    """ArduCopter's limits from its parameters (cm, cm/s, cm/s^2, centi-degrees)."""
    speeds: list[tuple[float, str]] = []
    angle_cdeg = _given(params, "ANGLE_MAX")
    if angle_cdeg is not None:
        speeds.append((lean_limited_speed_mps(profile, angle_cdeg / 100.0),
                       f"ANGLE_MAX {angle_cdeg / 100.0:g} deg (lean limit)"))
    speed = _tightest(profile.max_speed_mps, speeds)
    up = _tightest(profile.max_climb_mps, [(v, "WPNAV_SPEED_UP") for v in
                                           [_given(params, "WPNAV_SPEED_UP", 0.01)] if v])
    down = _tightest(profile.max_descent_mps, [(v, "WPNAV_SPEED_DN") for v in
                                               [_given(params, "WPNAV_SPEED_DN", 0.01)] if v])
    return VehicleLimits(
        *speed, *up, *down,
        accel_mps2=_given(params, "WPNAV_ACCEL", 0.01),
        jerk_mps3=_given(params, "WPNAV_JERK"),  # m/s^3 already
        acceptance_radius_m=_given(params, "WPNAV_RADIUS", 0.01),
        land_speed_mps=_given(params, "LAND_SPEED", 0.01),
        land_alt_low_m=_given(params, "LAND_ALT_LOW", 0.01),
        # 0 means "descend at WPNAV_SPEED_DN" above LAND_ALT_LOW (ArduCopter/land_detector)
        land_speed_high_mps=_given(params, "LAND_SPEED_HIGH", 0.01)
        or _given(params, "WPNAV_SPEED_DN", 0.01),
        autopilot="ardupilot",
    )


def px4_limits(params: Mapping[str, float], profile: DroneProfile) -> VehicleLimits:
    """PX4's multicopter limits from its parameters (SI units, degrees)."""
    speeds = [(v, "MPC_XY_VEL_MAX") for v in [_given(params, "MPC_XY_VEL_MAX")] if v]
    tilt_deg = _given(params, "MPC_TILTMAX_AIR")
    if tilt_deg is not None:
        speeds.append((lean_limited_speed_mps(profile, tilt_deg),
                       f"MPC_TILTMAX_AIR {tilt_deg:g} deg (lean limit)"))
    # Missions climb and descend at the AUTO rates where the firmware has them (v1.14+).
    climb = [(v, name) for name in ("MPC_Z_V_AUTO_UP", "MPC_Z_VEL_MAX_UP")
             for v in [_given(params, name)] if v][:1]
    descent = [(v, name) for name in ("MPC_Z_V_AUTO_DN", "MPC_Z_VEL_MAX_DN")
               for v in [_given(params, name)] if v][:1]
    return VehicleLimits(
        *_tightest(profile.max_speed_mps, speeds),
        *_tightest(profile.max_climb_mps, climb),
        *_tightest(profile.max_descent_mps, descent),
        accel_mps2=_given(params, "MPC_ACC_HOR"),
        jerk_mps3=_given(params, "MPC_JERK_AUTO"),
        acceptance_radius_m=_given(params, "NAV_ACC_RAD"),
        land_speed_mps=_given(params, "MPC_LAND_SPEED"),
        # PX4 slows from its descent speed at MPC_LAND_ALT1 to MPC_LAND_SPEED at
        # MPC_LAND_ALT2, and lands at that below.
        land_alt_low_m=_given(params, "MPC_LAND_ALT2"),
        land_alt_slow_m=_given(params, "MPC_LAND_ALT1"),
        land_speed_high_mps=_tightest(profile.max_descent_mps, descent)[0],
        autopilot="px4",
        # FlightTaskAuto: the take-off climbs at MPC_TKO_SPEED while below MPC_LAND_ALT1
        # (ramped up over MPC_TKO_RAMP_T), at MPC_Z_V_AUTO_UP above it.
        takeoff_speed_mps=_given(params, "MPC_TKO_SPEED"),
        takeoff_slow_height_m=_given(params, "MPC_LAND_ALT1"),
        takeoff_ramp_s=_given(params, "MPC_TKO_RAMP_T"),
        corner_accel_scale=_given(params, "MPC_XY_TRAJ_P"),
        touchdown_s=PX4_TOUCHDOWN_S,
    )


def vehicle_limits(flavour: str, params: Mapping[str, float],
                   profile: DroneProfile) -> VehicleLimits:
    """The limits of a `flavour` ("px4" or "ardupilot") vehicle reporting `params`.

    Parameters
    ----------
    flavour : "px4" or "ardupilot"
    params : mapping of parameter name to value
        As the autopilot reports them (its units); missing names fall back
        to the profile.
    profile : DroneProfile
        Its own limits bound the result, and its drag gives the lean limit.

    Returns
    -------
    VehicleLimits
        Never faster than the profile allows.
    """
    if not params:
        return profile_limits(profile)
    return (ardupilot_limits if flavour == "ardupilot" else px4_limits)(params, profile)


def limited_profile(profile: DroneProfile, limits: VehicleLimits) -> DroneProfile:
    """`profile` with its speed, climb and descent limits tightened to `limits`.

    The cruise speed range keeps its lower end; a vehicle limit below it
    lowers that too, so the profile stays valid.
    """
    max_speed = min(profile.max_speed_mps, limits.max_speed_mps)
    return dataclasses.replace(
        profile, max_speed_mps=max_speed,
        min_speed_mps=min(profile.min_speed_mps, 0.5 * max_speed),
        max_climb_mps=min(profile.max_climb_mps, limits.max_climb_mps),
        max_descent_mps=min(profile.max_descent_mps, limits.max_descent_mps),
    )


__all__ = ["VehicleLimits", "vehicle_limits", "ardupilot_limits", "px4_limits",
           "profile_limits", "limited_profile", "lean_limited_speed_mps", "PARAMS",
           "ARDUPILOT_PARAMS", "PX4_PARAMS", "PX4_TOUCHDOWN_S"]
