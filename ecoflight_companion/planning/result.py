"""What every planner returns, and the one way a lattice path becomes a flight.

`flight_from_cells` turns a lattice path into the flown waypoints at a cruise
speed and costs them (`waypoints.flight_cells`: simplified at the speed it
will be flown, every segment and every corner cut clear of the buildings by
distance, no two waypoints closer than the acceptance radius, none collinear)
and `PlanResult` holds the outcome, for EcoFlight and the baselines alike.
What a request computes twice (the same flight costed again, the same path
simplified at another speed) is computed once (`Problem.memo`).

Every flight is costed the way the autopilot flies it (`flown`: the flight
model's legs with their acceleration, corner speeds and stop at the goal,
`flight_model.mission_flight`, for a model with a power curve; the paper
model, which has none, by its own constant-speed `path_energy_j`). The
simplification and polish rank their edits with the model's fast
constant-speed sum; which flight is returned, and the energy reported, is
the flight model's. EcoFlight then refines the flight it chose with every
edit judged by the flight model (`polish_as_flown`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from scipy.optimize import minimize_scalar

from ecoflight_companion.energy import EnergyModel, Wind, path_best_speed_mps
from ecoflight_companion.energy.flight_model import mission_flight
from ecoflight_companion.planning.problem import Problem, path_cost
from ecoflight_companion.energy.vehicle_limits import profile_limits
from ecoflight_companion.planning.refine import refine_waypoints
from ecoflight_companion.planning.waypoints import flight_cells

#: Speeds scanned over the profile's range before the flown speed is refined, and how close
#: (m/s) the refinement gets: 1 mm/s off moves the energy 1e-6 of itself on the bundled
#: city's demo route, and each step is a flight-model run (1e-5 took 30 more per plan).
FLOWN_SPEED_SCAN = 13
FLOWN_SPEED_XTOL_MPS = 1e-3
#: `polish_as_flown`'s step sizes (cells, coarse to fine), sweeps per step, and how many of
#: a corner's moves, best first by the constant-speed sum, it flies (the flight model)
#: before it takes the cheapest. On the rotorcraft's 180 trials 0-19 of docs/results,
#: EcoFlight won 87.2 % so (81.7 % without), 90.0 % flying every move, which on the bundled
#: city's demo route took 405 more flight-model runs per plan where this takes 55 (of 170).
#: With every candidate refined so (`candidates.least_energy_flight`), 166 of those 180
#: trials, and flying 12 moves a corner 167, steps of (8, 4, 2, 1) 168: kept as it is.
FLOWN_POLISH_STEPS = (4, 2, 1)
FLOWN_POLISH_ROUNDS = 2
FLOWN_POLISH_CONFIRM = 4


def flown(model: EnergyModel, waypoints_m: np.ndarray, speed_mps: float, *,
          acceptance_radius_m: float, wind: Wind | Sequence[float] | None = None
          ) -> tuple[float, float]:
    """(energy J, duration s) of flying `waypoints_m` at `speed_mps` as the autopilot does.

    From hovering at the first waypoint to stopping at the last (no take-off or
    landing: they are the same for every path between the same two points).
    A model with a power curve (`power_w`, the rotorcraft model) is flown by
    `flight_model.mission_flight` within the profile's limits and this
    acceptance radius; the paper model, which has only energies per segment,
    by its `path_energy_j` and `path_duration_s`.

    Example
    -------
    >>> from ecoflight_companion.energy import energy_model
    >>> e, t = flown(energy_model(), np.array([[0, 0, 5], [50, 0, 5]]), 8.0,
    ...              acceptance_radius_m=2.0)
    >>> round(e), round(t, 1)              # J, s: from hover, 50 m at 8 m/s, to a stop
    (1754, 11.9)
    """
    points = np.asarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    if len(points) < 2:
        return 0.0, 0.0
    if not hasattr(model, "power_w"):
        return (model.path_energy_j(points, speed_mps, wind),
                model.path_duration_s(points, speed_mps, wind))
    limits = dataclasses.replace(profile_limits(model.profile),
                                 acceptance_radius_m=acceptance_radius_m or None)
    flight = mission_flight(points, speed_mps, limits, model, wind)
    return flight.energy_j, flight.duration_s


@dataclass(frozen=True, eq=False)
class PlanResult:
    """One planned flight.

    Attributes
    ----------
    algorithm : name in `planning.ALGORITHMS`
    cells : int32 [N, 3], the lattice path (voxel indices), start to goal
    waypoints_m : float64 [M, 3], the flown waypoints (voxel centres, ENU metres; a corner
        moved off the lattice path to keep its cut clear is still a free voxel's centre)
    cruise_speed_mps : the ground speed the flight is planned and costed at
    energy_j : `flown` energy of `waypoints_m` at that speed (the mission as flown)
    lattice_energy_j : sum of the lattice edge costs along `cells` at that speed
    energy_before_j : `flown` energy of the lattice path flown cell by cell (before
        simplification), when asked for (`planning.plan`'s `cost_cells`, else None: a
        diagnostic, as dear to cost as a replan); energy_j <= energy_before_j except where
        a corner had to move outwards to keep its cut clear (`waypoints.flight_cells`)
    length_m : of the flown waypoints; duration_s : their `flown` duration
    expansions : A* expansions, summed over every search the plan ran
    planning_s : wall-clock time of the whole plan
    waypoints_before, waypoints_after : len(cells), len(waypoints_m)
    is_bound : True for `direct` (ignores obstacles: a lower bound, never uploadable)
    speed_trials : (speed_mps, energy_j) of every path-and-speed the plan costed
    clearance_m, margin_m : what every flown segment and corner cut keeps from the buildings
        (by distance: `clearance.Keepout`)
    acceptance_radius_m : the autopilot acceptance radius the waypoints were made for
        (corner cut and spacing); give the mission the same (`mission.build_mission`)
    unresolved : rule -> places where the waypoints could not keep it: "chords" (a corner
        whose cut could not be kept clear), "close" (two waypoints nearer than the radius),
        "collinear"; all 0 normally, see `refine.Waypoints`
    widened : True when the least-energy path had a corner no cut could keep clear and
        the plan was made again on the widened lattice (`Problem.widened`): then `cells`
        is that lattice's path (with a vertical climb and descent at its ends)
    """

    algorithm: str
    cells: np.ndarray
    waypoints_m: np.ndarray
    cruise_speed_mps: float
    energy_j: float
    lattice_energy_j: float
    energy_before_j: float | None
    length_m: float
    duration_s: float
    expansions: int
    planning_s: float
    waypoints_before: int
    waypoints_after: int
    is_bound: bool = False
    speed_trials: tuple[tuple[float, float], ...] = field(default=())
    clearance_m: float = 2.0
    margin_m: float = 1.0
    acceptance_radius_m: float = 2.0
    unresolved: dict = field(default_factory=dict)
    widened: bool = False

    def to_dict(self) -> dict:
        """Plain JSON-ready values; `cells` and `waypoints_m` as lists of triples."""
        return {
            "algorithm": self.algorithm,
            "cells": self.cells.tolist(),
            "waypoints_m": self.waypoints_m.tolist(),
            "cruise_speed_mps": self.cruise_speed_mps,
            "energy_j": self.energy_j,
            "lattice_energy_j": self.lattice_energy_j,
            "energy_before_j": self.energy_before_j,
            "length_m": self.length_m,
            "duration_s": self.duration_s,
            "expansions": self.expansions,
            "planning_s": self.planning_s,
            "waypoints_before": self.waypoints_before,
            "waypoints_after": self.waypoints_after,
            "is_bound": self.is_bound,
            "speed_trials": [list(t) for t in self.speed_trials],
            "clearance_m": self.clearance_m,
            "margin_m": self.margin_m,
            "acceptance_radius_m": self.acceptance_radius_m,
            "unresolved": dict(self.unresolved),
            "widened": self.widened,
        }


@dataclass(frozen=True, eq=False)
class Flight:
    """A lattice path flown at one speed: the simplified waypoints and their `flown` energy."""

    cells: np.ndarray
    waypoints_m: np.ndarray
    speed_mps: float
    energy_j: float
    unresolved: dict = field(default_factory=dict)
    pinned_cells: tuple = ()
    polished: bool = False


def with_leads(problem: Problem, cells: np.ndarray,
               pinned: Sequence[int] = ()) -> tuple[np.ndarray, list[int]]:
    """A searched path with the problem's vertical climb and descent around it (a widened
    problem, `Problem.widened`), the tops of both pinned; other paths unchanged."""
    lead_in = problem.lead_in if problem.lead_in is not None else np.empty((0, 3), np.int64)
    lead_out = problem.lead_out if problem.lead_out is not None else np.empty((0, 3), np.int64)
    cells = np.asarray(cells)
    if not (len(lead_in) or len(lead_out)):
        return cells, list(pinned)
    # A searched path starts at start_cell and ends at goal_cell, the tops of the climb
    # and the descent; one with its leads starts and ends at the true start and goal.
    added = (np.array_equal(cells[0], lead_in[0]) if len(lead_in)
             else np.array_equal(cells[-1], lead_out[-1]))
    if added:
        full, pins = cells, [int(p) for p in pinned]
    else:
        pins = [int(p) + len(lead_in) for p in pinned]
        full = np.concatenate([lead_in.astype(cells.dtype), cells,
                               lead_out.astype(cells.dtype)])
    if len(lead_in):
        pins.append(len(lead_in))
    if len(lead_out):
        pins.append(len(full) - 1 - len(lead_out))
    return full, sorted(set(pins))


def _path_energy(problem: Problem, speed_mps: float):
    """The model's constant-speed `path_energy_j` at `speed_mps`, as the simplification and
    the refinement rank their edits with it: each waypoint list once per request
    (`Problem.memo`; the edits, and the polish after them, ask again for lists costed)."""
    model, wind, speed = problem.model, problem.wind, float(speed_mps)

    def energy_j(points_m: np.ndarray) -> float:
        points = np.ascontiguousarray(points_m, dtype=np.float64)
        key = ("path energy", speed, points.shape, points.tobytes())
        known = problem.memo.get(key)
        if known is None:
            known = problem.memo[key] = model.path_energy_j(points, speed, wind)
        return known

    return energy_j


def _local_energy(problem: Problem, speed_mps: float):
    """A batched sub-path energy for the corner polish, or None.

    For n candidate corners between the same points before and after, the
    energy of each sub-path as `path_energy_j` sums it (legs, and the speed
    changes at every vertex, from rest and to rest at its ends), in one call of
    the model's vectorised leg and vertex terms. It only ranks candidates: the
    move taken is confirmed with `path_energy_j` itself, so a model without
    these terms (None here) only makes the polish slower.
    """
    model, wind = problem.model, problem.wind
    legs = getattr(model, "_segments", None)
    vertices = getattr(model, "_vertex_changes", None)
    if legs is None or vertices is None:
        return None
    speed = float(speed_mps)

    def energies(before: np.ndarray, corners: np.ndarray, after: np.ndarray) -> np.ndarray:
        n = len(corners)
        points = np.concatenate([np.broadcast_to(before, (n,) + before.shape),
                                 corners[:, None, :],
                                 np.broadcast_to(after, (n,) + after.shape)], axis=1)
        delta = np.diff(points, axis=1)  # [n, L-1, 3]
        mid_z = points[:, :-1, 2] + 0.5 * delta[..., 2]
        flat = delta.reshape(-1, 3)
        energy, _, velocity = legs(flat, wind.at(mid_z.reshape(-1)),
                                   np.full(len(flat), speed))
        changes = vertices(velocity.reshape(n, -1, 3))
        return energy.reshape(n, -1).sum(axis=1) + changes.sum(axis=1)

    return energies


def flown_in(problem: Problem, waypoints_m: np.ndarray, speed_mps: float) -> tuple[float, float]:
    """`flown` (energy J, duration s) of waypoints in this problem (its model, radius and
    wind), each once per request (`Problem.memo`: the speed searches and the result ask
    again for flights already costed)."""
    points = np.ascontiguousarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    key = ("flown", points.tobytes(), float(speed_mps))
    known = problem.memo.get(key)
    if known is None:
        known = problem.memo[key] = flown(problem.model, points, speed_mps,
                                          acceptance_radius_m=problem.acceptance_radius_m,
                                          wind=problem.wind)
    return known


def best_speed_mps(problem: Problem, waypoints_m: np.ndarray) -> float:
    """`energy.path_best_speed_mps` of waypoints in this problem, each once per request
    (`Problem.memo`: the same waypoints are often made at two speeds)."""
    points = np.ascontiguousarray(waypoints_m, dtype=np.float64).reshape(-1, 3)
    key = ("best speed", points.tobytes())
    known = problem.memo.get(key)
    if known is None:
        known = problem.memo[key] = path_best_speed_mps(problem.model, points, problem.wind)
    return known


def flown_energy_j(problem: Problem, waypoints_m: np.ndarray, speed_mps: float) -> float:
    """`flown` energy (J) of waypoints in this problem (`flown_in`)."""
    return flown_in(problem, waypoints_m, speed_mps)[0]


def _corners_only(points_m: np.ndarray) -> np.ndarray:
    """A lattice path's points without those inside a run of equal moves (the same flight)."""
    if len(points_m) <= 2:
        return points_m
    steps = np.diff(points_m, axis=0)
    turns = np.flatnonzero(np.any(steps[1:] != steps[:-1], axis=1)) + 1
    return points_m[np.concatenate([[0], turns, [len(points_m) - 1]])]


def flight_from_cells(problem: Problem, cells: np.ndarray, speed_mps: float, *,
                      pinned: Sequence[int] = (), polish: bool = False) -> Flight:
    """The waypoints of `cells` at `speed_mps` (`waypoints.flight_cells`), and their energy.

    Without `polish` the corners stay on the lattice path unless a corner cut
    needs them moved; `polish_flight` (which `make_result` applies) does the rest.
    """
    cells, pinned = with_leads(problem, cells, pinned)
    rule = problem.keepout_rule
    made = flight_cells(cells, problem.asked_occ, rule, _path_energy(problem, speed_mps),
                        problem.to_metres, pinned=pinned,
                        acceptance_radius_m=problem.acceptance_radius_m,
                        local_energy_j=_local_energy(problem, speed_mps), polish=polish,
                        sight=problem.sight_memo(cells))
    waypoints = problem.to_metres(made.cells)
    after = flown_energy_j(problem, waypoints, speed_mps)
    pins = tuple(tuple(int(v) for v in cells[p]) for p in pinned if 0 < p < len(cells) - 1)
    return Flight(cells, waypoints, float(speed_mps), after, made.unresolved, pins, polish)


def flight_from_waypoints(problem: Problem, cells: np.ndarray, waypoint_cells: np.ndarray,
                          speed_mps: float) -> Flight:
    """The flight of waypoints whose legs already pass both rules (an any-angle route's,
    `cells` the lattice walk along them), tidied and repaired as `flight_from_cells` does
    after its string pulling (`refine.refine_waypoints`, no polish), and its energy.

    A leg that does not pass is counted in `Flight.unresolved["segments"]`, never flown.
    """
    made = refine_waypoints(waypoint_cells, problem.asked_occ, problem.keepout_rule,
                            _path_energy(problem, speed_mps), problem.to_metres,
                            acceptance_radius_m=problem.acceptance_radius_m,
                            local_energy_j=_local_energy(problem, speed_mps), polish=False)
    waypoints = problem.to_metres(made.cells)
    return Flight(cells, waypoints, float(speed_mps),
                  flown_energy_j(problem, waypoints, speed_mps), made.unresolved)


def polish_flight(problem: Problem, flight: Flight) -> Flight:
    """`flight` with its corners polished (`refine.refine_waypoints`): never dearer
    as flown (a polish the flight model prices higher is not taken)."""
    if flight.polished or len(flight.waypoints_m) <= 2:
        return flight
    waypoints, energy, unresolved = _refined(problem, flight,
                                             _path_energy(problem, flight.speed_mps))
    if energy > flight.energy_j:  # every move lowers the constant-speed sum; not always this
        return dataclasses.replace(flight, polished=True)
    return dataclasses.replace(flight, waypoints_m=waypoints, energy_j=energy,
                               unresolved=unresolved, polished=True)


def _refined(problem: Problem, flight: Flight, energy_j, **polish) -> tuple[np.ndarray, float,
                                                                            dict]:
    """`flight`'s waypoints refined (`refine.refine_waypoints` with `polish` options), its
    edits ranked by the constant-speed sum and judged by `energy_j`: (waypoints m, their
    flown energy J, unresolved)."""
    speed = flight.speed_mps
    made = refine_waypoints(problem.to_cells(flight.waypoints_m), problem.asked_occ,
                            problem.keepout_rule, energy_j, problem.to_metres,
                            pinned_cells=flight.pinned_cells,
                            acceptance_radius_m=problem.acceptance_radius_m,
                            local_energy_j=_local_energy(problem, speed), **polish)
    waypoints = problem.to_metres(made.cells)
    return waypoints, flown_energy_j(problem, waypoints, speed), made.unresolved


def more_unresolved(new: dict, old: dict) -> bool:
    """Whether `new` leaves some rule unresolved in more places than `old` does (both
    `Flight.unresolved`: rule -> count; a rule missing from `old` counts 0)."""
    return any(count > old.get(name, 0) for name, count in new.items())


def polish_as_flown(problem: Problem, flight: Flight, *, merge: bool = False) -> Flight:
    """`flight` refined again (`refine.refine_waypoints`: tidy, repair, prune, polish) with
    every edit judged by the flight model (`flown`) at its speed; never dearer as flown, and
    no rule left unresolved more often.

    `polish_flight` ranks and takes its edits by the model's constant-speed sum, which
    prices a corner by its change of velocity alone; the flight model also charges the
    slowing for the turn, the speeding up after it, and a climb held to the vertical
    limit (issue 14: on the bundled city's docstring route it moved the first corner
    8 m on and 2 m up, 2.9 % cheaper as flown). With `merge`, two neighbouring corners
    may also become one (`refine.refine_waypoints`): an ArduPilot leg ends at rest, so a
    leg fewer can save more than any move of a corner. Each move tried is one flight-model run
    (about 0.1 ms), so it flies only the FLOWN_POLISH_CONFIRM best-ranked moves of a
    corner;
    a model without a power curve (the paper's) is flown as its constant-speed sum, which
    `polish_flight` has minimised already: unchanged.
    """
    if len(flight.waypoints_m) <= 2 or not hasattr(problem.model, "power_w"):
        return flight
    speed = flight.speed_mps

    def energy_j(points_m: np.ndarray) -> float:
        return flown_energy_j(problem, points_m, speed)

    waypoints, energy, unresolved = _refined(
        problem, flight, energy_j, polish_steps=FLOWN_POLISH_STEPS,
        polish_rounds=FLOWN_POLISH_ROUNDS, polish_confirm=FLOWN_POLISH_CONFIRM, merge=merge)
    if energy >= flight.energy_j or more_unresolved(unresolved, flight.unresolved):
        return flight
    return dataclasses.replace(flight, waypoints_m=waypoints, energy_j=energy,
                               unresolved=unresolved)


def flight_at_best_speed(problem: Problem, cells: np.ndarray, *,
                         pinned: Sequence[int] = ()) -> Flight:
    """`flight_from_cells` at the speed that makes this path's flight cheapest.

    The speed best for the lattice path is found first; the path is simplified
    at it; then the speed best for the simplified waypoints is found, and the
    lattice path simplified again at that speed; the cheaper flight of the two
    then gets the speed that flies its waypoints cheapest (`best_flown_speed`).
    """
    if len(cells) < 2:
        return flight_from_cells(problem, cells, problem.model.profile.min_speed_mps,
                                 pinned=pinned)
    speed = best_speed_mps(problem, problem.to_metres(cells))
    first = flight_from_cells(problem, cells, speed, pinned=pinned)
    speed = best_speed_mps(problem, first.waypoints_m)
    second = flight_from_cells(problem, cells, speed, pinned=pinned)
    return best_flown_speed(problem, min(first, second, key=lambda f: f.energy_j))



def flight_at(problem: Problem, cells: np.ndarray, speed: float | str, *,
              pinned: Sequence[int] = ()) -> Flight:
    """The flight of `cells` at the asked speed ("auto": the speed best for this path)."""
    if speed == "auto":
        return flight_at_best_speed(problem, cells, pinned=pinned)
    return flight_from_cells(problem, cells, float(speed), pinned=pinned)

def best_flown_speed(problem: Problem, flight: Flight) -> Flight:
    """`flight` at the cruise speed that makes its `flown` energy least (same waypoints).

    The constant-speed optimum the flight was simplified at ignores the slowing
    for corners and the accelerations after them, which can move the flown
    optimum by several m/s: a scan of FLOWN_SPEED_SCAN speeds over the
    profile's range, then a bounded search between the best one's neighbours.
    """
    if len(flight.waypoints_m) < 2:
        return flight
    p = problem.model.profile

    def energy(v: float) -> float:
        return flown_energy_j(problem, flight.waypoints_m, v)

    scan = np.linspace(p.min_speed_mps, p.max_speed_mps, FLOWN_SPEED_SCAN)
    best = int(np.argmin([energy(v) for v in scan]))
    low, high = scan[max(best - 1, 0)], scan[min(best + 1, len(scan) - 1)]
    found = minimize_scalar(energy, bounds=(low, high), method="bounded",
                            options={"xatol": FLOWN_SPEED_XTOL_MPS})
    if not found.fun < flight.energy_j:
        return flight
    return dataclasses.replace(flight, speed_mps=float(found.x), energy_j=float(found.fun))


def cell_by_cell_energy_j(problem: Problem, result: PlanResult) -> float:
    """`flown` energy (J) of `result`'s lattice path flown cell by cell (each run of equal
    moves as one leg) at its cruise speed: what its waypoints save (`energy_before_j`). A
    bound's own energy (its cells are the straight line it flies)."""
    if result.is_bound:
        return result.energy_j
    return flown_energy_j(problem, _corners_only(problem.to_metres(result.cells)),
                          result.cruise_speed_mps)


def make_result(
    algorithm: str,
    problem: Problem,
    flight: Flight,
    *,
    expansions: int,
    started_s: float,
    is_bound: bool = False,
    speed_trials: Sequence[tuple[float, float]] = (),
) -> PlanResult:
    """Assemble the PlanResult of a flight (`started_s` from time.perf_counter()).

    The flight is polished first (`polish_flight`; not a bound), and its polished
    energy is the last of the speed trials.
    """
    if not is_bound and not flight.polished:
        polished = polish_flight(problem, flight)
        if speed_trials and polished.energy_j != flight.energy_j:
            speed_trials = list(speed_trials) + [(polished.speed_mps, polished.energy_j)]
        flight = polished
    speed = flight.speed_mps
    waypoints = flight.waypoints_m
    moving = len(waypoints) > 1
    return PlanResult(
        algorithm=algorithm,
        cells=np.asarray(flight.cells, dtype=np.int32),
        waypoints_m=waypoints,
        cruise_speed_mps=speed,
        energy_j=flight.energy_j,
        lattice_energy_j=path_cost(flight.cells, problem.energy_table(speed)),
        energy_before_j=None,
        length_m=float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum()),
        duration_s=flown_in(problem, waypoints, speed)[1] if moving else 0.0,
        expansions=int(expansions),
        planning_s=time.perf_counter() - started_s,
        waypoints_before=len(flight.cells),
        waypoints_after=len(waypoints),
        is_bound=is_bound,
        speed_trials=tuple((float(s), float(e)) for s, e in speed_trials)
        or ((speed, flight.energy_j),),
        clearance_m=problem.clearance_m,
        margin_m=problem.margin_m,
        acceptance_radius_m=problem.acceptance_radius_m,
        unresolved=dict(flight.unresolved),
        widened=problem.lead_in is not None,
    )
