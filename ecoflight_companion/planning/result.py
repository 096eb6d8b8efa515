"""What every planner returns, and the one way a lattice path becomes a flight.

`fly` turns a lattice path into the flown waypoints at a cruise speed
(simplified at the speed it will be flown, so the shortcut never raises the
energy that is reported) and `PlanResult` holds the outcome, for EcoFlight
and the baselines alike.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from ecoflight_companion.energy import path_best_speed_mps
from ecoflight_companion.planning.problem import Problem, path_cost
from ecoflight_companion.waypoints import simplify


@dataclass(frozen=True, eq=False)
class PlanResult:
    """One planned flight.

    Attributes
    ----------
    algorithm : name in `planning.ALGORITHMS`
    cells : int32 [N, 3], the lattice path (voxel indices), start to goal
    waypoints_m : float64 [M, 3], the flown waypoints (voxel centres, ENU metres)
    cruise_speed_mps : the ground speed the flight is planned and costed at
    energy_j : `model.path_energy_j` of `waypoints_m` at that speed (the flown mission)
    lattice_energy_j : sum of the lattice edge costs along `cells` at that speed
    energy_before_j : `path_energy_j` of the lattice path flown cell by cell (before
        simplification); energy_j <= energy_before_j
    length_m, duration_s : of the flown waypoints
    expansions : A* expansions, summed over every search the plan ran
    planning_s : wall-clock time of the whole plan
    waypoints_before, waypoints_after : len(cells), len(waypoints_m)
    is_bound : True for `direct` (ignores obstacles: a lower bound, never uploadable)
    speed_trials : (speed_mps, energy_j) of every path-and-speed the plan costed
    """

    algorithm: str
    cells: np.ndarray
    waypoints_m: np.ndarray
    cruise_speed_mps: float
    energy_j: float
    lattice_energy_j: float
    energy_before_j: float
    length_m: float
    duration_s: float
    expansions: int
    planning_s: float
    waypoints_before: int
    waypoints_after: int
    is_bound: bool = False
    speed_trials: tuple[tuple[float, float], ...] = field(default=())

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
        }


@dataclass(frozen=True, eq=False)
class Flight:
    """A lattice path flown at one speed: the simplified waypoints and their energy."""

    cells: np.ndarray
    waypoints_m: np.ndarray
    speed_mps: float
    energy_j: float
    energy_before_j: float


def fly(problem: Problem, cells: np.ndarray, speed_mps: float, *,
        pinned: Sequence[int] = ()) -> Flight:
    """Simplify `cells` at `speed_mps` (never raising the energy) and cost the flight."""
    model, wind = problem.model, problem.wind

    def energy_j(points_m: np.ndarray) -> float:
        return model.path_energy_j(points_m, speed_mps, wind)

    keep = simplify(cells, problem.occ, energy_j, problem.to_metres, pinned=pinned)
    waypoints = problem.to_metres(cells[keep])
    before = energy_j(problem.to_metres(cells)) if len(cells) > 1 else 0.0
    after = energy_j(waypoints) if len(waypoints) > 1 else 0.0
    return Flight(cells, waypoints, float(speed_mps), after, before)


def fly_best_speed(problem: Problem, cells: np.ndarray, *, pinned: Sequence[int] = ()) -> Flight:
    """`fly` at the speed that makes this path's flight cheapest.

    The speed best for the lattice path is found first; the path is simplified
    at it; then the speed best for the simplified waypoints is found, and the
    lattice path simplified again at that speed, which is the one reported.
    """
    if len(cells) < 2:
        return fly(problem, cells, problem.model.profile.min_speed_mps, pinned=pinned)
    speed = path_best_speed_mps(problem.model, problem.to_metres(cells), problem.wind)
    first = fly(problem, cells, speed, pinned=pinned)
    speed = path_best_speed_mps(problem.model, first.waypoints_m, problem.wind)
    second = fly(problem, cells, speed, pinned=pinned)
    return min(first, second, key=lambda f: f.energy_j)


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
    """Assemble the PlanResult of a flight (`started_s` from time.perf_counter())."""
    model, wind, speed = problem.model, problem.wind, flight.speed_mps
    waypoints = flight.waypoints_m
    moving = len(waypoints) > 1
    return PlanResult(
        algorithm=algorithm,
        cells=np.asarray(flight.cells, dtype=np.int32),
        waypoints_m=waypoints,
        cruise_speed_mps=speed,
        energy_j=flight.energy_j,
        lattice_energy_j=path_cost(flight.cells, problem.energy_table(speed)),
        energy_before_j=flight.energy_before_j,
        length_m=float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum()),
        duration_s=model.path_duration_s(waypoints, speed, wind) if moving else 0.0,
        expansions=int(expansions),
        planning_s=time.perf_counter() - started_s,
        waypoints_before=len(flight.cells),
        waypoints_after=len(waypoints),
        is_bound=is_bound,
        speed_trials=tuple((float(s), float(e)) for s, e in speed_trials)
        or ((speed, flight.energy_j),),
    )
