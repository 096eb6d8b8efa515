"""What the daemon's parts share: its options (`Config`), the vehicle as last seen
(`VehicleView`), its alerts, and the `Context` that holds them with the map, the
profile, the records and the goal lock.

The parts (supervisor, goals, flight_watch, status) each take one `Context`:
`daemon.Service` builds it, and a test builds one with a fake link. The map
is an attribute here, not a copy in each part, because SIGHUP swaps it.

This module holds no I/O and no physics.
"""

from __future__ import annotations

import asyncio
import logging
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ecoflight_companion import maps
from ecoflight_companion.checks import DEFAULT_CLEARANCE_M, DEFAULT_MARGIN_M
from ecoflight_companion.energy.models import EnergyModel
from ecoflight_companion.energy.profile import DroneProfile
from ecoflight_companion.errors import LinkError
from ecoflight_companion.service.state import Ledger
from ecoflight_companion.vehicle.link import Battery, FlightState, Link

LOW_BATTERY_ACTIONS = ("return", "rtl", "warn")
#: Search trees kept for replans, MB: the bundled city's take ~70, a 2 km city's ~600.
DEFAULT_KEEP_SEARCHES_MB = 300.0
MAX_KEEP_SEARCHES_MB = 1.0e5
_log = logging.getLogger("ecoflight.daemon")


@dataclass(frozen=True)
class Config:
    """What the daemon was started with (the command-line options)."""

    url: str
    map_path: Path
    state_dir: Path
    profile_path: Path | None = None
    reserve_pct: float = 20.0
    on_low_battery: str = "return"
    timeout_s: float = 10.0
    #: (east, north) m/s the air moves: every plan and the remaining-energy check see it.
    wind_mps: tuple[float, float] = (0.0, 0.0)
    #: Metres over roofs and beside walls every plan keeps, unless a goal asks for others.
    clearance_m: float = DEFAULT_CLEARANCE_M
    margin_m: float = DEFAULT_MARGIN_M
    #: MB of search trees the planning worker keeps, so that replans reuse them (0: none).
    keep_searches_mb: float = DEFAULT_KEEP_SEARCHES_MB


@dataclass
class VehicleView:
    """The vehicle as the daemon last saw it; None is unknown.

    The supervisor writes the link and the telemetry; the goal workflow
    writes `mission` after an upload or a clear.

    Example
    -------
    >>> view = VehicleView("udpin://0.0.0.0:14540")
    >>> try:
    ...     view.require_link()
    ... except LinkError as error:
    ...     print(error)
    the vehicle link to udpin://0.0.0.0:14540 is down; try again when GET /v1/status says link up.
    """

    url: str
    link: Link | None = None
    #: up, url, flavour, connects, drops, last_error: as GET /v1/status shows it.
    link_status: dict = field(init=False)
    home: tuple[float, float, float] | None = None
    battery: Battery | None = None
    progress: tuple[int, int] | None = None  # current item, total
    flight: FlightState | None = None  # armed, landed, speeds
    #: The last comparison of a record with what the vehicle holds.
    mission: dict | None = None

    def __post_init__(self) -> None:
        self.link_status = {"up": False, "url": self.url, "flavour": None, "connects": 0,
                            "drops": 0, "last_error": None}

    @property
    def position(self) -> tuple[float, float, float, float] | None:
        """(lat, lon, alt AMSL, alt rel) from `flight`, None while it is unknown."""
        if self.flight is None:
            return None
        return (*self.flight.position, self.flight.relative_alt_m)

    def forget(self) -> None:
        """The link is gone: what it said is unknown until the next one says otherwise
        (home stays: it does not move)."""
        self.link = None
        self.link_status.update(up=False)
        self.battery = self.progress = self.mission = self.flight = None

    def require_link(self) -> Link:
        """The link, or LinkError saying it is down."""
        if self.link is None:
            raise LinkError(f"the vehicle link to {self.url} is down; try again when "
                            "GET /v1/status says link up.")
        return self.link


class Alerts:
    """The last 20 sentences worth an operator's eye, each also logged."""

    def __init__(self, maxlen: int = 20) -> None:
        self._sentences: deque[str] = deque(maxlen=maxlen)

    def add(self, sentence: str, level: int = logging.WARNING,
            exc_info: BaseException | None = None) -> None:
        _log.log(level, sentence, exc_info=exc_info)
        self._sentences.append(sentence)

    def __iter__(self) -> Iterator[str]:
        return iter(self._sentences)


@dataclass
class Context:
    """The daemon's shared state: one per Service, handed to each of its parts."""

    config: Config
    map: maps.ObstacleMap
    profile: DroneProfile
    model: EnergyModel
    ledger: Ledger
    vehicle: VehicleView
    alerts: Alerts = field(default_factory=Alerts)
    #: Held while a goal, a start or a clear talks to the vehicle: one at a time.
    goal_lock: asyncio.Lock = field(default_factory=asyncio.Lock)


__all__ = ["Config", "Context", "VehicleView", "Alerts", "LOW_BATTERY_ACTIONS",
           "DEFAULT_KEEP_SEARCHES_MB", "MAX_KEEP_SEARCHES_MB"]
