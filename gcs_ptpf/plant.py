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
