"""Searches kept for replanning: goal-rooted A* trees that answer new starts.

A daemon replans to the same goal, from wherever the vehicle has got to, over
and over. `GoalTree` searches backwards, from the goal towards the start, and
keeps its state: g of a closed node is its exact least cost *to the goal*,
whatever start the search was aimed at (the heuristic is consistent), so

- a new start the tree has already closed (any cell near the old path, usually)
  is answered by following the tree's parent moves: no search at all;
- any other start resumes the same A*: the open list is re-keyed with the
  heuristic towards the new start and the search goes on (`astar._search_box`).

Both return a least-cost path, the cost a fresh search would find (the tie
among equal-cost paths may differ). A backward search is not always as cheap
as the forward one (the goal's end may be the hard one), so a tree that cannot
answer at once is grown in rounds while a fresh forward A* races it (`race`).
The backward search runs on the reversed edges: the move from u to v costs what the table says for u -> v at u's layer
(climbs and descents, wind), looked up from v; its heuristic is the LP bound
of those reversed costs, i.e. the forward bound from the start.

`keep_searches(max_mb)` turns this on for the process (the daemon's planning
worker): from then on `planning.plan` takes its occupancy and keep-out rule,
and every full search (EcoFlight's and its candidates'), from a bounded cache (`Kept`) keyed by the map's
content, the clearance and margin, the goal cell and the exact cost table
(model, speed, wind). Least recently used trees are dropped beyond `max_mb`
(counted in touched 4 KiB pages of their arrays). With them it keeps, per
request key, the flight of the last plan (`keep_flight`; a replan flies it
on, or rebuilds only its head, `reuse`), and logs the current request's searches
(`request_searches`) so that `reuse.remember` knows which table the flight's
path came from.
"""

from __future__ import annotations

import hashlib
import threading
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ecoflight_companion import maps
from ecoflight_companion.planning.lattice import MOVES
from ecoflight_companion.planning import astar
from ecoflight_companion.planning.astar import SearchResult
from ecoflight_companion.planning.clearance import Keepout, keepout
from ecoflight_companion.planning.heuristic import heuristic_tables

#: Bytes per touched brick of a tree: its int64 g (one 4 KiB page), int32 heap positions
#: and uint8 states (8 x 8 x 8 voxels each).
_BRICK_BYTES = 512 * (8 + 4 + 1)
#: Occupancies (with their keep-out rule) kept at most: a map's plain and widened lattice.
_MAX_OCCUPANCIES = 4
#: Flights kept for reuse (`keep_flight`: one per map, options and goal) and searches logged
#: per request (`request_searches`: an automatic plan makes a handful) at most.
_MAX_FLIGHTS = 16
_MAX_SEARCHED = 32
#: Automatic plans search at multiples of this speed (m/s), so replans meet the same tables.
SPEED_STEP_MPS = 0.05


def search_speed_mps(speed_mps: float, model) -> float:
    """`speed_mps` rounded to SPEED_STEP_MPS, within the model's profile: the speed a search
    whose table may be asked again (automatic plans, replans) is made at."""
    p = model.profile
    snapped = round(float(speed_mps) / SPEED_STEP_MPS) * SPEED_STEP_MPS
    return float(min(max(snapped, p.min_speed_mps), p.max_speed_mps))


def reversed_costs(int_table: np.ndarray) -> np.ndarray:
    """The cost table of the reversed lattice: [L, 26] int64, row = layer of the voxel expanded.

    Expanding v backwards by move j reaches u = v + m_j, joined to v by the forward move
    -m_j (row 25 - j of `lattice.MOVES`), which costs the forward table at u's layer:
    back[iz, j] = forward[iz + dz_j, 25 - j]. Moves off the grid's layers never pass the
    occupancy test; their entries repeat the nearest layer.
    """
    forward = np.asarray(int_table, dtype=np.int64).reshape(-1, 26)
    layers = forward.shape[0]
    rows = np.arange(layers)[:, None] + MOVES[None, :, 2].astype(np.int64)
    rows = np.clip(rows, 0, layers - 1)
    return np.ascontiguousarray(forward[rows, 25 - np.arange(26)[None, :]])


#: `ResumableSearch.advance` outcomes.
FOUND, STOPPED, NO_PATH, BROKEN = 1, 0, -1, -3
#: A kept tree that cannot answer at once races a fresh forward search: each round the
#: forward search gets RACE_CHUNK * 2**round expansions, the tree HEAD_START times more.
RACE_CHUNK = 4096
HEAD_START = 4


class ResumableSearch:
    """An A* whose state is kept, so that it can go on later, perhaps towards another target.

    Rooted at `root`: forwards (paths from the root to targets) or, with `backward`,
    backwards on the reversed edges (paths from targets to the root).

    Parameters
    ----------
    occ : maps.Occupancy
    root : (ix, iy, iz), a free voxel
    cost_table : float64 [26] or [nz, 26], forward edge costs (`lattice.MOVES` order,
        per layer of the voxel left), as for `astar.lattice_search`
    backward : bool
    """

    def __init__(self, occ: maps.Occupancy, root, cost_table: np.ndarray,
                 backward: bool) -> None:
        self.occ = occ
        self.root = np.asarray(root, dtype=np.int64)
        self.backward = backward
        self.table = np.ascontiguousarray(np.asarray(cost_table, dtype=np.float64)
                                          .reshape(-1, 26))
        if self.table.shape[0] not in (1, occ.nz):
            raise ValueError(f"cost table has {self.table.shape[0]} layers, expected 1 or "
                             f"{occ.nz}")
        self.box, volume = astar.box_layout(occ)
        # One precision for the search's whole life; a g beyond it makes it BROKEN (the
        # caller then asks `lattice_search`, which retries at a lower precision).
        bits, self.g_limit = astar.precisions(self.box, volume)[0]
        costs = astar.integer_costs(self.table, bits)
        self.costs = reversed_costs(costs) if backward else costs
        self.heuristic = heuristic_tables(self.costs)
        self.state, self.g, self.where, self.keys, self.bricks = astar.search_arrays(volume)
        self.size = 0  # open entries of the heap
        self.touched = 0  # bricks of the arrays written (their pages are resident)
        self.aimed_at: tuple[int, ...] | None = None  # the target the open list is keyed to
        self.exhausted = False  # every voxel connected to the root is closed
        self.broken = False  # a g passed g_limit: the search cannot go on

    @property
    def nbytes(self) -> int:
        """Memory the search holds: its touched pages, the heap, the brick map (bytes)."""
        return self.touched * _BRICK_BYTES + self.keys.nbytes + self.bricks.nbytes

    def _index(self, cell) -> int:
        x0, y0, z0, sbx, sby = (int(self.box[i]) for i in (0, 2, 4, 6, 7))
        return int(astar._flat(int(cell[0]) - x0, int(cell[1]) - y0, int(cell[2]) - z0,
                               sbx, sby))

    def has_closed(self, cell) -> bool:
        """Whether `cell` is closed (its path to or from the root is known, least-cost)."""
        return bool(self.state[self._index(cell)] & astar._CLOSED)

    def advance(self, target, limit: int = 0) -> tuple[int, int]:
        """Search on towards `target` for at most `limit` expansions (0: no limit).

        Returns (FOUND, STOPPED, NO_PATH or BROKEN; expansions made).
        """
        target = np.asarray(target, dtype=np.int64)
        if self.broken:
            return BROKEN, 0
        if self.has_closed(target):
            return FOUND, 0
        if self.exhausted:
            return NO_PATH, 0
        occ = self.occ
        aim = tuple(int(c) for c in target)
        # Re-key the open list only for a new target: a search stopped at a limit and
        # resumed towards the same one goes on from its heap as it is (the same pops).
        code, expansions, self.keys, self.size, touched = astar._search_box(
            occ.min_free_iz, occ.max_free_iz, self.box, self.costs, astar._MOVES64,
            astar._NEEDS, *self.heuristic, self.root, target,
            self.state, self.g, self.where, self.keys, self.size, self.bricks, True,
            int(limit), int(self.g_limit), aim != self.aimed_at)
        self.aimed_at = aim
        self.touched += touched
        if code == -3:
            self.broken = True
            return BROKEN, int(expansions)
        if code == -1:
            self.exhausted = True
            return NO_PATH, int(expansions)
        return (STOPPED if code == -2 else FOUND), int(expansions)

    def result(self, target, expansions: int) -> SearchResult:
        """The path between the root and a closed `target`, start first, and its float cost."""
        cells = astar._trace_back(self.state, self.box, astar._MOVES64,
                                  np.asarray(target, dtype=np.int64))
        cells = np.ascontiguousarray(cells[::-1]) if self.backward else cells
        return SearchResult(cells, astar._path_cost(cells, self.table, astar._MOVES64),
                            int(expansions))


class GoalTree(ResumableSearch):
    """A backward A* rooted at `goal_cell`, kept to answer paths from any start to it.

    Example
    -------
    >>> from ecoflight_companion import energy, maps
    >>> from ecoflight_companion.planning.problem import make_problem
    >>> city = maps.random_city(100, 100, 20, 0.3, seed=1)
    >>> problem = make_problem(city, (5.5, 5.5, 10.5), (90.5, 80.5, 10.5), energy.energy_model())
    >>> tree = GoalTree(problem.occ, problem.goal_cell, problem.energy_table(10.0))
    >>> first = tree.path_from(problem.start_cell)                 # a full search
    >>> again = tree.path_from(tuple(first.cells[40]))             # traced: 0 expansions
    >>> again.expansions, bool(np.array_equal(again.cells, first.cells[40:]))
    (0, True)
    """

    def __init__(self, occ: maps.Occupancy, goal_cell, cost_table: np.ndarray) -> None:
        super().__init__(occ, goal_cell, cost_table, backward=True)
        self.forward_won = False  # the last `race` was won by the forward search
        self.lock = threading.Lock()  # one search grows it at a time (`kept_search`)

    def path_from(self, start_cell) -> SearchResult:
        """Least-cost path from `start_cell` to the goal (cells start first), as a search
        from scratch would cost it; `expansions` counts only this call's.

        An empty path (`found` False) means no path: the start is not connected.
        """
        code, expansions = self.advance(start_cell)
        if code == BROKEN:
            return astar.lattice_search(self.occ, start_cell, self.root, self.table)
        if code == NO_PATH:
            return SearchResult(np.empty((0, 3), dtype=np.int32), float("inf"), expansions)
        return self.result(start_cell, expansions)


def race(tree: GoalTree, start_cell) -> SearchResult:
    """The least-cost path from `start_cell` to the tree's goal: from the tree, or from a
    fresh forward search when that gets there first.

    A backward search can cost far more than the forward one (on the Malmö map, 1.97 M
    expansions against 1 905: the goal's side is the hard one), so the kept tree is
    grown towards the start in rounds while a forward A* runs beside it with a quarter
    of the budget (HEAD_START). The first to reach the other end answers; the tree keeps
    what it has grown. A start the tree has closed is traced at once; after a race the
    forward search won, it goes first (a goal whose side is the hard one stays so, and
    the replan then costs about one forward search). Either way the path is least-cost,
    and a forward search that wins returns exactly the path `lattice_search` would.
    """
    if tree.has_closed(start_cell):
        return tree.result(start_cell, 0)
    forward = ResumableSearch(tree.occ, start_cell, tree.table, backward=False)
    chunk, spent, first = RACE_CHUNK, 0, tree.forward_won
    while True:
        code = STOPPED
        if first:
            code, used = forward.advance(tree.root, chunk)
            spent += used
            if code == FOUND:
                return forward.result(tree.root, spent)
        if code == STOPPED:
            code, used = tree.advance(start_cell, HEAD_START * chunk)
            spent += used
            if code == FOUND:
                tree.forward_won = False
                return tree.result(start_cell, spent)
        if code == STOPPED and not first:
            code, used = forward.advance(tree.root, chunk)
            spent += used
            if code == FOUND:
                tree.forward_won = True
                return forward.result(tree.root, spent)
        if code == NO_PATH:
            return SearchResult(np.empty((0, 3), dtype=np.int32), float("inf"), spent)
        if code == BROKEN:
            return astar.lattice_search(tree.occ, start_cell, tree.root, tree.table)
        chunk *= 2


# ----------------------------------------------------------------- the process's cache


def map_fingerprint(obstacle_map: maps.ObstacleMap) -> bytes:
    """A digest of everything of the map that the occupancy depends on."""
    digest = hashlib.blake2b(digest_size=16)
    digest.update(repr((obstacle_map.heights.shape, obstacle_map.resolution,
                        obstacle_map.vertical_resolution, obstacle_map.ceiling_agl)).encode())
    digest.update(np.ascontiguousarray(obstacle_map.heights).data)
    if obstacle_map.ground is not None:
        digest.update(np.ascontiguousarray(obstacle_map.ground).data)
    return digest.digest()


@dataclass
class Kept:
    """What `keep_searches` keeps: occupancies and goal trees, least recently used last.

    occupancies: (map digest, clearance, margin) -> (Occupancy, Keepout);
    trees: (id of the Occupancy, goal cell, digest of the cost table) -> GoalTree. A
    tree holds its occupancy, so the id is not reused while the tree lives.
    """

    max_bytes: int
    occupancies: OrderedDict = field(default_factory=OrderedDict)
    trees: OrderedDict = field(default_factory=OrderedDict)
    # the last flight planned per request key (`reuse.flight_key`: id of the Occupancy
    # first), least recently used first
    flights: OrderedDict = field(default_factory=OrderedDict)
    # the full searches of the request under way (`request_searches`)
    searched: list = field(default_factory=list)
    # id(map) -> (weak reference, digest): a map planned on again is not hashed again
    digests: dict = field(default_factory=dict)

    def fingerprint(self, obstacle_map: maps.ObstacleMap) -> bytes:
        known = self.digests.get(id(obstacle_map))
        if known is not None and known[0]() is obstacle_map:
            return known[1]
        digest = map_fingerprint(obstacle_map)
        self.digests = {k: v for k, v in self.digests.items() if v[0]() is not None}
        self.digests[id(obstacle_map)] = (weakref.ref(obstacle_map), digest)
        return digest

    def occupancy(self, obstacle_map, clearance_m, margin_m):
        key = (self.fingerprint(obstacle_map), float(clearance_m), float(margin_m))
        if key not in self.occupancies:
            occ = maps.occupancy(obstacle_map, clearance_m=clearance_m, margin_m=margin_m)
            self.occupancies[key] = (occ, keepout(obstacle_map, clearance_m, margin_m))
            while len(self.occupancies) > _MAX_OCCUPANCIES:
                old, _ = self.occupancies.popitem(last=False)[1]
                self.trees = OrderedDict((k, t) for k, t in self.trees.items()
                                         if t.occ is not old)
                # its id may be reused by the next occupancy made
                self.flights = OrderedDict((k, f) for k, f in self.flights.items()
                                           if k[0] != id(old))
        self.occupancies.move_to_end(key)
        return self.occupancies[key]

    def tree(self, occ, goal_cell, table) -> GoalTree:
        table = np.ascontiguousarray(np.asarray(table, dtype=np.float64))
        key = (id(occ), tuple(int(v) for v in goal_cell),
               hashlib.blake2b(table.data, digest_size=16).digest() + repr(table.shape).encode())
        tree = self.trees.get(key)
        if tree is None or tree.occ is not occ:
            tree = self.trees[key] = GoalTree(occ, goal_cell, table)
        self.trees.move_to_end(key)
        return tree

    def connected(self, occ, start_cell, goal_cell) -> bool:
        """Whether some kept tree of this occupancy and goal has closed `start_cell`."""
        goal = tuple(int(v) for v in goal_cell)
        return any(t.occ is occ and k[1] == goal and t.has_closed(start_cell)
                   for k, t in self.trees.items())

    @property
    def nbytes(self) -> int:
        return sum(t.nbytes for t in self.trees.values())

    def trim(self) -> None:
        """Drop least recently used trees until the budget holds (the newest may go too)."""
        while self.trees and self.nbytes > self.max_bytes:
            self.trees.popitem(last=False)


_KEPT: Kept | None = None
_LOCK = threading.Lock()


def keep_searches(max_mb: float = 512.0) -> None:
    """Keep occupancies and search trees in this process so that replans reuse them.

    After this, `planning.plan` (EcoFlight) answers a request to a goal it has
    planned to before, on the same map with the same options, from the kept
    search: a start the tree has closed costs no search, another resumes it.
    Results cost the same as without it. Memory: the trees' touched pages are
    kept under `max_mb` (least recently used dropped first); the occupancies
    (at most 4, a few bytes per map column each) come on top. `max_mb` 0 turns
    keeping off and frees everything.

    Parameters
    ----------
    max_mb : float
        Budget for the kept trees, MB (1e6 bytes).

    Example
    -------
    >>> from ecoflight_companion import planning
    >>> planning.keep_searches(400)     # once, in the planning worker
    >>> planning.kept_searches()["trees"]
    0
    """
    global _KEPT
    _KEPT = Kept(int(max_mb * 1e6)) if max_mb > 0 else None


def kept_searches() -> dict:
    """What is kept now: {"trees": count, "tree_bytes": int, "occupancies": count}."""
    if _KEPT is None:
        return {"trees": 0, "tree_bytes": 0, "occupancies": 0}
    return {"trees": len(_KEPT.trees), "tree_bytes": _KEPT.nbytes,
            "occupancies": len(_KEPT.occupancies)}


def occupancy_and_keepout(obstacle_map: maps.ObstacleMap, clearance_m: float,
                          margin_m: float) -> tuple[maps.Occupancy, Keepout]:
    """`maps.occupancy` and `clearance.keepout` of the map, from the cache when keeping."""
    if _KEPT is None:
        return (maps.occupancy(obstacle_map, clearance_m=clearance_m, margin_m=margin_m),
                keepout(obstacle_map, clearance_m, margin_m))
    return _KEPT.occupancy(obstacle_map, clearance_m, margin_m)


def kept_occupancy(obstacle_map: maps.ObstacleMap, clearance_m: float,
                   margin_m: float) -> maps.Occupancy:
    """`maps.occupancy` of the map, from the cache when keeping."""
    if _KEPT is None:
        return maps.occupancy(obstacle_map, clearance_m=clearance_m, margin_m=margin_m)
    return _KEPT.occupancy(obstacle_map, clearance_m, margin_m)[0]


def kept_search(occ: maps.Occupancy, start_cell, goal_cell,
                table: np.ndarray) -> SearchResult | None:
    """The least-cost path from the kept tree of (occ, goal, table), or None when not keeping."""
    if _KEPT is None:
        return None
    # Searches on threads (EcoFlight's first two) share the cache, not their trees: the
    # cache is locked for its bookkeeping only, a tree while it grows.
    with _LOCK:
        tree = _KEPT.tree(occ, goal_cell, table)
    with tree.lock:
        result = race(tree, start_cell)
    with _LOCK:
        _KEPT.trim()
        _KEPT.searched.append((occ, tuple(int(v) for v in goal_cell), table, result.cells))
        del _KEPT.searched[:-_MAX_SEARCHED]
    return result


def start_request() -> None:
    """Forget the searches of earlier requests: `request_searches` then lists this one's."""
    if _KEPT is not None:
        _KEPT.searched.clear()


def request_searches() -> list:
    """The kept searches since `start_request`: (occupancy, goal cell, table, cells), oldest
    first; [] when not keeping."""
    return [] if _KEPT is None else list(_KEPT.searched)


def kept_flight(key: tuple):
    """The flight kept under `key` (`keep_flight`), or None (also when not keeping)."""
    if _KEPT is None:
        return None
    found = _KEPT.flights.get(key)
    if found is not None:
        _KEPT.flights.move_to_end(key)
    return found


def keep_flight(key: tuple, flight) -> None:
    """Keep `flight` under `key` for the next replan (at most _MAX_FLIGHTS keys; a no-op
    when not keeping). key[0] is the id of the kept occupancy it was planned on: the
    flight goes with that occupancy."""
    if _KEPT is None:
        return
    _KEPT.flights[key] = flight
    _KEPT.flights.move_to_end(key)
    while len(_KEPT.flights) > _MAX_FLIGHTS:
        _KEPT.flights.popitem(last=False)


def known_connected(occ: maps.Occupancy, start_cell, goal_cell) -> bool:
    """True when a kept search has already joined start and goal (no pocket check needed)."""
    return _KEPT is not None and _KEPT.connected(occ, start_cell, goal_cell)
