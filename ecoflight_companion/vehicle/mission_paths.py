"""Names for mission files: fresh ones from the map, the goal and the time, and the
three files (.plan, .waypoints, backup .plan) that share one name.

A fresh name is taken by creating its file (`reserve_mission_path`), so two
programs that plan at the same second never write one file. What goes in the
files is `mission_files`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

import numpy as np

from ecoflight_companion.errors import MissionError
from ecoflight_companion.vehicle.mission_files import mission_file_extension


def goal_text(goal_m: Sequence[float]) -> str:
    """The goal as file names carry it: every coordinate in its shortest exact decimal
    form, joined by "_" (``(574.5, 574.55, 30)`` -> ``574.5_574.55_30``)."""
    return "_".join(np.format_float_positional(float(v), trim="-") for v in goal_m)


def _default_stem(map_path: str | os.PathLike, goal_m: Sequence[float], now: datetime) -> str:
    return f"{Path(map_path).stem}_goal_{goal_text(goal_m)}_{now.strftime('%Y%m%dT%H%M%S')}"


def _candidates(directory: str | os.PathLike, stem: str, extension: str,
                companions: Sequence[str]):
    """The names stem, stem-2, stem-3, ... (in `directory`, with `extension`) whose file
    and companion files do not exist, in that order."""
    number = 1
    while True:
        name = stem if number == 1 else f"{stem}-{number}"
        candidate = Path(directory) / f"{name}{extension}"
        siblings = [Path(directory) / f"{name}{suffix}" for suffix in companions]
        if not candidate.exists() and not any(p.exists() for p in siblings):
            yield candidate
        number += 1


def default_mission_path(
    directory: str | os.PathLike,
    map_path: str | os.PathLike,
    goal_m: Sequence[float],
    now: datetime,
    *,
    extension: str = ".plan",
    companions: Sequence[str] = (),
) -> Path:
    """A fresh file name for a mission: map name, goal and time, never an existing file.

    ``missions/city_goal_120_80.25_30_20261213T044500.plan``; if that exists,
    ``..._20261213T044500-2.plan``, ``-3`` and so on.

    Parameters
    ----------
    directory : path
        Where the file will go.
    map_path : path
        The map the mission was planned on (its stem names the mission).
    goal_m : (x, y, z)
        The goal in the map's ENU metres, every digit kept (`goal_text`).
    now : datetime
        The time to stamp (local or UTC, as the caller likes).
    extension : ".plan" or ".waypoints"
    companions : suffixes
        Files written beside it under the same stem (``(".waypoints",
        ".backup.plan")``): the name is fresh only if none of them exists either.

    Returns
    -------
    Path

    Raises
    ------
    MissionError
        If the extension is neither.
    """
    mission_file_extension(f"x{extension}")
    return next(_candidates(directory, _default_stem(map_path, goal_m, now), extension,
                            companions))


def reserve_mission_path(
    directory: str | os.PathLike,
    map_path: str | os.PathLike,
    goal_m: Sequence[float],
    now: datetime,
    *,
    extension: str = ".plan",
    companions: Sequence[str] = (),
) -> Path:
    """`default_mission_path`, and the file created (empty) so that no other run takes it.

    Creating it exclusively is what makes the name fresh: two programs that pick
    the same name at the same second get two names, never one file. The caller
    then writes the mission over the empty file.

    Raises
    ------
    MissionError
        The extension is neither, or the directory or file cannot be created.
    """
    mission_file_extension(f"x{extension}")
    try:
        Path(directory).mkdir(parents=True, exist_ok=True)
        for candidate in _candidates(directory, _default_stem(map_path, goal_m, now), extension,
                                     companions):
            try:
                with open(candidate, "x"):
                    return candidate
            except FileExistsError:
                continue  # taken since it was looked at: the next number
    except OSError as error:
        raise MissionError(
            f"cannot create a mission file in {directory}: {error.strerror}."
        ) from None
    raise AssertionError("unreachable")  # pragma: no cover


def mission_file_names(path: str | os.PathLike) -> tuple[Path, Path, Path]:
    """The .plan, .waypoints and backup .plan that share the name of `path`.

    `path` ends in .plan or .waypoints; everything before that extension is
    kept, dots included: ``route_v1.2.plan`` -> ``route_v1.2.plan``,
    ``route_v1.2.waypoints``, ``route_v1.2.backup.plan``.
    """
    path = Path(path)
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    return (path.with_name(f"{stem}.plan"), path.with_name(f"{stem}.waypoints"),
            path.with_name(f"{stem}.backup.plan"))


__all__ = ["goal_text", "default_mission_path", "reserve_mission_path", "mission_file_names"]
