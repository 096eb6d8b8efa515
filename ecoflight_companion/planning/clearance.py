"""Whether a straight segment may be flown: the voxel rule and the distance rule.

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

Tolerance: the distance rule is computed in float64 with a slack of
`GEOMETRY_EPS_M` (1e-9 m) in favour of acceptance, so that a segment exactly
at the margin or exactly at the clearance (as the lattice's are) passes.

The traversal is Amanatides and Woo's (1987) voxel walk done in integers:
between voxel centres, the segment crosses the boundary planes of axis a at
t = (2j + 1) / (2 |d_a|), so comparing crossing times is comparing integer
fractions, exactly, and ties (edges, corners) are detected exactly too.

The compiled kernels (`_segment_clear`, `_keepout_hit`) take plain arrays and
floats, for other compiled code (`waypoints.simplify`'s line of sight).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit

#: Slack (m) of the distance rule in favour of acceptance (float rounding only).
GEOMETRY_EPS_M = 1e-9
#: Columns per side of the blocks whose tallest top lets the distance rule pass over them.
BLOCK = 8


# --------------------------------------------------------------------------- voxel rule


@njit(cache=True, inline="always")
def _fold_axis(c, n, bit, t_num, t_den, mask):
    """The least crossing time so far (t_num / t_den, the axes `mask` crossing then), with
    the next of axis `bit` folded in: its plane c of n, crossed at (2c + 1) / (2n)."""
    if c >= n:
        return t_num, t_den, mask
    num = 2 * c + 1
    if mask == 0 or num * t_den < t_num * n:
        return num, n, bit
    if num * t_den == t_num * n:
        return t_num, t_den, mask | bit
    return t_num, t_den, mask


@njit(cache=True, inline="always")
def _next_crossing(c0, c1, c2, n0, n1, n2):
    """The axes (bit i: axis i) whose next boundary plane the walk crosses first, having
    crossed c_i of the n_i planes of axis i: several at an edge or a corner (times
    compared as integer fractions, exactly)."""
    t_num, t_den, mask = _fold_axis(c0, n0, 1, 1, 0, 0)  # 1/0 = never
    t_num, t_den, mask = _fold_axis(c1, n1, 2, t_num, t_den, mask)
    return _fold_axis(c2, n2, 4, t_num, t_den, mask)[2]


@njit(cache=True, inline="always")
def _crossed_before(n, nm, k):
    """(planes of an axis of n crossed before plane k of the major axis of nm is, whether
    one is crossed at that same time)."""
    # plane j is crossed first iff (2j + 1) nm < (2k + 1) n, i.e. 2 j nm < x
    x = (2 * k + 1) * n - nm
    if x < 0:
        return 0, False
    q, r = divmod(x, 2 * nm)
    return min(n, q + (r > 0)), r == 0 and q < n


@njit(cache=True, inline="always")
def _counts_at(a, s0, s1, s2, n0, n1, n2, nm, k):
    """The walk's state at the crossing of plane k of the major axis, of nm planes (time
    (2k + 1) / (2 nm)): the planes crossed before it per axis, the voxel there, and the axes
    crossing then."""
    c0, t0 = _crossed_before(n0, nm, k)
    c1, t1 = _crossed_before(n1, nm, k)
    c2, t2 = _crossed_before(n2, nm, k)
    mask = (1 if t0 else 0) | (2 if t1 else 0) | (4 if t2 else 0)
    return c0, c1, c2, a[0] + s0 * c0, a[1] + s1 * c1, a[2] + s2 * c2, mask


@njit(cache=True, inline="always")
def _box_free(block_lo, block_hi, level, x_a, x_b, y_a, y_b, z_a, z_b):
    """Whether every voxel of the box between voxels (x_a, y_a, z_a) and (x_b, y_b, z_b) is
    free by the bounds of the blocks of `level` (a sufficient test: False says nothing)."""
    span = BLOCK << (3 * level)
    lo_z, hi_z = min(z_a, z_b), max(z_a, z_b)
    for by in range(min(y_a, y_b) // span, max(y_a, y_b) // span + 1):
        for bx in range(min(x_a, x_b) // span, max(x_a, x_b) // span + 1):
            if lo_z < block_lo[level, by, bx] or hi_z > block_hi[level, by, bx]:
                return False
    return True


@njit(cache=True)
def _walk(a, b, min_free, max_free, nz, out, block_lo, block_hi):
    """The voxels touched by the segment from voxel centre a to voxel centre b, in order.

    Each is written to `out` when it has rows (room for (|d|_1 + 1) * 8), and judged
    by the voxel rule when `min_free` has rows. Returns how many were met, or -1 at
    the first one blocked (or off the grid): no array is made, so a long segment
    is judged in one pass, stopping where it first fails.

    When judging without recording, and `block_lo` has rows (`voxel_blocks`), the part
    of the segment from where the walk is to the end of its block of 8 * BLOCK, or else
    of BLOCK, columns along the segment's major horizontal axis is first judged by the
    blocks' bounds on the box it spans; where that passes, the walk jumps to the crossing
    that leaves the block (`_counts_at`: the state it would reach, exactly), so a segment
    high over the roofs costs a few steps per block, not per voxel. The count returned
    then is not the number of voxels.
    """
    record = out.shape[0] > 0
    judge = min_free.shape[0] > 0
    ny, nx = min_free.shape
    n0, n1, n2 = abs(b[0] - a[0]), abs(b[1] - a[1]), abs(b[2] - a[2])
    s0 = 1 if b[0] > a[0] else -1
    s1 = 1 if b[1] > a[1] else -1
    s2 = 1 if b[2] > a[2] else -1
    major = 0 if n0 >= n1 else 1
    nm, am, sm = (n0, a[0], s0) if major == 0 else (n1, a[1], s1)
    skip = (judge and not record and block_lo.shape[0] > 0 and nm >= 2 * BLOCK
            and 0 <= min(a[0], b[0]) and max(a[0], b[0]) < nx and 0 <= min(a[1], b[1])
            and max(a[1], b[1]) < ny and 0 <= min(a[2], b[2]) and max(a[2], b[2]) < nz)
    retry = 0  # planes of the major axis crossed when the blocks are next asked
    v0, v1, v2 = a[0], a[1], a[2]
    c0 = c1 = c2 = 0  # boundary planes crossed so far per axis
    mask = 0  # bit i: axis i is crossed at this crossing time (several: an edge or corner)
    count = 0
    while True:
        if skip and (c0 if major == 0 else c1) >= retry:
            vm = v0 if major == 0 else v1
            for level in (1, 0):
                # the piece from here to the crossing that leaves this block of the major axis
                span = BLOCK << (3 * level)
                last = (vm // span + 1) * span - 1 if sm > 0 else (vm // span) * span
                k = (last - am) * sm
                if k >= nm:  # the segment ends in this block
                    if _box_free(block_lo, block_hi, level, v0, b[0], v1, b[1], v2, b[2]):
                        return count
                    if level == 0:
                        skip = False  # walk the rest
                    continue
                e0, e1, e2, w0, w1, w2, emask = _counts_at(a, s0, s1, s2, n0, n1, n2, nm, k)
                if _box_free(block_lo, block_hi, level, v0, w0, v1, w1, v2, w2):
                    c0, c1, c2, v0, v1, v2, mask = e0, e1, e2, w0, w1, w2, emask
                    break
                if level == 0:
                    retry = k + 1  # walk this block, then ask again
        # At the start v itself (mask 0); after a crossing every voxel sharing the crossed
        # face, edge or corner: v + the steps of a non-empty subset of the crossed axes,
        # subsets in increasing order.
        sub = mask & -mask
        while True:
            x = v0 + (s0 if sub & 1 else 0)
            y = v1 + (s1 if sub & 2 else 0)
            z = v2 + (s2 if sub & 4 else 0)
            if judge and (x < 0 or x >= nx or y < 0 or y >= ny or z < 0 or z >= nz
                          or z < min_free[y, x] or z > max_free[y, x]):
                return -1
            if record:
                out[count, 0] = x
                out[count, 1] = y
                out[count, 2] = z
            count += 1
            sub = (sub - mask) & mask  # the next subset of mask, in increasing order
            if sub == 0:
                break
        if mask & 1:
            v0 += s0
            c0 += 1
        if mask & 2:
            v1 += s1
            c1 += 1
        if mask & 4:
            v2 += s2
            c2 += 1
        if c0 >= n0 and c1 >= n1 and c2 >= n2:
            return count
        mask = _next_crossing(c0, c1, c2, n0, n1, n2)


@njit(cache=True)
def _supercover(a, b):
    """Voxels touched by the segment from voxel centre a to voxel centre b (int64 [K, 3])."""
    d = np.abs(b - a)
    out = np.empty(((d[0] + d[1] + d[2] + 1) * 8, 3), dtype=np.int64)
    no_rule = np.empty((0, 0), dtype=np.int32)
    no_blocks = np.empty((0, 0, 0), dtype=np.int32)
    return out[:_walk(a, b, no_rule, no_rule, 0, out, no_blocks, no_blocks)]


@njit(cache=True)
def _segment_clear(min_free, max_free, nz, block_lo, block_hi, a, b):
    """The voxel rule for the segment between voxel centres a and b (`block_lo`/`block_hi`:
    `voxel_blocks`, or empty to judge every voxel)."""
    return _walk(a, b, min_free, max_free, nz, np.empty((0, 3), dtype=np.int64), block_lo,
                 block_hi) >= 0


@njit(cache=True, nogil=True)
def _lattice_steps(a, b):
    """The voxels the walk from voxel centre a to voxel centre b enters at each crossing
    (int64 [K, 3], a first, b last): each is the last one by a lattice move."""
    n0, n1, n2 = abs(b[0] - a[0]), abs(b[1] - a[1]), abs(b[2] - a[2])
    s0 = 1 if b[0] > a[0] else -1
    s1 = 1 if b[1] > a[1] else -1
    s2 = 1 if b[2] > a[2] else -1
    out = np.empty((n0 + n1 + n2 + 1, 3), dtype=np.int64)
    out[0, 0], out[0, 1], out[0, 2] = a[0], a[1], a[2]
    c0 = c1 = c2 = 0
    count = 1
    while c0 < n0 or c1 < n1 or c2 < n2:
        mask = _next_crossing(c0, c1, c2, n0, n1, n2)
        c0 += mask & 1
        c1 += (mask >> 1) & 1
        c2 += (mask >> 2) & 1
        out[count, 0] = a[0] + s0 * c0
        out[count, 1] = a[1] + s1 * c1
        out[count, 2] = a[2] + s2 * c2
        count += 1
    return out[:count]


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
def _keepout_hit(tops, block_tops, res, margin, clearance, eps, ax, ay, az, bx, by, bz):
    """Whether segment a-b (metres) breaks the distance rule against any column of `tops`.

    Walks the columns along the segment's major horizontal axis: for each slab of
    columns, only the rows its part of the segment can come within `margin` of. A
    part of the segment whose lowest point is at least the clearance above the tallest
    column of a block (`block_tops`: of 8 * BLOCK, else of BLOCK, columns a side) keeps
    it from every column of the block: the slabs of a block whose rows all lie in such
    blocks are passed over at once (the columns they hold would each be passed over
    anyway).
    """
    ny, nx = tops.shape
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
    dz = bz - az
    lo = min(ax, bx) - reach
    hi = max(ax, bx) + reach
    i0 = max(int(math.floor(lo / res)), 0)
    i1 = min(int(math.floor(hi / res)), n_major - 1)
    first = i0
    while first <= i1:
        # the slabs first..last of one block, and the rows their parts of the segment reach
        # (each slab's part lies within theirs: the same sums, monotone in the bounds)
        for level in (1, 0):
            span = BLOCK << (3 * level)
            last = min((first // span + 1) * span - 1, i1)
            j0, j1, z_low = _reached_rows(ax, ay, az, dx, dy, dz, first * res - reach,
                                          (last + 1) * res + reach, res, reach, n_minor)
            clear = True
            for bj in range(j0 // span, j1 // span + 1):  # none when j0 > j1
                top = (block_tops[level, first // span, bj] if swap
                       else block_tops[level, bj, first // span])
                if not z_low >= (top + clearance) - eps:
                    clear = False
                    break
            if clear:
                break
        for i in range(first, last + 1):
            if clear:
                break
            j0, j1, z_low = _reached_rows(ax, ay, az, dx, dy, dz, i * res - reach,
                                          (i + 1) * res + reach, res, reach, n_minor)
            for j in range(j0, j1 + 1):
                if swap:
                    top = tops[i, j]
                else:
                    top = tops[j, i]
                floor_z = top + clearance
                if z_low >= floor_z - eps:
                    continue
                if swap:  # back to (x, y) for the column test
                    if _column_hit(ay, ax, az, by, bx, bz, j * res, (j + 1) * res, i * res,
                                   (i + 1) * res, floor_z, margin, eps):
                        return True
                elif _column_hit(ax, ay, az, bx, by, bz, i * res, (i + 1) * res, j * res,
                                 (j + 1) * res, floor_z, margin, eps):
                    return True
        first = last + 1
    return False


@njit(cache=True, inline="always")
def _reached_rows(ax, ay, az, dx, dy, dz, s0, s1, res, reach, n_minor):
    """(j0, j1, z_low): the rows within `reach` of the part of the segment (a + t d, t in
    [0, 1]) whose major coordinate lies in [s0, s1], and that part's lowest height;
    j0 > j1 when there is no such part."""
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
            return 1, 0, az
    ya = ay + ta * dy
    yb = ay + tb * dy
    j0 = max(int(math.floor((min(ya, yb) - reach) / res)), 0)
    j1 = min(int(math.floor((max(ya, yb) + reach) / res)), n_minor - 1)
    return j0, j1, min(az + ta * dz, az + tb * dz)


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


def lattice_steps(a_cell: Sequence[int], b_cell: Sequence[int]) -> np.ndarray:
    """The lattice path along the segment between two voxel centres.

    The voxels the walk enters as it crosses each boundary plane (all the axes crossed
    at once at an edge or a corner): consecutive ones differ by one lattice move, and
    the box that move spans is among the voxels the segment touches (`supercover`). So
    when the segment passes the voxel rule, every move of this path is legal
    (`planning.astar`'s rule).

    Returns
    -------
    cells : int64 [K, 3], `a_cell` first and `b_cell` last, K - 1 = the number of crossings

    Example
    -------
    >>> lattice_steps((0, 0, 0), (2, 1, 0)).tolist()
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 1, 0]]
    >>> lattice_steps((0, 0, 0), (2, 2, 0)).tolist()   # through the corners: diagonal moves
    [[0, 0, 0], [1, 1, 0], [2, 2, 0]]
    """
    return _lattice_steps(np.asarray(a_cell, dtype=np.int64), np.asarray(b_cell, dtype=np.int64))


def lattice_walk(waypoint_cells: np.ndarray) -> np.ndarray:
    """The lattice path through waypoints [M, 3] (voxels) along their legs: `lattice_steps`
    of each leg, joined (legal where every leg passes the voxel rule).

    Example
    -------
    >>> lattice_walk(np.array([(0, 0, 0), (2, 1, 0), (2, 3, 0)])).tolist()
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 1, 0], [2, 2, 0], [2, 3, 0]]
    """
    points = np.asarray(waypoint_cells, dtype=np.int64).reshape(-1, 3)
    if len(points) < 2:
        return points.copy()
    legs = [lattice_steps(a, b) for a, b in zip(points[:-1], points[1:])]
    return np.concatenate([legs[0]] + [leg[1:] for leg in legs[1:]])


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
        occ.min_free_iz, occ.max_free_iz, occ.nz, *voxel_blocks(occ),
        np.asarray(a_cell, dtype=np.int64), np.asarray(b_cell, dtype=np.int64),
    ))


_VOXEL_BLOCKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def voxel_blocks(occ) -> tuple[np.ndarray, np.ndarray]:
    """(block_lo, block_hi), int32 [2, ceil(ny / BLOCK), ceil(nx / BLOCK)]: at level 0 per
    block of BLOCK x BLOCK columns, at level 1 (the corner [:ceil(ny / 8 BLOCK),
    :ceil(nx / 8 BLOCK)]) per block of 8 x 8 of those, the highest `min_free_iz` and
    the lowest `max_free_iz`: a voxel layer between the two is free in every column of
    the block (`_walk` passes such parts of a segment at once). Made once per occupancy.
    """
    known = _VOXEL_BLOCKS.get(occ)
    if known is None:
        known = _VOXEL_BLOCKS[occ] = (
            _block_bounds(occ.min_free_iz, np.iinfo(np.int32).min, np.max),
            _block_bounds(occ.max_free_iz, np.iinfo(np.int32).max, np.min))
    return known


def _block_bounds(values: np.ndarray, pad: int, reduce) -> np.ndarray:
    """`reduce` over blocks of BLOCK and of 8 * BLOCK columns, the two levels of
    `voxel_blocks` (`pad` beyond the grid)."""
    levels = []
    for span in (BLOCK, 8 * BLOCK):
        ny, nx = values.shape
        padded = np.full((-(-ny // span) * span, -(-nx // span) * span), pad,
                         dtype=values.dtype)
        padded[:ny, :nx] = values
        levels.append(reduce(padded.reshape(padded.shape[0] // span, span, -1, span),
                             axis=(1, 3)))
    out = np.full((2,) + levels[0].shape, pad, dtype=values.dtype)
    out[0] = levels[0]
    out[1, :levels[1].shape[0], :levels[1].shape[1]] = levels[1]
    return out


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
    block_tops : float64 [2, ceil(ny / BLOCK), ceil(nx / BLOCK)]
        The tallest top of each block of BLOCK x BLOCK columns (level 0) and of 8 x 8
        of those (level 1, the corner [:ceil(ny / 8 BLOCK), :ceil(nx / 8 BLOCK)]), made
        from `tops` (`_block_bounds`).
    """

    tops: np.ndarray
    resolution: float
    margin_m: float
    clearance_m: float
    block_tops: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        tops = np.asarray(self.tops, dtype=np.float64)
        object.__setattr__(self, "block_tops", _block_bounds(tops, -np.inf, np.max))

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
        return not _keepout_hit(self.tops, self.block_tops, float(self.resolution),
                                float(self.margin_m),
                                float(self.clearance_m), GEOMETRY_EPS_M,
                                a[0], a[1], a[2], b[0], b[1], b[2])

    def path_is_clear(self, points_m: np.ndarray) -> bool:
        """Whether every leg of a polyline [N, 3] passes `segment_is_clear`."""
        points = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
        return all(self.segment_is_clear(a, b) for a, b in zip(points[:-1], points[1:], strict=False))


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
