"""What the autopilot does with a mission: its speed over time, and the energy of that.

The planner costs lattice edges at a constant cruise speed. A real
multicopter flying the mission does something else, and its duration and
energy follow from that (measured on ArduCopter SITL and PX4 SIH,
docs/results/sitl_flights.md):

- take-off straight up at its climb rate;
- each leg at the cruise speed asked, or slower where the leg's climb or
  descent would exceed the vertical limits (the speed along the leg is
  scaled so that both hold);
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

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
    """The flight as the autopilot will fly it: total duration and energy, and the phases."""

    duration_s: float
    energy_j: float
    phases: tuple[Phase, ...]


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


def _speed_change(v0: float, v1: float, accel: float, jerk: float) -> tuple[float, float]:
    """(time s, distance m) to change speed from v0 to v1, jerk-limited trapezoid."""
    dv = abs(v1 - v0)
    if dv == 0.0:
        return 0.0, 0.0
    # Below a^2/j the acceleration never reaches its limit: t = 2 sqrt(dv/j).
    t = dv / accel + accel / jerk if dv > accel * accel / jerk else 2.0 * math.sqrt(dv / jerk)
    return t, 0.5 * (v0 + v1) * t


def px4_braking_speed_mps(distance_m: float, final_mps: float, accel: float,
                          jerk: float) -> float:
    """PX4's fastest speed `distance_m` before a point to be passed at `final_mps`, m/s.

    TrajMath.hpp computeMaxSpeedFromDistance: a constant deceleration with a
    delay of 2 a / j at the current speed, v^2 + (4 a^2 / j) v = 2 a d + v_f^2.
    """
    lead = 4.0 * accel * accel / jerk
    return 0.5 * (-lead + math.sqrt(lead * lead + 4.0 * (2.0 * accel * distance_m
                                                           + final_mps * final_mps)))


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


Change = Callable[[float, float, float, float], tuple[float, float]]


def _leg(length_m: float, v_in: float, v_max: float, v_out: float, accel: float,
         jerk: float, slow_down: Change = _speed_change) -> list[tuple[float, float]]:
    """(duration s, mean speed m/s) of the leg's parts: speed up, cruise, slow down.

    `slow_down(v0, v1, accel, jerk)` gives the braking's (time, distance);
    each part's mean speed is its distance over its time.
    """
    def parts(peak: float) -> tuple[list[tuple[float, float]], float]:
        t_up, d_up = _speed_change(v_in, peak, accel, jerk)
        t_down, d_down = slow_down(peak, v_out, accel, jerk)
        return [(t_up, d_up), (t_down, d_down)], d_up + d_down

    (up, down), total = parts(v_max)
    peak = v_max
    if total > length_m:
        # Too short to reach v_max: find the peak speed by bisection (distance grows with it).
        low, high = max(v_in, v_out), v_max
        for _ in range(40):
            peak = 0.5 * (low + high)
            low, high = (peak, high) if parts(peak)[1] < length_m else (low, peak)
        peak = low
        (up, down), total = parts(peak)
    rest = max(length_m - total, 0.0)
    return [(t, d / t if t > 0 else 0.0) for t, d in (up, (rest / peak if peak > 0 else 0.0,
                                                         rest), down)]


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
    # (name, duration s, ground velocity or None on the ground, z m) of each phase; their
    # powers are found together at the end, in one vectorised call of the model.
    timeline: list[tuple[str, float, np.ndarray | None, float]] = []

    def add(name: str, duration_s: float, ground_velocity: np.ndarray | None, z_m: float) -> None:
        """A phase in the air at `ground_velocity`, or (None) on the ground, rotors idle."""
        if duration_s > 0.0:
            timeline.append((name, float(duration_s), ground_velocity, z_m))

    def vertical(name: str, height_m: float, speed: float, z_mid: float,
                 speed_up_mps2: float = accel) -> None:
        up = 1.0 if height_m > 0 else -1.0
        for duration, mean in _leg(abs(height_m), 0.0, speed, 0.0, speed_up_mps2, jerk):
            add(name, duration, np.array([0.0, 0.0, up * mean]), z_mid)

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
    mid_z = (starts[:, 2] + 0.5 * deltas[:, 2]).tolist()
    # Python floats from here on: the loops below do scalar arithmetic, much of it in _leg.
    lengths = norm_m.tolist()
    horizontals = np.hypot(deltas[:, 0], deltas[:, 1]).tolist()
    # The fastest speed along each leg that keeps the horizontal and vertical limits.
    v_max = []
    for (_, _, rise), length, horizontal in zip(deltas.tolist(), lengths, horizontals,
                                                strict=True):
        caps = [cruise * length / horizontal if horizontal > 1e-9 else math.inf]
        if rise > 0:
            caps.append(limits.max_climb_mps * length / rise)
        elif rise < 0:
            caps.append(limits.max_descent_mps * length / -rise)
        v_max.append(min(caps))
    corner_accel = accel * (limits.corner_accel_scale or 1.0)
    # The angle between each two legs (PX4: between their horizontal parts), from the
    # product of their lengths and their dot product; all corners at once.
    legs = deltas * (1.0, 1.0, 0.0) if px4 else deltas
    leg_norms = np.linalg.norm(legs, axis=1)
    norms = (leg_norms[:-1] * leg_norms[1:]).tolist()
    dots = np.sum(legs[:-1] * legs[1:], axis=1).tolist()
    # Corner speeds between legs; at rest before the first and after the last.
    corners = [0.0]
    for k, (norm, dot) in enumerate(zip(norms, dots, strict=True)):
        va, vb = v_max[k], v_max[k + 1]
        if norm < 1e-12:  # a vertical leg (PX4: or overlapping points): it stops there,
            corners.append(0.0)  # ArduPilot nearly so
            continue
        turn = math.acos(min(max(dot / norm, -1.0), 1.0))
        speed = min(va, vb, corner_speed_mps(turn, corner_accel, radius))
        if px4:
            # PX4 passes the corner no faster than it could stop at the next point, and
            # switches legs on entering the acceptance radius, still on its braking curve.
            if horizontals[k + 1] < radius:
                speed = 0.0
            speed = min(speed, px4_braking_speed_mps(lengths[k + 1], 0.0, accel, jerk))
            speed = min(va, vb, px4_braking_speed_mps(radius, speed, accel, jerk))
        corners.append(speed)
    corners.append(0.0)
    slow_down: Change = _speed_change
    if px4:
        # To a stop: the braking curve to the acceptance radius, the rest at half that speed.
        at_radius = px4_braking_speed_mps(radius, 0.0, accel, jerk)

        def slow_down(v0: float, v1: float, a: float, j: float) -> tuple[float, float]:
            if v1 > 0.0:
                return _px4_slow_down(v0, v1, a, j)
            if v0 <= at_radius:
                return 2.0 * radius / max(v0, 1e-9) if v0 > 0 else 0.0, radius if v0 > 0 else 0.0
            t, d = _px4_slow_down(v0, at_radius, a, j)
            return t + 2.0 * radius / at_radius, d + radius

    for i, (direction, length) in enumerate(zip(directions, lengths, strict=True)):
        for duration, mean in _leg(length, corners[i], v_max[i], corners[i + 1], accel, jerk,
                                   slow_down):
            add("leg", duration, direction * mean, mid_z[i])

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
                np.array([0.0, 0.0, -0.5 * (high_speed + slow)]), land_to_z_m + low + 0.5 * blend)
        add("landing", low / slow, np.array([0.0, 0.0, -slow]), land_to_z_m + 0.5 * low)
        add("touchdown", limits.touchdown_s or TOUCHDOWN_S, None, land_to_z_m)

    phases = _priced(timeline, model, wind)
    return FlightEstimate(duration_s=float(sum(p.duration_s for p in phases)),
                          energy_j=float(sum(p.energy_j for p in phases)), phases=phases)


def _priced(timeline: list[tuple[str, float, np.ndarray | None, float]],
            model: RotorcraftModel, wind: Wind) -> tuple[Phase, ...]:
    """The phases of `mission_flight`'s timeline with their energies: the model's power
    at each airborne phase's air speed and climb rate, times its duration."""
    airborne = [k for k, (_, _, velocity, _) in enumerate(timeline) if velocity is not None]
    power_w = np.zeros(len(timeline))
    if airborne:
        velocity = np.array([timeline[k][2] for k in airborne])
        air = velocity[:, :2] - wind.at(np.array([timeline[k][3] for k in airborne]))
        power_w[airborne] = model.power_w(np.hypot(air[:, 0], air[:, 1]), velocity[:, 2])
    return tuple(Phase(name, duration, float(power * duration))
                 for (name, duration, _, _), power in zip(timeline, power_w.tolist(), strict=True))


__all__ = ["mission_flight", "corner_speed_mps", "FlightEstimate", "Phase",
           "DEFAULT_ACCEL_MPS2", "DEFAULT_JERK_MPS3", "DEFAULT_ACCEPTANCE_M", "TOUCHDOWN_S",
           "LIFTOFF_S"]
