"""ArduPilot Copter's dialect: the same physics and behaviours, ArduCopter's rules on the wire.

Differences from the PX4 vehicle (after ``ArduCopter/GCS_Mavlink.cpp``, ``mode_guided.cpp``,
``mode.cpp``, ArduCopter 4.x):

- HEARTBEAT: MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = the plain mode number (STABILIZE 0,
  ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9, POSHOLD 16, BRAKE 17); boots in
  STABILIZE. Mode changes by SET_MODE (acked with command 11) or DO_SET_MODE (param2 = number);
  a mode it cannot enter gets MAV_RESULT_FAILED. Parameters are sent C-cast, not bytewise.
- SET_POSITION_TARGET_LOCAL_NED is used only in GUIDED (elsewhere silently ignored, never
  acked), in frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED. A mask group counts
  as ignored if any of its bits is set; the combinations pos, vel, accel, pos+vel, vel+accel,
  pos+vel+accel are used, any other stops the vehicle (it holds where it is).
- Targets are ignored while landed: GUIDED needs arm, then MAV_CMD_NAV_TAKEOFF (param7 =
  altitude above home, m), then setpoints. Takeoff keeps the mode (GUIDED) and climbs at
  WPNAV_SPEED_UP; a setpoint arriving in the air takes over from the takeoff.
- GUID_TIMEOUT (3 s): a velocity/acceleration target not refreshed in time is zeroed and the
  vehicle brakes and holds, still in GUIDED. No offboard-loss failsafe (FS_GCS_ENABLE = 0).
- LOITER, ALT_HOLD and POSHOLD take their climb rate from the pilot's throttle. There is no RC
  here, which ArduCopter reads as throttle low (``get_pilot_desired_climb_rate`` at zero
  throttle): the vehicle brakes, holds its horizontal position and descends at PILOT_SPEED_DN
  (0: PILOT_SPEED_UP), lands and disarms after DISARM_DELAY. BRAKE (and STABILIZE, which has no
  pilot here) brakes and holds position and altitude.
  LAND descends at LAND_SPEED and disarms on touchdown; RTL climbs to RTL_ALT, returns, lands.
  Arming is refused in RTL, LAND, BRAKE and AUTO; auto-disarm DISARM_DELAY after arming without
  takeoff or after touching down in a non-landing mode. Refusals answer MAV_RESULT_FAILED.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from sitl_mock.mavdefs import (
    ACC_BITS,
    ACC_LIMIT,
    ACCEPTED,
    FAILED,
    FRAME_BODY_NED,
    FRAME_BODY_OFFSET_NED,
    FRAME_LOCAL_NED,
    FRAME_LOCAL_OFFSET_NED,
    HOLD,
    LAND,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_GUIDED_ENABLED,
    MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_MODE_FLAG_STABILIZE_ENABLED,
    OFFBOARD,
    POS_BITS,
    POS_LIMIT,
    RTL,
    SP_ACCEPTED,
    SP_BAD_FRAME,
    SP_LANDED,
    SP_OTHER_TARGET,
    SP_WRONG_MODE,
    STOPPED_SPEED,
    TAKEOFF,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
    VEL_BITS,
    VEL_LIMIT,
    YAW_BIT,
    YAW_RATE_BIT,
)
from sitl_mock.params import ParamTable, ardupilot_params
from sitl_mock.setpoints import Kin, Setpoint, finite_within
from sitl_mock.vehicle import MockVehicle
from sitl_mock.wire import SetpointFields

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAVLINK_MSG_ID_SET_MODE = 11
FORCE_ARM_MAGIC = 2989
FORCE_DISARM_MAGIC = 21196

#: ArduCopter mode numbers (``mode.h``).
AP_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
}
AP_MODE_BY_NUMBER = {v: k for k, v in AP_MODES.items()}
#: Modes the mock can enter, and the behaviour each one has.
AP_BEHAVIOUR = {
    "STABILIZE": HOLD, "ALT_HOLD": HOLD, "LOITER": HOLD, "POSHOLD": HOLD, "BRAKE": HOLD,
    "GUIDED": OFFBOARD, "LAND": LAND, "RTL": RTL,
}
AP_ARMABLE = {"STABILIZE", "ALT_HOLD", "LOITER", "POSHOLD", "GUIDED"}
AP_USER_TAKEOFF = {"GUIDED", "LOITER", "ALT_HOLD", "POSHOLD"}
AP_GUIDED_FLAG_MODES = {"GUIDED", "LOITER", "RTL", "BRAKE", "POSHOLD", "AUTO"}
#: Modes whose climb rate is the pilot's throttle (no RC: throttle low, so they descend).
AP_PILOT_THROTTLE = {"LOITER", "ALT_HOLD", "POSHOLD"}

SP_UNSUPPORTED_MASK = "unsupported_mask"


class ArduCopterVehicle(MockVehicle):
    """A mock vehicle speaking ArduCopter's dialect (see the module docstring)."""

    dialect = "ardupilot"
    autopilot_type = MAV_AUTOPILOT_ARDUPILOTMEGA

    def make_params(self) -> ParamTable:
        return ardupilot_params(self.sysid)

    def default_mode(self) -> str:
        return "STABILIZE"

    def hold_mode(self) -> str:
        # An air start hovers where the mission put it: BRAKE holds position and altitude
        # (LOITER would descend: without RC its throttle is low).
        return "BRAKE"

    # --- reporting ----------------------------------------------------------------------------

    def custom_mode(self) -> int:
        return AP_MODES[self.mode]

    def base_mode(self) -> int:
        base = (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED
                | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
        if self.mode in AP_GUIDED_FLAG_MODES:
            base |= MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            base |= MAV_MODE_FLAG_SAFETY_ARMED
        return base

    def capabilities(self) -> int:
        # MISSION_FLOAT|MISSION_INT|COMMAND_INT|SET_ATTITUDE_TARGET|SET_POSITION_TARGET_LOCAL_NED
        # |SET_POSITION_TARGET_GLOBAL_INT|FLIGHT_TERMINATION|MAVLINK2|PARAM_ENCODE_C_CAST
        return 1 | 4 | 8 | 64 | 128 | 256 | 2048 | 8192 | 131072

    def flight_sw_version(self) -> int:
        """ArduCopter 4.5.7, release build."""
        return (4 << 24) | (5 << 16) | (7 << 8) | 255

    def echoes_target(self) -> bool:
        return self.mode == "GUIDED"

    # --- speeds and delays --------------------------------------------------------------------

    def vel_xy_max(self) -> float:
        return self.params.get("WPNAV_SPEED", 1000.0) / 100.0

    def vel_up_max(self) -> float:
        return self.params.get("WPNAV_SPEED_UP", 250.0) / 100.0

    def vel_dn_max(self) -> float:
        return self.params.get("WPNAV_SPEED_DN", 150.0) / 100.0

    def takeoff_speed(self) -> float:
        key = "WPNAV_SPEED_UP" if self.mode == "GUIDED" else "PILOT_SPEED_UP"
        return self.params.get(key, 250.0) / 100.0

    def land_speed(self) -> float:
        return self.params.get("LAND_SPEED", 50.0) / 100.0

    def cruise_speed(self) -> float:
        return self.params.get("WPNAV_SPEED", 1000.0) / 100.0

    def rtl_altitude(self) -> float:
        return self.params.get("RTL_ALT", 1500.0) / 100.0

    def disarm_land_delay(self) -> float:
        if self.behaviour in (LAND, RTL):
            return 0.0  # LAND/RTL disarm as soon as the landing detector says landed
        return self.params.get("DISARM_DELAY", 10.0)

    def disarm_preflight_delay(self) -> float:
        return self.params.get("DISARM_DELAY", 10.0)

    def _loss_timeout(self) -> float:
        return max(0.0, self.params.get("GUID_TIMEOUT", 3.0))

    def _timeout_applies(self) -> bool:
        # GUID_TIMEOUT zeroes velocity/acceleration targets; a position-only target stays.
        sp = self.setpoint
        if sp is None or self.mode != "GUIDED" or self.behaviour != OFFBOARD:
            return False
        return not all(math.isnan(v) for v in (*sp.vel, *sp.acc))

    def _after_disarm(self) -> None:
        # ArduPilot stays in its mode after a disarm (LAND stays LAND).
        if self.behaviour == TAKEOFF:
            self.behaviour = AP_BEHAVIOUR.get(self.mode, HOLD)
        self.phase = "idle"

    # --- timeouts -----------------------------------------------------------------------------

    def _stream_lost(self, t: float, kin: Kin) -> None:
        """GUID_TIMEOUT: zero the velocity/acceleration target; brake and hold in GUIDED."""
        sp = self.setpoint
        if sp is not None and all(v == v for v in sp.pos):
            nan = math.nan
            self.setpoint = Setpoint(sp.pos, (nan, nan, nan), (nan, nan, nan), sp.yaw,
                                     math.nan, sp.type_mask | VEL_BITS | ACC_BITS, sp.frame, False)
        else:
            self.setpoint = None
        self._enter(OFFBOARD, t, kin)

    def _takeoff_done(self, t: float, kin: Kin) -> None:
        self.hold_point = np.array([*self.target_xy, self.target_z])
        self.setpoint = None
        self._enter(AP_BEHAVIOUR.get(self.mode, HOLD), t, kin)

    # --- pilot-throttle modes without RC ------------------------------------------------------

    def pilot_descent_speed(self) -> float:
        """m/s: the climb rate at zero throttle is -PILOT_SPEED_DN (0: PILOT_SPEED_UP)."""
        dn = self.params.get("PILOT_SPEED_DN", 0.0)
        return (dn if dn > 0 else self.params.get("PILOT_SPEED_UP", 250.0)) / 100.0

    def _pilot_descend(self, p: NDArray[np.float64]) -> None:
        speed = self.pilot_descent_speed()
        self.phase = "descend"
        self.ctl.set_target(self.index, pos=(p[0], p[1], math.nan),
                            vel=(math.nan, math.nan, -speed),
                            vlim=(self.vel_xy_max(), self.vel_up_max(), speed))

    def _hold_here(self, on_ground: bool) -> None:
        if self.mode in AP_PILOT_THROTTLE and self.hold_point is not None and not on_ground:
            p = self.hold_point
            self.hold_point = None
            self._pilot_descend(p)
            return
        super()._hold_here(on_ground)

    def _poll_phase(self, t: float, kin: Kin) -> None:
        if (self.phase == "brake" and self.mode in AP_PILOT_THROTTLE and not kin.on_ground
                and float(np.dot(kin.vel, kin.vel)) < STOPPED_SPEED**2):
            self._pilot_descend(kin.pos)
            self._poll(False)
            return
        super()._poll_phase(t, kin)

    def _touchdown(self, t: float, kin: Kin) -> None:
        if self.mode in AP_PILOT_THROTTLE and self.phase == "descend":
            self.phase = "landed"  # throttle low on the ground: motors at idle
            self.ctl.set_idle(self.index)
            self._poll(False)
        super()._touchdown(t, kin)

    # --- commands -----------------------------------------------------------------------------

    def cmd_arm_disarm(self, p: tuple[float, ...], t: float, kin: Kin) -> int:
        action = p[0]
        if action != action or round(action) not in (0, 1):
            return UNSUPPORTED
        magic = round(p[1]) if p[1] == p[1] else 0
        if round(action) == 1:
            if self.armed:
                return ACCEPTED
            if magic != FORCE_ARM_MAGIC and self.mode not in AP_ARMABLE:
                self.note("Arm: Mode not armable", 2)
                return FAILED
            self._arm(t, kin)
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if not kin.on_ground and magic != FORCE_DISARM_MAGIC:
            return FAILED
        self._disarm(t, "Disarming motors", forced=magic == FORCE_DISARM_MAGIC)
        return ACCEPTED

    def cmd_set_mode(self, base: float, main: float, sub: float, t: float, kin: Kin) -> int:
        b = int(base) if base == base else 0
        if not b & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return UNSUPPORTED
        number = round(main) if main == main else -1
        return self.request_mode_number(number, t, kin)

    def request_mode_number(self, number: int, t: float, kin: Kin) -> int:
        name = AP_MODE_BY_NUMBER.get(number)
        if name is None or name not in AP_BEHAVIOUR:
            self.note("Flight mode change failed", 4)
            return FAILED
        return self.request_mode(name, t, kin)

    def request_mode(self, name: str, t: float, kin: Kin) -> int:
        behaviour = AP_BEHAVIOUR.get(name)
        if behaviour is None:
            return FAILED
        if name == self.mode:
            return ACCEPTED
        if name == "GUIDED":
            self.setpoint = None  # GUIDED starts holding the current stopping point
        self._enter(behaviour, t, kin, mode=name)
        self.changed = True
        return ACCEPTED

    def handle_command(
        self, command: int, p: tuple[float, ...], t: float, kin: Kin
    ) -> int | None:
        result = super().handle_command(command, p, t, kin)
        if result == TEMPORARILY_REJECTED:
            return FAILED  # ArduPilot answers a refusal with FAILED
        return result

    def cmd_takeoff(self, p: tuple[float, ...], t: float, kin: Kin) -> int:
        alt = p[6]
        if (self.mode not in AP_USER_TAKEOFF or not self.armed or not kin.on_ground
                or not (alt == alt and math.isfinite(alt) and alt > 0)):
            return FAILED
        self.target_xy = kin.pos[:2].copy()
        self.target_z = self.home[2] + alt
        self.setpoint = None
        self._enter(TAKEOFF, t, kin)
        self.changed = True
        return ACCEPTED

    def _user_mode(self, behaviour: str, mode: str, t: float, kin: Kin) -> int:
        # NAV_LAND / NAV_RETURN_TO_LAUNCH switch to LAND / RTL.
        return self.request_mode(mode, t, kin)

    def handle_set_mode_message(
        self, base_mode: int, custom_mode: int, t: float, kin: Kin
    ) -> tuple[int, int]:
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAVLINK_MSG_ID_SET_MODE, UNSUPPORTED
        return MAVLINK_MSG_ID_SET_MODE, self.request_mode_number(custom_mode, t, kin)

    # --- setpoints ----------------------------------------------------------------------------

    def _setpoint(self, f: SetpointFields, t: float, kin: Kin) -> str:
        if (f.target_system not in (0, self.sysid)) or (f.target_component not in (0, self.compid)):
            return SP_OTHER_TARGET
        if self.mode != "GUIDED":
            return SP_WRONG_MODE
        sp = decode_ardupilot_setpoint(f, kin, self)
        if isinstance(sp, str):
            return sp
        airborne = not kin.on_ground
        if not self.armed or not airborne:
            return SP_LANDED  # targets are ignored while landed (make_safe_ground_handling)
        self.last_sp_t = t
        self.watch.last_sp[self.index] = t
        if sp is _STOP:
            self.setpoint = None
            self._enter(OFFBOARD, t, kin)
            return SP_UNSUPPORTED_MASK
        self.setpoint = sp
        if self.behaviour != OFFBOARD or self.phase != "active":
            self._enter(OFFBOARD, t, kin)
        else:
            self._apply_setpoint(sp)
        self._sync_watch()
        return SP_ACCEPTED


_STOP = Setpoint((math.nan,) * 3, (math.nan,) * 3, (math.nan,) * 3, math.nan, math.nan, 0, 0,
                 False)


def decode_ardupilot_setpoint(f: SetpointFields, kin: Kin, v: MockVehicle) -> Setpoint | str:
    """ArduCopter's reading of id 84 (``GCS_Mavlink.cpp``); NaN/huge used fields refused."""
    frame = f.coordinate_frame
    if frame not in (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED,
                     FRAME_BODY_OFFSET_NED):
        return SP_BAD_FRAME
    m = f.type_mask
    use_p = not m & POS_BITS
    use_v = not m & VEL_BITS
    use_a = not m & ACC_BITS
    bad = (
        (finite_within((f.x, f.y, f.z), POS_LIMIT) if use_p else None)
        or (finite_within((f.vx, f.vy, f.vz), VEL_LIMIT) if use_v else None)
        or (finite_within((f.afx, f.afy, f.afz), ACC_LIMIT) if use_a else None)
    )
    if bad:
        return bad
    # Used: pos, vel, accel, pos+vel, vel+accel, pos+vel+accel. Anything else stops the vehicle.
    if (use_p and use_a and not use_v) or not (use_p or use_v or use_a):
        return _STOP
    body = frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED)
    c, s = math.cos(kin.yaw), math.sin(kin.yaw)

    def rot(x: float, y: float) -> tuple[float, float]:
        return (c * x - s * y, s * x + c * y) if body else (x, y)

    nan = math.nan
    if use_p:
        px, py = rot(f.x, f.y)
        pz = f.z
        if frame != FRAME_LOCAL_NED:  # offsets from the current position
            cx, cy, cz = v.local_from_world(kin.pos)
            px, py, pz = px + cx, py + cy, pz + cz
        pos = (px, py, pz)
    else:
        pos = (nan, nan, nan)
    vel = (*rot(f.vx, f.vy), f.vz) if use_v else (nan, nan, nan)
    acc = (*rot(f.afx, f.afy), f.afz) if use_a else (nan, nan, nan)
    yaw = nan if m & YAW_BIT else f.yaw
    yaw_rate = nan if m & YAW_RATE_BIT else f.yaw_rate
    accel_only = use_a and not use_p and not use_v
    return Setpoint(pos, vel, acc, yaw, yaw_rate, m, frame, accel_only)


__all__ = ["AP_MODES", "ArduCopterVehicle", "decode_ardupilot_setpoint"]
