"""One mock vehicle's flight logic, PX4 flavour: commander, navigator and offboard handling.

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
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.frames import Geodetic, enu_from_geodetic
from sitl_mock.control import ControlBank
from sitl_mock.params import ParamTable, px4_params
from sitl_mock.wire import SetpointFields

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


class Kin(NamedTuple):
    """One vehicle's ground truth in the ENU mission frame, as the state machine sees it."""

    pos: NDArray[np.float64]
    vel: NDArray[np.float64]
    on_ground: bool
    yaw: float  # heading, NED convention (0 = north, clockwise), rad


class Setpoint(NamedTuple):
    """A decoded setpoint in the vehicle's local NED frame; NaN = not controlled."""

    pos: tuple[float, float, float]
    vel: tuple[float, float, float]
    acc: tuple[float, float, float]
    yaw: float
    yaw_rate: float
    type_mask: int
    frame: int
    accel_only: bool


class WatchBank:
    """Per-vehicle supervision inputs, vectorised: which state machines must run this tick."""

    def __init__(self, count: int) -> None:
        self.last_sp = np.full(count, -np.inf)  # sim time of the last valid setpoint
        self.timeout_active = np.zeros(count, dtype=bool)  # a setpoint-loss timeout applies
        self.timeout = np.ones(count)  # that timeout (s): COM_OF_LOSS_T / GUID_TIMEOUT
        self.wake = np.full(count, np.inf)  # sim time of the next timer or poll
        self.on_ground = np.ones(count, dtype=bool)  # ground contact as last supervised

    def due(self, t: float, on_ground: NDArray[np.bool_]) -> NDArray[np.intp]:
        """Indices of vehicles whose state machine must run at time ``t``."""
        lost = self.timeout_active & (t - self.last_sp > self.timeout)
        return np.flatnonzero(lost | (on_ground != self.on_ground) | (self.wake <= t))


@dataclass
class VehicleCounters:
    """What happened to one vehicle's inputs (the link layer counts packets separately)."""

    setpoints: dict[str, int] = field(default_factory=dict)
    commands: int = 0
    commands_unsupported: int = 0
    failsafes: int = 0

    def count_setpoint(self, outcome: str) -> None:
        self.setpoints[outcome] = self.setpoints.get(outcome, 0) + 1

    @property
    def setpoints_accepted(self) -> int:
        return self.setpoints.get(SP_ACCEPTED, 0)

    @property
    def setpoints_refused(self) -> int:
        return sum(v for k, v in self.setpoints.items() if k != SP_ACCEPTED)


def finite_within(values: tuple[float, ...], limit: float) -> str | None:
    for v in values:
        if v != v or v in (math.inf, -math.inf):
            return SP_NAN
        if abs(v) > limit:
            return SP_HUGE
    return None


class MockVehicle:
    """A PX4 multirotor: state machine, setpoint handling and the controller targets it sets."""

    dialect = "px4"
    autopilot_type = MAV_AUTOPILOT_PX4
    mav_type = MAV_TYPE_QUADROTOR

    def __init__(
        self,
        index: int,
        sysid: int,
        spawn: NDArray[np.float64],
        ctl: ControlBank,
        watch: WatchBank,
        geo_origin: Geodetic,
        compid: int = 1,
    ) -> None:
        self.index = index
        self.sysid = sysid
        self.compid = compid
        self.spawn = np.asarray(spawn, dtype=float).reshape(3).copy()
        self.ctl = ctl
        self.watch = watch
        self.geo_origin = geo_origin
        self.params = self.make_params()
        self.params.on_change = self._param_changed
        self.counters = VehicleCounters()
        self.texts: list[tuple[int, str]] = []  # STATUSTEXT to send: (severity, text)
        self.boot(0.0, on_ground=self.spawn[2] <= GROUND_EPS)

    # --- dialect hooks ------------------------------------------------------------------------

    def make_params(self) -> ParamTable:
        return px4_params(self.sysid)

    # --- life cycle ---------------------------------------------------------------------------

    def boot(self, t: float, on_ground: bool = True) -> None:
        """(Re)start: disarmed in the default mode; a vehicle spawned in the air starts flying."""
        self.boot_time = t
        self.armed = False
        self.has_flown = False
        self.mode = self.default_mode()
        self.behaviour = HOLD
        self.phase = "idle"
        self.setpoint: Setpoint | None = None
        self.last_sp_t = -math.inf
        self.hold_point: NDArray[np.float64] | None = None
        self.target_z = 0.0
        self.target_xy = self.spawn[:2].copy()
        self.home = self.spawn.copy()
        self.home_changed = True
        self.timers: dict[str, float] = {}
        self.polling = False
        self.changed = True  # heartbeat due
        self.ctl.set_idle(self.index)
        self.ctl.yaw_sp[self.index] = math.nan
        self.ctl.yaw_rate_sp[self.index] = 0.0
        self.watch.last_sp[self.index] = -np.inf
        self.watch.timeout[self.index] = self._loss_timeout()
        self.watch.on_ground[self.index] = on_ground
        self._sync_watch()
        if not on_ground:
            # Air start: the mission placed this vehicle in the air; it hovers there in Hold.
            self.armed = True
            self.has_flown = True
            self.hold_point = self.spawn.copy()
            self._enter(HOLD, t, None, mode=self.hold_mode())

    def default_mode(self) -> str:
        return "HOLD"

    def hold_mode(self) -> str:
        return "HOLD"

    # --- what the vehicle reports -------------------------------------------------------------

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

    # --- frames -------------------------------------------------------------------------------

    def local_from_world(self, p: NDArray[np.float64]) -> tuple[float, float, float]:
        """ENU mission-frame point -> this vehicle's local NED (origin: its spawn point)."""
        s = self.spawn
        return (float(p[1] - s[1]), float(p[0] - s[0]), float(s[2] - p[2]))

    def world_from_local(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """Local NED point -> ENU mission frame (NaN components stay NaN)."""
        s = self.spawn
        return (s[0] + y, s[1] + x, s[2] - z)

    # --- parameters ---------------------------------------------------------------------------

    def _loss_timeout(self) -> float:
        return max(0.0, self.params.get("COM_OF_LOSS_T", 1.0))

    def _param_changed(self, name: str, value: float) -> None:
        self.watch.timeout[self.index] = self._loss_timeout()

    # --- timers -------------------------------------------------------------------------------

    def _set_timer(self, name: str, due: float) -> None:
        self.timers[name] = due
        self._sync_watch()

    def _cancel_timer(self, name: str) -> None:
        if self.timers.pop(name, None) is not None:
            self._sync_watch()

    def _sync_watch(self) -> None:
        i = self.index
        wake = min(self.timers.values(), default=math.inf)
        if self.polling:
            wake = -math.inf  # run at every supervisor tick until the phase completes
        self.watch.wake[i] = wake
        self.watch.timeout_active[i] = self._timeout_applies()

    def _timeout_applies(self) -> bool:
        return self.mode == "OFFBOARD"

    def _poll(self, on: bool) -> None:
        if self.polling != on:
            self.polling = on
            self._sync_watch()

    def note(self, text: str, severity: int = 6) -> None:
        """Queue a STATUSTEXT (severity: 6 info, 4 warning, 2 critical)."""
        self.texts.append((severity, text))

    # --- behaviours ---------------------------------------------------------------------------

    def _enter(self, behaviour: str, t: float, kin: Kin | None, mode: str | None = None) -> None:
        """Switch behaviour (and the reported mode), then set the controller row."""
        if mode is not None and mode != self.mode:
            self.mode = mode
            self.changed = True
        self.behaviour = behaviour
        self.phase = "idle"
        self._poll(False)
        self._apply(t, kin)
        self._sync_watch()

    def _apply(self, t: float, kin: Kin | None) -> None:
        """Set this vehicle's controller row from its behaviour and phase."""
        i = self.index
        ctl = self.ctl
        on_ground = bool(self.watch.on_ground[i]) if kin is None else kin.on_ground
        if not self.armed:
            ctl.set_idle(i)
            self._poll(False)
            return
        b = self.behaviour
        if b == HOLD or (b == OFFBOARD and self.setpoint is None):
            self._hold_here(on_ground)
        elif b == OFFBOARD:
            self.phase = "active"
            assert self.setpoint is not None
            self._apply_setpoint(self.setpoint)
        elif b == TAKEOFF:
            self.phase = "climb"
            vlim = (self.vel_xy_max(), self.takeoff_speed(), self.vel_dn_max())
            ctl.set_target(i, pos=(*self.target_xy, self.target_z), vlim=vlim)
            self._poll(True)
        elif b == LAND:
            if on_ground:
                ctl.set_idle(i)
                self.phase = "landed"
            else:
                self._descend(kin)
        elif b == RTL:
            self._rtl_step(t, kin, start=True)

    def _hold_here(self, on_ground: bool) -> None:
        """Hold: a given point; else idle if landed; else brake, then latch where it stopped."""
        i = self.index
        if self.hold_point is not None:
            self.ctl.set_target(i, pos=self.hold_point)
            self.phase = "hold"
            self.hold_point = None
        elif on_ground:
            self.ctl.set_idle(i)
            self.phase = "landed"
        else:
            self.ctl.set_brake(i)
            self.phase = "brake"
            self._poll(True)

    def _descend(self, kin: Kin | None) -> None:
        i = self.index
        p = self.ctl.pos[i] if kin is None else kin.pos
        self.phase = "descend"
        speed = self.land_speed()
        self.ctl.set_target(
            i, pos=(p[0], p[1], math.nan), vel=(math.nan, math.nan, -speed),
            vlim=(self.vel_xy_max(), self.vel_up_max(), speed),
        )

    def _rtl_step(self, t: float, kin: Kin | None, start: bool = False) -> None:
        i = self.index
        if kin is None:
            return
        home = self.home
        ret_z = max(float(kin.pos[2]), home[2] + self.rtl_altitude())
        if start:
            if kin.on_ground:
                self.ctl.set_idle(i)
                self.phase = "landed"
                return
            self.target_z = ret_z
            self.phase = "climb"
            self.ctl.set_target(i, pos=(kin.pos[0], kin.pos[1], ret_z))
            self._poll(True)
            return
        if self.phase == "climb" and kin.pos[2] >= self.target_z - 0.2:
            self.phase = "return"
            vlim = (self.cruise_speed(), self.vel_up_max(), self.vel_dn_max())
            self.ctl.set_target(i, pos=(home[0], home[1], self.target_z), vlim=vlim)
        elif self.phase == "return" and math.hypot(*(kin.pos[:2] - home[:2])) < 0.3:
            self._poll(False)
            self._descend(kin)

    def _apply_setpoint(self, sp: Setpoint) -> None:
        i = self.index
        ctl = self.ctl
        ax, ay, az = sp.acc
        if sp.accel_only:
            ctl.set_accel(i, (ay, ax, -az))
        else:
            px, py, pz = sp.pos
            vx, vy, vz = sp.vel
            ctl.set_target(i, pos=self.world_from_local(px, py, pz), vel=(vy, vx, -vz),
                           acc=(ay, ax, -az))
        ctl.yaw_sp[i] = sp.yaw
        ctl.yaw_rate_sp[i] = sp.yaw_rate if sp.yaw_rate == sp.yaw_rate else 0.0

    # speeds, overridden by the ArduPilot dialect
    def vel_xy_max(self) -> float:
        return self.params.get("MPC_XY_VEL_MAX", 12.0)

    def vel_up_max(self) -> float:
        return self.params.get("MPC_Z_VEL_MAX_UP", 3.0)

    def vel_dn_max(self) -> float:
        return self.params.get("MPC_Z_VEL_MAX_DN", 1.5)

    def takeoff_speed(self) -> float:
        return self.params.get("MPC_TKO_SPEED", 1.5)

    def land_speed(self) -> float:
        return self.params.get("MPC_LAND_SPEED", 0.7)

    def cruise_speed(self) -> float:
        return self.params.get("MPC_XY_CRUISE", 5.0)

    def rtl_altitude(self) -> float:
        return self.params.get("RTL_RETURN_ALT", 60.0)

    def disarm_land_delay(self) -> float:
        return self.params.get("COM_DISARM_LAND", 2.0)

    def disarm_preflight_delay(self) -> float:
        return self.params.get("COM_DISARM_PRFLT", 10.0)

    # --- supervision (timers, ground contact, polled phases, stream loss) ---------------------

    def supervise(self, t: float, kin: Kin) -> None:
        """Advance the state machine to time ``t``; called only when something may be due."""
        i = self.index
        was_on_ground = bool(self.watch.on_ground[i])
        self.watch.on_ground[i] = kin.on_ground
        for name, due in sorted(self.timers.items(), key=lambda kv: kv[1]):
            if due <= t and name in self.timers:
                del self.timers[name]
                self._timer_fired(name, t, kin)
        if kin.on_ground != was_on_ground:
            if kin.on_ground:
                self._touchdown(t, kin)
            else:
                self._liftoff(t, kin)
        if self.polling:
            self._poll_phase(t, kin)
        if self.watch.timeout_active[i] and t - self.last_sp_t > self.watch.timeout[i]:
            self._stream_lost(t, kin)
        self._sync_watch()

    def _timer_fired(self, name: str, t: float, kin: Kin) -> None:
        if name == "disarm_preflight" and self.armed and not self.has_flown and kin.on_ground:
            self._disarm(t, "Disarmed by auto preflight disarming")
        elif name == "disarm_land" and self.armed and kin.on_ground:
            self._disarm(t, "Disarmed by landing")
        elif name == "failsafe_action":
            self._failsafe_action(t, kin)

    def _touchdown(self, t: float, kin: Kin) -> None:
        if self.behaviour in (LAND, RTL) and self.phase == "descend":
            self.phase = "landed"
            self.ctl.set_idle(self.index)
            self._poll(False)
        if self.armed and self.has_flown:
            delay = self.disarm_land_delay()
            if delay >= 0:
                self._set_timer("disarm_land", t + delay)

    def _liftoff(self, t: float, kin: Kin) -> None:
        self.has_flown = True
        self._cancel_timer("disarm_land")
        self._cancel_timer("disarm_preflight")

    def _poll_phase(self, t: float, kin: Kin) -> None:
        i = self.index
        if self.phase == "brake":
            if kin.on_ground and self.armed:
                self.ctl.set_idle(i)
                self.phase = "landed"
                self._poll(False)
            elif float(np.dot(kin.vel, kin.vel)) < STOPPED_SPEED**2:
                self.ctl.set_target(i, pos=kin.pos.copy())
                self.phase = "hold"
                self._poll(False)
        elif self.behaviour == TAKEOFF and self.phase == "climb":
            if kin.pos[2] >= self.target_z - 0.05:
                self._takeoff_done(t, kin)
        elif self.behaviour == RTL:
            self._rtl_step(t, kin)
        else:
            self._poll(False)

    def _takeoff_done(self, t: float, kin: Kin) -> None:
        self.hold_point = np.array([*self.target_xy, self.target_z])
        self._enter(HOLD, t, kin, mode=self.hold_mode())

    def _stream_lost(self, t: float, kin: Kin) -> None:
        """OFFBOARD without setpoints for COM_OF_LOSS_T: PX4's offboard-loss failsafe."""
        if not self.armed:
            self._enter(HOLD, t, kin, mode="HOLD")
            return
        self.counters.failsafes += 1
        action = int(self.params.get("COM_OBL_RC_ACT", 5))
        self.note("Failsafe activated: no offboard signal", 2)
        if action in (6, 7):  # Terminate, Disarm
            self._disarm(t, "Disarmed by failsafe", forced=True)
            self._enter(HOLD, t, kin, mode="HOLD")
            return
        self._enter(HOLD, t, kin, mode="HOLD")
        if action in (3, 4):  # Return, Land: after COM_FAIL_ACT_T in Hold
            self._failsafe_target = RTL if action == 3 else LAND
            delay = max(0.0, self.params.get("COM_FAIL_ACT_T", 5.0))
            if delay == 0:
                self._failsafe_action(t, kin)
            else:
                self._set_timer("failsafe_action", t + delay)

    def _failsafe_action(self, t: float, kin: Kin) -> None:
        target = getattr(self, "_failsafe_target", LAND)
        self._enter(target, t, kin, mode="RTL" if target == RTL else "LAND")

    # --- arming -------------------------------------------------------------------------------

    def _arm(self, t: float, kin: Kin) -> None:
        self.armed = True
        self.ctl.armed_t[self.index] = t  # the airframe spools up from here
        self.changed = True
        self.has_flown = not kin.on_ground
        self.home = kin.pos.copy()
        self.home_changed = True
        if kin.on_ground:
            delay = self.disarm_preflight_delay()
            if delay > 0:
                self._set_timer("disarm_preflight", t + delay)
        self.note("Armed by external command")
        self._apply(t, kin)
        self._sync_watch()

    def _disarm(self, t: float, reason: str, forced: bool = False) -> None:
        self.armed = False
        self.changed = True
        self._cancel_timer("disarm_land")
        self._cancel_timer("disarm_preflight")
        self._cancel_timer("failsafe_action")
        self.ctl.set_idle(self.index)
        self._poll(False)
        self.note(reason)
        self._after_disarm()
        self._sync_watch()

    def _after_disarm(self) -> None:
        if self.behaviour in (LAND, RTL, TAKEOFF):
            # PX4 returns to Hold after a disarm (navigator's loiter on the ground).
            self.behaviour = HOLD
            self.phase = "idle"
            self.mode = "HOLD"

    # --- commands -----------------------------------------------------------------------------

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


def decode_px4_setpoint(f: SetpointFields, yaw: float) -> Setpoint | str:
    """PX4's reading of id 84 (``mavlink_receiver.cpp``), plus refusal of NaN/huge used fields."""
    m = f.type_mask
    nan = math.nan
    if f.coordinate_frame == FRAME_LOCAL_NED:
        pos = (nan if m & 1 else f.x, nan if m & 2 else f.y, nan if m & 4 else f.z)
        vel = (nan if m & 8 else f.vx, nan if m & 16 else f.vy, nan if m & 32 else f.vz)
        acc = (nan if m & 64 else f.afx, nan if m & 128 else f.afy, nan if m & 256 else f.afz)
        used_p = tuple(v for b, v in ((1, f.x), (2, f.y), (4, f.z)) if not m & b)
        used_v = tuple(v for b, v in ((8, f.vx), (16, f.vy), (32, f.vz)) if not m & b)
        used_a = tuple(v for b, v in ((64, f.afx), (128, f.afy), (256, f.afz)) if not m & b)
    elif f.coordinate_frame == FRAME_BODY_NED:
        # Body frame: position unsupported; velocity/acceleration all-or-nothing, rotated by yaw.
        c, s = math.cos(yaw), math.sin(yaw)
        pos = (nan, nan, nan)
        used_p = ()
        if m & VEL_BITS:
            vel = (nan, nan, nan)
            used_v = ()
        else:
            vel = (c * f.vx - s * f.vy, s * f.vx + c * f.vy, f.vz)
            used_v = (f.vx, f.vy, f.vz)
        if m & ACC_BITS:
            acc = (nan, nan, nan)
            used_a = ()
        else:
            acc = (c * f.afx - s * f.afy, s * f.afx + c * f.afy, f.afz)
            used_a = (f.afx, f.afy, f.afz)
    else:
        return SP_BAD_FRAME
    bad = (
        finite_within(used_p, POS_LIMIT)
        or finite_within(used_v, VEL_LIMIT)
        or finite_within(used_a, ACC_LIMIT)
    )
    yaw_sp = nan if m & YAW_BIT else f.yaw
    yaw_rate = nan if m & YAW_RATE_BIT else f.yaw_rate
    bad = bad or (None if m & YAW_BIT else finite_within((f.yaw,), 10.0 * math.pi))
    bad = bad or (None if m & YAW_RATE_BIT else finite_within((f.yaw_rate,), YAW_RATE_LIMIT))
    if bad:
        return bad
    has_acc = bool(used_a)
    if has_acc and m & FORCE_BIT:
        return SP_FORCE
    if not (used_p or used_v or used_a):
        return SP_EMPTY
    accel_only = len(used_a) == 3 and not used_p and not used_v
    return Setpoint(pos, vel, acc, yaw_sp, yaw_rate, m, f.coordinate_frame, accel_only)
