"""The predetermined-time performance function (PTPF, eq. 16) and the barrier transform (17).

PTPF (16), per error level k and axis p::

    rho(t) = (T - t) / T * (rho0 - rinf) * exp(-l t) + rinf      for t < T
    rho(t) = rinf                                                for t >= T

With the paper's settling time ``T = (rho0 - rinf) ** (1 + l)`` the first factor is the printed
``(T - t) * (rho0 - rinf) ** (-l)``, because ``(rho0 - rinf) / T = (rho0 - rinf) ** (-l)``; we
write it with ``/ T`` so that a mission may also *choose* T (a unit-consistent generalisation:
the printed formula ties seconds to metres ** (1 + l), see docs/equations.md). rho(0) = rho0,
rho is strictly decreasing on [0, T) and constant after; it is continuous at T but its
derivative jumps there (left derivative ``-(rho0 - rinf) / T * exp(-l T)``), so it is not the
"smooth" function Definition 1 asks for; nothing in the control law differentiates it.

Barrier (17): ``r = ln((1 + xi) / (1 - xi)) = 2 artanh(xi)`` with ``xi = e / rho``. It is odd,
strictly increasing and unbounded as ``|xi| -> 1``; its slope ``2 / (1 - xi^2)`` is the local
gain multiplier the sampled-loop design check (docs/sampled-design.md) has to bound.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: |xi| is clipped to this before the logarithm; every clip is counted as a violation.
XI_CLIP = 1.0 - 1e-9


def paper_settling_time(rho0: ArrayLike, rho_inf: ArrayLike, l: ArrayLike) -> NDArray[np.float64]:
    """Settling time of the printed PTPF (16): ``T = (rho0 - rinf) ** (1 + l)``."""
    gap = np.asarray(rho0, dtype=float) - np.asarray(rho_inf, dtype=float)
    return gap ** (1.0 + np.asarray(l, dtype=float))


@dataclass(frozen=True)
class Envelope:
    """PTPF (16) for the three axes of one error level; arrays of shape (3,).

    ``settling_time`` defaults to the paper's ``(rho0 - rinf) ** (1 + l)``.
    """

    rho0: NDArray[np.float64]
    rho_inf: NDArray[np.float64]
    l: NDArray[np.float64]
    settling_time: NDArray[np.float64]

    @classmethod
    def create(
        cls,
        rho0: ArrayLike,
        rho_inf: ArrayLike,
        l: ArrayLike,
        settling_time: ArrayLike | None = None,
    ) -> Envelope:
        r0 = np.broadcast_to(np.asarray(rho0, dtype=float), (3,)).copy()
        ri = np.broadcast_to(np.asarray(rho_inf, dtype=float), (3,)).copy()
        ll = np.broadcast_to(np.asarray(l, dtype=float), (3,)).copy()
        if not (np.all(np.isfinite(r0)) and np.all(np.isfinite(ri)) and np.all(np.isfinite(ll))):
            raise ValueError("envelope parameters must be finite")
        if np.any(ri <= 0):
            raise ValueError(f"rho_inf must be > 0 on every axis, got {ri.tolist()}")
        if np.any(r0 <= ri):
            raise ValueError(f"rho0 must exceed rho_inf on every axis, got {r0.tolist()} <= {ri.tolist()}")
        if np.any(ll <= 0):
            raise ValueError(f"l must be > 0 on every axis, got {ll.tolist()}")
        if settling_time is None:
            with np.errstate(over="ignore"):
                T = paper_settling_time(r0, ri, ll)
            if not np.all(np.isfinite(T)):
                raise ValueError(f"the settling time (rho0 - rho_inf)^(1 + l) overflows: {T.tolist()}; "
                                 "give settling_time explicitly")
        else:
            T = np.broadcast_to(np.asarray(settling_time, dtype=float), (3,)).copy()
            if np.any(~np.isfinite(T)) or np.any(T <= 0):
                raise ValueError(f"settling_time must be finite and > 0, got {T.tolist()}")
        return cls(r0, ri, ll, T)

    @classmethod
    def constant(cls, rho: ArrayLike) -> Envelope:
        """rho(t) = rho for all t: the paper's Fig. 8 ablation (no PTPF)."""
        r = np.broadcast_to(np.asarray(rho, dtype=float), (3,)).copy()
        # rho_inf = rho and T = 0 make (16) constant; built directly to bypass rho0 > rho_inf.
        return cls(r, r.copy(), np.ones(3), np.zeros(3))

    def rho(self, t: ArrayLike) -> NDArray[np.float64]:
        """PTPF (16) at time(s) ``t``: shape (..., 3)."""
        return ptpf(t, self.rho0, self.rho_inf, self.l, self.settling_time)

    def rho_dot(self, t: ArrayLike) -> NDArray[np.float64]:
        """d rho / dt of (16) at ``t``: shape (..., 3); the right derivative at T (zero)."""
        return ptpf_derivative(t, self.rho0, self.rho_inf, self.l, self.settling_time)


def ptpf(
    t: ArrayLike, rho0: ArrayLike, rho_inf: ArrayLike, l: ArrayLike, T: ArrayLike
) -> NDArray[np.float64]:
    """PTPF (16). Broadcasts ``t`` (...,) against parameter arrays (P,) to (..., P).

    ``T = 0`` (a constant envelope) gives ``rho_inf`` for every t.
    """
    ts = np.asarray(t, dtype=float)[..., None]
    r0, ri, ll, TT = (np.asarray(a, dtype=float) for a in (rho0, rho_inf, l, T))
    # (T - t)/T for t < T, 0 after; no division by zero, no warning context (this runs per tick)
    frac = np.maximum(TT - ts, 0.0) / np.where(TT > 0, TT, 1.0)
    return frac * (r0 - ri) * np.exp(-ll * ts) + ri


def ptpf_derivative(
    t: ArrayLike, rho0: ArrayLike, rho_inf: ArrayLike, l: ArrayLike, T: ArrayLike
) -> NDArray[np.float64]:
    """Time derivative of (16): ``-(rho0 - rinf)/T * exp(-l t) * (1 + l (T - t))`` for t < T."""
    ts = np.asarray(t, dtype=float)[..., None]
    r0, ri, ll, TT = (np.asarray(a, dtype=float) for a in (rho0, rho_inf, l, T))
    safe_T = np.where(TT > 0, TT, 1.0)
    d = -(r0 - ri) / safe_T * np.exp(-ll * ts) * (1.0 + ll * (TT - ts))
    return np.where(ts < TT, d, 0.0)


def normalized_error(e: ArrayLike, rho: ArrayLike) -> NDArray[np.float64]:
    """xi = e / rho (text after (17))."""
    return np.asarray(e, dtype=float) / np.asarray(rho, dtype=float)


def barrier(xi: ArrayLike) -> NDArray[np.float64]:
    """Barrier transform (17): ``r = ln((1 + xi) / (1 - xi))``, with xi clipped to ±XI_CLIP."""
    x = np.clip(np.asarray(xi, dtype=float), -XI_CLIP, XI_CLIP)
    return 2.0 * np.arctanh(x)


def barrier_slope(xi: ArrayLike) -> NDArray[np.float64]:
    """dr/dxi of (17): ``2 / (1 - xi^2)``; ``mu = slope / rho`` is the paper's mu (22)."""
    x = np.clip(np.asarray(xi, dtype=float), -XI_CLIP, XI_CLIP)
    return 2.0 / (1.0 - x * x)


def envelope_violations(xi: ArrayLike) -> NDArray[np.bool_]:
    """Flags of ``|xi| >= 1``: the error left its envelope (the barrier (17) clipped there)."""
    return ~(np.abs(np.asarray(xi, dtype=float)) < 1.0)  # NaN counts as a violation
