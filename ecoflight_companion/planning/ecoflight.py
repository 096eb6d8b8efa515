"""EcoFlight: least-energy A* on the lattice, with the cruise speed found together with the path.

The paper's Algorithm 1 is A* with g = energy from the start and h an
estimate of the remaining energy. Here the edge cost is the energy model's
table at the cruise speed (`Problem.energy_table`), and h is the LP bound of
`astar.heuristic_vertices` (admissible and consistent, wind included), so each
search returns the least-energy lattice path for that speed.

The speed ("auto") is chosen by alternating the two minimisations:

1. v0 = `best_cruise_speed_mps` (max range, level, wind, heading start -> goal);
2. plan the least-energy path at v_i, simplify it at v_i, cost the flight E_i;
3. v_{i+1} = `path_best_speed_mps` of those waypoints (the speed that flies
   exactly this path cheapest);
4. stop when |v_{i+1} - v_i| <= SPEED_TOLERANCE_MPS (the last path is then also
   flown at v_{i+1}), when the flight E_i is no cheaper than the best so far (the
   alternation has stopped paying: at these speeds the clearance rules pick
   between paths, and the speeds can cycle), or after MAX_SPEED_ROUNDS searches.

Of every (path, speed) costed the cheapest flight is returned (then its corners
are polished, `result.make_result`), so the result is never worse than planning
at the max-range speed alone; when the alternation converges, the chosen speed
is optimal for the returned path to within the tolerance of the search.
"""

from __future__ import annotations

import math
import time

from ecoflight_companion.energy import best_cruise_speed_mps, path_best_speed_mps
from ecoflight_companion.planning.problem import Problem
from ecoflight_companion.planning.result import Flight, PlanResult, fly, make_result

SPEED_TOLERANCE_MPS = 0.05
MAX_SPEED_ROUNDS = 4


def _search_and_fly(problem: Problem, speed_mps: float) -> tuple[Flight, int]:
    search = problem.full_search(problem.energy_table(speed_mps))
    return fly(problem, search.cells, speed_mps), search.expansions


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
    >>> problem = make_problem(city, (5, 5, 10), (90, 80, 10), energy_model())  # doctest: +SKIP
    >>> plan_ecoflight(problem).cruise_speed_mps                                  # doctest: +SKIP
    9.7
    """
    started = time.perf_counter()
    problem.check_pockets()
    if speed != "auto":
        flight, expansions = _search_and_fly(problem, float(speed))
        return make_result("ecoflight", problem, flight, expansions=expansions, started_s=started)

    (sx, sy, _), (gx, gy, _) = problem.start_cell, problem.goal_cell
    heading_deg = math.degrees(math.atan2(gx - sx, gy - sy))
    speed_mps = best_cruise_speed_mps(problem.model, problem.wind, heading_deg)
    flights: list[Flight] = []
    expansions = 0
    for _ in range(MAX_SPEED_ROUNDS):
        flight, spent = _search_and_fly(problem, speed_mps)
        flights.append(flight)
        expansions += spent
        if len(flight.waypoints_m) < 2:
            break  # start == goal: nothing to fly
        if len(flights) > 1 and flight.energy_j >= min(f.energy_j for f in flights[:-1]):
            break  # no cheaper than before: the alternation has stopped paying
        next_mps = path_best_speed_mps(problem.model, flight.waypoints_m, problem.wind)
        if abs(next_mps - speed_mps) <= SPEED_TOLERANCE_MPS:
            flights.append(fly(problem, flight.cells, next_mps))
            break
        speed_mps = next_mps
    best = min(flights, key=lambda f: f.energy_j)
    return make_result(
        "ecoflight", problem, best, expansions=expansions, started_s=started,
        speed_trials=[(f.speed_mps, f.energy_j) for f in flights],
    )
