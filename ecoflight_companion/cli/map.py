"""ecoflight-map: look at, generate and import obstacle maps.

Subcommands register themselves with `@subcommand(name, help)` on a function
that adds its options to a parser and returns the handler `(args) -> exit
code`. A module holding more subcommands (e.g. the GeoJSON/GeoTIFF imports)
is listed in `EXTENSION_MODULES`; `build_parser` imports it, which runs its
registrations, so this file needs no other change.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence

import numpy as np

from ecoflight_companion import maps
from ecoflight_companion.checks import check_range
from ecoflight_companion.cli.common import ArgumentParser, InputError, parse_floats, run

Handler = Callable[[argparse.Namespace], int]
Configure = Callable[[argparse.ArgumentParser], Handler]

#: Modules whose import registers further subcommands.
EXTENSION_MODULES: tuple[str, ...] = ("ecoflight_companion.cli.map_import",)

_SUBCOMMANDS: dict[str, tuple[str, Configure]] = {}


def subcommand(name: str, help: str) -> Callable[[Configure], Configure]:
    """Register `configure(parser) -> handler` as subcommand `name` of ecoflight-map."""

    def register(configure: Configure) -> Configure:
        _SUBCOMMANDS[name] = (help, configure)
        return configure

    return register


def build_parser() -> ArgumentParser:
    """The ecoflight-map parser with every registered subcommand."""
    for module in EXTENSION_MODULES:
        importlib.import_module(module)
    parser = ArgumentParser(
        prog="ecoflight-map", description="Inspect, generate and import obstacle maps (.npz)."
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (text, configure) in _SUBCOMMANDS.items():
        sub = commands.add_parser(name, help=text, description=text)
        sub.set_defaults(handler=configure(sub))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ecoflight-map; returns the exit code."""
    return run(_main, argv)


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    return args.handler(args)


# --------------------------------------------------------------------------- info


@subcommand("info", "print a map's size, resolution, origin, heights, density and ceiling")
def _configure_info(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("file", help="the .npz map")
    return lambda args: _print_info(maps.load(args.file), args.file)


def _print_info(m: maps.ObstacleMap, name: str) -> int:
    width_m, depth_m, height_m = m.extent_m
    standing = m.heights.astype(np.float64) - m.ground
    built = standing[standing > 0]
    lines = [
        ("map", name),
        ("size", f"{m.nx} x {m.ny} cells, {width_m:g} x {depth_m:g} m; {m.nz} layers up to "
                 f"{height_m:g} m ({m.nx * m.ny * m.nz / 1e6:.3g} M voxels)"),
        ("resolution", f"{m.resolution:g} m per cell, {m.vertical_resolution:g} m per layer"),
        ("origin", _origin_text(m.origin)),
        ("ground", _stats(m.ground) + " above datum"),
        ("buildings", f"{built.size / standing.size:.1%} of cells; heights above ground "
                      + (_stats(built) if built.size else "none")),
        ("density", f"{maps.density(m):.1%} of the volume between ground and ceiling"),
        ("ceiling", f"{m.ceiling_agl:g} m above ground"),
    ]
    for key, value in lines:
        print(f"{key:<11} {value}")
    return 0


def _origin_text(origin: tuple[float, float, float] | None) -> str:
    if origin is None:
        return "none (the map can be planned on but not uploaded)"
    lat, lon, alt = origin
    north, east = "N" if lat >= 0 else "S", "E" if lon >= 0 else "W"
    return f"{abs(lat):.6f} {north}, {abs(lon):.6f} {east}, {alt:g} m AMSL"


def _stats(values: np.ndarray) -> str:
    p50, p95 = np.percentile(values, [50, 95])
    return (f"min {values.min():.1f}, mean {values.mean():.1f}, median {p50:.1f}, "
            f"p95 {p95:.1f}, max {values.max():.1f} m")


# --------------------------------------------------------------------------- generate


@subcommand("generate", "write a paper-style random city (blocks until a target density)")
def _configure_generate(parser: argparse.ArgumentParser) -> Handler:
    parser.add_argument("--density", type=float, required=True,
                        help="share of the volume, 0 to 0.95")
    parser.add_argument("--size", required=True,
                        help="NXxNYxNZ in cells and layers, e.g. 200x200x40")
    parser.add_argument("--resolution", type=float, default=1.0, help="metres per cell (default 1)")
    parser.add_argument("--vertical-resolution", type=float,
                        help="metres per layer (default: --resolution)")
    parser.add_argument("--seed", type=int, default=0,
                        help="random seed, 0 to 2**63 - 1 (default 0)")
    parser.add_argument("--origin", help="lat,lon,alt_amsl of the SW corner (optional)")
    parser.add_argument("-o", "--output", required=True, help="the .npz file to write")
    return _generate


def _generate(args: argparse.Namespace) -> int:
    nx, ny, nz = _parse_size(args.size)
    # Checked as the map will check them, before random_city computes with them.
    maps.check_scalar(args.resolution, "resolution", "random_city")
    if args.vertical_resolution is not None:
        maps.check_scalar(args.vertical_resolution, "vertical_resolution", "random_city")
    if not 0 <= args.seed < 2**63:
        raise InputError(f"--seed takes a whole number from 0 to 2**63 - 1, got {args.seed}.")
    origin = tuple(parse_floats(args.origin, "--origin", 3)) if args.origin else None
    city = maps.random_city(
        nx, ny, nz, args.density,
        resolution=args.resolution,
        vertical_resolution=args.vertical_resolution,
        seed=args.seed,
        origin=origin,
    )
    maps.save(city, args.output)
    print(f"wrote {args.output}: {nx} x {ny} x {nz}, "
          f"density {maps.density(city):.1%}, seed {args.seed}")
    return 0


def check_grid_options(resolution: float, vertical_resolution: float | None,
                       ceiling_agl: float | None = None) -> None:
    """--resolution, --vertical-resolution and --ceiling-agl within what a map may hold
    (maps.SCALAR_RANGES), checked before anything is computed (InputError)."""
    for option, key, value in (("--resolution", "resolution", resolution),
                               ("--vertical-resolution", "vertical_resolution",
                                vertical_resolution),
                               ("--ceiling-agl", "ceiling_agl", ceiling_agl)):
        if value is not None:
            low, high, unit = maps.SCALAR_RANGES[key]
            check_range(value, option, unit, low, high)


def _parse_size(text: str) -> tuple[int, int, int]:
    parts = text.lower().split("x")
    # ASCII digits only ("²".isdigit() is true), and short: the voxel limit refuses the rest.
    if len(parts) != 3 or not all(p.strip().isascii() and p.strip().isdigit()
                                  and len(p.strip()) <= 12 and int(p) > 0 for p in parts):
        raise InputError(
            f"--size takes NXxNYxNZ, three whole numbers > 0 such as 200x200x40, got {text!r}."
        )
    return tuple(int(p) for p in parts)  # type: ignore[return-value]


if __name__ == "__main__":
    # Through the package module, so extension registrations land in the same registry.
    from ecoflight_companion.cli.map import main as package_main

    sys.exit(package_main())
