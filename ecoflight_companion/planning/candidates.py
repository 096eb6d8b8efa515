"""EcoFlight's last step: of several candidate routes, the one whose flight costs least.

The least-energy lattice path is not the least-energy flight (issue 14; measured
in docs/results). Its edges are costed one lattice move at a time, so

- a climb is costed as 45-degree or vertical moves, each at the vertical speed
  limit with the rotors working against gravity and hovering meanwhile; flown,
  the same climb is spread over a long leg at cruise speed and costs only its
  work against gravity (and the paper model's hover term for the extra time);
- a horizontal run in a direction between the 8 lattice headings is costed
  up to 8 % too long (the octile metric), while flown it is one straight leg;
- among the many lattice paths of equal cost, the one A* returns decides
  where the string pulling can cut corners.

So the route the search prefers may, once flown, cost more than another that
the lattice prices higher. EcoFlight therefore also flies, simplified like its
own path (`result.flight_from_cells`), two routes of its own that price the legs
as they are flown:

- the least-cost route of the lattice costed as flown legs (`leg_table`): every
  move priced as a stretch of a long straight leg in its direction, its rise or
  drop spread over that leg (vertical moves keep their own cost); one more A*
  search;
- the any-angle route (`any_angle.any_angle_route`, Lazy Theta* on the same
  lattice and rules): straight legs between any two voxels in clear sight, each
  priced by the model as the one leg it is (on grids up to
  `any_angle.ANY_ANGLE_MAX_VOXELS`), searched keeping `any_angle.TRACKING_SLACK_M`
  more clearance above the roofs (`slack_problem`), and flown two ways: its legs'
  ends as waypoints, and its lattice walk string-pulled like any lattice path.

Every candidate's waypoints are polished, then refined with every edit judged by
the flight model (`result.polish_as_flown`), and it keeps the one of least
`result.flown` energy (of those that leave fewest places breaking a rule
unresolved, `refine.Waypoints`). Every candidate keeps every rule the first one
does (the same simplifier and checks). Measured on the paper's experiment
(docs/results, 1800 trials), EcoFlight's flight is the cheapest of the
obstacle-aware ones in 67.8 % of trials with the first two, in 84.5 % with the
any-angle route too, 88.7 % with the chosen one refined as flown, 90.7 % with the
any-angle route flown both ways, 92.2 % with every candidate refined as flown
(the flight the constant-speed polish prefers is often not the one that refines
cheapest as flown: on the rotorcraft's 900 trials 90.1 -> 93.1 %); 93.1 % with the
flight model's rest-to-rest legs (`flight_model._legs`) and, at "auto", the chosen
flight refined again at its best flown speed (`refined_at_its_speed`); 93.8 % with
two neighbouring corners of the chosen flight merged into one where that flies
cheaper (rotorcraft 94.6 -> 96.0 %).

The baselines' own routes (least length, the straight line with detours) are
deliberately not candidates: EcoFlight would then win the paper's comparison
by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecoflight_companion.planning.any_angle import (
    AnyAngleRoute,
    any_angle_route,
    searchable,
    slack_problem,
)
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning.problem import GAP_TOLERANCE, Problem, gap_bound
from ecoflight_companion.planning.result import (
    Flight,
    best_flown_speed,
    best_speed_mps,
    flight_from_cells,
    flight_from_waypoints,
    polish_as_flown,
    polish_flight,
)
from ecoflight_companion.planning.costs import edge_cost_table

#: A leg of this many horizontal moves prices the rise of one (`leg_table`).
LEG_MOVES = 64
#: A move priced as part of a descending leg costs at least this share of the cheapest move.
LEAST_MOVE_SHARE = 0.05


def leg_table(problem: Problem, speed_mps: float) -> np.ndarray:
    """Each lattice move's energy as part of a long straight leg in its direction (J).

    A move with horizontal part h and rise dz costs E(K h, dz) - E((K - 1) h, 0),
    K = LEG_MOVES, E the model's segment energy at `speed_mps`: what the move
    adds to a leg of K such moves that has all the rise of one of them, i.e.
    its level cost plus its climb at a gentle slope. Level and vertical moves
    keep `Problem.energy_table`'s cost. Entries are at least LEAST_MOVE_SHARE of
    the cheapest move (a descent may refund energy), so every one is > 0.

    Returns
    -------
    float64 [26], or [nz, 26] when the wind varies with height (as the energy table)
    """
    model, m = problem.model, problem.map
    res, vres = m.resolution, m.vertical_resolution
    base = problem.energy_table(speed_mps)
    nz = problem.occ.nz
    long = edge_cost_table(model, res * LEG_MOVES, vres, speed_mps, problem.wind, nz=nz)
    level = edge_cost_table(model, res * (LEG_MOVES - 1), vres, speed_mps, problem.wind, nz=nz)
    moves = MOVES.astype(np.int64)
    index = {tuple(v): k for k, v in enumerate(moves)}
    table = np.array(base, dtype=np.float64, copy=True)
    floor = LEAST_MOVE_SHARE * float(np.min(base))
    for k, (dx, dy, dz) in enumerate(moves):
        if dz == 0 or (dx, dy) == (0, 0):
            continue
        flat_k = index[(int(dx), int(dy), 0)]
        table[..., k] = np.maximum(long[..., k] - level[..., flat_k], floor)
    return table


@dataclass(frozen=True)
class LegsRoute:
    """The flown-legs route: its cells, least cost under `leg_table` at `speed_mps`, and the
    A* expansions its search took."""

    cells: np.ndarray
    cost: float
    speed_mps: float
    expansions: int


def flown_legs_route(problem: Problem, speed_mps: float) -> LegsRoute:
    """The least-cost lattice path under `leg_table` at `speed_mps` (NoPathError if none)."""
    search = problem.full_search(leg_table(problem, speed_mps))
    return LegsRoute(search.cells, search.cost, float(speed_mps), search.expansions)


def legs_route_at(problem: Problem, speed_mps: float, searched: LegsRoute | None = None
                  ) -> tuple[LegsRoute, int]:
    """The flown-legs route for `speed_mps`, and the expansions spent on it now.

    `searched` (made at another speed, e.g. beside EcoFlight's first search) is kept when
    its certified gap at `speed_mps` (`problem.gap_bound` of the two leg tables) is at most
    `problem.GAP_TOLERANCE`; otherwise the route is searched again at `speed_mps`.
    """
    if searched is not None:
        if searched.speed_mps == speed_mps:
            return searched, 0
        gap = gap_bound(searched.cells, leg_table(problem, searched.speed_mps),
                        leg_table(problem, speed_mps), searched.cost)
        if gap <= GAP_TOLERANCE:
            return searched, 0
    route = flown_legs_route(problem, speed_mps)
    return route, route.expansions


def least_energy_flight(problem: Problem, flight: Flight, speed: float | str,
                        legs: LegsRoute | None = None) -> tuple[Flight, int]:
    """The cheapest as flown of `flight` (EcoFlight's own), the flown-legs route's and the
    any-angle route's.

    The flown-legs route is made at `flight`'s speed (`result.flight_from_cells`); the
    any-angle route is searched at the speed `flight` flies best and, with "auto", its two
    flights made at the speed best for its legs. Every flight is polished and refined as
    flown (`refined_as_flown`: with "auto", at the speed that flies its refined corners
    cheapest), and the cheapest of those with fewest rules unresolved is refined as flown
    once more, merging two corners into one where that is cheaper (`result.polish_as_flown`
    with `merge`; with "auto", at its best flown speed, `refined_at_its_speed`), and
    returned. The merge is tried on the chosen flight only: tried on every candidate, it
    won no more of the rotorcraft's trials 0-19 of docs/results and made a plan on the
    bundled city some 50 % slower.

    Parameters
    ----------
    problem : Problem
    flight : the flight of the least-energy lattice path at its speed
    speed : "auto" or the fixed cruise speed (m/s)
    legs : the flown-legs route if already searched (at `flight`'s speed, or at another
        speed within `problem.GAP_TOLERANCE` certified: `legs_route_at`), else None

    Returns
    -------
    (Flight, expansions) : the chosen flight, polished; the expansions the candidates'
        searches took (the flown-legs route's 0 when `legs` is kept).

    Raises
    ------
    NoPathError
        Never in practice: the candidate joins the same start and goal as `flight`.
    """
    if len(flight.waypoints_m) < 2:
        return flight, 0
    automatic = speed == "auto"
    route, spent = legs_route_at(problem, flight.speed_mps, legs)
    cells = route.cells
    flights = [best_flown_speed(problem, flight) if automatic else flight]
    if not np.array_equal(cells, flight.cells):
        # at the speed EcoFlight's own flight was made at ("auto": its search's speed): made
        # at its own constant-speed best, a route's short legs are simplified for a speed
        # the flight will not fly (on trials 0-39 of docs/results at auto speed, 111 of the
        # rotorcraft's 120 trials won so, 109 the other way)
        flights.append(flight_from_cells(problem, cells, flight.speed_mps))
    # its legs keep a slack above roofs for the autopilot's altitude lag (`slack_problem`);
    # priced at the speed EcoFlight's own flight flies best (a leg's cost per metre depends
    # on it: a steep descent at a fast cruise is slowed to the descent limit)
    angle_mps = flights[0].speed_mps
    angle = any_angle_route(slack_problem(problem), angle_mps) if searchable(problem) else None
    if angle is not None:
        spent += angle.expansions
        flights += _any_angle_flights(problem, angle, angle_mps, automatic)
    # each polished, then refined against the flight model itself (the polish ranks by the
    # constant-speed sum): the flight chosen by the constant-speed polish's outcome is
    # often not the one that refines cheapest as flown
    flights = [refined_as_flown(problem, f, automatic) for f in flights]
    # a flight whose every segment and corner cut is clear before one that is not, then
    # the one that leaves fewest places unresolved, then energy
    best = min(flights, key=lambda f: (f.unresolved.get("segments", 0)
                                        + f.unresolved.get("chords", 0),
                                        sum(f.unresolved.values()), f.energy_j))
    if automatic:
        return refined_at_its_speed(problem, best), spent
    return polish_as_flown(problem, best, merge=True), spent


def refined_as_flown(problem: Problem, flight: Flight, automatic: bool) -> Flight:
    """`flight` polished (`result.polish_flight`), then refined as flown
    (`result.polish_as_flown`) at its speed; with `automatic`, then flown at the speed that
    flies its refined corners cheapest (`result.best_flown_speed`)."""
    refined = polish_as_flown(problem, polish_flight(problem, flight))
    return best_flown_speed(problem, refined) if automatic else refined


def refined_at_its_speed(problem: Problem, flight: Flight) -> Flight:
    """`flight` (at its best flown speed) refined as flown again at that speed, merging two
    corners into one where that is cheaper, and flown at its new best, if that lowers the
    energy: a short leg costs more the faster the cruise
    (the autopilot cannot reach the cruise on it), so which corners are worth moving depends
    on the speed, and the speed on the corners (a second such round gained no trial of
    docs/results' 0-39 at auto speed)."""
    again = best_flown_speed(problem, polish_as_flown(problem, flight, merge=True))
    return again if again.energy_j < flight.energy_j else flight


def _any_angle_flights(problem: Problem, route: AnyAngleRoute, speed_mps: float,
                       automatic: bool) -> list[Flight]:
    """The any-angle route's two flights: its legs' ends as waypoints
    (`result.flight_from_waypoints`), and its lattice walk string-pulled like any lattice
    path (`result.flight_from_cells`: other corners, sometimes cheaper as flown; on the
    paper's trials 0-19 the two together won 90.0 %, the legs alone 85.8 %, the walk alone
    86.9 %). At `speed_mps`, or (automatic) made at the speed best for its legs and then
    flown at their best flown speed."""
    made_mps = best_speed_mps(problem, problem.to_metres(route.waypoint_cells)) if automatic \
        else speed_mps
    flights = [flight_from_waypoints(problem, route.cells, route.waypoint_cells, made_mps),
               flight_from_cells(problem, route.cells, made_mps)]
    return [best_flown_speed(problem, f) for f in flights] if automatic else flights


__all__ = ["least_energy_flight", "flown_legs_route", "legs_route_at", "LegsRoute", "leg_table",
           "LEG_MOVES"]
