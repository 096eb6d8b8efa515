"""Vehicle parameters and the MAVLink parameter protocol (mavlink.io/en/services/parameter.html).

PARAM_REQUEST_READ (by name, or by index with param_index >= 0),
PARAM_REQUEST_LIST (every parameter, a few per loop tick) and PARAM_SET
(stored, then echoed as PARAM_VALUE); a name the vehicle does not have gets
no answer at all, as on both real autopilots (MAVSDK reports TIMEOUT).

Values, units and types are those of the real autopilots, read with MAVSDK's
param plugin and pymavlink from the SITLs under ../shared (ArduCopter
V4.7.0-dev 2598e9d4, PX4 v1.17.0-alpha1 752ecd3d1b with SIH):

- ArduCopter keeps centimetres and centidegrees, and types as AP_Param stores
  them: WPNAV_* are REAL32, LAND_SPEED, LAND_SPEED_HIGH, LAND_ALT_LOW and
  ANGLE_MAX INT16, RTL_ALT and BATT_CAPACITY INT32. Every value travels as a
  float holding the number (C-cast encoding), so MAVSDK's get_param_int reads
  the INT16/INT32 ones and get_param_float the REAL32 ones (the other getter
  answers WRONG_TYPE, as on the real one). A read by name and a PARAM_SET echo
  carry param_index 65535; a PARAM_SET of a REAL32 value to an INT16 is stored
  as the integer.
- PX4 keeps SI units, nearly all REAL32; its INT32 parameters travel
  bytewise (the int's bits in the float field). Reads by name carry the
  parameter's index; indices follow the names' ASCII order.

Both serve only the parameters listed here (the real ones have 1354 and 907).
"""

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sitl_mock.cli import MockInputError

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT32 = mavlink.MAV_PARAM_TYPE_INT32
_INT_TYPES = {mavlink.MAV_PARAM_TYPE_UINT8, INT8, mavlink.MAV_PARAM_TYPE_UINT16, INT16,
              mavlink.MAV_PARAM_TYPE_UINT32, INT32}
_INT_RANGE = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-2 ** 31, 2 ** 31 - 1)}
NO_INDEX = 65535  # ArduPilot's param_index in answers to a read by name and in PARAM_SET echoes
LIST_PER_TICK = 20  # PARAM_VALUEs of a PARAM_REQUEST_LIST sent per loop tick

# ArduCopter defaults (ArduCopter/Parameters.cpp, AC_WPNav, AP_BattMonitor), as read from
# the real SITL with --defaults copter.parm. Kept in the order ArduPilot lists them.
ARDUPILOT_PARAMS: tuple[tuple[str, float, int], ...] = (
    ("FORMAT_VERSION", 120, INT16),
    ("SYSID_THISMAV", 1, INT16),
    ("RTL_ALT", 1500, INT32),            # cm
    ("RTL_SPEED", 0, INT16),             # cm/s, 0: WPNAV_SPEED
    ("LAND_SPEED", 50, INT16),           # cm/s, below LAND_ALT_LOW
    ("LAND_SPEED_HIGH", 0, INT16),       # cm/s, above LAND_ALT_LOW; 0: WPNAV_SPEED_DN
    ("LAND_ALT_LOW", 1000, INT16),       # cm
    ("PILOT_SPEED_UP", 250, INT16),      # cm/s
    ("ANGLE_MAX", 3000, INT16),          # centidegrees
    ("DISARM_DELAY", 10, INT8),          # s on the ground armed before it disarms
    ("WP_YAW_BEHAVIOR", 2, INT8),
    ("MIS_TOTAL", 0, INT16),             # read-only: the stored mission's items
    ("MIS_RESTART", 0, INT8),
    ("MIS_OPTIONS", 0, INT16),
    ("WPNAV_SPEED", 1000.0, REAL32),     # cm/s
    ("WPNAV_RADIUS", 200.0, REAL32),     # cm
    ("WPNAV_SPEED_UP", 250.0, REAL32),   # cm/s
    ("WPNAV_SPEED_DN", 150.0, REAL32),   # cm/s
    ("WPNAV_ACCEL", 250.0, REAL32),      # cm/s^2
    ("WPNAV_ACCEL_Z", 100.0, REAL32),    # cm/s^2
    ("WPNAV_JERK", 1.0, REAL32),         # m/s^3
    ("WPNAV_TER_MARGIN", 10.0, REAL32),  # m
    ("LOIT_SPEED", 1250.0, REAL32),      # cm/s
    ("PSC_JERK_XY", 5.0, REAL32),
    ("BATT_MONITOR", 4, INT8),
    ("BATT_CAPACITY", 3300, INT32),      # mAh
)

# PX4 defaults for the SIH quad (airframe 10040), as read from the real SITL.
PX4_PARAMS: tuple[tuple[str, float, int], ...] = tuple(sorted((
    ("BAT1_CAPACITY", -1.0, REAL32),     # mAh, -1: unknown (the mock then uses its own pack)
    ("BAT1_N_CELLS", 4, INT32),
    ("BAT1_V_CHARGED", 4.05, REAL32),
    ("BAT1_V_EMPTY", 3.6, REAL32),
    ("COM_DISARM_LAND", 2.0, REAL32),    # s
    ("COM_DISARM_PRFLT", 10.0, REAL32),  # s armed on the ground before it disarms
    ("MAV_SYS_ID", 1, INT32),
    ("MIS_TAKEOFF_ALT", 2.5, REAL32),    # m
    ("MPC_ACC_DOWN_MAX", 3.0, REAL32),
    ("MPC_ACC_HOR", 3.0, REAL32),        # m/s^2 in auto modes
    ("MPC_ACC_HOR_MAX", 5.0, REAL32),
    ("MPC_ACC_UP_MAX", 4.0, REAL32),
    ("MPC_JERK_AUTO", 4.0, REAL32),
    ("MPC_LAND_ALT1", 10.0, REAL32),     # m: below it the descent slows down ...
    ("MPC_LAND_ALT2", 5.0, REAL32),      # m: ... to MPC_LAND_SPEED below this
    ("MPC_LAND_SPEED", 0.7, REAL32),
    ("MPC_TILTMAX_AIR", 45.0, REAL32),   # deg
    ("MPC_TKO_RAMP_T", 3.0, REAL32),     # s, the take-off climb ramps up over this
    ("MPC_TKO_SPEED", 1.5, REAL32),      # m/s take-off climb
    ("MPC_XY_CRUISE", 5.0, REAL32),
    ("MPC_XY_TRAJ_P", 0.5, REAL32),      # share of MPC_ACC_HOR used in corners
    ("MPC_XY_VEL_MAX", 12.0, REAL32),
    ("MPC_Z_VEL_MAX_DN", 1.5, REAL32),
    ("MPC_Z_VEL_MAX_UP", 3.0, REAL32),
    ("MPC_Z_V_AUTO_DN", 1.5, REAL32),
    ("MPC_Z_V_AUTO_UP", 3.0, REAL32),
    ("NAV_ACC_RAD", 2.0, REAL32),        # m, horizontal acceptance radius
    ("NAV_MC_ALT_RAD", 0.8, REAL32),     # m, vertical acceptance radius
    ("RTL_DESCEND_ALT", 10.0, REAL32),
    ("RTL_RETURN_ALT", 30.0, REAL32),
)))

_TABLES = {"ardupilot": ARDUPILOT_PARAMS, "px4": PX4_PARAMS}
_SYSID_PARAM = {"ardupilot": "SYSID_THISMAV", "px4": "MAV_SYS_ID"}
_READ_ONLY = {"MIS_TOTAL"}


@dataclass
class Param:
    """One parameter: its name, value (in the autopilot's units) and MAV_PARAM_TYPE."""

    name: str
    value: float
    type: int


class ParamStore:
    """The vehicle's parameters, read live by the flight rules (a PARAM_SET changes the flight).

    Parameters
    ----------
    flavour : "px4" or "ardupilot"
    sysid : int
        Shown as SYSID_THISMAV / MAV_SYS_ID.
    overrides : mapping of name -> value, optional
        Values at boot instead of the defaults (as PX4_PARAM_<NAME> or a .parm file).
    """

    def __init__(self, flavour: str, sysid: int = 1,
                 overrides: Mapping[str, float] | None = None) -> None:
        self.flavour = flavour
        self.bytewise = flavour == "px4"
        self._params = [Param(name, float(value), kind) for name, value, kind in _TABLES[flavour]]
        self._index = {p.name: i for i, p in enumerate(self._params)}
        self._params[self._index[_SYSID_PARAM[flavour]]].value = float(sysid)
        for name, value in (overrides or {}).items():
            key = str(name).upper()
            if key not in self._index:
                raise MockInputError(f"the {flavour} mock has no parameter {name!r}; it serves "
                                     f"{', '.join(sorted(self._index))}.")
            if not math.isfinite(float(value)):
                raise MockInputError(f"parameter {key} must be a finite number, got {value!r}.")
            self.assign(self._params[self._index[key]], float(value))

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def __len__(self) -> int:
        return len(self._params)

    def __getitem__(self, name: str) -> float:
        return self._params[self._index[name]].value

    def get(self, name: str, default: float | None = None) -> float | None:
        index = self._index.get(name)
        return default if index is None else self._params[index].value

    def param(self, name: str) -> Param | None:
        index = self._index.get(name)
        return None if index is None else self._params[index]

    def index(self, name: str) -> int:
        return self._index[name]

    def at(self, index: int) -> Param | None:
        return self._params[index] if 0 <= index < len(self._params) else None

    def values(self) -> dict[str, float]:
        """Every parameter's value, by name."""
        return {p.name: p.value for p in self._params}

    def set(self, name: str, value: float) -> Param:
        """Set a parameter as PARAM_SET would (integers truncated and clamped to their type)."""
        param = self.param(name)
        if param is None:
            raise KeyError(name)
        self.assign(param, float(value))
        return param

    def set_internal(self, name: str, value: float) -> None:
        """Set a read-only parameter the vehicle keeps itself (MIS_TOTAL)."""
        param = self.param(name)
        if param is not None:
            param.value = float(value)

    @staticmethod
    def assign(param: Param, value: float) -> None:
        """Store `value` in `param` (integers truncated and clamped; read-only ones kept)."""
        if param.name in _READ_ONLY:
            return
        if param.type in _INT_TYPES:
            low, high = _INT_RANGE.get(param.type, (0, 2 ** 32 - 1))
            value = float(min(max(int(value), low), high))  # C cast: toward zero
        param.value = value

    # ---- the wire -----------------------------------------------------------------------

    def to_wire(self, param: Param) -> float:
        """PARAM_VALUE.param_value: the number (ArduPilot), or an int's bits (PX4)."""
        if self.bytewise and param.type in _INT_TYPES:
            return struct.unpack("<f", struct.pack("<i", int(param.value)))[0]
        return float(param.value)

    def from_wire(self, param: Param, value: float, kind: int) -> float | None:
        """A PARAM_SET's value in the parameter's own terms, or None if PX4 would refuse it."""
        if not self.bytewise:
            return value  # ArduPilot casts whatever arrives to the parameter's type
        if (kind in _INT_TYPES) != (param.type in _INT_TYPES):
            return None  # PX4: a type mismatch is refused
        if param.type in _INT_TYPES:
            return float(struct.unpack("<i", struct.pack("<f", value))[0])
        return value


class ParamServer:
    """The vehicle's side of the parameter protocol.

    Parameters
    ----------
    store : ParamStore
    mav : pymavlink MAVLink
        Encodes the answers.
    emit : callable
        Sends one encoded message.
    on_change : callable(name), optional
        Told after a PARAM_SET changed a parameter (the flight rules need no telling:
        they read the parameters live).
    """

    def __init__(self, store: ParamStore, mav: mavlink.MAVLink,
                 emit: Callable[[mavlink.MAVLink_message], None],
                 on_change: Callable[[str], None] | None = None) -> None:
        self.store = store
        self.mav = mav
        self.emit = emit
        self.on_change = on_change
        self._queue: list[int] = []
        self.sets = 0

    def handle(self, msg: mavlink.MAVLink_message) -> None:
        kind = msg.get_type()
        if kind == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                param = self.store.at(msg.param_index)
                if param is not None:
                    self._send(param, msg.param_index)
                return
            param = self.store.param(_name(msg.param_id))
            if param is not None:
                self._send(param, NO_INDEX if not self.store.bytewise
                           else self.store.index(param.name))
        elif kind == "PARAM_REQUEST_LIST":
            self._queue = list(range(len(self.store)))
        elif kind == "PARAM_SET":
            param = self.store.param(_name(msg.param_id))
            if param is None:
                return  # both autopilots stay silent about a name they do not have
            value = self.store.from_wire(param, msg.param_value, msg.param_type)
            if value is not None and param.name not in _READ_ONLY:
                self.store.assign(param, value)
                self.sets += 1
                if self.on_change is not None:
                    self.on_change(param.name)
            self._send(param, NO_INDEX if not self.store.bytewise
                       else self.store.index(param.name))

    def tick(self) -> None:
        """Send the next few PARAM_VALUEs of a PARAM_REQUEST_LIST."""
        batch, self._queue = self._queue[:LIST_PER_TICK], self._queue[LIST_PER_TICK:]
        for index in batch:
            self._send(self.store.at(index), index)

    def _send(self, param: Param, index: int) -> None:
        self.emit(self.mav.param_value_encode(param.name.encode(), self.store.to_wire(param),
                                              param.type, len(self.store), index))


def _name(param_id: str | bytes) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return param_id.split("\x00", 1)[0]


__all__ = ["ParamStore", "ParamServer", "Param", "ARDUPILOT_PARAMS", "PX4_PARAMS", "NO_INDEX"]
