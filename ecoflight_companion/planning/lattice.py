"""The 26-connected voxel lattice: one fixed order of moves shared by all modules.

A lattice node (ix, iy, iz) is the centre of voxel (ix, iy, iz); a move adds
one of `MOVES` to it. The energy model's edge-cost tables and the planner
index moves by their row in `MOVES`, so this order is the contract between
them.
"""

import itertools

import numpy as np

#: int8 [26, 3]: (dx, dy, dz) in cells, every combination of -1, 0, 1 but (0, 0, 0).
MOVES: np.ndarray = np.array(
    [m for m in itertools.product((-1, 0, 1), repeat=3) if m != (0, 0, 0)],
    dtype=np.int8,
)


def move_vectors_m(resolution_m: float, vertical_resolution_m: float) -> np.ndarray:
    """Displacement of each move in metres (east, north, up), float64 [26, 3]."""
    return MOVES.astype(np.float64) * np.array(
        [resolution_m, resolution_m, vertical_resolution_m]
    )
