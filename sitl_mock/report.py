"""What a mock vehicle reports about itself: HEARTBEAT fields, landed state, target echo.

The telemetry side of a vehicle, apart from its state machine (:mod:`sitl_mock.flight`): the
swarm's encoders (:mod:`sitl_mock.telemetry`) call these to fill HEARTBEAT, EXTENDED_SYS_STATE,
POSITION_TARGET_LOCAL_NED, AUTOPILOT_VERSION and ``time_boot_ms``. PX4's values here; the
ArduCopter dialect (:mod:`sitl_mock.ardupilot`) overrides them.
"""

from __future__ import annotations

from sitl_mock.flight import FlightLogic
from sitl_mock.mavdefs import (
    LAND,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    MAV_AUTOPILOT_PX4,
    MAV_MODE_FLAG_AUTO_ENABLED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_GUIDED_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_MODE_FLAG_STABILIZE_ENABLED,
    MAV_STATE_ACTIVE,
    MAV_STATE_STANDBY,
    MAV_TYPE_QUADROTOR,
    OFFBOARD,
    POS_BITS,
    PX4_MODES,
    RTL,
    TAKEOFF,
    VEL_BITS,
    YAW_RATE_BIT,
    px4_custom_mode,
)
from sitl_mock.setpoints import Kin


class Px4Reporting(FlightLogic):
    """PX4's reports of a vehicle's state (HEARTBEAT, landed state, target echo, version)."""

    autopilot_type = MAV_AUTOPILOT_PX4
    mav_type = MAV_TYPE_QUADROTOR

    def custom_mode(self) -> int:
        return px4_custom_mode(*PX4_MODES[self.mode])

    def base_mode(self) -> int:
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode in ("HOLD", "TAKEOFF", "LAND", "RTL", "MISSION", "READY"):
            base |= MAV_MODE_FLAG_AUTO_ENABLED | MAV_MODE_FLAG_GUIDED_ENABLED
        elif self.mode == "OFFBOARD":
            base |= MAV_MODE_FLAG_GUIDED_ENABLED
        base |= MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def system_status(self) -> int:
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    def landed_state(self) -> int:
        on_ground = bool(self.watch.on_ground[self.index])
        if on_ground and self.phase != "climb":
            return LANDED_ON_GROUND
        if self.behaviour == TAKEOFF and self.phase == "climb":
            return LANDED_TAKEOFF
        if self.behaviour in (LAND, RTL) and self.phase == "descend":
            return LANDED_LANDING
        return LANDED_IN_AIR

    def capabilities(self) -> int:
        """AUTOPILOT_VERSION.capabilities: MISSION_FLOAT|MISSION_INT|COMMAND_INT|PARAM_ENCODE_
        BYTEWISE|SET_POSITION_TARGET_LOCAL_NED|SET_ATTITUDE_TARGET|FLIGHT_TERMINATION|MAVLINK2."""
        return 1 | 4 | 8 | 16 | 64 | 128 | 2048 | 8192

    def flight_sw_version(self) -> int:
        """PX4 v1.15.0, release build (FIRMWARE_VERSION_TYPE_OFFICIAL = 255)."""
        return (1 << 24) | (15 << 16) | (0 << 8) | 255

    def time_boot_ms(self, t: float) -> int:
        return int((t - self.boot_time) * 1000.0) & 0xFFFFFFFF

    def echoes_target(self) -> bool:
        """Whether POSITION_TARGET_LOCAL_NED is streamed now (PX4: always)."""
        return True

    def target_echo(self, kin: Kin) -> tuple[int, tuple[float, ...]]:
        """(type_mask, (x y z vx vy vz afx afy afz yaw yaw_rate)): the active target, local NED."""
        sp = self.setpoint
        if self.behaviour == OFFBOARD and sp is not None:
            vals = (*sp.pos, *sp.vel, *sp.acc, sp.yaw, sp.yaw_rate)
            return sp.type_mask, tuple(0.0 if v != v else v for v in vals)
        c = self.ctl
        i = self.index
        mask = YAW_RATE_BIT
        if c.pos_mask[i].any():
            pos = tuple(0.0 if not m else v for m, v in zip(
                (c.pos_mask[i, 1], c.pos_mask[i, 0], c.pos_mask[i, 2]),
                self.local_from_world(c.pos[i]), strict=True))
        else:
            pos = (0.0, 0.0, 0.0)
            mask |= POS_BITS
        if not c.vel_mask[i].any():
            mask |= VEL_BITS
        vel = (float(c.vel[i, 1]), float(c.vel[i, 0]), float(-c.vel[i, 2]))
        acc = (float(c.acc[i, 1]), float(c.acc[i, 0]), float(-c.acc[i, 2]))
        return mask, (*pos, *vel, *acc, kin.yaw, 0.0)
