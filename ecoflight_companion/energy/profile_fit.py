"""A drone profile fitted to a flight: the rotorcraft power model against a telemetry log.

A MAVLink telemetry log (.tlog: each packet after an 8-byte microsecond
stamp, as ground stations and pymavlink write them) holds what the battery
gave (SYS_STATUS or BATTERY_STATUS voltage and current) and how the vehicle
moved (GLOBAL_POSITION_INT velocities, VFR_HUD). `read_tlog` pairs each
power reading with the velocity of that moment; `fit_profile` keeps the
samples of steady flight in the air (no speed change above `STEADY_MPS`
within `STEADY_WINDOW_S` either side) and fits, by bounded least squares
(scipy.optimize.least_squares), the parameters of
`energy.RotorcraftModel` that set its shape:

==============================  ==============================================
parameter                       what the log shows it through
==============================  ==============================================
electrical_efficiency           the level of every power reading (hover W)
rotor_radius_m                  the hover induced velocity v0 = sqrt(W / 2 rho A):
                                where translational lift sets in
profile_drag_coefficient        blade profile power, rising as 1 + 3 V^2 / U^2
frontal_area_m2 (x Cd)          parasite power 1/2 rho Cd A V^3 at speed
climb_power_factor              the extra power of climbs and descents
==============================  ==============================================

Everything else (mass, rotor count, solidity, rotor speed, induced factor k,
air density, battery, climb and descent limits) comes from a base profile:
a log cannot tell a mass from an efficiency. Each regime (hover, cruise,
climb, descent) weighs the same in the fit, however many samples it has.
The fitted curve holds between the speeds flown, so the fitted profile's
`max_speed_mps` is the fastest steady level speed in the log.

Air speed is taken as the ground speed (the log has no wind): fit from a
calm-air flight, or a SITL one.

Example
-------
>>> from ecoflight_companion.energy import load_profile
>>> telemetry = read_tlog("tests/data/arducopter-sitl-fit.tlog")  # doctest: +SKIP
>>> fit = fit_profile(telemetry, load_profile("arducopter-sitl"))  # doctest: +SKIP
>>> fit.rms_w < 5.0  # doctest: +SKIP
True
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from ecoflight_companion.energy.models import RotorcraftModel
from ecoflight_companion.energy.profile import PROFILE_FIELDS, DroneProfile
from ecoflight_companion.energy.speeds import best_cruise_speed_mps, max_endurance_speed_mps
from ecoflight_companion.errors import InputError

#: A sample is steady when the velocity changes by less than this (m/s) ...
STEADY_MPS = 0.25
#: ... between this long before it and this long after it (s).
STEADY_WINDOW_S = 1.0
#: Airborne: armed and at least this high above home (m).
AIRBORNE_M = 1.0
#: Regimes by vertical speed (m/s) and horizontal speed (m/s).
VERTICAL_MPS = 0.2
HOVER_MPS = 0.5
#: The fitted parameters, their bounds as factors (1/30 to 30) of the base profile's value (or, for
#: the efficiency and climb factor, absolute), in the order of the solver's vector.
FITTED = ("electrical_efficiency", "rotor_radius_m", "profile_drag_coefficient",
          "frontal_area_m2", "climb_power_factor")


@dataclass(frozen=True)
class Telemetry:
    """Samples of a flight: vehicle time (s), horizontal and vertical speed (m/s), power (W).

    airborne says which samples were in the air (armed, above AIRBORNE_M).
    """

    t_s: np.ndarray
    speed_mps: np.ndarray
    climb_mps: np.ndarray
    power_w: np.ndarray
    airborne: np.ndarray
    source: str = "log"


@dataclass(frozen=True)
class RegimeResidual:
    """How well the fit matches one regime: samples, measured mean W, RMS of residuals W."""

    regime: str
    samples: int
    mean_w: float
    rms_w: float


@dataclass(frozen=True)
class ProfileFit:
    """The fitted profile, its residuals (overall and per regime) and the data it used."""

    profile: DroneProfile
    rms_w: float
    regimes: tuple[RegimeResidual, ...]
    samples: int
    fastest_mps: float


def read_tlog(path: str | Path) -> Telemetry:
    """Power and velocity samples from a MAVLink telemetry log (pymavlink).

    Each battery reading (SYS_STATUS voltage_battery/current_battery, or
    BATTERY_STATUS voltages[0]/current_battery where SYS_STATUS has none) is
    one sample, paired with the last GLOBAL_POSITION_INT (vx, vy, vz, the
    vehicle's clock time_boot_ms) and the last HEARTBEAT's armed flag of the
    autopilot.

    Raises
    ------
    InputError
        The file cannot be read, is not a MAVLink log, or has no battery or
        position readings (the message says which).
    """
    from pymavlink import mavutil

    path = Path(path)
    if not path.is_file():
        raise InputError(f"Telemetry log {path} does not exist or is not a file.")
    try:
        log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    except (OSError, ValueError) as error:
        raise InputError(f"Telemetry log {path} cannot be read ({error}).") from None
    rows: list[tuple[float, float, float, float, bool]] = []
    position = None
    armed = False
    kinds = ["GLOBAL_POSITION_INT", "SYS_STATUS", "BATTERY_STATUS", "HEARTBEAT"]
    try:
        while (msg := log.recv_match(type=kinds)) is not None:
            kind = msg.get_type()
            if kind == "GLOBAL_POSITION_INT":
                position = msg
            elif kind == "HEARTBEAT":
                if msg.get_srcComponent() == 1 and msg.type != mavutil.mavlink.MAV_TYPE_GCS:
                    armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif position is not None:
                if kind == "SYS_STATUS":
                    volts, amps = msg.voltage_battery / 1000.0, msg.current_battery / 100.0
                else:
                    volts, amps = msg.voltages[0] / 1000.0, msg.current_battery / 100.0
                if kind == "BATTERY_STATUS" and rows and rows[-1][0] == position.time_boot_ms:
                    continue  # SYS_STATUS gave this moment already
                if not (0.0 < volts < 65.0 and amps >= 0.0):
                    continue  # unknown (UINT16_MAX mV, -1 cA)
                rows.append((position.time_boot_ms, math.hypot(position.vx, position.vy) / 100.0,
                             -position.vz / 100.0, volts * amps,
                             armed and position.relative_alt / 1000.0 > AIRBORNE_M))
    finally:
        log.close()
    if not rows:
        raise InputError(f"Telemetry log {path} has no battery readings (SYS_STATUS or "
                         "BATTERY_STATUS voltage and current) after a GLOBAL_POSITION_INT; "
                         "expected a MAVLink .tlog of a flight.")
    data = np.array(rows, dtype=np.float64)
    return Telemetry(t_s=data[:, 0] / 1000.0, speed_mps=data[:, 1], climb_mps=data[:, 2],
                     power_w=data[:, 3], airborne=data[:, 4] > 0.5, source=str(path))


def steady_samples(telemetry: Telemetry) -> np.ndarray:
    """Mask of the airborne samples whose velocity is steady (module docstring)."""
    t = telemetry.t_s
    keep = telemetry.airborne.copy()
    for values in (telemetry.speed_mps, telemetry.climb_mps):
        before = np.interp(t - STEADY_WINDOW_S, t, values)
        after = np.interp(t + STEADY_WINDOW_S, t, values)
        keep &= (np.abs(values - before) < STEADY_MPS) & (np.abs(after - values) < STEADY_MPS)
    return keep & (t - STEADY_WINDOW_S >= t[0]) & (t + STEADY_WINDOW_S <= t[-1])


def regime_of(speed_mps: np.ndarray, climb_mps: np.ndarray) -> np.ndarray:
    """"hover", "cruise", "climb" or "descent" for each sample."""
    return np.where(climb_mps >= VERTICAL_MPS, "climb",
                    np.where(climb_mps <= -VERTICAL_MPS, "descent",
                             np.where(speed_mps < HOVER_MPS, "hover", "cruise")))


def _bounds(base: DroneProfile) -> tuple[list[float], list[float]]:
    low, high = [], []
    for name in FITTED:
        physical = PROFILE_FIELDS[name].physical
        if name in ("electrical_efficiency", "climb_power_factor"):
            low.append(physical[0]), high.append(physical[1])
        else:  # a factor of 30 either way of the base, within what multirotors have
            value = getattr(base, name)
            low.append(max(value / 30.0, physical[0])), high.append(min(value * 30.0,
                                                                         physical[1]))
    return low, high


def fit_profile(telemetry: Telemetry, base: DroneProfile, *,
                name: str | None = None) -> ProfileFit:
    """Fit the rotorcraft power model of `base` to the steady samples of `telemetry`.

    Parameters
    ----------
    telemetry : Telemetry
        From `read_tlog`.
    base : DroneProfile
        The vehicle's fixed figures (module docstring) and the fit's start.
    name : str, optional
        The fitted profile's name (default: the base's).

    Returns
    -------
    ProfileFit
        The profile (valid: it loads back), its RMS residual in W over all
        steady samples and per regime, and the fastest steady level speed.

    Raises
    ------
    InputError
        Fewer than 3 regimes with steady samples (hover and cruise at the
        least), or cruise at fewer than 2 speeds: the curve cannot be fitted.
    """
    steady = steady_samples(telemetry)
    speed, climb = telemetry.speed_mps[steady], telemetry.climb_mps[steady]
    power = telemetry.power_w[steady]
    regimes = regime_of(speed, climb)
    present = sorted(set(regimes.tolist()))
    level = regimes == "cruise"
    distinct_speeds = len(np.unique(np.round(speed[level])))
    if "hover" not in present or "cruise" not in present or len(present) < 3 \
            or distinct_speeds < 2:
        raise InputError(
            f"Telemetry log {telemetry.source} has steady flight only in {present or 'no regime'}"
            f" ({distinct_speeds} cruise speeds); expected hover, cruise at 2 speeds or more, "
            "and climbs or descents, each held for a few seconds.")
    weights = np.zeros(len(power))
    for regime in present:  # each regime counts the same
        weights[regimes == regime] = 1.0 / math.sqrt(np.count_nonzero(regimes == regime))

    def profile_of(x: np.ndarray) -> DroneProfile:
        return dataclasses.replace(base, **dict(zip(FITTED, map(float, x), strict=True)))

    def residuals(x: np.ndarray) -> np.ndarray:
        return weights * (RotorcraftModel(profile_of(x)).power_w(speed, climb) - power)

    low, high = _bounds(base)
    start = np.clip([getattr(base, n) for n in FITTED], low, high)
    solution = least_squares(residuals, start, bounds=(low, high), x_scale="jac")
    fastest = float(np.max(speed[level]))
    profile = dataclasses.replace(
        profile_of(solution.x), name=name or base.name,
        max_speed_mps=max(math.floor(fastest * 10.0) / 10.0, base.min_speed_mps * 2.0))
    error = RotorcraftModel(profile).power_w(speed, climb) - power
    per_regime = tuple(
        RegimeResidual(r, int(np.count_nonzero(regimes == r)),
                       float(power[regimes == r].mean()),
                       float(np.sqrt(np.mean(error[regimes == r] ** 2))))
        for r in ("hover", "cruise", "climb", "descent") if r in present)
    return ProfileFit(profile, float(np.sqrt(np.mean(error**2))), per_regime, len(power),
                      fastest)


@dataclass(frozen=True)
class ProfileFigures:
    """What a profile means in flight: hover W, the two best speeds and J/m at them."""

    hover_w: float
    best_range_mps: float
    best_range_j_per_m: float
    best_endurance_mps: float
    best_endurance_w: float
    best_endurance_j_per_m: float


def profile_figures(profile: DroneProfile) -> ProfileFigures:
    """The derived figures `ecoflight-profile show` prints (calm air, level flight)."""
    model = RotorcraftModel(profile)
    best = best_cruise_speed_mps(model)
    slow = max_endurance_speed_mps(model)
    per_m = model.level_energy_per_m(np.array([best, slow]), (0.0, 0.0), 0.0)
    return ProfileFigures(model.hover_power_w(), best, float(per_m[0]), slow,
                          float(model.level_power_w(slow)[0]), float(per_m[1]))


def profile_toml(profile: DroneProfile, header: str) -> str:
    """The TOML text of `profile`, after `header` (comment lines), that load_profile reads."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    for field in dataclasses.fields(profile):
        value = getattr(profile, field.name)
        text = f'"{value}"' if isinstance(value, str) else (
            str(value) if isinstance(value, int) else repr(float(value)))
        lines.append(f"{field.name} = {text}")
    return "\n".join(lines) + "\n"


__all__ = ["Telemetry", "read_tlog", "steady_samples", "regime_of", "fit_profile", "ProfileFit",
           "RegimeResidual", "ProfileFigures", "profile_figures", "profile_toml", "FITTED"]
