"""The picture `ecoflight-plan --plot` draws: the city from above and a side profile.

Top view: building heights (grey, darker is taller) with every planned path
as a coloured line. Side profile: each path's altitude against the
horizontal distance flown along it, over the skyline under the first
obstacle-aware path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: a companion computer has no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ecoflight_companion import maps  # noqa: E402
from ecoflight_companion.errors import InputError  # noqa: E402
from ecoflight_companion.planning import PlanResult  # noqa: E402

#: colour, line style, marker per algorithm, so five paths stay apart even where they overlap
STYLES = {
    "ecoflight": ("tab:green", "-", "o"),
    "shortest": ("tab:blue", "--", "s"),
    "direct": ("tab:red", ":", None),
    "direct_astar": ("tab:orange", "-.", "^"),
    "rise_traverse": ("tab:purple", (0, (5, 1, 1, 1)), "D"),
}


def _along_m(points: np.ndarray) -> np.ndarray:
    """Cumulative horizontal distance along a polyline."""
    steps = np.hypot(*np.diff(points[:, :2], axis=0).T)
    return np.concatenate([[0.0], np.cumsum(steps)])


def check_plot_path(path: str | Path) -> None:
    """Refuse, before any planning, a --plot file matplotlib cannot write (InputError)."""
    formats = plt.figure().canvas.get_supported_filetypes()
    plt.close("all")
    extension = Path(path).suffix.lower().lstrip(".")
    if extension not in formats:
        raise InputError(f"--plot {path}: the picture's format is chosen by its ending; "
                         f"expected one of {', '.join('.' + f for f in sorted(formats))}.")
    if Path(path).is_dir():
        raise InputError(f"--plot {path} is a directory; expected a file name such as "
                         "paths.png.")


def plot_paths(city: maps.ObstacleMap, results: Sequence[PlanResult], path: str | Path) -> None:
    """Write a PNG with the top view and the side profile of `results`.

    Raises
    ------
    InputError
        The file cannot be written.
    """
    width, depth, _ = city.extent_m
    fig, (top, side) = plt.subplots(1, 2, figsize=(14, 6.5), gridspec_kw={"width_ratios": [1, 1.3]})
    image = top.imshow(city.heights, origin="lower", extent=(0, width, 0, depth),
                       cmap="Greys", interpolation="nearest")
    fig.colorbar(image, ax=top, shrink=0.8, label="obstacle top (m above datum)")
    for result in results:
        colour, style, marker = STYLES.get(result.algorithm, ("black", "-", None))
        label = result.algorithm + (" (bound)" if result.is_bound else "")
        wp = result.waypoints_m
        top.plot(wp[:, 0], wp[:, 1], color=colour, linestyle=style, marker=marker,
                 markersize=3, linewidth=1.8, label=label)
        side.plot(_along_m(wp), wp[:, 2], color=colour, linestyle=style, marker=marker,
                  markersize=3, linewidth=1.8, label=label)
    first = results[0].waypoints_m
    top.plot(*first[0, :2], "k*", markersize=12, label="start")
    top.plot(*first[-1, :2], "kX", markersize=10, label="goal")
    top.set(xlabel="east (m)", ylabel="north (m)", title="Top view")
    top.legend(loc="upper left", fontsize=8, framealpha=0.9)

    # the skyline under the first obstacle-aware path, sampled every half cell along it
    under = next((r for r in results if not r.is_bound), results[0]).waypoints_m
    along = _along_m(under)
    if along[-1] > 0:
        samples = np.arange(0.0, along[-1], city.resolution / 2)
        x = np.interp(samples, along, under[:, 0])
        y = np.interp(samples, along, under[:, 1])
        ix, iy, _ = maps.enu_to_cell(city, x, y, np.zeros_like(x))
        skyline = city.heights[np.clip(iy, 0, city.ny - 1), np.clip(ix, 0, city.nx - 1)]
        side.fill_between(samples, 0, skyline, step="mid", color="0.75",
                          label="obstacles under the first path")
    side.set(xlabel="horizontal distance along each path (m)", ylabel="altitude z (m above datum)",
             title="Side profile")
    side.legend(fontsize=8)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as error:
        raise InputError(f"--plot {path}: cannot write the picture ({error.strerror}).") from None
    except ValueError as error:  # a format matplotlib does not know
        raise InputError(f"--plot {path}: cannot write the picture ({error}).") from None
    finally:
        plt.close(fig)
