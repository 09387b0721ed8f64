"""Flight-mode names and arming state from HEARTBEAT fields.

Each autopilot names its own modes (:meth:`gcs_ptpf.autopilots.base.Autopilot.mode_name`, with
pymavlink's tables); :func:`mode_name` asks the one the heartbeat's ``autopilot`` field names. The
table names below (``ARDUCOPTER_MODES``, ``PX4_MAIN_MODES``, ``PX4_AUTO_SUB_MODES``) are read
from pymavlink on first access (loading it costs ~0.4 s, which a tlog reader need not pay).
"""

from __future__ import annotations

from typing import Any

from gcs_ptpf.autopilots import ARDUPILOT, PX4, generic_mode_name, lookup
from gcs_ptpf.autopilots.ardupilot import COPTER_TYPES, ardupilot_mode_name
from gcs_ptpf.autopilots.px4 import px4_mode_name

MAV_AUTOPILOT_ARDUPILOTMEGA = ARDUPILOT.mav_autopilot  # 3
MAV_AUTOPILOT_PX4 = PX4.mav_autopilot  # 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 0x01
MAV_MODE_FLAG_SAFETY_ARMED = 0x80


def __getattr__(name: str) -> Any:  # the tables, from pymavlink, on first use
    from gcs_ptpf.autopilots import ardupilot, px4

    tables = {"ARDUCOPTER_MODES": ardupilot.copter_modes, "PX4_MAIN_MODES": px4.main_modes,
              "PX4_AUTO_SUB_MODES": px4.auto_sub_modes}
    if name in tables:
        return tables[name]()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def mode_name(autopilot: int, mav_type: int, base_mode: int, custom_mode: int) -> str:
    """A readable mode name from the four HEARTBEAT fields that define it."""
    ap = lookup(autopilot)
    if ap is not None:
        return ap.mode_name(mav_type, base_mode, custom_mode)
    return generic_mode_name(base_mode, custom_mode)


def is_armed(base_mode: int) -> bool:
    return bool(base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


__all__ = [
    "COPTER_TYPES", "MAV_AUTOPILOT_ARDUPILOTMEGA", "MAV_AUTOPILOT_PX4", "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED",
    "MAV_MODE_FLAG_SAFETY_ARMED", "ardupilot_mode_name", "is_armed", "mode_name", "px4_mode_name",
]
