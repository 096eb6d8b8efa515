"""ecoflight-profile: fit a drone profile from a telemetry log, and show what a profile means.

    ecoflight-profile fit LOG.tlog -o profile.toml [--like BASE] [--name NAME] [--overwrite]
    ecoflight-profile show PROFILE

`fit` reads the log (profile_fit.read_tlog), fits the rotorcraft power model
on the steady samples, prints the residuals (RMS W, overall and per regime)
and writes a profile TOML that `--profile` loads, with a header saying how
it was made. BASE (a file or a shipped name; default iris) gives what a log
cannot: mass, rotors, battery, limits. `show` prints hover power, the
best-range and best-endurance speeds and the energy per metre at each.

Exit codes: 0 done, 2 bad input (a file that is not a log, a profile that
does not load, an output that exists without --overwrite).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from ecoflight_companion.cli.common import ArgumentParser, InputError, run
from ecoflight_companion.energy import load_profile
from ecoflight_companion.energy.profile_fit import (
    FITTED,
    ProfileFit,
    fit_profile,
    profile_figures,
    profile_toml,
    read_tlog,
)


def build_parser() -> ArgumentParser:
    parser = ArgumentParser(prog="ecoflight-profile", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=ArgumentParser)
    fit = commands.add_parser("fit", help="fit a profile's power model to a MAVLink .tlog")
    fit.add_argument("log", help="the telemetry log (.tlog)")
    fit.add_argument("-o", "--out", required=True, help="the profile TOML to write")
    fit.add_argument("--like", default="iris",
                     help="base profile (file or shipped name) for mass, rotors, battery, "
                          "limits (default iris)")
    fit.add_argument("--name", help="the fitted profile's name (default: the base's)")
    fit.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    show = commands.add_parser("show", help="print a profile's hover power and best speeds")
    show.add_argument("profile", help="a profile TOML or a shipped name")
    return parser


def format_fit(fit: ProfileFit) -> str:
    """The residuals and the fitted figures, as printed and as the profile's header."""
    lines = [f"fit: {fit.samples} steady samples, RMS {fit.rms_w:.1f} W; by regime:"]
    lines += [f"  {r.regime:<8}{r.samples:>5} samples  mean {r.mean_w:6.1f} W  "
              f"RMS {r.rms_w:5.1f} W" for r in fit.regimes]
    lines += [f"  {name} = {getattr(fit.profile, name):.4g}" for name in FITTED]
    lines.append(f"  max_speed_mps = {fit.profile.max_speed_mps:g} (fastest steady level "
                 f"speed in the log: {fit.fastest_mps:.2f} m/s)")
    return "\n".join(lines)


def format_figures(profile_path: str) -> str:
    profile = load_profile(profile_path)
    f = profile_figures(profile)
    return "\n".join([
        f"profile        {profile.name} ({profile.mass_kg:g} kg, {profile.rotor_count} rotors)",
        f"hover          {f.hover_w:.1f} W",
        f"best range     {f.best_range_mps:.2f} m/s: {f.best_range_j_per_m:.1f} J/m",
        f"best endurance {f.best_endurance_mps:.2f} m/s: {f.best_endurance_w:.1f} W, "
        f"{f.best_endurance_j_per_m:.1f} J/m",
        f"speeds         {profile.min_speed_mps:g} to {profile.max_speed_mps:g} m/s",
    ])


def _fit(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise InputError(f"-o {out} exists already; give another name or --overwrite.")
    if out.suffix != ".toml":
        raise InputError(f"-o {out}: expected a profile file name ending in .toml.")
    base = load_profile(args.like)
    fit = fit_profile(read_tlog(args.log), base, name=args.name)
    text = format_fit(fit)
    command = "ecoflight-profile fit " + " ".join(
        shlex.quote(a) for a in (args.log, "--like", args.like, "-o", args.out)
        + (("--name", args.name) if args.name else ()))
    header = "\n".join([
        f"Drone profile {fit.profile.name!r}, fitted from a telemetry log:",
        f"  {command}",
        f"Base profile (mass, rotors, battery, limits, k): {args.like}.",
        "The fit (ecoflight_companion/energy/profile_fit.py, least squares on steady samples):",
        *text.splitlines(),
        "Air speed = ground speed (calm air assumed).", ""])
    try:
        out.write_text(profile_toml(fit.profile, header))
    except OSError as error:
        raise InputError(f"-o {out} cannot be written ({error.strerror}).") from None
    load_profile(out)  # what was written loads back
    print(text)
    print(f"wrote {out}")
    return 0


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "fit":
        return _fit(args)
    print(format_figures(args.profile))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ecoflight-profile; returns the exit code."""
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
