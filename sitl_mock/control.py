"""The vehicles' onboard controllers, vectorised: flight modes become one acceleration array.

Every vehicle's state machine (:mod:`sitl_mock.vehicle`) writes *targets* into one row of a
:class:`ControlBank` when its mode or setpoint changes; the physics loop then turns all rows
into commanded kinematic accelerations with a handful of numpy calls per physics step, whatever
the number of vehicles. The law is PX4's cascade without integrators (``mc_pos_control``):

    v_sp = Kp (p_sp - p) + v_ff        (per axis, only where a position target exists)
    v_sp limited to v_xy_max, v_up_max, v_dn_max
    u    = Kv (v_sp - v) + a_ff        (velocity loop only on axes with a position/velocity target)

Gains default to PX4's MPC_XY_P / MPC_Z_P / MPC_XY_VEL_P_ACC / MPC_Z_VEL_P_ACC. Two special rows:
``idle`` (motors at idle or off: the command is free fall, -g, so ground contact keeps a landed
vehicle sitting and a disarmed one in the air falls) and ``brake`` (stop at the braking limit,
used by Hold/Brake before they latch a position). All vectors are in the ENU mission frame;
accelerations are kinematic (gravity compensated: hover is 0), as the Plant expects.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_ptpf.plant import saturate_norm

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
        # Heading (NED convention: 0 = north, clockwise), its target and commanded rate.
        self.yaw = np.zeros(n)
        self.yaw_sp = np.full(n, np.nan)
        self.yaw_rate_sp = np.zeros(n)
        self.yaw_rate = np.zeros(n)
        self.kp = np.asarray(kp, dtype=float)
        self.kv = np.asarray(kv, dtype=float)
        self.brake_accel = float(brake_accel) if math.isfinite(brake_accel) else 10.0
        self._idle_cmd = np.array([0.0, 0.0, -G])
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

    def _update_flags(self) -> None:
        # Cheap summaries that let command() skip whole stages (the common swarm case is
        # "every vehicle flies acceleration setpoints": no feedback at all).
        self._any_feedback = bool(self.pos_mask.any() or self.vel_mask.any())
        self._any_pos = bool(self.pos_mask.any())
        self._any_idle = bool(self.idle.any())
        self._any_brake = bool(self.brake.any())

    # --- the law ------------------------------------------------------------------------------

    def command(self, P: NDArray[np.float64], Q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Commanded kinematic accelerations (N, 3) for positions P and velocities Q (ENU)."""
        u = self.acc.copy()
        if self._any_feedback:
            vsp = self.vel.copy()
            if self._any_pos:
                vsp += np.where(self.pos_mask, (self.pos - P) * self.kp, 0.0)
            # Velocity limits: horizontal norm, vertical up/down separately.
            h = np.hypot(vsp[:, 0], vsp[:, 1])
            scale = np.minimum(1.0, self.vlim[:, 0] / np.maximum(h, 1e-9))
            vsp[:, 0] *= scale
            vsp[:, 1] *= scale
            np.clip(vsp[:, 2], -self.vlim[:, 2], self.vlim[:, 1], out=vsp[:, 2])
            vctl = self.pos_mask | self.vel_mask
            u += np.where(vctl, (vsp - Q) * self.kv, 0.0)
        if self._any_brake:
            b = self.brake
            u[b] = saturate_norm(-BRAKE_GAIN * Q[b], self.brake_accel)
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
