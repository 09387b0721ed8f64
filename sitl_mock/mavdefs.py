"""MAVLink and PX4 numbers the mock vehicles speak: results, commands, modes, frames, masks.

Shared by the state machine (:mod:`sitl_mock.flight`), the PX4 and ArduCopter dialects
(:mod:`sitl_mock.vehicle`, :mod:`sitl_mock.ardupilot`), setpoint decoding
(:mod:`sitl_mock.setpoints`) and what the vehicles report (:mod:`sitl_mock.report`).
"""

from __future__ import annotations

# MAV_RESULT
ACCEPTED = 0
TEMPORARILY_REJECTED = 1
DENIED = 2
UNSUPPORTED = 3
FAILED = 4
IN_PROGRESS = 5

# MAV_CMD
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_SET_HOME = 179
CMD_DO_FLIGHTTERMINATION = 185
CMD_COMPONENT_ARM_DISARM = 400
FORCE_MAGIC = 21196

# MAV_LANDED_STATE
LANDED_UNDEFINED = 0
LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

# HEARTBEAT constants
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4

# MAV_FRAME
FRAME_LOCAL_NED = 1
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
FRAME_BODY_OFFSET_NED = 9

# POSITION_TARGET_TYPEMASK bits (set = ignore)
POS_BITS = 0b111
VEL_BITS = 0b111000
ACC_BITS = 0b111000000
FORCE_BIT = 512
YAW_BIT = 1024
YAW_RATE_BIT = 2048

#: Setpoints beyond these magnitudes are refused as garbage (PX4 would saturate them).
POS_LIMIT = 1.0e5  # m
VEL_LIMIT = 100.0  # m/s
ACC_LIMIT = 100.0  # m/s^2
YAW_RATE_LIMIT = 100.0  # rad/s

#: Ground contact: the airframe (sitl_mock.dynamics) clamps z to exactly 0 on the ground.
GROUND_EPS = 1e-6
#: Speed below which a braking vehicle latches its hold position (m/s).
STOPPED_SPEED = 0.05

#: PX4 main/sub custom modes (px4_custom_mode.h).
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "READY": (4, 1),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
PX4_MODE_BY_CODE = {v: k for k, v in PX4_MODES.items()}
#: Modes a vehicle without RC or mission cannot run: PX4 refuses to switch to them.
PX4_UNAVAILABLE = {"MANUAL", "ALTCTL", "POSCTL", "ACRO", "STABILIZED", "MISSION", "READY"}

# Behaviours (what the vehicle does), shared by the dialects; the mode is what it reports.
HOLD = "hold"
OFFBOARD = "offboard"
TAKEOFF = "takeoff"
LAND = "land"
RTL = "rtl"

# Setpoint outcomes (counted per vehicle).
SP_ACCEPTED = "accepted"
SP_OTHER_TARGET = "other_target"
SP_BAD_FRAME = "bad_frame"
SP_FORCE = "force"
SP_EMPTY = "empty"
SP_NAN = "nan"
SP_HUGE = "huge"
SP_WRONG_MODE = "wrong_mode"
SP_LANDED = "landed"


def px4_custom_mode(main: int, sub: int) -> int:
    """PX4's HEARTBEAT custom_mode word: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)
