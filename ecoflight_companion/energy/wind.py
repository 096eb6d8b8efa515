"""Wind: the (east, north) velocity of the air, constant or varying with height.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ecoflight_companion.errors import InputError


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
