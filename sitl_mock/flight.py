"""One mock vehicle's flight logic, PX4 flavour: behaviours, timers, supervision, arming.

Pure logic, no sockets: :class:`FlightLogic` holds a vehicle's state machine (mode, behaviour and
phase, timers, home, armed state) and writes its controller targets into one row of the swarm's
:class:`~sitl_mock.control.ControlBank`. The swarm calls :meth:`FlightLogic.supervise` only when
something may have changed (a timer is due, the ground contact changed, or the offboard stream
went silent: see :class:`~sitl_mock.watch.WatchBank`), so the per-vehicle Python work scales
with events, not with physics steps. What a vehicle reports (HEARTBEAT fields, landed state,
the target echo) is :mod:`sitl_mock.report`; how it reads commands and setpoints is
:mod:`sitl_mock.vehicle` (PX4) and :mod:`sitl_mock.ardupilot`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.frames import Geodetic
from sitl_mock.control import ControlBank
from sitl_mock.mavdefs import GROUND_EPS, HOLD, LAND, OFFBOARD, RTL, STOPPED_SPEED, TAKEOFF
from sitl_mock.params import ParamTable, px4_params
from sitl_mock.setpoints import Kin, Setpoint
from sitl_mock.watch import VehicleCounters, WatchBank


class FlightLogic:
    """A PX4 multirotor's state machine and the controller targets it sets (no wire format)."""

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
