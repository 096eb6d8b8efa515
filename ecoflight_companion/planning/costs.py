"""Edge costs of the lattice: the energy of each of the 26 moves, from an energy model."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np

from ecoflight_companion.energy import EnergyModel, Wind, as_wind
from ecoflight_companion.errors import InputError
from ecoflight_companion.planning.lattice import move_vectors_m


def edge_cost_table(
    model: EnergyModel,
    resolution_m: float,
    vertical_resolution_m: float,
    speed_mps: float,
    wind: Wind | Sequence[float] | None = None,
    nz: int | None = None,
) -> np.ndarray:
    """Energy (J) of each of the 26 lattice moves, in `lattice.MOVES` order.

    Parameters
    ----------
    model : the energy model
    resolution_m, vertical_resolution_m : cell size, metres
    speed_mps : cruise speed, m/s
    wind : `Wind` or (east, north) m/s
    nz : number of layers; required when the wind varies with height

    Returns
    -------
    float64 [26] when the wind is the same at every height; otherwise
    float64 [nz, 26] where entry [iz, k] is the segment energy of move
    MOVES[k] starting at the centre of layer iz (z = (iz + 0.5) * vres),
    the wind taken at the move's mid height. Every entry is > 0.

    Raises
    ------
    InputError
        Bad resolutions or speed, or a height-varying wind without nz.

    Example
    -------
    >>> from ecoflight_companion.energy import energy_model
    >>> table = edge_cost_table(energy_model("rotorcraft"), 1.0, 1.0, 8.0)
    >>> table.shape, bool((table > 0).all())
    ((26,), True)
    """
    for key, value in (("resolution_m", resolution_m),
                       ("vertical_resolution_m", vertical_resolution_m)):
        if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
            raise InputError(f"Edge-cost table {key} = {value!r}, expected a number > 0.")
    moves = move_vectors_m(resolution_m, vertical_resolution_m)
    wind = as_wind(wind)
    if not wind.varies_with_height:
        return model.segments_energy_j(moves, np.tile(wind.at(0.0), (26, 1)), speed_mps)
    if not isinstance(nz, int | np.integer) or nz < 1:
        raise InputError(
            f"Edge-cost table nz = {nz!r}: a wind that varies with height needs the "
            "number of layers, an integer >= 1."
        )
    z_start = (np.arange(nz) + 0.5) * vertical_resolution_m
    z_mid = z_start[:, None] + 0.5 * moves[None, :, 2]
    delta = np.broadcast_to(moves, (nz, 26, 3)).reshape(-1, 3)
    energy = model.segments_energy_j(delta, wind.at(z_mid).reshape(-1, 2), speed_mps)
    return energy.reshape(nz, 26)
