"""The paper's baselines, on the same lattice, occupancy and A* core as EcoFlight.

The paper (Evaluation): "Direct Path ignores obstacles entirely, moving in a
straight line from start to goal. Direct Path Distance A* follows the
shortest path until it encounters an obstacle, at which point it runs a
localized and unadjusted A* search to find the shortest detour. Rise and
Traverse first moves along the z-axis to match the destination altitude, then
proceeds linearly to the goal while avoiding obstacles, similar to Direct Path
Distance", "maintaining the preference for upward movement" (Rise and
Traverse section). Plus plain shortest-distance A*.

How each is read here:

- `direct`: the straight segment start -> goal, through whatever stands in
  the way. Its `cells` are the lattice line (`lattice_line`), which may cross
  obstacles; `is_bound` is True and it must never be uploaded.
- `direct_astar`: walk the lattice line; when the next step is not a legal
  move, run a shortest-distance A* from the current cell to the first free
  cell of the line beyond the blocked stretch, inside a box around the two
  (padded by their distance, doubled until a detour is found), then walk on.
- `rise_traverse`: climb (or descend) in the start column to the goal's layer
  (as far as the column's free interval allows), then walk the lattice line to
  the goal as `direct_astar` does, but the detours' A* counts a rising move's
  length at CLIMB_WEIGHT, so going over is preferred to going around.
- `shortest`: shortest-distance A* over the whole grid.

The obstacle-aware ones are then flown like EcoFlight (`result.flight_from_cells`): the
same line-of-sight simplification, which never raises their energy; the top
of Rise and Traverse's climb stays a waypoint so the climb stays vertical.
With speed "auto" each path is flown at the speed best for it
(`result.flight_at_best_speed`), the fairest comparison with EcoFlight.
"""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from ecoflight_companion.energy import path_best_speed_mps
from ecoflight_companion.planning.astar import lattice_search
from ecoflight_companion.planning.problem import Problem
from ecoflight_companion.planning.result import (
    Flight,
    PlanResult,
    best_flown_speed,
    flown_energy_j,
    flight_at,
    make_result,
)
from ecoflight_companion.planning.clearance import segment_is_clear

#: Rise and Traverse's detours count the length of rising moves at this weight.
CLIMB_WEIGHT = 0.5


def lattice_line(a_cell: Sequence[int], b_cell: Sequence[int]) -> np.ndarray:
    """The lattice path nearest the straight segment a -> b (int64 [N, 3]).

    N - 1 = the Chebyshev distance; cell i rounds a + (b - a) * i / (N - 1), so
    consecutive cells are 26-neighbours.

    Example
    -------
    >>> lattice_line((0, 0, 0), (4, 2, 0)).tolist()
    [[0, 0, 0], [1, 1, 0], [2, 1, 0], [3, 2, 0], [4, 2, 0]]
    """
    a = np.asarray(a_cell, dtype=np.int64)
    d = np.asarray(b_cell, dtype=np.int64) - a
    steps = int(np.abs(d).max())
    if steps == 0:
        return a[None, :].copy()
    i = np.arange(steps + 1)[:, None]
    return a + (2 * d * i + steps) // (2 * steps)  # exact round-half-up in integers


def _detour(problem: Problem, a, b, table: np.ndarray) -> tuple[np.ndarray, int]:
    """Cheapest path a -> b under `table` inside a box around them, grown until found."""
    occ = problem.occ
    a, b = np.asarray(a), np.asarray(b)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    pad = max(4, int(np.abs(b - a).max()))
    spent = 0
    while True:
        x0, y0, z0 = np.maximum(lo - pad, 0)
        x1, y1, z1 = np.minimum(hi + pad + 1, (occ.nx, occ.ny, occ.nz))
        search = lattice_search(occ, a, b, table, box=(x0, x1, y0, y1, z0, z1))
        spent += search.expansions
        whole = (x0, y0, z0, x1, y1, z1) == (0, 0, 0, occ.nx, occ.ny, occ.nz)
        if search.found or whole:
            return search.cells, spent
        pad *= 2


def follow_line(problem: Problem, a, b, table: np.ndarray) -> tuple[np.ndarray, int]:
    """Walk the lattice line a -> b, detouring around blocked stretches (A* under `table`)."""
    occ = problem.occ
    line = lattice_line(a, b)
    free = occ.is_free(line[:, 0], line[:, 1], line[:, 2])
    path = [line[:1]]
    spent = 0
    i = 0
    while i < len(line) - 1:
        if free[i + 1] and segment_is_clear(occ, line[i], line[i + 1]):
            path.append(line[i + 1: i + 2])
            i += 1
            continue
        # the first free line cell ahead (the goal at worst: it is free)
        rejoin = i + 1 + int(np.flatnonzero(free[i + 1:])[0])
        cells, used = _detour(problem, line[i], line[rejoin], table)
        spent += used
        if not len(cells):
            if rejoin == len(line) - 1:
                raise problem.no_path()
            cells, used = _detour(problem, line[i], line[-1], table)
            spent += used
            if not len(cells):
                raise problem.no_path()
            rejoin = len(line) - 1
        path.append(cells[1:])
        i = rejoin
    return np.concatenate(path), spent


def plan_shortest(problem: Problem, speed: float | str = "auto") -> PlanResult:
    """Plain shortest-distance A* over the whole grid (same core, a length table)."""
    started = time.perf_counter()
    problem.check_pockets()
    search = problem.full_search(problem.distance_table())
    return make_result("shortest", problem, flight_at(problem, search.cells, speed),
                       expansions=search.expansions, started_s=started)


def plan_direct_astar(problem: Problem, speed: float | str = "auto") -> PlanResult:
    """Direct Path Distance A*: the straight line, with local shortest detours."""
    started = time.perf_counter()
    problem.check_pockets()
    cells, spent = follow_line(problem, problem.start_cell, problem.goal_cell,
                                problem.distance_table())
    return make_result("direct_astar", problem, flight_at(problem, cells, speed),
                       expansions=spent, started_s=started)


def plan_rise_traverse(problem: Problem, speed: float | str = "auto") -> PlanResult:
    """Rise and Traverse: to the goal's layer in the start column, then the line with detours."""
    started = time.perf_counter()
    problem.check_pockets()
    (sx, sy, sz), goal = problem.start_cell, problem.goal_cell
    low, high = problem.occ.min_free_iz[sy, sx], problem.occ.max_free_iz[sy, sx]
    top = int(np.clip(goal[2], low, high))
    step = 1 if top >= sz else -1
    rise = np.array([(sx, sy, z) for z in range(sz, top + step, step)], dtype=np.int64)
    cells, spent = follow_line(problem, rise[-1], goal, problem.distance_table(CLIMB_WEIGHT))
    path = np.concatenate([rise, cells[1:]])
    flight = flight_at(problem, path, speed, pinned=(len(rise) - 1,))
    return make_result("rise_traverse", problem, flight, expansions=spent, started_s=started)


def plan_direct(problem: Problem, speed: float | str = "auto") -> PlanResult:
    """Direct Path: the straight segment, ignoring obstacles (a bound, never flown)."""
    started = time.perf_counter()
    cells = lattice_line(problem.start_cell, problem.goal_cell)
    ends = problem.to_metres(cells[[0, -1]])
    model, wind = problem.model, problem.wind
    if len(cells) < 2:
        flight = Flight(cells, ends[:1], model.profile.min_speed_mps, 0.0)
    else:
        automatic = speed == "auto"
        if automatic:
            speed = path_best_speed_mps(model, ends, wind)
        energy = flown_energy_j(problem, ends, float(speed))
        flight = Flight(cells, ends, float(speed), energy)
        if automatic:
            flight = best_flown_speed(problem, flight)
    return make_result("direct", problem, flight, expansions=0, started_s=started, is_bound=True)


__all__ = ["lattice_line", "follow_line", "plan_direct", "plan_direct_astar", "plan_rise_traverse",
           "plan_shortest", "CLIMB_WEIGHT"]
