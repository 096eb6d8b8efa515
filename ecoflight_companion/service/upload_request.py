"""What one upload is asked to do, where its files go, and how it reports its steps.

`UploadRequest` holds the options of ecoflight-upload (the daemon builds one
per goal); `output_paths` names the .plan, .waypoints and backup .plan one
run writes; a `Step` is one progress report, handed to a `Progress` callback
(the service prints nothing itself).

Example
-------
>>> request = UploadRequest(map_path="missions/city.npz", goal_m=(574.5, 574.5, 30.0),
...                         out="flights/route_v1.2.plan")
>>> [str(path) for path in output_paths(request)]
['flights/route_v1.2.plan', 'flights/route_v1.2.waypoints', 'flights/route_v1.2.backup.plan']
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from ecoflight_companion.vehicle import link, mission_paths

DEFAULT_OUT_DIR = Path("missions")


@dataclass(frozen=True)
class UploadRequest:
    """What to fly and where to send it; the options of `ecoflight-upload`.

    goal_m and start_m are ENU metres in the map's frame; start_m None means
    "where the vehicle is". speed is "auto" (energy-best) or m/s. out is a
    directory, or a file name whose stem names the written files. clearance_m
    (over roofs) and margin_m (beside walls) are what the plan keeps from the
    buildings, and what the start over home is chosen by.
    track_sample_s is the period of the flown track recorded with start_mission.
    """

    map_path: str | Path
    goal_m: tuple[float, float, float]
    url: str = link.DEFAULT_URL
    start_m: tuple[float, float, float] | None = None
    profile_path: str | Path | None = None
    speed: str | float = "auto"
    wind: tuple[float, float] = (0.0, 0.0)
    end: str = "land"
    reserve_pct: float = 20.0
    out: str | Path = DEFAULT_OUT_DIR
    dry_run: bool = False
    start_mission: bool = False
    force: bool = False
    timeout_s: float = 10.0
    #: How long to keep trying to put the backup back while the link is silent.
    restore_timeout_s: float = 30.0
    clearance_m: float = 2.0
    margin_m: float = 1.0
    track_sample_s: float = 0.25


@dataclass(frozen=True)
class Step:
    """One progress report: a step's name, a line for people, and 0..1 where it has one."""

    name: str
    detail: str
    fraction: float | None = None


Progress = Callable[[Step], None]


def no_progress(step: Step) -> None:
    """The `Progress` of a caller that wants no reports: it drops `step`."""


def output_paths(request: UploadRequest) -> tuple[Path, Path, Path]:
    """The .plan, .waypoints and backup .plan to write for one run.

    `request.out` is a directory, or a file name ending in .plan or .waypoints
    whose name before that extension (dots and all: ``route_v1.2.plan``) names
    the three files (`mission_paths.mission_file_names`). In a directory the
    name is fresh, from the map, the goal (every digit) and the time: none of
    the three files exists, and the .plan is created empty at once so that no
    other run takes the name (`mission_paths.reserve_mission_path`). Whether an
    explicit file may be replaced is the caller's to decide (ecoflight-upload
    refuses an existing one without --overwrite before it connects).
    """
    out = Path(request.out)
    if out.suffix in (".plan", ".waypoints"):
        return mission_paths.mission_file_names(out)
    plan_path = mission_paths.reserve_mission_path(
        out, request.map_path, request.goal_m, datetime.now(timezone.utc),
        companions=(".waypoints", ".backup.plan"))
    return mission_paths.mission_file_names(plan_path)


__all__ = ["UploadRequest", "Step", "Progress", "no_progress", "output_paths",
           "DEFAULT_OUT_DIR"]
