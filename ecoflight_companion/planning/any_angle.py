"""Energy-aware Lazy Theta*: any-angle routes costed as the straight legs they fly.

A lattice path is costed one move at a time: a climb as 45-degree or vertical
moves at the climb limit, a run between the 8 lattice headings up to 8 % too
long. Flown, a route is a few straight legs, each costing what the energy
model says of a leg of its own length, heading and slope (issue 14). Lazy
Theta* (Nash, Daniel and Koenig, "Lazy Theta*: Any-angle path planning and
path length analysis in 3D", AAAI 2010) searches the same lattice but lets
a node take as its parent any ancestor in clear sight, so each edge of its
route is such a leg, priced as one:

- the nodes, the moves and their legality are the lattice's (`planning.astar`),
  on the problem's occupancy;
- a node reached through its parent's parent is checked only when it is
  expanded: the leg must pass both rules of `clearance` (the voxel rule and the
  distance rule); when it does not, the node takes the best of its expanded
  lattice neighbours as parent instead;
- a leg's energy is its length times the model's energy per metre of a
  straight leg in its direction at the cruise speed (`leg_energy_per_m`,
  tabulated over slope, and heading where there is wind, and interpolated
  linearly: a guide, the flight chosen is costed by the flight model);
- h is the direct leg to the goal (a lower bound when the cost of a leg is
  convex in its displacement: the paper model's is, the rotorcraft's nearly)
  times a weight (`heuristic_weight`): 1 on grids up to UNWEIGHTED_MAX_VOXELS,
  HEURISTIC_WEIGHT on larger ones, where the unweighted search expands a
  hundred times more on long routes (the bundled city), for legs under 1 %
  cheaper. On the paper's small grids the weight cost more: EcoFlight won 82.8
  % of a 360-trial subset of docs/results unweighted, 76.9 % at 1.2.

Its legs are searched keeping TRACKING_SLACK_M more than the asked clearance
above the roofs (`slack_problem`, for the line of sight; the flight made of the
route is then simplified and polished under the asked rules, like the other
candidates). A lattice leg runs at a voxel centre's height, so over whole-metre
roofs it keeps half a layer more than asked; a free-angled leg may pass a roof
edge with centimetres to spare, and ArduCopter SITL flew 0.5 m below such a
climbing leg (its altitude lagging the line after a climb at its limit,
tests/sitl/test_real_flights.py): with the slack in the search its track kept
2.54 m of the 2 m asked.

Theta* routes are near the least-energy any-angle route, not provably it:
EcoFlight uses this one as a candidate beside its lattice routes and keeps
whichever flies cheapest (`candidates.least_energy_flight`). Its search holds
17 bytes per voxel of the grid on fresh pages (only those it touches take
memory), so it runs on grids of up to ANY_ANGLE_MAX_VOXELS voxels; a larger
map keeps the lattice candidates only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit

from ecoflight_companion.maps import Occupancy
from ecoflight_companion.planning.astar import _flat, _unflat, box_layout, fresh_pages
from ecoflight_companion.planning.clearance import (
    GEOMETRY_EPS_M,
    _keepout_hit,
    _segment_clear,
    keepout,
    lattice_walk,
    voxel_blocks,
)
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning.problem import Problem

#: Grids larger than this (voxels) get no any-angle candidate (memory and time).
ANY_ANGLE_MAX_VOXELS = 64_000_000
#: h is the direct leg to the goal times this: a weighted search, whose route costs at most
#: this factor more than an unweighted one's. Measured on the bundled city's demo route
#: (800 m): 680 k expansions and 9.3 s at 1.0, 8.1 k and 0.057 s at 1.05, 1.4 k and 0.017 s
#: at 1.2 for legs 0.4 % dearer; on the 160 m route of the docstrings 41 k, 0.31 s at 1.05
#: and 16 k, 0.09 s at 1.2 (0.5 % dearer).
HEURISTIC_WEIGHT = 1.2
#: Grids of at most this many voxels are searched unweighted (h = the direct leg, weight 1):
#: the paper's 100 x 100 x 30 grids (0.3 M) in 3-15 k expansions, a few ms.
UNWEIGHTED_MAX_VOXELS = 2_000_000
#: Metres of clearance above the roofs the any-angle legs keep beyond the asked (above).
TRACKING_SLACK_M = 0.5
#: Samples of a leg's slope dz / length over [-1, 1] in `leg_energy_per_m` (odd: 0 is one).
SLOPE_SAMPLES = 513
#: Headings sampled over the circle when there is wind (none without: it cannot matter).
WIND_HEADINGS = 72
#: At most this many heights sampled when the wind varies with height.
WIND_LAYERS = 16

_MOVES64 = MOVES.astype(np.int64)
#: `Problem.memo` key of the routes a request searched (`searched_route`).
ROUTES_MEMO = ("any-angle routes",)


@dataclass(frozen=True)
class AnyAngleRoute:
    """A Lazy Theta* route: its legs' ends, the lattice path along them, its cost.

    waypoint_cells: int64 [M, 3], the voxels the legs join, start first, goal last;
    cells: int64 [N, 3], a legal lattice path along the legs (`clearance.lattice_walk`);
    cost: the legs' energy as the search priced it (J); expansions: nodes expanded.
    """

    waypoint_cells: np.ndarray
    cells: np.ndarray
    cost: float
    expansions: int


def leg_energy_per_m(problem: Problem, speed_mps: float) -> tuple[np.ndarray, float]:
    """Energy (J) per metre of a straight leg flown at `speed_mps`, by direction.

    Returns
    -------
    (table, layer_cells) : float64 [L, H, S] and the layers (cells) each of the L wind
        heights stands for. Entry [l, h, s] is the model's `segments_energy_j` of a 1 m
        leg of slope -1 + 2 s / (S - 1) (dz / length) and heading 360 h / H degrees
        (clockwise from north), in the wind at height (l + 0.5) * layer_cells cells.
        H = 1 and L = 1 without wind; L = 1 when it is the same at every height.
    """
    model, wind, occ = problem.model, problem.wind, problem.occ
    vres = problem.map.vertical_resolution
    calm = not wind.varies_with_height and not np.any(wind.at(0.0))
    headings = 1 if calm else WIND_HEADINGS
    layers = min(occ.nz, WIND_LAYERS) if wind.varies_with_height else 1
    layer_cells = occ.nz / layers
    slope = np.linspace(-1.0, 1.0, SLOPE_SAMPLES)
    level = np.sqrt(np.maximum(1.0 - slope**2, 0.0))
    angle = np.arange(headings) * (2.0 * math.pi / headings)
    unit = np.stack([level[None, :] * np.sin(angle)[:, None],
                     level[None, :] * np.cos(angle)[:, None],
                     np.broadcast_to(slope, (headings, SLOPE_SAMPLES))], axis=-1)
    heights_m = (np.arange(layers) + 0.5) * layer_cells * vres
    air = np.broadcast_to(wind.at(heights_m).reshape(layers, 1, 1, 2),
                          (layers, headings, SLOPE_SAMPLES, 2))
    legs = np.broadcast_to(unit, (layers, headings, SLOPE_SAMPLES, 3))
    energy = model.segments_energy_j(legs.reshape(-1, 3), air.reshape(-1, 2), speed_mps)
    return np.ascontiguousarray(energy.reshape(layers, headings, SLOPE_SAMPLES)), layer_cells


def slack_problem(problem: Problem) -> Problem:
    """The request whose segments keep TRACKING_SLACK_M more clearance above the roofs (the
    same occupancy, search and memo; the asked clearance is what it reports): the
    any-angle route's search judges its lines of sight on it."""
    key = ("slack problem", id(problem.occ))  # a widened problem shares the memo
    made = problem.memo.get(key)
    if made is None:
        rule = problem.keepout_rule
        strict = keepout(problem.map, rule.clearance_m + TRACKING_SLACK_M, rule.margin_m)
        made = problem.memo[key] = replace(problem, keepout=strict)
    return made


def heuristic_weight(occ: Occupancy) -> float:
    """The weight on h for a grid: 1 (the plain search) up to UNWEIGHTED_MAX_VOXELS voxels,
    HEURISTIC_WEIGHT above."""
    return 1.0 if occ.nx * occ.ny * occ.nz <= UNWEIGHTED_MAX_VOXELS else HEURISTIC_WEIGHT


def searchable(problem: Problem, max_voxels: int = ANY_ANGLE_MAX_VOXELS) -> bool:
    """Whether `any_angle_route` searches this problem: not widened (its climb and descent
    are pinned lattice columns), on a grid of at most `max_voxels`. (Ask before building
    `slack_problem`: its keep-out rule took 0.09 s on the Malmö map, where no search follows.)"""
    occ = problem.occ
    return (problem.lead_in is None and problem.lead_out is None
            and occ.nx * occ.ny * occ.nz <= max_voxels)


def any_angle_route(problem: Problem, speed_mps: float, *,
                    max_voxels: int = ANY_ANGLE_MAX_VOXELS) -> AnyAngleRoute | None:
    """EcoFlight's any-angle route from start to goal at `speed_mps` (Lazy Theta*).

    Parameters
    ----------
    problem : Problem
        Start, goal, occupancy, keep-out and model (`slack_problem`'s, for a flight). Not a
        widened problem (its climb and descent are pinned lattice columns).
    speed_mps : cruise ground speed the legs are priced at, m/s
    max_voxels : the largest grid searched

    Returns
    -------
    AnyAngleRoute, or None when the problem is widened, the grid is larger than
    `max_voxels`, or no route exists (the lattice search says why).

    Example
    -------
    >>> from ecoflight_companion import energy, maps
    >>> from ecoflight_companion.planning.problem import make_problem
    >>> p = make_problem(maps.ObstacleMap(np.zeros((40, 60), np.float32), 1.0, ceiling_agl=12.0),
    ...                  (2.5, 2.5, 5.5), (55.5, 30.5, 5.5), energy.energy_model())
    >>> any_angle_route(p, 8.0).waypoint_cells.tolist()   # open space: one straight leg
    [[2, 2, 5], [55, 30, 5]]
    """
    occ = problem.occ
    if not searchable(problem, max_voxels):
        return None
    per_m, layer_cells = leg_energy_per_m(problem, speed_mps)
    rule = problem.keepout_rule
    layout, volume = box_layout(occ)  # the lattice search's brick order: neighbours near
    sbx, sby = int(layout[6]), int(layout[7])
    state = fresh_pages(volume, np.uint8)
    g = fresh_pages(volume, np.float64)
    parent = fresh_pages(volume, np.int64)
    res, vres = float(problem.map.resolution), float(problem.map.vertical_resolution)
    found, expansions = _lazy_theta(
        occ.min_free_iz, occ.max_free_iz, occ.nz, *voxel_blocks(occ),
        np.asarray(problem.start_cell, np.int64),
        np.asarray(problem.goal_cell, np.int64), res, vres, per_m, float(layer_cells),
        rule.tops, rule.block_tops, float(rule.margin_m), float(rule.clearance_m),
        GEOMETRY_EPS_M, _MOVES64, state, g, parent, heuristic_weight(occ), sbx, sby)
    if not found:
        return None
    waypoints = _trace(parent, np.asarray(problem.goal_cell, np.int64), sbx, sby)
    cells = lattice_walk(waypoints)
    goal = _flat(problem.goal_cell[0], problem.goal_cell[1], problem.goal_cell[2], sbx, sby)
    route = AnyAngleRoute(waypoints, cells, float(g[goal]), int(expansions))
    problem.memo.setdefault(ROUTES_MEMO, []).append(route)
    return route


def searched_route(problem: Problem, cells: np.ndarray) -> AnyAngleRoute | None:
    """The any-angle route of this request whose lattice path is `cells`, if one was made
    (so a replan knows the flight it keeps came from this search, `reuse.remember`)."""
    return next((r for r in problem.memo.get(ROUTES_MEMO, ())
                 if r.cells.shape == cells.shape and np.array_equal(r.cells, cells)), None)


@njit(cache=True, inline="always")
def _leg_j(ax, ay, az, bx, by, bz, res, vres, per_m, layer_cells):
    """The leg a -> b (voxels) priced by the table of `leg_energy_per_m`, J."""
    dx, dy, dz = (bx - ax) * res, (by - ay) * res, (bz - az) * vres
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    if length == 0.0:
        return 0.0
    layers, headings, slopes = per_m.shape
    layer = min(int((0.5 * (az + bz) + 0.5) / layer_cells), layers - 1)
    s = (dz / length + 1.0) * 0.5 * (slopes - 1)
    s0 = min(int(s), slopes - 2)
    fs = s - s0
    if headings == 1:
        return length * (per_m[layer, 0, s0] * (1.0 - fs) + per_m[layer, 0, s0 + 1] * fs)
    turn = math.atan2(dx, dy) / (2.0 * math.pi) * headings
    h = math.floor(turn)
    fh = turn - h
    h0 = int(h) % headings
    h1 = (h0 + 1) % headings
    low = per_m[layer, h0, s0] * (1.0 - fh) + per_m[layer, h1, s0] * fh
    high = per_m[layer, h0, s0 + 1] * (1.0 - fh) + per_m[layer, h1, s0 + 1] * fh
    return length * (low * (1.0 - fs) + high * fs)


@njit(cache=True, inline="always")
def _free(min_free, max_free, x, y, z):
    return min_free[y, x] <= z <= max_free[y, x]


@njit(cache=True, inline="always")
def _legal(min_free, max_free, nz, x, y, z, dx, dy, dz):
    """The lattice's move rule: every voxel of the box the move spans is free."""
    ny, nx = min_free.shape
    if not (0 <= x + dx < nx and 0 <= y + dy < ny and 0 <= z + dz < nz):
        return False
    for a in (0, dx):
        for b in (0, dy):
            if not (_free(min_free, max_free, x + a, y + b, z)
                    and _free(min_free, max_free, x + a, y + b, z + dz)):
                return False
    return True


@njit(cache=True, inline="always")
def _precedes(fa, na, fb, nb):
    return fa < fb or (fa == fb and na < nb)


@njit(cache=True, inline="always")
def _push(keys, nodes, size, f, node):
    """Push (f, node) on the binary heap (grown when full); returns (keys, nodes, size)."""
    if size == keys.shape[0]:
        keys = np.concatenate((keys, np.empty_like(keys)))
        nodes = np.concatenate((nodes, np.empty_like(nodes)))
    i = size
    while i > 0:
        up = (i - 1) >> 1
        if not _precedes(f, node, keys[up], nodes[up]):
            break
        keys[i], nodes[i] = keys[up], nodes[up]
        i = up
    keys[i], nodes[i] = f, node
    return keys, nodes, size + 1


@njit(cache=True, inline="always")
def _pop(keys, nodes, size):
    """Remove the least (f, node); returns (node, new size)."""
    top = nodes[0]
    size -= 1
    f, node = keys[size], nodes[size]
    i = 0
    while True:
        child = 2 * i + 1
        if child >= size:
            break
        if child + 1 < size and _precedes(keys[child + 1], nodes[child + 1], keys[child],
                                          nodes[child]):
            child += 1
        if not _precedes(keys[child], nodes[child], f, node):
            break
        keys[i], nodes[i] = keys[child], nodes[child]
        i = child
    keys[i], nodes[i] = f, node
    return top, size


@njit(cache=True, nogil=True)
def _lazy_theta(min_free, max_free, nz, block_lo, block_hi, start, goal, res, vres, per_m,
                layer_cells, tops, block_tops, margin, clearance, eps, moves, state, g, parent,
                weight, sbx, sby):
    """Lazy Theta* from start to goal; (found, expansions). state: 0 unseen, 1 open,
    2 closed; g and parent (a flat voxel index, `astar._flat`) are valid where state > 0."""
    ny, nx = min_free.shape
    gx, gy, gz = goal[0], goal[1], goal[2]
    keys = np.empty(1 << 12, dtype=np.float64)
    nodes = np.empty(1 << 12, dtype=np.int64)
    a = np.empty(3, dtype=np.int64)
    b = np.empty(3, dtype=np.int64)
    s0 = _flat(start[0], start[1], start[2], sbx, sby)
    g[s0], parent[s0], state[s0] = 0.0, s0, 1
    keys, nodes, size = _push(keys, nodes, 0,
                              _leg_j(start[0], start[1], start[2], gx, gy, gz, res, vres,
                                     per_m, layer_cells), s0)
    target = _flat(gx, gy, gz, sbx, sby)
    expansions = 0
    while size > 0:
        s, size = _pop(keys, nodes, size)
        if state[s] == 2:
            continue  # an older entry of a node already expanded
        sx, sy, sz = _unflat(s, sbx, sby)
        p = parent[s]
        px, py, pz = _unflat(p, sbx, sby)
        if p != s:  # (a lattice neighbour as parent too: the diagonal may cut a corner)
            a[0], a[1], a[2] = px, py, pz
            b[0], b[1], b[2] = sx, sy, sz
            seen = (_segment_clear(min_free, max_free, nz, block_lo, block_hi, a, b)
                    and not _keepout_hit(tops, block_tops, res, margin, clearance, eps,
                                         (px + 0.5) * res, (py + 0.5) * res, (pz + 0.5) * vres,
                                         (sx + 0.5) * res, (sy + 0.5) * res, (sz + 0.5) * vres))
            if not seen:  # the best expanded lattice neighbour instead (one always is)
                best, via = np.inf, -1
                for k in range(moves.shape[0]):
                    dx, dy, dz = moves[k, 0], moves[k, 1], moves[k, 2]
                    if not _legal(min_free, max_free, nz, sx, sy, sz, dx, dy, dz):
                        continue
                    n = _flat(sx + dx, sy + dy, sz + dz, sbx, sby)
                    if state[n] != 2:
                        continue
                    cost = g[n] + _leg_j(sx + dx, sy + dy, sz + dz, sx, sy, sz, res, vres,
                                         per_m, layer_cells)
                    if cost < best:
                        best, via = cost, n
                g[s], parent[s] = best, via
                p = via
                px, py, pz = _unflat(p, sbx, sby)
        state[s] = 2
        expansions += 1
        if s == target:
            return True, expansions
        gp = g[p]
        for k in range(moves.shape[0]):
            dx, dy, dz = moves[k, 0], moves[k, 1], moves[k, 2]
            if not _legal(min_free, max_free, nz, sx, sy, sz, dx, dy, dz):
                continue
            x, y, z = sx + dx, sy + dy, sz + dz
            n = _flat(x, y, z, sbx, sby)
            if state[n] == 2:
                continue
            cost = gp + _leg_j(px, py, pz, x, y, z, res, vres, per_m, layer_cells)
            if state[n] == 0 or cost < g[n]:
                g[n], parent[n], state[n] = cost, p, 1
                keys, nodes, size = _push(
                    keys, nodes, size,
                    cost + weight * _leg_j(x, y, z, gx, gy, gz, res, vres, per_m, layer_cells),
                    n)
    return False, expansions


@njit(cache=True)
def _trace(parent, goal, sbx, sby):
    """The voxels of the parent chain from the start to `goal` (int64 [M, 3])."""
    n = _flat(goal[0], goal[1], goal[2], sbx, sby)
    chain = [n]
    while parent[n] != n:
        n = parent[n]
        chain.append(n)
    out = np.empty((len(chain), 3), dtype=np.int64)
    for i in range(len(chain)):
        out[i, 0], out[i, 1], out[i, 2] = _unflat(chain[len(chain) - 1 - i], sbx, sby)
    return out


__all__ = ["any_angle_route", "searchable", "searched_route", "slack_problem", "leg_energy_per_m",
           "heuristic_weight", "AnyAngleRoute", "ANY_ANGLE_MAX_VOXELS"]
