"""Energy of flight: drone profiles, wind, two energy models, cruise speeds, battery check.

Two models share one interface (`EnergyModel`):

``paper``
    The seed paper's equations as written (hover term, drag, acceleration,
    climb work), used to reproduce the paper. See `PaperModel`.
``rotorcraft`` (the default)
    A physically consistent multirotor power model in watts (Zeng, Xu and
    Zhang 2019, plus climb power, partial recovery in descent, rate limits and
    an electrical efficiency). See `RotorcraftModel`.

Conventions shared by both:

- Frames: local ENU metres (x east, y north, z up). Wind is the (east, north)
  velocity of the air in m/s, the way the air moves (not the meteorological
  "from" direction).
- The drone holds its commanded speed over the ground along the path (that is
  what PX4 and ArduPilot missions do); the air velocity the airframe sees is
  ground velocity minus wind.
- Wind for a segment is taken at the height of the segment's midpoint.
- A segment is flown at constant speed; `segment_energy_j` has no speed
  change at its ends. `path_energy_j` adds the speed changes of a flown
  mission: accelerate from rest, change at corners, stop at the end.

The parts: `profile` (the TOML drone profile), `wind`, `models` (both
models), `speeds` (cruise-speed choice), `battery` (the battery check),
`flight_model` and `vehicle_limits` (what the autopilot makes of a mission
and with which limits) and `profile_fit` (a profile fitted from a telemetry
log). Everything public is importable from here.
"""

from ecoflight_companion.energy.battery import BatteryReport, battery_check
from ecoflight_companion.energy.models import (
    MODELS,
    EnergyModel,
    PaperModel,
    RotorcraftModel,
    energy_model,
)
from ecoflight_companion.energy.profile import (
    G_MPS2,
    SHIPPED_PROFILES,
    DroneProfile,
    default_profile,
    load_profile,
    shipped_profile_path,
)
from ecoflight_companion.energy.speeds import (
    best_cruise_speed_mps,
    max_endurance_speed_mps,
    path_best_speed_mps,
)
from ecoflight_companion.energy.wind import Wind, as_wind

__all__ = [
    "G_MPS2", "DroneProfile", "load_profile", "default_profile", "SHIPPED_PROFILES",
    "shipped_profile_path", "Wind", "as_wind",
    "EnergyModel", "PaperModel", "RotorcraftModel", "MODELS", "energy_model",
    "best_cruise_speed_mps", "max_endurance_speed_mps", "path_best_speed_mps",
    "BatteryReport", "battery_check",
]
