"""ArduPilot Copter (MAV_AUTOPILOT_ARDUPILOTMEGA = 3), flown in GUIDED.

Handshake: ``MAV_CMD_DO_SET_MODE(1, 4)`` (GUIDED), confirmed by a heartbeat, arm,
``MAV_CMD_NAV_TAKEOFF`` (param7 = altitude) and climb: acceleration targets are ignored while
landed, so it always takes off first. Stop with BRAKE (17), which holds position and altitude
(then LOITER (5) only with flight.hold = "loiter": LOITER follows the pilot's throttle and
descends without RC); land with LAND (9). A heartbeat's ``custom_mode`` is the mode number. The
offboard-loss timeout is GUID_TIMEOUT. Parameters travel as the number cast to float.

Mode numbers and names are pymavlink's (``mavutil.mode_mapping_acm`` for copters,
``mode_mapping_bynumber`` for other vehicles). Sources: ../shared/design/mavlink-facts.md
(ArduPilot GCS_MAVLink_Copter.cpp / mode_guided.cpp).
"""

from __future__ import annotations

from functools import cache

from gcs_ptpf.autopilots.base import CUSTOM_MODE_ENABLED, Autopilot, ModeRequest, generic_mode_name

#: MAV_TYPE values flown by ArduCopter: quad, coaxial, heli, hexa, octo, tri, dodeca, deca
COPTER_TYPES = frozenset({2, 3, 4, 13, 14, 15, 29, 35})


@cache
def copter_modes() -> dict[int, str]:
    """ArduCopter ``custom_mode`` number -> name (pymavlink's ``mode_mapping_acm``)."""
    from pymavlink import mavutil

    return dict(mavutil.mode_mapping_acm)


def ardupilot_mode_name(mav_type: int, custom_mode: int) -> str:
    """ArduPilot mode: ArduCopter's table for copters, pymavlink's tables for other vehicles."""
    if mav_type in COPTER_TYPES:
        return copter_modes().get(custom_mode, f"Mode({custom_mode})")
    from pymavlink import mavutil

    table = mavutil.mode_mapping_bynumber(mav_type) or {}
    return table.get(custom_mode, f"Mode({custom_mode})")


@cache
def _request(name: str) -> ModeRequest:
    number = {v: k for k, v in copter_modes().items()}[name]
    return ModeRequest(name, (CUSTOM_MODE_ENABLED, float(number)), number)


class ArduCopter(Autopilot):
    mav_autopilot = 3
    name = "ardupilot"
    label = "ArduPilot"
    start_summary = "GUIDED, arm, take-off"
    stall_params = ("GUID_TIMEOUT",)

    def mode_name(self, mav_type: int, base_mode: int, custom_mode: int) -> str:
        if not base_mode & 0x01:  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            return generic_mode_name(base_mode, custom_mode)
        return ardupilot_mode_name(mav_type, custom_mode)

    def mode(self, name: str) -> ModeRequest:
        """A Copter mode by pymavlink's name (GUIDED, BRAKE, LOITER, LAND ...) as a request."""
        return _request(name)

    def control_mode(self) -> ModeRequest:
        return self.mode("GUIDED")

    def hold_modes(self, hold: str = "position") -> tuple[ModeRequest, ...]:
        # BRAKE stops at once and holds position *and altitude* for as long as it stays in
        # BRAKE (entered from a ground station it has no timeout). LOITER takes its climb rate
        # from the pilot's throttle: without RC (or with the stick low) it descends and lands
        # (measured: 2.75 m in 2.8 s), so only when asked (flight.hold = "loiter").
        return (self.mode("BRAKE"), self.mode("LOITER")) if hold == "loiter" else (self.mode("BRAKE"),)

    def land_mode(self) -> ModeRequest:
        return self.mode("LAND")

    def start_steps(self, autopilot_takeoff: bool) -> tuple[str, ...]:
        # acceleration targets are ignored on the ground: it always takes off itself
        return ("mode", "confirm", "arm", "takeoff", "climb")
