"""From a lattice path to few waypoints that keep the clearance, proven by distance.

A straight segment may be flown when it passes both rules of `clearance`:
the voxel rule (every voxel it touches is free under the occupancy the
planner used) and the distance rule (every point keeps the clearance and
margin from the buildings' real columns, `clearance.Keepout`). The string
pulling (`simplify`) keeps only such segments. The autopilot's corner cut
(`corners.corner_chord`) must keep the distance rule too, and the mission is
tidied (issue 14: no two waypoints closer than the acceptance radius, no three
nearly collinear); `refine` makes those edits, each accepted only when the new
segments and chords still pass both rules. `flight_cells` runs the lot.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numba import njit

from ecoflight_companion.planning.clearance import (
    GEOMETRY_EPS_M,
    Keepout,
    _keepout_hit,
    _segment_clear,
    voxel_blocks,
)
from ecoflight_companion.planning.corners import (
    ACCEPTANCE_RADIUS_M,
    COLLINEAR_DEG,
    COLLINEAR_OFFSET_M,
)
from ecoflight_companion.planning.refine import ENERGY_RTOL, Waypoints, refine_waypoints


@njit(cache=True)
def _farthest_visible(min_free, max_free, nz, block_lo, block_hi, cells, points, i, tops,
                      block_tops, res, margin, clearance, eps, distance):
    """Largest j > i such that all of cells[i+1..j] are in sight of cells[i] (both rules
    when `distance`, else the voxel rule only).

    Along the straight run from cells[i] (its first move repeated), the segment to a
    cell of the run is the union of the run's moves: it touches exactly the voxels they
    touch and its points are theirs, so it passes a rule iff each of those moves does
    (the voxel rule exactly, in integers; the distance rule up to float rounding, far
    inside its GEOMETRY_EPS_M slack). There each move is judged once instead of the
    whole segment again (a run of L cells costs L checks, not L**2 / 2); past the run
    every segment is judged whole.
    """
    first = cells[i + 1] - cells[i]
    run = True
    j = i + 1
    while j + 1 < cells.shape[0]:
        a, b = i, j + 1
        if run:
            run = (cells[j + 1, 0] - cells[j, 0] == first[0]
                   and cells[j + 1, 1] - cells[j, 1] == first[1]
                   and cells[j + 1, 2] - cells[j, 2] == first[2])
            if run:
                a = j  # the run's next move; its first too when j == i + 1
                if j == i + 1 and not _in_sight(min_free, max_free, nz, block_lo, block_hi,
                                                cells, points, i, i + 1, tops, block_tops, res,
                                                margin, clearance, eps, distance):
                    break
        if not _in_sight(min_free, max_free, nz, block_lo, block_hi, cells, points, a, b, tops,
                         block_tops, res, margin, clearance, eps, distance):
            break
        j += 1
    return j


@njit(cache=True)
def _in_sight(min_free, max_free, nz, block_lo, block_hi, cells, points, a, b, tops, block_tops,
              res, margin, clearance, eps, distance):
    """Whether the segment cells[a] -> cells[b] passes the voxel rule (and the distance
    rule when `distance`)."""
    if not _segment_clear(min_free, max_free, nz, block_lo, block_hi, cells[a], cells[b]):
        return False
    return not (distance and _keepout_hit(tops, block_tops, res, margin, clearance, eps,
                                          points[a, 0], points[a, 1], points[a, 2],
                                          points[b, 0], points[b, 1], points[b, 2]))


def simplify(
    cells: np.ndarray,
    occ,
    energy_j: Callable[[np.ndarray], float],
    to_metres: Callable[[np.ndarray], np.ndarray],
    *,
    pinned: Sequence[int] = (),
    keepout: Keepout | None = None,
    sight: dict[int, int] | None = None,
) -> np.ndarray:
    """Indices of the lattice cells to keep as waypoints (greedy string pulling).

    From the last kept cell, take the farthest cell of the path such that it
    and every cell before it are in clear sight (the voxel rule, and with
    `keepout` the distance rule too), and keep it if the whole flight (kept
    cells so far, that cell, then the rest of the lattice path) costs no more
    energy than the flight before the shortcut; otherwise try nearer cells,
    and at worst keep the next cell (which changes nothing; a lattice move
    passes both rules). Each accepted step never raises the energy, so the
    result costs at most the lattice path flown cell by cell.

    Parameters
    ----------
    cells : int [N, 3]
        A legal lattice path (consecutive cells are 26-neighbours).
    occ : maps.Occupancy
        The occupancy the path was planned on.
    energy_j : callable
        Waypoints in metres [M, 3] -> energy of flying them, J.
    to_metres : callable
        Cells [M, 3] -> voxel centres in metres [M, 3].
    pinned : indices
        Cells that must stay waypoints (e.g. the top of Rise and Traverse's climb).
    keepout : Keepout, optional
        Also require every kept segment to keep this clearance by distance.
    sight : dict, optional
        Index -> farthest index in sight, filled as the string pulling asks: give the
        same dict to every simplification of the same cells under the same `occ` and
        `keepout` (the same path at another speed), and each answer is found once.

    Returns
    -------
    keep : int64 [M]
        Increasing indices into `cells`, first 0 and last N - 1.

    Example
    -------
    >>> keep = simplify(cells, occ, lambda w: model.path_energy_j(w, 8.0),
    ...                 lambda c: np.column_stack(maps.cell_to_enu(city, *c.T)))  # doctest: +SKIP
    """
    cells64 = np.ascontiguousarray(cells, dtype=np.int64)
    n = len(cells64)
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    points = np.ascontiguousarray(to_metres(cells64), dtype=np.float64)
    stops = sorted({int(p) for p in pinned if 0 < p < n - 1})
    if keepout is None:
        rule = (np.zeros((1, 1)), np.zeros((2, 1, 1)), 1.0, 0.0, 0.0, False)
    else:
        rule = (keepout.tops, keepout.block_tops, keepout.resolution, keepout.margin_m,
                keepout.clearance_m, True)
    tops, block_tops, res, margin, clearance, distance = rule
    block_lo, block_hi = voxel_blocks(occ)
    keep = [0]
    best = energy_j(points)
    i = 0
    while i < n - 1:
        limit = next((p for p in stops if p > i), n - 1)
        far = None if sight is None else sight.get(i)
        if far is None:
            far = _farthest_visible(occ.min_free_iz, occ.max_free_iz, occ.nz, block_lo,
                                    block_hi, cells64, points, i, tops, block_tops, res,
                                    margin, clearance, GEOMETRY_EPS_M, distance)
            if sight is not None:
                sight[i] = far
        far = min(far, limit)
        # A few candidates, farthest first, halving the reach; i + 1 always works.
        candidates = sorted({far, i + (far - i + 1) // 2, i + (far - i + 3) // 4}, reverse=True)
        for j in candidates:
            if j == i + 1:
                break
            trial = energy_j(np.concatenate([points[keep], points[j:]]))
            if trial <= best * (1.0 + ENERGY_RTOL):
                best = trial
                break
        else:
            j = i + 1
        keep.append(j)
        i = j
    return np.asarray(keep, dtype=np.int64)


def flight_cells(
    cells: np.ndarray,
    occ,
    keepout: Keepout,
    energy_j: Callable[[np.ndarray], float],
    to_metres: Callable[[np.ndarray], np.ndarray],
    *,
    pinned: Sequence[int] = (),
    acceptance_radius_m: float = ACCEPTANCE_RADIUS_M,
    max_turn_deg: float = COLLINEAR_DEG,
    max_offset_m: float = COLLINEAR_OFFSET_M,
    local_energy_j: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
    polish: bool = True,
    sight: dict[int, int] | None = None,
) -> Waypoints:
    """The waypoints to fly a lattice path: few, clear by distance, corners cut safely.

    1. `simplify` with the distance rule (every segment keeps `keepout`).
    2. Tidy: drop a waypoint closer than `acceptance_radius_m` to a neighbour (or
       merge the pair into one nearby voxel centre), and drop a waypoint that turns
       the path by less than `max_turn_deg` or lies within `max_offset_m` of its
       neighbours' segment; each edit only if the new segments pass both rules, no
       corner chord that passed stops passing, and the flight's energy stays within
       `refine.TIDY_ENERGY_TOLERANCE` of the simplified one (or does not rise).
    3. Repair: a corner whose cut chord (`corners.corner_chord`, `acceptance_radius_m`)
       breaks the distance rule is dropped, or moved to the nearest voxel centres
       (up to (radius + margin) / resolution cells, least energy among the first
       `refine.REPAIR_CHOICES` that pass) where its segments and chord, and its neighbours'
       chords, pass; else one of its neighbours is moved or merged with it so that
       it passes. Pinned waypoints stay, or move within their column.
    4. Prune: drop every waypoint without which every rule still holds and the
       energy does not rise.
    5. Repeat 2-4 until nothing changes (at most `refine.REFINE_ROUNDS` rounds).
    6. Polish (`polish=True`): move corners, off the lattice path, to neighbouring
       voxel centres while the energy falls and every rule holds, then steps 2-4
       again. Steps 2-6 are `refine.refine_waypoints`.

    Every segment of the result passes both rules (`clearance.segment_is_clear` and
    `keepout.segment_is_clear`): the string pulling only keeps such segments
    and no later edit makes one that is not. What could not be achieved is
    counted in `Waypoints.unresolved`.

    Parameters
    ----------
    cells : int [N, 3], a legal lattice path
    occ : maps.Occupancy it was planned on
    keepout : Keepout, the distance rule to keep
    energy_j : waypoints in metres [M, 3] -> energy of the flight, J; a sum over legs and
        vertices, as `EnergyModel.path_energy_j` (sub-paths are costed with it too)
    to_metres : cells [M, 3] -> voxel centres [M, 3]
    pinned : indices into `cells` that must stay waypoints (moved at most vertically;
        dropped only when in line with their neighbours)
    acceptance_radius_m : the autopilot's acceptance radius (0: no corner cut, no spacing)
    max_turn_deg, max_offset_m : what counts as collinear (`corners.is_collinear`)
    local_energy_j : optional, (before [b, 3], corners [n, 3], after [a, 3]) -> [n]:
        energy of the sub-path before + corner + after for each corner, equal to
        `energy_j` of it up to a constant; makes the polish fast
    polish : whether to run step 6
    sight : optional memo of the string pulling's line of sight (see `simplify`)

    Returns
    -------
    Waypoints
    """
    cells64 = np.ascontiguousarray(cells, dtype=np.int64)
    keep = simplify(cells64, occ, energy_j, to_metres, pinned=pinned, keepout=keepout,
                    sight=sight)
    pinned_cells = [cells64[p] for p in pinned if 0 < p < len(cells64) - 1]
    return refine_waypoints(cells64[keep], occ, keepout, energy_j, to_metres,
                            pinned_cells=pinned_cells, acceptance_radius_m=acceptance_radius_m,
                            max_turn_deg=max_turn_deg, max_offset_m=max_offset_m,
                            local_energy_j=local_energy_j, polish=polish)
