"""Reading a benchmark run: summary.md and the paper's figures, from the trial records.

Everything here is computed from the records `benchtrial.run_trial` wrote;
only the example-city figure regenerates a city (from its seed, so it is the
same city). Energies are the waypoints as flown (`planning.result.flown`); Direct ignores obstacles and is shown as a bound, never as a
competitor. A saving is ``100 * (E_baseline - E_ecoflight) / E_baseline`` per
trial, averaged over the trials where both found a path.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display on a companion computer or in CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from ecoflight_companion.bench.judge import SAMPLE_STEP_M  # noqa: E402
from ecoflight_companion.bench.trial import RunConfig, make_city  # noqa: E402

LABELS = {
    "ecoflight": "EcoFlight",
    "direct": "Direct (bound)",
    "direct_astar": "Direct Path Distance A*",
    "rise_traverse": "Rise and Traverse",
    "shortest": "Shortest-distance A*",
}
# Two-line names for tick labels under narrow bars.
SHORT_LABELS = {
    "ecoflight": "EcoFlight",
    "direct": "Direct\n(bound)",
    "direct_astar": "Direct Path\nDist. A*",
    "rise_traverse": "Rise and\nTraverse",
    "shortest": "Shortest-\ndist. A*",
}
COLOURS = {
    "ecoflight": "tab:green",
    "direct": "tab:gray",
    "direct_astar": "tab:red",
    "rise_traverse": "tab:orange",
    "shortest": "tab:blue",
}
# Relative slack when deciding "EcoFlight is lowest": float noise is not a loss.
_TIE = 1e-9


def mean_ci(values) -> tuple[float, float, int]:
    """Mean, half-width of its 95 % confidence interval (Student t) and count.

    Example
    -------
    >>> mean_ci([1.0, 2.0, 3.0])[0]
    2.0
    """
    values = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    n = len(values)
    if n == 0:
        return float("nan"), float("nan"), 0
    if n == 1:
        return float(values[0]), float("nan"), 1
    half = stats.t.ppf(0.975, n - 1) * values.std(ddof=1) / np.sqrt(n)
    return float(values.mean()), float(half), n


def configurations(records: list[dict]) -> list[tuple[str, float, str]]:
    """The (model, density, speed) triples present, in report order."""
    keys = {(r["model"], r["density"], r["speed"]) for r in records}
    return sorted(keys, key=lambda k: (k[0], k[1], k[2] == "auto", _speed_value(k[2])))


def _speed_value(speed: str) -> float:
    return 0.0 if speed == "auto" else float(speed)


def _speed_label(speed: str) -> str:
    return "auto speed" if speed == "auto" else f"{speed} m/s"


def _algorithms(records: list[dict]) -> list[str]:
    present = {a for r in records for a in r["results"]}
    return [a for a in LABELS if a in present] + sorted(present - set(LABELS))


def bounds(records: list[dict]) -> set[str]:
    """Algorithms whose paths are bounds (they ignore obstacles), as the records mark them."""
    return {a for r in records for a, e in r["results"].items() if e.get("bound")}


def _values(records: list[dict], algorithm: str, field: str) -> list[float | None]:
    out = []
    for record in records:
        entry = record["results"].get(algorithm, {})
        out.append(entry.get(field) if entry.get("status") == "ok" else None)
    return out


def savings(records: list[dict], baseline: str, field: str = "energy_j") -> dict:
    """EcoFlight against `baseline` over the trials where both found a path.

    Returns
    -------
    dict with ``mean_pct``, ``ci_pct`` (95 % half-width), ``n`` and
    ``lowest_share`` (share of those trials where EcoFlight's `field` is not
    above the baseline's).
    """
    pairs = [
        (e, b)
        for e, b in zip(_values(records, "ecoflight", field), _values(records, baseline, field))
        if e is not None and b is not None and np.isfinite(e) and np.isfinite(b) and b > 0
    ]
    if not pairs:
        return {"mean_pct": float("nan"), "ci_pct": float("nan"), "n": 0,
                "lowest_share": float("nan")}
    eco, base = np.array(pairs).T
    mean, half, n = mean_ci(100.0 * (base - eco) / base)
    lowest = float(np.mean(eco <= base * (1 + _TIE)))
    return {"mean_pct": mean, "ci_pct": half, "n": n, "lowest_share": lowest}


def keeps_clear(entry: dict) -> bool:
    """Whether a flight keeps the experiment's rules: legal on the lattice (`legal`) and
    clear of the buildings as flown, corner cuts included (`track_clear`; a record made
    before that check counts as clear)."""
    return entry.get("legal") is not False and entry.get("track_clear") is not False


def lowest_share(records: list[dict], field: str = "energy_j", *, clear_only: bool = True
                 ) -> float:
    """Share of trials where EcoFlight is lowest of the obstacle-aware algorithms that found
    a path; with `clear_only`, of those whose flight keeps clear (`keeps_clear`: a flight
    that cuts a corner over a roof is no rival, and EcoFlight's own must keep clear to win).
    """
    wins = []
    for record in records:
        entries = {a: e for a, e in record["results"].items()
                   if not e.get("bound") and e.get("status") == "ok"
                   and np.isfinite(e.get(field, float("nan")))}
        if "ecoflight" in entries and len(entries) > 1:
            eco = entries.pop("ecoflight")
            rivals = [e for e in entries.values() if keeps_clear(e) or not clear_only]
            wins.append((keeps_clear(eco) or not clear_only)
                        and all(eco[field] <= e[field] * (1 + _TIE) for e in rivals))
    return float(np.mean(wins)) if wins else float("nan")


def _group(records: list[dict]) -> dict[tuple[str, float, str], list[dict]]:
    groups: dict = {}
    for record in records:
        groups.setdefault((record["model"], record["density"], record["speed"]), []).append(record)
    return groups


def _share(value: float) -> str:
    return f"{value:.0%}" if np.isfinite(value) else "–"


def _fmt(mean: float, half: float, scale: float = 1.0, digits: int = 4) -> str:
    if not np.isfinite(mean):
        return "–"
    text = f"{mean / scale:.{digits}g}"
    return text + (f" ± {half / scale:.2g}" if np.isfinite(half) else "")


def _saving_cell(saving: dict, bound: bool) -> str:
    """A saving as "mean ± CI (lowest share)"; against a bound, EcoFlight's excess over it."""
    if not saving["n"]:
        return "–"
    if bound:
        return f"{_fmt(-saving['mean_pct'], saving['ci_pct'], digits=3)} above"
    mean = _fmt(saving["mean_pct"], saving["ci_pct"], digits=3)
    return f"{mean} ({_share(saving['lowest_share'])})"


def summary_markdown(records: list[dict], run: RunConfig) -> str:
    """The text of summary.md: headline savings, then one section per configuration."""
    groups = _group(records)
    algorithms = _algorithms(records)
    baselines = [a for a in algorithms if a != "ecoflight"]
    bound = bounds(records)
    nx, ny, nz = run.size
    lines = [
        "# EcoFlight benchmark: summary",
        "",
        f"{len(records)} trials; cities {nx} x {ny} x {nz} cells at {run.resolution_m:g} m, "
        f"seed {run.seed}, clearance {run.clearance_m:g} m, margin {run.margin_m:g} m.",
        "Energy: the waypoints as flown at the path's cruise speed (`planning.result.flown`: "
        "for the rotorcraft model the flight model, from hover at the start through its "
        "accelerations and corner speeds to a stop at the goal; the paper model, which has no "
        "power curve, by its own constant-speed sum). Lattice energy: the planner's edge costs along the lattice cells. "
        "Direct ignores obstacles: it is a lower bound, never flown. Means ± 95 % confidence "
        "half-width (Student t). A saving is 100·(E_baseline − E_EcoFlight)/E_baseline per "
        "trial, and (in brackets) the share of trials where EcoFlight's energy is not above "
        "the baseline's; against Direct, the figure is how far EcoFlight lies above the bound. "
        "A flight keeps clear when every leg and every corner cut at the acceptance radius "
        "keeps the clearance and margin from the buildings (`bench.judge`, sampled every "
        f"{SAMPLE_STEP_M * 100:g} cm; 'cuts unclear' counts those that do not). 'EcoFlight "
        "lowest' is the share of trials where its flight keeps clear and costs no more than "
        "any other obstacle-aware flight that keeps clear; in brackets, against every flight, "
        "clear or not.",
        "",
        "## EcoFlight's saving against each baseline (flown energy, %)",
        "",
        "| model | density | speed | " + " | ".join(LABELS.get(b, b) for b in baselines)
        + " | EcoFlight lowest of obstacle-aware (of all) |",
        "|---|---|---|" + "---|" * len(baselines) + "---|",
    ]
    for key in configurations(records):
        group = groups[key]
        cells = [_saving_cell(savings(group, b), b in bound) for b in baselines]
        lines.append(f"| {key[0]} | {key[1]:.0%} | {_speed_label(key[2])} | "
                     + " | ".join(cells) + f" | {_share(lowest_share(group))} "
                     f"({_share(lowest_share(group, clear_only=False))}) |")
    for key in configurations(records):
        group = groups[key]
        lines += ["", f"## {key[0]} model, density {key[1]:.0%}, {_speed_label(key[2])} "
                      f"({len(group)} trials)", "",
                  "| algorithm | paths | illegal | cuts unclear | energy kJ | lattice energy kJ "
                  "| length m | cruise m/s | planning ms | EcoFlight saving % (lowest) "
                  "| lattice saving % (lowest) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for algorithm in algorithms:
            entries = [r["results"].get(algorithm, {}) for r in group]
            ok = [e for e in entries if e.get("status") == "ok"]
            illegal = sum(1 for e in ok if e.get("legal") is False)
            unclear = sum(1 for e in ok if e.get("track_clear") is False)
            statuses = sorted({e.get("status", "missing") for e in entries} - {"ok"})
            row = [
                LABELS.get(algorithm, algorithm),
                f"{len(ok)}/{len(entries)}" + (f" ({', '.join(statuses)})" if statuses else ""),
                "n/a" if algorithm in bound else str(illegal),
                "n/a" if algorithm in bound else str(unclear),
            ]
            for field, scale in (("energy_j", 1e3), ("lattice_energy_j", 1e3), ("length_m", 1.0),
                                 ("cruise_speed_mps", 1.0), ("planning_s", 1e-3)):
                mean, half, _ = mean_ci(_values(group, algorithm, field))
                row.append(_fmt(mean, half, scale))
            if algorithm == "ecoflight":
                row += ["", ""]
            else:
                row += [_saving_cell(savings(group, algorithm, f), algorithm in bound)
                        for f in ("energy_j", "lattice_energy_j")]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def plot_grid(records: list[dict], model: str, path: Path) -> None:
    """The paper's grid: a panel per density (row) and speed (column), energy per algorithm."""
    groups = _group([r for r in records if r["model"] == model])
    keys = configurations([r for r in records if r["model"] == model])
    densities = sorted({k[1] for k in keys})
    speeds = sorted({k[2] for k in keys}, key=lambda s: (s == "auto", _speed_value(s)))
    algorithms = _algorithms(records)
    bound = bounds(records)
    fig, axes = plt.subplots(len(densities), len(speeds), squeeze=False,
                             figsize=(4.2 * len(speeds), 3.2 * len(densities)))
    for row, density in enumerate(densities):
        for col, speed in enumerate(speeds):
            ax = axes[row][col]
            group = groups.get((model, density, speed), [])
            stats_ = [mean_ci(_values(group, a, "energy_j")) for a in algorithms]
            means = [m / 1e3 for m, _, _ in stats_]
            errors = [0.0 if not np.isfinite(h) else h / 1e3 for _, h, _ in stats_]
            bars = ax.bar(range(len(algorithms)), means, yerr=errors, capsize=3,
                          color=[COLOURS.get(a, "tab:purple") for a in algorithms])
            for bar, algorithm in zip(bars, algorithms):
                if algorithm in bound:
                    bar.set_hatch("//")
                    bar.set_alpha(0.5)
            ax.set_xticks(range(len(algorithms)))
            ax.set_xticklabels([SHORT_LABELS.get(a, a) for a in algorithms], fontsize=7)
            ax.set_title(f"{density:.0%} density, {_speed_label(speed)} (n={len(group)})",
                         fontsize=9)
            ax.set_ylabel("energy (kJ)", fontsize=8)
            ax.tick_params(axis="y", labelsize=7)
    fig.suptitle(f"Mean flown energy per algorithm ({model} model), 95 % CI", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_saving(records: list[dict], model: str, path: Path) -> None:
    """EcoFlight's mean saving against each obstacle-aware baseline, against density."""
    subset = [r for r in records if r["model"] == model]
    groups = _group(subset)
    keys = configurations(subset)
    densities = sorted({k[1] for k in keys})
    speeds = sorted({k[2] for k in keys}, key=lambda s: (s == "auto", _speed_value(s)))
    bound = bounds(records)
    baselines = [a for a in _algorithms(records) if a != "ecoflight" and a not in bound]
    fig, axes = plt.subplots(1, len(speeds), squeeze=False, sharey=True,
                             figsize=(4.2 * len(speeds), 3.4))
    for col, speed in enumerate(speeds):
        ax = axes[0][col]
        for baseline in baselines:
            points = [savings(groups.get((model, d, speed), []), baseline) for d in densities]
            ax.errorbar([100 * d for d in densities], [p["mean_pct"] for p in points],
                        yerr=[0.0 if not np.isfinite(p["ci_pct"]) else p["ci_pct"]
                              for p in points],
                        marker="o", capsize=3, label=LABELS.get(baseline, baseline),
                        color=COLOURS.get(baseline))
        ax.axhline(0.0, color="black", linewidth=0.8)
        ax.set_title(_speed_label(speed), fontsize=10)
        ax.set_xlabel("obstacle density (%)")
        ax.set_xticks([100 * d for d in densities])
        if col == 0:
            ax.set_ylabel("EcoFlight saving (% of baseline energy)")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"EcoFlight's saving against density ({model} model), 95 % CI", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def example_record(records: list[dict]) -> dict:
    """The trial drawn as the example city: in the first configuration, the longest trip.

    Chosen on geometry alone (start-goal distance), never on the outcome, so the
    example is neither cherry-picked nor a trivial hop.
    """
    first = configurations(records)[0]
    candidates = [r for r in records if (r["model"], r["density"], r["speed"]) == first]
    return max(candidates, key=lambda r: (np.linalg.norm(np.subtract(r["goal_m"], r["start_m"])),
                                          -r["trial"]))


def plot_example(record: dict, run: RunConfig, path: Path) -> None:
    """The paper's Figure 1: one city and every algorithm's path, from above and from the side."""
    city = make_city(run, record["density"], record["trial"])
    heights = np.asarray(city.heights)
    width_m, depth_m, _ = city.extent_m
    fig, (top, side) = plt.subplots(1, 2, figsize=(12, 5.2),
                                    gridspec_kw={"width_ratios": [1, 1.25]})
    image = top.imshow(heights, origin="lower", extent=(0, width_m, 0, depth_m),
                       cmap="Greys", interpolation="nearest")
    fig.colorbar(image, ax=top, shrink=0.8, label="building top (m)")
    # EcoFlight last and widest, so a baseline that shares its path does not hide it.
    for algorithm in sorted(_algorithms([record]), key=lambda a: a == "ecoflight"):
        entry = record["results"][algorithm]
        if entry.get("status") != "ok":
            continue
        points = np.asarray(entry["waypoints_m"])
        style = "--" if entry.get("bound") else "-"
        label = f"{LABELS.get(algorithm, algorithm)}: {entry['energy_j'] / 1e3:.3g} kJ"
        colour = COLOURS.get(algorithm)
        width = 2.6 if algorithm == "ecoflight" else 1.4
        top.plot(points[:, 0], points[:, 1], style, color=colour, linewidth=width, label=label)
        along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points[:, :2], axis=0),
                                                               axis=1))])
        side.plot(along, points[:, 2], style, color=colour, linewidth=width, label=label)
    for point, marker, name in ((record["start_m"], "o", "start"), (record["goal_m"], "*", "goal")):
        top.plot(point[0], point[1], marker, color="black", markersize=9, label=name)
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.set_title(f"{record['density']:.0%} density city, trial {record['trial']} (plan view)")
    side.set_xlabel("horizontal distance along the path (m)")
    side.set_ylabel("altitude (m)")
    side.set_title(f"{record['model']} model, {_speed_label(record['speed'])}: altitude profiles")
    side.legend(fontsize=8)
    side.grid(alpha=0.3)
    top.legend(handles=top.get_lines()[-2:], fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(out: Path, records: list[dict], run: RunConfig) -> list[Path]:
    """Write summary.md and the figures for `records` into `out`; the paths written."""
    if not records:
        return []
    written = [out / "summary.md"]
    written[0].write_text(summary_markdown(records, run), encoding="utf-8")
    for model in sorted({r["model"] for r in records}):
        for name, plot in (("grid", plot_grid), ("saving", plot_saving)):
            path = out / f"{name}_{model}.png"
            plot(records, model, path)
            written.append(path)
    path = out / "example_city.png"
    plot_example(example_record(records), run, path)
    written.append(path)
    return written
