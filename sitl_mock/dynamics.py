"""The mock vehicles' own airframe dynamics, vectorised over N vehicles (ENU, numpy).

This is deliberately *not* the ground station's plant (``gcs_ptpf.plant``): the mock is an
independent oracle for the control law, so it integrates its own model of what a multirotor does
with the acceleration its onboard controller demands (:mod:`sitl_mock.control`).

Two kinds of response (:class:`~sitl_mock.response.ResponseProfile`):

``ideal``
    the paper's vehicle, kept for tests and for comparison: the demand ``u`` is saturated at
    ``a_max`` (norm, direction kept) and applied at once or through a first-order lag ``tau``;
    the update is exact for a demand held over a physics step.

``airframe`` (``px4``, ``ardupilot``)
    a point mass carried by a thrust vector ``f`` (specific force, m/s^2):

    1. desired thrust ``f_d = a_d + g e_z`` from the demanded kinematic acceleration ``a_d``;
       vertical thrust limited to ``[thrust_min_g, thrust_max_g] g``; tilt limited to
       ``tilt_max_deg``: ``|f_xy| <= f_z tan(tilt)`` (PX4's ``limitTilt``) or
       ``|f_xy| <= g tan(tilt)`` (ArduCopter's ``angle_max`` limit on the horizontal
       acceleration);
    2. a pure dead time on the demand (a ring buffer of physics steps; horizontal and vertical
       delays may differ): estimator, uORB/scheduler and attitude-loop latency;
    3. the attitude follows: the tilt vector ``s = f_xy / f_z`` (tan of the tilt, in its
       direction) tracks the delayed demand through a first-order (``tau_tilt``) or a
       second-order (``tilt_wn``, ``tilt_zeta``) response; the vertical thrust ``T`` through a
       first-order one (``tau_thrust``; on PX4 SIH faster than the tilt, as measured);
    4. ``a = (T s, T - g) - drag v + d(t)``: linear drag (PX4 SIH's own, which an acceleration
       setpoint does not compensate) and the wind disturbance;
    5. motors off (``idle`` rows: disarmed, killed, landed idle) and the spool-up after arming
       (``spoolup`` s, PX4 COM_SPOOLUP_TIME) give zero thrust.

Ground contact, both kinds: no motion below z = 0; a vehicle on the ground whose net vertical
push is <= 0 rests (no motion at all).

State arrays are public and updated in place: ``P``, ``Q`` (N, 3) position and velocity,
``A`` (N, 3) the acceleration the airframe applies without drag and disturbance (gravity
compensated: hover is 0; the ideal kind's saturated/lagged command), ``F`` (N, 3) the thrust
vector (airframe kind).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sitl_mock.response import ResponseProfile

G = 9.80665


def limit_norm(u: NDArray[np.float64], limit: float | NDArray[np.float64]) -> NDArray[np.float64]:
    """Rows of ``u`` (N, k) scaled down to Euclidean norm ``limit`` (a number or one per row),
    direction kept; non-finite entries become 0 (a limiter must never pass NaN on)."""
    out = np.where(np.isfinite(u), u, 0.0)
    lim = np.asarray(limit, dtype=float)
    if lim.ndim == 0 and math.isinf(float(lim)):
        return out
    n = np.sqrt(np.einsum("ij,ij->i", out, out))
    scale = np.minimum(1.0, lim / np.maximum(n, 1e-300))
    return out * scale[:, None]


def _per_row(profiles: Sequence[ResponseProfile], name: str) -> NDArray[np.float64]:
    return np.array([float(getattr(p, name)) for p in profiles])


class VehicleDynamics:
    """N vehicles' airframes: ``step(a_d, t)`` advances all of them one physics step.

    ``profile``: one response profile for every vehicle or one per vehicle (a swarm mixing PX4
    and ArduPilot vehicles); every parameter becomes a per-vehicle array.
    """

    def __init__(
        self,
        P0: ArrayLike,
        Q0: ArrayLike | None = None,
        profile: ResponseProfile | Sequence[ResponseProfile] | None = None,
        disturbance: Callable[[float], NDArray[np.float64]] | None = None,
        physics_rate: float = 1000.0,
        ground: bool = True,
    ) -> None:
        self.P = np.array(P0, dtype=float).reshape(-1, 3)
        n = self.P.shape[0]
        self.Q = np.zeros((n, 3)) if Q0 is None else np.array(Q0, dtype=float).reshape(n, 3)
        self.A = np.zeros((n, 3))
        if profile is None:
            profile = ResponseProfile()
        profs = [profile] * n if isinstance(profile, ResponseProfile) else list(profile)
        if len(profs) != n:
            raise ValueError(f"{len(profs)} response profiles for {n} vehicles")
        self.profiles = profs
        self.disturbance = disturbance
        self.ground = ground
        self.h = h = 1.0 / physics_rate
        self.armed_t = np.full(n, -np.inf)  # when each vehicle was armed (spool-up)
        r = lambda name: _per_row(profs, name)  # noqa: E731
        self.ideal = np.array([p.ideal for p in profs])
        self._all_ideal = bool(self.ideal.all())
        self._any_ideal = bool(self.ideal.any())
        a_max = r("a_max")
        self.a_max = np.where(np.isnan(a_max), np.inf, a_max)
        self._ainf = bool(np.isinf(self.a_max).all())
        lag = r("lag")
        self.lag = np.where(np.isnan(lag), 0.0, lag)
        self.n_dxy = np.maximum(0, np.round(r("dead_time_xy") / h)).astype(np.intp)
        self.n_dz = np.maximum(0, np.round(r("dead_time_z") / h)).astype(np.intp)
        self._len = int(max(self.n_dxy.max(), self.n_dz.max())) + 1
        # One dead time for all vehicles (a swarm of one autopilot): a slice, not a gather.
        self._uniform_delay = bool((self.n_dxy == self.n_dxy[0]).all()
                                   and (self.n_dz == self.n_dz[0]).all())
        self._k = 0
        self.tan = np.tan(np.radians(np.minimum(r("tilt_max_deg"), 89.9)))
        self.tilt_ref_g = np.array([p.tilt_ref_g for p in profs])
        self.thr_min = r("thrust_min_g") * G
        self.thr_max = r("thrust_max_g") * G
        self.wn = r("tilt_wn")
        self.zeta = r("tilt_zeta")
        self.second_order = self.wn > 0
        # Per-step constants, precomputed in the order the update multiplies them (the same
        # floating-point numbers), and which stages a swarm needs at all.
        self._all_second = bool(self.second_order.all())
        self._wn2 = (self.wn * self.wn)[:, None]
        self._two_zeta_wn = 2.0 * self.zeta[:, None] * self.wn[:, None]
        self._so_col = self.second_order[:, None]
        tt = r("tau_tilt")
        self.k_tilt = np.where(tt > 0, -np.expm1(-h / np.maximum(tt, 1e-12)), 1.0)
        tz = r("tau_thrust")
        self.k_thrust = np.where(tz > 0, -np.expm1(-h / np.maximum(tz, 1e-12)), 1.0)
        self._k_tilt_col = self.k_tilt[:, None]
        self.drag = np.stack([r("drag_xy"), r("drag_xy"), r("drag_z")], axis=1)
        self._any_drag = bool(self.drag.any())
        self.spoolup = r("spoolup")
        self._rows = np.arange(n)
        self._zero = np.zeros((n, 3))
        self.F = np.zeros((n, 3))
        self.S = np.zeros((n, 2))  # tilt vector (tan tilt, in its direction)
        self.Sdot = np.zeros((n, 2))
        self.T = np.zeros(n)  # vertical thrust, m/s^2
        self.accel = np.zeros((n, 3))  # total acceleration of the last step (what an IMU sees)
        self._buf = np.zeros((self._len, n, 3))  # delayed thrust-vector demand
        self.reset_hover(self.P[:, 2] > 0.0)

    @property
    def count(self) -> int:
        return self.P.shape[0]

    def reset_hover(self, rows: NDArray[np.bool_] | None = None) -> None:
        """Put ``rows`` (default: all) in steady hover: level, thrust = g, demand history = g."""
        r = np.ones(self.count, dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
        self.T[r] = G
        self.S[r] = 0.0
        self.Sdot[r] = 0.0
        self.F[r] = (0.0, 0.0, G)
        self._buf[:, r, :] = (0.0, 0.0, G)
        self.A[r] = 0.0

    def _d(self, t: float) -> NDArray[np.float64]:
        if self.disturbance is None:
            return self._zero
        return np.asarray(self.disturbance(t), dtype=float).reshape(self.count, 3)

    # --- one physics step ---------------------------------------------------------------------

    def step(self, a_d: NDArray[np.float64], t: float, h: float | None = None,
             idle: NDArray[np.bool_] | None = None) -> None:
        """Advance ``h`` (default: the physics step) under the demand ``a_d`` (N, 3), kinematic
        (hover = 0). ``idle`` rows have their motors off (airframe kind: no thrust)."""
        h = self.h if h is None else h
        d = self._d(t)
        x0 = self.P[:, 0].copy()
        y0 = self.P[:, 1].copy()
        if self._all_ideal:
            self._step_ideal(a_d, d, h)
        elif not self._any_ideal:
            self._step_airframe(a_d, d, t, h, idle)
        else:  # a mixed swarm: both updates, each row keeps its own
            P0, Q0, A0 = self.P.copy(), self.Q.copy(), self.A.copy()
            self._step_airframe(a_d, d, t, h, idle)
            Pa, Qa, Aa = self.P.copy(), self.Q.copy(), self.A.copy()
            self.P[:], self.Q[:], self.A[:] = P0, Q0, A0
            self._step_ideal(a_d, d, h)
            m = ~self.ideal[:, None]
            self.P[:] = np.where(m, Pa, self.P)
            self.Q[:] = np.where(m, Qa, self.Q)
            self.A[:] = np.where(m, Aa, self.A)
        if self.ground:
            self._ground(d, x0, y0)

    def _step_ideal(self, u: NDArray, d: NDArray, h: float) -> None:
        uc = limit_norm(np.asarray(u, dtype=float), math.inf if self._ainf else self.a_max)
        P, Q, A = self.P, self.Q, self.A
        if self.lag.any():
            # Exact for u and d held over h: A relaxes to u with time constant tau (0: at once).
            tau = self.lag[:, None]
            alpha = np.where(tau > 0, np.exp(-h / np.maximum(tau, 1e-12)), 0.0)
            da = A - uc
            P += Q * h + uc * (0.5 * h * h) + da * (tau * (h - tau * (1.0 - alpha))) \
                + d * (0.5 * h * h)
            Q += uc * h + da * (tau * (1.0 - alpha)) + d * h
            A[:] = uc + da * alpha
        else:
            P += Q * h + (uc + d) * (0.5 * h * h)
            Q += (uc + d) * h
            A[:] = uc
        self.accel[:] = A + d

    def _step_airframe(self, a_d: NDArray, d: NDArray, t: float, h: float,
                       idle: NDArray[np.bool_] | None) -> None:
        f = np.where(np.isfinite(a_d), a_d, 0.0)  # (N, 3) copy
        f[:, 2] += G
        # Thrust limits, then the tilt limit (vertical priority, as PX4 and ArduCopter do).
        np.clip(f[:, 2], self.thr_min, self.thr_max, out=f[:, 2])
        lim = self.tan * np.where(self.tilt_ref_g, G, f[:, 2])
        hxy = np.hypot(f[:, 0], f[:, 1])
        scale = np.minimum(1.0, lim / np.maximum(hxy, 1e-12))
        f[:, 0] *= scale
        f[:, 1] *= scale
        off = t - self.armed_t < self.spoolup
        if idle is not None:
            off = off | idle
        if off.any():
            f[off] = 0.0
        # Dead time: the ring buffer holds the last demands (index k = now).
        k = self._k
        buf = self._buf
        buf[k] = f
        if self._uniform_delay:
            fxy = buf[(k - int(self.n_dxy[0])) % self._len, :, :2]
            fz = buf[(k - int(self.n_dz[0])) % self._len, :, 2]
        else:
            fxy = buf[(k - self.n_dxy) % self._len, self._rows, :2]
            fz = buf[(k - self.n_dz) % self._len, self._rows, 2]
        self._k = (k + 1) % self._len
        # Attitude (tilt vector) and thrust responses.
        s_d = fxy / np.maximum(fz, 0.05 * G)[:, None]
        if self._all_second:
            sdot = self.Sdot + (self._wn2 * (s_d - self.S) - self._two_zeta_wn * self.Sdot) * h
            self.S += sdot * h
            self.Sdot[:] = sdot
        elif self.second_order.any():
            so = self._so_col
            sdot = self.Sdot + (self._wn2 * (s_d - self.S) - self._two_zeta_wn * self.Sdot) * h
            s2 = self.S + sdot * h
            s1 = self.S + (s_d - self.S) * self._k_tilt_col
            self.Sdot[:] = np.where(so, sdot, 0.0)
            self.S[:] = np.where(so, s2, s1)
        else:
            self.S += (s_d - self.S) * self._k_tilt_col
        self.T += (fz - self.T) * self.k_thrust
        np.maximum(self.T, 0.0, out=self.T)
        F = self.F
        F[:, 0] = self.T * self.S[:, 0]
        F[:, 1] = self.T * self.S[:, 1]
        F[:, 2] = self.T
        A = self.A
        A[:, :2] = F[:, :2]
        A[:, 2] = F[:, 2] - G
        a = A + d
        if self._any_drag:
            a -= self.drag * self.Q
        self.accel[:] = a
        self.P += self.Q * h + a * (0.5 * h * h)
        self.Q += a * h

    def _ground(self, d: NDArray, x0: NDArray, y0: NDArray) -> None:
        P, Q = self.P, self.Q
        below = P[:, 2] <= 0.0
        if not below.any():
            return
        P[:, 2] = np.where(below, 0.0, P[:, 2])
        resting = below & (self.A[:, 2] + d[:, 2] <= 0.0)
        # Resting: friction holds it where it was (no creep under a horizontal push).
        P[:, 0] = np.where(resting, x0, P[:, 0])
        P[:, 1] = np.where(resting, y0, P[:, 1])
        Q[resting] = 0.0
        Q[:, 2] = np.where(below, np.maximum(Q[:, 2], 0.0), Q[:, 2])


__all__ = ["G", "VehicleDynamics", "limit_norm"]
