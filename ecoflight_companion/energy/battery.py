"""The battery check: a flight's energy against the profile's usable capacity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecoflight_companion.energy.profile import DroneProfile
from ecoflight_companion.errors import InputError, InsufficientBattery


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
