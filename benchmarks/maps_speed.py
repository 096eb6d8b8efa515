"""Time the map layer: random cities at the paper's densities, occupancy of a 1 km city.

Usage: python benchmarks/maps_speed.py   (prints figures; no assertions)
"""

import time

from ecoflight_companion import maps


def best_of(repeats: int, call) -> float:
    """Fastest wall time of `repeats` calls, in seconds."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    for target in (0.30, 0.50, 0.75):
        seconds = best_of(3, lambda target=target: maps.random_city(400, 400, 60, target, seed=1))
        got = maps.density(maps.random_city(400, 400, 60, target, seed=1))
        print(f"random_city 400x400x60 at {target:.0%}: {seconds * 1e3:6.1f} ms, density {got:.2%}")
    city = maps.random_city(1000, 1000, 120, 0.5, seed=1)
    for margin_m in (0.0, 1.0, 3.0):
        seconds = best_of(3, lambda margin_m=margin_m: maps.occupancy(city, clearance_m=2.0,
                                                                   margin_m=margin_m))
        occ = maps.occupancy(city, clearance_m=2.0, margin_m=margin_m)
        megabytes = (occ.min_free_iz.nbytes + occ.max_free_iz.nbytes) / 1e6
        print(f"occupancy 1000x1000, 120 m ceiling, margin {margin_m:g} m: "
              f"{seconds * 1e3:6.1f} ms, {megabytes:.0f} MB")


if __name__ == "__main__":
    main()
