"""The flown track as JSON Lines: one row every half simulated second while armed, and one
at every touch-down and every item reached."""

import json
from pathlib import Path
from typing import IO

from sitl_mock.missions import MissionServer
from sitl_mock.telemetry import Telemetry
from sitl_mock.vehicle import Vehicle

TRACK_EVERY_S = 0.5  # simulated seconds between track lines


class Track:
    """Writes the vehicle's true state to `path` (nothing when `path` is None).

    Parameters
    ----------
    path : path or None
    vehicle : Vehicle
    telemetry : Telemetry
        The battery percentage and landed state as sent.
    missions : MissionServer
        The mission item in force.
    """

    def __init__(self, path: str | Path | None, vehicle: Vehicle, telemetry: Telemetry,
                 missions: MissionServer) -> None:
        self.path = Path(path) if path else None
        self.vehicle = vehicle
        self.telemetry = telemetry
        self.missions = missions
        self._file: IO[str] | None = None
        self._next_s = 0.0

    def open(self) -> None:
        if self.path is not None:
            self._file = self.path.open("w", encoding="utf-8")

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def due(self) -> bool:
        """A row is due: the file is open, the vehicle armed, half a second gone by."""
        return self._file is not None and self.vehicle.armed \
            and self.vehicle.time_s >= self._next_s

    def write(self) -> None:
        """One row of the state now."""
        if self._file is None:
            return
        v = self.vehicle
        lat, lon, alt = v.geodetic
        row = {
            "t_s": round(v.time_s, 3), "lat_deg": lat, "lon_deg": lon, "alt_amsl_m": alt,
            "alt_rel_m": alt - v.home[2], "speed_mps": v.flight.ground_speed_mps,
            "climb_mps": float(v.flight.velocity_mps[2]), "energy_used_j": v.energy_used_j,
            "battery_pct": self.telemetry.battery_pct, "power_w": v.power_draw_w,
            "mode": v.mode, "armed": v.armed, "landed": v.landed,
            "landed_state": self.telemetry.landed_state, "mission_seq": self.missions.current_seq,
        }
        self._file.write(json.dumps(row) + "\n")
        self._file.flush()
        self._next_s = v.time_s + TRACK_EVERY_S


__all__ = ["Track", "TRACK_EVERY_S"]
