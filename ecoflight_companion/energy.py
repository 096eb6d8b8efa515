"""Energy of flight: drone profiles, wind, two energy models, cruise speeds, battery check.

Two models share one interface (`EnergyModel`):

``paper``
    The seed paper's equations as written (hover term, drag, acceleration,
    climb work), used to reproduce the paper. See `PaperModel`.
``rotorcraft`` (the default)
    A physically consistent multirotor power model in watts (Zeng, Xu and
    Zhang 2019, plus climb power, partial recovery in descent, rate limits and
    an electrical efficiency). See `RotorcraftModel`.

Conventions shared by both:

- Frames: local ENU metres (x east, y north, z up). Wind is the (east, north)
  velocity of the air in m/s, the way the air moves (not the meteorological
  "from" direction).
- The drone holds its commanded speed over the ground along the path (that is
  what PX4 and ArduPilot missions do); the air velocity the airframe sees is
  ground velocity minus wind.
- Wind for a segment is taken at the height of the segment's midpoint.
- A segment is flown at constant speed; `segment_energy_j` has no speed
  change at its ends. `path_energy_j` adds the speed changes of a flown
  mission: accelerate from rest, change at corners, stop at the end.
"""

from __future__ import annotations

import math
import numbers
import tomllib
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.optimize import minimize_scalar

from ecoflight_companion.errors import InputError, InsufficientBattery, ProfileError
from ecoflight_companion.lattice import move_vectors_m

#: Standard gravity, m/s^2 (CGPM 1901).
G_MPS2 = 9.80665


# --------------------------------------------------------------------------- profile


@dataclass(frozen=True)
class _Field:
    """How one profile field is checked: kind, bounds, what it means, what is physical."""

    kind: type
    low: float | None  # exclusive lower bound unless low_inclusive
    high: float | None  # inclusive upper bound
    meaning: str
    low_inclusive: bool = False
    #: (low, high), inclusive: what any multirotor has (numbers outside it are refused
    #: even where the bounds above allow them: a 1e300 kg drone is not a drone).
    physical: tuple[float, float] | None = None


# Physical ranges span every multirotor from a 5 g micro quad to a 1 t passenger drone
# (EHang 216: 650 kg, 16 rotors of 0.8 m; racing quads: 70 m/s; air at 15 km: 0.19 kg/m^3).
_FIELDS: dict[str, _Field] = {
    "name": _Field(str, None, None, "the profile's name, a non-empty string"),
    "mass_kg": _Field(float, 0.0, None, "take-off mass in kilograms",
                      physical=(0.005, 1000.0)),
    "rotor_count": _Field(int, 0, None, "number of rotors, a whole number", physical=(1, 64)),
    "rotor_radius_m": _Field(float, 0.0, None, "rotor (propeller) radius in metres",
                             physical=(0.005, 10.0)),
    "blade_solidity": _Field(float, 0.0, 1.0, "rotor solidity: blade area over disc area",
                             physical=(0.001, 1.0)),
    "rotor_speed_rad_s": _Field(float, 0.0, None, "rotor angular speed in hover, rad/s",
                                physical=(1.0, 20_000.0)),
    "profile_drag_coefficient": _Field(float, 0.0, None, "blade profile drag coefficient",
                                       physical=(1e-4, 1.0)),
    "induced_power_factor": _Field(
        float, 0.0, None, "induced power correction k (>= 0)", low_inclusive=True,
        physical=(0.0, 1.0),
    ),
    "drag_coefficient": _Field(float, 0.0, None, "airframe drag coefficient Cd",
                               physical=(0.01, 3.0)),
    "frontal_area_m2": _Field(float, 0.0, None, "airframe frontal area in square metres",
                              physical=(1e-4, 100.0)),
    "air_density_kg_m3": _Field(float, 0.0, None, "air density in kg/m^3",
                                physical=(0.1, 2.0)),
    "electrical_efficiency": _Field(float, 0.0, 1.0, "battery-to-shaft efficiency in (0, 1]",
                                    physical=(0.05, 1.0)),
    "climb_power_factor": _Field(
        float, 0.0, 3.0, "scale on the momentum-theory climb and descent power (1 = theory)",
        physical=(0.05, 3.0),
    ),
    "battery_capacity_wh": _Field(float, 0.0, None, "battery capacity in watt-hours",
                                  physical=(0.1, 100_000.0)),
    "min_speed_mps": _Field(float, 0.0, None, "lowest cruise speed in m/s",
                            physical=(0.05, 150.0)),
    "max_speed_mps": _Field(float, 0.0, None, "highest cruise speed in m/s",
                            physical=(0.1, 150.0)),
    "max_climb_mps": _Field(float, 0.0, None, "highest climb rate in m/s",
                            physical=(0.05, 50.0)),
    "max_descent_mps": _Field(float, 0.0, None, "highest descent rate in m/s",
                              physical=(0.05, 50.0)),
}

#: Speed of sound in air at 15 degrees C, m/s: a rotor whose tip reaches it does not work.
_SPEED_OF_SOUND_MPS = 340.3
#: Largest profile file read, bytes (the shipped ones are under 4 KiB).
MAX_PROFILE_BYTES = 64 * 1024


def _shown(value: object) -> str:
    """A bad value for a message: its repr, cut to 60 characters."""
    try:
        text = repr(value)
    except ValueError:  # an integer past Python's 4300-digit conversion limit
        text = "<an integer of more than 4300 digits>"
    return text if len(text) <= 60 else f"{text[:40]}... ({len(text)} characters)"


def _checked(values: dict, source: str) -> dict:
    """Check raw profile values field by field; return them as float/int/str.

    Raises `ProfileError` naming `source` and the first bad field.
    """
    for key in values:
        if key not in _FIELDS:
            raise ProfileError(
                f"{source}: unknown field {key!r} (known fields: {', '.join(_FIELDS)})."
            )
    out: dict = {}
    for key, spec in _FIELDS.items():
        if key not in values:
            raise ProfileError(f"{source}: field {key!r} is missing (expected {spec.meaning}).")
        value = values[key]
        if spec.kind is str:
            if not isinstance(value, str) or not value.strip() or len(value) > 100:
                raise ProfileError(f"{source}: field {key!r} = {_shown(value)}, expected "
                                   f"{spec.meaning} of at most 100 characters.")
            out[key] = value
            continue
        # bool is an int in Python, but `true` is not a mass
        numeric = isinstance(value, int | float) and not isinstance(value, bool)
        try:
            # A 401-digit integer is a Python int, but no float: not a finite number.
            number = float(value) if numeric else math.nan
        except OverflowError:
            number = math.nan
        if spec.kind is int and numeric and math.isfinite(number) and number != int(value):
            numeric = False
        if not numeric or not math.isfinite(number):
            raise ProfileError(
                f"{source}: field {key!r} = {_shown(value)} is not a finite number "
                f"(expected {spec.meaning})."
            )
        shown_value, value = _shown(value), number
        too_low = spec.low is not None and (
            value < spec.low if spec.low_inclusive else value <= spec.low
        )
        too_high = spec.high is not None and value > spec.high
        if too_low or too_high:
            bound = (
                f"in {'[' if spec.low_inclusive else '('}{spec.low:g}, {spec.high:g}]"
                if spec.high is not None
                else f"{'>=' if spec.low_inclusive else '>'} {spec.low:g}"
            )
            raise ProfileError(
                f"{source}: field {key!r} = {shown_value}, expected a number {bound} "
                f"({spec.meaning})."
            )
        if spec.physical is not None and not spec.physical[0] <= value <= spec.physical[1]:
            raise ProfileError(
                f"{source}: field {key!r} = {shown_value}, expected a number from "
                f"{spec.physical[0]:g} to {spec.physical[1]:g} ({spec.meaning}), the range of "
                "real multirotors."
            )
        out[key] = int(value) if spec.kind is int else value
    if out["max_speed_mps"] <= out["min_speed_mps"]:
        raise ProfileError(
            f"{source}: field 'max_speed_mps' = {out['max_speed_mps']!r} must exceed "
            f"'min_speed_mps' = {out['min_speed_mps']!r}."
        )
    tip_mps = out["rotor_speed_rad_s"] * out["rotor_radius_m"]
    if tip_mps >= _SPEED_OF_SOUND_MPS:
        raise ProfileError(
            f"{source}: fields 'rotor_speed_rad_s' = {out['rotor_speed_rad_s']!r} and "
            f"'rotor_radius_m' = {out['rotor_radius_m']!r} put the blade tips at "
            f"{tip_mps:.0f} m/s; expected below the speed of sound ({_SPEED_OF_SOUND_MPS:g} m/s)."
        )
    return out


@dataclass(frozen=True)
class DroneProfile:
    """Physical parameters of one vehicle (see profiles/iris.toml for meanings and sources).

    Constructing one checks every field; a bad value raises `ProfileError`.
    """

    name: str
    mass_kg: float
    rotor_count: int
    rotor_radius_m: float
    blade_solidity: float
    rotor_speed_rad_s: float
    profile_drag_coefficient: float
    induced_power_factor: float
    drag_coefficient: float
    frontal_area_m2: float
    air_density_kg_m3: float
    electrical_efficiency: float
    climb_power_factor: float
    battery_capacity_wh: float
    min_speed_mps: float
    max_speed_mps: float
    max_climb_mps: float
    max_descent_mps: float

    def __post_init__(self) -> None:
        _checked(asdict(self), f"Drone profile {self.name!r}")

    @property
    def weight_n(self) -> float:
        """Weight m*g in newtons."""
        return self.mass_kg * G_MPS2


#: Profiles shipped in the package (profiles/NAME.toml), loadable by name.
SHIPPED_PROFILES = ("iris", "arducopter-sitl", "px4-sih")


def shipped_profile_path(name: str) -> Path:
    """The file of a shipped profile (one of SHIPPED_PROFILES)."""
    return Path(str(resources.files("ecoflight_companion") / "profiles" / f"{name}.toml"))


def load_profile(path: str | Path) -> DroneProfile:
    """Load and check a drone profile from a TOML file (flat table of the fields), or a
    shipped one by name (SHIPPED_PROFILES) where no such file exists.

    Raises
    ------
    ProfileError
        The file is missing, larger than MAX_PROFILE_BYTES, not UTF-8 or not
        TOML, or a field is missing, unknown, non-numeric or out of range (its
        physical range included); the message names the file and field.
    """
    path = Path(path)
    if str(path) in SHIPPED_PROFILES and not path.exists():
        path = shipped_profile_path(str(path))
    try:
        with path.open("rb") as handle:
            data = handle.read(MAX_PROFILE_BYTES + 1)
    except OSError as error:
        raise ProfileError(f"Drone profile {path} cannot be read ({error.strerror}).") from None
    if len(data) > MAX_PROFILE_BYTES:
        raise ProfileError(f"Drone profile {path} is larger than {MAX_PROFILE_BYTES // 1024} KiB; "
                           "expected a short TOML table of the profile's fields.")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as error:
        line = data[:error.start].count(b"\n") + 1
        raise ProfileError(f"Drone profile {path} is not UTF-8 text (byte {error.start}, line "
                           f"{line}); expected a TOML file.") from None
    try:
        values = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ProfileError(f"Drone profile {path} is not valid TOML ({error}).") from None
    except (ValueError, RecursionError) as error:
        # tomllib lets these through: an integer past Python's 4300-digit limit, and
        # arrays or inline tables nested past the recursion limit.
        import re

        deep = isinstance(error, RecursionError)
        found = re.search(r"^\s*([\w-]+)\s*=\s*" + (r"[\[{]" if deep else r"[+-]?\d{4000}"),
                          text, re.MULTILINE)
        where = f"field {found.group(1)!r}" if found else "a value"
        what = ("nests arrays or tables too deeply" if deep
                else "is an integer of more than 4300 digits")
        raise ProfileError(f"Drone profile {path}: {where} {what}; expected a number.") from None
    return DroneProfile(**_checked(values, f"Drone profile {path}"))


def default_profile() -> DroneProfile:
    """The shipped profile of an Iris-class quadrotor (profiles/iris.toml)."""
    return load_profile(shipped_profile_path("iris"))


# --------------------------------------------------------------------------- wind


@dataclass(frozen=True)
class Wind:
    """Horizontal wind: a constant vector, or a power law with height.

    ``wind(z) = (east_mps, north_mps) * (z / reference_height_m) ** shear_exponent``
    for z > 0 (and zero at or below the ground when the exponent is > 0);
    exponent 0 means the same wind at every height. z is height above the
    ground in metres (the planner passes z above the map datum, which is the
    same on flat terrain). An exponent of about 1/7 is the classic
    open-terrain value; cities are nearer 0.3.
    """

    east_mps: float = 0.0
    north_mps: float = 0.0
    reference_height_m: float = 10.0
    shear_exponent: float = 0.0

    def __post_init__(self) -> None:
        for key in ("east_mps", "north_mps", "reference_height_m", "shear_exponent"):
            value = getattr(self, key)
            if not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise InputError(f"Wind {key} = {value!r}, expected a finite number.")
        if self.reference_height_m <= 0 or self.shear_exponent < 0:
            raise InputError(
                f"Wind reference_height_m = {self.reference_height_m!r} and shear_exponent = "
                f"{self.shear_exponent!r}, expected a height > 0 and an exponent >= 0."
            )

    @property
    def varies_with_height(self) -> bool:
        """True when the wind differs between heights (a non-zero wind with shear)."""
        return self.shear_exponent != 0.0 and (self.east_mps, self.north_mps) != (0.0, 0.0)

    def at(self, z_m: float | np.ndarray) -> np.ndarray:
        """Wind (east, north) in m/s at height z_m: shape [2] for a scalar, [..., 2] for arrays."""
        z = np.asarray(z_m, dtype=np.float64)
        if self.varies_with_height:
            factor = (np.maximum(z, 0.0) / self.reference_height_m) ** self.shear_exponent
        else:
            factor = np.ones_like(z)
        return np.stack([factor * self.east_mps, factor * self.north_mps], axis=-1)


def as_wind(wind: Wind | Sequence[float] | None) -> Wind:
    """Accept a `Wind`, an (east, north) pair in m/s, or None (calm)."""
    if wind is None:
        return Wind()
    if isinstance(wind, Wind):
        return wind
    try:
        east, north = (float(v) for v in wind)
    except (TypeError, ValueError):
        raise InputError(
            f"Wind {wind!r} is not a Wind or an (east, north) pair of numbers in m/s."
        ) from None
    return Wind(east, north)


# --------------------------------------------------------------------------- models


def _as_points(points_m: np.ndarray | Sequence, what: str) -> np.ndarray:
    array = np.asarray(points_m, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or not np.all(np.isfinite(array)):
        raise InputError(f"{what} must be finite (x, y, z) points in metres, shape [N, 3].")
    return array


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
        points = _as_points(waypoints_m, "Waypoints")
        if len(points) < 2:
            raise InputError(f"A path needs at least 2 waypoints, got {len(points)}.")
        speeds = np.asarray(speed_mps, dtype=np.float64)
        if speeds.ndim == 0:
            speeds = np.full(len(points) - 1, speeds)
        elif speeds.shape != (len(points) - 1,):
            raise InputError(
                f"Path speeds: {speeds.size} given for {len(points) - 1} legs; expected one "
                "speed, or one per leg."
            )
        speeds = _check_speed(speeds)
        delta = np.diff(points, axis=0)
        keep = np.any(delta != 0.0, axis=1)
        delta, speeds, starts = delta[keep], speeds[keep], points[:-1][keep]
        wind_en = as_wind(wind).at(starts[:, 2] + 0.5 * delta[:, 2])
        energy, duration, velocity = self._segments(delta, wind_en, speeds)
        rest = np.zeros((1, 3))
        # from rest into the first leg, corner by corner, and to rest after the last
        v_in = np.concatenate([rest, velocity])
        v_out = np.concatenate([velocity, rest])
        changes = self._speed_change_energy_j(v_in, v_out)
        return energy, duration, changes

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

    def edge_cost_table(
        self,
        resolution_m: float,
        vertical_resolution_m: float,
        speed_mps: float,
        wind: Wind | Sequence[float] | None = None,
        nz: int | None = None,
    ) -> np.ndarray:
        """Energy (J) of each of the 26 lattice moves, in `lattice.MOVES` order.

        Parameters
        ----------
        resolution_m, vertical_resolution_m : cell size, metres
        speed_mps : cruise speed, m/s
        wind : `Wind` or (east, north) m/s
        nz : number of layers; required when the wind varies with height

        Returns
        -------
        float64 [26] when the wind is the same at every height; otherwise
        float64 [nz, 26] where entry [iz, k] is the segment energy of move
        MOVES[k] starting at the centre of layer iz (z = (iz + 0.5) * vres),
        the wind taken at the move's mid height. Every entry is > 0.

        Raises
        ------
        InputError
            Bad resolutions or speed, or a height-varying wind without nz.
        """
        for key, value in (("resolution_m", resolution_m),
                           ("vertical_resolution_m", vertical_resolution_m)):
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise InputError(f"Edge-cost table {key} = {value!r}, expected a number > 0.")
        moves = move_vectors_m(resolution_m, vertical_resolution_m)
        speed = _check_speed(speed_mps)
        wind = as_wind(wind)
        if not wind.varies_with_height:
            energy, _, _ = self._segments(moves, np.tile(wind.at(0.0), (26, 1)), speed)
            return energy
        if not isinstance(nz, int | np.integer) or nz < 1:
            raise InputError(
                f"Edge-cost table nz = {nz!r}: a wind that varies with height needs the "
                "number of layers, an integer >= 1."
            )
        z_start = (np.arange(nz) + 0.5) * vertical_resolution_m
        z_mid = z_start[:, None] + 0.5 * moves[None, :, 2]
        delta = np.broadcast_to(moves, (nz, 26, 3)).reshape(-1, 3)
        energy, _, _ = self._segments(delta, wind.at(z_mid).reshape(-1, 2), speed)
        return energy.reshape(nz, 26)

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


#: Leishman (2006) ch. 2, the empirical curve through measured axial inflow in the
#: vortex-ring and turbulent-wake states: v_i / v0 as a polynomial in x = v_z / v0 for -2 <= x <= 0 (coefficients kappa, k1 .. k4).
_VORTEX_RING_FIT = np.array([1.15, -1.125, -1.372, -1.718, -0.655])
#: Newton steps for the inflow: from its start it converges quadratically within 6-8.
_INFLOW_ITERATIONS = 12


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

    def mechanical_power_w(
        self, airspeed_mps: float | np.ndarray, climb_mps: float | np.ndarray = 0.0
    ) -> np.ndarray:
        """Shaft power (W) at horizontal air speed and vertical speed (up > 0)."""
        v = np.asarray(airspeed_mps, dtype=np.float64)
        vz = np.asarray(climb_mps, dtype=np.float64)
        v0 = self.hover_induced_velocity_mps
        blade = self.blade_power_w * (1 + 3 * v**2 / self.tip_speed_mps**2)
        ratio = v**2 / (2 * v0**2)
        induced = self.induced_power_w * np.sqrt(np.sqrt(1 + ratio**2) - ratio)
        level = blade + induced + self._parasite * v**3
        return np.maximum(level + self.vertical_power_w(v, vz), blade)

    def induced_velocity_mps(self, airspeed_mps: np.ndarray, climb_mps: np.ndarray) -> np.ndarray:
        """The momentum-theory inflow v_i (m/s): the root of Glauert's relation (class doc).

        The largest root, the rotor's normal working state: Newton from
        v0 + max(-v_z, 0), where v_i^2 (V^2 + (v_z + v_i)^2) - v0^4 >= 0 and
        the function is convex and rising, so the iteration falls monotonically
        onto the root.
        """
        v0 = self.hover_induced_velocity_mps
        v, vz = np.broadcast_arrays(np.asarray(airspeed_mps, float), np.asarray(climb_mps, float))
        lam = v0 + np.maximum(-vz, 0.0)
        for _ in range(_INFLOW_ITERATIONS):
            through = vz + lam
            g = lam**2 * (v**2 + through**2) - v0**4
            slope = 2 * lam * (v**2 + through**2) + 2 * lam**2 * through
            lam = lam - g / np.maximum(slope, 1e-12)
        return lam

    def vertical_power_w(self, airspeed_mps: np.ndarray, climb_mps: np.ndarray) -> np.ndarray:
        """Shaft power (W) that a vertical speed adds to level flight at the same air speed.

        Zero at v_z = 0; momentum theory in climb, the empirical vortex-ring
        fit in slow descent (class docstring), scaled by climb_power_factor.
        """
        v = np.asarray(airspeed_mps, dtype=np.float64)
        vz = np.asarray(climb_mps, dtype=np.float64)
        weight, v0 = self.profile.weight_n, self.hover_induced_velocity_mps
        induced_gain = 1 + self.profile.induced_power_factor
        level_inflow = self.induced_velocity_mps(v, np.zeros_like(vz))
        glauert = weight * vz + induced_gain * weight * (self.induced_velocity_mps(v, vz)
                                                          - level_inflow)
        x = np.minimum(vz, 0.0) / v0
        ring = np.polyval(_VORTEX_RING_FIT[::-1], x) / _VORTEX_RING_FIT[0]
        windmill = -0.5 * x - np.sqrt(np.maximum(0.25 * x**2 - 1.0, 0.0))
        axial_inflow = v0 * np.where(x >= -2.0, ring, windmill)
        # the measured curve is a real rotor's already: no (1 + k) on it
        empirical = weight * (vz + axial_inflow - v0)
        blend = np.where(vz < 0, np.clip(1.0 - v / v0, 0.0, 1.0), 0.0)
        return self.profile.climb_power_factor * (blend * empirical + (1 - blend) * glauert)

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
        power = self.mechanical_power_w(airspeed_mps, climb_mps) / self.profile.electrical_efficiency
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
        speed_out = np.linalg.norm(v_out_mps, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            along = np.where(
                speed_out > 0, np.sum(v_in_mps * v_out_mps, axis=1) / speed_out, 0.0
            )
        kept = np.clip(along, 0.0, speed_out)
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


# --------------------------------------------------------------------------- heuristic


@dataclass(frozen=True)
class EnergyLowerBound:
    """Per-metre energies such that every lattice move costs at least
    horizontal_j_per_m * |horizontal length| + climb_j_per_m * rise
    + descent_j_per_m * drop.

    Summing that inequality over the moves of any lattice path, and using
    the triangle inequality (sum of horizontal lengths >= |net horizontal
    displacement|, total rise >= net rise, total drop >= net drop, all three
    coefficients >= 0), gives `energy_j(dx, dy, dz)` <= the energy of every
    lattice path with that net displacement: an admissible and consistent
    A* heuristic for the table it was built from, in every wind and heading.
    """

    horizontal_j_per_m: float
    climb_j_per_m: float
    descent_j_per_m: float

    def energy_j(self, dx_m, dy_m, dz_m):
        """Lower bound (J) on the energy of flying the displacement (dx, dy, dz) m."""
        dz = np.asarray(dz_m, dtype=np.float64)
        return (
            self.horizontal_j_per_m * np.hypot(dx_m, dy_m)
            + self.climb_j_per_m * np.maximum(dz, 0.0)
            + self.descent_j_per_m * np.maximum(-dz, 0.0)
        )


def energy_lower_bound(
    table: np.ndarray, resolution_m: float, vertical_resolution_m: float
) -> EnergyLowerBound:
    """The tightest-horizontal per-metre lower bound valid for every entry of `table`.

    Parameters
    ----------
    table : float [26] or [nz, 26], from `EnergyModel.edge_cost_table`
    resolution_m, vertical_resolution_m : the table's cell sizes, metres

    Returns
    -------
    EnergyLowerBound : first the largest horizontal J/m that every move with
    a horizontal part allows (min of cost / horizontal length), then, given
    it, the largest climb and descent J/m every rising (falling) move allows.
    The horizontal bound comes first because most of a city flight is
    horizontal.

    Example
    -------
    >>> model = energy_model("rotorcraft")
    >>> bound = energy_lower_bound(model.edge_cost_table(1.0, 1.0, 8.0), 1.0, 1.0)
    >>> straight_j = model.segment_energy_j((0, 0, 10), (100, 0, 10), 8.0)
    >>> bool(bound.energy_j(100.0, 0.0, 0.0) <= straight_j)
    True
    """
    costs = np.asarray(table, dtype=np.float64).reshape(-1, 26)
    moves = move_vectors_m(resolution_m, vertical_resolution_m)
    horizontal = np.hypot(moves[:, 0], moves[:, 1])
    rise, drop = np.maximum(moves[:, 2], 0.0), np.maximum(-moves[:, 2], 0.0)
    has_h = horizontal > 0
    per_h = float((costs[:, has_h] / horizontal[has_h]).min())
    rest = costs - per_h * horizontal
    per_up = float((rest[:, rise > 0] / rise[rise > 0]).min())
    per_down = float((rest[:, drop > 0] / drop[drop > 0]).min())
    # rounding in `rest` must not make a bound negative
    return EnergyLowerBound(max(per_h, 0.0), max(per_up, 0.0), max(per_down, 0.0))


# --------------------------------------------------------------------------- speeds


def _argmin_bounded(
    cost: Callable[[float], float],
    low: float,
    high: float,
    scan_costs: np.ndarray | None = None,
) -> float:
    """Minimise a 1-D cost on [low, high]: a 41-point scan, then bounded Brent around its best.

    The scan guards against a local minimum; Brent (scipy, bounded) refines
    it. `scan_costs`, if given, are the costs at np.linspace(low, high, 41)
    already computed in one vectorised call.
    """
    points = np.linspace(low, high, 41)
    values = scan_costs if scan_costs is not None else np.array([cost(x) for x in points])
    best = int(np.argmin(values))
    lo, hi = points[max(best - 1, 0)], points[min(best + 1, len(points) - 1)]
    result = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-6})
    return float(result.x) if result.fun <= values[best] else float(points[best])


def best_cruise_speed_mps(
    model: EnergyModel,
    wind_mps: Wind | Sequence[float] | None = (0.0, 0.0),
    heading_deg: float = 0.0,
) -> float:
    """Max-range ground speed: least energy per metre of level ground track.

    Parameters
    ----------
    model : an `EnergyModel`
    wind_mps : (east, north) m/s, or a `Wind` (taken at its reference height)
    heading_deg : compass direction of the track, 0 north, 90 east

    Returns
    -------
    float : ground speed in [profile.min_speed_mps, profile.max_speed_mps].

    Example
    -------
    >>> model = energy_model("rotorcraft")
    >>> calm = best_cruise_speed_mps(model)
    >>> head = best_cruise_speed_mps(model, (0.0, -5.0))  # flying north, air moving south
    >>> head < calm < head + 5.0  # slower over the ground, faster through the air
    True
    """
    wind = as_wind(wind_mps)
    wind_en = wind.at(wind.reference_height_m)
    p = model.profile
    points = np.linspace(p.min_speed_mps, p.max_speed_mps, 41)
    grid = model.level_energy_per_m(points, wind_en, heading_deg)
    return _argmin_bounded(
        lambda v: float(model.level_energy_per_m(v, wind_en, heading_deg)[0]),
        p.min_speed_mps, p.max_speed_mps, grid,
    )


def max_endurance_speed_mps(model: EnergyModel) -> float:
    """Speed of least power in calm level flight (for loiter), within the profile's limits."""
    p = model.profile
    points = np.linspace(p.min_speed_mps, p.max_speed_mps, 41)
    return _argmin_bounded(lambda v: float(model.level_power_w(v)[0]),
                           p.min_speed_mps, p.max_speed_mps, model.level_power_w(points))


def path_best_speed_mps(
    model: EnergyModel,
    waypoints_m: np.ndarray,
    wind: Wind | Sequence[float] | None = None,
) -> float:
    """The one cruise speed that makes `path_energy_j` of this polyline least.

    Bounded search (scipy.optimize.minimize_scalar after a coarse scan) within
    [profile.min_speed_mps, profile.max_speed_mps].
    """
    p = model.profile
    return _argmin_bounded(lambda v: model.path_energy_j(waypoints_m, v, wind),
                           p.min_speed_mps, p.max_speed_mps)


# --------------------------------------------------------------------------- battery


@dataclass(frozen=True)
class BatteryReport:
    """A planned flight's energy against the battery."""

    energy_wh: float  # the flight
    usable_wh: float  # charge above the reserve
    share_of_usable: float  # energy_wh / usable_wh (inf when nothing is usable)


def battery_check(
    energy_j: float,
    profile: DroneProfile,
    *,
    charge_fraction: float = 1.0,
    reserve_pct: float = 20.0,
) -> BatteryReport:
    """Compare a flight's energy with the battery's usable charge.

    Usable = capacity * (charge_fraction - reserve_pct / 100): the reserve is a
    share of the full capacity, like the autopilots' low-battery thresholds.

    Raises
    ------
    InsufficientBattery
        The flight needs more than the usable charge (message gives both in Wh).
    InputError
        energy_j < 0, charge_fraction outside [0, 1] or reserve_pct outside [0, 100).
    """
    if not (math.isfinite(energy_j) and energy_j >= 0):
        raise InputError(f"Flight energy {energy_j!r} J, expected a number >= 0.")
    if not 0.0 <= charge_fraction <= 1.0:
        raise InputError(f"Battery charge_fraction {charge_fraction!r}, expected 0 to 1.")
    if not 0.0 <= reserve_pct < 100.0:
        raise InputError(f"Battery reserve_pct {reserve_pct!r}, expected 0 to less than 100.")
    energy_wh = energy_j / 3600.0
    usable_wh = max(profile.battery_capacity_wh * (charge_fraction - reserve_pct / 100.0), 0.0)
    share = energy_wh / usable_wh if usable_wh > 0 else math.inf
    if energy_wh > usable_wh:
        raise InsufficientBattery(
            f"The flight needs {energy_wh:.2f} Wh but the battery has only {usable_wh:.2f} Wh "
            f"usable ({charge_fraction:.0%} charge, {reserve_pct:g}% reserve)."
        )
    return BatteryReport(energy_wh, usable_wh, share)


__all__ = [
    "G_MPS2", "DroneProfile", "load_profile", "default_profile", "SHIPPED_PROFILES",
    "shipped_profile_path", "Wind", "as_wind",
    "EnergyModel", "PaperModel", "RotorcraftModel", "MODELS", "energy_model",
    "EnergyLowerBound", "energy_lower_bound", "best_cruise_speed_mps",
    "max_endurance_speed_mps", "path_best_speed_mps", "BatteryReport", "battery_check",
]
