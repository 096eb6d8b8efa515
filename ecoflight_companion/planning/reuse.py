"""A replan that reuses the previous plan's flight: only its head is built again.

A daemon replans to the same goal from wherever the vehicle has got to. A
vehicle flying the last plan's mission is on its track, and the rest of that
flight was refined as flown with the rest: a replan (`replan_flight`) from a
start within TRACK_TOLERANCE_M of the kept flight's legs flies it on
(`continued_flight`): the start, then the kept waypoints from the end of the
leg it is on, tidied and repaired near the start, every rule checked on the
whole list. No search is made; its lattice path is the walk along its legs.

A start off the track (blown aside, or a new start) gets a search: the kept
goal tree (`replan`) answers it, and the new least-cost path usually meets
the previous plan's lattice path after a short head; from the first cell they
share, the rest of the old path is least-cost too. The previous flight's
waypoints past that cell were already simplified, tidied, repaired and
polished against the same occupancy and keep-out, so the replan

1. searches the table of the route the last plan flew (EcoFlight's own path or
   the flown-legs route, `candidates`) again, from its kept tree: the least
   cost a fresh search of that table finds, exactly; or, when the last plan
   flew its any-angle route (no tree is kept for it), flies one straight leg on
   to that route where one is clear (`any_angle_head`), else makes the route
   again from the new start (`any_angle.any_angle_route`);
2. joins the new path to the old one at their first shared cell (`join`) and
   takes the first old waypoint past it;
3. string-pulls only the head, the path up to that waypoint
   (`waypoints.simplify`), and refines head and tail together, the tail's
   waypoints past its first two held (`refine.refine_waypoints`: only the head
   and the waypoints around the join move; the rules are checked on the whole
   list).

A path that does not join the old one (or joins it past its last corner), or
a rebuilt flight that leaves more of a rule unresolved than the old one did,
gets its flight made whole (`result.flight_from_cells`, polished, then refined
as flown, as a fresh plan refines its flight). Either way the new flight is
costed with the flight model, at its best flown speed with "auto"
(`result.best_flown_speed`). When nothing is kept for the request (none yet,
or the last plan was made on the widened lattice, `Problem.widened`), or the
flight has a corner cut unresolved, `replan_flight` returns None and the
caller plans as usual (widening the lattice if need be); `remember` keeps the
flight of that plan. A replan keeps the last plan's choice of route and its
speed for the head, so its flown energy is close to a fresh plan's, not equal
(tests/test_replan.py states the tolerance; the spread measured on the
bundled city and the Malmö map is in docs/results/plan_speed.md).
"""

from __future__ import annotations

import hashlib
import pickle
import time
from dataclasses import dataclass

import numpy as np

from ecoflight_companion.planning import replan
from ecoflight_companion.planning.any_angle import any_angle_route, searched_route, slack_problem
from ecoflight_companion.planning.clearance import lattice_steps, lattice_walk, segment_is_clear
from ecoflight_companion.planning.problem import Problem
from ecoflight_companion.planning.refine import refine_waypoints
from ecoflight_companion.planning.result import (
    Flight,
    PlanResult,
    _local_energy,
    _path_energy,
    best_flown_speed,
    flight_from_cells,
    flown_energy_j,
    make_result,
    more_unresolved,
    polish_as_flown,
    polish_flight,
)
from ecoflight_companion.planning.waypoints import simplify


#: How far (m) a start may be from the kept flight's legs for a replan to fly that flight on
#: (`continued_flight`): a vehicle flying the mission keeps within its acceptance radius of
#: the legs, cutting corners, plus its position error; farther off, the replan searches.
TRACK_TOLERANCE_M = 5.0


@dataclass(frozen=True, eq=False)
class KeptFlight:
    """What a replan reuses of the last plan of a request key (`flight_key`).

    table: the cost table the route was searched with (its kept tree answers again), or
        None for the any-angle route (`any_angle`, searched again at `speed_mps`);
    cells: the flown lattice path, int64 [N, 3] (for the any-angle route, the walk along
        its waypoints' legs, `clearance.lattice_walk`);
    waypoint_cells: the flight's waypoints as voxels, int64 [M, 3];
    speed_mps: its cruise speed; unresolved: its `Flight.unresolved` (a rebuilt flight may
    leave no more of any rule).
    """

    table: np.ndarray | None
    cells: np.ndarray
    waypoint_cells: np.ndarray
    speed_mps: float
    unresolved: dict


def flight_key(problem: Problem, speed: float | str) -> tuple:
    """What must be the same for a plan to reuse another's flight: the occupancy (map,
    clearance and margin: the kept object), the goal, the radius, the model and wind
    (their pickled digest: a daemon unpickles a new model for every request) and the
    speed asked."""
    digest = hashlib.blake2b(pickle.dumps((problem.model, problem.wind)), digest_size=16)
    return (id(problem.occ), problem.goal_cell, problem.acceptance_radius_m,
            digest.digest(), speed if speed == "auto" else float(speed))


def join(new_cells: np.ndarray, old_cells: np.ndarray) -> tuple[int, int] | None:
    """(i, j): the first cell of `new_cells` that `old_cells` passes too, new_cells[i] ==
    old_cells[j]; None when they share no cell but their last.

    Both least-cost paths to the same goal, their tails from that cell cost the same
    (each is a least-cost path from it), so new_cells[:i] + old_cells[j:] is least-cost.

    Example
    -------
    >>> old = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]])
    >>> new = np.array([[1, 1, 0], [2, 1, 0], [2, 0, 0], [3, 0, 0]])
    >>> join(new, old)
    (2, 2)
    """
    new_keys, old_keys = _cell_keys(new_cells, old_cells)
    shared = np.flatnonzero(np.isin(new_keys, old_keys[:-1]))
    if not len(shared):
        return None
    i = int(shared[0])
    return i, int(np.flatnonzero(old_keys[:-1] == new_keys[i])[-1])


def _cell_keys(*paths: np.ndarray) -> list[np.ndarray]:
    """Each path's cells [N, 3] as one int64 per cell, the same for equal cells."""
    arrays = [np.asarray(p, dtype=np.int64).reshape(-1, 3) for p in paths]
    low = np.min([a.min(axis=0) for a in arrays if len(a)], axis=0)
    dims = np.max([a.max(axis=0) for a in arrays if len(a)], axis=0) - low + 1
    return [np.ravel_multi_index(tuple((a - low).T), tuple(dims)) for a in arrays]


def rebuild_flight(problem: Problem, cells: np.ndarray, kept: KeptFlight,
                   speed_mps: float) -> Flight | None:
    """The flight of a least-cost lattice path to `kept`'s goal, made of a new head and
    `kept`'s waypoints past the join (`join`), at `speed_mps`; None when the paths do not
    join before the last kept corner, or a rule is left unresolved more often than in
    `kept`.

    `cells` (of the asked lattice, not widened) is followed up to the join and
    `kept.cells` from there (the returned flight's `cells`): a path of the same least
    cost. Polished, near the head only, at `speed_mps`.
    """
    at = join(cells, kept.cells)
    if at is None:
        return None
    i, j = at
    cells = np.concatenate([cells[:i], kept.cells[j:]])
    anchors = _anchors(kept)
    # the first kept waypoint past the join (by its lattice cell): the head ends there
    tail = next((m for m in range(1, len(anchors)) if anchors[m] > j), None)
    if tail is None or tail == len(anchors) - 1:
        return None  # nothing to reuse but the goal
    end = i + anchors[tail] - j
    head = np.ascontiguousarray(cells[:end + 1], dtype=np.int64)
    energy_j = _path_energy(problem, speed_mps)
    rule = problem.keepout_rule
    keep = simplify(head, problem.occ, energy_j, problem.to_metres, keepout=rule)
    # the head ends at the kept waypoint itself (off the path, if a polish moved it); the
    # segment to it is judged with the rest (`Waypoints.unresolved["segments"]`)
    waypoint_cells = np.concatenate([head[keep[:-1]], kept.waypoint_cells[tail:]])
    # held: the tail past its first two waypoints (already refined)
    held = [tuple(int(v) for v in c) for c in kept.waypoint_cells[tail + 2:-1]]
    made = refine_waypoints(waypoint_cells, problem.occ, rule, energy_j,
                            problem.to_metres, pinned_cells=held,
                            acceptance_radius_m=problem.acceptance_radius_m,
                            local_energy_j=_local_energy(problem, speed_mps), polish=True)
    if more_unresolved(made.unresolved, kept.unresolved):
        return None  # made whole instead, as a fresh plan makes it
    waypoints = problem.to_metres(made.cells)
    return Flight(cells, waypoints, float(speed_mps),
                  flown_energy_j(problem, waypoints, speed_mps), made.unresolved,
                  polished=True)


def continued_flight(problem: Problem, kept: KeptFlight, speed_mps: float) -> Flight | None:
    """`kept`'s flight flown on from `problem`'s start, for a vehicle on its track: the
    start, then the kept waypoints from the end of the leg it is on, at `speed_mps`; None
    when the start is farther than TRACK_TOLERANCE_M from every kept leg, or the flight
    leaves a rule unresolved more often than `kept` (a leg from the start that is not clear
    counts).

    The kept waypoints were refined as flown for the whole flight and stay as they are,
    but for the first two, which tidy and repair may move or drop (a start within the
    acceptance radius of the next waypoint). Its lattice path is the walk along its legs
    (`clearance.lattice_walk`), as an any-angle flight's: no search is made.
    """
    points = problem.to_metres(kept.waypoint_cells)
    start = np.asarray(problem.start_cell, dtype=np.int64)
    here = problem.to_metres(start[None])[0]
    leg = np.diff(points, axis=0)
    along = np.clip(np.einsum("ij,ij->i", here - points[:-1], leg)
                    / np.maximum(np.einsum("ij,ij->i", leg, leg), 1e-12), 0.0, 1.0)
    off_track_m = np.linalg.norm(points[:-1] + along[:, None] * leg - here, axis=1)
    on = int(np.argmin(off_track_m))
    if off_track_m[on] > TRACK_TOLERANCE_M:
        return None
    ahead = kept.waypoint_cells[on + 1:]
    waypoint_cells = ahead if np.array_equal(ahead[0], start) else np.concatenate(
        [start[None], ahead])
    held = [tuple(int(v) for v in c) for c in waypoint_cells[2:-1]]
    made = refine_waypoints(waypoint_cells, problem.occ, problem.keepout_rule,
                            _path_energy(problem, speed_mps), problem.to_metres,
                            pinned_cells=held, acceptance_radius_m=problem.acceptance_radius_m,
                            local_energy_j=_local_energy(problem, speed_mps), polish=False)
    if more_unresolved(made.unresolved, kept.unresolved):
        return None
    waypoints = problem.to_metres(made.cells)
    return Flight(lattice_walk(made.cells), waypoints, float(speed_mps),
                  flown_energy_j(problem, waypoints, speed_mps), made.unresolved, polished=True)


def any_angle_head(problem: Problem, kept: KeptFlight) -> np.ndarray | None:
    """A lattice path from `problem`'s start along one straight leg to the kept any-angle
    flight, then along its lattice path to the goal; None when no leg is clear.

    The leg goes to the lattice cell of the kept waypoint that makes the trip shortest
    (leg plus the kept flight's legs after it: the next waypoint ahead, for a vehicle on
    its way), or of the next one so ranked whose leg is in clear sight by both rules on
    `any_angle.slack_problem`, as the route's own legs were searched.
    """
    start = np.asarray(problem.start_cell, dtype=np.int64)
    rule = slack_problem(problem).keepout_rule
    anchors = _anchors(kept)
    points = problem.to_metres(kept.waypoint_cells)
    here = problem.to_metres(start[None])[0]
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    after = np.concatenate([np.cumsum(legs[::-1])[::-1], [0.0]])  # from each waypoint on
    for k in np.argsort(np.linalg.norm(points - here, axis=1) + after, kind="stable"):
        cell = np.asarray(kept.cells[anchors[k]], dtype=np.int64)
        if k == 0 or np.array_equal(cell, start):
            continue
        if (segment_is_clear(problem.occ, start, cell)
                and rule.segment_is_clear(here, problem.to_metres(cell[None])[0])):
            return np.concatenate([lattice_steps(start, cell), kept.cells[anchors[k] + 1:]])
    return None


def _anchors(kept: KeptFlight) -> list[int]:
    """For each kept waypoint, the index of its lattice cell in `kept.cells`: its own, or
    (a corner a polish or repair moved off the path) the nearest after the one before."""
    cells = np.asarray(kept.cells, dtype=np.float64)
    last = len(cells) - 1
    path_keys, corner_keys = _cell_keys(kept.cells, kept.waypoint_cells[1:-1])
    order = np.argsort(path_keys, kind="stable")  # a cell met twice: its last visit
    found = np.maximum(np.searchsorted(path_keys[order], corner_keys, side="right") - 1, 0)
    on_path = np.where(path_keys[order][found] == corner_keys, order[found], -1)
    anchors = [0]
    for m, w in enumerate(kept.waypoint_cells[1:-1]):
        k = int(on_path[m]) if on_path[m] >= 0 else None
        if anchors[-1] >= last:
            k = last
        elif k is None or k <= anchors[-1]:
            rest = cells[anchors[-1] + 1:]
            k = anchors[-1] + 1 + int(np.argmin(np.sum((rest - w) ** 2, axis=1)))
        anchors.append(k)
    return anchors + [last]  # the goal


def replan_flight(problem: Problem, speed: float | str) -> PlanResult | None:
    """EcoFlight's plan for `problem` made from the kept flight of the same request key, or
    None (nothing kept, or a corner cut left unresolved: plan as usual).

    Parameters
    ----------
    problem : Problem, the asked one
    speed : "auto" or the fixed cruise speed (m/s), as for `plan_ecoflight`

    Raises
    ------
    NoPathError
        The new start is not connected to the goal.
    """
    started = time.perf_counter()
    key = flight_key(problem, speed)
    kept = replan.kept_flight(key)
    if kept is None:
        return None
    # No pocket check first (`Problem.check_pockets`): the goal's tree has reached the
    # previous start, and a start shut in a pocket exhausts the race's forward search.
    speed_mps = kept.speed_mps if speed == "auto" else float(speed)
    flight, expansions = continued_flight(problem, kept, speed_mps), 0
    if flight is None:
        flight, expansions = _rebuilt(problem, kept, speed_mps)
        if flight is None:
            return None
    if speed == "auto":
        flight = best_flown_speed(problem, flight)
    if flight.unresolved.get("chords") or flight.unresolved.get("segments"):
        return None  # the full plan widens the lattice (`planning.plan`)
    replan.keep_flight(key, _kept(problem, flight, kept.table))
    return make_result("ecoflight", problem, flight, expansions=expansions, started_s=started)


def _rebuilt(problem: Problem, kept: KeptFlight, speed_mps: float) -> tuple[Flight | None, int]:
    """The flight from a start off the kept flight's track, and the expansions of its
    search: a least-cost lattice path (its route's kept tree, or the any-angle route on)
    joined to the kept flight (`rebuild_flight`) or its flight made whole; None when that
    leaves a rule unresolved more often than the kept flight (or no any-angle route)."""
    if kept.table is None:  # the any-angle route: a leg on to it, else searched again
        cells, expansions = any_angle_head(problem, kept), 0
        if cells is None:
            route = any_angle_route(slack_problem(problem), kept.speed_mps)
            if route is None:
                return None, 0  # no route: the full plan says why
            cells, expansions = route.cells, route.expansions
    else:
        search = problem.full_search(kept.table)
        cells, expansions = search.cells, search.expansions
    flight = rebuild_flight(problem, cells, kept, speed_mps)
    if flight is None:  # the route's flight made whole, as a fresh plan makes it
        made = polish_flight(problem, flight_from_cells(problem, cells, speed_mps))
        flight = polish_as_flown(problem, made)
        if more_unresolved(flight.unresolved, kept.unresolved):
            return None, expansions  # worse than the kept one: plan as usual (other routes)
    return flight, expansions


def _kept(problem: Problem, flight: Flight, table: np.ndarray | None) -> KeptFlight:
    waypoint_cells = np.asarray(problem.to_cells(flight.waypoints_m), dtype=np.int64)
    # an any-angle flight is its legs (its corners may have moved off the searched route:
    # `result.polish_as_flown`), a table's route its least-cost lattice path
    cells = lattice_walk(waypoint_cells) if table is None else flight.cells
    return KeptFlight(table, np.asarray(cells, dtype=np.int64), waypoint_cells,
                      float(flight.speed_mps), dict(flight.unresolved))


def remember(asked: Problem, speed: float | str, result: PlanResult, problem: Problem) -> None:
    """Keep the flight of the plan just made (`result`, of `asked`, planned on `problem`:
    `asked` or its widened problem) for the next replan (a no-op when not keeping).

    Nothing is kept (and what was is dropped) for a widened plan: from further along, a
    fresh plan may need no widening (past the tight turn), and it tries the asked lattice
    first. Nor when the path is neither among the request's kept searches
    (`replan.request_searches`: the table it was searched with is kept with it) nor its
    any-angle route (`any_angle.searched_route`: kept with no table).
    """
    key = flight_key(asked, speed)
    cells = np.asarray(result.cells, dtype=np.int64)
    if result.is_bound or len(result.waypoints_m) < 2 or problem is not asked:
        replan.keep_flight(key, None)
        return
    table = next((t for occ, goal, t, c in reversed(replan.request_searches())
                  if occ is problem.occ and goal == problem.goal_cell
                  and c.shape == cells.shape and np.array_equal(c, cells)), None)
    if table is None and searched_route(problem, cells) is None:
        replan.keep_flight(key, None)
        return
    flight = Flight(cells, result.waypoints_m, float(result.cruise_speed_mps), result.energy_j,
                    dict(result.unresolved), polished=True)
    replan.keep_flight(key, _kept(problem, flight, table))
