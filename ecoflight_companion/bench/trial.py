"""One trial of the paper's experiment: a city, a start and a goal, every algorithm, one judge.

A trial is named by its `TrialSpec` (the run's identity, the energy model,
the obstacle density, the cruise speed and the trial index) and everything
random in it is derived from ``(run.seed, density, trial)`` alone, through
numpy's `SeedSequence`. So trials can run in any order, on any process or
machine, and be resumed: the same spec always gives the same record
(timings aside). The city and the start/goal pair do not depend on the
speed or the model, so every speed and model is compared on the same
cities (a paired comparison).

Every algorithm's path is judged the same way (`evaluate`): its waypoints
as flown at the path's cruise speed (`planning.result.flown`: the flight
model for the rotorcraft model, the paper model's constant-speed sum for the
paper model), and the lattice energy (the sum of the edge-cost table along the
lattice cells, which is what EcoFlight minimises). Every path but Direct's
is checked legal against the same occupancy the planner used; Direct ignores
obstacles and is recorded as a bound.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import ndimage

from ecoflight_companion import maps
from ecoflight_companion.bench.judge import flown_track_clear
from ecoflight_companion.energy import EnergyModel, energy_model
from ecoflight_companion.errors import EcoFlightError, NoPathError, PlanInputError
from ecoflight_companion.planning import ALGORITHMS, PlanResult, plan
from ecoflight_companion.planning.problem import path_cost
from ecoflight_companion.planning.result import flown
from ecoflight_companion.planning.clearance import segment_is_clear
from ecoflight_companion.planning.costs import edge_cost_table

#: Start/goal pairs drawn before a trial gives up on its city.
MAX_ENDPOINT_DRAWS = 1000

#: Record fields that hold wall-clock measurements (they differ run to run).
TIMING_FIELDS = ("planning_s", "trial_s")

# Independent random streams of one trial (the first entry of the spawn key).
_CITY_STREAM, _ENDPOINT_STREAM = 0, 1


@dataclass(frozen=True)
class RunConfig:
    """What makes two trial records comparable: the same seed, map size and rules.

    Densities, speeds, models and the trial count are not part of it: a run can
    be extended with more of them and stay one run.
    """

    seed: int = 0
    size: tuple[int, int, int] = (100, 100, 30)  # nx, ny, nz cells
    resolution_m: float = 1.0
    clearance_m: float = 1.0  # the paper: at least one unit above the obstacle beneath
    margin_m: float = 0.0  # the paper's obstacles are cells, not dilated
    algorithms: tuple[str, ...] = ALGORITHMS

    def to_json(self) -> dict:
        """The fields as plain JSON values."""
        return {**asdict(self), "size": list(self.size), "algorithms": list(self.algorithms)}

    @classmethod
    def from_json(cls, data: dict) -> "RunConfig":
        """Inverse of `to_json`."""
        return cls(**{**data, "size": tuple(data["size"]), "algorithms": tuple(data["algorithms"])})


@dataclass(frozen=True)
class TrialSpec:
    """One unit of work: every algorithm on one city at one speed with one model."""

    run: RunConfig = field(compare=False)
    model: str
    density: float
    speed: str  # canonical text: "0.3", "3" or "auto"
    trial: int

    @property
    def key(self) -> tuple[str, float, str, int]:
        """The trial's name inside a run (what resume compares)."""
        return (self.model, self.density, self.speed, self.trial)


def record_key(record: dict) -> tuple[str, float, str, int]:
    """The `TrialSpec.key` of a finished trial's record."""
    return (record["model"], record["density"], record["speed"], record["trial"])


def _rng(run: RunConfig, stream: int, density: float, trial: int) -> np.random.Generator:
    # Density enters as an integer (per ten thousand) so 0.3 and 0.30000000000000004 agree.
    seq = np.random.SeedSequence(run.seed, spawn_key=(stream, round(density * 10_000), trial))
    return np.random.default_rng(seq)


def city_seed(run: RunConfig, density: float, trial: int) -> int:
    """The `maps.random_city` seed of trial `trial` at `density`."""
    return int(_rng(run, _CITY_STREAM, density, trial).integers(2**63))


def make_city(run: RunConfig, density: float, trial: int) -> maps.ObstacleMap:
    """The random city of trial `trial` at `density` (same arguments, same city)."""
    nx, ny, nz = run.size
    return maps.random_city(
        nx, ny, nz, density, resolution=run.resolution_m, seed=city_seed(run, density, trial)
    )


def draw_endpoints(
    city: maps.ObstacleMap, occupancy: maps.Occupancy, run: RunConfig, density: float, trial: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """Draw the start and goal of a trial as the paper does.

    Each is a uniformly random column that has a free voxel, at a uniformly
    random free layer of that column, so it is at least the clearance above
    the obstacle beneath it. The pair is drawn again until start and goal are
    distinct and joined by some legal path (the paper's drone "may fly around
    or above obstacles"; a dense city can wall a pocket off).

    Connectivity is that of free voxels through shared faces: a lattice move
    is legal only if the whole box it spans is free (`planning.astar`), so
    any legal path can be replaced by face steps inside those boxes, and every
    face step is itself a legal move.

    Returns
    -------
    start_m, goal_m : float [3] arrays, voxel centres in the map's ENU frame.
    draws : int, pairs drawn (1 when the first pair was joined).

    Raises
    ------
    PlanInputError
        When no joined pair turns up in `MAX_ENDPOINT_DRAWS` draws.
    """
    rng = _rng(run, _ENDPOINT_STREAM, density, trial)
    low, high = occupancy.min_free_iz, occupancy.max_free_iz
    layers = np.arange(occupancy.nz)
    free = (layers >= low[..., None]) & (layers <= high[..., None])  # [ny, nx, nz]
    component, _ = ndimage.label(free)  # default structure: face neighbours
    columns = np.flatnonzero(high >= low)
    for draws in range(1, MAX_ENDPOINT_DRAWS + 1):
        if columns.size == 0:
            break
        cells = []
        for _ in range(2):
            iy, ix = np.unravel_index(rng.choice(columns), low.shape)
            cells.append((int(ix), int(iy), int(rng.integers(low[iy, ix], high[iy, ix] + 1))))
        (ax, ay, az), (bx, by, bz) = cells
        if cells[0] != cells[1] and component[ay, ax, az] == component[by, bx, bz]:
            start, goal = (np.array(maps.cell_to_enu(city, *c), dtype=float) for c in cells)
            return start, goal, draws
    raise PlanInputError(
        f"trial {trial} at density {density}: no start and goal joined by a path in "
        f"{MAX_ENDPOINT_DRAWS} draws; expected a city with room to fly."
    )


def is_legal(city: maps.ObstacleMap, occupancy: maps.Occupancy, cells: np.ndarray,
             waypoints_m: np.ndarray) -> bool:
    """Whether a path keeps to free voxels, under the planner's own rule.

    Every lattice step and every flown segment must be clear by
    `clearance.segment_is_clear` (every voxel the segment touches is free),
    and every waypoint must be a voxel centre (where that rule applies).
    """
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 3)
    points = np.asarray(waypoints_m, dtype=float).reshape(-1, 3)
    waypoint_cells = np.column_stack(maps.enu_to_cell(city, *points.T))
    centres = np.column_stack(maps.cell_to_enu(city, *waypoint_cells.T))
    if len(cells) == 0 or not np.allclose(centres, points, atol=1e-6):
        return False
    return all(segment_is_clear(occupancy, a, b)
               for path in (cells, waypoint_cells) for a, b in zip(path[:-1], path[1:]))


def evaluate(result: PlanResult, city: maps.ObstacleMap, occupancy: maps.Occupancy,
             model: EnergyModel) -> dict:
    """The one judge of every algorithm's `PlanResult`: a JSON-ready dict.

    ``energy_j`` and ``duration_s`` are the waypoints as flown at the path's
    cruise speed (`planning.result.flown`: the flight model for the rotorcraft
    model, the paper model's own constant-speed sum for the paper model); ``lattice_energy_j`` the model's edge costs along the lattice
    cells at that speed; ``legal`` is `is_legal`, or None for a bound; ``track_clear``
    whether the flight as the autopilot flies it, its corners cut at the acceptance
    radius, keeps the clearance and margin from every building (`judge.flown_track_clear`,
    independent of the planners' own rules), or None for a bound; ``unresolved`` what the
    planner itself reported it could not make keep its rules (`PlanResult.unresolved`).
    """
    waypoints = np.asarray(result.waypoints_m, dtype=float)
    speed = float(result.cruise_speed_mps)
    energy_j, duration_s = flown(model, waypoints, speed,
                                 acceptance_radius_m=result.acceptance_radius_m)
    table = edge_cost_table(model, city.resolution, city.vertical_resolution, speed)
    return {
        "status": "ok",
        "bound": bool(result.is_bound),
        "legal": None if result.is_bound else is_legal(city, occupancy, result.cells, waypoints),
        "track_clear": None if result.is_bound else flown_track_clear(
            city.heights, city.resolution, waypoints, acceptance_radius_m=result.acceptance_radius_m,
            clearance_m=result.clearance_m, margin_m=result.margin_m),
        "unresolved": dict(result.unresolved),
        "energy_j": energy_j,
        "lattice_energy_j": path_cost(result.cells, table),
        "length_m": float(np.linalg.norm(np.diff(waypoints, axis=0), axis=1).sum()),
        "duration_s": duration_s,
        "cruise_speed_mps": speed,
        "cells": len(result.cells),
        "expansions": int(result.expansions),
        "planning_s": float(result.planning_s),
        "waypoints_m": np.round(waypoints, 3).tolist(),
    }


def run_trial(spec: TrialSpec) -> dict:
    """Run every algorithm of `spec.run` on the trial's city; the trial's record.

    The record holds the spec's key fields, the city's seed and measured
    density, the start and goal, and per algorithm either the `evaluate`
    figures or a status ("no_path", or "error" with the message) — one
    algorithm failing does not lose the trial.

    Example
    -------
    >>> spec = TrialSpec(RunConfig(size=(20, 20, 10)), "paper", 0.3, "3", 0)
    >>> sorted(run_trial(spec)["results"]) == sorted(spec.run.algorithms)
    True
    """
    began = time.perf_counter()
    run = spec.run
    city = make_city(run, spec.density, spec.trial)
    occupancy = maps.occupancy(city, clearance_m=run.clearance_m, margin_m=run.margin_m)
    start, goal, draws = draw_endpoints(city, occupancy, run, spec.density, spec.trial)
    model = energy_model(spec.model)
    speed = "auto" if spec.speed == "auto" else float(spec.speed)
    results = {}
    for algorithm in run.algorithms:
        try:
            result = plan(city, start, goal, model, algorithm=algorithm, speed=speed,
                          clearance_m=run.clearance_m, margin_m=run.margin_m)
            results[algorithm] = evaluate(result, city, occupancy, model)
        except NoPathError as error:
            results[algorithm] = {"status": "no_path", "message": str(error)}
        except (EcoFlightError, ArithmeticError, ValueError) as error:
            # A baseline that cannot handle a city is a finding, not a reason to lose the run.
            results[algorithm] = {"status": "error", "message": f"{type(error).__name__}: {error}"}
    return {
        "model": spec.model,
        "density": spec.density,
        "speed": spec.speed,
        "trial": spec.trial,
        "city_seed": city_seed(run, spec.density, spec.trial),
        "density_actual": float(maps.density(city)),
        "start_m": start.round(3).tolist(),
        "goal_m": goal.round(3).tolist(),
        "endpoint_draws": draws,
        "results": results,
        "trial_s": time.perf_counter() - began,
    }


def warm_up() -> None:
    """Run one tiny trial so this process has the planner's compiled kernels loaded.

    Called once per worker before its trials, so that no trial's planning
    time includes numba compiling or loading its cache.
    """
    run_trial(TrialSpec(RunConfig(size=(12, 12, 6)), "paper", 0.3, "auto", 0))


def without_timings(record: dict) -> dict:
    """A copy of `record` without the wall-clock fields (for comparing runs)."""
    out = {k: v for k, v in record.items() if k not in TIMING_FIELDS}
    out["results"] = {
        name: {k: v for k, v in entry.items() if k not in TIMING_FIELDS}
        for name, entry in record["results"].items()
    }
    return out
