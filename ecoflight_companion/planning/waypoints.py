"""From a lattice path to few waypoints that keep the clearance, proven by distance.

Two rules decide whether a straight segment may be flown.

*The voxel rule* (`segment_is_clear`): every voxel the segment touches is
free under the `maps.Occupancy` the planner used. "Touches" is the closed
supercover: the voxels the segment passes through, plus, where it passes
exactly through an edge or a corner between voxels, all the voxels sharing
that edge or corner. This is the planner's move-legality rule
(`planning.astar`) extended to any segment. It judges a voxel by its centre
only, so a long segment can pass within centimetres of a building (issue 15).

*The distance rule* (`Keepout`): every building column is the cell's square
footprint from the ground up to its top, ``heights[iy, ix]``. A point p keeps
the clearance from a column when its horizontal distance to the footprint is
at least `margin_m`, or it is at least `clearance_m` above the top. A segment
keeps it when every one of its points does for every column: the exact
swept-point test against the real geometry (`Keepout.segment_is_clear`), not
voxel centres. It is the occupancy's rule (`maps.occupancy`: free iff
z >= dilated top + clearance, the dilation a disc of radius `margin_m`)
applied at every point of the segment instead of at voxel centres, so every
lattice move passes it: the move's segment lies in the box of the four
voxel centres it spans, and from any point of that box the nearest square is
no nearer than from one of those centres (an axis at a time), whose voxels
the move rule requires free at both layers.

The simplifier (`flight_cells`) accepts a waypoint sequence only if every
segment passes both rules, and it also keeps the autopilot's corner cut
clear: an autopilot switches to the next leg within its acceptance radius R
of a waypoint and flies a curve inside the corner, inside the triangle of
the corner and the points R before and R after it; the innermost line of
that triangle, the *cut chord* from the point R before the corner to the
point R after it (less where a leg is shorter), must pass the distance rule
too (`corner_chord`). Corners whose chord fails are moved, off the lattice
path if need be, to nearby voxel centres where it passes.

Then the mission is tidied (issue 14): no two waypoints closer than R, no
three (nearly) collinear, each removal or merge accepted only when the new
segments and chords still pass both rules.

Tolerance: the distance rule is computed in float64 with a slack of
`GEOMETRY_EPS_M` (1e-9 m) in favour of acceptance, so that a segment exactly
at the margin or exactly at the clearance (as the lattice's are) passes.

The traversal is Amanatides and Woo's (1987) voxel walk done in integers:
between voxel centres, the segment crosses the boundary planes of axis a at
t = (2j + 1) / (2 |d_a|), so comparing crossing times is comparing integer
fractions, exactly, and ties (edges, corners) are detected exactly too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ecoflight_companion.planning.lattice import MOVES

_MOVES64 = MOVES.astype(np.int64)

#: Slack (m) of the distance rule in favour of acceptance (float rounding only).
GEOMETRY_EPS_M = 1e-9
#: Relative slack of "costs no more energy" in the string pulling: dropping a collinear
#: waypoint changes the sum of the legs' energies by rounding only, either way.
ENERGY_RTOL = 1e-9
#: Acceptance radius (m) the missions send (mission.build_mission's default).
ACCEPTANCE_RADIUS_M = 2.0
#: A waypoint whose legs turn by less than this (degrees) is "collinear" with its neighbours.
COLLINEAR_DEG = 3.0
#: ... or one that lies within this distance (m) of the line through its neighbours.
COLLINEAR_OFFSET_M = 0.1
#: Tidying may raise the flight's energy by at most this share (it usually lowers it).
TIDY_ENERGY_TOLERANCE = 0.005
#: How many rounds of tidying and corner repair at most (each round only removes or moves).
REFINE_ROUNDS = 6
#: How many feasible replacements a repair collects (nearest first) before it picks by energy.
REPAIR_CHOICES = 6
#: Corner polishing: the step sizes (cells, coarse to fine) and the sweeps per step at most.
POLISH_STEPS = (8, 4, 2, 1)
POLISH_ROUNDS = 3
#: ... and how many of the cheapest moves of a corner it checks against the rules at most.
POLISH_TRIES = 12


# --------------------------------------------------------------------------- voxel rule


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


# --------------------------------------------------------------------------- distance rule


@njit(cache=True, inline="always")
def _meets_rect(ax, ay, bx, by, x0, x1, y0, y1):
    """Whether the closed 2-D segment a-b meets the closed rectangle (Liang-Barsky)."""
    t0 = 0.0
    t1 = 1.0
    dx = bx - ax
    dy = by - ay
    for k in range(4):
        if k == 0:
            p, q = -dx, ax - x0
        elif k == 1:
            p, q = dx, x1 - ax
        elif k == 2:
            p, q = -dy, ay - y0
        else:
            p, q = dy, y1 - ay
        if p == 0.0:
            if q < 0.0:
                return False
        else:
            r = q / p
            if p < 0.0:
                if r > t1:
                    return False
                if r > t0:
                    t0 = r
            else:
                if r < t0:
                    return False
                if r < t1:
                    t1 = r
    return t0 <= t1


@njit(cache=True, inline="always")
def _rect_dist2(px, py, x0, x1, y0, y1):
    dx = max(x0 - px, 0.0, px - x1)
    dy = max(y0 - py, 0.0, py - y1)
    return dx * dx + dy * dy


@njit(cache=True, inline="always")
def _point_seg_dist2(px, py, ax, ay, bx, by):
    dx = bx - ax
    dy = by - ay
    length2 = dx * dx + dy * dy
    t = 0.0
    if length2 > 0.0:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / length2, 0.0), 1.0)
    ex = ax + t * dx - px
    ey = ay + t * dy - py
    return ex * ex + ey * ey


@njit(cache=True)
def _column_hit(ax, ay, az, bx, by, bz, x0, x1, y0, y1, floor_z, margin, eps):
    """Whether a point of a-b lower than floor_z comes within `margin` of the square
    [x0, x1] x [y0, y1] horizontally (margin 0: into the square's interior)."""
    dz = bz - az
    limit = floor_z - eps
    t0 = 0.0
    t1 = 1.0
    if dz == 0.0:
        if az >= limit:
            return False
    elif dz > 0.0:
        t1 = min(1.0, (limit - az) / dz)
        if t1 < 0.0:
            return False
    else:
        t0 = max(0.0, (limit - az) / dz)
        if t0 > 1.0:
            return False
    px, py = ax + t0 * (bx - ax), ay + t0 * (by - ay)
    qx, qy = ax + t1 * (bx - ax), ay + t1 * (by - ay)
    reach = margin - eps
    if reach <= 0.0:  # no margin: only the interior of the footprint counts
        return _meets_rect(px, py, qx, qy, x0 + eps, x1 - eps, y0 + eps, y1 - eps)
    if _meets_rect(px, py, qx, qy, x0, x1, y0, y1):
        return True
    # Segment and rectangle apart: the least distance is from an end of one to the other.
    reach2 = reach * reach
    if _rect_dist2(px, py, x0, x1, y0, y1) < reach2 or _rect_dist2(qx, qy, x0, x1, y0, y1) < reach2:
        return True
    for cx, cy in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
        if _point_seg_dist2(cx, cy, px, py, qx, qy) < reach2:
            return True
    return False


@njit(cache=True)
def _keepout_hit(tops, res, margin, clearance, eps, ax, ay, az, bx, by, bz):
    """Whether segment a-b (metres) breaks the distance rule against any column of `tops`.

    Walks the columns along the segment's major horizontal axis: for each slab of
    columns, only the rows its part of the segment can come within `margin` of.
    """
    ny, nx = tops.shape
    zmin = min(az, bz)
    reach = margin + 1e-7  # wide enough for every column within margin, despite rounding
    swap = abs(by - ay) > abs(bx - ax)
    if swap:  # walk along y: exchange the roles of x and y
        ax, ay = ay, ax
        bx, by = by, bx
        n_major, n_minor = ny, nx
    else:
        n_major, n_minor = nx, ny
    dx = bx - ax
    dy = by - ay
    lo = min(ax, bx) - reach
    hi = max(ax, bx) + reach
    i0 = max(int(math.floor(lo / res)), 0)
    i1 = min(int(math.floor(hi / res)), n_major - 1)
    for i in range(i0, i1 + 1):
        s0 = i * res - reach
        s1 = (i + 1) * res + reach
        if dx == 0.0:
            ta, tb = 0.0, 1.0
        else:
            ta = (s0 - ax) / dx
            tb = (s1 - ax) / dx
            if ta > tb:
                ta, tb = tb, ta
            ta = max(ta, 0.0)
            tb = min(tb, 1.0)
            if ta > tb:
                continue
        ya = ay + ta * dy
        yb = ay + tb * dy
        j0 = max(int(math.floor((min(ya, yb) - reach) / res)), 0)
        j1 = min(int(math.floor((max(ya, yb) + reach) / res)), n_minor - 1)
        for j in range(j0, j1 + 1):
            if swap:
                top = tops[i, j]
            else:
                top = tops[j, i]
            floor_z = top + clearance
            if zmin >= floor_z - eps:
                continue
            if swap:  # back to (x, y) for the column test
                if _column_hit(ay, ax, az, by, bx, bz, j * res, (j + 1) * res, i * res,
                               (i + 1) * res, floor_z, margin, eps):
                    return True
            elif _column_hit(ax, ay, az, bx, by, bz, i * res, (i + 1) * res, j * res,
                             (j + 1) * res, floor_z, margin, eps):
                return True
    return False


@njit(cache=True)
def _farthest_visible(min_free, max_free, nz, cells, points, i, tops, res, margin, clearance,
                      eps, distance):
    """Largest j > i such that all of cells[i+1..j] are in sight of cells[i] (both rules
    when `distance`, else the voxel rule only)."""
    j = i + 1
    while j + 1 < cells.shape[0]:
        if not _segment_clear(min_free, max_free, nz, cells[i], cells[j + 1]):
            break
        if distance and _keepout_hit(tops, res, margin, clearance, eps, points[i, 0],
                                     points[i, 1], points[i, 2], points[j + 1, 0],
                                     points[j + 1, 1], points[j + 1, 2]):
            break
        j += 1
    return j


# --------------------------------------------------------------------------- public rules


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
    """Whether every voxel the segment a_cell -> b_cell touches is free in `occ` (voxel rule).

    This judges voxels by their centres: it is the lattice's legality rule, not
    a clearance proof (see `Keepout.segment_is_clear` for that).

    Example
    -------
    >>> from ecoflight_companion import maps
    >>> city = maps.load("missions/city.npz")
    >>> occ = maps.occupancy(city, clearance_m=2.0, margin_m=1.0)
    >>> segment_is_clear(occ, (4, 4, 5), (4, 300, 5)), segment_is_clear(occ, (4, 4, 5), (300, 300, 5))
    (True, False)
    """
    return bool(_segment_clear(
        occ.min_free_iz, occ.max_free_iz, occ.nz,
        np.asarray(a_cell, dtype=np.int64), np.asarray(b_cell, dtype=np.int64),
    ))


@dataclass(frozen=True, eq=False)
class Keepout:
    """The buildings as columns, and how far a flown segment must keep from them.

    Attributes
    ----------
    tops : float64 [ny, nx]
        Top of each column (the map's `heights`, m above the datum); column
        (ix, iy) stands on the square [ix*res, (ix+1)*res] x [iy*res, (iy+1)*res].
    resolution : float
        Horizontal cell size, m.
    margin_m : float
        Least horizontal distance to a footprint for a point lower than its top + clearance.
    clearance_m : float
        Least height above a top for a point horizontally nearer than the margin.
    """

    tops: np.ndarray
    resolution: float
    margin_m: float
    clearance_m: float

    def segment_is_clear(self, a_m: Sequence[float], b_m: Sequence[float]) -> bool:
        """Whether every point of the segment a_m -> b_m (ENU metres) keeps the clearance.

        That is: for every column, no point of the segment is both horizontally
        nearer than `margin_m` to its footprint (for margin 0: over its interior)
        and lower than its top + `clearance_m`. Exact, up to GEOMETRY_EPS_M.

        Example
        -------
        >>> from ecoflight_companion import maps
        >>> k = keepout(maps.load("missions/city.npz"), clearance_m=2.0, margin_m=1.0)
        >>> k.segment_is_clear((4.5, 4.5, 7.0), (4.5, 300.5, 7.0))     # along a street
        True
        >>> k.segment_is_clear((4.5, 4.5, 7.0), (300.5, 300.5, 7.0))   # through blocks
        False
        """
        a = np.asarray(a_m, dtype=np.float64)
        b = np.asarray(b_m, dtype=np.float64)
        return not _keepout_hit(self.tops, float(self.resolution), float(self.margin_m),
                                float(self.clearance_m), GEOMETRY_EPS_M,
                                a[0], a[1], a[2], b[0], b[1], b[2])

    def path_is_clear(self, points_m: np.ndarray) -> bool:
        """Whether every leg of a polyline [N, 3] passes `segment_is_clear`."""
        points = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        return all(self.segment_is_clear(a, b) for a, b in zip(points[:-1], points[1:]))


def keepout(obstacle_map, clearance_m: float = 2.0, margin_m: float = 1.0) -> Keepout:
    """The distance rule for a map: its heights as columns, with this clearance and margin.

    Raises
    ------
    ValueError
        Negative or non-finite clearance or margin.
    """
    for key, value in (("clearance_m", clearance_m), ("margin_m", margin_m)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{key} is {value!r}; expected a finite number >= 0")
    tops = np.ascontiguousarray(obstacle_map.heights, dtype=np.float64)
    return Keepout(tops, float(obstacle_map.resolution), float(margin_m), float(clearance_m))


def corner_chord(before_m: Sequence[float], corner_m: Sequence[float], after_m: Sequence[float],
                 radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The cut chord of a corner: from `radius_m` before it to `radius_m` after it.

    The points lie on the incoming and the outgoing leg, at most a leg's length
    from the corner. An autopilot that switches legs within `radius_m` of a
    waypoint flies inside the triangle (chord start, corner, chord end); the
    chord is that triangle's innermost line.

    Example
    -------
    >>> a, b = corner_chord((0, 0, 0), (10, 0, 0), (10, 10, 0), 2.0)
    >>> a.tolist(), b.tolist()
    ([8.0, 0.0, 0.0], [10.0, 2.0, 0.0])
    """
    p = np.asarray(before_m, dtype=np.float64)
    c = np.asarray(corner_m, dtype=np.float64)
    n = np.asarray(after_m, dtype=np.float64)
    u, v = c - p, n - c
    lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    a = c - u * (min(radius_m, lu) / lu) if lu > 0 else c.copy()
    b = c + v * (min(radius_m, lv) / lv) if lv > 0 else c.copy()
    return a, b


def turn_deg(before_m, corner_m, after_m) -> float:
    """How much the path turns at `corner_m`, in degrees (0: straight on)."""
    u = [float(c) - float(b) for b, c in zip(before_m, corner_m)]
    v = [float(a) - float(c) for c, a in zip(corner_m, after_m)]
    lu, lv = math.hypot(*u), math.hypot(*v)
    if lu == 0 or lv == 0:
        return 0.0
    cos = (u[0] * v[0] + u[1] * v[1] + u[2] * v[2]) / (lu * lv)
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def offset_m(before_m, corner_m, after_m) -> float:
    """Distance from `corner_m` to the segment joining its neighbours."""
    p = [float(v) for v in before_m]
    c = [float(v) for v in corner_m]
    d = [float(n) - q for q, n in zip(p, after_m)]
    length2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    t = 0.0
    if length2 > 0:
        t = ((c[0] - p[0]) * d[0] + (c[1] - p[1]) * d[1] + (c[2] - p[2]) * d[2]) / length2
        t = min(1.0, max(0.0, t))
    return math.hypot(p[0] + t * d[0] - c[0], p[1] + t * d[1] - c[1], p[2] + t * d[2] - c[2])


def is_collinear(before_m, corner_m, after_m, *, max_turn_deg: float = COLLINEAR_DEG,
                 max_offset_m: float = COLLINEAR_OFFSET_M) -> bool:
    """Whether a waypoint is redundant in line: it turns the path by less than `max_turn_deg`,
    or lies within `max_offset_m` of the segment joining its neighbours."""
    return (turn_deg(before_m, corner_m, after_m) < max_turn_deg
            or offset_m(before_m, corner_m, after_m) < max_offset_m)


# --------------------------------------------------------------------------- simplification


def simplify(
    cells: np.ndarray,
    occ,
    energy_j: Callable[[np.ndarray], float],
    to_metres: Callable[[np.ndarray], np.ndarray],
    *,
    pinned: Sequence[int] = (),
    keepout: Keepout | None = None,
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
        tops, res, margin, clearance, distance = np.zeros((1, 1)), 1.0, 0.0, 0.0, False
    else:
        tops, res, margin, clearance, distance = (keepout.tops, keepout.resolution,
                                                  keepout.margin_m, keepout.clearance_m, True)
    keep = [0]
    best = energy_j(points)
    i = 0
    while i < n - 1:
        limit = next((p for p in stops if p > i), n - 1)
        far = min(_farthest_visible(occ.min_free_iz, occ.max_free_iz, occ.nz, cells64, points, i,
                                    tops, res, margin, clearance, GEOMETRY_EPS_M, distance),
                  limit)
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


class _Refiner:
    """Tidying, corner repair and polish of a waypoint list (voxel cells), keeping every rule."""

    def __init__(self, occ, keepout: Keepout, energy_j, to_metres, radius_m: float,
                 max_turn_deg: float, max_offset_m: float):
        self.occ, self.keepout = occ, keepout
        self.energy_j, self.to_metres = energy_j, to_metres
        self.radius = float(radius_m)
        self.max_turn_deg, self.max_offset_m = max_turn_deg, max_offset_m
        self._segments: dict[tuple, bool] = {}
        self._metres: dict[tuple, np.ndarray] = {}

    # -- the rules, on voxel cells (tuples)

    def m(self, cell: tuple) -> np.ndarray:
        point = self._metres.get(cell)
        if point is None:
            point = self._metres[cell] = np.asarray(
                self.to_metres(np.array([cell], dtype=np.int64))[0], dtype=np.float64)
        return point

    def segment_ok(self, a: tuple, b: tuple) -> bool:
        key = (a, b) if a <= b else (b, a)
        ok = self._segments.get(key)
        if ok is None:
            ok = (a != b and segment_is_clear(self.occ, a, b)
                  and self.keepout.segment_is_clear(self.m(a), self.m(b)))
            self._segments[key] = ok
        return ok

    def chord_ok(self, p: tuple, c: tuple, n: tuple) -> bool:
        if self.radius <= 0:
            return True
        a, b = corner_chord(self.m(p), self.m(c), self.m(n), self.radius)
        return self.keepout.segment_is_clear(a, b)

    def spaced(self, a: tuple, b: tuple) -> bool:
        return math.dist(self.m(a), self.m(b)) >= self.radius

    def collinear(self, p: tuple, c: tuple, n: tuple) -> bool:
        return is_collinear(self.m(p), self.m(c), self.m(n), max_turn_deg=self.max_turn_deg,
                            max_offset_m=self.max_offset_m)

    def energy(self, cells: list) -> float:
        return float(self.energy_j(np.array([self.m(c) for c in cells])))

    def chords_ok(self, w: list, ks) -> list[bool]:
        return [self.chord_ok(w[k - 1], w[k], w[k + 1]) for k in ks if 0 < k < len(w) - 1]

    # -- edits

    def _splice_ok(self, w: list, lo: int, hi: int, new: list, was_ok: dict) -> bool:
        """Whether w[:lo] + new + w[hi+1:] has every new segment clear, every new corner's
        chord clear, and every other corner's chord clear if it was (was_ok: waypoint ->
        its chord was clear)."""
        seq = [w[lo - 1]] + new + [w[hi + 1]]
        for a, b in zip(seq[:-1], seq[1:]):
            if not self.segment_ok(a, b):
                return False
        trial = w[:lo] + new + w[hi + 1:]
        for k in range(max(lo - 1, 1), min(lo + len(new) + 1, len(trial) - 1)):
            required = lo <= k < lo + len(new) or was_ok.get(trial[k], True)
            if required and not self.chord_ok(trial[k - 1], trial[k], trial[k + 1]):
                return False
        return True

    def _chord_status(self, w: list, around: tuple[int, int] | None = None) -> dict:
        """Waypoint -> whether its corner chord is clear (only for w[lo - 1..hi + 1] when
        around = (lo, hi): the corners an edit of w[lo..hi] can change)."""
        lo, hi = (1, len(w) - 2) if around is None else (max(around[0] - 1, 1),
                                                          min(around[1] + 1, len(w) - 2))
        return {w[k]: self.chord_ok(w[k - 1], w[k], w[k + 1]) for k in range(lo, hi + 1)}

    def _candidates(self, centre_m: np.ndarray, same_column_as: tuple | None,
                    before: tuple, after: tuple):
        """Free voxels near a point, nearest first, at least the radius from `before` and
        `after` and not collinear with them (only in one column when pinned)."""
        occ = self.occ
        res = self.keepout.resolution
        vres = float(self.to_metres(np.array([[0, 0, 1]]))[0, 2]
                     - self.to_metres(np.array([[0, 0, 0]]))[0, 2])
        reach_h = int(min(8, math.ceil((self.radius + self.keepout.margin_m) / res) + 1))
        reach_down = int(min(8, math.ceil(self.radius / vres) + 1))
        reach_up = int(min(8, math.ceil((self.radius + self.keepout.clearance_m) / vres) + 1))
        cx, cy, cz = (int(math.floor(v)) for v in (centre_m[0] / res, centre_m[1] / res,
                                                    centre_m[2] / vres))
        if same_column_as is not None:
            xs = np.array([same_column_as[0]])
            ys = np.array([same_column_as[1]])
        else:
            xs = np.arange(cx - reach_h, cx + reach_h + 1)
            ys = np.arange(cy - reach_h, cy + reach_h + 1)
        zs = np.arange(cz - reach_down, cz + reach_up + 1)
        gx, gy, gz = (g.ravel() for g in np.meshgrid(xs, ys, zs, indexing="ij"))
        free = occ.is_free(gx, gy, gz)
        gx, gy, gz = gx[free], gy[free], gz[free]
        if not len(gx):
            return []
        c = self.to_metres(np.column_stack([gx, gy, gz]))
        p, n = self.m(before), self.m(after)
        u, v = c - p, n - c
        lu, lv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
        spaced = (lu >= self.radius) & (lv >= self.radius) & (lu > 0) & (lv > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.clip(np.sum(u * v, axis=1) / (lu * lv), -1.0, 1.0)
            d = n - p
            t = np.clip((c - p) @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
        turn = np.degrees(np.arccos(cos))
        off = np.linalg.norm(p + t[:, None] * d - c, axis=1)
        keep = spaced & (turn >= self.max_turn_deg) & (off >= self.max_offset_m)
        order = np.flatnonzero(keep)[np.argsort(np.linalg.norm(c[keep] - centre_m, axis=1),
                                                kind="stable")]
        return [(int(gx[i]), int(gy[i]), int(gz[i])) for i in order]

    def replace(self, w: list, lo: int, hi: int, pinned: set, *, must_fix: bool,
                budget_j: float, must_pass: tuple = (), drop_pinned: bool = False,
                drop_only: bool = False) -> list | None:
        """w with w[lo..hi] (interior) replaced by nothing or by one nearby voxel centre,
        keeping every rule (and the spacing); None if nothing works.

        Every segment made must pass both rules and every new corner's chord must
        pass; an old corner's chord must still pass if it did, and must pass if it
        is in `must_pass`. A pinned waypoint (in the set `pinned`) is not
        dropped (unless `drop_pinned`: it is in line), only moved within its column
        (the set then holds its new cell); with `drop_only`, never replaced.
        Unless `must_fix` (a repair, for safety), the flight's energy must stay
        within budget_j, or not rise.
        """
        was_ok = self._chord_status(w, (lo, hi))
        for cell in must_pass:
            was_ok[cell] = True
        held = [w[k] for k in range(lo, hi + 1) if w[k] in pinned]
        if len(held) > 1 and not drop_pinned:
            return None
        before, after = w[lo - 1], w[hi + 1]
        feasible = []
        if (drop_pinned or not held) and self._splice_ok(w, lo, hi, [], was_ok):
            feasible.append(w[:lo] + w[hi + 1:])
        if not feasible and not drop_only:
            mid = 0.5 * (self.m(w[lo]) + self.m(w[hi]))
            others = set(w[:lo]) | set(w[hi + 1:])
            for c in self._candidates(mid, held[0] if held else None, before, after):
                if c in others:
                    continue
                if self._splice_ok(w, lo, hi, [c], was_ok):
                    feasible.append(w[:lo] + [c] + w[hi + 1:])
                    if len(feasible) >= REPAIR_CHOICES:
                        break
        if not feasible:
            return None
        energy, best = min(((self.energy(f), f) for f in feasible), key=lambda s: s[0])
        if not must_fix and energy > budget_j and energy > self.energy(w) * (1 + ENERGY_RTOL):
            return None  # over the budget, and dearer than before the edit
        if held:
            pinned.discard(held[0])
            if len(best) == len(w) - hi + lo:
                pinned.add(best[lo])
        return best

    @staticmethod
    def _sweep(w: list, edit_at) -> tuple[list, bool]:
        """Each interior waypoint in turn: `edit_at(w, k)` gives the edited list or None;
        after an edit the corners around it changed, so look again one step back."""
        changed = False
        k = 1
        while k < len(w) - 1:
            edit = edit_at(w, k)
            if edit is None:
                k += 1
            else:
                w, changed = edit, True
                k = max(1, k - 1)
        return w, changed

    def tidy(self, w: list, pinned: set, budget_j: float) -> tuple[list, bool]:
        """Drop waypoints closer than the radius to a neighbour (or merge the pair), and
        collinear ones."""
        def edit_at(w: list, k: int) -> list | None:
            edit = None
            if self.collinear(w[k - 1], w[k], w[k + 1]):
                # in line, a pinned waypoint is no corner: it may go too
                edit = self.replace(w, k, k, pinned, must_fix=False, budget_j=budget_j,
                                    drop_pinned=True, drop_only=True)
            if edit is None and self.radius > 0:
                for a, b in ((k, k + 1), (k - 1, k)):
                    if self.spaced(w[a], w[b]):
                        continue
                    for lo, hi in ((k, k), (a, b)):
                        if 1 <= lo and hi <= len(w) - 2:
                            edit = self.replace(w, lo, hi, pinned, must_fix=False,
                                                budget_j=budget_j)
                            if edit is not None:
                                break
                    if edit is not None:
                        break
            return edit

        return self._sweep(w, edit_at)

    def prune(self, w: list, pinned: set) -> tuple[list, bool]:
        """Drop every waypoint that is redundant: without it every rule still holds and the
        flight costs no more (after a polish has moved its neighbours, a corner often is)."""
        def edit_at(w: list, k: int) -> list | None:
            if w[k] in pinned:
                return None
            return self.replace(w, k, k, pinned, must_fix=False, budget_j=self.energy(w),
                                drop_only=True)

        return self._sweep(w, edit_at)

    def repair(self, w: list, pinned: set) -> tuple[list, bool]:
        """Drop or move every corner whose cut chord breaks the distance rule: the corner
        itself, else one of its neighbours (so that it turns less or elsewhere), else the
        corner and a neighbour merged into one."""
        def edit_at(w: list, k: int) -> list | None:
            if self.chord_ok(w[k - 1], w[k], w[k + 1]):
                return None
            corner = w[k]
            edit = self.replace(w, k, k, pinned, must_fix=True, budget_j=math.inf)
            for lo, hi in ((k - 1, k - 1), (k + 1, k + 1), (k - 1, k), (k, k + 1)):
                if edit is not None:
                    break
                if 1 <= lo and hi <= len(w) - 2:
                    must = (corner,) if not lo <= k <= hi else ()
                    edit = self.replace(w, lo, hi, pinned, must_fix=True, budget_j=math.inf,
                                        must_pass=must)
            return edit

        return self._sweep(w, edit_at)

    def polish(self, w: list, pinned: set, local_energy_j=None) -> tuple[list, bool]:
        """Move corners to neighbouring voxel centres while the flight gets cheaper.

        Coordinate descent: each interior waypoint in turn (not a pinned one) tries
        the 26 lattice moves of POLISH_STEPS cells (coarse to fine) and takes the
        cheapest that lowers the flight's energy and keeps every rule (segments,
        chords, spacing, no collinear corner; of the POLISH_TRIES cheapest); until no
        move helps, at most POLISH_ROUNDS sweeps per step. `local_energy_j(before [b, 3],
        candidates [n, 3], after [a, 3]) -> [n]`, the energy of the sub-path
        through each candidate up to a constant, ranks the moves in one call; the
        move taken is confirmed on the whole flight with `energy_j`.
        """
        changed = False
        moves = _MOVES64
        energy_now = self.energy(w)
        for step in POLISH_STEPS:
            for _ in range(POLISH_ROUNDS):
                improved = False
                for k in range(1, len(w) - 1):
                    if w[k] in pinned:
                        continue
                    cands = np.asarray(w[k], dtype=np.int64) + step * moves
                    cands = cands[self.occ.is_free(cands[:, 0], cands[:, 1], cands[:, 2])]
                    if not len(cands):
                        continue
                    lo, hi = max(0, k - 2), min(len(w), k + 3)
                    before = np.array([self.m(c) for c in w[lo:k]]).reshape(-1, 3)
                    after = np.array([self.m(c) for c in w[k + 1:hi]]).reshape(-1, 3)
                    metres = self.to_metres(cands)
                    # spaced from both neighbours and not in line with them (vectorised)
                    p, n = self.m(w[k - 1]), self.m(w[k + 1])
                    u, v = metres - p, n - metres
                    lu, lv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
                    ok = (lu >= max(self.radius, 1e-12)) & (lv >= max(self.radius, 1e-12))
                    with np.errstate(invalid="ignore", divide="ignore"):
                        cos = np.clip(np.sum(u * v, axis=1) / (lu * lv), -1.0, 1.0)
                        d = n - p
                        t = np.clip(u @ d / max(float(d @ d), 1e-300), 0.0, 1.0)
                    ok &= np.degrees(np.arccos(cos)) >= self.max_turn_deg
                    ok &= np.linalg.norm(p + t[:, None] * d - metres, axis=1) >= self.max_offset_m
                    if not ok.any():
                        continue
                    cands, metres = cands[ok], np.vstack([metres[ok], self.m(w[k])[None, :]])
                    if local_energy_j is not None:
                        scores = np.asarray(local_energy_j(before, metres, after), float)
                    else:
                        scores = np.array([self.energy_j(np.vstack([before, c[None], after]))
                                           for c in metres])
                    current = scores[-1]
                    better = np.flatnonzero(scores[:-1] < current - abs(current) * 1e-9)
                    if not len(better):
                        continue
                    was_ok = self._chord_status(w, (k, k))
                    order = better[np.argsort(scores[better], kind="stable")]
                    for i in order[:POLISH_TRIES]:
                        c = tuple(int(v) for v in cands[i])
                        if c in w or not self._splice_ok(w, k, k, [c], was_ok):
                            continue
                        trial = w[:k] + [c] + w[k + 1:]
                        energy = self.energy(trial)
                        if energy < energy_now:
                            w, energy_now, improved, changed = trial, energy, True, True
                        break  # the best admissible move is taken or refused: next corner
                if not improved:
                    break
        return w, changed

    def failures(self, w: list) -> dict:
        """What still breaks a rule: counts of bad segments, chords, close pairs, collinear."""
        return {
            "segments": sum(not self.segment_ok(a, b) for a, b in zip(w[:-1], w[1:])),
            "chords": sum(not ok for ok in self.chords_ok(w, range(1, len(w) - 1))),
            "close": sum(not self.spaced(a, b) for a, b in zip(w[:-1], w[1:])),
            "collinear": sum(self.collinear(w[k - 1], w[k], w[k + 1])
                             for k in range(1, len(w) - 1)),
        }


@dataclass(frozen=True)
class Waypoints:
    """The outcome of `flight_cells`.

    cells: int64 [M, 3], the waypoints' voxels (their centres are flown), start first, goal
    last; not all on the lattice path where a corner had to move.
    simplified: how many waypoints the string pulling kept before tidying and repair.
    unresolved: rule -> how many places still break it ("chords", "close", "collinear";
    "segments" is always 0): a corner whose cut chord could not be made clear, a pair
    that could not be spaced, a collinear waypoint that could not go.
    """

    cells: np.ndarray
    simplified: int
    unresolved: dict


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
) -> Waypoints:
    """The waypoints to fly a lattice path: few, clear by distance, corners cut safely.

    1. `simplify` with the distance rule (every segment keeps `keepout`).
    2. Tidy: drop a waypoint closer than `acceptance_radius_m` to a neighbour (or
       merge the pair into one nearby voxel centre), and drop a waypoint that turns
       the path by less than `max_turn_deg` or lies within `max_offset_m` of its
       neighbours' segment; each edit only if the new segments pass both rules, no
       corner chord that passed stops passing, and the flight's energy stays within
       TIDY_ENERGY_TOLERANCE of the simplified one (or does not rise).
    3. Repair: a corner whose cut chord (`corner_chord`, `acceptance_radius_m`)
       breaks the distance rule is dropped, or moved to the nearest voxel centres
       (up to (radius + margin) / resolution cells, least energy among the first
       REPAIR_CHOICES that pass) where its segments and chord, and its neighbours'
       chords, pass; else one of its neighbours is moved or merged with it so that
       it passes. Pinned waypoints stay, or move within their column.
    4. Prune: drop every waypoint without which every rule still holds and the
       energy does not rise (`_Refiner.prune`).
    5. Repeat 2-4 until nothing changes (at most REFINE_ROUNDS rounds).
    6. Polish (`polish=True`): move corners, off the lattice path, to neighbouring
       voxel centres while the energy falls and every rule holds (`_Refiner.polish`),
       then steps 2-4 again.

    Every segment of the result passes both rules (`segment_is_clear` and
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
    max_turn_deg, max_offset_m : what counts as collinear (`is_collinear`)
    local_energy_j : optional, (before [b, 3], corners [n, 3], after [a, 3]) -> [n]:
        energy of the sub-path before + corner + after for each corner, equal to
        `energy_j` of it up to a constant; makes the polish fast
    polish : whether to run step 5

    Returns
    -------
    Waypoints
    """
    cells64 = np.ascontiguousarray(cells, dtype=np.int64)
    keep = simplify(cells64, occ, energy_j, to_metres, pinned=pinned, keepout=keepout)
    pinned_cells = [cells64[p] for p in pinned if 0 < p < len(cells64) - 1]
    return refine_waypoints(cells64[keep], occ, keepout, energy_j, to_metres,
                            pinned_cells=pinned_cells, acceptance_radius_m=acceptance_radius_m,
                            max_turn_deg=max_turn_deg, max_offset_m=max_offset_m,
                            local_energy_j=local_energy_j, polish=polish)


def refine_waypoints(
    waypoint_cells: np.ndarray,
    occ,
    keepout: Keepout,
    energy_j: Callable[[np.ndarray], float],
    to_metres: Callable[[np.ndarray], np.ndarray],
    *,
    pinned_cells: Sequence[Sequence[int]] = (),
    acceptance_radius_m: float = ACCEPTANCE_RADIUS_M,
    max_turn_deg: float = COLLINEAR_DEG,
    max_offset_m: float = COLLINEAR_OFFSET_M,
    local_energy_j: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
    polish: bool = True,
) -> Waypoints:
    """Steps 2-6 of `flight_cells` on waypoints already made (voxel cells [M, 3] whose
    segments pass both rules): tidy, repair, and (`polish`) polish them.

    `pinned_cells` are waypoints to keep (see `flight_cells`). Returns `Waypoints`
    (its `simplified` is M).
    """
    w = [tuple(int(v) for v in c) for c in np.asarray(waypoint_cells, dtype=np.int64)]
    refiner = _Refiner(occ, keepout, energy_j, to_metres, acceptance_radius_m, max_turn_deg,
                       max_offset_m)
    if len(w) <= 2:
        return Waypoints(np.array(w, dtype=np.int64).reshape(-1, 3), len(w),
                         refiner.failures(w))
    pinned = {tuple(int(v) for v in c) for c in pinned_cells} & set(w[1:-1])
    budget_j = refiner.energy(w) * (1.0 + TIDY_ENERGY_TOLERANCE)
    simplified = len(w)
    for round_ in range(REFINE_ROUNDS + 1):
        w, tidied = refiner.tidy(w, pinned, budget_j)
        w, repaired = refiner.repair(w, pinned)
        w, pruned = refiner.prune(w, pinned)
        if tidied or repaired or pruned:
            continue
        if not polish or round_ == REFINE_ROUNDS:
            break
        w, polished = refiner.polish(w, pinned, local_energy_j)
        polish = False  # once; then tidy and repair once more if it moved anything
        if not polished:
            break
    return Waypoints(np.array(w, dtype=np.int64), simplified, refiner.failures(w))
