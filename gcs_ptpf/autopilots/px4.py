"""PX4 (MAV_AUTOPILOT_PX4 = 12), flown in OFFBOARD.

Handshake: stream setpoints for > 1 s (PX4 refuses OFFBOARD without a stream), arm,
``MAV_CMD_DO_SET_MODE(1, 6, 0)`` (OFFBOARD), confirmed by a heartbeat. With flight.takeoff =
"autopilot": arm, MAV_CMD_NAV_TAKEOFF, climb, then stream and OFFBOARD. Hold is AUTO.LOITER
``(1, 4, 3)``, which holds position and altitude without RC; land is AUTO.LAND ``(1, 4, 6)``.
A heartbeat's ``custom_mode`` packs the main mode in bits 16-23 and the AUTO sub mode in bits
24-31 (px4_custom_mode.h). The offboard-loss timeout is COM_OF_LOSS_T (COM_OBL_RC_ACT says what
PX4 does then). Integer parameters travel bytewise in PARAM_VALUE's float.

Mode numbers and names come from pymavlink (``mavutil.px4_map``); :data:`NAMES_PYMAVLINK_LACKS`
fills what pymavlink 2.4.x does not name (tests/test_autopilots.py holds both to px4_custom_mode.h).
Sources: ../shared/design/mavlink-facts.md (PX4 mavlink_receiver.cpp / commander).
"""

from __future__ import annotations

from functools import cache

from gcs_ptpf.autopilots.base import CUSTOM_MODE_ENABLED, Autopilot, ModeRequest

#: the main mode of the AUTO sub modes
AUTO = 4
#: (main, sub) -> name for what ``mavutil.px4_map`` lacks (sub 0: a main mode)
NAMES_PYMAVLINK_LACKS: dict[tuple[int, int], str] = {
    (4, 0): "AUTO", (9, 0): "SIMPLE", (10, 0): "TERMINATION",
    (4, 1): "READY", (4, 9): "PRECLAND", (4, 10): "VTOL_TAKEOFF",
}  # fmt: skip


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """A heartbeat's ``custom_mode`` for PX4 main mode ``main`` and AUTO sub mode ``sub``."""
    return (main << 16) | (sub << 24)


@cache
def _pymavlink_modes() -> dict[str, tuple[int, int]]:
    """pymavlink's PX4 modes: name -> (main, sub)."""
    from pymavlink import mavutil

    return {name: (int(main), int(sub)) for name, (_base, main, sub) in mavutil.px4_map.items()}


@cache
def main_modes() -> dict[int, str]:
    """Main mode number (bits 16-23) -> name."""
    out = {main: n for (main, sub), n in NAMES_PYMAVLINK_LACKS.items() if sub == 0}
    out.update({main: n for n, (main, _sub) in _pymavlink_modes().items() if main != AUTO})
    return dict(sorted(out.items()))


@cache
def auto_sub_modes() -> dict[int, str]:
    """AUTO sub mode number (bits 24-31) -> name (named alone: ``LOITER``, ``MISSION``)."""
    out = {sub: n for (main, sub), n in NAMES_PYMAVLINK_LACKS.items() if main == AUTO and sub}
    out.update({sub: n for n, (main, sub) in _pymavlink_modes().items() if main == AUTO})
    return dict(sorted(out.items()))


def px4_mode_name(custom_mode: int) -> str:
    """PX4 mode from ``custom_mode``: main mode in bits 16-23, AUTO sub mode in bits 24-31.

    AUTO sub modes are named alone (``LOITER``, ``MISSION``), as pymavlink and MAVProxy do.
    """
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main == AUTO:
        return auto_sub_modes().get(sub, f"AUTO({sub})")
    return main_modes().get(main, f"Mode({custom_mode})")


def _request(label: str, pymavlink_name: str) -> ModeRequest:
    main, sub = _pymavlink_modes()[pymavlink_name]
    return ModeRequest(label, (CUSTOM_MODE_ENABLED, float(main), float(sub)), px4_custom_mode(main, sub))


class Px4(Autopilot):
    mav_autopilot = 12
    name = "px4"
    label = "PX4"
    start_summary = "stream setpoints, arm, OFFBOARD"
    stall_params = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT")
    # "ready" too: PX4 leaves OFFBOARD if the stream stops while the others finish their handshake
    streams_during = frozenset({"stream", "arm", "mode", "confirm", "ready"})
    params_bytewise = True

    def mode_name(self, mav_type: int, base_mode: int, custom_mode: int) -> str:
        # PX4 v1.12+: the custom mode says the mode whatever base_mode's flags (pymavlink #793)
        return px4_mode_name(custom_mode)

    def mode(self, label: str) -> ModeRequest:
        """OFFBOARD, HOLD (AUTO.LOITER), LAND or TAKEOFF as a request."""
        return _request(label, {"HOLD": "LOITER"}.get(label, label))

    def control_mode(self) -> ModeRequest:
        return self.mode("OFFBOARD")

    def hold_modes(self, hold: str = "position") -> tuple[ModeRequest, ...]:
        return (self.mode("HOLD"),)  # AUTO.LOITER holds position and altitude without RC

    def land_mode(self) -> ModeRequest:
        return self.mode("LAND")

    def is_active(self, custom_mode: int, mode: ModeRequest) -> bool:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        want_main, want_sub = (mode.custom_mode >> 16) & 0xFF, (mode.custom_mode >> 24) & 0xFF
        return main == want_main and (want_main != AUTO or sub == want_sub)

    def start_steps(self, autopilot_takeoff: bool) -> tuple[str, ...]:
        if autopilot_takeoff:
            return ("arm", "takeoff", "climb", "stream", "mode", "confirm")
        return ("stream", "arm", "mode", "confirm")
