"""Path planners: EcoFlight and the paper's baselines, one entry point and one result type.

>>> import numpy as np
>>> from ecoflight_companion import maps, energy, planning
>>> heights = np.zeros((40, 60), np.float32); heights[10:30, 20:30] = 25.0   # one block
>>> city = maps.ObstacleMap(heights, 1.0, ceiling_agl=40.0)
>>> result = planning.plan(city, (2.5, 20.5, 4.5), (57.5, 20.5, 4.5), energy.energy_model(),
...                        cost_cells=True)
>>> result.algorithm, result.waypoints_after < result.waypoints_before
('ecoflight', True)
>>> bool(result.energy_j <= result.energy_before_j)
True
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Sequence

from ecoflight_companion import maps
from ecoflight_companion.energy import EnergyModel, Wind
from ecoflight_companion.errors import NoPathError, PlanInputError
from ecoflight_companion.planning.baselines import (
    plan_direct,
    plan_direct_astar,
    plan_rise_traverse,
    plan_shortest,
)
from ecoflight_companion.planning.ecoflight import plan_ecoflight
from ecoflight_companion.planning.problem import Problem, make_problem
from ecoflight_companion.planning import replan, reuse
from ecoflight_companion.planning.replan import keep_searches, kept_searches
from ecoflight_companion.planning.result import PlanResult, cell_by_cell_energy_j
from ecoflight_companion.planning.corners import ACCEPTANCE_RADIUS_M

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
    acceptance_radius_m: float = ACCEPTANCE_RADIUS_M,
    cost_cells: bool = False,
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
    clearance_m, margin_m : vertical clearance and horizontal margin around obstacles, m.
        The lattice keeps them at voxel centres; every flown segment and corner cut keeps
        them by distance to the buildings' columns (`clearance.Keepout`).
    wind : energy.Wind or (east, north) m/s
    acceptance_radius_m : the autopilot's waypoint acceptance radius, m (>= 0): corners are
        placed so that a cut this deep keeps the margin, and no two waypoints are closer.
        Give the mission the same radius (`PlanResult.acceptance_radius_m`).
    cost_cells : also fly the lattice path cell by cell (`PlanResult.energy_before_j`, None
        otherwise): a diagnostic for the command line; on the bundled city it costs as
        much as a replan (tens of ms: an any-angle route's path is a voxel walk).

    Returns
    -------
    PlanResult
        Every flown segment and corner cut keeps the clearance and margin by
        distance. When some corner of the least-energy path cannot be cut clear
        (a tight turn in a street too narrow for the acceptance radius), the
        plan is made again on a lattice whose every voxel is a safe corner
        (clearance and margin grown by the radius; start and goal joined to it
        vertically, `Problem.widened`); if that fails too, the first plan is
        returned with `unresolved["chords"]` > 0, which a caller that flies it
        must refuse. In a process that keeps searches (`keep_searches`, the daemon's
        planning worker), EcoFlight's searches to a goal planned to before are answered
        from the kept goal tree (`replan`): the same least cost, far fewer expansions;
        and the last plan's flight is reused past the point where the new path joins
        its path (`reuse`: only the head is simplified and refined again; the flown
        energy is close to a fresh plan's, not always equal).

    Raises
    ------
    PlanInputError
        Unknown algorithm, unusable speed or acceptance radius, start or goal
        outside the map, inside an obstacle or its margin, or above the ceiling.
    NoPathError
        No legal path joins them (the message says why).
    """
    if algorithm not in _PLANNERS:
        raise PlanInputError(
            f"The algorithm {algorithm!r} is unknown; expected one of {', '.join(ALGORITHMS)}."
        )
    speed = check_speed(speed, model)
    started = time.perf_counter()
    problem = make_problem(obstacle_map, start_m, goal_m, model,
                           clearance_m=clearance_m, margin_m=margin_m, wind=wind,
                           acceptance_radius_m=acceptance_radius_m)
    if algorithm != "ecoflight":
        result, planned_on = _plan_on(problem, algorithm, speed, started)
    else:
        # A replan to a goal planned to before: the kept flight's tail, a new head (`reuse`).
        result, planned_on = reuse.replan_flight(problem, speed), problem
        if result is None:
            replan.start_request()
            result, planned_on = _plan_on(problem, algorithm, speed, started)
            reuse.remember(problem, speed, result, planned_on)
    if cost_cells:
        result = dataclasses.replace(result,
                                     energy_before_j=cell_by_cell_energy_j(planned_on, result))
    return result


def _plan_on(problem: Problem, algorithm: str, speed: float | str,
             started: float) -> tuple[PlanResult, Problem]:
    """`algorithm`'s plan for `problem`, made again on the widened lattice when a corner
    could not be cut clear; and the problem it was planned on."""
    result = _PLANNERS[algorithm](problem, speed)
    if result.is_bound or not result.unresolved.get("chords"):
        return result, problem
    # Some corner could not be cut clear on this path (a tight turn in a narrow street):
    # plan again on the lattice where every voxel is a safe corner (`Problem.widened`).
    wide = problem.widened()
    if wide is None:
        return result, problem
    try:
        second = _PLANNERS[algorithm](wide, speed)
    except NoPathError:
        return result, problem
    if second.unresolved.get("chords"):
        return result, problem
    return dataclasses.replace(second, expansions=result.expansions + second.expansions,
                               planning_s=time.perf_counter() - started), wide


__all__ = ["plan", "PlanResult", "ALGORITHMS", "Problem", "make_problem", "check_speed",
           "keep_searches", "kept_searches"]
