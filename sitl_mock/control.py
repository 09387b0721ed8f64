"""The vehicles' onboard controllers, vectorised: flight modes become one acceleration array.

Every vehicle's state machine (:mod:`sitl_mock.vehicle`) writes *targets* into one row of a
:class:`ControlBank` when its mode or setpoint changes; the physics loop then turns all rows
into demanded kinematic accelerations with a handful of numpy calls per controller tick, whatever
the number of vehicles (the airframe, :mod:`sitl_mock.dynamics`, turns the demand into motion).
The law is the autopilots' position/velocity cascade (PX4 ``PositionControl.cpp``, ArduCopter
``AC_PosControl.cpp``):

    v_sp = Kp (p_sp - p) + v_ff        (per axis, only where a position target exists)
    v_sp limited to v_xy_max, v_up_max, v_dn_max
    u    = Kv (v_sp - v) + I + D + a_ff (velocity loop only on axes with a position/velocity target)
    I   += Ki (v_sp - v) dt            (clamped; frozen on the ground)
    D    = -Kd a (PX4: on the measured acceleration) or Kd (a_ff - a) (ArduCopter: on the error)

Gains come from the response profile (:mod:`sitl_mock.response`); the defaults are PX4's
MPC_XY_P / MPC_Z_P / MPC_XY_VEL_P_ACC / MPC_Z_VEL_P_ACC without integrator or D (the ``ideal``
profile). With ``integrate_targets`` (ArduCopter GUIDED, GUID_OPTIONS = 0: ``accel_control_run``
and ``velaccel_control_run`` keep stabilising position and velocity) an acceleration-only axis
integrates its target into velocity and position targets (``input_accel_NE_m``), and a
velocity-only axis integrates a position target; the acceleration target is first shaped by the
jerk limit (PSC_JERK_XY / PSC_JERK_Z, ``shape_accel``). Two special rows:
``idle`` (motors at idle or off: the command is free fall, -g, so ground contact keeps a landed
vehicle sitting and a disarmed one in the air falls) and ``brake`` (stop at the braking limit,
used by Hold/Brake before they latch a position). All vectors are in the ENU mission frame;
accelerations are kinematic (gravity compensated: hover is 0).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_mock.dynamics import limit_norm

G = 9.80665
#: PX4 defaults: MPC_XY_P, MPC_XY_P, MPC_Z_P (1/s) and MPC_XY_VEL_P_ACC, ..., MPC_Z_VEL_P_ACC (1/s).
KP_DEFAULT = (0.95, 0.95, 1.0)
KV_DEFAULT = (1.8, 1.8, 4.0)
#: PX4 defaults MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN (m/s).
VLIM_DEFAULT = (12.0, 3.0, 1.5)
#: Braking: velocity gain (1/s) high enough that the acceleration limit, not the gain, decides.
BRAKE_GAIN = 20.0


class ControlBank:
    """Per-vehicle controller targets (N rows) and the vectorised control law."""

    def __init__(
        self,
        count: int,
        brake_accel: float = 10.0,
        kp: ArrayLike = KP_DEFAULT,
        kv: ArrayLike = KV_DEFAULT,
    ) -> None:
        n = count
        self.count = n
        self.idle = np.ones(n, dtype=bool)
        self.brake = np.zeros(n, dtype=bool)
        self.pos_mask = np.zeros((n, 3), dtype=bool)
        self.vel_mask = np.zeros((n, 3), dtype=bool)
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))  # zero where unused, so it can be added unmasked
        self.vlim = np.tile(np.asarray(VLIM_DEFAULT, dtype=float), (n, 1))
        self.accel_only = np.zeros(n, dtype=bool)  # row is a pure acceleration feed-forward
        self.armed_t = np.full(n, -np.inf)  # simulated time of the last arming (spool-up)
        # Heading (NED convention: 0 = north, clockwise), its target and commanded rate.
        self.yaw = np.zeros(n)
        self.yaw_sp = np.full(n, np.nan)
        self.yaw_rate_sp = np.zeros(n)
        self.yaw_rate = np.zeros(n)
        # Per-vehicle gains (N, 3): a swarm may mix autopilots.
        self.kp = np.tile(np.asarray(kp, dtype=float), (n, 1))
        self.kv = np.tile(np.asarray(kv, dtype=float), (n, 1))
        self.ki = np.zeros((n, 3))
        self.kd = np.zeros((n, 3))
        self.i_max = np.full((n, 3), 10.0)
        self.jerk = np.full((n, 3), np.inf)  # shaping of a_ff (xy as a vector, z), m/s^3
        self.integrate = np.zeros(n, dtype=bool)  # ArduCopter-style integrated targets
        self.overspeed = np.zeros((n, 2))  # ArduCopter: climb/descent speed beyond which jerk grows
        self._any_overspeed = False
        self.d_on_error = np.zeros((n, 1), dtype=bool)
        self.brake_accel = float(brake_accel) if math.isfinite(brake_accel) else 10.0
        self._idle_cmd = np.array([0.0, 0.0, -G])
        # Controller state: velocity integrator, shaped acceleration target, integrated targets.
        self.vint = np.zeros((n, 3))
        self.acc_s = np.zeros((n, 3))
        self.int_pos = np.zeros((n, 3), dtype=bool)  # axis whose position target is integrated
        self.int_vel = np.zeros((n, 3), dtype=bool)  # axis whose velocity target is integrated
        self.int_vsh = np.zeros((n, 3), dtype=bool)  # ... from a shaped velocity target
        self.vacc = np.full((n, 3), np.inf)  # velocity shaping: acceleration limit (xy, xy, z)
        self.kvsh = np.zeros((n, 3))  # velocity shaping gain, 1/s
        self.shape_vel = np.zeros(n, dtype=bool)
        self.ipos = np.zeros((n, 3))
        self.ivel = np.zeros((n, 3))
        self._init_pending = np.zeros(n, dtype=bool)
        self._any_ki = False
        self._any_kd = False
        self._sig: list[object] = [None] * n  # which axes have which targets (a change restarts integration)
        self._update_flags()

    def configure(self, profile: Any, rows: Any = None) -> None:
        """Gains and shaping of ``rows`` (default: all) from a response profile
        (:class:`sitl_mock.response.ResponseProfile`)."""
        r = slice(None) if rows is None else rows
        p = profile
        self.kp[r] = (p.pos_p_xy, p.pos_p_xy, p.pos_p_z)
        self.kv[r] = (p.vel_p_xy, p.vel_p_xy, p.vel_p_z)
        self.ki[r] = (p.vel_i_xy, p.vel_i_xy, p.vel_i_z)
        self.kd[r] = (p.vel_d_xy, p.vel_d_xy, p.vel_d_z)
        self.i_max[r] = float(p.vel_i_max)
        self.jerk[r] = (p.jerk_xy, p.jerk_xy, p.jerk_z)
        self.integrate[r] = bool(p.integrate_targets)
        self.overspeed[r] = (p.overspeed_up, p.overspeed_dn)
        vacc = np.array([p.vel_accel_xy, p.vel_accel_xy, p.vel_accel_z], dtype=float)
        jerk = np.array([p.jerk_xy, p.jerk_xy, p.jerk_z], dtype=float)
        ok = bool(p.integrate_targets and np.isfinite(vacc).all() and np.isfinite(jerk).all())
        self.shape_vel[r] = ok
        self.vacc[r] = vacc
        self.kvsh[r] = jerk / vacc if ok else 0.0
        self._any_overspeed = bool(self.overspeed.any())
        self.d_on_error[r] = bool(p.integrate_targets)  # ArduCopter's PID differentiates the error
        self._any_ki = bool(self.ki.any())
        self._any_kd = bool(self.kd.any())
        self._update_flags()

    # --- writing one row (called by a vehicle when its mode or setpoint changes) ------------

    def set_idle(self, i: int) -> None:
        """Motors idle/off: command free fall, so the vehicle sits on the ground or falls."""
        self.idle[i] = True
        self.brake[i] = False
        self.accel_only[i] = False
        self.yaw_sp[i] = np.nan
        self.yaw_rate_sp[i] = 0.0
        self._clear(i)
        self._update_flags()

    def set_brake(self, i: int) -> None:
        """Decelerate to zero velocity at the braking limit (Hold/Brake entry)."""
        self.idle[i] = False
        self.brake[i] = True
        self.accel_only[i] = False
        self._clear(i)
        self._update_flags()

    def set_target(
        self,
        i: int,
        pos: ArrayLike | None = None,
        vel: ArrayLike | None = None,
        acc: ArrayLike | None = None,
        vlim: ArrayLike | None = None,
    ) -> None:
        """Track a target. NaN (or None) components are not controlled on that level.

        An axis with neither a position, a velocity nor an acceleration target holds zero
        velocity (a multirotor must control every axis; PX4 would refuse such a setpoint).
        """
        p = _vec(pos)
        v = _vec(vel)
        a = _vec(acc)
        pm = np.isfinite(p)
        vm = np.isfinite(v)
        am = np.isfinite(a)
        free = ~(pm | vm | am)
        self.accel_only[i] = bool(am.all() and not pm.any() and not vm.any())
        vm = vm | free
        self.idle[i] = False
        self.brake[i] = False
        self.pos_mask[i] = pm
        self.vel_mask[i] = vm
        self.pos[i] = np.where(pm, p, 0.0)
        self.vel[i] = np.where(np.isfinite(v), v, 0.0)
        self.acc[i] = np.where(am, a, 0.0)
        self.vlim[i] = VLIM_DEFAULT if vlim is None else np.asarray(vlim, dtype=float)
        if self.integrate[i]:
            iv = am & ~pm & ~vm
            ip = (iv | vm) & ~pm & ~free
            if self.shape_vel[i]:  # a velocity target is shaped into an integrated one
                vs = vm & ~pm & ~free
                self.int_vsh[i] = vs
                iv = iv | vs
            sig = (tuple(pm.tolist()), tuple(vm.tolist()), tuple(am.tolist()))
            if sig != self._sig[i]:
                self._init_pending[i] = True
            self._sig[i] = sig
            self.int_vel[i] = iv
            self.int_pos[i] = ip
        self._update_flags()

    def set_accel(self, i: int, acc: tuple[float, float, float]) -> None:
        """Acceleration-only target (ENU). The hot path: a stream of these only writes one row."""
        if self.accel_only[i]:
            self.acc[i] = acc
        else:
            self.set_target(i, acc=acc)

    def _clear(self, i: int) -> None:
        self.pos_mask[i] = False
        self.vel_mask[i] = False
        self.pos[i] = 0.0
        self.vel[i] = 0.0
        self.acc[i] = 0.0
        self.vint[i] = 0.0
        self.acc_s[i] = 0.0
        self.int_pos[i] = False
        self.int_vel[i] = False
        self.int_vsh[i] = False
        self._sig[i] = None

    def _update_flags(self) -> None:
        # Cheap summaries that let command() skip whole stages (the common swarm case is
        # "every vehicle flies acceleration setpoints": no feedback at all).
        self._any_int = bool(self.int_pos.any() or self.int_vel.any())
        self._any_vsh = bool(self.int_vsh.any())
        self._any_feedback = bool(self.pos_mask.any() or self.vel_mask.any() or self._any_int)
        self._any_pos = bool(self.pos_mask.any() or self.int_pos.any())
        self._shaping = bool(np.isfinite(self.jerk).any())
        self._any_idle = bool(self.idle.any())
        self._any_brake = bool(self.brake.any())

    # --- the law ------------------------------------------------------------------------------

    def command(
        self, P: NDArray[np.float64], Q: NDArray[np.float64],
        A: NDArray[np.float64] | None = None, dt: float = 0.0,
        on_ground: NDArray[np.bool_] | None = None,
    ) -> NDArray[np.float64]:
        """Demanded kinematic accelerations (N, 3) for positions P, velocities Q (ENU) and the
        measured accelerations A (for the D term), one controller tick of ``dt`` seconds
        (integrators, shaping and integrated targets advance by ``dt``; 0: the stateless law)."""
        if self._any_int:
            pend = self._init_pending
            if pend.any():  # a new kind of target starts from where the vehicle is
                self.ipos[pend] = P[pend]
                self.ivel[pend] = Q[pend]
                pend[:] = False
        if self._shaping and dt > 0:
            # shape_accel: the acceleration target moves at most jerk dt (xy as a vector).
            a_in = self.acc
            if self._any_vsh:
                # shape_vel_accel: a velocity target is approached at most at the acceleration
                # limit (WPNAV_ACCEL / PILOT_ACCEL_Z), gain jerk / accel.
                dv = (self.vel - self.ivel) * self.kvsh
                dv[:, :2] = limit_norm(dv[:, :2], self.vacc[:, 0])
                np.clip(dv[:, 2], -self.vacc[:, 2], self.vacc[:, 2], out=dv[:, 2])
                a_in = a_in + np.where(self.int_vsh, dv, 0.0)
            da = a_in - self.acc_s
            da[:, :2] = limit_norm(da[:, :2], self.jerk[:, 0] * dt)
            jz = self.jerk[:, 2] * dt
            if self._any_overspeed:
                # AC_PosControl::calculate_overspeed_gain: a desired vertical speed beyond the
                # climb/descent limits raises the jerk (and acceleration) limit in proportion.
                vz = np.where(self.int_vel[:, 2], self.ivel[:, 2], self.vel[:, 2])
                up, dn = self.overspeed[:, 0], self.overspeed[:, 1]
                gain = np.where((up > 0) & (vz > up), 2.0 * vz / np.maximum(up, 1e-9), 1.0)
                gain = np.where((dn > 0) & (vz < -dn), -2.0 * vz / np.maximum(dn, 1e-9), gain)
                jz = jz * gain
            np.clip(da[:, 2], -jz, jz, out=da[:, 2])
            self.acc_s += da
            acc = self.acc_s
        else:
            acc = self.acc
        u = acc.copy()
        if self._any_feedback:
            vel = self.vel
            pos = self.pos
            pm = self.pos_mask
            vm = self.vel_mask
            if self._any_int:
                if dt > 0:
                    self.ivel += np.where(self.int_vel, acc * dt, 0.0)
                    self.ipos += np.where(self.int_pos, np.where(self.int_vel, self.ivel, vel) * dt,
                                          0.0)
                vel = np.where(self.int_vel, self.ivel, vel)
                pos = np.where(self.int_pos, self.ipos, pos)
                pm = pm | self.int_pos
                vm = vm | self.int_vel
            vsp = vel.copy()
            if self._any_pos:
                vsp += np.where(pm, (pos - P) * self.kp, 0.0)
            # Velocity limits: horizontal norm, vertical up/down separately (not on an
            # integrated acceleration target: ArduCopter's accel mode has no speed limit).
            free = vsp.copy() if self._any_int else None
            h = np.hypot(vsp[:, 0], vsp[:, 1])
            scale = np.minimum(1.0, self.vlim[:, 0] / np.maximum(h, 1e-9))
            vsp[:, 0] *= scale
            vsp[:, 1] *= scale
            np.clip(vsp[:, 2], -self.vlim[:, 2], self.vlim[:, 1], out=vsp[:, 2])
            if free is not None:
                vsp = np.where(self.int_vel, free, vsp)
            vctl = pm | vm
            err = vsp - Q
            u += np.where(vctl, err * self.kv, 0.0)
            if dt > 0 and self._any_ki:
                grow = vctl if on_ground is None else vctl & ~on_ground[:, None]
                self.vint += np.where(grow, err * self.ki * dt, 0.0)
                np.clip(self.vint, -self.i_max, self.i_max, out=self.vint)
                self.vint[~vctl] = 0.0
                u += self.vint
            if A is not None and self._any_kd:
                dterm = np.where(self.d_on_error, acc - A, -A)
                u += np.where(vctl, dterm * self.kd, 0.0)
        if self._any_brake:
            b = self.brake
            u[b] = limit_norm(-BRAKE_GAIN * Q[b], self.brake_accel)
        if self._any_idle:
            u[self.idle] = self._idle_cmd
        return u


def advance_yaw(ctl: ControlBank, dt: float, rate_max: float = math.radians(45.0)) -> None:
    """Turn every heading toward its target (or at its commanded rate) for ``dt`` seconds.

    PX4 limits automatic yaw to MPC_YAWRAUTO_MAX (45 deg/s); heading has no effect on the
    translational dynamics here, it only shows in ATTITUDE and rotates body-frame setpoints.
    """
    has_sp = np.isfinite(ctl.yaw_sp)
    err = np.remainder(np.where(has_sp, ctl.yaw_sp, 0.0) - ctl.yaw + np.pi, 2 * np.pi) - np.pi
    rate = np.where(has_sp, 2.0 * err, ctl.yaw_rate_sp)
    np.clip(rate, -rate_max, rate_max, out=rate)
    rate[ctl.idle] = 0.0
    ctl.yaw_rate = rate
    ctl.yaw = np.remainder(ctl.yaw + rate * dt + np.pi, 2 * np.pi) - np.pi


def _vec(x: ArrayLike | None) -> NDArray[np.float64]:
    if x is None:
        return np.full(3, np.nan)
    return np.asarray(x, dtype=float).reshape(3)
