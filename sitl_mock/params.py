"""A vehicle's parameter table: the few parameters the mock acts on, served over MAVLink.

The table is small on purpose: enough that QGroundControl and MAVProxy finish their parameter
download and that a ground station can read or change the ones the mock honours (offboard loss
timeout and action, takeoff altitude, auto-disarm delays ...). Values are floats internally;
``kind`` is the MAV_PARAM_TYPE on the wire. PX4 sends integer parameters bytewise (the int32 bits
reinterpreted as a float, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); ArduPilot casts them
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST). :meth:`ParamTable.encode` / :meth:`decode` do both.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
_F = struct.Struct("<f")
_I = struct.Struct("<i")


@dataclass
class Param:
    name: str
    value: float
    kind: int  # MAV_PARAM_TYPE


class ParamTable:
    """Ordered parameters with MAVLink encoding; ``on_change(name, value)`` fires on every set."""

    def __init__(self, params: list[Param], bytewise: bool) -> None:
        self._params = {p.name: p for p in params}
        self._order = [p.name for p in params]
        self.bytewise = bytewise
        self.on_change: Callable[[str, float], None] | None = None

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def __iter__(self) -> Iterator[Param]:
        return (self._params[n] for n in self._order)

    def __getitem__(self, name: str) -> float:
        return self._params[name].value

    def get(self, name: str, default: float = math.nan) -> float:
        p = self._params.get(name)
        return default if p is None else p.value

    def index(self, name: str) -> int:
        return self._order.index(name)

    def by_index(self, index: int) -> Param | None:
        if 0 <= index < len(self._order):
            return self._params[self._order[index]]
        return None

    def lookup(self, name: str) -> Param | None:
        return self._params.get(name)

    def set(self, name: str, value: float) -> bool:
        """Set a known parameter (integers are rounded). False if the name is unknown or NaN."""
        p = self._params.get(name)
        if p is None or not math.isfinite(value):
            return False
        p.value = float(round(value)) if p.kind == MAV_PARAM_TYPE_INT32 else float(value)
        if self.on_change is not None:
            self.on_change(name, p.value)
        return True

    def encode(self, p: Param) -> float:
        """The float that goes into PARAM_VALUE.param_value for ``p``."""
        if p.kind == MAV_PARAM_TYPE_INT32 and self.bytewise:
            return _F.unpack(_I.pack(int(p.value)))[0]
        return p.value

    def decode(self, name: str, wire_value: float, wire_kind: int) -> float:
        """The value a PARAM_SET carries, undoing bytewise integer encoding where used."""
        p = self._params.get(name)
        kind = p.kind if p is not None else wire_kind
        if kind == MAV_PARAM_TYPE_INT32 and self.bytewise and wire_kind == MAV_PARAM_TYPE_INT32:
            return float(_I.unpack(_F.pack(wire_value))[0])
        return float(wire_value)


def px4_params(sysid: int) -> ParamTable:
    """PX4 parameters the mock honours, with PX4 v1.14-1.16 defaults except where noted."""
    i, f = MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32
    return ParamTable(
        [
            Param("MAV_SYS_ID", sysid, i),
            Param("MAV_TYPE", 2, i),
            Param("SYS_AUTOSTART", 10015, i),  # iris SITL airframe
            Param("COM_OF_LOSS_T", 1.0, f),
            # PX4's default is 0 (Position mode), which needs RC sticks; without RC it ends in
            # a hold anyway. The mock defaults to 5 (Hold), which is what a SITL user sets.
            Param("COM_OBL_RC_ACT", 5, i),
            Param("COM_FAIL_ACT_T", 5.0, f),
            Param("COM_DISARM_LAND", 2.0, f),
            Param("COM_DISARM_PRFLT", 10.0, f),
            Param("COM_RC_IN_MODE", 1, i),
            Param("NAV_DLL_ACT", 0, i),
            Param("NAV_RCL_ACT", 2, i),
            Param("MIS_TAKEOFF_ALT", 2.5, f),
            Param("MPC_TKO_SPEED", 1.5, f),
            Param("MPC_LAND_SPEED", 0.7, f),
            Param("MPC_XY_VEL_MAX", 12.0, f),
            Param("MPC_XY_CRUISE", 5.0, f),
            Param("MPC_Z_VEL_MAX_UP", 3.0, f),
            Param("MPC_Z_VEL_MAX_DN", 1.5, f),
            Param("RTL_RETURN_ALT", 60.0, f),
        ],
        bytewise=True,
    )


def ardupilot_params(sysid: int) -> ParamTable:
    """ArduCopter parameters the mock honours, with ArduCopter 4.x defaults."""
    i, f = MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32
    return ParamTable(
        [
            Param("SYSID_THISMAV", sysid, i),
            Param("FRAME_CLASS", 1, i),
            Param("GUID_TIMEOUT", 3.0, f),
            Param("DISARM_DELAY", 10, i),
            Param("FS_GCS_ENABLE", 0, i),
            Param("LAND_SPEED", 50, i),  # cm/s
            Param("PILOT_SPEED_UP", 250, i),  # cm/s (user takeoff climb rate)
            Param("PILOT_SPEED_DN", 0, i),  # cm/s; 0 = PILOT_SPEED_UP (LOITER's low-throttle descent)
            Param("WPNAV_SPEED", 1000.0, f),  # cm/s
            Param("WPNAV_SPEED_UP", 250.0, f),  # cm/s
            Param("WPNAV_SPEED_DN", 150.0, f),  # cm/s
            Param("RTL_ALT", 1500, i),  # cm
            Param("ARMING_CHECK", 1, i),
        ],
        bytewise=False,
    )
