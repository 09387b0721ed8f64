"""MAVLink command and message ids the live loop sends, from pymavlink's dialect.

What differs between autopilots (modes, handshake, hold, land, failsafe parameters) lives in
:mod:`gcs_ptpf.autopilots`, one module per autopilot behind one interface; the names below
(``ModeRequest``, ``Px4``, ``ArduCopter``, ``profile``) are kept for code that imported them here.
"""

from __future__ import annotations

# (importing this module runs gcs_ptpf.mavlink first: MAVLink 2 is selected before pymavlink loads)
from pymavlink.dialects.v20 import ardupilotmega as _dialect

from gcs_ptpf.autopilots import ArduCopter, Autopilot, ModeRequest, Px4, by_name
from gcs_ptpf.autopilots.base import CUSTOM_MODE_ENABLED

MAV_CMD_NAV_LAND: int = _dialect.MAV_CMD_NAV_LAND  # 21
MAV_CMD_NAV_TAKEOFF: int = _dialect.MAV_CMD_NAV_TAKEOFF  # 22
MAV_CMD_DO_SET_MODE: int = _dialect.MAV_CMD_DO_SET_MODE  # 176
MAV_CMD_COMPONENT_ARM_DISARM: int = _dialect.MAV_CMD_COMPONENT_ARM_DISARM  # 400
MAV_CMD_SET_MESSAGE_INTERVAL: int = _dialect.MAV_CMD_SET_MESSAGE_INTERVAL  # 511
MAV_CMD_REQUEST_MESSAGE: int = _dialect.MAV_CMD_REQUEST_MESSAGE  # 512

#: MAV_RESULT number -> name without its prefix ("ACCEPTED", "DENIED" ...). pymavlink 2.4.50's
#: ardupilotmega lacks CANCELLED (6, common.xml): filled in where the dialect has no entry.
MAV_RESULT_NAMES: dict[int, str] = {6: "CANCELLED"} | {
    k: e.name.removeprefix("MAV_RESULT_") for k, e in _dialect.enums["MAV_RESULT"].items()
    if not e.name.endswith("_ENUM_END")}

MSG_LOCAL_POSITION_NED: int = _dialect.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # 32
MSG_GPS_GLOBAL_ORIGIN: int = _dialect.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN  # 49
MSG_HOME_POSITION: int = _dialect.MAVLINK_MSG_ID_HOME_POSITION  # 242
MSG_ADSB_VEHICLE: int = _dialect.MAVLINK_MSG_ID_ADSB_VEHICLE  # 246


def profile(name: str) -> Autopilot:
    """The registered autopilot called ``name``; a one-line ValueError names the choices."""
    return by_name(name)


__all__ = [
    "CUSTOM_MODE_ENABLED", "MAV_CMD_COMPONENT_ARM_DISARM", "MAV_CMD_DO_SET_MODE", "MAV_CMD_NAV_LAND",
    "MAV_CMD_NAV_TAKEOFF", "MAV_CMD_REQUEST_MESSAGE", "MAV_CMD_SET_MESSAGE_INTERVAL",
    "MAV_RESULT_NAMES", "MSG_ADSB_VEHICLE", "MSG_GPS_GLOBAL_ORIGIN", "MSG_HOME_POSITION",
    "MSG_LOCAL_POSITION_NED", "ArduCopter", "ModeRequest", "Px4", "profile",
]
