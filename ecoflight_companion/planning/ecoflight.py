"""EcoFlight: least-energy A* on the lattice, with the cruise speed found together with the path.

The paper's Algorithm 1 is A* with g = energy from the start and h an
estimate of the remaining energy. Here the edge cost is the energy model's
table at the cruise speed (`Problem.energy_table`), and h is the LP bound of
`heuristic.heuristic_vertices` (admissible and consistent, wind included), so each
search returns the least-energy lattice path for that speed.

The speed ("auto") is chosen by alternating the two minimisations:

1. v0 = `best_cruise_speed_mps` (max range, level, wind, heading start -> goal);
2. plan the least-energy path at v_i, simplify it at v_i, cost the flight E_i;
3. v_{i+1} = `path_best_speed_mps` of those waypoints (the speed that flies
   exactly this path cheapest);
4. stop when |v_{i+1} - v_i| <= SPEED_TOLERANCE_MPS (the last path is then also
   flown at v_{i+1}), when the flight E_i is no cheaper than the best so far (the
   alternation has stopped paying: at these speeds the clearance rules pick
   between paths, and the speeds can cycle), or after MAX_SPEED_ROUNDS rounds.

Searches are made at speeds rounded to `replan.SPEED_STEP_MPS` (`search_speed_mps`), so
that a replan a little further along the route asks for the same cost tables
and a kept search (`replan.keep_searches`) can answer it. And a round reuses
the last path instead of searching again when that path is certified to be
within GAP_TOLERANCE of the least lattice cost at the new speed
(`speed_gap_bound`: every edge's cost changes with the speed by a factor of
at least r, so the least cost at the new speed is at least r times the
least at the old). Without wind the tables barely depend on the speed (the
rounds' speeds differ by some 0.1 m/s, the bound is about 3e-4), so an
automatic plan makes one search; with wind (bounds of about 1 %) it searches
again as before.

Of every (path, speed) costed the cheapest flight is kept; then the flight of its
flown-legs route is costed too and the cheaper as flown is returned, polished
(`candidates.least_energy_flight`), so the result is never worse than planning
at the max-range speed alone; when the alternation converges, the chosen speed
is optimal for the returned path to within the tolerance of the search.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ecoflight_companion.energy import best_cruise_speed_mps
from ecoflight_companion.planning.candidates import least_energy_flight
from ecoflight_companion.planning.problem import Problem, path_cost
from ecoflight_companion.planning.replan import search_speed_mps
from ecoflight_companion.planning.result import (
    Flight,
    PlanResult,
    best_speed_mps,
    flight_from_cells,
    make_result,
)

SPEED_TOLERANCE_MPS = 0.05
MAX_SPEED_ROUNDS = 4
#: A path whose certified gap (`speed_gap_bound`) at the next speed is at most this is
#: flown at that speed without a new search.
GAP_TOLERANCE = 1e-3


def _least_energy_path_flight(problem: Problem, speed_mps: float) -> tuple[Flight, int]:
    """The flight of the least-energy lattice path at `speed_mps`, and the search's expansions."""
    search = problem.full_search(problem.energy_table(speed_mps))
    return flight_from_cells(problem, search.cells, speed_mps), search.expansions


def speed_gap_bound(problem: Problem, cells: np.ndarray, searched_mps: float, least_j: float,
                    speed_mps: float) -> float:
    """How much more than the least lattice cost at `speed_mps` the path `cells` may cost
    (relative), given that it is a least-cost path at `searched_mps`, costing `least_j`.

    Every edge costs at least r = min(table(speed) / table(searched)) times its cost at the
    searched speed, so every path, the least at `speed_mps` too, costs at least r * least_j
    there: the bound is path_cost(cells at speed_mps) / (r * least_j) - 1 (0 at the same
    speed).
    """
    if speed_mps == searched_mps or least_j <= 0.0:
        return 0.0
    before, after = problem.energy_table(searched_mps), problem.energy_table(speed_mps)
    ratio = float(np.min(after / before))
    return max(0.0, path_cost(cells, after) / (ratio * least_j) - 1.0)


def plan_ecoflight(problem: Problem, speed: float | str = "auto") -> PlanResult:
    """The least-energy lattice path (and, with speed="auto", its best cruise speed).

    Parameters
    ----------
    problem : Problem
        From `make_problem` (checked start and goal, occupancy, model, wind).
    speed : "auto" or float
        Cruise ground speed in m/s, or "auto" to choose it with the path.

    Returns
    -------
    PlanResult
        `speed_trials` lists every (speed, flown energy) costed.

    Raises
    ------
    NoPathError
        Start and goal are not connected (the message says why).

    Example
    -------
    >>> from ecoflight_companion import maps
    >>> from ecoflight_companion.energy import energy_model
    >>> from ecoflight_companion.planning.problem import make_problem
    >>> problem = make_problem(maps.load("missions/city.npz"), (4.5, 4.5, 10.5),
    ...                        (126.5, 102.5, 20.5), energy_model())
    >>> result = plan_ecoflight(problem)
    >>> round(result.cruise_speed_mps, 1), result.waypoints_after
    (11.9, 4)
    """
    started = time.perf_counter()
    problem.check_pockets()
    if speed != "auto":
        flight, expansions = _least_energy_path_flight(problem, float(speed))
        flight, spent = least_energy_flight(problem, flight, float(speed))  # issue 14
        return make_result("ecoflight", problem, flight, expansions=expansions + spent,
                           started_s=started)

    (sx, sy, _), (gx, gy, _) = problem.start_cell, problem.goal_cell
    heading_deg = math.degrees(math.atan2(gx - sx, gy - sy))
    model = problem.model
    speed_mps = search_speed_mps(best_cruise_speed_mps(model, problem.wind, heading_deg), model)
    searched_mps, search = speed_mps, problem.full_search(problem.energy_table(speed_mps))
    flights: list[Flight] = []
    expansions = search.expansions
    for _ in range(MAX_SPEED_ROUNDS):
        flight = flight_from_cells(problem, search.cells, speed_mps)
        flights.append(flight)
        if len(flight.waypoints_m) < 2:
            break  # start == goal: nothing to fly
        if len(flights) > 1 and flight.energy_j >= min(f.energy_j for f in flights[:-1]):
            break  # no cheaper than before: the alternation has stopped paying
        next_mps = best_speed_mps(problem, flight.waypoints_m)
        if abs(next_mps - speed_mps) <= SPEED_TOLERANCE_MPS:
            flights.append(flight_from_cells(problem, search.cells, next_mps))
            break
        if speed_gap_bound(problem, search.cells, searched_mps, search.cost,
                           next_mps) <= GAP_TOLERANCE:
            speed_mps = next_mps  # the same path: certified near-least at next_mps
            continue
        speed_mps = searched_mps = search_speed_mps(next_mps, model)
        search = problem.full_search(problem.energy_table(speed_mps))
        expansions += search.expansions
    best = min(flights, key=lambda f: f.energy_j)
    chosen, spent = least_energy_flight(problem, best, "auto")  # issue 14
    return make_result(
        "ecoflight", problem, chosen, expansions=expansions + spent, started_s=started,
        speed_trials=[(f.speed_mps, f.energy_j) for f in flights + [chosen]],
    )
