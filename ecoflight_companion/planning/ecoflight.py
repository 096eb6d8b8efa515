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

Of every (path, speed) costed the cheapest flight is kept; then the flights of the
flown-legs route and of the any-angle route are costed too and the cheapest as
flown is returned, polished (`candidates.least_energy_flight`). That route is searched at the first speed, on a
second thread beside EcoFlight's own first search (`_first_searches`: the two
full searches are independent and the compiled A* releases the GIL), and kept
for the chosen speed when certified within GAP_TOLERANCE of the least flown-legs
cost there (`candidates.legs_route_at`; searched again otherwise). So the result
is never worse than planning at the max-range speed alone; when the alternation
converges, the chosen speed is optimal for the returned path to within the
tolerance of the search.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor, wait

import numpy as np

from ecoflight_companion.energy import best_cruise_speed_mps
from ecoflight_companion.planning.astar import SearchResult
from ecoflight_companion.planning.candidates import (
    LegsRoute,
    flown_legs_route,
    least_energy_flight,
)
from ecoflight_companion.planning.problem import GAP_TOLERANCE, Problem, gap_bound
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


def speed_gap_bound(problem: Problem, cells: np.ndarray, searched_mps: float, least_j: float,
                    speed_mps: float) -> float:
    """How much more than the least lattice cost at `speed_mps` the path `cells` may cost
    (relative), given that it is a least-cost path at `searched_mps`, costing `least_j`
    (`problem.gap_bound` of the two speeds' energy tables; 0 at the same speed).
    """
    if speed_mps == searched_mps:
        return 0.0
    return gap_bound(cells, problem.energy_table(searched_mps), problem.energy_table(speed_mps),
                     least_j)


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
    (12.0, 4)
    """
    started = time.perf_counter()
    problem.check_pockets()
    model = problem.model
    if speed == "auto":
        (sx, sy, _), (gx, gy, _) = problem.start_cell, problem.goal_cell
        heading_deg = math.degrees(math.atan2(gx - sx, gy - sy))
        speed_mps = search_speed_mps(best_cruise_speed_mps(model, problem.wind, heading_deg),
                                     model)
    else:
        speed_mps = float(speed)
    search, pending = _first_searches(problem, speed_mps)
    if speed != "auto":
        legs = _joined(pending)
        flight = flight_from_cells(problem, search.cells, speed_mps)
        flight, spent = least_energy_flight(problem, flight, speed_mps, legs)  # issue 14
        return make_result("ecoflight", problem, flight,
                           expansions=search.expansions + _expansions(legs) + spent,
                           started_s=started)

    searched_mps = speed_mps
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
    legs = _joined(pending)  # the rounds above ran while the candidate's search went on
    chosen, spent = least_energy_flight(problem, best, "auto", legs)  # issue 14
    return make_result(
        "ecoflight", problem, chosen, expansions=expansions + _expansions(legs) + spent,
        started_s=started,
        speed_trials=[(f.speed_mps, f.energy_j) for f in flights + [chosen]],
    )


def _first_searches(problem: Problem, speed_mps: float) -> tuple[SearchResult, Future | None]:
    """EcoFlight's search at `speed_mps`, and its candidate's (`candidates.flown_legs_route`)
    at the same speed started beside it on a second thread: the compiled A* releases the
    GIL and the two are independent (a companion computer has the cores), so they run at
    once, and the speed rounds that follow run while the candidate's goes on. The results
    are the same, bit for bit, as one after the other. None for the candidate when start
    and goal are one voxel (nothing to fly).

    Raises
    ------
    NoPathError
        No path joins start and goal (after the candidate's search has stopped too).
    """
    table = problem.energy_table(speed_mps)
    if problem.start_cell == problem.goal_cell:
        return problem.full_search(table), None
    pool = ThreadPoolExecutor(max_workers=1)
    pending = pool.submit(flown_legs_route, problem, speed_mps)
    pool.shutdown(wait=False)  # the thread ends with its one search
    try:
        return problem.full_search(table), pending
    except BaseException:
        wait([pending])  # no search left running behind an error
        raise


def _joined(pending: Future | None) -> LegsRoute | None:
    """The candidate's route once its search is done (its NoPathError, if any, raised)."""
    return None if pending is None else pending.result()


def _expansions(legs: LegsRoute | None) -> int:
    return 0 if legs is None else legs.expansions
