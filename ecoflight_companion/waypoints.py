"""From a lattice path to few waypoints: line-of-sight shortcuts that keep the clearance.

A shortcut between two voxel centres is allowed only if every voxel its
segment touches is free under the same `maps.Occupancy` the planner used.
"Touches" is the closed supercover: the voxels the segment passes through,
plus, where it passes exactly through an edge or a corner between voxels, all
the voxels sharing that edge or corner. This is the planner's move-legality
rule (`planning.astar`) extended to any segment, so every lattice edge is a
clear segment, and a shortcut is as safe as the lattice path it replaces.

The traversal is Amanatides and Woo's (1987) voxel walk done in integers:
between voxel centres, the segment crosses the boundary planes of axis a at
t = (2j + 1) / (2 |d_a|), so comparing crossing times is comparing integer
fractions, exactly, and ties (edges, corners) are detected exactly too.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numba import njit


@njit(cache=True)
def _supercover(a, b):
    """Voxels touched by the segment from voxel centre a to voxel centre b (int64 [K, 3])."""
    d = b - a
    n = np.abs(d)
    step = np.sign(d)
    total = n[0] + n[1] + n[2]
    out = np.empty(((total + 1) * 8, 3), dtype=np.int64)
    v = a.copy()
    out[0] = v
    count = 1
    crossed = np.zeros(3, dtype=np.int64)  # boundary planes crossed so far per axis
    while crossed[0] < n[0] or crossed[1] < n[1] or crossed[2] < n[2]:
        # Next crossing time of axis i is (2*crossed[i] + 1) / (2*n[i]); find the minimum.
        best = -1
        for i in range(3):
            if crossed[i] < n[i]:
                if best < 0 or (2 * crossed[i] + 1) * n[best] < (2 * crossed[best] + 1) * n[i]:
                    best = i
        axes = np.zeros(3, dtype=np.bool_)  # every axis crossing at that same time (a tie)
        for i in range(3):
            if crossed[i] < n[i]:
                axes[i] = (2 * crossed[i] + 1) * n[best] == (2 * crossed[best] + 1) * n[i]
        # Every voxel sharing the crossed face, edge or corner: v + any subset of the steps.
        for subset in range(1, 8):
            ok = True
            for i in range(3):
                if (subset >> i) & 1 and not axes[i]:
                    ok = False
            if not ok:
                continue
            for i in range(3):
                out[count, i] = v[i] + (step[i] if (subset >> i) & 1 else 0)
            count += 1
        for i in range(3):
            if axes[i]:
                v[i] += step[i]
                crossed[i] += 1
    return out[:count]


@njit(cache=True)
def _segment_clear(min_free, max_free, nz, a, b):
    voxels = _supercover(a, b)
    ny, nx = min_free.shape
    for r in range(voxels.shape[0]):
        ix, iy, iz = voxels[r, 0], voxels[r, 1], voxels[r, 2]
        if ix < 0 or ix >= nx or iy < 0 or iy >= ny or iz < 0 or iz >= nz:
            return False
        if iz < min_free[iy, ix] or iz > max_free[iy, ix]:
            return False
    return True


@njit(cache=True)
def _farthest_visible(min_free, max_free, nz, cells, i):
    """Largest j > i such that all of cells[i+1..j] are in sight of cells[i]."""
    j = i + 1
    while j + 1 < cells.shape[0] and _segment_clear(min_free, max_free, nz, cells[i], cells[j + 1]):
        j += 1
    return j


def supercover(a_cell: Sequence[int], b_cell: Sequence[int]) -> np.ndarray:
    """Every voxel the segment between two voxel centres touches (closed supercover).

    Parameters
    ----------
    a_cell, b_cell : (ix, iy, iz)
        End voxels; the segment joins their centres.

    Returns
    -------
    voxels : int64 [K, 3]
        Starting with `a_cell`, in the order the walk meets them, ending with
        `b_cell`; voxels met only at an edge or a corner are included.

    Example
    -------
    >>> supercover((0, 0, 0), (1, 1, 0)).tolist()   # passes through the corner
    [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    """
    return _supercover(np.asarray(a_cell, dtype=np.int64), np.asarray(b_cell, dtype=np.int64))


def segment_is_clear(occ, a_cell: Sequence[int], b_cell: Sequence[int]) -> bool:
    """Whether every voxel the segment a_cell -> b_cell touches is free in `occ`.

    Example
    -------
    >>> segment_is_clear(occ, (0, 0, 5), (40, 12, 5))   # doctest: +SKIP
    True
    """
    return bool(_segment_clear(
        occ.min_free_iz, occ.max_free_iz, occ.nz,
        np.asarray(a_cell, dtype=np.int64), np.asarray(b_cell, dtype=np.int64),
    ))


def simplify(
    cells: np.ndarray,
    occ,
    energy_j: Callable[[np.ndarray], float],
    to_metres: Callable[[np.ndarray], np.ndarray],
    *,
    pinned: Sequence[int] = (),
) -> np.ndarray:
    """Indices of the lattice cells to keep as waypoints.

    Greedy string pulling: from the last kept cell, take the farthest cell of
    the path such that it and every cell before it are in clear sight, and
    keep it if the whole flight (kept cells so far, that cell, then the rest
    of the lattice path) costs no more energy than the flight before the
    shortcut; otherwise try nearer cells, and at worst keep the next cell
    (which changes nothing). Each accepted step never raises the energy, so
    the result costs at most the lattice path flown cell by cell.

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
    points = to_metres(cells64)
    stops = sorted({int(p) for p in pinned if 0 < p < n - 1})
    keep = [0]
    best = energy_j(points)
    i = 0
    while i < n - 1:
        limit = next((p for p in stops if p > i), n - 1)
        far = min(_farthest_visible(occ.min_free_iz, occ.max_free_iz, occ.nz, cells64, i), limit)
        # A few candidates, farthest first, halving the reach; i + 1 always works.
        candidates = sorted({far, i + (far - i + 1) // 2, i + (far - i + 3) // 4}, reverse=True)
        for j in candidates:
            if j == i + 1:
                break
            trial = energy_j(np.concatenate([points[keep], points[j:]]))
            if trial <= best:
                best = trial
                break
        else:
            j = i + 1
        keep.append(j)
        i = j
    return np.asarray(keep, dtype=np.int64)
