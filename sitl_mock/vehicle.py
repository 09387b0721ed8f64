"""One mock PX4 vehicle: its state machine (:mod:`sitl_mock.flight`), its reports
(:mod:`sitl_mock.report`) and, here, how it reads commands and setpoints (commander, navigator
and offboard handling).

Pure logic, no sockets: a vehicle receives decoded commands and setpoints with the current
simulated time and its ground-truth kinematics, answers with MAV_RESULT codes, and writes its
controller targets into one row of the swarm's :class:`~sitl_mock.control.ControlBank`. The
swarm calls :meth:`MockVehicle.supervise` only when something may have changed (a timer is due,
the ground contact changed, or the offboard stream went silent: see :class:`WatchBank`), so the
per-vehicle Python work scales with events, not with physics steps.

What is modelled after PX4 (v1.14-1.16; ``mavlink_receiver.cpp``, ``Commander.cpp``):

- modes HOLD (AUTO_LOITER), OFFBOARD, TAKEOFF, LAND, RTL; manual modes and MISSION are refused
  (no RC, no mission), as PX4 refuses a mode that cannot run: TEMPORARILY_REJECTED;
- OFFBOARD only while setpoints are fresher than COM_OF_LOSS_T; every valid setpoint is proof
  of life, applied only in OFFBOARD; frames LOCAL_NED (1) and BODY_NED (8), force setpoints and
  empty masks refused; other target ids ignored;
- offboard loss: failsafe COM_OBL_RC_ACT (Hold at once; Land/Return after COM_FAIL_ACT_T in
  Hold; Terminate/Disarm), cleared only by a new mode request;
- arming refused in LAND/RTL and in OFFBOARD without a stream, disarming refused in the air
  unless forced (param2 = 21196); home set at arming; auto-disarm COM_DISARM_PRFLT after arming
  without takeoff and COM_DISARM_LAND after landing.

Not modelled: RC, missions, geofence, battery, estimator failures, COM_RCL/DLL failsafes.
"""

from __future__ import annotations

import math

from gcs_ptpf.frames import enu_from_geodetic
from sitl_mock.mavdefs import (
    ACCEPTED,
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_FLIGHTTERMINATION,
    CMD_DO_SET_HOME,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    DENIED,
    FORCE_MAGIC,
    GROUND_EPS,
    HOLD,
    LAND,
    MAV_MODE_FLAG_AUTO_ENABLED,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
    OFFBOARD,
    PX4_MODE_BY_CODE,
    PX4_UNAVAILABLE,
    RTL,
    SP_ACCEPTED,
    SP_OTHER_TARGET,
    TAKEOFF,
    TEMPORARILY_REJECTED,
    UNSUPPORTED,
)
from sitl_mock.report import Px4Reporting
from sitl_mock.setpoints import Kin, Setpoint, decode_px4_setpoint, finite_within
from sitl_mock.watch import VehicleCounters, WatchBank
from sitl_mock.wire import SetpointFields

# Re-exported for callers that know the vehicle's vocabulary from here (tests).
__all__ = [
    "ACCEPTED", "GROUND_EPS", "TEMPORARILY_REJECTED", "UNSUPPORTED", "Kin", "MockVehicle",
    "Setpoint", "VehicleCounters", "WatchBank", "decode_px4_setpoint", "finite_within",
]


class MockVehicle(Px4Reporting):
    """A PX4 multirotor: PX4's commands and setpoint handling on top of the state machine."""

    dialect = "px4"

    def handle_command(
        self, command: int, p: tuple[float, ...], t: float, kin: Kin
    ) -> int | None:
        """Act on a flight command; None if it is not one (the link layer tries its own)."""
        self.counters.commands += 1
        if command == CMD_COMPONENT_ARM_DISARM:
            return self.cmd_arm_disarm(p, t, kin)
        if command == CMD_DO_SET_MODE:
            return self.cmd_set_mode(p[0], p[1], p[2], t, kin)
        if command == CMD_NAV_TAKEOFF:
            return self.cmd_takeoff(p, t, kin)
        if command == CMD_NAV_LAND:
            return self._user_mode(LAND, "LAND", t, kin)
        if command == CMD_NAV_RETURN_TO_LAUNCH:
            return self._user_mode(RTL, "RTL", t, kin)
        if command == CMD_DO_FLIGHTTERMINATION:
            if p[0] > 0.5 and self.armed:
                self._disarm(t, "Flight termination", forced=True)
                return ACCEPTED
            return DENIED
        if command == CMD_DO_SET_HOME:
            return self.cmd_set_home(p, kin)
        self.counters.commands -= 1
        return None

    def cmd_arm_disarm(self, p: tuple[float, ...], t: float, kin: Kin) -> int:
        action = p[0]
        if action != action or round(action) not in (0, 1):
            return UNSUPPORTED  # PX4: "Unsupported ARM_DISARM param"
        forced = p[1] == p[1] and round(p[1]) == FORCE_MAGIC
        if round(action) == 1:
            if self.armed:
                return ACCEPTED
            if not forced and not self._can_arm(t, kin):
                self.note("Arming denied", 2)
                return TEMPORARILY_REJECTED
            self._arm(t, kin)
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if not kin.on_ground and not forced:
            self.note("Disarming denied: not landed", 2)
            return TEMPORARILY_REJECTED
        self._disarm(t, "Disarmed by external command", forced=forced)
        return ACCEPTED

    def _can_arm(self, t: float, kin: Kin) -> bool:
        if self.mode in ("LAND", "RTL"):
            return False
        return not (self.mode == "OFFBOARD" and not self.stream_fresh(t))

    def stream_fresh(self, t: float) -> bool:
        """Offboard proof of life: the last valid setpoint is younger than COM_OF_LOSS_T."""
        return t - self.last_sp_t <= self._loss_timeout()

    def cmd_set_mode(self, base: float, main: float, sub: float, t: float, kin: Kin) -> int:
        b = int(base) if base == base else 0
        m = round(main) if main == main else 0
        s = round(sub) if sub == sub else 0
        name: str | None
        if b & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            if m == 4 and s == 0:
                name = "MISSION"
            else:
                name = PX4_MODE_BY_CODE.get((m, s if m == 4 else 0))
                if m == 4 and name is None:
                    return TEMPORARILY_REJECTED  # "Unsupported auto mode"
            if name is None:
                return ACCEPTED  # PX4: unknown main mode -> no change, ACCEPTED
        elif b & MAV_MODE_FLAG_AUTO_ENABLED:
            name = "MISSION"
        elif b & MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
            name = "POSCTL"
        else:
            return ACCEPTED
        return self.request_mode(name, t, kin)

    def request_mode(self, name: str, t: float, kin: Kin) -> int:
        """A user (ground station) mode request by PX4 mode name."""
        if name in PX4_UNAVAILABLE:
            return TEMPORARILY_REJECTED
        if name == "OFFBOARD":
            if not self.stream_fresh(t):
                return TEMPORARILY_REJECTED
            return self._user_mode(OFFBOARD, "OFFBOARD", t, kin)
        if name == "TAKEOFF":
            self._prepare_takeoff(math.nan, kin)
        behaviour = {"HOLD": HOLD, "TAKEOFF": TAKEOFF, "LAND": LAND, "RTL": RTL}[name]
        return self._user_mode(behaviour, name, t, kin)

    def _user_mode(self, behaviour: str, mode: str, t: float, kin: Kin) -> int:
        self._cancel_timer("failsafe_action")
        if mode == self.mode and behaviour == self.behaviour:
            return ACCEPTED
        self._enter(behaviour, t, kin, mode=mode)
        self.changed = True
        return ACCEPTED

    def cmd_takeoff(self, p: tuple[float, ...], t: float, kin: Kin) -> int:
        # PX4: param7 is an AMSL altitude; NaN means MIS_TAKEOFF_ALT above home.
        self._prepare_takeoff(p[6], kin)
        self._cancel_timer("failsafe_action")
        self._enter(TAKEOFF, t, kin, mode="TAKEOFF")
        self.changed = True
        return ACCEPTED

    def _prepare_takeoff(self, amsl: float, kin: Kin) -> None:
        home_alt = self.geo_origin.alt + self.home[2]
        if amsl == amsl and math.isfinite(amsl):
            rel = amsl - home_alt
        else:
            rel = self.params.get("MIS_TAKEOFF_ALT", 2.5)
        self.target_xy = kin.pos[:2].copy()
        self.target_z = max(self.home[2] + rel, float(kin.pos[2]))

    def cmd_set_home(self, p: tuple[float, ...], kin: Kin) -> int:
        if p[0] > 0.5:
            self.home = kin.pos.copy()
        elif all(math.isfinite(v) for v in (p[4], p[5], p[6])):
            self.home = enu_from_geodetic(p[4], p[5], p[6], self.geo_origin).reshape(3)
        else:
            return DENIED
        self.home_changed = True
        return ACCEPTED

    def handle_set_mode_message(
        self, base_mode: int, custom_mode: int, t: float, kin: Kin
    ) -> tuple[int, int]:
        """SET_MODE (11): PX4 turns it into DO_SET_MODE and acks that command."""
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        return CMD_DO_SET_MODE, self.cmd_set_mode(base_mode, main, sub, t, kin)

    # --- setpoints ----------------------------------------------------------------------------

    def handle_setpoint(self, f: SetpointFields, t: float, kin: Kin) -> str:
        """SET_POSITION_TARGET_LOCAL_NED with PX4 semantics; returns the counted outcome."""
        outcome = self._setpoint(f, t, kin)
        c = self.counters.setpoints
        c[outcome] = c.get(outcome, 0) + 1
        return outcome

    def _setpoint(self, f: SetpointFields, t: float, kin: Kin) -> str:
        if (f.target_system not in (0, self.sysid)) or (f.target_component not in (0, self.compid)):
            return SP_OTHER_TARGET
        sp = decode_px4_setpoint(f, kin.yaw)
        if isinstance(sp, str):
            return sp
        self.setpoint = sp
        self.last_sp_t = t
        self.watch.last_sp[self.index] = t
        if self.behaviour == OFFBOARD and self.armed:
            if self.phase != "active":
                self.phase = "active"
                self._poll(False)
            self._apply_setpoint(sp)
        return SP_ACCEPTED
