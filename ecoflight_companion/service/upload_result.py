"""What one upload found and did (`UploadResult`, with its JSON summary), and the
figures measured of the flight it started: the cruise speed flown and the energy the
battery reports spent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ecoflight_companion.energy import BatteryReport, DroneProfile
from ecoflight_companion.energy.vehicle_limits import VehicleLimits
from ecoflight_companion.planning import PlanResult
from ecoflight_companion.vehicle.flight_control import FlightReport
from ecoflight_companion.vehicle.mission import Mission


@dataclass
class UploadResult:
    """Everything the flow found and did (files, figures, timings in seconds)."""

    url: str
    flavour: str
    start_m: tuple[float, float, float]
    goal_m: tuple[float, float, float]
    plan: PlanResult
    mission: Mission
    energy_j: float  # the flown mission: take-off, the path, landing (or return)
    duration_s: float
    capacity_wh: float
    charge_fraction: float | None
    plan_path: Path
    waypoints_path: Path
    battery: BatteryReport | None = None
    backup_path: Path | None = None
    uploaded: bool = False
    verified: bool = False
    warnings: list[str] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    flight: FlightReport | None = None
    flight_energy_j: float | None = None
    limits: VehicleLimits | None = None

    def summary(self) -> dict:
        """The result as one JSON-ready dict (SI units, plus Wh and % for people)."""
        p = self.plan
        return {
            "verified": self.verified,
            "uploaded": self.uploaded,
            "url": self.url,
            "flavour": self.flavour,
            "start_m": [round(v, 2) for v in self.start_m],
            "goal_m": [round(v, 2) for v in self.goal_m],
            "energy_j": round(self.energy_j, 1),
            "energy_wh": round(self.energy_j / 3600.0, 3),
            "path_energy_j": round(float(p.energy_j), 1),
            "battery_pct": None if self.battery is None
            else round(100.0 * self.battery.energy_wh / self.capacity_wh, 1),
            "battery_share_of_usable": None if self.battery is None
            else round(self.battery.share_of_usable, 3),
            "charge_pct": None if self.charge_fraction is None
            else round(100.0 * self.charge_fraction, 1),
            "distance_m": round(float(p.length_m), 1),
            "duration_s": round(self.duration_s, 1),
            "cruise_speed_mps": round(float(p.cruise_speed_mps), 2),
            "clearance_m": float(p.clearance_m),
            "margin_m": float(p.margin_m),
            "vehicle_limits": None if self.limits is None else {
                key: value if not isinstance(value, float) else round(value, 2)
                for key, value in self.limits.as_dict().items()},
            "waypoints": int(len(p.waypoints_m)),
            "mission_items": len(self.mission.items),
            **{f"{name}_ms": round(1000.0 * self.timings_s.get(name, 0.0), 1)
               for name in ("load", "connect", "planning", "upload")},
            "plan_file": str(self.plan_path),
            "waypoints_file": str(self.waypoints_path),
            "backup_file": None if self.backup_path is None else str(self.backup_path),
            "warnings": list(self.warnings),
            "flight": None if self.flight is None else {
                "items_reached": list(self.flight.items_reached),
                "duration_s": round(self.flight.duration_s, 1),
                "energy_j": None if self.flight_energy_j is None
                else round(self.flight_energy_j, 1),
                "cruise_speed_mps": round(cruise_speed_mps(self.flight), 2),
                "wall_s": None if self.flight.wall_s is None else round(self.flight.wall_s, 1),
                "last_position": None if not self.flight.track else {
                    "lat": self.flight.track[-1].lat_deg, "lon": self.flight.track[-1].lon_deg,
                    "alt_rel": round(self.flight.track[-1].alt_rel_m, 2)},
            },
        }


def cruise_speed_mps(flight: FlightReport) -> float:
    """The speed the vehicle cruised at: the 90th percentile of its ground speed in the
    air (0 for a flight without a track).

    A percentile rather than the maximum, so an overshoot or a gust is not
    taken for the cruise; on a mission with a few long legs most airborne
    samples are at cruise.
    """
    speeds = [p.ground_speed_mps for p in flight.track if p.alt_rel_m > 1.0]
    return float(np.percentile(speeds, 90)) if speeds else 0.0


def flight_energy_j(flight: FlightReport, profile: DroneProfile) -> float | None:
    """The energy the battery reports spent during a flight, in joules (None if unreported).

    From the energy drawn (BATTERY_STATUS.energy_consumed) where the vehicle
    reports it, else the charge drawn (Ah) times the mean voltage, else the
    fall in remaining charge times the capacity.
    """
    a, b = flight.battery_start, flight.battery_end
    if None not in (a.consumed_j, b.consumed_j):
        return b.consumed_j - a.consumed_j
    if None not in (a.consumed_ah, b.consumed_ah, a.voltage_v, b.voltage_v):
        return (b.consumed_ah - a.consumed_ah) * 0.5 * (a.voltage_v + b.voltage_v) * 3600.0
    if None not in (a.remaining_fraction, b.remaining_fraction):
        return (a.remaining_fraction - b.remaining_fraction) * profile.battery_capacity_wh * 3600.0
    return None


__all__ = ["UploadResult", "cruise_speed_mps", "flight_energy_j"]
