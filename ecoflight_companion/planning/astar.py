"""The compiled A* core: least-cost paths on the 26-connected voxel lattice.

Everything here works on flat arrays: the column occupancy (int32
``min_free_iz``/``max_free_iz`` per column, the voxel rule of `maps.occupancy`),
a float64 cost table per move (``[1, 26]`` or ``[nz, 26]`` in `lattice.MOVES`
order) and a heuristic given as the vertices of a polytope (see
`heuristic_vertices`). The search keeps one uint8 state and one float64 g-score
and one int32 heap position per voxel of the search box (fresh pages, so only
the voxels a search touches take memory), and an array 4-ary heap with
decrease-key: no Python object per node, no dictionary of visited nodes.

Move legality (the one rule, shared with `waypoints.segment_is_clear`): a move
from voxel (ix, iy, iz) by (dx, dy, dz) is legal iff every voxel of the box it
spans, {ix, ix+dx} x {iy, iy+dy} x {iz, iz+dz}, is free. The straight segment
between the two voxel centres touches exactly those voxels (the others only at
a point or an edge), so a lattice path never cuts a blocked corner and each of
its edges is a clear segment for the exact voxel traversal.

The edge cost of a move is taken at the layer of the voxel it leaves.
"""

from __future__ import annotations

import mmap
from dataclasses import dataclass

import numpy as np
from numba import njit

from ecoflight_companion.lattice import MOVES

_CLOSED = np.uint8(0x80)
_PARENT = np.uint8(0x1F)  # low bits: 0 unseen, k+1 reached by move k, _START
_START = np.uint8(31)

#: Relative slack that makes the heuristic strictly below the bound it proves
#: (so floating-point rounding in h can never break admissibility or consistency).
HEURISTIC_SLACK = 1e-9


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


def heuristic_vertices(cost_table: np.ndarray) -> np.ndarray:
    """Vertices of the dual polytope that define the A* heuristic.

    Let c_k be the cost of move m_k (the minimum over layers when the table
    varies with height). For a displacement d (cells, node to goal) let

        LB(d) = min { sum_k c_k n_k : sum_k n_k m_k = d, n_k >= 0 }

    be the linear-programming relaxation of "which moves, how many times".
    By LP duality LB(d) = max { d . y : m_k . y <= c_k for all k }, and the
    maximum is attained at a vertex of the polytope P = {y : m_k . y <= c_k}
    (bounded because the 26 moves positively span R^3 and all c_k > 0). So
    h(d) = max_v d . y_v over the vertices y_v of P, which this function
    returns, shrunk by the factor (1 - HEURISTIC_SLACK).

    Parameters
    ----------
    cost_table : float64 [26] or [nz, 26]
        Edge cost per move, `lattice.MOVES` order; all entries must be > 0.

    Returns
    -------
    vertices : float64 [V, 3]
        h(d) = max over rows y of d . y.

    Raises
    ------
    ValueError
        If a cost is not positive and finite.

    Notes
    -----
    *Admissible.* Any lattice path from a node to the goal uses move k some
    n_k >= 0 times with sum_k n_k m_k = d, and costs at least sum_k n_k c_k
    (each edge's cost, at whatever layer, is >= c_k). That combination is
    feasible for the LP, so the path costs >= LB(d) >= h(d). Nothing assumes
    symmetric costs, so this holds for wind (asymmetric tables) and for
    height-varying wind (through the layer minimum).

    *Consistent.* For an edge n -> n' by move k, d(n) = d(n') + m_k, and for
    every vertex y (a feasible dual point, strictly inside after shrinking)
    d(n) . y = d(n') . y + m_k . y <= h(n') + c_k, hence h(n) <= c_k + h(n')
    <= cost(n, n') + h(n'); and h(goal) = 0. The shrink leaves a margin of
    HEURISTIC_SLACK * c_k per edge, far above the rounding of the dot products.

    Example
    -------
    >>> import numpy as np
    >>> from ecoflight_companion.lattice import MOVES
    >>> costs = np.linalg.norm(MOVES.astype(float), axis=1)   # Euclidean metres
    >>> y = heuristic_vertices(costs)
    >>> round(float((y @ [3.0, 1.0, 0.0]).max()), 6)  # octile: 1 diagonal + 2 straight
    3.414214
    """
    return _dual_vertices(cost_table)[0] * (1.0 - HEURISTIC_SLACK)


def _dual_vertices(cost_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices of P (unshrunk) and which moves are tight at each (bool [V, 26])."""
    table = np.asarray(cost_table, dtype=np.float64)
    costs = table.reshape(-1, 26).min(axis=0)
    if not np.all(np.isfinite(table)) or costs.min() <= 0.0:
        raise ValueError("every edge cost must be positive and finite")
    moves = MOVES.astype(np.float64)
    a = moves[_TRIPLES]  # [T, 3, 3]
    b = costs[_TRIPLES]  # [T, 3]
    regular = np.abs(np.linalg.det(a)) > 0.5  # integer matrices: det is 0 or >= 1
    y = np.linalg.solve(a[regular], b[regular][..., None])[..., 0]
    feasible = np.all(y @ moves.T <= costs * (1 + 1e-12) + 1e-12 * costs.max(), axis=1)
    vertices = np.unique(np.round(y[feasible], 12), axis=0)
    tight = vertices @ moves.T >= costs * (1 - 1e-9)
    return vertices, tight


_TRIPLES = np.array(
    [(i, j, k) for i in range(26) for j in range(i + 1, 26) for k in range(j + 1, 26)]
)


def octant_vertices(cost_table: np.ndarray) -> np.ndarray:
    """The heuristic's vertices split by the sign octant of d: float64 [8, Vmax, 3].

    Octant o = 4*(dx < 0) + 2*(dy < 0) + (dz < 0); rows past an octant's own
    vertices are zeros (harmless: h >= 0). A vertex y is the maximiser of
    d . y only for d in its normal cone, the cone spanned by the moves tight
    at y; an octant drops y only when, on some axis, every tight move points
    strictly against the octant's sign, in which case no d of the closed
    octant lies in that cone. So max over an octant's rows equals h(d) for
    every d of the octant, at a third of the work.
    """
    vertices, tight = _dual_vertices(cost_table)
    vertices = vertices * (1.0 - HEURISTIC_SLACK)
    moves = MOVES.astype(np.int64)
    rows = []
    for o in range(8):
        signs = np.array([-1 if o & 4 else 1, -1 if o & 2 else 1, -1 if o & 1 else 1])
        against = (moves * signs) < 0  # [26, 3]
        dropped = np.array([
            t.any() and bool(np.any(np.all(against[t], axis=0))) for t in tight
        ])
        rows.append(vertices[~dropped])
    out = np.zeros((8, max(len(r) for r in rows), 3))
    for o, r in enumerate(rows):
        out[o, :len(r)] = r
    return out


@njit(cache=True, fastmath=True, inline="always")
def _heuristic(dx: float, dy: float, dz: float, vx, vy, vz) -> float:
    o = (4 if dx < 0 else 0) + (2 if dy < 0 else 0) + (1 if dz < 0 else 0)
    best = 0.0
    for i in range(vx.shape[1]):
        best = max(best, dx * vx[o, i] + dy * vy[o, i] + dz * vz[o, i])
    return best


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


# A 4-ary min-heap of (key, node) with where[node] = its position, so an
# improved node moves up in place instead of leaving a stale duplicate (lazy
# deletion popped three stale entries per expansion here). Four children
# instead of two halve the depth; their keys share a cache line or two.


@njit(cache=True)
def _sift_up(keys, nodes, where, pos):
    key = keys[pos]
    node = nodes[pos]
    while pos > 0:
        parent = (pos - 1) >> 2
        if keys[parent] <= key:
            break
        keys[pos] = keys[parent]
        nodes[pos] = nodes[parent]
        where[nodes[pos]] = pos
        pos = parent
    keys[pos] = key
    nodes[pos] = node
    where[node] = pos


@njit(cache=True)
def _sift_down(keys, nodes, where, size):
    key = keys[0]
    node = nodes[0]
    pos = 0
    while True:
        first = 4 * pos + 1
        if first >= size:
            break
        if first + 4 <= size:  # all four children: a tournament the compiler makes branch-free
            a = first if keys[first] <= keys[first + 1] else first + 1
            b = first + 2 if keys[first + 2] <= keys[first + 3] else first + 3
            child = a if keys[a] <= keys[b] else b
        else:
            child = first
            for c in range(first + 1, size):
                if keys[c] < keys[child]:
                    child = c
        if keys[child] >= key:
            break
        keys[pos] = keys[child]
        nodes[pos] = nodes[child]
        where[nodes[pos]] = pos
        pos = child
    keys[pos] = key
    nodes[pos] = node
    where[node] = pos


@njit(cache=True)
def _search_box(min_free, max_free, box, cost, moves, needs, vx, vy, vz, start, goal, state, g,
                where, limit):
    """A* inside box = (x0, x1, y0, y1, z0, z1, sbx, sby); voxels outside are blocked.

    start/goal: global (ix, iy, iz); vx/vy/vz: `octant_vertices` by axis.
    state/g/where: zeroed uint8 / uninitialised float64 / uninitialised int32
    arrays indexed by `_flat` (brick order). Stops after `limit`
    expansions (limit <= 0: never). Returns (goal index, or -1 when the region
    is exhausted, or -2 at the limit; expansions).
    """
    x0, x1, y0, y1, z0, z1 = box[0], box[1], box[2], box[3], box[4], box[5]
    sbx, sby = box[6], box[7]
    mbx, mby = (1 << sbx) - 1, (1 << sby) - 1
    layered = cost.shape[0] > 1
    xs = np.empty(3, dtype=np.int64)  # index terms of the columns/rows/layers around a node
    ys = np.empty(3, dtype=np.int64)
    zs = np.empty(3, dtype=np.int64)

    s = _flat(start[0] - x0, start[1] - y0, start[2] - z0, sbx, sby)
    t = _flat(goal[0] - x0, goal[1] - y0, goal[2] - z0, sbx, sby)

    capacity = 1 << 16
    keys = np.empty(capacity, dtype=np.float64)
    nodes = np.empty(capacity, dtype=np.int32)
    g[s] = 0.0
    state[s] = _START
    keys[0] = _heuristic(
        float(goal[0] - start[0]), float(goal[1] - start[1]), float(goal[2] - start[2]), vx, vy, vz
    )
    nodes[0] = np.int32(s)
    size = 1
    expansions = 0
    while size > 0:
        idx = nodes[0]
        size -= 1
        if size > 0:
            keys[0] = keys[size]
            nodes[0] = nodes[size]
            _sift_down(keys, nodes, where, size)
        state[idx] |= _CLOSED
        expansions += 1
        if idx == t:
            return t, expansions
        if expansions == limit:
            return -2, expansions
        lx = (((idx >> 9) & mbx) << 3) | (idx & 7)
        ly = (((idx >> (9 + sbx)) & mby) << 3) | ((idx >> 3) & 7)
        lz = ((idx >> (9 + sbx + sby)) << 3) | ((idx >> 6) & 7)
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
        gx = float(goal[0] - ix)
        gy = float(goal[1] - iy)
        gz = float(goal[2] - iz)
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
                    continue
                g[n] = ng
                state[n] = np.uint8(k + 1)
                p = where[n]
                keys[p] += ng - old
                _sift_up(keys, nodes, where, p)
                continue
            g[n] = ng
            state[n] = np.uint8(k + 1)
            f = ng + _heuristic(gx - moves[k, 0], gy - moves[k, 1], gz - moves[k, 2], vx, vy, vz)
            if size == capacity:
                capacity *= 2
                grown_keys = np.empty(capacity, dtype=np.float64)
                grown_nodes = np.empty(capacity, dtype=np.int32)
                grown_keys[:size] = keys[:size]
                grown_nodes[:size] = nodes[:size]
                keys = grown_keys
                nodes = grown_nodes
            keys[size] = f
            nodes[size] = np.int32(n)
            _sift_up(keys, nodes, where, size)
            size += 1
    return -1, expansions


@njit(cache=True)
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


def _fresh_pages(count: int, dtype) -> np.ndarray:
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


def full_box(occ) -> tuple[int, int, int, int, int, int]:
    """The search box covering the whole occupancy grid."""
    return (0, occ.nx, 0, occ.ny, 0, occ.nz)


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
        The LP bound of `heuristic_vertices` (default), or h = 0 (Dijkstra).
    box : (x0, x1, y0, y1, z0, z1), optional
        Restrict the search to this half-open box (default: the whole grid).
    max_expansions : int, optional
        Give up after this many expansions (0: no limit).

    Returns
    -------
    SearchResult
        The path (empty when none exists inside the box), its cost, expansions.

    Example
    -------
    >>> r = lattice_search(occ, (0, 0, 5), (20, 30, 5), table)   # doctest: +SKIP
    >>> r.cells[0].tolist(), r.cells[-1].tolist()                # doctest: +SKIP
    ([0, 0, 5], [20, 30, 5])
    """
    table = np.ascontiguousarray(np.asarray(cost_table, dtype=np.float64).reshape(-1, 26))
    if table.shape[0] not in (1, occ.nz):
        raise ValueError(f"cost table has {table.shape[0]} layers, expected 1 or {occ.nz}")
    vertices = octant_vertices(table) if heuristic else np.zeros((8, 1, 3))
    box = full_box(occ) if box is None else tuple(int(v) for v in box)
    bricks = [-(-(box[2 * i + 1] - box[2 * i]) // 8) for i in range(3)]  # whole bricks per axis
    sbx, sby = (bricks[0] - 1).bit_length(), (bricks[1] - 1).bit_length()
    volume = bricks[2] << (9 + sbx + sby)
    if volume >= 2**31:
        raise ValueError(f"a search box of {volume} (padded) voxels is too large for int32 ids")
    box_arr = np.array(box + (sbx, sby), dtype=np.int64)
    state = _fresh_pages(volume, np.uint8)
    g = _fresh_pages(volume, np.float64)
    where = _fresh_pages(volume, np.int32)
    t, expansions = _search_box(
        occ.min_free_iz, occ.max_free_iz, box_arr, table, _MOVES64, _NEEDS,
        np.ascontiguousarray(vertices[..., 0]), np.ascontiguousarray(vertices[..., 1]),
        np.ascontiguousarray(vertices[..., 2]),
        np.asarray(start_cell, dtype=np.int64), np.asarray(goal_cell, dtype=np.int64),
        state, g, where, int(max_expansions),
    )
    if t < 0:
        return SearchResult(np.empty((0, 3), dtype=np.int32), float("inf"), int(expansions),
                            complete=t == -1)
    cells = _trace_back(state, box_arr, _MOVES64, np.asarray(goal_cell, dtype=np.int64))
    return SearchResult(cells, float(g[t]), int(expansions))
