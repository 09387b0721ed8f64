"""The linearised sampled loop of one axis: what a 50 Hz, lagged, delayed loop does to (18)-(19).

Around an operating point the barrier (17) is a gain: ``dr/de = 2 / (rho (1 - xi^2))``, so per
axis the virtual control (18) and the tracking term of (19) are ``v = -k1 e1`` and
``u = -k2 (e2)`` with ``e2 = q - v`` and::

    k1 = 2 K1 / (rho1 (1 - xi1^2)),    k2 = 2 K2 / (rho2 (1 - xi2^2))

The plant is the double integrator (1) behind a first-order lag ``tau``; the command is held over
the sample time ``h`` (zero-order hold) and applied ``delay`` samples after the state it was
computed from (telemetry age, transport, the autopilot's own cycle). Discretised exactly:

    x = [p, q, a],  x+ = Phi x + Gamma u_(k - delay),  u_k = -[k1 k2, k2, 0] x_k

The loop is stable iff the spectral radius of the closed-loop matrix is < 1.

As ``|xi| -> 1`` the local gains grow without bound, so a sampled barrier loop is always unstable
near its envelope *unless the command saturates first*: once ``|K2 r2| >= a_max`` (``|K1 r1| >=
v_max``) the local slope is zero. The reachable gain is therefore bounded by its value at the
saturation edge, ``xi_sat = tanh(limit / (2 K))``, where it is ``2 K cosh^2(limit / 2K) / rho``.
That is the worst case over ``|xi| in [0, 1)`` that :func:`worst_case_radius` computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


def zoh_matrices(h: float, tau: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact ZOH discretisation of ``dp = q, dq = a, da = (u - a) / tau`` (or ``dq = u``)."""
    if tau <= 0:
        return np.array([[1.0, h], [0.0, 1.0]]), np.array([0.5 * h * h, h])
    al = math.exp(-h / tau)
    phi = np.array([
        [1.0, h, tau * (h - tau * (1.0 - al))],
        [0.0, 1.0, tau * (1.0 - al)],
        [0.0, 0.0, al],
    ])
    gam = np.array([0.5 * h * h - tau * (h - tau * (1.0 - al)), h - tau * (1.0 - al), 1.0 - al])
    return phi, gam


Prediction = tuple[float, NDArray[np.float64], NDArray[np.float64]]  # (tau, wP, wQ)


def closed_loop_matrices(
    k1: NDArray[np.float64], k2: NDArray[np.float64], h: float, tau: float, delay: int,
    pred: Prediction | None = None,
) -> NDArray[np.float64]:
    """Closed-loop matrices (..., n, n) for arrays of local gains ``k1``, ``k2`` (same shape).

    State ``[x_k, u_(k-1), ..., u_(k-L)]`` with ``L = max(delay, len(wP))``; the command
    ``u_(k-delay)`` acts on the plant (``delay = 0``: at once). With ``pred = (tau_p, wP, wQ)``
    the law acts on the predicted state of :mod:`gcs_ptpf.core.setpoint`:
    ``p + q tau_p + sum_j wP_j u_(k-1-j)``, ``q + sum_j wQ_j u_(k-1-j)``.
    """
    phi, gam = zoh_matrices(h, tau)
    nx = phi.shape[0]
    k1 = np.asarray(k1, dtype=float)
    k2 = np.asarray(k2, dtype=float)
    shape = np.broadcast_shapes(k1.shape, k2.shape)
    K = np.zeros((*shape, nx))
    K[..., 0] = k1 * k2
    K[..., 1] = k2
    wlen = 0 if pred is None else len(pred[1])
    if pred is not None:
        K[..., 1] += k1 * k2 * pred[0]
    L = max(delay, wlen)
    n = nx + L
    A = np.zeros((*shape, n, n))
    A[..., :nx, :nx] = phi
    if L == 0:
        A[..., :nx, :nx] -= gam[:, None] * K[..., None, :]
        return A
    # x+ = Phi x + Gamma u_(k-delay); the queue shifts; the new command u_k = -K x_k (- the
    # prediction's terms in the queue) enters.
    if delay == 0:
        A[..., :nx, :nx] -= gam[:, None] * K[..., None, :]
    else:
        A[..., :nx, nx + delay - 1] = gam
    A[..., nx, :nx] = -K
    if pred is not None:
        for j in range(wlen):
            A[..., nx, nx + j] -= k1 * k2 * pred[1][j] + k2 * pred[2][j]
        if delay == 0:  # the command acting now also carries the prediction's terms
            for j in range(wlen):
                c = np.asarray(k1 * k2 * pred[1][j] + k2 * pred[2][j])
                A[..., :nx, nx + j] -= c[..., None] * gam
    for j in range(1, L):
        A[..., nx + j, nx + j - 1] = 1.0
    return A


def spectral_radius(A: NDArray[np.float64]) -> NDArray[np.float64]:
    """max |eig| over the last two axes."""
    return np.abs(np.linalg.eigvals(A)).max(axis=-1)


def saturation_edge(K: float, limit: float) -> float:
    """|xi| at which ``|K r(xi)|`` reaches ``limit``: ``tanh(limit / (2 K))`` (1 if no limit)."""
    if not math.isfinite(limit):
        return 1.0
    return math.tanh(limit / (2.0 * K))


@dataclass(frozen=True)
class AxisLoop:
    """The sampled-loop verdict of one axis."""

    axis: str
    k1_range: tuple[float, float]
    k2_range: tuple[float, float]
    xi1_edge: float  # |xi1| where v saturates (1: never)
    xi2_edge: float  # |xi2| where u saturates (1: never)
    radius_at_zero: float  # at xi = 0 and rho = rho_inf
    worst_radius: float
    worst_k1: float
    worst_k2: float
    unbounded: bool  # no saturation bounds the gain: the worst case is at |xi| -> 1

    @property
    def stable(self) -> bool:
        return self.worst_radius < 1.0 and not self.unbounded


#: the grid's largest |xi| where a gain is not bounded by saturation (|xi| -> 1 means k -> inf)
XI_GRID_MAX = 0.999


def worst_case_radius(
    axis: str,
    K1: float,
    K2: float,
    rho1: NDArray[np.float64],
    rho2: NDArray[np.float64],
    v_max: float,
    a_max: float,
    h: float,
    tau: float,
    delay: int,
    points: int = 24,
    pred: Prediction | None = None,
) -> AxisLoop:
    """Worst spectral radius over every reachable local gain of one axis.

    ``rho1``, ``rho2``: the two envelopes of this axis sampled at the same times over the mission
    (both shrink together, so the base gains ``2K/rho`` move along one curve, not over a box).
    At each time the barrier multiplies each base gain by anything in ``[1, 1/(1 - xi_edge^2)]``;
    the multipliers are gridded geometrically, independently for the two levels.
    """
    e1 = saturation_edge(K1, v_max)
    e2 = saturation_edge(K2, a_max)
    unbounded = e1 >= 1.0 or e2 >= 1.0
    x1 = min(e1, XI_GRID_MAX)
    x2 = min(e2, XI_GRID_MAX)
    r1 = np.asarray(rho1, dtype=float)
    r2 = np.asarray(rho2, dtype=float)
    m1 = np.geomspace(1.0, 1.0 / (1 - x1 * x1), points)
    m2 = np.geomspace(1.0, 1.0 / (1 - x2 * x2), points)
    G1 = (2 * K1 / r1)[:, None, None] * m1[None, :, None] * np.ones((1, 1, points))
    G2 = (2 * K2 / r2)[:, None, None] * m2[None, None, :] * np.ones((1, points, 1))
    rad = spectral_radius(closed_loop_matrices(G1, G2, h, tau, delay, pred))
    idx = np.unravel_index(int(np.argmax(rad)), rad.shape)
    r0 = float(spectral_radius(closed_loop_matrices(
        np.array(2 * K1 / r1.min()), np.array(2 * K2 / r2.min()), h, tau, delay, pred)))
    return AxisLoop(
        axis=axis,
        k1_range=(float(G1.min()), float(G1.max())),
        k2_range=(float(G2.min()), float(G2.max())),
        xi1_edge=e1,
        xi2_edge=e2,
        radius_at_zero=r0,
        worst_radius=float(rad[idx]),
        worst_k1=float(G1[idx]),
        worst_k2=float(G2[idx]),
        unbounded=unbounded,
    )


def critical_xi(K1: float, K2: float, rho1_inf: float, rho2_inf: float, h: float, tau: float,
                delay: int, points: int = 400) -> float:
    """Smallest |xi| (both levels together) at which the loop at rho_inf loses stability (1: never)."""
    xs = np.linspace(0.0, XI_GRID_MAX, points)
    g = 1.0 / (1.0 - xs * xs)
    rad = spectral_radius(closed_loop_matrices(2 * K1 / rho1_inf * g, 2 * K2 / rho2_inf * g, h, tau, delay))
    bad = np.flatnonzero(rad >= 1.0)
    return float(xs[bad[0]]) if bad.size else 1.0


def gain_margin(K1: float, K2: float, rho1: NDArray[np.float64], rho2: NDArray[np.float64],
                v_max: float, a_max: float, h: float, tau: float, delay: int,
                points: int = 12, upper: float = 8.0, pred: Prediction | None = None) -> float:
    """Largest factor by which every reachable local gain may grow with the loop still stable.

    Scales both levels' gains together (saturation edges fixed); 1.0 means already unstable.
    """
    def stable(g: float) -> bool:
        a = worst_case_radius("-", K1 * g, K2 * g, rho1, rho2, v_max * g, a_max * g, h, tau, delay,
                              points, pred)
        return a.worst_radius < 1.0 and not a.unbounded

    if not stable(1.0):
        return 1.0
    lo, hi = 1.0, upper
    if stable(hi):
        return hi
    for _ in range(12):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo
