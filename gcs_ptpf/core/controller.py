"""Formation controller (15), (18), (19) with saturation: pure functions on (N, 3) arrays.

::

    e1 = P - q1 - delta                        (15)
    xi1 = e1 / rho1,  r1 = ln((1+xi1)/(1-xi1))  (17)
    v  = -K1 r1  [+ q2]                         (18), clamped to |v| <= v_max
    e2 = Q - v - gamma                          (15)
    xi2 = e2 / rho2,  r2 likewise               (17)
    u  = -K2 r2 + u_av  [+ dq2]                 (19), saturated to |u| <= a_max

The bracketed feed-forward of the filter's own velocity and acceleration estimates is off for
the paper's missions (gamma carries the constant reference velocity there) and on for curved
paths, where a constant gamma cannot. The clamp on v and the saturation on u are ours: a real
vehicle has a speed and an acceleration limit, and the sampled-loop design check
(:mod:`gcs_ptpf.design.check`) uses them to bound the barrier's local gain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.envelope import XI_CLIP
from gcs_ptpf.core.jit import choose, kernel


@dataclass(frozen=True)
class ControllerParams:
    """Gains (3,) per axis and limits. The paper: K1 = [10, 15, 3], K2 = [5, 10, 10]."""

    K1: NDArray[np.float64]
    K2: NDArray[np.float64]
    v_max: float = np.inf
    a_max: float = np.inf
    feedforward: bool = False

    def __post_init__(self) -> None:
        for name in ("K1", "K2"):
            k = np.asarray(getattr(self, name))
            if k.shape != (3,) or not np.all(np.isfinite(k)) or np.any(k <= 0):
                raise ValueError(f"controller.{name} must be three finite gains > 0, got {k.tolist()}")
        if not self.v_max > 0:
            raise ValueError("controller.v_max must be > 0")
        if not self.a_max > 0:
            raise ValueError("controller.a_max must be > 0")


#: rows of the (7, N, 3) terms array filled by :func:`control_kernel`
TERM_ROWS = ("e1", "xi1", "v", "e2", "xi2", "r2", "u_track")


@dataclass
class ControlTerms:
    """Everything one evaluation of (15)-(19) computes, as views of one (7, N, 3) array."""

    data: NDArray[np.float64]

    @property
    def e1(self) -> NDArray[np.float64]:
        return self.data[0]

    @property
    def xi1(self) -> NDArray[np.float64]:
        return self.data[1]

    @property
    def v(self) -> NDArray[np.float64]:
        return self.data[2]

    @property
    def e2(self) -> NDArray[np.float64]:
        return self.data[3]

    @property
    def xi2(self) -> NDArray[np.float64]:
        return self.data[4]

    @property
    def r2(self) -> NDArray[np.float64]:
        return self.data[5]

    @property
    def u_track(self) -> NDArray[np.float64]:
        return self.data[6]


@kernel
def barrier_clipped(xi: NDArray) -> NDArray:
    """(17) with xi clipped to +-XI_CLIP: ``2 artanh(xi)``."""
    return 2.0 * np.arctanh(np.minimum(np.maximum(xi, -XI_CLIP), XI_CLIP))


@kernel
def row_norms(u: NDArray) -> NDArray:
    """Euclidean norm of each row of an (N, 3) array."""
    return np.sqrt(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1] + u[:, 2] * u[:, 2])


@kernel
def clamp_rows(u: NDArray, limit: float) -> NDArray:
    """Scale rows with norm > limit down to it (direction kept); ``limit = inf`` passes through."""
    if not np.isfinite(limit):
        return u
    n = row_norms(u)
    scale = np.minimum(1.0, limit / np.maximum(n, 1e-300))
    return u * scale.reshape(-1, 1)


@kernel
def control_kernel(
    P: NDArray, Q: NDArray, q1: NDArray, q2: NDArray, delta: NDArray, gamma: NDArray,
    rho1: NDArray, rho2: NDArray, K1: NDArray, K2: NDArray, v_max: float, feedforward: bool,
    out: NDArray,
) -> None:
    """(15), (17), (18) and the tracking term of (19) into ``out`` (7, N, 3) (rows TERM_ROWS)."""
    e1 = P - q1 - delta
    xi1 = e1 / rho1
    v = -K1 * barrier_clipped(xi1)
    if feedforward:
        v = v + q2
    v = clamp_rows(v, v_max)
    e2 = Q - v - gamma
    xi2 = e2 / rho2
    r2 = barrier_clipped(xi2)
    out[0] = e1
    out[1] = xi1
    out[2] = v
    out[3] = e2
    out[4] = xi2
    out[5] = r2
    out[6] = -K2 * r2


@kernel
def saturate_kernel(u: NDArray, a_max: float) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """``|u| <= a_max`` per vehicle (norm, direction kept); NaN/inf entries become zero.

    Returns ``(u_sat, raw_norm, saturated, nonfinite)``; ``raw_norm`` is after zeroing.
    """
    bad = ~np.isfinite(u)
    nonfinite = bad[:, 0] | bad[:, 1] | bad[:, 2]
    uu = np.where(bad, 0.0, u)
    n = row_norms(uu)
    saturated = n > a_max
    scale = np.where(saturated, a_max / np.maximum(n, 1e-300), 1.0)
    return uu * scale.reshape(-1, 1), n, saturated, nonfinite


def formation_control(
    P: NDArray, Q: NDArray, q1: NDArray, q2: NDArray, delta: NDArray, gamma: NDArray,
    rho1: NDArray, rho2: NDArray, params: ControllerParams,
) -> ControlTerms:
    """(15), (17), (18) and the tracking term of (19) for all vehicles (no avoidance)."""
    out = np.empty((7, P.shape[0], 3))
    choose(control_kernel, P.shape[0])(P, Q, q1, q2, delta, gamma, np.asarray(rho1, dtype=float),
                   np.asarray(rho2, dtype=float), params.K1, params.K2, float(params.v_max),
                   bool(params.feedforward), out)
    return ControlTerms(out)


def saturate_command(u: NDArray, a_max: float) -> NDArray:
    """|u| <= a_max per vehicle (norm, direction kept); non-finite entries become zero."""
    uu = np.ascontiguousarray(u, dtype=float)
    return choose(saturate_kernel, uu.shape[0])(uu, float(a_max))[0]
