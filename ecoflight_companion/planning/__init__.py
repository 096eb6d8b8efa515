"""Path planners: EcoFlight and the paper's baselines, one entry point and one result type.

>>> import numpy as np
>>> from ecoflight_companion import maps, energy, planning
>>> heights = np.zeros((40, 60), np.float32); heights[10:30, 20:30] = 25.0   # one block
>>> city = maps.ObstacleMap(heights, 1.0, ceiling_agl=40.0)
>>> result = planning.plan(city, (2.5, 20.5, 4.5), (57.5, 20.5, 4.5), energy.energy_model())
>>> result.algorithm, result.waypoints_after < result.waypoints_before
('ecoflight', True)
>>> bool(result.energy_j <= result.energy_before_j)
True
"""

from __future__ import annotations

import math
from typing import Sequence

from ecoflight_companion import maps
from ecoflight_companion.energy import EnergyModel, Wind
from ecoflight_companion.errors import PlanInputError
from ecoflight_companion.planning.baselines import (
    plan_direct,
    plan_direct_astar,
    plan_rise_traverse,
    plan_shortest,
)
from ecoflight_companion.planning.ecoflight import plan_ecoflight
from ecoflight_companion.planning.problem import Problem, make_problem
from ecoflight_companion.planning.result import PlanResult

_PLANNERS = {
    "ecoflight": plan_ecoflight,
    "shortest": plan_shortest,
    "direct": plan_direct,
    "direct_astar": plan_direct_astar,
    "rise_traverse": plan_rise_traverse,
}
#: The algorithm names `plan` accepts, EcoFlight first.
ALGORITHMS: tuple[str, ...] = tuple(_PLANNERS)


def check_speed(speed: float | str, model: EnergyModel) -> float | str:
    """"auto", or a cruise speed within the profile's limits (PlanInputError otherwise)."""
    if speed == "auto":
        return speed
    p = model.profile
    try:
        value = float(speed)
    except (TypeError, ValueError):
        value = math.nan
    if not p.min_speed_mps <= value <= p.max_speed_mps:
        raise PlanInputError(
            f"The cruise speed {speed!r} is not usable; expected 'auto' or a number of m/s from "
            f"{p.min_speed_mps:g} to {p.max_speed_mps:g} (profile {p.name!r})."
        )
    return value


def plan(
    obstacle_map: maps.ObstacleMap,
    start_m: Sequence[float],
    goal_m: Sequence[float],
    model: EnergyModel,
    *,
    algorithm: str = "ecoflight",
    speed: float | str = "auto",
    clearance_m: float = 2.0,
    margin_m: float = 1.0,
    wind: Wind | Sequence[float] | None = None,
) -> PlanResult:
    """Plan a flight from start to goal (local ENU metres, snapped to their voxels).

    Parameters
    ----------
    obstacle_map : maps.ObstacleMap
    start_m, goal_m : (x, y, z) metres in the map's local ENU frame
    model : energy.EnergyModel
        Costs the lattice (EcoFlight) and every flight (all algorithms).
    algorithm : one of ALGORITHMS
    speed : "auto" (chosen with the path) or a cruise ground speed in m/s
    clearance_m, margin_m : vertical clearance and horizontal margin around obstacles
    wind : energy.Wind or (east, north) m/s

    Returns
    -------
    PlanResult

    Raises
    ------
    PlanInputError
        Unknown algorithm, unusable speed, start or goal outside the map,
        inside an obstacle or its margin, or above the ceiling.
    NoPathError
        No legal path joins them (the message says why).
    """
    if algorithm not in _PLANNERS:
        raise PlanInputError(
            f"The algorithm {algorithm!r} is unknown; expected one of {', '.join(ALGORITHMS)}."
        )
    speed = check_speed(speed, model)
    problem = make_problem(obstacle_map, start_m, goal_m, model,
                           clearance_m=clearance_m, margin_m=margin_m, wind=wind)
    return _PLANNERS[algorithm](problem, speed)


__all__ = ["plan", "PlanResult", "ALGORITHMS", "Problem", "make_problem", "check_speed"]
