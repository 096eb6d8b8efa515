"""Drone profiles: the TOML file, its checked fields, the shipped profiles.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

from ecoflight_companion.checks import clip
from ecoflight_companion.errors import ProfileError


#: Standard gravity, m/s^2 (CGPM 1901).
G_MPS2 = 9.80665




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
PROFILE_FIELDS: dict[str, _Field] = {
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
    return clip(text)


def _checked(values: dict, source: str) -> dict:
    """Check raw profile values field by field; return them as float/int/str.

    Raises `ProfileError` naming `source` and the first bad field.
    """
    for key in values:
        if key not in PROFILE_FIELDS:
            raise ProfileError(
                f"{source}: unknown field {key!r} (known fields: {', '.join(PROFILE_FIELDS)})."
            )
    out: dict = {}
    for key, spec in PROFILE_FIELDS.items():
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


def load_profile_or_default(path: str | Path | None) -> DroneProfile:
    """The profile in `path` (`load_profile`), or `default_profile` when it is None.

    Example
    -------
    >>> load_profile_or_default(None) == default_profile()
    True
    """
    return default_profile() if path is None else load_profile(path)
