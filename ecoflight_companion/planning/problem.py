"""One planning request, checked: the occupancy, the snapped start and goal, the tables.

Every algorithm starts from a `Problem`, so they all refuse the same inputs
with the same sentences (PlanInputError) and explain a missing path the same
way (NoPathError: enclosed start, enclosed goal, or a ceiling too low).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from ecoflight_companion import maps
from ecoflight_companion.energy import EnergyModel, Wind, as_wind
from ecoflight_companion.errors import NoPathError, PlanInputError
from ecoflight_companion.planning.lattice import MOVES, move_vectors_m
from ecoflight_companion.planning import replan
from ecoflight_companion.planning.astar import lattice_search
from ecoflight_companion.planning.clearance import Keepout, keepout
from ecoflight_companion.planning.corners import ACCEPTANCE_RADIUS_M
from ecoflight_companion.planning.costs import edge_cost_table

#: Expansions spent, before a search, checking that neither end is shut in a
#: small pocket (a big A* would otherwise exhaust the whole city to learn it).
POCKET_EXPANSIONS = 20_000
#: A path whose certified gap (`gap_bound`) under a changed cost table is at most this is
#: kept for that table without a new search (EcoFlight's speed rounds, its candidate).
GAP_TOLERANCE = 1e-3

# code (dx+1)*9 + (dy+1)*3 + (dz+1) of a move -> its row in MOVES
_MOVE_INDEX = np.full(27, -1, dtype=np.int64)
_MOVE_INDEX[(MOVES[:, 0] + 1) * 9 + (MOVES[:, 1] + 1) * 3 + (MOVES[:, 2] + 1)] = np.arange(26)


def _fmt(point: Sequence[float]) -> str:
    return "(" + ", ".join(f"{float(v):g}" for v in point) + ")"


@dataclass(frozen=True, eq=False)
class Problem:
    """A checked request: map, occupancy, start and goal voxels, model and wind.

    `occ` is the lattice's rule (voxel centres, for the search); `keepout` the
    same clearance and margin as a distance rule, which every flown segment and
    corner cut keeps; `acceptance_radius_m` the autopilot's, for the corner cut
    and the spacing of waypoints.

    A problem made by `widened` searches a stricter lattice between the tops of
    a vertical climb (`lead_in`: the cells from the true start up to, not
    including, `start_cell`) and of a vertical descent (`lead_out`: the cells
    after `goal_cell` down to the true goal); its flown segments are judged by
    `flight_occ`, the asked occupancy.

    `memo` keeps what this request computes more than once and depends only on its
    map, rules, model and wind (shared with its widened problem, which has the same):
    the string pulling's line of sight along each path (`sight_memo`; a path is
    flown at several speeds, and what is in sight does not depend on the speed) and
    the flown energy and duration of waypoints at a speed (`result.flown_in`), their
    constant-speed energy (`result._path_energy`) and their constant-speed best speed
    (`result.best_speed_mps`).
    """

    map: maps.ObstacleMap
    occ: maps.Occupancy
    start_cell: tuple[int, int, int]
    goal_cell: tuple[int, int, int]
    model: EnergyModel
    wind: Wind
    clearance_m: float
    margin_m: float
    keepout: Keepout | None = None
    acceptance_radius_m: float = ACCEPTANCE_RADIUS_M
    flight_occ: maps.Occupancy | None = None
    lead_in: np.ndarray | None = None
    lead_out: np.ndarray | None = None
    memo: dict = field(default_factory=dict, repr=False)

    @property
    def asked_occ(self) -> maps.Occupancy:
        """The occupancy of the asked clearance and margin (what flown segments keep)."""
        return self.occ if self.flight_occ is None else self.flight_occ

    def widened(self) -> "Problem | None":
        """The same request on a lattice whose every voxel is a safe corner, or None.

        Its occupancy has clearance + R and margin + R (R the acceptance radius):
        every point within R of a free voxel centre keeps the asked clearance and
        margin, so a corner cut (which stays within R of its corner) at any
        lattice cell is clear. Start and goal reach it by a vertical climb and a
        vertical descent in their own columns (free at the asked rule, which is
        an interval per column). None if R is 0 or a column has no such layer.
        """
        radius = self.acceptance_radius_m
        if radius <= 0 or self.lead_in is not None:
            return None
        wide = replan.kept_occupancy(self.map, self.clearance_m + radius, self.margin_m + radius)
        ends = []
        for cell in (self.start_cell, self.goal_cell):
            x, y, z = cell
            low, high = int(wide.min_free_iz[y, x]), int(wide.max_free_iz[y, x])
            if low > high or max(low, z) > high:
                return None
            top = max(low, z)
            ends.append(((x, y, top),
                         np.array([(x, y, k) for k in range(z, top)], dtype=np.int64)
                         .reshape(-1, 3)))
        (start, climb), (goal, descent) = ends
        return replace(self, occ=wide, start_cell=start, goal_cell=goal,
                       flight_occ=self.occ, lead_in=climb, lead_out=descent[::-1])

    def sight_memo(self, cells: np.ndarray) -> dict[int, int]:
        """The line-of-sight memo of `waypoints.simplify` for the path `cells` flown under
        `asked_occ` and `keepout` (the same for a widened problem: it is shared; a problem
        made with another keep-out, sharing the memo, gets its own)."""
        key = np.ascontiguousarray(cells, dtype=np.int64).tobytes()
        rule = self.keepout_rule
        return self.memo.setdefault(("sight", key, rule.clearance_m, rule.margin_m), {})

    def to_metres(self, cells: np.ndarray) -> np.ndarray:
        """Voxel centres of cells [N, 3] as ENU metres, float64 [N, 3]."""
        cells = np.asarray(cells)
        return np.column_stack(maps.cell_to_enu(self.map, cells[:, 0], cells[:, 1], cells[:, 2]))

    def to_cells(self, points_m: np.ndarray) -> np.ndarray:
        """The voxels holding ENU points [N, 3] (the inverse of `to_metres`), int64 [N, 3]."""
        return np.column_stack(maps.enu_to_cell(self.map, *np.asarray(points_m).T))

    @property
    def keepout_rule(self) -> Keepout:
        """The distance rule flights keep: `keepout`, or made from the map when not given."""
        return self.keepout or keepout(self.map, self.clearance_m, self.margin_m)

    def energy_table(self, speed_mps: float) -> np.ndarray:
        """Energy (J) per move at this cruise speed: [26] or [nz, 26]."""
        return edge_cost_table(self.model, 
            self.map.resolution, self.map.vertical_resolution, speed_mps, self.wind, nz=self.occ.nz
        )

    def distance_table(self, climb_weight: float = 1.0) -> np.ndarray:
        """Length (m) per move; `climb_weight` scales the length of rising moves."""
        moves = move_vectors_m(self.map.resolution, self.map.vertical_resolution)
        return np.linalg.norm(moves, axis=1) * np.where(moves[:, 2] > 0, climb_weight, 1.0)

    def full_search(self, table: np.ndarray):
        """A* over the whole grid from start to goal; NoPathError (explained) if none.

        When the process keeps searches (`replan.keep_searches`), the goal's kept
        tree answers (same cost, usually far fewer expansions on a replan). Safe to
        call from several threads at once (the compiled search releases the GIL).
        """
        result = replan.kept_search(self.occ, self.start_cell, self.goal_cell, table)
        if result is None:
            result = lattice_search(self.occ, self.start_cell, self.goal_cell, table)
        if not result.found:
            raise self.no_path()
        return result

    def check_pockets(self) -> None:
        """Raise NoPathError early if the start or the goal is shut in a small region."""
        if replan.known_connected(self.occ, self.start_cell, self.goal_cell):
            return
        table = self.distance_table()
        for a, b in ((self.start_cell, self.goal_cell), (self.goal_cell, self.start_cell)):
            probe = lattice_search(self.occ, a, b, table, max_expansions=POCKET_EXPANSIONS)
            if probe.found:
                return
            if probe.complete:
                raise self.no_path()

    def no_path(self) -> NoPathError:
        """Explain why start and goal are not connected (call only when they are not).

        The end whose free region is smaller, if it is small (exhausted within
        POCKET_EXPANSIONS), is "enclosed"; otherwise, if the two would connect with room above the
        ceiling, the ceiling is too low; otherwise they are apart.
        """
        occ = self.occ
        lifted_nz = occ.nz + 2
        lifted = maps.Occupancy(
            min_free_iz=occ.min_free_iz,
            max_free_iz=np.full_like(occ.max_free_iz, lifted_nz - 1),
            nz=lifted_nz,
        )
        table = self.distance_table()
        ceiling = (f"the ceiling ({self.map.ceiling_agl:g} m above ground) is too low: obstacles "
                   f"plus the {self.clearance_m:g} m clearance reach it")
        opens = lattice_search(lifted, self.start_cell, self.goal_cell, table).found
        probes = [
            (lattice_search(occ, a, b, table, max_expansions=POCKET_EXPANSIONS), name, a)
            for name, a, b in (("start", self.start_cell, self.goal_cell),
                               ("goal", self.goal_cell, self.start_cell))
        ]
        small = [p for p in probes if p[0].complete]
        if small:
            probe, name, cell = min(small, key=lambda p: p[0].expansions)
            where = _fmt(self.to_metres(np.array([cell]))[0])
            why = f"; {ceiling} around it" if opens else ""
            return NoPathError(
                f"No path from start to goal: the {name} at {where} m is enclosed by "
                f"obstacles (its free region has only {probe.expansions} voxels){why}."
            )
        if opens:
            return NoPathError(f"No path from start to goal: {ceiling} between them.")
        return NoPathError(
            "No path from start to goal: they lie in separate free regions of the map."
        )


def _snap(m: maps.ObstacleMap, occ: maps.Occupancy, point_m: Sequence[float], name: str):
    """The voxel containing `point_m`, or PlanInputError saying why it cannot be flown."""
    point = np.asarray(point_m, dtype=np.float64)
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise PlanInputError(
            f"The {name} must be 3 finite numbers x, y, z in metres, got {point_m!r}."
        )
    width, depth, height = m.extent_m
    x, y, z = (float(v) for v in point)
    if not (0.0 <= x < width and 0.0 <= y < depth and 0.0 <= z):
        raise PlanInputError(
            f"The {name} {_fmt(point)} m is outside the map, which spans x 0 to {width:g}, "
            f"y 0 to {depth:g} and z 0 to {height:g} m."
        )
    ix, iy, iz = maps.enu_to_cell(m, x, y, z)
    vres = m.vertical_resolution
    low, high = int(occ.min_free_iz[iy, ix]), int(occ.max_free_iz[iy, ix])
    roof_m = float(m.ground[iy, ix]) + m.ceiling_agl
    if z > roof_m or iz >= occ.nz or (iz > high and low <= high):
        raise PlanInputError(
            f"The {name} {_fmt(point)} m is above the ceiling there ({roof_m:g} m above the datum, "
            f"{m.ceiling_agl:g} m above ground)."
        )
    if low > high:
        raise PlanInputError(
            f"The {name} {_fmt(point)} m is over an obstacle whose top plus the safety margin "
            "reaches the ceiling, so no height there can be flown."
        )
    if iz < low:
        raise PlanInputError(
            f"The {name} {_fmt(point)} m is inside an obstacle or its safety margin; the lowest "
            f"free height there is z = {low * vres:g} m."
        )
    return int(ix), int(iy), int(iz)


def make_problem(
    obstacle_map: maps.ObstacleMap,
    start_m: Sequence[float],
    goal_m: Sequence[float],
    model: EnergyModel,
    *,
    clearance_m: float = 2.0,
    margin_m: float = 1.0,
    wind: Wind | Sequence[float] | None = None,
    acceptance_radius_m: float = ACCEPTANCE_RADIUS_M,
) -> Problem:
    """Check a request and snap its ends to their voxels.

    Raises
    ------
    PlanInputError
        Start or goal outside the map, inside an obstacle or its margin, or
        above the ceiling; an acceptance radius that is not a number >= 0.
    MapError
        Negative clearance or margin.
    """
    occ, rule = replan.occupancy_and_keepout(obstacle_map, clearance_m, margin_m)
    try:
        radius = float(acceptance_radius_m)
    except (TypeError, ValueError):
        radius = float("nan")
    if not (radius >= 0 and np.isfinite(radius)):
        raise PlanInputError(
            f"The acceptance radius {acceptance_radius_m!r} is not usable; expected a number of "
            "metres >= 0."
        )
    start = _snap(obstacle_map, occ, start_m, "start")
    goal = _snap(obstacle_map, occ, goal_m, "goal")
    return Problem(obstacle_map, occ, start, goal, model, as_wind(wind), float(clearance_m),
                   float(margin_m), rule, radius)


def move_indices(cells: np.ndarray) -> np.ndarray:
    """Row in `lattice.MOVES` of each step of a lattice path (int64 [N-1])."""
    steps = np.diff(np.asarray(cells, dtype=np.int64), axis=0)
    if np.any(np.abs(steps) > 1) or np.any(np.all(steps == 0, axis=1)):
        raise ValueError("consecutive cells of a lattice path must be distinct 26-neighbours")
    return _MOVE_INDEX[(steps[:, 0] + 1) * 9 + (steps[:, 1] + 1) * 3 + (steps[:, 2] + 1)]


def path_cost(cells: np.ndarray, table: np.ndarray) -> float:
    """Sum of the edge costs of a lattice path under a [26] or [nz, 26] table."""
    if len(cells) < 2:
        return 0.0
    table = np.asarray(table, dtype=np.float64).reshape(-1, 26)
    layers = np.asarray(cells)[:-1, 2] if table.shape[0] > 1 else 0
    return float(table[layers, move_indices(cells)].sum())


def gap_bound(cells: np.ndarray, before: np.ndarray, after: np.ndarray, least: float) -> float:
    """How much more than the least cost under the table `after` the path `cells` may cost
    (relative), given that it is a least-cost path under `before`, costing `least`.

    Every edge costs at least r = min(after / before) times its cost under `before`, so
    every path, the least under `after` too, costs at least r * least there: the bound is
    path_cost(cells, after) / (r * least) - 1 (0 when the tables are equal).

    Example
    -------
    >>> cells = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    >>> table = np.full(26, 2.0)
    >>> gap_bound(cells, table, table, 4.0), round(gap_bound(cells, table, 1.5 * table, 4.0), 12)
    (0.0, 0.0)
    """
    if least <= 0.0 or np.array_equal(before, after):
        return 0.0
    ratio = float(np.min(np.asarray(after) / np.asarray(before)))
    return max(0.0, path_cost(cells, after) / (ratio * least) - 1.0)
