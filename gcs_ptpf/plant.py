"""The vehicles' dynamics (1): a double integrator per vehicle with bounded disturbance.

``dP = Q, dQ = a + d(t)`` where ``a`` is the *applied* kinematic acceleration: the command,
saturated at the vehicle's ``a_max`` (norm, direction kept) and, optionally, passed through a
first-order lag ``da = (sat(u) - a) / tau`` because a multirotor cannot change its acceleration
instantly (it must tilt first). The offline simulator and the mock vehicles both integrate this
one model, in the ENU mission frame, vectorised over vehicles.

Integration is exact for a command and a disturbance held over each physics step (the physics
rate is the disturbance's sample rate). :meth:`Plant.hold` advances many physics steps under one
held command in closed form: a handful of numpy calls whatever the number of steps, which is
what makes a 50 Hz control loop over 1 kHz physics cheap to simulate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_ptpf.core.controller import saturate_kernel
from gcs_ptpf.core.jit import choose, kernel
from gcs_ptpf.disturbance import Disturbance


@dataclass(frozen=True)
class PlantParams:
    """Physical limits of a vehicle. ``a_max = inf`` and ``lag = 0`` give the paper's plant."""

    a_max: float = math.inf
    lag: float = 0.0
    ground: bool = False

    def __post_init__(self) -> None:
        if not self.a_max > 0:
            raise ValueError(f"a_max must be > 0, got {self.a_max!r}")
        if not (math.isfinite(self.lag) and self.lag >= 0):
            raise ValueError(f"lag must be a finite time constant >= 0 s, got {self.lag!r}")


def saturate_norm(u: NDArray[np.float64], limit: float) -> NDArray[np.float64]:
    """Scale each row of ``u`` (N, 3) down to Euclidean norm ``limit``, keeping its direction.

    Non-finite entries become zero: a saturation stage must never pass NaN or inf onward.
    """
    uu = np.ascontiguousarray(u, dtype=float)
    return choose(saturate_kernel, uu.shape[0])(uu, float(limit))[0]


@kernel
def hold_kernel(
    P: NDArray, Q: NDArray, A: NDArray, u: NDArray, T: float, tau: float,
    dP: NDArray, dQ: NDArray,
) -> None:
    """Exact update over ``T`` seconds with the (already saturated) command ``u`` held, in place.

    ``dP``/``dQ`` are the disturbance's contributions over the interval (see :meth:`Plant.hold`).
    With a lag ``tau > 0`` the applied acceleration ``A`` relaxes towards ``u``.
    """
    if tau > 0:
        alpha = np.exp(-T / tau)
        da = A - u
        P += Q * T + u * (0.5 * T * T) + da * (tau * (T - tau * (1.0 - alpha))) + dP
        Q += u * T + da * (tau * (1.0 - alpha)) + dQ
        A[:] = u + da * alpha
    else:
        P += Q * T + u * (0.5 * T * T) + dP
        Q += u * T + dQ
        A[:] = u


@kernel
def step_kernel(
    P: NDArray, Q: NDArray, A: NDArray, u: NDArray, d: NDArray, dt: float, tau: float,
    ground: bool,
) -> None:
    """One physics step of ``dt`` with command ``u`` and disturbance ``d`` held, in place, with
    ground contact: no motion below z = 0; resting (net vertical push <= 0) stops all motion."""
    x0 = P[:, 0].copy()
    y0 = P[:, 1].copy()
    hold_kernel(P, Q, A, u, dt, tau, d * (0.5 * dt * dt), d * dt)
    if ground:
        ground_contact(P, Q, A, d, x0, y0)


@kernel
def ground_contact(P: NDArray, Q: NDArray, A: NDArray, d: NDArray, x0: NDArray, y0: NDArray) -> None:
    """After a step from horizontal positions ``x0``, ``y0``: no motion below z = 0; resting
    (net vertical push ``A_z + d_z <= 0`` on the ground) stops all motion, in place."""
    below = P[:, 2] <= 0.0
    if below.any():
        P[:, 2] = np.where(below, 0.0, P[:, 2])
        resting = below & (A[:, 2] + d[:, 2] <= 0.0)
        # Resting: friction holds it where it was (no creep under a horizontal push).
        P[:, 0] = np.where(resting, x0, P[:, 0])
        P[:, 1] = np.where(resting, y0, P[:, 1])
        for k in range(3):
            Q[:, k] = np.where(resting, 0.0, Q[:, k])
        Q[:, 2] = np.where(below, np.maximum(Q[:, 2], 0.0), Q[:, 2])


@kernel
def near_ground(P: NDArray, Q: NDArray, A: NDArray, u: NDArray, T: float) -> bool:
    """Could any vehicle reach z <= 0 within T? (|vz| T + (|u_z| + |a_z| + g) T^2 bounds the fall.)"""
    reach = np.abs(Q[:, 2]) * T + (np.abs(u[:, 2]) + np.abs(A[:, 2]) + 9.81) * T * T
    return bool((P[:, 2] <= reach).any())


class Plant:
    """N double integrators (1) with saturation, optional actuator lag and optional ground."""

    def __init__(
        self,
        P0: ArrayLike,
        Q0: ArrayLike | None = None,
        params: PlantParams | None = None,
        disturbance: Disturbance | None = None,
    ) -> None:
        self.P = np.array(P0, dtype=float).reshape(-1, 3)
        n = self.P.shape[0]
        self.Q = np.zeros((n, 3)) if Q0 is None else np.array(Q0, dtype=float).reshape(n, 3)
        self.A = np.zeros((n, 3))  # applied acceleration (lag state), without disturbance
        self.params = params or PlantParams()
        self.disturbance = disturbance
        self._weights: dict[tuple[float, int], tuple[NDArray, NDArray]] = {}
        self._zero = np.zeros((n, 3))

    @property
    def count(self) -> int:
        return self.P.shape[0]

    def _d(self, t: ArrayLike) -> NDArray[np.float64]:
        if self.disturbance is None:
            ts = np.asarray(t, dtype=float)
            return np.zeros((*ts.shape, self.count, 3))
        return self.disturbance(t)

    def _command(self, u: ArrayLike) -> NDArray[np.float64]:
        return saturate_norm(np.asarray(u, dtype=float), self.params.a_max)

    def step(self, u: ArrayLike, t: float, dt: float) -> None:
        """Advance ``dt`` seconds with command ``u`` (N, 3) and disturbance d(t) held."""
        choose(step_kernel, self.count)(self.P, self.Q, self.A, self._command(u),
                    np.ascontiguousarray(self._d(t)), dt, self.params.lag, self.params.ground)

    def hold(self, u: ArrayLike, t0: float, h: float, n: int,
             increments: tuple[NDArray, NDArray] | None = None) -> None:
        """Advance ``n`` physics steps of ``h`` seconds with command ``u`` held (zero-order hold).

        The disturbance is sampled at every physics step ``t0 + k h``. Without ground contact this
        is one closed-form update (exactly what ``n`` calls of :meth:`step` compute, to rounding);
        with ground contact it steps while any vehicle is on or near the ground. ``increments``
        are the disturbance's precomputed ``(dP, dQ)`` for this interval (the simulator's fast path).
        """
        uc = self._command(u)
        p = self.params
        if p.ground and choose(near_ground, self.count)(self.P, self.Q, self.A, uc, n * h):
            ds = np.ascontiguousarray(self._d(t0 + h * np.arange(n)))
            step = choose(step_kernel, self.count)
            for k in range(n):
                step(self.P, self.Q, self.A, uc, ds[k], h, p.lag, True)
            return
        dP, dQ = increments if increments is not None else self.disturbance_increments(t0, h, n)
        choose(hold_kernel, self.count)(self.P, self.Q, self.A, uc, n * h, p.lag, dP, dQ)

    def disturbance_increments(self, t0: float, h: float, n: int) -> tuple[NDArray, NDArray]:
        """What the disturbance adds to P and Q over ``n`` held physics steps from ``t0``."""
        if self.disturbance is None:
            return self._zero, self._zero
        if n == 1:
            d = self.disturbance(t0)
            return d * (0.5 * h * h), d * h
        wP, wQ = self.disturbance_weights(h, n)
        ds = self.disturbance(t0 + h * np.arange(n))  # (n, N, 3)
        return np.tensordot(wP, ds, axes=(0, 0)), np.tensordot(wQ, ds, axes=(0, 0))

    def disturbance_weights(self, h: float, n: int) -> tuple[NDArray, NDArray]:
        # d_k held over step k contributes h to Q and h^2 (n - k - 1/2) to P at the end.
        key = (h, n)
        w = self._weights.get(key)
        if w is None:
            k = np.arange(n)
            w = (h * h * (n - k - 0.5), np.full(n, h))
            self._weights[key] = w
        return w


# --- the response models' plant (gcs_ptpf.response) -------------------------------------------


@kernel
def respond_kernel(
    P: NDArray, Q: NDArray, A: NDArray, S: NDArray, H: NDArray, head: NDArray, I: NDArray,
    sp: NDArray, mode: int, C: NDArray, Dm: NDArray, lim: NDArray, spool: float, a_max: float,
    d: NDArray, h: float, t: float, ground: bool,
) -> None:
    """One physics step ``h`` of vehicles with a response model (:mod:`gcs_ptpf.response`), in place.

    ``sp`` (3, N, 3): the setpoint held (position, velocity, acceleration); ``mode`` which of
    them the autopilot tracks (0 acceleration only, 1 velocity + acceleration feed-forward, 2
    position + velocity + acceleration). ``C`` (6, N, 3): position gain, velocity gain, velocity
    integral gain, drag, lag factor ``1 - exp(-h / lag)`` and the dead time's fractional part
    (in steps); ``Dm`` (N * 3,) its whole steps; ``lim`` (2, N): horizontal jerk step
    ``jerk_max h`` and the tilt limit ``g tan(tilt)``. ``S`` is the jerk-shaped feed-forward,
    ``H`` (L, N, 3) the demand's history (ring, ``head`` the newest slot), ``A`` the lagged
    acceleration, ``I`` the onboard velocity integrator. Order: jerk limit on the feed-forward
    -> onboard cascade -> tilt/a_max clamp -> dead time -> lag -> ``dQ = A - drag Q + d``, with
    ground contact as :func:`step_kernel`.
    """
    n = P.shape[0]
    # jerk limit on the horizontal feed-forward (the whole demand in acceleration mode): the
    # autopilot shapes its input (ArduCopter's PSC_JERK_XY), not its own feedback
    jx = sp[2][:, 0] - S[:, 0]
    jy = sp[2][:, 1] - S[:, 1]
    jn = np.sqrt(jx * jx + jy * jy)
    sj = np.minimum(1.0, lim[0] / np.maximum(jn, 1e-300))
    S[:, 0] += jx * sj
    S[:, 1] += jy * sj
    S[:, 2] = sp[2][:, 2]
    if mode == 0:
        dem = S.copy()
    else:
        vsp = sp[1] + C[0] * (sp[0] - P) if mode == 2 else sp[1].copy()
        ev = vsp - Q
        I += C[2] * ev * h
        # anti-windup: the integrator alone never asks for more than a_max
        if np.isfinite(a_max):
            I[:] = np.minimum(np.maximum(I, -a_max), a_max)
        dem = S + C[1] * ev + I
    # tilt limit on the horizontal part, a_max on the whole (direction kept)
    hn = np.sqrt(dem[:, 0] * dem[:, 0] + dem[:, 1] * dem[:, 1])
    sh = np.minimum(1.0, lim[1] / np.maximum(hn, 1e-300))
    dem[:, 0] *= sh
    dem[:, 1] *= sh
    if np.isfinite(a_max):
        dn = np.sqrt((dem * dem).sum(axis=1))
        sa = np.minimum(1.0, a_max / np.maximum(dn, 1e-300))
        for k in range(3):
            dem[:, k] *= sa
    # dead time: the shaped demand of Dm (+ fraction) steps ago, per vehicle and axis
    L = H.shape[0]
    h0 = (head[0] + 1) % L
    head[0] = h0
    H[h0] = dem
    m = n * 3
    flat = H.reshape(L * m)
    ar = np.arange(m)
    i0 = ((h0 - Dm) % L) * m + ar
    i1 = ((h0 - Dm - 1) % L) * m + ar
    frac = C[5].reshape(m)
    delayed = ((1.0 - frac) * flat[i0] + frac * flat[i1]).reshape(n, 3)
    if t < spool:
        delayed[:] = 0.0
    A += (delayed - A) * C[4]
    x0 = P[:, 0].copy()
    y0 = P[:, 1].copy()
    acc = A - C[3] * Q + d
    P += Q * h + acc * (0.5 * h * h)
    Q += acc * h
    if ground:
        ground_contact(P, Q, A, d, x0, y0)


class ResponsePlant:
    """N vehicles with response models: what :func:`respond_kernel` needs, laid out once.

    The simulator's kernel loop calls :func:`respond_kernel` on these arrays directly; this
    class is its Python face (tests, the check, a step-at-a-time driver).
    """

    def __init__(self, P0: ArrayLike, models: list, physics_step: float, a_max: float,
                 ground: bool = False, Q0: ArrayLike | None = None) -> None:
        from gcs_ptpf import response as rsp

        self.P = np.array(P0, dtype=float).reshape(-1, 3)
        n = self.P.shape[0]
        if len(models) != n:
            raise ValueError(f"{len(models)} response models for {n} vehicles")
        self.Q = np.zeros((n, 3)) if Q0 is None else np.array(Q0, dtype=float).reshape(n, 3)
        self.A = np.zeros((n, 3))
        self.S = np.zeros((n, 3))
        self.I = np.zeros((n, 3))
        self.h = float(physics_step)
        self.a_max = float(a_max)
        self.ground = bool(ground)
        R = rsp.pack(models)
        self.H = np.zeros((rsp.history_length(models, self.h), n, 3))
        self.head = np.zeros(1, dtype=np.int64)
        steps = R[:, rsp.COL_DEAD:rsp.COL_DEAD + 3] / self.h
        whole = np.floor(steps + 1e-9)
        lag = R[:, rsp.COL_LAG:rsp.COL_LAG + 3]
        alpha = np.where(lag > 0, 1.0 - np.exp(-self.h / np.maximum(lag, 1e-300)), 1.0)
        self.C = np.ascontiguousarray(np.stack([
            R[:, rsp.COL_POS_P:rsp.COL_POS_P + 3], R[:, rsp.COL_VEL_P:rsp.COL_VEL_P + 3],
            R[:, rsp.COL_VEL_I:rsp.COL_VEL_I + 3], R[:, rsp.COL_DRAG:rsp.COL_DRAG + 3], alpha,
            np.clip(steps - whole, 0.0, 1.0)]))
        self.Dm = np.ascontiguousarray(whole.astype(np.int64).reshape(-1))
        self.lim = np.ascontiguousarray(np.stack([R[:, rsp.COL_JERK] * self.h, R[:, rsp.COL_AXY]]))
        self.spool = float(R[:, rsp.COL_SPOOL].max(initial=0.0))

    @property
    def count(self) -> int:
        return self.P.shape[0]

    def step(self, setpoint: ArrayLike, mode: int, t: float, d: ArrayLike | None = None) -> None:
        """One physics step with ``setpoint`` (3, N, 3) (position, velocity, accel) held."""
        sp = np.ascontiguousarray(np.broadcast_to(np.asarray(setpoint, dtype=float), (3, self.count, 3)))
        dd = np.zeros((self.count, 3)) if d is None else np.ascontiguousarray(d, dtype=float)
        choose(respond_kernel, self.count)(
            self.P, self.Q, self.A, self.S, self.H, self.head, self.I, sp, int(mode), self.C,
            self.Dm, self.lim, self.spool, self.a_max, dd, self.h, float(t), self.ground)
