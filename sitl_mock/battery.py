"""The vehicle's battery: its capacity, the charge left, the pack voltage and the charge used.

The energy drawn comes from the airframe's own power model (sitl_mock.power),
never the planner's; the capacity from the vehicle's battery parameter
(BATT_CAPACITY on ArduPilot, BAT1_CAPACITY on PX4, mAh) unless given.
"""

from sitl_mock.params import ParamStore
from sitl_mock.power import Airframe


class Battery:
    """One pack, drained by `energy_used_j`.

    Parameters
    ----------
    airframe : Airframe
        Its nominal voltage, its voltage curve and its pack's capacity (the default).
    params : ParamStore
        The vehicle's parameters, read live (a BATT_CAPACITY / BAT1_CAPACITY set changes
        the capacity at once).
    capacity_j : float, optional
        The pack's energy when full, instead of the parameter's.

    Example
    -------
    >>> from sitl_mock.power import IRIS_QUAD
    >>> battery = Battery(IRIS_QUAD, ParamStore("px4"), capacity_j=1000.0)
    >>> battery.energy_used_j = 250.0
    >>> battery.remaining
    0.75
    """

    def __init__(self, airframe: Airframe, params: ParamStore,
                 capacity_j: float | None = None) -> None:
        self.airframe = airframe
        self.params = params
        self.capacity_override_j = capacity_j
        self.energy_used_j = 0.0

    @property
    def capacity_j(self) -> float:
        """The battery's energy when full."""
        if self.capacity_override_j is not None:
            return self.capacity_override_j
        return self.capacity_mah / 1000.0 * 3600.0 * self.airframe.nominal_voltage_v

    @property
    def capacity_mah(self) -> float:
        params = self.params
        value = params.get("BATT_CAPACITY") if "BATT_CAPACITY" in params \
            else params.get("BAT1_CAPACITY")
        return value if value is not None and value > 0 else self.airframe.capacity_mah

    @property
    def remaining(self) -> float:
        """Charge left, 0..1."""
        return max(0.0, 1.0 - self.energy_used_j / self.capacity_j)

    @property
    def consumed_mah(self) -> float:
        return self.energy_used_j / 3.6 / self.airframe.nominal_voltage_v

    @property
    def voltage_v(self) -> float:
        return self.airframe.voltage_v(self.remaining)


__all__ = ["Battery"]
