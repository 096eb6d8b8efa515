"""Cruise speeds: best range, best endurance, and the cheapest speed for one path.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.optimize import minimize_scalar

from ecoflight_companion.energy.models import EnergyModel
from ecoflight_companion.energy.wind import Wind, as_wind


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
    >>> from ecoflight_companion.energy import energy_model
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
    scan = model.path_energies_j(waypoints_m, np.linspace(p.min_speed_mps, p.max_speed_mps, 41),
                                 wind)
    return _argmin_bounded(lambda v: model.path_energy_j(waypoints_m, v, wind),
                           p.min_speed_mps, p.max_speed_mps, scan)
