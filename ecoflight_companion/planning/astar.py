"""The compiled A* core: least-cost paths on the 26-connected voxel lattice.

(One idea over 500 lines: the search, its voxel storage order and its heap are one
compiled kernel, tuned together and inlined into each other; apart they would be
three modules that only this one uses.)

Everything here works on flat arrays: the column occupancy (int32
``min_free_iz``/``max_free_iz`` per column, the voxel rule of `maps.occupancy`),
a float64 cost table per move (``[1, 26]`` or ``[nz, 26]`` in `lattice.MOVES`
order, turned into exact integers for the search) and a heuristic given as the
vertices of a polytope with integer corrections (`heuristic`: the LP bound). The
search keeps one uint8 state and one int64 g-score and one int32 heap position
per voxel of the search box (fresh pages, so only
the voxels a search touches take memory), and an array 4-ary heap with
decrease-key: no Python object per node, no dictionary of visited nodes.

Move legality (the one rule, shared with `clearance.segment_is_clear`): a move
from voxel (ix, iy, iz) by (dx, dy, dz) is legal iff every voxel of the box it
spans, {ix, ix+dx} x {iy, iy+dy} x {iz, iz+dz}, is free. The straight segment
between the two voxel centres touches exactly those voxels (the others only at
a point or an edge), so a lattice path never cuts a blocked corner and each of
its edges is a clear segment for the exact voxel traversal.

The edge cost of a move is taken at the layer of the voxel it leaves.

The compiled kernels release the GIL (``nogil``), so independent searches run at
once on threads (EcoFlight runs its own and its candidate's side by side).

A search can be kept and resumed towards another goal (`_search_box` with a
non-empty heap; `replan.GoalTree` runs it backwards from a goal, so that
replans from new starts reuse it).

Exact, deterministic order (issue 16). The search runs on integer costs: the
table is quantised to fixed point once per search (`integer_costs`: the
largest entry becomes 12 * 2**COST_BITS, every entry a multiple of 12), and
the heuristic is the same LP bound computed exactly in integers from those
costs, raised where the LP is fractional by Gomory's group relaxation
(`heuristic.integer_octant_vertices`, `heuristic.group_corrections`: with
costs that are multiples of 12 every dual vertex is an integer vector). g, h
and f = g + h are then exact
int64 sums: no rounding, no fastmath, no slack, and h is admissible and
consistent exactly. The heap orders by (f, h, node index): least f, compared
exactly; among equal f the smallest h, i.e. the largest g (the node deepest
along the plateau, so a straight run in open space costs one expansion per
cell), h compared to 2**-30 of h(start) so that it shares one int64 word with
the node (`_tie`); then the smaller brick-order index. That is a total order,
so the path does not depend on how the heap is built either. Ties in g keep
the parent found first. So the
same table gives the same path, bit for bit, on every machine and every run.
(The float table itself comes from `energy`; astar makes no promise for
tables that differ in their last bits, though the quantisation absorbs most
such differences.)

The path returned is optimal for the quantised costs; its cost (`SearchResult.cost`)
is summed from the float table. Quantising moves each edge by at most half a
unit (unit = max cost * 2**-COST_BITS), so that cost is within
unit / min cost relative (below 2e-11 for the tables of `energy`, whose
max/min ratio stays under 20) of the float optimum. If a g-score could
overflow int64 (a path of some 3e5 max-cost edges), the search is rerun at a
precision that cannot.
"""

from __future__ import annotations

import mmap
from dataclasses import dataclass

import numpy as np
from numba import njit

from ecoflight_companion.planning.heuristic import (
    DUAL_DENOMINATOR,
    heuristic_at,
    heuristic_tables,
)
from ecoflight_companion.planning.lattice import MOVES

_CLOSED = np.uint8(0x80)
_PARENT = np.uint8(0x1F)  # low bits: 0 unseen, k+1 reached by move k, _START
_START = np.uint8(31)

#: Fixed-point precision of the search: the largest edge cost becomes 12 * 2**COST_BITS.
COST_BITS = 40
#: A g-score above this makes the search stop (code -3) and rerun at a precision at which
#: g <= 2**62 is certain, so g + h never overflows int64.
_G_LIMIT = 1 << 62


@dataclass(frozen=True)
class SearchResult:
    """Outcome of one lattice search.

    cells: int32 [N, 3] (ix, iy, iz) from start to goal, empty if no path;
    cost: sum of the edge costs along `cells` (inf if no path);
    expansions: nodes taken off the heap and expanded;
    complete: False when the search stopped at its expansion limit, so an
    empty `cells` proves nothing.
    """

    cells: np.ndarray
    cost: float
    expansions: int
    complete: bool = True

    @property
    def found(self) -> bool:
        return len(self.cells) > 0


def _legality_masks() -> np.ndarray:
    """For each move, the bits of the per-node free mask it needs (int64 [26]).

    Bit ((b+1)*3 + (a+1))*3 + (dz+1) of the mask says column (ix+a, iy+b) is
    free at both iz and iz+dz; a move needs the columns {0, dx} x {0, dy}.
    """
    masks = np.zeros(26, dtype=np.int64)
    for k, (dx, dy, dz) in enumerate(MOVES.astype(np.int64)):
        for a, b in ((0, 0), (dx, 0), (0, dy), (dx, dy)):
            masks[k] |= 1 << (((b + 1) * 3 + (a + 1)) * 3 + (dz + 1))
    return masks


_NEEDS = _legality_masks()
_MOVES64 = MOVES.astype(np.int64)


def integer_costs(cost_table: np.ndarray, bits: int = COST_BITS) -> np.ndarray:
    """The table in the search's fixed point: int64, same shape, every entry a multiple of 12.

    c -> 12 * max(1, rint(c * 2**bits / max c)). Monotone in c (so the layer
    minimum commutes with it) and exact IEEE arithmetic: the same table gives
    the same integers on every machine.
    """
    table = np.asarray(cost_table, dtype=np.float64)
    if not np.all(np.isfinite(table)) or table.min() <= 0.0:
        raise ValueError("every edge cost must be positive and finite")
    scale = float(2**bits) / float(table.max())
    units = np.maximum(np.rint(table * scale), 1.0).astype(np.int64)
    return units * DUAL_DENOMINATOR


# Voxel storage order: bricks of 8 x 8 x 8 voxels, bricks row by row, layer
# by layer (2**sbx bricks a row, 2**sby rows a layer). A brick of g-scores
# (8 bytes each) is one 4 KiB memory page, so a search touches few pages and
# few cache lines per expansion; the bits of the index split by axis, so the
# index is a sum of one term per axis and decoding is shifts and masks. The
# padding to whole bricks is never touched: address space, not memory.


@njit(cache=True, inline="always")
def _x_part(lx, sbx):
    return ((lx >> 3) << 9) | (lx & 7)


@njit(cache=True, inline="always")
def _y_part(ly, sbx):
    return ((ly >> 3) << (9 + sbx)) | ((ly & 7) << 3)


@njit(cache=True, inline="always")
def _z_part(lz, sbx, sby):
    return ((lz >> 3) << (9 + sbx + sby)) | ((lz & 7) << 6)


@njit(cache=True, inline="always")
def _flat(lx, ly, lz, sbx, sby):
    """Flat index of box-local voxel (lx, ly, lz)."""
    return _x_part(lx, sbx) + _y_part(ly, sbx) + _z_part(lz, sbx, sby)


# A 4-ary min-heap of (f, tie) with where[node] = its position, so an
# improved node moves up in place instead of leaving a stale duplicate (lazy
# deletion popped three stale entries per expansion here). Four children
# instead of two halve the depth; their keys share a cache line. The order is
# lexicographic on two int64 words: f, then tie = (h >> shift) << 31 | node,
# which orders equal f by smaller h (larger g; h to 2**-30 of h(start), see
# `_tie`), then by the node index: a total order, so the heap pops the same
# node on every machine, and 16 bytes an entry (the node is the low bits).

_NODE_BITS = 31
_NODE_MASK = (1 << _NODE_BITS) - 1
_TIE_H_MAX = (1 << 32) - 1


@njit(cache=True, inline="always")
def _tie(h, shift, node):
    """The second word of a key: h (coarsened by shift, saturated at 32 bits), then the node."""
    return (min(h >> shift, _TIE_H_MAX) << _NODE_BITS) | node


@njit(cache=True, inline="always")
def _precedes(fa, ta, fb, tb):
    """(fa, ta) < (fb, tb) lexicographically (branch-free)."""
    return (fa < fb) | ((fa == fb) & (ta < tb))


@njit(cache=True, inline="always")
def _first(keys, a, b):
    """Whichever of heap positions a, b holds the smaller key."""
    return a if _precedes(keys[2 * a], keys[2 * a + 1], keys[2 * b], keys[2 * b + 1]) else b


@njit(cache=True)
def _sift_up(keys, where, pos):
    f = keys[2 * pos]
    t = keys[2 * pos + 1]
    while pos > 0:
        parent = (pos - 1) >> 2
        if not _precedes(f, t, keys[2 * parent], keys[2 * parent + 1]):
            break
        keys[2 * pos] = keys[2 * parent]
        keys[2 * pos + 1] = keys[2 * parent + 1]
        where[keys[2 * pos + 1] & _NODE_MASK] = pos
        pos = parent
    keys[2 * pos] = f
    keys[2 * pos + 1] = t
    where[t & _NODE_MASK] = pos


@njit(cache=True)
def _sift_down(keys, where, size, pos):
    f = keys[2 * pos]
    t = keys[2 * pos + 1]
    while True:
        first = 4 * pos + 1
        if first >= size:
            break
        if first + 4 <= size:  # all four children: a tournament
            child = _first(keys, _first(keys, first, first + 1), _first(keys, first + 2, first + 3))
        else:
            child = first
            for c in range(first + 1, size):
                child = _first(keys, child, c)
        if not _precedes(keys[2 * child], keys[2 * child + 1], f, t):
            break
        keys[2 * pos] = keys[2 * child]
        keys[2 * pos + 1] = keys[2 * child + 1]
        where[keys[2 * pos + 1] & _NODE_MASK] = pos
        pos = child
    keys[2 * pos] = f
    keys[2 * pos + 1] = t
    where[t & _NODE_MASK] = pos


@njit(cache=True, inline="always")
def _unflat(idx, sbx, sby):
    """Box-local (lx, ly, lz) of flat index idx (the inverse of `_flat`)."""
    mbx, mby = (1 << sbx) - 1, (1 << sby) - 1
    lx = (((idx >> 9) & mbx) << 3) | (idx & 7)
    ly = (((idx >> (9 + sbx)) & mby) << 3) | ((idx >> 3) & 7)
    lz = ((idx >> (9 + sbx + sby)) << 3) | ((idx >> 6) & 7)
    return lx, ly, lz


@njit(cache=True, nogil=True)
def _search_box(min_free, max_free, box, cost, moves, needs, vx, vy, vz, w, corr, q, start, goal,
                state, g, where, keys, size, bricks, expand_goal, limit, g_limit, rekey):
    """A* inside box = (x0, x1, y0, y1, z0, z1, sbx, sby); voxels outside are blocked.

    start/goal: global (ix, iy, iz); cost: int64 [layers, 26] from `integer_costs`;
    vx, vy, vz, w, corr, q: `heuristic.heuristic_tables` (the octant vertices by axis, the
    group corrections).
    state/g/where: zeroed uint8 / uninitialised int64 / uninitialised int32 arrays
    indexed by `_flat` (brick order); keys: the heap, (f, `_tie`) pairs, of which the
    first `size` are in use; bricks: zeroed uint8, one per brick (flat index >> 9).

    size 0 starts a search at `start`. size > 0 resumes the search these arrays
    hold (same start, same costs): towards the goal it was stopped on as it is, or, with
    `rekey`, towards a new `goal`: every open entry is re-keyed with the heuristic
    towards it and the heap rebuilt. The closed nodes keep their
    g, exact because every heuristic here is consistent, and the heap is the open
    frontier around them, so the resumed A* is the A* of the new goal started with
    those nodes closed. For that the goal, when popped, is expanded before returning
    if `expand_goal` (a search that will be resumed), so that no closed node has
    unexpanded successors.

    Stops after `limit` expansions (limit <= 0: never), between two expansions, so
    that a stopped search can be resumed towards the same goal: it then pops the
    same nodes in the same order as one never stopped (the order is total). Returns
    (goal index, or -1 when the region is exhausted, -2 at the limit, -3 when a
    g-score passed g_limit; expansions; keys, perhaps grown; size; bricks newly
    touched).
    """
    x0, x1, y0, y1, z0, z1 = box[0], box[1], box[2], box[3], box[4], box[5]
    sbx, sby = box[6], box[7]
    layered = cost.shape[0] > 1
    xs = np.empty(3, dtype=np.int64)  # index terms of the columns/rows/layers around a node
    ys = np.empty(3, dtype=np.int64)
    zs = np.empty(3, dtype=np.int64)

    s = _flat(start[0] - x0, start[1] - y0, start[2] - z0, sbx, sby)
    t = _flat(goal[0] - x0, goal[1] - y0, goal[2] - z0, sbx, sby)

    capacity = keys.shape[0] // 2
    h0 = heuristic_at(goal[0] - start[0], goal[1] - start[1], goal[2] - start[2], vx, vy, vz,
                    w, corr, q)
    shift = 0  # h >> shift < 2**30 at the start: the tie word keeps h to 2**-30 of h(start)
    while (h0 >> shift) >= (1 << 30):
        shift += 1
    touched = 0
    if size == 0:
        g[s] = 0
        state[s] = _START
        keys[0] = h0
        keys[1] = _tie(h0, shift, s)
        where[s] = 0
        size = 1
        if bricks[s >> 9] == 0:
            bricks[s >> 9] = 1
            touched += 1
    elif rekey:  # a new goal: re-key every open node, then heapify bottom-up
        for p in range(size):
            n = keys[2 * p + 1] & _NODE_MASK
            lx, ly, lz = _unflat(n, sbx, sby)
            h = heuristic_at(goal[0] - lx - x0, goal[1] - ly - y0, goal[2] - lz - z0, vx, vy, vz,
                           w, corr, q)
            keys[2 * p] = g[n] + h
            keys[2 * p + 1] = _tie(h, shift, n)
            where[n] = p
        for p in range((size - 2) // 4, -1, -1):
            _sift_down(keys, where, size, p)
    expansions = 0
    while size > 0:
        if expansions == limit and limit > 0:  # between expansions: resumable
            return -2, expansions, keys, size, touched
        idx = keys[1] & _NODE_MASK
        size -= 1
        if size > 0:
            keys[0] = keys[2 * size]
            keys[1] = keys[2 * size + 1]
            _sift_down(keys, where, size, 0)
        state[idx] |= _CLOSED
        expansions += 1
        if idx == t and not expand_goal:
            return t, expansions, keys, size, touched
        lx, ly, lz = _unflat(idx, sbx, sby)
        for j in range(3):
            xs[j] = _x_part(lx + j - 1, sbx)
            ys[j] = _y_part(ly + j - 1, sbx)
            zs[j] = _z_part(lz + j - 1, sbx, sby)
        ix = lx + x0
        iy = ly + y0
        iz = lz + z0
        # free bit ((b+1)*3 + (a+1))*3 + (dz+1): column (ix+a, iy+b) free at iz and iz+dz.
        free = 0
        for b in range(-1, 2):
            cy = iy + b
            if cy < y0 or cy >= y1:
                continue
            for a in range(-1, 2):
                cx = ix + a
                if cx < x0 or cx >= x1:
                    continue
                lo = max(min_free[cy, cx], z0)
                hi = min(max_free[cy, cx], z1 - 1)
                if lo <= iz and iz <= hi:
                    bit = 1 << (((b + 1) * 3 + (a + 1)) * 3)
                    free |= bit << 1
                    if lo <= iz - 1:
                        free |= bit
                    if iz + 1 <= hi:
                        free |= bit << 2
        gcur = g[idx]
        layer = iz if layered else 0
        gx = goal[0] - ix
        gy = goal[1] - iy
        gz = goal[2] - iz
        for k in range(26):
            if free & needs[k] != needs[k]:
                continue
            n = xs[moves[k, 0] + 1] + ys[moves[k, 1] + 1] + zs[moves[k, 2] + 1]
            st = state[n]
            if st & _CLOSED:
                continue
            ng = gcur + cost[layer, k]
            if st & _PARENT:  # open: decrease its key in place (h unchanged)
                old = g[n]
                if ng >= old:
                    continue  # an equal g keeps the parent found first
                g[n] = ng
                state[n] = np.uint8(k + 1)
                p = where[n]
                keys[2 * p] -= old - ng
                _sift_up(keys, where, p)
                continue
            if ng > g_limit:
                return -3, expansions, keys, size, touched
            g[n] = ng
            state[n] = np.uint8(k + 1)
            if bricks[n >> 9] == 0:
                bricks[n >> 9] = 1
                touched += 1
            h = heuristic_at(gx - moves[k, 0], gy - moves[k, 1], gz - moves[k, 2], vx, vy, vz,
                           w, corr, q)
            if size == capacity:
                capacity *= 2
                grown_keys = np.empty(2 * capacity, dtype=np.int64)
                grown_keys[:2 * size] = keys[:2 * size]
                keys = grown_keys
            keys[2 * size] = ng + h
            keys[2 * size + 1] = _tie(h, shift, n)
            _sift_up(keys, where, size)
            size += 1
        if idx == t:
            return t, expansions, keys, size, touched
    return -1, expansions, keys, size, touched


@njit(cache=True, nogil=True)
def _trace_back(state, box, moves, goal):
    """Follow parent moves from the goal back to the start; global cells, start first."""
    x0, y0, z0, sbx, sby = box[0], box[2], box[4], box[6], box[7]
    cell = goal - np.array([x0, y0, z0])
    count = 1
    while (state[_flat(cell[0], cell[1], cell[2], sbx, sby)] & _PARENT) != _START:
        cell -= moves[(state[_flat(cell[0], cell[1], cell[2], sbx, sby)] & _PARENT) - 1]
        count += 1
    cells = np.empty((count, 3), dtype=np.int32)
    cell = goal - np.array([x0, y0, z0])
    for i in range(count - 1, -1, -1):
        cells[i, 0] = cell[0] + x0
        cells[i, 1] = cell[1] + y0
        cells[i, 2] = cell[2] + z0
        if i > 0:
            cell -= moves[(state[_flat(cell[0], cell[1], cell[2], sbx, sby)] & _PARENT) - 1]
    return cells


def fresh_pages(count: int, dtype) -> np.ndarray:
    """A zeroed array on fresh 4 KiB pages: only the pages a search touches take memory.

    Not np.zeros/np.empty: NumPy asks Linux for transparent huge pages on large
    arrays, and a search touches bricks scattered over the box, each of which
    then faults in and zeroes a whole 2 MiB page (the 1000 x 1000 x 120 city of
    benchmarks/plan_speed.py: 880 MB instead of 90 MB, and a third slower).
    """
    if not hasattr(mmap, "MAP_PRIVATE"):  # not POSIX: no such advice to avoid
        return np.zeros(count, dtype=dtype)
    buf = mmap.mmap(-1, max(1, count * np.dtype(dtype).itemsize), flags=mmap.MAP_PRIVATE)
    try:
        buf.madvise(mmap.MADV_NOHUGEPAGE)
    except (AttributeError, OSError):  # no such advice, or a kernel without huge pages
        pass
    return np.frombuffer(buf, dtype=dtype, count=count)


def search_arrays(volume: int):
    """(state, g, where, keys, bricks) for `_search_box` over `volume` (padded) voxels."""
    return (fresh_pages(volume, np.uint8), fresh_pages(volume, np.int64),
            fresh_pages(volume, np.int32), np.empty(2 << 16, dtype=np.int64),
            np.zeros(max(1, volume >> 9), dtype=np.uint8))


def full_box(occ) -> tuple[int, int, int, int, int, int]:
    """The search box covering the whole occupancy grid."""
    return (0, occ.nx, 0, occ.ny, 0, occ.nz)


def box_layout(occ, box=None) -> tuple[np.ndarray, int]:
    """(x0, x1, y0, y1, z0, z1, sbx, sby) as int64 for `_search_box`, and the padded volume.

    Raises ValueError if the box is too large for int32 node ids.
    """
    box = full_box(occ) if box is None else tuple(int(v) for v in box)
    bricks = [-(-(box[2 * i + 1] - box[2 * i]) // 8) for i in range(3)]  # whole bricks per axis
    sbx, sby = (bricks[0] - 1).bit_length(), (bricks[1] - 1).bit_length()
    volume = bricks[2] << (9 + sbx + sby)
    if volume >= 2**31:
        raise ValueError(f"a search box of {volume} (padded) voxels is too large for int32 ids")
    return np.array(box + (sbx, sby), dtype=np.int64), volume


def precisions(box_arr: np.ndarray, volume: int) -> tuple[tuple[int, int], ...]:
    """(bits, g_limit) to search at, in order: the second only if the first overflows (-3).

    COST_BITS unless an axis is so long that d . y could overflow; the retry's precision
    keeps g <= (volume - 1) * 12 * 2**bits and |d . y| below 2**62: no overflow at all.
    """
    longest = int(max(box_arr[1] - box_arr[0], box_arr[3] - box_arr[2], box_arr[5] - box_arr[4]))
    return ((min(COST_BITS, 56 - longest.bit_length()), _G_LIMIT),
            (58 - volume.bit_length(), 1 << 62))


def lattice_search(
    occ,
    start_cell,
    goal_cell,
    cost_table: np.ndarray,
    *,
    heuristic: bool = True,
    box: tuple[int, int, int, int, int, int] | None = None,
    max_expansions: int = 0,
) -> SearchResult:
    """Least-cost 26-connected lattice path from start_cell to goal_cell (A*).

    Parameters
    ----------
    occ : maps.Occupancy
        Column occupancy (int32 min_free_iz / max_free_iz [ny, nx], nx, ny, nz).
    start_cell, goal_cell : (ix, iy, iz)
        Free voxels inside `box`.
    cost_table : float64 [26] or [nz, 26]
        Edge cost per move in `lattice.MOVES` order (per layer of the voxel left).
    heuristic : bool, optional
        The LP bound (default; exact on the quantised costs, `heuristic.heuristic_tables`),
        or h = 0 (Dijkstra).
    box : (x0, x1, y0, y1, z0, z1), optional
        Restrict the search to this half-open box (default: the whole grid).
    max_expansions : int, optional
        Give up after this many expansions (0: no limit).

    Returns
    -------
    SearchResult
        The path (empty when none exists inside the box), its cost (the float table's, summed
        along the path), expansions.

    Notes
    -----
    Optimal for the fixed-point costs of `integer_costs`, hence within about
    2**-COST_BITS * max cost / min cost (relative) of the float optimum. Ties
    are broken by (f, then smaller h = larger g, then node index), all in
    exact integers: the same inputs give the same path on every machine.

    Example
    -------
    >>> from ecoflight_companion import energy, maps
    >>> from ecoflight_companion.planning.problem import make_problem
    >>> p = make_problem(maps.load("missions/city.npz"), (4.5, 4.5, 10.5), (126.5, 102.5, 20.5),
    ...                  energy.energy_model())
    >>> r = lattice_search(p.occ, p.start_cell, p.goal_cell, p.energy_table(10.0))
    >>> r.cells[0].tolist(), r.cells[-1].tolist()
    ([4, 4, 10], [126, 102, 20])
    """
    table = np.ascontiguousarray(np.asarray(cost_table, dtype=np.float64).reshape(-1, 26))
    if table.shape[0] not in (1, occ.nz):
        raise ValueError(f"cost table has {table.shape[0]} layers, expected 1 or {occ.nz}")
    box_arr, volume = box_layout(occ, box)
    start = np.asarray(start_cell, dtype=np.int64)
    goal = np.asarray(goal_cell, dtype=np.int64)
    for bits, g_limit in precisions(box_arr, volume):
        int_table = integer_costs(table, bits)
        state, g, where, keys, bricks = search_arrays(volume)
        t, expansions, _, _, _ = _search_box(
            occ.min_free_iz, occ.max_free_iz, box_arr, int_table, _MOVES64, _NEEDS,
            *heuristic_tables(int_table, heuristic), start, goal, state, g, where, keys, 0,
            bricks, False, int(max_expansions), int(g_limit), False,
        )
        if t != -3:
            break
    if t < 0:
        return SearchResult(np.empty((0, 3), dtype=np.int32), float("inf"), int(expansions),
                            complete=t == -1)
    cells = _trace_back(state, box_arr, _MOVES64, goal)
    return SearchResult(cells, _path_cost(cells, table, _MOVES64), int(expansions))


@njit(cache=True, nogil=True)
def _path_cost(cells, table, moves):
    """Sum of the float edge costs along cells, start to goal (the move of each step)."""
    total = 0.0
    layered = table.shape[0] > 1
    for i in range(cells.shape[0] - 1):
        k = ((cells[i + 1, 0] - cells[i, 0] + 1) * 9 + (cells[i + 1, 1] - cells[i, 1] + 1) * 3
             + (cells[i + 1, 2] - cells[i, 2] + 1))
        k = k - 1 if k > 13 else k  # MOVES is product(-1, 0, 1) without (0, 0, 0), code 13
        total += table[cells[i, 2] if layered else 0, k]
    return total
