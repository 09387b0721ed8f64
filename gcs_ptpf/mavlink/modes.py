"""Flight-mode names and arming state from HEARTBEAT fields (PX4 and ArduPilot)."""

from __future__ import annotations

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 0x01
MAV_MODE_FLAG_SAFETY_ARMED = 0x80

#: ArduCopter ``custom_mode`` numbers (ArduCopter/mode.h).
ARDUCOPTER_MODES: dict[int, str] = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE",
    16: "POSHOLD", 17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS",
    21: "SMART_RTL", 22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID",
    26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE",
}  # fmt: skip
#: MAV_TYPE values flown by ArduCopter: quad, coaxial, heli, hexa, octo, tri, dodeca, deca.
COPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})
#: PX4 ``custom_mode`` byte 2 (main mode), px4_custom_mode.h.
PX4_MAIN_MODES: dict[int, str] = {
    1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
    7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION",
}  # fmt: skip
#: PX4 ``custom_mode`` byte 3 (sub mode) when the main mode is AUTO.
PX4_AUTO_SUB_MODES: dict[int, str] = {
    1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 7: "RTGS",
    8: "FOLLOWME", 9: "PRECLAND", 10: "VTOL_TAKEOFF",
}  # fmt: skip


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode from ``custom_mode``: main mode in bits 16-23, AUTO sub mode in bits 24-31.

    AUTO sub modes are named alone (``LOITER``, ``MISSION``), as pymavlink and MAVProxy do.
    """
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main == 4:
        return PX4_AUTO_SUB_MODES.get(sub, f"AUTO({sub})")
    return PX4_MAIN_MODES.get(main, f"Mode({custom_mode})")


def ardupilot_mode_name(mav_type: int, custom_mode: int) -> str:
    """ArduPilot mode: ArduCopter's table for copters, pymavlink's tables for other vehicles."""
    if mav_type in COPTER_TYPES:
        return ARDUCOPTER_MODES.get(custom_mode, f"Mode({custom_mode})")
    from pymavlink import mavutil

    table = mavutil.mode_mapping_bynumber(mav_type) or {}
    return table.get(custom_mode, f"Mode({custom_mode})")


def mode_name(autopilot: int, mav_type: int, base_mode: int, custom_mode: int) -> str:
    """A readable mode name from the four HEARTBEAT fields that define it."""
    if autopilot == MAV_AUTOPILOT_PX4:
        return px4_mode_name(custom_mode)
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"Mode(0x{base_mode:02x})"
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ardupilot_mode_name(mav_type, custom_mode)
    return f"Mode({custom_mode})"


def is_armed(base_mode: int) -> bool:
    return bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
