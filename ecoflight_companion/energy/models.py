"""The two energy models behind one interface: segment and path energy, power.

`EnergyModel` is the interface and the logic the models share; `PaperModel`
(``paper``) is the seed paper's equations as written, `RotorcraftModel`
(``rotorcraft``, the default) a multirotor power model in watts. The conventions
both keep (frames, wind, ground speed held along the path, speed changes at the
vertices) are the package's: see `ecoflight_companion.energy`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Literal

import numpy as np
from numba import njit

from ecoflight_companion.energy.profile import DroneProfile, default_profile
from ecoflight_companion.energy.wind import Wind, as_wind
from ecoflight_companion.errors import InputError


def _as_points(points_m: np.ndarray | Sequence, what: str) -> np.ndarray:
    array = np.asarray(points_m, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or not np.all(np.isfinite(array)):
        raise InputError(f"{what} must be finite (x, y, z) points in metres, shape [N, 3].")
    return array


def _path_points(waypoints_m: np.ndarray | Sequence) -> np.ndarray:
    """A flight's waypoints as float64 [N, 3], N >= 2 (InputError otherwise)."""
    points = _as_points(waypoints_m, "Waypoints")
    if len(points) < 2:
        raise InputError(f"A path needs at least 2 waypoints, got {len(points)}.")
    return points


def _check_speed(speed_mps: np.ndarray) -> np.ndarray:
    speed = np.asarray(speed_mps, dtype=np.float64)
    if not np.all(np.isfinite(speed)) or np.any(speed <= 0):
        raise InputError(f"Cruise speed {speed_mps!r} m/s, expected a number > 0.")
    return speed


class EnergyModel(ABC):
    """The interface of every energy model; the shared path and table logic.

    A subclass supplies `_segments` (energy, duration and ground velocity of
    straight segments, vectorised) and `_speed_change_energy_j` (the cost of
    changing ground velocity at a vertex).
    """

    name: str
    #: What the model's cost counts. Only a model whose cost is an energy (J) may be
    #: shown as Wh or as a share of the battery.
    cost_unit: str = "J"

    def __init__(self, profile: DroneProfile | None = None) -> None:
        self.profile = profile if profile is not None else default_profile()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(profile={self.profile.name!r})"

    # -- what a model defines

    @abstractmethod
    def _segments(
        self, delta_m: np.ndarray, wind_en_mps: np.ndarray, speed_mps: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Straight segments at constant speed.

        delta_m [n, 3] displacements, wind_en_mps [n, 2], speed_mps scalar or
        [n]. Returns (energy_j [n], duration_s [n], ground_velocity_mps [n, 3]);
        zero-length segments give zeros.
        """

    @abstractmethod
    def _speed_change_energy_j(self, v_in_mps: np.ndarray, v_out_mps: np.ndarray) -> np.ndarray:
        """Energy of changing ground velocity v_in -> v_out ([n, 3] each) at vertices."""

    # -- the interface

    def segment_energy_j(
        self,
        start_m: Sequence[float],
        end_m: Sequence[float],
        speed_mps: float,
        wind_mps: Wind | Sequence[float] | None = (0.0, 0.0),
    ) -> float:
        """Energy (J) of flying the straight segment start_m -> end_m at constant speed.

        Parameters
        ----------
        start_m, end_m : (x, y, z) in metres, local ENU
        speed_mps : cruise speed over the ground, m/s (> 0)
        wind_mps : `Wind` or (east, north) m/s; taken at the segment's mid height

        Returns
        -------
        float : joules; no speed change at either end.

        Example
        -------
        >>> model = energy_model("rotorcraft")
        >>> model.segment_energy_j((0, 0, 10), (100, 0, 10), 8.0) > 0
        True
        """
        energy, _, _ = self._one_segment(start_m, end_m, speed_mps, wind_mps)
        return float(energy[0])

    def segment_duration_s(
        self,
        start_m: Sequence[float],
        end_m: Sequence[float],
        speed_mps: float,
        wind_mps: Wind | Sequence[float] | None = (0.0, 0.0),
    ) -> float:
        """Time (s) the segment takes at this cruise speed (after rate limits)."""
        _, duration, _ = self._one_segment(start_m, end_m, speed_mps, wind_mps)
        return float(duration[0])

    def _one_segment(self, start_m, end_m, speed_mps, wind_mps):
        points = _as_points([start_m, end_m], "A segment's start and end")
        delta = points[1:] - points[:1]
        wind = as_wind(wind_mps).at(points[:1, 2] + 0.5 * delta[:, 2])
        return self._segments(delta, wind, _check_speed(speed_mps))

    def _path(self, waypoints_m, speed_mps, wind):
        """Segments of a polyline with zero-length legs dropped, and its vertex costs."""
        points = _path_points(waypoints_m)
        speeds = np.asarray(speed_mps, dtype=np.float64)
        if speeds.ndim == 0:
            speeds = np.full(len(points) - 1, speeds)
        elif speeds.shape != (len(points) - 1,):
            raise InputError(
                f"Path speeds: {speeds.size} given for {len(points) - 1} legs; expected one "
                "speed, or one per leg."
            )
        speeds = _check_speed(speeds)
        keep, delta, wind_en = self._legs(points, wind)
        energy, duration, velocity = self._segments(delta, wind_en, speeds[keep])
        return energy, duration, self._vertex_changes(velocity[None])[0]

    @staticmethod
    def _legs(points: np.ndarray, wind) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(kept, delta [n, 3], wind [n, 2]) of a polyline's legs, zero-length ones dropped
        (kept: bool [N - 1], which legs remain), the wind at each leg's mid height."""
        delta = np.diff(points, axis=0)
        keep = np.any(delta != 0.0, axis=1)
        delta, starts = delta[keep], points[:-1][keep]
        return keep, delta, as_wind(wind).at(starts[:, 2] + 0.5 * delta[:, 2])

    def _vertex_changes(self, velocity: np.ndarray) -> np.ndarray:
        """Speed-change energies [k, n + 1] of k flights of n legs each (velocity [k, n, 3]):
        from rest into the first leg, corner by corner, and to rest after the last."""
        rest = np.zeros((velocity.shape[0], 1, 3))
        v_in = np.concatenate([rest, velocity], axis=1).reshape(-1, 3)
        v_out = np.concatenate([velocity, rest], axis=1).reshape(-1, 3)
        return self._speed_change_energy_j(v_in, v_out).reshape(velocity.shape[0], -1)

    def path_energies_j(self, waypoints_m: np.ndarray, speeds_mps: Sequence[float],
                        wind: Wind | Sequence[float] | None = None) -> np.ndarray:
        """`path_energy_j` of one polyline at each of several cruise speeds, in one call.

        Returns
        -------
        float64 [k] for k speeds (m/s; one speed for every leg of a flight)
        """
        points = _path_points(waypoints_m)
        speeds = _check_speed(np.asarray(speeds_mps, dtype=np.float64).reshape(-1))
        _, delta, wind_en = self._legs(points, wind)
        k, n = len(speeds), len(delta)
        energy, _, velocity = self._segments(np.tile(delta, (k, 1)), np.tile(wind_en, (k, 1)),
                                             np.repeat(speeds, n))
        changes = self._vertex_changes(velocity.reshape(k, n, 3))
        return energy.reshape(k, n).sum(axis=1) + changes.sum(axis=1)

    def path_energy_j(
        self,
        waypoints_m: np.ndarray,
        speed_mps: float | Sequence[float],
        wind: Wind | Sequence[float] | None = None,
    ) -> float:
        """Energy (J) of the flown mission along a polyline.

        Parameters
        ----------
        waypoints_m : float [N, 3], local ENU metres, N >= 2
        speed_mps : one cruise speed, or one per leg ([N-1]), m/s over the ground
        wind : `Wind` or (east, north) m/s

        Returns
        -------
        float : sum of the legs' `segment_energy_j` plus the speed-change
        energy at every vertex: from rest into the first leg, at each corner
        or speed change, and to rest after the last leg (what each model
        charges for a change is documented on the model).
        """
        energy, _, changes = self._path(waypoints_m, speed_mps, wind)
        return float(energy.sum() + changes.sum())

    def path_duration_s(
        self,
        waypoints_m: np.ndarray,
        speed_mps: float | Sequence[float],
        wind: Wind | Sequence[float] | None = None,
    ) -> float:
        """Flight time (s) along a polyline: the sum of the legs' durations."""
        _, duration, _ = self._path(waypoints_m, speed_mps, wind)
        return float(duration.sum())

    def segments_energy_j(
        self, delta_m: np.ndarray, wind_en_mps: np.ndarray, speed_mps: float | np.ndarray
    ) -> np.ndarray:
        """Energy (J) of straight constant-speed segments, vectorised; no speed changes.

        Parameters
        ----------
        delta_m : float [n, 3], each segment's displacement (east, north, up), metres
        wind_en_mps : float [n, 2], the wind (east, north) on each segment, m/s
        speed_mps : cruise speed over the ground, m/s; one, or one per segment

        Returns
        -------
        float64 [n]; zero-length segments cost 0.

        Example
        -------
        >>> model = energy_model("rotorcraft")
        >>> energy = model.segments_energy_j(np.array([[10.0, 0, 0], [20.0, 0, 0]]),
        ...                                  np.zeros((2, 2)), 8.0)
        >>> bool(abs(energy[1] - 2 * energy[0]) < 1e-9 * energy[1])
        True
        """
        delta = np.asarray(delta_m, dtype=np.float64).reshape(-1, 3)
        wind = np.asarray(wind_en_mps, dtype=np.float64).reshape(-1, 2)
        energy, _, _ = self._segments(delta, wind, _check_speed(speed_mps))
        return energy

    def level_energy_per_m(
        self, speed_mps: float | np.ndarray, wind_en_mps: Sequence[float], heading_deg: float
    ) -> np.ndarray:
        """Energy per metre of level ground track (J/m) at speed(s), vectorised over speed.

        heading_deg is the compass direction of the track (0 north, 90 east).
        """
        speed = _check_speed(np.atleast_1d(np.asarray(speed_mps, float)))
        heading = math.radians(heading_deg)
        delta = np.tile([math.sin(heading), math.cos(heading), 0.0], (len(speed), 1))
        wind = np.tile(np.asarray(wind_en_mps, float), (len(speed), 1))
        energy, _, _ = self._segments(delta, wind, speed)
        return energy

    def level_power_w(self, speed_mps: float | np.ndarray) -> np.ndarray:
        """Mean power (J/s) of level flight in calm air at speed(s), vectorised."""
        speed = np.atleast_1d(np.asarray(speed_mps, float))
        return self.level_energy_per_m(speed, (0.0, 0.0), 0.0) * speed


class PaperModel(EnergyModel):
    """The seed paper's energy model, as written.

    Per straight segment of length d (3-D, m) flown at speed v (m/s, along the
    segment, so t = d / v):

    - hover term  E_h = m * g * t. Dimensionally this is an impulse (N*s), not
      an energy; we keep it and call the sum "joules", as the paper does, to
      reproduce its figures.
    - drag term   E_d = F_d * d with F_d = 1/2 * Cd * A * rho * v_air^2, where
      v_air = |ground velocity - wind| (3-D, the paper's drag acts along the
      air velocity).
    - climb term  W = m * g * dz for dz > 0. The paper's work term
      W = F_net . d is ambiguous (its thrust and drag parts are already E_a and
      E_d); we keep only its gravity part, the work against gravity, and only
      when climbing: a descent gets no credit, so it costs E_h + E_d > 0 and
      less than the same climb.

    Speed changes: E_a = 1/2 * m * (v_new^2 - v_old^2) where the scalar speed
    rises (from rest into the first leg, or to a faster leg); decelerations
    cost nothing and refund nothing, since summing the signed term over a
    flight that starts and ends at rest would give zero. Corners at constant
    speed cost nothing (the paper's speeds are scalars).
    """

    name = "paper"
    #: Its hover term is an impulse (N*s) added to energies (J): a score, not joules.
    cost_unit = "paper units (N*s + J)"

    def _segments(self, delta_m, wind_en_mps, speed_mps):
        p = self.profile
        length = np.linalg.norm(delta_m, axis=1)
        duration = length / speed_mps
        with np.errstate(invalid="ignore", divide="ignore"):
            unit = np.where(length[:, None] > 0, delta_m / length[:, None], 0.0)
        velocity = unit * np.reshape(speed_mps, (-1, 1))
        air = velocity.copy()
        air[:, :2] -= wind_en_mps
        drag_n = 0.5 * p.drag_coefficient * p.frontal_area_m2 * p.air_density_kg_m3 * np.sum(
            air**2, axis=1
        )
        energy = (
            p.weight_n * duration
            + np.where(length > 0, drag_n * length, 0.0)
            + p.weight_n * np.maximum(delta_m[:, 2], 0.0)
        )
        return energy, duration, velocity

    def _speed_change_energy_j(self, v_in_mps, v_out_mps):
        gain = np.sum(v_out_mps**2, axis=1) - np.sum(v_in_mps**2, axis=1)
        return 0.5 * self.profile.mass_kg * np.maximum(gain, 0.0)


#: Leishman (2006) ch. 2, the empirical curve through measured axial inflow in the vortex-ring
#: and turbulent-wake states: v_i / v0 as a polynomial in x = v_z / v0 for -2 <= x <= 0
#: (coefficients kappa, k1 .. k4).
_VORTEX_RING_FIT = (1.15, -1.125, -1.372, -1.718, -0.655)
#: Newton steps for the inflow at most; it stops after a step below _INFLOW_TOLERANCE of the
#: inflow (from its start that takes at most 5 within the shipped profiles' climb limits).
_INFLOW_ITERATIONS = 12
_INFLOW_TOLERANCE = 1e-9


# The rotorcraft's power curve, compiled, element by element (a few hundred small numpy
# operations cost 0.1 ms a call, 15 % of a plan), the constants from `RotorcraftModel`
# (`_constants`). The operations are those of the formulas in numpy, in the same order.
_BLADE, _TIP2, _INDUCED, _V0, _V0_2, _V0_4, _PARASITE, _WEIGHT, _GAIN, _CLIMB = range(10)


def _flat_speeds(airspeed_mps, climb_mps) -> tuple[np.ndarray, np.ndarray, tuple]:
    """The air and climb speeds broadcast, as flat float64 arrays, and their shape."""
    v, vz = np.broadcast_arrays(np.asarray(airspeed_mps, dtype=np.float64),
                                np.asarray(climb_mps, dtype=np.float64))
    return np.ascontiguousarray(v).reshape(-1), np.ascontiguousarray(vz).reshape(-1), v.shape


@njit(cache=True)
def _level_inflow_mps(v, c):
    """Glauert's inflow at v_z = 0: v0 sqrt(sqrt(1 + r^2) - r), r = V^2 / (2 v0^2)."""
    ratio = v * v / (2 * c[_V0_2])
    return c[_V0] / math.sqrt(math.sqrt(1 + ratio * ratio) + ratio)  # without cancellation


@njit(cache=True)
def _inflow_mps(v, vz, c):
    """`RotorcraftModel.induced_velocity_mps` of each (v, vz); Newton's steps are taken for
    all at once until every one's is below the tolerance."""
    v0 = c[_V0]
    lam = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        level = _level_inflow_mps(v[i], c)
        if abs(vz[i]) <= v0:
            lam[i] = level - vz[i] * (level * level) / (v[i] * v[i] + 2 * (level * level))
        elif vz[i] > 0:
            lam[i] = min(math.sqrt(0.25 * (vz[i] * vz[i]) + c[_V0_2]) - 0.5 * vz[i], level)
        else:
            lam[i] = v0 - vz[i]
    for _ in range(_INFLOW_ITERATIONS):
        converged = True
        for i in range(v.shape[0]):
            through = vz[i] + lam[i]
            speed2 = v[i] * v[i] + through * through
            step = (lam[i] * lam[i] * speed2 - c[_V0_4]) / max(
                2 * lam[i] * (speed2 + lam[i] * through), 1e-12)
            lam[i] = lam[i] - step
            # Quadratic convergence: after a step of 1e-9 the error is ~1e-18 of v_i.
            converged = converged and abs(step) <= _INFLOW_TOLERANCE * lam[i]
        if converged:
            break
    return lam


@njit(cache=True)
def _vertical_power_w(v, vz, c):
    """`RotorcraftModel.vertical_power_w` of each (v, vz)."""
    power = np.zeros(v.shape[0])
    moving = np.flatnonzero(vz != 0.0)  # level flight, most of a path: nothing to solve
    if moving.shape[0] == 0:
        return power
    v, vz = v[moving], vz[moving]
    inflow = _inflow_mps(v, vz, c)
    weight, v0 = c[_WEIGHT], c[_V0]
    for i in range(v.shape[0]):
        extra = weight * vz[i] + c[_GAIN] * weight * (inflow[i] - _level_inflow_mps(v[i], c))
        if vz[i] < 0:  # blend in the vortex-ring fit, fading with forward speed
            x = vz[i] / v0
            ring = 0.0
            for coefficient in _VORTEX_RING_FIT[::-1]:  # Horner, highest power first
                ring = ring * x + coefficient
            windmill = -0.5 * x - math.sqrt(max(0.25 * (x * x) - 1.0, 0.0))
            axial_inflow = v0 * (ring / _VORTEX_RING_FIT[0] if x >= -2.0 else windmill)
            # the measured curve is a real rotor's already: no (1 + k) on it
            empirical = weight * (vz[i] + axial_inflow - v0)
            blend = min(max(1.0 - v[i] / v0, 0.0), 1.0)
            extra = blend * empirical + (1 - blend) * extra
        power[moving[i]] = c[_CLIMB] * extra
    return power


@njit(cache=True)
def _shaft_power_w(v, vz, cubes, c):
    """`RotorcraftModel.mechanical_power_w` of each (v, vz): level flight (blade profile,
    induced, parasite, with `cubes` = v**3) plus the vertical speed's, never below the blade
    profile's."""
    vertical = _vertical_power_w(v, vz, c)
    power = np.empty(v.shape[0])
    for i in range(v.shape[0]):
        blade = c[_BLADE] * (1 + 3 * (v[i] * v[i]) / c[_TIP2])
        induced = c[_INDUCED] * _level_inflow_mps(v[i], c) / c[_V0]
        level = blade + induced + c[_PARASITE] * cubes[i]
        power[i] = max(level + vertical[i], blade)
    return power


class RotorcraftModel(EnergyModel):
    """Multirotor power model in watts; energy = electrical power x time.

    Level flight at horizontal air speed V (Zeng, Xu & Zhang 2019, "Energy
    minimization for wireless communication with rotary-wing UAV", IEEE
    Trans. Wireless Commun. 18(4), eq. 12), summed over the rotors::

        P_level(V) = P0 (1 + 3 V^2 / U_tip^2)                          blade profile
                   + Pi sqrt(sqrt(1 + V^4 / (4 v0^4)) - V^2 / (2 v0^2))  induced
                   + 1/2 Cd A rho V^3                                  parasite

    with, from the profile (n rotors of radius R, solidity s, angular speed
    Omega, profile drag coefficient delta, induced correction k, W = m g):
    U_tip = Omega R, P0 = n * delta/8 * rho * s * pi R^2 * U_tip^3,
    A_disc = n pi R^2, v0 = sqrt(W / (2 rho A_disc)) (hover induced velocity),
    Pi = (1 + k) W v0. Zeng's fuselage term 1/2 d0 rho s A V^3 is written
    with the equivalent flat-plate area d0 s A = Cd * frontal area, shared
    with the paper model.

    Vertical speed v_z (up > 0) changes the induced power, by momentum theory
    (Leishman, Principles of Helicopter Aerodynamics, 2nd ed., 2006, ch. 2.13-2.14
    and ch. 5 for forward flight): the rotors' inflow v_i solves Glauert's
    relation v_i = v0^2 / sqrt(V^2 + (v_z + v_i)^2) (at v_z = 0 it is the level
    induced velocity above), and induced plus climb power is
    T (v_z + v_i) with T = W. In hover that is the axial climb
    P = T (v_z / 2 + sqrt(v_z^2 / 4 + v0^2)): a slow climb costs about T v_z / 2
    more than hover, not W v_z, and a fast forward climb tends to W v_z. The
    extra vertical power over level flight at the same V is therefore::

        dP = c [W v_z + (1 + k) W (v_i(V, v_z) - v_i(V, 0))]

    with c = `climb_power_factor` (1 = momentum theory; a profile fitted from a
    log takes what the vehicle shows). In descent momentum theory fails in the
    vortex-ring state (-2 v0 < v_z < 0, little forward speed): there the
    inflow is Leishman's empirical fit to measured rotors (ch. 2:
    v_i / v0 = kappa + k1 x + k2 x^2 + k3 x^3 + k4 x^4, x = v_z / v0, kappa
    1.15, k1 -1.125, k2 -1.372, k3 -1.718, k4 -0.655, divided by kappa so that
    it is 1 in hover; a measured rotor's, so without the (1 + k) above: power
    falls only slowly from hover as a descent begins), and below
    -2 v0 (windmill brake) momentum theory again, v_i = -v_z / 2 -
    sqrt(v_z^2 / 4 - v0^2). The ring state fades with forward speed; we blend
    the empirical and the Glauert figures linearly from V = 0 to V = v0 (an
    assumption, not a measured law). The mechanical power never falls below
    the blade-profile power (the rotors keep turning; nothing is regenerated).
    Electrical power = mechanical / electrical_efficiency.

    Segment timing (what PX4 and ArduPilot do: horizontal and vertical speed
    limits are separate): a segment with horizontal length d_h and rise dz
    takes t = max(d_h / v, dz / max_climb_mps if dz > 0, -dz / max_descent_mps
    if dz < 0); its horizontal ground speed is d_h / t (v unless the rate
    limit stretched it) and its vertical speed dz / t.

    Speed changes at vertices (`path_energy_j`): the drone keeps the part of
    its incoming velocity that lies along the outgoing leg (clipped to
    [0, |v_out|]) and must build the rest: 1/2 m (|v_out|^2 - v_kept^2) /
    efficiency. So starting from rest or a right-angle or reversing turn costs
    1/2 m v^2, a straight continuation nothing, and stopping nothing (braking
    is done by drag and tilt; nothing is recovered).
    """

    name = "rotorcraft"

    def __init__(self, profile: DroneProfile | None = None) -> None:
        super().__init__(profile)
        p = self.profile
        rho = p.air_density_kg_m3
        disc_m2 = p.rotor_count * math.pi * p.rotor_radius_m**2
        self.tip_speed_mps = p.rotor_speed_rad_s * p.rotor_radius_m
        self.blade_power_w = (
            p.rotor_count * p.profile_drag_coefficient / 8 * rho * p.blade_solidity
            * math.pi * p.rotor_radius_m**2 * self.tip_speed_mps**3
        )
        self.hover_induced_velocity_mps = math.sqrt(p.weight_n / (2 * rho * disc_m2))
        self.induced_power_w = (1 + p.induced_power_factor) * p.weight_n * (
            self.hover_induced_velocity_mps
        )
        self._parasite = 0.5 * p.drag_coefficient * p.frontal_area_m2 * rho
        v0 = self.hover_induced_velocity_mps
        self._constants = np.array([
            self.blade_power_w, self.tip_speed_mps**2, self.induced_power_w, v0, v0**2, v0**4,
            self._parasite, p.weight_n, 1 + p.induced_power_factor, p.climb_power_factor])

    def mechanical_power_w(
        self, airspeed_mps: float | np.ndarray, climb_mps: float | np.ndarray = 0.0
    ) -> np.ndarray:
        """Shaft power (W) at horizontal air speed and vertical speed (up > 0)."""
        v, vz, shape = _flat_speeds(airspeed_mps, climb_mps)
        # V^3 by numpy's power (its SIMD one differs from libm's in the last bit now and
        # then), so that a machine's flights are those of the all-numpy model before it
        return _shaft_power_w(v, vz, v**3, self._constants).reshape(shape)

    def induced_velocity_mps(self, airspeed_mps: np.ndarray, climb_mps: np.ndarray) -> np.ndarray:
        """The momentum-theory inflow v_i (m/s): the root of Glauert's relation (class doc).

        The largest root, the rotor's normal working state, by Newton's method on
        f = v_i^2 (V^2 + (v_z + v_i)^2) - v0^4 until a step is below 1e-9 of v_i.
        For |v_z| <= v0 it starts on the tangent of v_i(v_z) at level flight (the
        closed form v_L, slope -v_L^2 / (V^2 + 2 v_L^2)): within a few steps of
        the root. Faster it starts above the root, where f >= 0 and the
        iteration falls monotonically onto the root: climbing, at the lower of
        v_L and the axial inflow -v_z / 2 + sqrt(v_z^2 / 4 + v0^2) (the root at
        V = 0); descending, at v0 - v_z.
        """
        v, vz, shape = _flat_speeds(airspeed_mps, climb_mps)
        return _inflow_mps(v, vz, self._constants).reshape(shape)

    def vertical_power_w(self, airspeed_mps: np.ndarray, climb_mps: np.ndarray) -> np.ndarray:
        """Shaft power (W) that a vertical speed adds to level flight at the same air speed.

        Zero at v_z = 0; momentum theory in climb, the empirical vortex-ring
        fit in slow descent (class docstring), scaled by climb_power_factor.
        """
        v, vz, shape = _flat_speeds(airspeed_mps, climb_mps)
        return _vertical_power_w(v, vz, self._constants).reshape(shape)

    def power_w(
        self, airspeed_mps: float | np.ndarray, climb_mps: float | np.ndarray = 0.0
    ) -> float | np.ndarray:
        """Electrical power (W) drawn from the battery; float for scalar inputs.

        Example
        -------
        >>> model = RotorcraftModel(default_profile())
        >>> 130 < model.power_w(0.0, 0.0) < 220
        True
        """
        power = (self.mechanical_power_w(airspeed_mps, climb_mps)
                 / self.profile.electrical_efficiency)
        return float(power) if power.ndim == 0 else power

    def hover_power_w(self) -> float:
        """Electrical power (W) to hover in still air."""
        return float(self.power_w(0.0, 0.0))

    def _segments(self, delta_m, wind_en_mps, speed_mps):
        p = self.profile
        horizontal = np.hypot(delta_m[:, 0], delta_m[:, 1])
        dz = delta_m[:, 2]
        duration = np.maximum.reduce([
            horizontal / speed_mps,
            np.maximum(dz, 0.0) / p.max_climb_mps,
            np.maximum(-dz, 0.0) / p.max_descent_mps,
        ])
        moving = duration > 0
        safe = np.where(moving, duration, 1.0)
        velocity = np.where(moving[:, None], delta_m / safe[:, None], 0.0)
        air = velocity[:, :2] - wind_en_mps
        airspeed = np.hypot(air[:, 0], air[:, 1])
        power = self.mechanical_power_w(airspeed, velocity[:, 2]) / p.electrical_efficiency
        return np.where(moving, power * duration, 0.0), duration, velocity

    def _speed_change_energy_j(self, v_in_mps, v_out_mps):
        speed_out = np.sqrt(np.sum(v_out_mps * v_out_mps, axis=1))
        # the projection of v_in on v_out; nothing kept where v_out is zero (no division)
        along = np.sum(v_in_mps * v_out_mps, axis=1) / np.where(speed_out > 0, speed_out, np.inf)
        kept = np.minimum(np.maximum(along, 0.0), speed_out)
        return 0.5 * self.profile.mass_kg * (speed_out**2 - kept**2) / (
            self.profile.electrical_efficiency
        )


MODELS: dict[str, type[EnergyModel]] = {"paper": PaperModel, "rotorcraft": RotorcraftModel}


def energy_model(
    name: Literal["paper", "rotorcraft"] = "rotorcraft", profile: DroneProfile | None = None
) -> EnergyModel:
    """The energy model called `name` for `profile` (default: the shipped Iris profile).

    Raises
    ------
    InputError
        Unknown model name.
    """
    if name not in MODELS:
        raise InputError(f"Energy model {name!r} is unknown; expected one of {', '.join(MODELS)}.")
    return MODELS[name](profile)
