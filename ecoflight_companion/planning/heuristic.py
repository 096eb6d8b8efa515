"""The A* heuristic: the LP lower bound of a lattice path's cost, exact in integers.

For a displacement d (cells, node to goal) the least cost of any lattice path
is at least the linear-programming relaxation "which moves, how many times"
(`heuristic_vertices`), whose value is max_v d . y_v over the vertices of the
dual polytope. Admissible and consistent for any positive table, asymmetric
(wind) and height-varying (the layer minimum) included.

The search (`astar`) runs on fixed-point costs that are multiples of
DUAL_DENOMINATOR (12): a dual vertex y = A^-1 c of a 3 x 3 move matrix A has
denominators dividing det A, which divides 12, so every vertex is then an
integer vector (`integer_octant_vertices`), and the bound is computed exactly.
Where the LP is fractional, Gomory's group relaxation raises it
(`group_corrections`: a parity term per vertex, looked up by d mod q). The
vertices are split by the sign octant of d (`octant_vertices`), a third of the
work per node. `heuristic_tables` gives the search its tables and
`heuristic_at` evaluates h inside it.
"""

from __future__ import annotations

import functools

import numpy as np
from numba import njit

from ecoflight_companion.planning.lattice import MOVES

#: Relative slack that makes the float heuristic (`heuristic_vertices`) strictly below the
#: bound it proves (so floating-point rounding in h can never break admissibility).
HEURISTIC_SLACK = 1e-9
#: Every vertex of the dual polytope times this is an integer vector (|det| of a 3 x 3
#: matrix of moves is 1, 2, 3 or 4).
DUAL_DENOMINATOR = 12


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
    >>> from ecoflight_companion.planning.lattice import MOVES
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
_ROWS = MOVES.astype(np.int64)[_TRIPLES]  # [T, 3, 3]: the three moves of each triple
#: Columns of adj(A) for each triple's matrix A (rows = moves): cross products of its rows.
_COFACTORS = (np.cross(_ROWS[:, 1], _ROWS[:, 2]), np.cross(_ROWS[:, 2], _ROWS[:, 0]),
              np.cross(_ROWS[:, 0], _ROWS[:, 1]))
_DETS = np.einsum("ti,ti->t", _ROWS[:, 0], _COFACTORS[0])  # exact integer determinants
if np.any(DUAL_DENOMINATOR % np.abs(_DETS[_DETS != 0])):
    raise AssertionError("a move determinant does not divide 12")


def _octant_rows(vertices: np.ndarray, tight: np.ndarray) -> np.ndarray:
    """[8, Vmax, 3] of `vertices`' dtype: per octant the vertices that can be the
    maximum there (see `octant_vertices`), zero-padded."""
    moves = MOVES.astype(np.int64)
    rows = []
    for o in range(8):
        signs = np.array([-1 if o & 4 else 1, -1 if o & 2 else 1, -1 if o & 1 else 1])
        against = (moves * signs) < 0  # [26, 3]
        dropped = np.array([
            t.any() and bool(np.any(np.all(against[t], axis=0))) for t in tight
        ])
        rows.append(vertices[~dropped])
    out = np.zeros((8, max(len(r) for r in rows), 3), dtype=vertices.dtype)
    for o, r in enumerate(rows):
        out[o, :len(r)] = r
    return out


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
    return _octant_rows(vertices * (1.0 - HEURISTIC_SLACK), tight)


def _integer_vertices(int_table: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(layer-minimum costs [26], vertices [V, 3], tight bool [V, 26]) of P, exactly."""
    costs = np.asarray(int_table, dtype=np.int64).reshape(-1, 26).min(axis=0)
    if costs.min() <= 0 or np.any(costs % DUAL_DENOMINATOR):
        raise ValueError("integer costs must be positive multiples of 12")
    b = costs[_TRIPLES]  # [T, 3]
    c0, c1, c2 = _COFACTORS
    regular = _DETS != 0
    num = c0 * b[:, 0:1] + c1 * b[:, 1:2] + c2 * b[:, 2:3]  # det * y (Cramer)
    y = num[regular] // _DETS[regular, None]  # exact: det divides every cost
    if np.any(y * _DETS[regular, None] != num[regular]):
        raise AssertionError("a dual vertex is not integral")
    moves = MOVES.astype(np.int64)
    feasible = np.all(y @ moves.T <= costs, axis=1)
    vertices = np.unique(y[feasible], axis=0)
    return costs, vertices, vertices @ moves.T == costs


def integer_octant_vertices(int_table: np.ndarray) -> np.ndarray:
    """`octant_vertices` in exact integers, for costs from `integer_costs`: int64 [8, Vmax, 3].

    For every triple of moves with det A != 0, y = adj(A) c / det(A) (Cramer, in
    integers); det A divides 12 and every cost is a multiple of 12, so y is an
    integer vector; y is a vertex iff m_k . y <= c_k for all k (exact). h(d) =
    max(0, max over the octant's rows of d . y) is then the LP bound exactly:
    admissible and consistent with no slack, and the same on every machine.
    """
    _, vertices, tight = _integer_vertices(int_table)
    return _octant_rows(vertices, tight)


def group_corrections(int_table: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """The LP bound's integer corrections (Gomory's group relaxation): (q, W [n, 3], G [n, q**3]).

    The LP bound d . y of a vertex y is exact only when d is an integer
    combination of the moves tight at y. For any path from d's node to the goal,
    using move k n_k times, cost = sum c_k n_k = d . y + sum r_k n_k with reduced
    costs r_k = c_k - m_k . y >= 0, and sum n_k m_k = d, so in particular
    sum n_k m_k = d (mod q) on every axis. Hence

        cost >= d . y + G_y(d mod q),  G_y(e) = min { sum r_k n_k : n >= 0, sum n_k m_k = e mod q },

    the shortest path from 0 to e in the torus (Z_q)^3 whose step m_k costs r_k.
    For each vertex whose tight moves generate a proper sublattice of Z^3 (of
    index D, which divides 12: a gcd of determinants), G_y is not zero; q is the
    lcm of those D (then q Z^3 lies inside every such sublattice, so the torus
    loses nothing). The heuristic is max(LP bound, max over W of d . y + G_y(d mod q)).

    Admissible: each term is a lower bound on every path, as above. Consistent:
    for a move k from d to d - m_k, G_y(e) <= G_y(e - m_k) + r_k (a shortest
    path), so d . y + G_y(e) <= c_k + (d - m_k) . y + G_y(e - m_k); a max of
    consistent functions is consistent; and every term is 0 at d = 0. All in
    exact integers. In open space this closes the LP's parity gaps (the goal two
    layers down and one row aside cannot be reached by "half" diagonal moves),
    so A* walks a straight optimal run with one expansion per cell.

    Returns q = 1 and empty arrays when no vertex needs a correction.
    """
    costs, vertices, tight = _integer_vertices(int_table)
    index = np.array([np.gcd.reduce(np.abs(_DETS[t[_TRIPLES].all(axis=1)])) for t in tight])
    needs = index > 1
    if not needs.any():
        return 1, np.zeros((0, 3), dtype=np.int64), np.zeros((0, 1), dtype=np.int64)
    q = int(np.lcm.reduce(index[needs]))
    w = vertices[needs]
    reduced = costs[None, :] - w @ MOVES.astype(np.int64).T  # [n, 26], >= 0, 0 where tight
    unreached = np.iinfo(np.int64).max // 4
    g = np.full((len(w), q, q, q), unreached, dtype=np.int64)
    g[:, 0, 0, 0] = 0
    while True:  # Bellman-Ford on the torus: at most q**3 rounds, a handful in practice
        before = g.copy()
        for k, m in enumerate(MOVES.astype(np.int64)):
            step = np.roll(g, shift=tuple(m), axis=(1, 2, 3)) + reduced[:, k, None, None, None]
            np.minimum(g, step, out=g)
        if np.array_equal(g, before):
            break
    if g.max() >= unreached:
        raise AssertionError("the moves do not reach every residue")
    return q, w, g.reshape(len(w), -1)


@njit(cache=True, inline="always")
def heuristic_at(dx, dy, dz, vx, vy, vz, w, corr, q):
    """max(0, LP bound over d's octant rows, corrected terms of `group_corrections`): int64."""
    o = (4 if dx < 0 else 0) + (2 if dy < 0 else 0) + (1 if dz < 0 else 0)
    best = 0
    for i in range(vx.shape[1]):
        best = max(best, dx * vx[o, i] + dy * vy[o, i] + dz * vz[o, i])
    if w.shape[0] > 0:
        if q & (q - 1) == 0:  # a power of two (2 or 4, the usual): masks, exact for negatives
            e = ((dx & (q - 1)) * q + (dy & (q - 1))) * q + (dz & (q - 1))
        else:
            e = ((dx % q) * q + dy % q) * q + dz % q  # Python %: in [0, q)
        for i in range(w.shape[0]):
            best = max(best, dx * w[i, 0] + dy * w[i, 1] + dz * w[i, 2] + corr[i, e])
    return best


@functools.lru_cache(maxsize=64)
def _tables_for(costs_bytes: bytes):
    costs = np.frombuffer(costs_bytes, dtype=np.int64)
    q, w, corr = group_corrections(costs)
    vertices = integer_octant_vertices(costs)
    vx, vy, vz = (np.ascontiguousarray(vertices[..., i]) for i in range(3))
    return vx, vy, vz, w, corr, np.int64(q)


def heuristic_tables(int_table: np.ndarray, enabled: bool = True):
    """(vx, vy, vz, W, G, q): the tables of `heuristic_at` for fixed-point costs, as
    `astar._search_box` takes them (the octant vertices split by axis; `group_corrections`).

    Zeros (h = 0, Dijkstra) unless `enabled`. Cached by the layer-minimum costs (the
    detours of the baselines and the speed rounds repeat tables).
    """
    if not enabled:
        zeros = np.zeros((8, 1), dtype=np.int64)
        return (zeros, zeros, zeros, np.zeros((0, 3), dtype=np.int64),
                np.zeros((0, 1), dtype=np.int64), np.int64(1))
    costs = np.ascontiguousarray(int_table.reshape(-1, 26).min(axis=0), dtype=np.int64)
    return _tables_for(costs.tobytes())
