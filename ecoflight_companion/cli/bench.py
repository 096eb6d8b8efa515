"""ecoflight-bench: the paper's experiment from the command line (see `bench.runner`).

Example::

    ecoflight-bench --densities 0.3,0.5,0.75 --speeds 0.3,3,auto --trials 100 \\
        --size 100x100x30 --model paper --workers 2 --out docs/results
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from pathlib import Path

from ecoflight_companion.bench.trial import RunConfig
from ecoflight_companion.cli.common import ArgumentParser, require_extra, run
from ecoflight_companion.energy import MODELS, energy_model
from ecoflight_companion.errors import InputError
from ecoflight_companion.planning import ALGORITHMS, check_speed


def _parse_list(text: str, option: str, parse) -> list:
    items = [t.strip() for t in text.split(",") if t.strip()]
    try:
        values = [parse(t) for t in items]
    except ValueError:
        values = []
    if not values:
        raise InputError(f"{option} takes a comma-separated list, got {text!r}.")
    return values


def _density(text: str) -> float:
    value = float(text)
    if not 0.0 <= value < 1.0:
        raise ValueError(text)
    return value


def _speed(text: str) -> str:
    """Canonical text of a speed: "auto" or a positive number formatted with %g."""
    if text.lower() == "auto":
        return "auto"
    value = float(text)
    if not value > 0.0:
        raise ValueError(text)
    return f"{value:g}"


def parse_size(text: str) -> tuple[int, int, int]:
    """Parse ``NXxNYxNZ`` (cells), e.g. ``100x100x30``, or raise InputError."""
    try:
        size = tuple(int(t) for t in text.lower().split("x"))
    except ValueError:
        size = ()
    if len(size) != 3 or min(size) < 2:
        raise InputError(f"--size takes NXxNYxNZ with each at least 2 cells, got {text!r}.")
    return size  # type: ignore[return-value]


def _parser() -> ArgumentParser:
    parser = ArgumentParser(
        prog="ecoflight-bench",
        description="Reproduce the paper's experiment: EcoFlight against its baselines on "
                    "random cities, in parallel, resumable, with summary.md and figures.",
    )
    parser.add_argument("--densities", default="0.3,0.5,0.75",
                        help="obstacle densities, comma-separated (default 0.3,0.5,0.75)")
    parser.add_argument("--speeds", default="0.3,3,auto",
                        help="cruise speeds in m/s or 'auto' (the energy-best speed), "
                             "comma-separated (default 0.3,3,auto)")
    parser.add_argument("--trials", type=int, default=100, help="trials per configuration")
    parser.add_argument("--size", default="100x100x30", help="city size NXxNYxNZ in cells")
    parser.add_argument("--resolution", type=float, default=1.0, help="metres per cell")
    parser.add_argument("--model", choices=(*MODELS, "both"), default="paper",
                        help="energy model that plans and judges (default paper)")
    parser.add_argument("--algorithms", default=",".join(ALGORITHMS),
                        help=f"comma-separated subset of {','.join(ALGORITHMS)}")
    parser.add_argument("--clearance", type=float, default=RunConfig.clearance_m,
                        help="metres above obstacles a path keeps (default 1, the paper's unit)")
    parser.add_argument("--margin", type=float, default=RunConfig.margin_m,
                        help="horizontal safety margin around obstacles in metres (default 0)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the whole run")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="local worker processes (default: one per CPU; 1 = in process)")
    parser.add_argument("--scheduler", help="Dask scheduler address, e.g. tcp://HOST:8786 "
                                            "(needs the 'cluster' extra)")
    parser.add_argument("--out", type=Path, default=Path("bench-out"), help="output directory")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out, skipping its finished trials")
    parser.add_argument("--max-trials", type=int,
                        help="stop after this many new trials (run a long experiment in parts)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def _main(argv: Sequence[str] | None) -> int:
    args = _parser().parse_args(argv)
    require_extra("bench", "matplotlib", "tqdm")
    from ecoflight_companion.bench import report  # the figures need matplotlib
    from ecoflight_companion.bench.runner import TRIALS_FILE, record_key, run_bench, trial_specs

    algorithms = tuple(_parse_list(args.algorithms, "--algorithms", str))
    unknown = sorted(set(algorithms) - set(ALGORITHMS))
    if unknown:
        raise InputError(f"--algorithms {','.join(unknown)} unknown; expected some of "
                         f"{','.join(ALGORITHMS)}.")
    if "ecoflight" not in algorithms:
        raise InputError("--algorithms must include ecoflight, the method being compared.")
    if args.trials < 1 or args.workers < 1 or (args.max_trials is not None and args.max_trials < 0):
        raise InputError("--trials and --workers must be at least 1 and --max-trials at least 0.")
    if not args.resolution > 0 or args.clearance < 0 or args.margin < 0:
        raise InputError("--resolution must be positive, --clearance and --margin not negative.")
    run_config = RunConfig(
        seed=args.seed, size=parse_size(args.size), resolution_m=args.resolution,
        clearance_m=args.clearance, margin_m=args.margin, algorithms=algorithms,
    )
    models = tuple(MODELS) if args.model == "both" else (args.model,)
    densities = _parse_list(args.densities, "--densities (each in [0, 1))", _density)
    speeds = _parse_list(args.speeds, "--speeds (positive m/s or auto)", _speed)
    for model in models:  # refuse a speed outside the profile now, not in every trial
        for speed in speeds:
            check_speed(speed if speed == "auto" else float(speed), energy_model(model))
    specs = trial_specs(run_config, models, densities, speeds, args.trials)
    records = run_bench(run_config, specs, args.out, resume=args.resume, workers=args.workers,
                        scheduler=args.scheduler, max_trials=args.max_trials,
                        progress=not args.quiet)
    written = report.write_report(args.out, records, run_config)
    left = len({s.key for s in specs} - {record_key(r) for r in records})
    print(f"{len(records)} trials in {args.out / TRIALS_FILE}"
          + (f" ({left} of this experiment still to run: --resume)" if left else ""))
    failed = sum(e["status"] == "error" for r in records for e in r["results"].values())
    if failed:
        print(f"warning: {failed} plans failed with an error; their messages are in the "
              "trials file and their counts in summary.md", file=sys.stderr)
    for path in written:
        print(f"wrote {path}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ecoflight-bench``."""
    return run(_main, argv)


if __name__ == "__main__":
    sys.exit(main())
