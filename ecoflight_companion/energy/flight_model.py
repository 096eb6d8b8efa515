"""What the autopilot does with a mission: its speed over time, and the energy of that.

The planner costs lattice edges at a constant cruise speed. A real
multicopter flying the mission does something else, and its duration and
energy follow from that (measured on ArduCopter SITL and PX4 SIH,
docs/results/sitl_flights.md):

- take-off straight up at its climb rate;
- each leg at the cruise speed asked, or slower where the leg's climb or
  descent would exceed the vertical limits (the speed along the leg is
  scaled so that both hold);
- ArduPilot: no leg faster than a move from rest to rest over its length would
  peak (AC_WPNav plans every leg as an S-curve ending at rest, the next one
  blended in only around the corner), so short legs are flown slowly;
- speeding up and slowing down at its acceleration limit, jerk-limited
  (S-curves: reaching the acceleration takes a / jerk seconds);
- slowing for corners: through a turn of angle theta with acceptance radius
  r the vehicle follows an arc tangent to both legs at r from the corner
  (radius r / tan(theta / 2)) at no more than its acceleration sideways,
  so v_corner = sqrt(a r / tan(theta / 2)); a straight-on waypoint costs no
  speed, a reversal stops it;
- PX4 (limits.autopilot "px4", its FlightTaskAuto and TrajectoryConstraints
  rules): take-off at MPC_TKO_SPEED (ramped up over MPC_TKO_RAMP_T) below
  MPC_LAND_ALT1, then MPC_Z_V_AUTO_UP; braking on PX4's curve
  v^2 + (4 a^2 / j) v = 2 a d + v_f^2 (MPC_ACC_HOR, MPC_JERK_AUTO), so it slows
  early and gently; corners at sqrt(MPC_XY_TRAJ_P a r tan(alpha / 2)) from the
  horizontal angle alpha between the legs, no faster than it could stop at
  the next point, taken at the curve's speed where it enters the acceptance
  radius (it switches legs there); a stop ends within that radius;
- before all of it, the motors' spool-up after arming (LIFTOFF_S);
- stopping at the last waypoint, then the landing: down at the high landing
  speed to the low-landing height, then at the landing speed (ArduCopter
  LAND_SPEED_HIGH / LAND_ALT_LOW / LAND_SPEED; PX4 MPC_Z_V_AUTO_DN, slowing
  linearly in height from MPC_LAND_ALT1 to MPC_LAND_SPEED at MPC_LAND_ALT2),
  then the touchdown detection and disarm (TOUCHDOWN_S; PX4 SIH takes longer,
  vehicle_limits.PX4_TOUCHDOWN_S).

Energy is the profile's electrical power (the rotorcraft model's
`power_w(air speed, climb rate)`) times time, phase by phase; the air speed
is the ground velocity less the wind at the leg's height. On the ground
(spool-up, touchdown to disarm) the rotors idle and no energy is counted, as
ArduPilot SITL's battery counts none there.

Where it stops being true: the jerk-limited S-curves of ArduPilot's
SCurve/PX4's trajectory generator are approximated by trapezoids with a jerk
delay, not solved; corners are taken at constant speed on the arc (a real
controller blends the legs over a longer stretch); wind only changes the air
speed the power sees, not the ground speeds the controller holds (in a
strong head wind near the lean limit a real vehicle flies slower than asked);
a leg too short to reach the corner speeds is flown as a triangle with the
ends unchanged; the landing detector's delay is a constant; PX4's legs keep
their full length though it turns inside the acceptance radius. Loiter and RTL
ends stop at the last waypoint (RTL's own route home is the autopilot's,
added by the caller as a path).

This module is pure: points, limits and a model in, figures out.

Example
-------
>>> from ecoflight_companion.energy import energy_model, load_profile
>>> from ecoflight_companion.energy.vehicle_limits import ardupilot_limits
>>> sitl = load_profile("arducopter-sitl")
>>> limits = ardupilot_limits({"ANGLE_MAX": 3000, "WPNAV_SPEED_UP": 250, "WPNAV_SPEED_DN": 150,
...                            "WPNAV_ACCEL": 250, "WPNAV_RADIUS": 200, "LAND_SPEED": 50,
...                            "LAND_ALT_LOW": 1000}, sitl)
>>> flight = mission_flight([(0, 0, 20), (200, 0, 20)], 10.0, limits,
...                         energy_model("rotorcraft", sitl), takeoff_from_z_m=0.0,
...                         land_to_z_m=0.0)
>>> round(flight.duration_s)   # spool-up, take-off 11 s, 200 m in 27 s, down 9 + 23 s
73
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ecoflight_companion.energy import RotorcraftModel, Wind, as_wind
from ecoflight_companion.energy.vehicle_limits import VehicleLimits

#: Used where the vehicle did not report them (m/s^2, m/s^3, m, s).
DEFAULT_ACCEL_MPS2 = 2.5  # ArduCopter WPNAV_ACCEL
DEFAULT_JERK_MPS3 = 1.0  # ArduCopter WPNAV_JERK
DEFAULT_ACCEPTANCE_M = 2.0  # WPNAV_RADIUS, NAV_ACC_RAD
DEFAULT_LAND_SPEED_MPS = 0.5  # ArduCopter LAND_SPEED
DEFAULT_LAND_ALT_LOW_M = 10.0  # ArduCopter LAND_ALT_LOW
#: From touchdown to disarmed: the landing detector's wait, then the disarm (seen
#: on ArduCopter SITL 3.5-4 s, on PX4 SIH 2-3 s: COM_DISARM_LAND 2 s).
TOUCHDOWN_S = 3.0
#: From the arm command to lift-off: motor spool-up and the take-off ramp (seen on
#: ArduCopter SITL 3.5 s, on PX4 SIH 4 s).
LIFTOFF_S = 3.5
#: PX4 MPC_TKO_RAMP_T default (s): the take-off speed is reached over it.
PX4_TKO_RAMP_S = 3.0


@dataclass(frozen=True)
class Phase:
    """One stretch of the flight at constant acceleration: its name, time and energy."""

    name: str
    duration_s: float
    energy_j: float


@dataclass(frozen=True)
class FlightEstimate:
    """The flight as the autopilot will fly it: total duration and energy, and the phases
    (their names, durations and energies, first to last)."""

    duration_s: float
    energy_j: float
    phase_names: tuple[str, ...]
    phase_durations_s: tuple[float, ...]
    phase_energies_j: tuple[float, ...]

    @property
    def phases(self) -> tuple[Phase, ...]:
        """The phases as `Phase` records."""
        return tuple(map(Phase, self.phase_names, self.phase_durations_s, self.phase_energies_j))


@njit(cache=True)
def corner_speed_mps(turn_rad: float, accel_mps2: float, acceptance_m: float) -> float:
    """The speed through a corner of `turn_rad` (0 = straight on, pi = reversal), m/s.

    The arc tangent to both legs at `acceptance_m` from the corner has radius
    acceptance_m / tan(turn / 2); flown at no more than `accel_mps2` sideways.
    It is PX4's rule too (TrajectoryConstraints.hpp computeStartXYSpeedFromWaypoints:
    sqrt(a d tan(alpha / 2)) with alpha = pi - turn the angle between the legs), where
    the sideways acceleration is MPC_XY_TRAJ_P x MPC_ACC_HOR and the angle horizontal.
    """
    if turn_rad <= 1e-6:
        return math.inf
    if turn_rad >= math.pi - 1e-6:
        return 0.0
    radius_m = acceptance_m / math.tan(0.5 * turn_rad)
    return math.sqrt(accel_mps2 * radius_m)


@njit(cache=True)
def _speed_change(v0: float, v1: float, accel: float, jerk: float) -> tuple[float, float]:
    """(time s, distance m) to change speed from v0 to v1, jerk-limited trapezoid."""
    dv = abs(v1 - v0)
    if dv == 0.0:
        return 0.0, 0.0
    # Below a^2/j the acceleration never reaches its limit: t = 2 sqrt(dv/j).
    t = dv / accel + accel / jerk if dv > accel * accel / jerk else 2.0 * math.sqrt(dv / jerk)
    return t, 0.5 * (v0 + v1) * t


@njit(cache=True)
def px4_braking_speed_mps(distance_m: float, final_mps: float, accel: float,
                          jerk: float) -> float:
    """PX4's fastest speed `distance_m` before a point to be passed at `final_mps`, m/s.

    TrajMath.hpp computeMaxSpeedFromDistance: a constant deceleration with a
    delay of 2 a / j at the current speed, v^2 + (4 a^2 / j) v = 2 a d + v_f^2.
    """
    lead = 4.0 * accel * accel / jerk
    return 0.5 * (-lead + math.sqrt(lead * lead + 4.0 * (2.0 * accel * distance_m
                                                           + final_mps * final_mps)))


@njit(cache=True)
def _px4_slow_down(v0: float, v1: float, accel: float, jerk: float) -> tuple[float, float]:
    """(time s, distance m) to slow from v0 to v1 > 0 on PX4's braking curve.

    Riding v^2 + b v = 2 a x + v1^2 (b = 4 a^2 / j): dx = (2 v + b) dv / (2 a), so
    the distance is (v0^2 - v1^2 + b (v0 - v1)) / (2 a) and the time
    (2 (v0 - v1) + b ln(v0 / v1)) / (2 a): PX4 slows at 2 a v / (2 v + b),
    well below a at low speed.
    """
    if v0 <= v1:
        return 0.0, 0.0
    lead = 4.0 * accel * accel / jerk
    distance = (v0 * v0 - v1 * v1 + lead * (v0 - v1)) / (2.0 * accel)
    return (2.0 * (v0 - v1) + lead * math.log(v0 / v1)) / (2.0 * accel), distance


@njit(cache=True)
def _slow_down(v0: float, v1: float, accel: float, jerk: float,
               px4_radius_m: float) -> tuple[float, float]:
    """(time s, distance m) to slow from v0 to v1: ArduPilot's trapezoid (`px4_radius_m`
    0), or PX4's braking curve, to a stop: the curve to the acceptance radius
    `px4_radius_m`, the rest at half the speed it reaches the radius at."""
    if px4_radius_m <= 0.0:
        return _speed_change(v0, v1, accel, jerk)
    if v1 > 0.0:
        return _px4_slow_down(v0, v1, accel, jerk)
    at_radius = px4_braking_speed_mps(px4_radius_m, 0.0, accel, jerk)
    if v0 <= at_radius:
        if v0 > 0:
            return 2.0 * px4_radius_m / max(v0, 1e-9), px4_radius_m
        return 0.0, 0.0
    t, d = _px4_slow_down(v0, at_radius, accel, jerk)
    return t + 2.0 * px4_radius_m / at_radius, d + px4_radius_m


@njit(cache=True)
def _leg_ends(v_in: float, peak: float, v_out: float, accel: float, jerk: float,
              px4_radius_m: float) -> tuple[float, float, float, float]:
    """(time s, distance m) of speeding up from v_in to `peak`, then of slowing to v_out."""
    t_up, d_up = _speed_change(v_in, peak, accel, jerk)
    t_down, d_down = _slow_down(peak, v_out, accel, jerk, px4_radius_m)
    return t_up, d_up, t_down, d_down


@njit(cache=True)
def _leg(length_m: float, v_in: float, v_max: float, v_out: float, accel: float, jerk: float,
         px4_radius_m: float) -> tuple[float, float, float, float, float, float]:
    """(duration s, mean speed m/s) of the leg's parts, flat: speed up, cruise, slow down.

    The slowing is `_slow_down`'s (`px4_radius_m` 0: ArduPilot's); each part's mean
    speed is its distance over its time.
    """
    t_up, d_up, t_down, d_down = _leg_ends(v_in, v_max, v_out, accel, jerk, px4_radius_m)
    peak = v_max
    if d_up + d_down > length_m:
        # Too short to reach v_max: find the peak speed by bisection (distance grows with it).
        low, high = max(v_in, v_out), v_max
        for _ in range(40):
            peak = 0.5 * (low + high)
            t_up, d_up, t_down, d_down = _leg_ends(v_in, peak, v_out, accel, jerk, px4_radius_m)
            if d_up + d_down < length_m:
                low = peak
            else:
                high = peak
        peak = low
        t_up, d_up, t_down, d_down = _leg_ends(v_in, peak, v_out, accel, jerk, px4_radius_m)
    rest = max(length_m - (d_up + d_down), 0.0)
    t_rest = rest / peak if peak > 0 else 0.0
    return (t_up, d_up / t_up if t_up > 0 else 0.0, t_rest, rest / t_rest if t_rest > 0 else 0.0,
            t_down, d_down / t_down if t_down > 0 else 0.0)


@njit(cache=True)
def _rest_to_rest_peak_mps(length_m: float, accel: float, jerk: float) -> float:
    """The top speed (m/s) of a move from rest to rest over `length_m`, as `_speed_change`
    speeds up and slows down: the v for which v t(v) = length, t(v) the time to reach v."""
    if length_m <= 0.0:
        return 0.0
    knee = accel * accel / jerk  # above this speed the acceleration reaches its limit
    if length_m <= 2.0 * knee * math.sqrt(knee / jerk):  # 2 v sqrt(v / j) = length
        return (0.5 * length_m * math.sqrt(jerk)) ** (2.0 / 3.0)
    lead = accel / jerk  # v^2 / a + v a / j = length
    return 0.5 * accel * (-lead + math.sqrt(lead * lead + 4.0 * length_m / accel))


@njit(cache=True)
def _legs(lengths_m: np.ndarray, horizontals_m: np.ndarray, rises_m: np.ndarray,
          turn_norms: np.ndarray, turn_dots: np.ndarray, cruise_mps: float, climb_mps: float,
          descent_mps: float, accel: float, jerk: float, corner_accel: float, radius_m: float,
          px4: bool) -> np.ndarray:
    """`_leg` of every leg (float64 [L, 6]): its top speed within the horizontal and
    vertical limits, the corner speeds at its ends (at rest before the first leg and after
    the last), PX4's corners and braking when `px4`.

    ArduPilot (not `px4`) plans each leg as an S-curve from rest to rest and blends it
    with the next only around the corner (AC_WPNav, SCurve: the next leg's track is
    made ending at rest), so no leg is flown faster than a move from rest to rest over
    its length would peak (`_rest_to_rest_peak_mps`): on ArduCopter SITL an 8 m leg
    between two gentle corners was flown at 2.2-2.4 m/s, where the corners alone
    allowed 8.

    Leg k runs `lengths_m[k]`, `horizontals_m[k]` of it level, rising `rises_m[k]`; the
    corner between legs k and k + 1 turns by acos(turn_dots[k] / turn_norms[k]) (the
    legs' dot product and the product of their lengths; PX4: of their horizontal parts).
    """
    legs = len(lengths_m)
    v_max = np.empty(legs)
    for k in range(legs):
        length, horizontal, rise = lengths_m[k], horizontals_m[k], rises_m[k]
        cap = cruise_mps * length / horizontal if horizontal > 1e-9 else math.inf
        if rise > 0:
            cap = min(cap, climb_mps * length / rise)
        elif rise < 0:
            cap = min(cap, descent_mps * length / -rise)
        if not px4:
            cap = min(cap, _rest_to_rest_peak_mps(length, accel, jerk))
        v_max[k] = cap
    corners = np.zeros(legs + 1)
    for k in range(legs - 1):
        norm = turn_norms[k]
        if norm < 1e-12:  # a vertical leg (PX4: or overlapping points): it stops there,
            continue  # ArduPilot nearly so
        turn = math.acos(min(max(turn_dots[k] / norm, -1.0), 1.0))
        va, vb = v_max[k], v_max[k + 1]
        speed = min(va, vb, corner_speed_mps(turn, corner_accel, radius_m))
        if px4:
            # PX4 passes the corner no faster than it could stop at the next point, and
            # switches legs on entering the acceptance radius, still on its braking curve.
            if horizontals_m[k + 1] < radius_m:
                speed = 0.0
            speed = min(speed, px4_braking_speed_mps(lengths_m[k + 1], 0.0, accel, jerk))
            speed = min(va, vb, px4_braking_speed_mps(radius_m, speed, accel, jerk))
        corners[k + 1] = speed
    parts = np.empty((legs, 6))
    for k in range(legs):
        parts[k] = _leg(lengths_m[k], corners[k], v_max[k], corners[k + 1], accel, jerk,
                        radius_m if px4 else 0.0)
    return parts


def mission_flight(
    waypoints_m: Sequence[Sequence[float]] | np.ndarray,
    cruise_speed_mps: float,
    limits: VehicleLimits,
    model: RotorcraftModel,
    wind: Wind | Sequence[float] | None = None,
    *,
    takeoff_from_z_m: float | None = None,
    land_to_z_m: float | None = None,
) -> FlightEstimate:
    """The duration and energy of flying `waypoints_m` the way the autopilot does.

    Parameters
    ----------
    waypoints_m : array_like [N, 3]
        The mission's waypoints in local ENU metres, first to last (N >= 1).
    cruise_speed_mps : float
        The speed asked for (DO_CHANGE_SPEED), over the ground.
    limits : VehicleLimits
        Speed, climb, descent, acceleration, acceptance radius and landing
        figures of the vehicle (`vehicle_limits`); missing ones take this
        module's defaults.
    model : RotorcraftModel
        Electrical power for (air speed, climb rate).
    wind : Wind or (east, north) m/s, optional
    takeoff_from_z_m : float, optional
        The ground's z under the first waypoint when the mission starts with
        a take-off there (straight up).
    land_to_z_m : float, optional
        The ground's z under the last waypoint when the mission lands there.

    Returns
    -------
    FlightEstimate

    Raises
    ------
    ValueError
        A cruise speed that is not positive and finite.
    """
    if not (math.isfinite(cruise_speed_mps) and cruise_speed_mps > 0.0):
        raise ValueError(f"cruise speed {cruise_speed_mps!r} m/s must be positive and finite")
    wind = as_wind(wind)
    accel = limits.accel_mps2 or DEFAULT_ACCEL_MPS2
    jerk = DEFAULT_JERK_MPS3 if limits.jerk_mps3 is None else limits.jerk_mps3
    radius = limits.acceptance_radius_m or DEFAULT_ACCEPTANCE_M
    cruise = min(cruise_speed_mps, limits.max_speed_mps)
    points = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    # (name, duration s, ground velocity or None on the ground, z m) of each phase before the
    # legs (take-off), then after them (landing); their powers are found together with the
    # legs' at the end, in one vectorised call of the model.
    timeline: list[tuple[str, float, Sequence[float] | None, float]] = []

    def add(name: str, duration_s: float, ground_velocity: Sequence[float] | None,
            z_m: float) -> None:
        """A phase in the air at `ground_velocity`, or (None) on the ground, rotors idle."""
        if duration_s > 0.0:
            timeline.append((name, float(duration_s), ground_velocity, z_m))

    def vertical(name: str, height_m: float, speed: float, z_mid: float,
                 speed_up_mps2: float = accel) -> None:
        up = 1.0 if height_m > 0 else -1.0
        parts = _leg(abs(height_m), 0.0, speed, 0.0, speed_up_mps2, jerk, 0.0)
        for duration, mean in zip(parts[::2], parts[1::2], strict=True):
            add(name, duration, [0.0, 0.0, up * mean], z_mid)

    px4 = limits.autopilot == "px4"
    if takeoff_from_z_m is not None and points[0, 2] > takeoff_from_z_m:
        height = points[0, 2] - takeoff_from_z_m
        add("spool-up", limits.liftoff_s or LIFTOFF_S, None, takeoff_from_z_m)
        if limits.takeoff_speed_mps:  # PX4: slow near the ground, its speed ramped up
            slow = min(height, limits.takeoff_slow_height_m or height)
            ramp = limits.takeoff_speed_mps / (limits.takeoff_ramp_s or PX4_TKO_RAMP_S)
            vertical("take-off", slow, limits.takeoff_speed_mps,
                     takeoff_from_z_m + 0.5 * slow, ramp)
            height -= slow
        if height > 0:
            vertical("take-off", height, limits.max_climb_mps, points[0, 2] - 0.5 * height)

    deltas = np.diff(points, axis=0)
    keep = np.linalg.norm(deltas, axis=1) > 1e-9
    deltas = deltas[keep]
    starts = points[:-1][keep]
    norm_m = np.linalg.norm(deltas, axis=1)
    directions = deltas / norm_m[:, None]
    # The angle between each two legs (PX4: between their horizontal parts), from the
    # product of their lengths and their dot product.
    turning = deltas * (1.0, 1.0, 0.0) if px4 else deltas
    turn_norms = np.linalg.norm(turning, axis=1)
    parts = _legs(norm_m, np.hypot(deltas[:, 0], deltas[:, 1]), deltas[:, 2],
                  turn_norms[:-1] * turn_norms[1:], np.sum(turning[:-1] * turning[1:], axis=1),
                  cruise, limits.max_climb_mps, limits.max_descent_mps, accel, jerk,
                  accel * (limits.corner_accel_scale or 1.0), radius, px4)
    # each leg's speeding up, cruise and slowing down, at their mean speeds
    legs_s = parts[:, ::2].ravel()
    flying = legs_s > 0.0
    legs_velocity = (directions[:, None, :] * parts[:, 1::2, None]).reshape(-1, 3)[flying]
    legs_z = np.repeat(starts[:, 2] + 0.5 * deltas[:, 2], 3)[flying]
    legs_s = legs_s[flying]
    head, timeline = timeline, []

    if land_to_z_m is not None and points[-1, 2] > land_to_z_m:
        height = points[-1, 2] - land_to_z_m
        low = min(limits.land_alt_low_m or DEFAULT_LAND_ALT_LOW_M, height)
        blend = min(max((limits.land_alt_slow_m or low) - low, 0.0), height - low)
        high_speed = limits.land_speed_high_mps or limits.max_descent_mps
        slow = limits.land_speed_mps or DEFAULT_LAND_SPEED_MPS
        if height > low + blend:
            vertical("descent", -(height - low - blend), high_speed,
                     land_to_z_m + low + blend + 0.5 * (height - low - blend))
        if blend > 0.0:  # speed falling linearly with height: the time is a logarithm
            rate = (high_speed - slow) / blend
            add("landing", math.log(high_speed / slow) / rate if rate > 0 else blend / slow,
                [0.0, 0.0, -0.5 * (high_speed + slow)], land_to_z_m + low + 0.5 * blend)
        add("landing", low / slow, [0.0, 0.0, -slow], land_to_z_m + 0.5 * low)
        add("touchdown", limits.touchdown_s or TOUCHDOWN_S, None, land_to_z_m)

    names = [name for name, *_ in head] + ["leg"] * len(legs_s) + [name for name, *_ in timeline]
    durations_s = np.concatenate([[d for _, d, *_ in head], legs_s, [d for _, d, *_ in timeline]])
    velocity = np.vstack([_velocities(head), legs_velocity, _velocities(timeline)])
    z_m = np.concatenate([[z for *_, z in head], legs_z, [z for *_, z in timeline]])
    energies_j = durations_s * _power_w(velocity, z_m, model, wind)
    # summed in flight order, one by one
    durations, energies = durations_s.tolist(), energies_j.tolist()
    return FlightEstimate(duration_s=sum(durations), energy_j=sum(energies),
                          phase_names=tuple(names), phase_durations_s=tuple(durations),
                          phase_energies_j=tuple(energies))


def _velocities(timeline: list[tuple[str, float, Sequence[float] | None, float]]) -> np.ndarray:
    """The ground velocities of phases (m/s, [n, 3]); NaN for those on the ground."""
    nan = [math.nan] * 3
    return np.array([nan if v is None else v for _, _, v, _ in timeline],
                    dtype=np.float64).reshape(-1, 3)


def _power_w(velocity: np.ndarray, z_m: np.ndarray, model: RotorcraftModel,
             wind: Wind) -> np.ndarray:
    """The model's power (W) at each phase's air speed and climb rate (ground velocity
    [n, 3], NaN on the ground: rotors idle, 0 W), all in one vectorised call."""
    airborne = ~np.isnan(velocity[:, 0])
    power_w = np.zeros(len(velocity))
    if airborne.any():
        flying = velocity[airborne]
        air = flying[:, :2] - wind.at(z_m[airborne])
        power_w[airborne] = model.power_w(np.hypot(air[:, 0], air[:, 1]), flying[:, 2])
    return power_w


__all__ = ["mission_flight", "corner_speed_mps", "FlightEstimate", "Phase",
           "DEFAULT_ACCEL_MPS2", "DEFAULT_JERK_MPS3", "DEFAULT_ACCEPTANCE_M", "TOUCHDOWN_S",
           "LIFTOFF_S"]
