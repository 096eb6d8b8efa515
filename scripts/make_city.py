"""Make missions/city.npz, the sample city the demo flies over (reproducible by seed).

A 600 m x 600 m downtown at 1 m: a street grid (20 m avenues around blocks of
about 80-110 m, some cut by 6 m alleys), each block split into lots holding
buildings of 5-45 m, with about one lot in twenty a tower of 50-80 m, a few
empty lots (plazas, parking) and one park block. Ground is flat (zeros), the
ceiling 120 m above it. The datum, the SW corner, is placed in the Chicago
Loop (41.8765 N, 87.6340 W, 181 m AMSL), so missions land on a real map; the
buildings are synthetic, not Chicago's.

The same recipe makes larger cities for benchmarks/plan_speed.py: `--size-m
2000 --tower-max-m 150` is a 2 km x 2 km downtown whose towers (50-150 m)
often rise through the ceiling, so the planner must fly around them. The
defaults reproduce missions/city.npz byte for byte.

Usage: python scripts/make_city.py [--seed N] [--size-m M] [--tower-max-m H] [-o FILE]
"""

import argparse
from pathlib import Path

import numpy as np

from ecoflight_companion import maps

SIZE_M = 600
STREET_M = 20
ALLEY_M = 6
TOWER_MAX_M = 80.0
ORIGIN = (41.8765, -87.6340, 181.0)  # Chicago Loop, near W Van Buren St and S Wells St


def street_cuts(rng: np.random.Generator, size: int) -> list[tuple[int, int]]:
    """(start, stop) of the blocks along one axis, streets between them."""
    blocks, start = [], STREET_M // 2
    while start < size:
        stop = min(size, start + int(rng.integers(80, 111)))
        blocks.append((start, stop))
        start = stop + STREET_M
    return blocks


def split(
    rng: np.random.Generator, start: int, stop: int, low: int, high: int
) -> list[tuple[int, int]]:
    """Cut [start, stop) into lots of low..high metres (no sliver left at the end)."""
    edges = [start]
    while stop - edges[-1] > high:
        left = stop - edges[-1]
        edges.append(edges[-1] + int(rng.integers(low, min(high, left - low) + 1)))
    edges.append(stop)
    return list(zip(edges[:-1], edges[1:]))


def building_height_m(rng: np.random.Generator, tower_max_m: float = TOWER_MAX_M) -> float:
    """A lot's height: mostly low- and mid-rise, sometimes a tower (50 m to `tower_max_m`),
    sometimes nothing."""
    draw = rng.random()
    if draw < 0.06:
        return 0.0  # plaza or parking
    if draw < 0.11:
        return float(rng.uniform(50.0, tower_max_m))
    return float(np.clip(rng.lognormal(np.log(16.0), 0.5), 5.0, 45.0))


def make_city(seed: int, size_m: int = SIZE_M,
              tower_max_m: float = TOWER_MAX_M) -> maps.ObstacleMap:
    """The city for `seed`: `size_m` metres square at 1 m, towers up to `tower_max_m`.

    Example
    -------
    >>> big = make_city(2026, size_m=2000, tower_max_m=150.0)   # doctest: +SKIP
    >>> big.nx, big.ny, float(big.heights.max()) <= 150.0         # doctest: +SKIP
    (2000, 2000, True)
    """
    rng = np.random.default_rng(seed)
    heights = np.zeros((size_m, size_m), dtype=np.float32)
    x_blocks, y_blocks = street_cuts(rng, size_m), street_cuts(rng, size_m)
    park = (int(rng.integers(len(x_blocks))), int(rng.integers(len(y_blocks))))
    for bx, (x0, x1) in enumerate(x_blocks):
        for by, (y0, y1) in enumerate(y_blocks):
            if (bx, by) == park:
                continue
            # An east-west alley through half the blocks, as in the real Loop.
            halves = [(y0, y1)]
            if rng.random() < 0.5 and y1 - y0 > 60:
                mid = (y0 + y1) // 2
                halves = [(y0, mid - ALLEY_M // 2), (mid + ALLEY_M // 2, y1)]
            for ya, yb in halves:
                for lx0, lx1 in split(rng, x0, x1, 15, 40):
                    for ly0, ly1 in split(rng, ya, yb, 15, 40):
                        # Half a metre, as surveys round, and it compresses well.
                        height = building_height_m(rng, tower_max_m)
                        heights[ly0:ly1, lx0:lx1] = round(height * 2) / 2
    return maps.ObstacleMap(heights, 1.0, ceiling_agl=120.0, origin=ORIGIN, source="make_city")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--size-m", type=int, default=SIZE_M,
                        help=f"side of the square city in metres (default {SIZE_M})")
    parser.add_argument("--tower-max-m", type=float, default=TOWER_MAX_M,
                        help=f"height of the tallest towers, m (default {TOWER_MAX_M:g})")
    default = Path(__file__).parents[1] / "missions" / "city.npz"
    parser.add_argument("-o", "--output", default=str(default))
    args = parser.parse_args()
    if args.size_m < 1 or not 50.0 <= args.tower_max_m <= 1000.0:
        parser.error("--size-m must be >= 1 and --tower-max-m from 50 to 1000 m")
    city = make_city(args.seed, args.size_m, args.tower_max_m)
    maps.save(city, args.output)
    print(f"wrote {args.output}: {Path(args.output).stat().st_size / 1e3:.0f} kB, "
          f"density {maps.density(city):.1%}")


if __name__ == "__main__":
    main()
