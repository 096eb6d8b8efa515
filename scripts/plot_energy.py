"""Plot energy per metre of level flight against ground speed for the default profile.

Both energy models, in calm air and in a 5 m/s head wind, with each curve's
max-range speed marked; writes docs/energy_per_metre.png and prints the
figures quoted in the README.

    .venv/bin/python scripts/plot_energy.py [--out docs/energy_per_metre.png]
"""

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display on a companion computer or in CI
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import LogLocator, ScalarFormatter  # noqa: E402
import numpy as np  # noqa: E402

from ecoflight_companion.cli.common import ArgumentParser, run  # noqa: E402
from ecoflight_companion.energy import (  # noqa: E402
    MODELS,
    best_cruise_speed_mps,
    default_profile,
    energy_model,
    max_endurance_speed_mps,
)

HEAD_WIND_MPS = 5.0
#: flying north (heading 0) into air that moves south
WINDS = {"calm": (0.0, 0.0), f"{HEAD_WIND_MPS:g} m/s head wind": (0.0, -HEAD_WIND_MPS)}
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "docs" / "energy_per_metre.png"


def main(argv: Sequence[str] | None = None) -> int:
    parser = ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="PNG to write")
    args = parser.parse_args(argv)

    profile = default_profile()
    speeds = np.linspace(1.0, profile.max_speed_mps, 300)
    figure, axes = plt.subplots(1, len(MODELS), figsize=(10, 4.2), constrained_layout=True)
    for axis, name in zip(axes, MODELS):
        model = energy_model(name, profile)
        for (label, wind), style in zip(WINDS.items(), ("-", "--")):
            per_m = model.level_energy_per_m(speeds, wind, 0.0)
            best = best_cruise_speed_mps(model, wind, 0.0)
            best_per_m = float(model.level_energy_per_m(best, wind, 0.0)[0])
            line, = axis.plot(speeds, per_m, style, label=label)
            axis.plot(best, best_per_m, "o", color=line.get_color())
            axis.annotate(f"{best:.1f} m/s", (best, best_per_m), textcoords="offset points",
                          xytext=(0, 8), ha="center", color=line.get_color())
            print(f"{name:10s} {label:16s} max-range ground speed {best:5.2f} m/s, "
                  f"{best_per_m:6.2f} J/m, {best_per_m * 1000 / 3600:5.2f} Wh/km")
        unit = "J/m" if name == "rotorcraft" else '"J"/m (hover term is N*s)'
        axis.set(title=f"{name} model, {profile.name} ({profile.mass_kg:g} kg)",
                 xlabel="ground speed (m/s)", ylabel=f"energy per metre, {unit}", yscale="log")
        axis.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.yaxis.set_major_formatter(ScalarFormatter())
        axis.yaxis.set_minor_formatter(plt.NullFormatter())
        axis.grid(True, which="both", alpha=0.3)
        axis.legend()
    rotor = energy_model("rotorcraft", profile)
    print(f"rotorcraft hover {rotor.hover_power_w():.1f} W, max-endurance speed "
          f"{max_endurance_speed_mps(rotor):.2f} m/s, "
          f"{profile.battery_capacity_wh / rotor.hover_power_w() * 60:.1f} min hover on the "
          f"full {profile.battery_capacity_wh:g} Wh")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
