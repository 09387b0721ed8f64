"""What differs between PX4 and ArduPilot Copter for this bridge, in one place.

PX4 (offboard): stream setpoints for > 1 s, arm, ``MAV_CMD_DO_SET_MODE(1, 6, 0)`` (OFFBOARD);
Hold is ``(1, 4, 3)`` (AUTO.LOITER), Land ``(1, 4, 6)``. Heartbeat ``custom_mode`` packs the main
mode in bits 16-23 and the AUTO sub mode in bits 24-31.

ArduPilot Copter (guided): ``MAV_CMD_DO_SET_MODE(1, 4)`` (GUIDED), arm, ``MAV_CMD_NAV_TAKEOFF``
(param7 = altitude): acceleration targets are ignored while landed; then accel setpoints. Stop with
BRAKE (17), which holds position and altitude (then LOITER (5) only with flight.hold = "loiter":
LOITER follows the pilot's throttle and descends without RC); land with LAND (9). Heartbeat
``custom_mode`` is the mode number.

Sources: ../shared/design/mavlink-facts.md (PX4 mavlink_receiver.cpp / commander, ArduPilot
GCS_MAVLink_Copter.cpp / mode_guided.cpp, MAVLink common.xml).
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512

MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
                    4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}

MSG_LOCAL_POSITION_NED = 32
MSG_GPS_GLOBAL_ORIGIN = 49
MSG_HOME_POSITION = 242
MSG_ADSB_VEHICLE = 246

CUSTOM_MODE_ENABLED = 1.0


@dataclass(frozen=True)
class ModeRequest:
    """A mode to ask for: DO_SET_MODE params and how to recognise it in a heartbeat."""

    name: str
    params: tuple[float, ...]
    custom_mode: int  # the heartbeat's custom_mode once it is active


class Px4:
    name = "px4"
    OFFBOARD = ModeRequest("OFFBOARD", (CUSTOM_MODE_ENABLED, 6.0, 0.0), 6 << 16)
    HOLD = ModeRequest("HOLD", (CUSTOM_MODE_ENABLED, 4.0, 3.0), (4 << 16) | (3 << 24))
    LAND = ModeRequest("LAND", (CUSTOM_MODE_ENABLED, 4.0, 6.0), (4 << 16) | (6 << 24))
    TAKEOFF = ModeRequest("TAKEOFF", (CUSTOM_MODE_ENABLED, 4.0, 2.0), (4 << 16) | (2 << 24))
    needs_stream_before_mode = True
    needs_takeoff = False

    @staticmethod
    def active(custom_mode: int, mode: ModeRequest) -> bool:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        want_main, want_sub = (mode.custom_mode >> 16) & 0xFF, (mode.custom_mode >> 24) & 0xFF
        return main == want_main and (want_main != 4 or sub == want_sub)

    @classmethod
    def control_mode(cls) -> ModeRequest:
        return cls.OFFBOARD

    @classmethod
    def stop_modes(cls, hold: str = "position") -> tuple[ModeRequest, ...]:
        return (cls.HOLD,)  # AUTO.LOITER holds position and altitude without RC


class ArduCopter:
    name = "ardupilot"
    GUIDED = ModeRequest("GUIDED", (CUSTOM_MODE_ENABLED, 4.0), 4)
    LOITER = ModeRequest("LOITER", (CUSTOM_MODE_ENABLED, 5.0), 5)
    BRAKE = ModeRequest("BRAKE", (CUSTOM_MODE_ENABLED, 17.0), 17)
    LAND = ModeRequest("LAND", (CUSTOM_MODE_ENABLED, 9.0), 9)
    needs_stream_before_mode = False
    needs_takeoff = True

    @staticmethod
    def active(custom_mode: int, mode: ModeRequest) -> bool:
        return custom_mode == mode.custom_mode

    @classmethod
    def control_mode(cls) -> ModeRequest:
        return cls.GUIDED

    @classmethod
    def stop_modes(cls, hold: str = "position") -> tuple[ModeRequest, ...]:
        # BRAKE stops at once and holds position *and altitude* for as long as it stays in
        # BRAKE (entered from a ground station it has no timeout). LOITER takes its climb rate
        # from the pilot's throttle: without RC (or with the stick low) it descends and lands
        # (measured: 2.75 m in 2.8 s), so only when asked (flight.hold = "loiter").
        return (cls.BRAKE, cls.LOITER) if hold == "loiter" else (cls.BRAKE,)


def profile(name: str) -> type[Px4] | type[ArduCopter]:
    if name == "px4":
        return Px4
    if name == "ardupilot":
        return ArduCopter
    raise ValueError(f"unsupported autopilot {name!r}: this bridge flies PX4 and ArduPilot Copter")
