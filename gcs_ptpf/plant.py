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


def saturate_norm(u: NDArray[np.float64], limit: float | NDArray[np.float64]) -> NDArray[np.float64]:
    """Scale each row of ``u`` (N, 3) down to Euclidean norm ``limit``, keeping its direction.

    Non-finite rows become zero: a saturation stage must never pass NaN or inf onward.
    """
    u = np.where(np.isfinite(u), u, 0.0)
    if np.all(np.isinf(limit)):
        return u
    n = np.sqrt(np.einsum("ni,ni->n", u, u))
    scale = np.minimum(1.0, np.asarray(limit) / np.maximum(n, 1e-300))
    return u * scale[:, None]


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
        self._advance(self._command(u), self._d(t), dt)

    def _advance(self, u: NDArray, d: NDArray, dt: float) -> None:
        tau = self.params.lag
        if tau > 0:
            alpha = math.exp(-dt / tau)
            a0 = self.A
            da = a0 - u
            self.P += self.Q * dt + (u + d) * (0.5 * dt * dt) + da * (tau * (dt - tau * (1 - alpha)))
            self.Q += (u + d) * dt + da * (tau * (1 - alpha))
            self.A = u + da * alpha
        else:
            self.P += self.Q * dt + (u + d) * (0.5 * dt * dt)
            self.Q += (u + d) * dt
            self.A = u.copy()
        if self.params.ground:
            self._ground_contact(d)

    def _ground_contact(self, d: NDArray) -> None:
        below = self.P[:, 2] <= 0.0
        if not np.any(below):
            return
        self.P[below, 2] = 0.0
        pushing_down = below & (self.A[:, 2] + d[..., 2].reshape(-1) <= 0.0)
        # Resting on the ground: friction stops all motion. Lifting off: no downward speed.
        self.Q[pushing_down] = 0.0
        self.Q[below, 2] = np.maximum(self.Q[below, 2], 0.0)

    def hold(self, u: ArrayLike, t0: float, h: float, n: int) -> None:
        """Advance ``n`` physics steps of ``h`` seconds with command ``u`` held (zero-order hold).

        The disturbance is sampled at every physics step ``t0 + k h``. Without ground contact this
        is one closed-form update (exactly what ``n`` calls of :meth:`step` compute, to rounding);
        with ground contact it steps, because contact is not linear.
        """
        uc = self._command(u)
        ts = t0 + h * np.arange(n)
        if self.params.ground:
            ds = self._d(ts)
            for k in range(n):
                self._advance(uc, ds[k], h)
            return
        T = n * h
        tau = self.params.lag
        if self.disturbance is not None:
            wP, wQ = self._disturbance_weights(h, n)
            ds = self._d(ts)  # (n, N, 3)
            dP = np.tensordot(wP, ds, axes=(0, 0))
            dQ = np.tensordot(wQ, ds, axes=(0, 0))
        else:
            dP = dQ = 0.0
        if tau > 0:
            alpha = math.exp(-T / tau)
            da = self.A - uc
            self.P += self.Q * T + uc * (0.5 * T * T) + da * (tau * (T - tau * (1 - alpha))) + dP
            self.Q += uc * T + da * (tau * (1 - alpha)) + dQ
            self.A = uc + da * alpha
        else:
            self.P += self.Q * T + uc * (0.5 * T * T) + dP
            self.Q += uc * T + dQ
            self.A = uc.copy()

    def _disturbance_weights(self, h: float, n: int) -> tuple[NDArray, NDArray]:
        # d_k held over step k contributes h to Q and h^2 (n - k - 1/2) to P at the end.
        key = (h, n)
        w = self._weights.get(key)
        if w is None:
            k = np.arange(n)
            w = (h * h * (n - k - 0.5), np.full(n, h))
            self._weights[key] = w
        return w
