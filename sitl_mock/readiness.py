"""When the vehicle may be armed: its "EKF", home and pre-arm checks, timed from boot.

The vehicle may be armed in any mode only once its EKF is ready
(`ekf_ready_after_s` simulated seconds after boot: 41 s for ArduPilot, 4.5 s
for PX4, as their SITLs took), with SYS_STATUS's pre-arm bit clear until
then; ArduPilot boots in STABILIZE, which arms once the AHRS is ready (at
58 % of that time: `Flavour.ahrs_after`), and says why it cannot arm yet in
"PreArm: ..." STATUSTEXTs every `Flavour.prearm_period_s`. Position and home
come at their own fractions of that time; the no_position fault keeps them
away (sitl_mock.faults).
"""

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.faults import FaultyLink
from sitl_mock.flavours import MANUAL, Flavour
from sitl_mock.telemetry import Telemetry
from sitl_mock.vehicle import Vehicle


class Readiness:
    """Keeps the telemetry's position, home and pre-arm flags up to date, and says why not.

    Parameters
    ----------
    flavour : Flavour
    vehicle : Vehicle
        Its simulated time since boot, mode and arming.
    telemetry : Telemetry
        Its has_position, has_home, ready, ekf_ready and initialising are set here.
    link : FaultyLink
        Its faults in force (no_position).
    say : callable(severity, text)
        Sends a STATUSTEXT.
    ekf_ready_after_s : float
        Simulated seconds from boot until the EKF is ready.
    """

    def __init__(self, flavour: Flavour, vehicle: Vehicle, telemetry: Telemetry,
                 link: FaultyLink, say: Callable[[int, str], None],
                 ekf_ready_after_s: float) -> None:
        self.flavour = flavour
        self.vehicle = vehicle
        self.telemetry = telemetry
        self.link = link
        self.say = say
        self.ekf_ready_after_s = ekf_ready_after_s
        self._next_prearm_s = flavour.prearm_period_s or math.inf
        self._was_ready = False
        self._home_set = False

    def ekf_ready(self) -> bool:
        """The EKF has a position (from GPS): every mode may be armed, AUTO entered."""
        return (not self.link.faults.no_position
                and self.vehicle.time_s >= self.ekf_ready_after_s)

    def needs_position(self) -> bool:
        """The flight mode needs a position to arm (all but ArduCopter's STABILIZE)."""
        return not (self.flavour.name == "ardupilot" and self.vehicle.mode == MANUAL)

    def armable(self) -> bool:
        """The pre-arm checks pass for the mode in force (SYS_STATUS's pre-arm bit)."""
        if self.needs_position():
            return self.ekf_ready()
        return self.vehicle.time_s >= self.flavour.ahrs_after * self.ekf_ready_after_s

    def update(self) -> None:
        """Position, home and arming readiness from the simulated time since boot."""
        t, ready_s = self.vehicle.time_s, self.ekf_ready_after_s
        fix = not self.link.faults.no_position
        tel = self.telemetry
        tel.has_position = fix and t >= self.flavour.position_after * ready_s
        if fix and t >= self.flavour.home_after * ready_s:
            self._home_set = True
        tel.has_home = fix and self._home_set
        ready = self.ekf_ready()
        tel.ready = self.armable()
        tel.ekf_ready = ready
        tel.initialising = t < (0.1 * ready_s if self.flavour.name == "ardupilot" else ready_s)
        if ready and not self._was_ready and self.flavour.name == "ardupilot":
            self.say(mavlink.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        self._was_ready = ready
        if self.flavour.prearm_period_s is not None and t >= self._next_prearm_s:
            self._next_prearm_s = t + self.flavour.prearm_period_s
            self._say_prearm()

    def mode_changed(self) -> None:
        """ArduCopter reports its pre-arm failure at once on entering a mode it fails in."""
        if self.flavour.prearm_period_s is not None and not self.armable():
            self._say_prearm()
            self._next_prearm_s = self.vehicle.time_s + self.flavour.prearm_period_s

    def not_ready_reason(self) -> str | None:
        """ArduCopter's words for why it cannot arm yet in this mode, or None when it can."""
        if self.armable():
            return None
        if not self.needs_position():
            return "Gyros inconsistent"  # the IMUs still settling (seen until ~24 s)
        if self.link.faults.no_position or self.telemetry.has_home:
            return "Need Position Estimate"
        return "AHRS: waiting for home"

    def _say_prearm(self) -> None:
        reason = self.not_ready_reason()
        if reason is not None and not self.vehicle.armed:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {reason}")


__all__ = ["Readiness"]
