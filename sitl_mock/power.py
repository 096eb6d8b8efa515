"""The mock's own airframes and their electrical power: momentum theory plus drag.

This is not the planner's energy model (sitl_mock imports nothing from
ecoflight_companion): it is a separate, deliberately simple multirotor model
with its own constants, so that a flight on the mock checks the planner
against an independent figure, as a real autopilot's battery would.

Model, for weight W = m g, airspeed V (horizontal) and climb rate Vc:

- drag D(V) = 1/2 rho CdA V^2 (body) + c_m V (rotor "momentum" drag);
  the thrust tilts to hold it: T = sqrt(W^2 + D^2), lean angle atan(D / W).
- induced velocity from Glauert's momentum theory,
  v_i = v_h^2 / sqrt(V^2 + (Vc + v_i)^2) with v_h^2 = T / (2 rho A);
  in descent Johnson's empirical vortex-ring fit (Helicopter Theory, 1980)
  replaces it near hover.
- shaft power P = k T v_i + W Vc + P0 (1 + 4.65 mu^2) + 1/2 rho CdA V^3,
  with k the induced-power factor, P0 the blades' profile power, mu the
  advance ratio V / tip speed; electrical = P / efficiency + avionics.

The rotor drag c_m V costs no power of its own here (it is the tilt of the
rotors' inflow, already in the induced term), which keeps cruise power
nearly flat as ArduPilot SITL's battery shows it.

Airframes:

ARDUCOPTER_SITL_QUAD
    ArduPilot SITL's default frame (libraries/SITL/SIM_Frame.cpp): 3.0 kg, four
    0.35 m rotors (disc area 0.385 m^2). CdA and c_m are fitted to the two figures
    of that frame model: 15.08 m/s at 45 deg tilt, and the 10.3 m/s it reaches at
    ANGLE_MAX = 30 deg. Power: measured on the real SITL (ArduCopter 4.7.0-dev,
    SYS_STATUS current at 12.6 V) were about 345 W hovering, 370 W at 5-7 m/s,
    385 W cruising at 10 m/s, 387 W climbing at 2.5 m/s and 338 W descending at
    1.5 m/s; this model gives 350, 321-324, 360, 400 and 342 W there (within 13 %).
    A mission the SITL flew in 263 s on 96.6 kJ (BATTERY_STATUS.energy_consumed
    966 hJ, 2129 mAh) the mock flies in 247 s on 88.5 kJ. The SITL battery is 3S
    at a fixed 12.6 V (SIM_BATT_VOLTAGE, no sag) of BATT_CAPACITY = 3300 mAh.
IRIS_QUAD
    An Iris-class quad for the PX4 flavour: 1.5 kg, four 10 in rotors, about
    170 W in hover, 150 W at its best speed (6-7 m/s), 175 W at 12 m/s; a 4S
    pack (PX4 SIH's BAT1_N_CELLS = 4, 4.05 V to 3.6 V per cell) of 3700 mAh,
    about 56 Wh like the 3DR Iris+'s 5100 mAh 3S. PX4 SIH's own battery drains
    by time, not by power (it cannot be compared), so the mock keeps this one.
"""

import math
from dataclasses import dataclass

G = 9.80665
AIR_DENSITY = 1.225  # ISA sea level


@dataclass(frozen=True)
class Airframe:
    """A multirotor and its battery, in SI units.

    mass_kg, rotor_count, rotor_diameter_m: the frame.
    body_cd_area_m2: body drag area Cd A (N per 1/2 rho V^2).
    rotor_drag_n_per_mps: rotor momentum drag, N per m/s of airspeed.
    induced_factor: induced power over the ideal momentum-theory figure.
    profile_power_w: the blades' profile power in hover (shaft W).
    tip_speed_mps: rotor tip speed, for the advance ratio.
    efficiency: shaft power over electrical power (motors and ESCs).
    avionics_w: electrical power drawn in flight besides the motors.
    cells, cell_full_v, cell_empty_v: the pack; voltage falls linearly with the charge
        used, unless fixed_voltage_v is set (ArduPilot SITL's battery does not sag).
    capacity_mah: the pack's charge (a vehicle parameter may override it).
    """

    name: str
    mass_kg: float
    rotor_count: int
    rotor_diameter_m: float
    body_cd_area_m2: float
    rotor_drag_n_per_mps: float
    induced_factor: float
    profile_power_w: float
    tip_speed_mps: float
    efficiency: float
    avionics_w: float
    cells: int
    cell_full_v: float
    cell_empty_v: float
    capacity_mah: float
    fixed_voltage_v: float | None = None

    @property
    def weight_n(self) -> float:
        return self.mass_kg * G

    @property
    def disc_area_m2(self) -> float:
        return self.rotor_count * math.pi * (self.rotor_diameter_m / 2.0) ** 2

    @property
    def nominal_voltage_v(self) -> float:
        """The voltage charge is converted to energy at (mid-charge, or the fixed one)."""
        if self.fixed_voltage_v is not None:
            return self.fixed_voltage_v
        return self.cells * (self.cell_full_v + self.cell_empty_v) / 2.0

    @property
    def capacity_j(self) -> float:
        return self.capacity_mah / 1000.0 * 3600.0 * self.nominal_voltage_v

    def drag_n(self, airspeed_mps: float) -> float:
        """Drag at `airspeed_mps` in still air."""
        v = abs(airspeed_mps)
        return 0.5 * AIR_DENSITY * self.body_cd_area_m2 * v * v + self.rotor_drag_n_per_mps * v

    def lean_limit_mps(self, max_lean_deg: float) -> float:
        """The fastest level flight at a lean of at most `max_lean_deg`: D(V) = W tan(lean)."""
        lean = math.radians(min(max(max_lean_deg, 1.0), 85.0))
        force = self.weight_n * math.tan(lean)
        a = 0.5 * AIR_DENSITY * self.body_cd_area_m2
        b = self.rotor_drag_n_per_mps
        if a <= 0.0:
            return force / b if b > 0 else math.inf
        return (-b + math.sqrt(b * b + 4.0 * a * force)) / (2.0 * a)

    def voltage_v(self, remaining: float) -> float:
        """Pack voltage at `remaining` charge (0..1)."""
        if self.fixed_voltage_v is not None:
            return self.fixed_voltage_v
        remaining = min(max(remaining, 0.0), 1.0)
        return self.cells * (self.cell_empty_v + (self.cell_full_v - self.cell_empty_v) * remaining)

    def shaft_power_w(self, airspeed_mps: float, climb_mps: float) -> float:
        """Mechanical power to fly level at `airspeed_mps` while climbing at `climb_mps`."""
        v = abs(airspeed_mps)
        w = self.weight_n
        thrust = math.hypot(w, self.drag_n(v))
        two_rho_a = 2.0 * AIR_DENSITY * self.disc_area_m2
        vh = math.sqrt(thrust / two_rho_a)
        if climb_mps >= 0.0:
            vi = _glauert_vi(vh, v, climb_mps)
            rotor = self.induced_factor * thrust * vi + w * climb_mps
        else:
            level = self.induced_factor * thrust * _glauert_vi(vh, v, 0.0)
            rotor = level * _descent_factor(climb_mps / vh)
        mu = v / self.tip_speed_mps
        profile = self.profile_power_w * (1.0 + 4.65 * mu * mu)
        parasite = 0.5 * AIR_DENSITY * self.body_cd_area_m2 * v ** 3
        return max(rotor, 0.0) + profile + parasite

    def power_w(self, airspeed_mps: float, climb_mps: float) -> float:
        """Electrical power drawn in flight at `airspeed_mps`, climbing at `climb_mps`."""
        return self.shaft_power_w(airspeed_mps, climb_mps) / self.efficiency + self.avionics_w


def _glauert_vi(vh: float, v: float, climb: float) -> float:
    """Induced velocity solving vi = vh^2 / sqrt(v^2 + (climb + vi)^2), vi > 0 (Newton)."""
    vi = vh
    for _ in range(30):
        root = math.sqrt(v * v + (climb + vi) ** 2)
        f = vi * root - vh * vh
        df = root + vi * (climb + vi) / root
        step = f / df
        vi = max(vi - step, 1e-6)
        if abs(step) < 1e-9:
            break
    return vi


def _descent_factor(x: float) -> float:
    """Rotor power in axial descent over hover power, x = descent rate / vh (negative).

    Johnson's fit of the induced velocity in the vortex-ring state,
    vi/vh = 1.15 - 1.125 x - 1.372 x^2 - 1.718 x^3 - 0.655 x^4 for -2 <= x <= 0,
    then P = T (Vc + vi) against the hover's 1.15 T vh.
    """
    x = max(x, -2.0)
    vi = 1.15 - 1.125 * x - 1.372 * x ** 2 - 1.718 * x ** 3 - 0.655 * x ** 4
    return max((x + vi) / 1.15, 0.2)


ARDUCOPTER_SITL_QUAD = Airframe(
    name="arducopter-sitl-quad",
    mass_kg=3.0, rotor_count=4, rotor_diameter_m=0.35,
    # D(15.08) = W tan 45 and D(10.3) = W tan 30 (SIM_Frame.cpp's fit, the SITL's cruise)
    body_cd_area_m2=0.1032, rotor_drag_n_per_mps=0.998,
    induced_factor=1.15, profile_power_w=63.0, tip_speed_mps=120.0, efficiency=0.72,
    avionics_w=0.0,
    cells=3, cell_full_v=4.2, cell_empty_v=3.5, capacity_mah=3300.0, fixed_voltage_v=12.6,
)

IRIS_QUAD = Airframe(
    name="iris-class-quad",
    mass_kg=1.5, rotor_count=4, rotor_diameter_m=0.254,
    body_cd_area_m2=0.04, rotor_drag_n_per_mps=0.3,
    induced_factor=1.15, profile_power_w=25.0, tip_speed_mps=76.0, efficiency=0.70,
    avionics_w=3.0,
    cells=4, cell_full_v=4.05, cell_empty_v=3.6, capacity_mah=3700.0,
)

AIRFRAMES = {"ardupilot": ARDUCOPTER_SITL_QUAD, "px4": IRIS_QUAD}

__all__ = ["Airframe", "ARDUCOPTER_SITL_QUAD", "IRIS_QUAD", "AIRFRAMES", "G", "AIR_DENSITY"]
