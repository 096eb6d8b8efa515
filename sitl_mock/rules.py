"""How each autopilot flies a mission: speeds, rates and corners from its own parameters.

The vehicle asks these rules at every step, so a PARAM_SET changes the
flight at once. What the rules follow, and what the real SITLs showed
(ArduCopter 4.7.0-dev on its SITL frame, PX4 1.17 on SIH; simulated seconds):

cruise
    ArduCopter: DO_CHANGE_SPEED (else WPNAV_SPEED) capped by the lean limit
    ANGLE_MAX (10.3 m/s with the SITL frame; seen 10.1 when asked for 12).
    PX4: DO_CHANGE_SPEED (else MPC_XY_CRUISE) capped by MPC_XY_VEL_MAX and the
    lean limit MPC_TILTMAX_AIR (SIH's own 1 kg quad with 1 N/(m/s) drag tops
    out at 9.8 m/s and was seen at 9.6-10.0; the mock's Iris is capped at 12).
climb, descent
    ArduCopter: WPNAV_SPEED_UP / WPNAV_SPEED_DN (seen 2.5 / 1.5 m/s).
    PX4: MPC_Z_V_AUTO_UP / MPC_Z_V_AUTO_DN, at most MPC_Z_VEL_MAX_UP / _DN
    (seen 2.9 / 1.5-1.8 m/s).
take-off climb
    ArduCopter: WPNAV_SPEED_UP (seen 2.5). PX4: MPC_TKO_SPEED (seen 1.4-1.5).
landing
    ArduCopter: above LAND_ALT_LOW at LAND_SPEED_HIGH (0: WPNAV_SPEED_DN),
    below it at LAND_SPEED (seen 1.5 m/s, then 0.5 below 10 m).
    PX4: above MPC_LAND_ALT1 at the descent rate, slowing linearly to
    MPC_LAND_SPEED at MPC_LAND_ALT2 (seen 1.5, 1.0 at 6 m, 0.6-0.7 below 5 m).
acceleration
    ArduCopter: WPNAV_ACCEL horizontal, WPNAV_ACCEL_Z vertical.
    PX4: MPC_ACC_HOR horizontal, MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX vertical.
corner speed (a waypoint flown through; none when the path goes straight on)
    ArduCopter: an arc passing 1 m inside the waypoint at WPNAV_ACCEL,
    sqrt(a d / (1/cos(t/2) - 1)) for a turn t (seen 2.5-2.8 m/s at 90 deg,
    5.5 at 45 deg, no slow-down straight on).
    PX4: sqrt(MPC_ACC_HOR * acceptance * tan(alpha/2)), alpha the angle between
    the legs (PX4's computeMaxSpeedInWaypoint; seen 2.0 at 90 deg, 2.6 at 45).
    Both stop at a waypoint before a vertical leg, a hold, a LAND or the end.
acceptance
    ArduCopter: WPNAV_RADIUS, 3D (a waypoint's param2 is not even stored).
    PX4: the item's param2 or NAV_ACC_RAD, and NAV_MC_ALT_RAD vertically.
lift-off
    Both leave the ground seconds after arming (spool-up and take-off ramp):
    ArduCopter SITL 3.5 s, PX4 SIH about 4 s.
land detection
    ArduCopter: on the ground 1.75 s after touch-down, disarmed 0.25 s later.
    PX4: landed and disarmed together 3 s after touch-down.
armed, not flying
    ArduCopter disarms after DISARM_DELAY, PX4 after COM_DISARM_PRFLT.
RTL
    ArduCopter climbs to RTL_ALT, PX4 to RTL_RETURN_ALT; both return and land.

The jerk limits (WPNAV_JERK, MPC_JERK_AUTO) are not modelled: speed changes
at constant acceleration, so the mock accelerates a little sooner than the
real ones (PX4 SIH averaged ~1.5 m/s^2 from rest to 9 m/s).
"""

import math

from sitl_mock.params import ParamStore
from sitl_mock.power import Airframe

_AP_CORNER_INSET_M = 1.0  # fitted to ArduCopter SITL's corner speeds (2.5 m/s at 90 deg)


class FlightRules:
    """The limits one autopilot flies within, read from its parameters (SI units out)."""

    flavour = ""
    takeoff_accept_m = 0.3
    land_detect_s = 2.0
    disarm_after_land_s = 0.0
    spool_up_s = 3.5  # from arming to lift-off: motors spinning up, take-off ramp

    def __init__(self, params: ParamStore, airframe: Airframe) -> None:
        self.params = params
        self.airframe = airframe

    # cruise
    def default_cruise_mps(self) -> float:
        raise NotImplementedError

    def speed_cap_mps(self) -> float:
        raise NotImplementedError

    def cruise_mps(self, requested_mps: float | None) -> float:
        """The horizontal speed flown for a mission speed `requested_mps` (None: default)."""
        want = self.default_cruise_mps() if requested_mps is None else requested_mps
        return max(0.1, min(want, self.speed_cap_mps()))

    # vertical
    def climb_mps(self) -> float:
        raise NotImplementedError

    def descent_mps(self) -> float:
        raise NotImplementedError

    def takeoff_climb_mps(self) -> float:
        raise NotImplementedError

    def land_descent_mps(self, alt_m: float) -> float:
        raise NotImplementedError

    # acceleration
    def accel_h_mps2(self) -> float:
        raise NotImplementedError

    def accel_up_mps2(self) -> float:
        raise NotImplementedError

    def accel_down_mps2(self) -> float:
        raise NotImplementedError

    # waypoints
    def acceptance_m(self, item_radius_m: float) -> float:
        raise NotImplementedError

    def alt_acceptance_m(self) -> float | None:
        """Vertical acceptance, or None where the acceptance radius is 3D (ArduPilot)."""
        return None

    def corner_speed_mps(self, turn_rad: float, acceptance_m: float) -> float:
        raise NotImplementedError

    def rtl_alt_m(self) -> float:
        raise NotImplementedError

    def preflight_disarm_s(self) -> float:
        raise NotImplementedError


class ArduCopterRules(FlightRules):
    flavour = "ardupilot"
    takeoff_accept_m = 0.1
    land_detect_s = 1.75
    disarm_after_land_s = 0.25
    spool_up_s = 3.5  # seen on ArduCopter SITL: armed at t=0, off the ground at 3.5 s

    def _cm(self, name: str) -> float:
        return self.params[name] / 100.0

    def default_cruise_mps(self) -> float:
        return self._cm("WPNAV_SPEED")

    def speed_cap_mps(self) -> float:
        # AC_WPNav takes any DO_CHANGE_SPEED above its minimum: physics caps it, at the lean limit.
        return self.airframe.lean_limit_mps(self.params["ANGLE_MAX"] / 100.0)

    def climb_mps(self) -> float:
        return max(self._cm("WPNAV_SPEED_UP"), 0.1)

    def descent_mps(self) -> float:
        return max(self._cm("WPNAV_SPEED_DN"), 0.1)

    def takeoff_climb_mps(self) -> float:
        return self.climb_mps()

    def land_descent_mps(self, alt_m: float) -> float:
        if alt_m > self._cm("LAND_ALT_LOW"):
            high = self._cm("LAND_SPEED_HIGH")
            return high if high > 0 else self.descent_mps()
        return max(self._cm("LAND_SPEED"), 0.1)

    def accel_h_mps2(self) -> float:
        return max(self._cm("WPNAV_ACCEL"), 0.1)

    def accel_up_mps2(self) -> float:
        return max(self._cm("WPNAV_ACCEL_Z"), 0.1)

    accel_down_mps2 = accel_up_mps2

    def acceptance_m(self, item_radius_m: float) -> float:
        return max(self._cm("WPNAV_RADIUS"), 0.05)

    def corner_speed_mps(self, turn_rad: float, acceptance_m: float) -> float:
        if turn_rad < 1e-3:
            return math.inf
        bend = 1.0 / math.cos(min(turn_rad, math.pi * 0.999) / 2.0) - 1.0
        return math.sqrt(self.accel_h_mps2() * _AP_CORNER_INSET_M / bend)

    def rtl_alt_m(self) -> float:
        return self._cm("RTL_ALT")

    def preflight_disarm_s(self) -> float:
        return self.params["DISARM_DELAY"] or math.inf


class PX4Rules(FlightRules):
    flavour = "px4"
    land_detect_s = 3.0
    spool_up_s = 4.0  # seen on PX4 SIH: armed at t=0, off the ground at about 4 s

    def default_cruise_mps(self) -> float:
        return self.params["MPC_XY_CRUISE"]

    def speed_cap_mps(self) -> float:
        return min(self.params["MPC_XY_VEL_MAX"],
                   self.airframe.lean_limit_mps(self.params["MPC_TILTMAX_AIR"]))

    def climb_mps(self) -> float:
        return max(min(self.params["MPC_Z_V_AUTO_UP"], self.params["MPC_Z_VEL_MAX_UP"]), 0.1)

    def descent_mps(self) -> float:
        return max(min(self.params["MPC_Z_V_AUTO_DN"], self.params["MPC_Z_VEL_MAX_DN"]), 0.1)

    def takeoff_climb_mps(self) -> float:
        return max(min(self.params["MPC_TKO_SPEED"], self.climb_mps()), 0.1)

    def land_descent_mps(self, alt_m: float) -> float:
        fast, slow = self.descent_mps(), max(self.params["MPC_LAND_SPEED"], 0.1)
        high, low = self.params["MPC_LAND_ALT1"], self.params["MPC_LAND_ALT2"]
        if alt_m >= high:
            return fast
        if alt_m <= low or high <= low:
            return min(slow, fast)
        return slow + (fast - slow) * (alt_m - low) / (high - low)

    def accel_h_mps2(self) -> float:
        return max(self.params["MPC_ACC_HOR"], 0.1)

    def accel_up_mps2(self) -> float:
        return max(self.params["MPC_ACC_UP_MAX"], 0.1)

    def accel_down_mps2(self) -> float:
        return max(self.params["MPC_ACC_DOWN_MAX"], 0.1)

    def acceptance_m(self, item_radius_m: float) -> float:
        return item_radius_m if item_radius_m > 0 else max(self.params["NAV_ACC_RAD"], 0.05)

    def alt_acceptance_m(self) -> float | None:
        return max(self.params["NAV_MC_ALT_RAD"], 0.05)

    @property
    def takeoff_accept_m(self) -> float:  # type: ignore[override]
        return self.alt_acceptance_m()

    def corner_speed_mps(self, turn_rad: float, acceptance_m: float) -> float:
        alpha = math.pi - min(max(turn_rad, 0.0), math.pi)  # the angle between the two legs
        if alpha >= math.pi - 1e-3:
            return math.inf
        return math.sqrt(self.accel_h_mps2() * acceptance_m * math.tan(alpha / 2.0))

    def rtl_alt_m(self) -> float:
        return self.params["RTL_RETURN_ALT"]

    def preflight_disarm_s(self) -> float:
        value = self.params["COM_DISARM_PRFLT"]
        return value if value > 0 else math.inf


def rules_for(flavour: str, params: ParamStore, airframe: Airframe) -> FlightRules:
    """The flight rules of `flavour` ("px4" or "ardupilot")."""
    return (PX4Rules if flavour == "px4" else ArduCopterRules)(params, airframe)


__all__ = ["FlightRules", "ArduCopterRules", "PX4Rules", "rules_for"]
