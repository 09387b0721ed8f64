"""Collision prediction (4)-(8) and a bounded, correctly signed repulsion for (19).

Moving spherical obstacles b = 1..M (centre P_ob, velocity Q_ob, radius R_b); all pairs with
the N vehicles are computed at once, as (N, M) arrays: no Python loop over vehicles or
obstacles.

Prediction, as corrected (docs/equations.md):

- (4) ``Q_ib = (Q_i - Q_ob) . n_ib``, ``n_ib = (P_i - P_ob) / |P_i - P_ob|``; negative when closing.
- (5) time of closest approach ``dt = -(P_i - P_ob).(Q_i - Q_ob) / |Q_i - Q_ob|^2``, clipped to
  ``[0, horizon]`` (a past approach is no threat; the far future is not worth a manoeuvre) and 0
  when the relative speed is ~0 (the printed (5) divides by it).
- (6), (7) ``beta_ib = 1`` iff the predicted miss distance ``|P_i - P_ob + (Q_i - Q_ob) dt|``
  is ``<= R_b + dis_saf``.
- (8) braking distance, with the physical sign: ``dis_brake = max(0, -Q_ib)^2 / (2 a_brake)``
  (the printed ``Q_ib^2 / (-2 a_max)`` is negative: an approaching vehicle would look farther).

Repulsion (replaces the printed avoidance term of (19), which divides by the barrier error r2
and multiplies by the vehicle's own velocity: impulses of 1e3-1e4 m/s^2 when tracking is good,
and no push on an axis the vehicle is not already moving along). On the *clearance*
``x = |P_i - P_ob| - R_b - dis_brake``, with the C1 potential
``phi(x) = ln(dis_saf / x) + x / dis_saf - 1`` on ``(0, dis_saf]`` (0 beyond), the push is::

    u_av,i = K3 * sum_b beta_ib * (1 / max(x, x_min) - 1 / dis_saf) * (grad_P x + grad_Q x)

    grad_P x = n + (max(0, -Q_ib) / a_brake) * Q_perp / |P_i - P_ob|      (29), corrected
    grad_Q x = (max(0, -Q_ib) / a_brake) * n                                 (30), corrected

``Q_perp = Q_i - Q_ob - Q_ib n`` is the relative velocity across the line of sight. The push is
zero at the edge of the safety zone (no jolt on entry), grows as the clearance shrinks, and is
bounded by ``K3 (1/x_min - 1/dis_saf) GRAD_CAP`` per obstacle (the gradient's norm is capped, as a
fast crossing makes ``c Q_perp / d`` large): a bounded term in (19), which
the paper's proof absorbs like the disturbance (so the envelopes still hold). The velocity-aware
terms steer across the line of sight and brake the closing speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_ptpf.core.jit import kernel
from gcs_ptpf.core.obstacles import (
    CYLINDER,
    SPHERE,
    ObstacleArrays,
    axis_distance,
    capsule_approach,
)

#: cap on |grad_P x + grad_Q x| per pair, so the push is bounded whatever the crossing speed
GRAD_CAP = 3.0


@dataclass(frozen=True)
class AvoidanceParams:
    """Collision prediction and repulsion settings (paper: dis_saf = 1 m, K3 = 15)."""

    # The defaults are the mission's ([avoidance], docs/missions.md); the metadata holds the
    # mission file's checks (gcs_ptpf/config_reader.py read_fields), ``toml=False``: not a key.
    K3: NDArray[np.float64] = field(default_factory=lambda: np.full(3, 15.0), metadata={"gt": 0})
    dis_saf: float = field(default=1.0, metadata={"gt": 0})
    horizon: float = field(default=5.0, metadata={"ge": 0})
    a_brake: float = field(default=10.0, metadata={
        "gt": 0, "derived": "`vehicles.a_max` (10 when inf)"})
    min_clearance: float = field(default=0.1, metadata={"gt": 0})
    rel_speed_eps: float = field(default=1e-6, metadata={"toml": False})
    form: str = field(default="bounded", metadata={"choices": ("bounded", "printed-experimental")})
    sigma_epsilon: float = field(default=0.05, metadata={"gt": 0})  # the printed form's sigma (9)
    # Vehicle-vehicle avoidance (gcs_ptpf/core/separation.py, docs/separation.md): the other
    # vehicles are moving obstacles of radius ``separation`` (centre distance wanted).
    vehicles: bool = True
    separation: float = field(default=1.5, metadata={"toml": False})  # m, vehicles.separation
    #: m: active when the predicted miss < separation + this (> min_clearance: checked below)
    vehicle_margin: float = field(default=1.5, metadata={"gt": 0})
    #: m/s^2: bound on the sum of a vehicle's vehicle pushes
    vehicle_cap: float = field(default=10.0, metadata={
        "gt": 0, "derived": "`controller.a_max` (else the default `a_brake`)"})
    #: weight of the sidestep to the right of the line of sight
    vehicle_lateral: float = field(default=0.5, metadata={"ge": 0})

    def __post_init__(self) -> None:
        if not self.dis_saf > 0:
            raise ValueError("avoidance.dis_saf must be > 0")
        if not self.horizon >= 0:
            raise ValueError("avoidance.horizon must be >= 0")
        if not self.a_brake > 0:
            raise ValueError("avoidance.a_brake must be > 0")
        if not 0 < self.min_clearance < self.dis_saf:
            raise ValueError("avoidance.min_clearance must be in (0, dis_saf)")
        if self.vehicles:
            if not self.separation > 0:
                raise ValueError("vehicles.separation must be > 0")
            if not self.vehicle_margin > self.min_clearance:
                raise ValueError("avoidance.vehicle_margin must be > avoidance.min_clearance")
            if not 0 < self.vehicle_cap < math.inf:
                raise ValueError("avoidance.vehicle_cap must be finite and > 0")
            if not self.vehicle_lateral >= 0:
                raise ValueError("avoidance.vehicle_lateral must be >= 0")
        if self.form not in ("bounded", "printed-experimental"):
            raise ValueError(
                f"avoidance.form must be 'bounded' or 'printed-experimental', got {self.form!r}"
            )


@dataclass(frozen=True)
class Prediction:
    """Per vehicle-obstacle pair quantities of (4)-(8), shape (N, M)."""

    distance: NDArray[np.float64]  # |P_i - P_ob|
    closing: NDArray[np.float64]  # Q_ib of (4)
    time_to_closest: NDArray[np.float64]  # dt of (5), clipped
    miss_distance: NDArray[np.float64]  # dis_min of (7)
    threat: NDArray[np.bool_]  # beta of (6)
    brake_distance: NDArray[np.float64]  # dis_brake of (8), corrected
    clearance: NDArray[np.float64]  # x = distance - R - dis_brake


def avoidance_constants(params: AvoidanceParams) -> NDArray[np.float64]:
    """The kernels' constant vector [dis_saf, horizon, a_brake, min_clearance, eps, sigma_eps]."""
    return np.array([params.dis_saf, params.horizon, params.a_brake, params.min_clearance,
                     params.rel_speed_eps, params.sigma_epsilon])


def vehicle_constants(params: AvoidanceParams | None) -> NDArray[np.float64]:
    """The vehicle-avoidance constant vector ``vc`` of :mod:`gcs_ptpf.core.separation`
    ([on, separation, margin, horizon, a_brake, min_clearance, eps, cap, lateral, loops, block]);
    off when ``params`` is None or ``params.vehicles`` is false; ``loops`` and ``block`` (0 here)
    are set by the caller (compiled twin; rows = all vehicles in batch blocks)."""
    if params is None:
        return np.array([0.0, 1.5, 1.0, 0.0, 10.0, 0.1, 1e-6, 10.0, 0.0, 0.0, 0.0])
    return np.array([1.0 if params.vehicles else 0.0, params.separation, params.vehicle_margin,
                     params.horizon, params.a_brake, params.min_clearance, params.rel_speed_eps,
                     params.vehicle_cap, params.vehicle_lateral, 0.0, 0.0])


@kernel
def pair_prediction(
    rel: NDArray, vrel: NDArray, radius: NDArray, c: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray]:
    """(4)-(8) for K vehicle-obstacle pairs from their relative positions and velocities (K, 3)
    and radii (K,): d, Q_ib, dt, dis_min, beta, dis_brake, clearance (K,) and n_ib (K, 3)."""
    k = rel.shape[0]
    d = np.sqrt((rel * rel).sum(axis=1))
    unit = rel / np.maximum(d, 1e-12).reshape(k, 1)
    closing = (vrel * unit).sum(axis=1)
    v2 = (vrel * vrel).sum(axis=1)
    moving = v2 > c[4]
    dt = np.where(moving, -(rel * vrel).sum(axis=1) / np.where(moving, v2, 1.0), 0.0)
    dt = np.minimum(np.maximum(dt, 0.0), c[1])
    miss = rel + vrel * dt.reshape(k, 1)
    dmin = np.sqrt((miss * miss).sum(axis=1))
    threat = dmin <= radius + c[0]
    approach = np.maximum(-closing, 0.0)
    brake = approach * approach / (2.0 * c[2])
    clearance = d - radius - brake
    return d, closing, dt, dmin, threat, brake, clearance, unit


@kernel
def pair_gradients(
    d: NDArray, closing: NDArray, unit: NDArray, vrel: NDArray, a_brake: float
) -> tuple[NDArray, NDArray]:
    """Gradients (K, 3) of the clearance ``x = d - R - max(0, -Q_ib)^2 / (2 a)`` w.r.t. P_i and
    Q_i: (29) and (30) corrected, ``n + c Q_perp / d`` and ``c n`` with ``c = max(0, -Q_ib)/a``
    and ``Q_perp = Q_i - Q_ob - Q_ib n`` the relative velocity across the line of sight."""
    k = d.shape[0]
    cc = (np.maximum(-closing, 0.0) / a_brake).reshape(k, 1)
    q_perp = vrel - closing.reshape(k, 1) * unit
    return unit + cc * q_perp / np.maximum(d, 1e-12).reshape(k, 1), cc * unit


@kernel
def obstacle_pairs(
    P: NDArray, Q: NDArray, ob: ObstacleArrays, ii: NDArray, bb: NDArray, c: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray,
           NDArray]:
    """(4)-(8) for K vehicle-obstacle pairs (vehicle ``ii``, obstacle ``bb``), every obstacle
    a vertical capsule (:mod:`gcs_ptpf.core.obstacles`): (4) and (8) on the line of sight to the
    nearest point of the obstacle's axis segment, (5)-(7) the closest approach of the path to
    the segment (:func:`~gcs_ptpf.core.obstacles.capsule_approach`). A sphere (height 0) gets
    the printed (4)-(8) with P_ob its centre, bit for bit. Returns d, Q_ib, dt, dis_min, beta,
    dis_brake, clearance (K,), n_ib, Q_i - Q_ob (K, 3) and ``beside`` (K,): the nearest axis
    point is inside the segment (a cylinder's side: n_ib is horizontal)."""
    base = P[ii] - ob.position[bb]
    vrel = Q[ii] - ob.velocity[bb]
    h = ob.height[bb]
    rad = ob.radius[bb]
    w = base[:, 2]
    beside = (w > 0.0) & (w < h)
    rel = base.copy()
    rel[:, 2] -= np.minimum(np.maximum(w, 0.0), h)
    d, closing, dt, dmin, threat, brake, clearance, unit = pair_prediction(rel, vrel, rad, c)
    tall = h > 0.0
    if tall.any():
        dt_c, dmin_c, _now = capsule_approach(base, vrel, h, c)
        dt = np.where(tall, dt_c, dt)
        dmin = np.where(tall, dmin_c, dmin)
        threat = dmin <= rad + c[0]
    return d, closing, dt, dmin, threat, brake, clearance, unit, vrel, beside


@kernel
def obstacle_gradients(
    d: NDArray, closing: NDArray, unit: NDArray, vrel: NDArray, beside: NDArray, a_brake: float
) -> tuple[NDArray, NDArray]:
    """:func:`pair_gradients` for obstacle pairs: beside a cylinder the line of sight is
    horizontal and does not turn as the vehicle moves vertically, so the derivative of n_ib in
    (29) drops the vertical relative velocity: ``Q_perp -= (Q_perp . e_z) e_z`` there."""
    gP, gQ = pair_gradients(d, closing, unit, vrel, a_brake)
    if beside.any():
        cc = np.maximum(-closing, 0.0) / a_brake
        gP[:, 2] -= np.where(beside, cc * vrel[:, 2] / np.maximum(d, 1e-12), 0.0)
    return gP, gQ


@kernel
def all_pairs(n: int, m: int) -> tuple[NDArray, NDArray]:
    """Every (vehicle, obstacle) pair, vehicle-major: indices (n m,) each."""
    ii = np.repeat(np.arange(n), m)
    bb = np.arange(n * m) % max(m, 1)
    return ii, bb


@kernel
def prediction_kernel(
    P: NDArray, Q: NDArray, ob: ObstacleArrays, c: NDArray
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray,
           NDArray]:
    """(4)-(8) for all N x M pairs (:func:`obstacle_pairs`). Returns d, Q_ib, dt, dis_min,
    beta, dis_brake, clearance (N, M), n_ib, Q_i - Q_ob (N, M, 3) and beside (N, M)."""
    n, m = P.shape[0], ob.position.shape[0]
    ii, bb = all_pairs(n, m)
    d, closing, dt, dmin, threat, brake, clearance, unit, vrel, beside = obstacle_pairs(
        P, Q, ob, ii, bb, c)
    return (d.reshape(n, m), closing.reshape(n, m), dt.reshape(n, m), dmin.reshape(n, m),
            threat.reshape(n, m), brake.reshape(n, m), clearance.reshape(n, m),
            unit.reshape(n, m, 3), vrel.reshape(n, m, 3), beside.reshape(n, m))


@kernel
def repulsion_kernel(
    P: NDArray, Q: NDArray, ob: ObstacleArrays, K3: NDArray, c: NDArray,
) -> tuple[NDArray, NDArray]:
    """Bounded, velocity-aware repulsion (N, 3) and the (N, M) mask of active pairs.

    Broad phase on all N x M distances to the obstacles' axes (a push needs
    ``d - R <= dis_saf + dis_brake``, and ``dis_brake`` is bounded by the fastest closing
    speed), then (4)-(8) and the push for the candidate pairs only: O(N M) array work plus
    O(candidates), no Python loop over pairs.
    """
    n, m = P.shape[0], ob.position.shape[0]
    active = np.zeros((n, m), dtype=np.bool_)
    u = np.zeros((n, 3))
    if n == 0 or m == 0:
        return u, active
    Q_ob = ob.velocity
    vmax = np.sqrt((Q * Q).sum(axis=1).max()) + np.sqrt((Q_ob * Q_ob).sum(axis=1).max())
    reach = c[0] + vmax * vmax / (2.0 * c[2])
    gap = axis_distance(P, ob) - ob.radius.reshape(1, m)
    ii, bb = np.nonzero(gap <= reach)
    if ii.size == 0:
        return u, active
    d, closing, _dt, _dmin, threat, _brake, clearance, unit, vrel, beside = obstacle_pairs(
        P, Q, ob, ii, bb, c)
    on = threat & (clearance <= c[0])
    if not on.any():
        return u, active
    gP, gQ = obstacle_gradients(d, closing, unit, vrel, beside, c[2])
    grad = gP + gQ
    # Bounded by construction: a fast crossing makes c |Q_perp| / d large; cap the direction's norm.
    gnorm = np.sqrt((grad * grad).sum(axis=1))
    grad = grad * np.minimum(1.0, GRAD_CAP / np.maximum(gnorm, 1e-12)).reshape(-1, 1)
    x = np.maximum(clearance, c[3])
    mag = np.where(on, 1.0 / x - 1.0 / c[0], 0.0)
    push = grad * mag.reshape(-1, 1) * K3
    sel = np.nonzero(on)[0]
    for j in sel:  # few active pairs; a vehicle may be pushed by several obstacles
        u[ii[j]] += push[j]
        active[ii[j], bb[j]] = True
    return u, active


@kernel
def printed_avoidance_kernel(
    P: NDArray, Q: NDArray, ob: ObstacleArrays, K3: NDArray, c: NDArray, r2: NDArray,
    mu2: NDArray, a_max: float,
) -> tuple[NDArray, NDArray]:
    """EXPERIMENTAL: the avoidance term of (19) as printed; see :func:`printed_avoidance_experimental`."""
    n, m = P.shape[0], ob.position.shape[0]
    d, closing, _dt, _dmin, threat, _brake, _clear, unit, vrel, _beside = prediction_kernel(
        P, Q, ob, c)
    radius = ob.radius
    z = d + closing * closing / (2.0 * a_max)  # dis - dis_brake with the printed sign of (8)
    eps = c[5]
    sig = (np.sqrt(1.0 + eps * z * z) - 1.0) / eps  # (9)
    reach = radius.reshape(1, m) + c[0]
    active = threat & (sig <= reach)
    if not active.any():
        return np.zeros((n, 3)), active
    phi = np.where(active, reach / np.maximum(sig, 1e-12), 0.0)  # (31)
    grad_sigma = z / np.sqrt(1.0 + eps * z * z)  # (32)
    q_perp = vrel - closing.reshape(n, m, 1) * unit
    g = unit + (closing / a_max / np.maximum(d, 1e-12)).reshape(n, m, 1) * q_perp  # (29)
    total = ((phi * grad_sigma).reshape(n, m, 1) * (2.0 * g)).sum(axis=1)  # (29) + (30) as (29)
    safe_r2 = np.where(np.abs(r2) < 1e-12, np.where(r2 < 0, -1e-12, 1e-12), r2)
    return -K3 * total * Q / (safe_r2 * mu2), active


def obstacle_arrays(
    P_ob: ArrayLike, Q_ob: ArrayLike, radius: ArrayLike, height: ArrayLike | None = None
) -> ObstacleArrays:
    """Spheres (``height`` None) or capsules as the kernels take them."""
    p, v, r = _f(P_ob, Q_ob, radius)
    m = r.shape[0]
    h = np.zeros(m) if height is None else np.ascontiguousarray(height, dtype=float).reshape(m)
    kind = np.where(h > 0, CYLINDER, SPHERE).astype(np.int64)
    return ObstacleArrays(p.reshape(-1, 3), v.reshape(-1, 3), r.reshape(-1), h, kind)


def predict_collisions(
    P: NDArray[np.float64],
    Q: NDArray[np.float64],
    P_ob: NDArray[np.float64],
    Q_ob: NDArray[np.float64],
    radius: NDArray[np.float64],
    params: AvoidanceParams,
    height: NDArray[np.float64] | None = None,
) -> tuple[Prediction, NDArray[np.float64], NDArray[np.float64]]:
    """Collision prediction (4)-(8) for all N x M pairs; also returns n_ib and Q_i - Q_ob.
    ``height`` (M,): the obstacles are vertical capsules (cylinders) of these heights."""
    p, q = _f(P, Q)
    d, closing, dt, dmin, threat, brake, clearance, unit, vrel, _b = prediction_kernel(
        p, q, obstacle_arrays(P_ob, Q_ob, radius, height), avoidance_constants(params))
    return Prediction(d, closing, dt, dmin, threat, brake, clearance), unit, vrel


def clearance_and_gradients(
    P: NDArray[np.float64],
    Q: NDArray[np.float64],
    P_ob: NDArray[np.float64],
    Q_ob: NDArray[np.float64],
    radius: NDArray[np.float64],
    params: AvoidanceParams,
    height: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Clearance x (N, M) after braking (8) and its gradients w.r.t. P_i and Q_i (N, M, 3)."""
    c = avoidance_constants(params)
    p, q = _f(P, Q)
    d, closing, _dt, _dmin, _thr, _brake, clearance, unit, vrel, beside = prediction_kernel(
        p, q, obstacle_arrays(P_ob, Q_ob, radius, height), c)
    n, m = clearance.shape
    gP, gQ = obstacle_gradients(d.ravel(), closing.ravel(), unit.reshape(-1, 3),
                                vrel.reshape(-1, 3), beside.ravel(), float(c[2]))
    return clearance, gP.reshape(n, m, 3), gQ.reshape(n, m, 3)


def repulsion(
    P: NDArray[np.float64],
    Q: NDArray[np.float64],
    P_ob: NDArray[np.float64],
    Q_ob: NDArray[np.float64],
    radius: NDArray[np.float64],
    params: AvoidanceParams,
    height: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Bounded, velocity-aware repulsion (N, 3) and the (N, M) mask of active pairs.

    Active pairs: predicted threat (beta = 1) and clearance within ``dis_saf``. ``height``
    (M,): the obstacles are vertical capsules (cylinders) of these heights.
    """
    p, q = _f(P, Q)
    return repulsion_kernel(p, q, obstacle_arrays(P_ob, Q_ob, radius, height),
                            np.asarray(params.K3, dtype=float), avoidance_constants(params))


def _f(*arrays: ArrayLike) -> tuple[NDArray, ...]:
    return tuple(np.ascontiguousarray(a, dtype=float) for a in arrays)


def repulsion_bound(params: AvoidanceParams, closing_speed: float = math.inf) -> float:
    """Upper bound on |u_av| per obstacle: ``max(K3) (1/x_min - 1/dis_saf) min(GRAD_CAP, 1 + 2c)``.

    ``1 + 2c`` (``c = closing_speed / a_brake``) bounds the gradient while the crossing speed is
    below the distance rate (|Q_perp| <= d); :data:`GRAD_CAP` bounds it always.
    """
    c = closing_speed / params.a_brake
    mag = 1.0 / params.min_clearance - 1.0 / params.dis_saf
    return float(np.max(params.K3)) * mag * max(min(GRAD_CAP, 1.0 + 2.0 * c), 1.0)


def printed_avoidance_experimental(
    P: NDArray[np.float64],
    Q: NDArray[np.float64],
    P_ob: NDArray[np.float64],
    Q_ob: NDArray[np.float64],
    radius: NDArray[np.float64],
    r2: NDArray[np.float64],
    mu2: NDArray[np.float64],
    params: AvoidanceParams,
    a_max: float,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """EXPERIMENTAL: the avoidance term of (19) as printed, kept only to show why it is replaced.

    ``K3 diag(1/r2) diag(1/mu2) diag(Q_i) sum_b beta (grad_P V + grad_Q V)`` with V of (11), the
    printed braking distance ``Q_ib^2 / (-2 a_max)`` inside the sigma-norm (9), phi' from (31)
    and the gradients (29)/(30) read as (29) twice. It divides by r2 (0 when tracking is good):
    do not fly it. Returned with the sign of (19) applied (u = -K2 r2 + this).
    """
    p, q = _f(P, Q)
    r2c, mu2c = _f(r2, mu2)
    return printed_avoidance_kernel(
        p, q, obstacle_arrays(P_ob, Q_ob, radius), np.asarray(params.K3, dtype=float),
        avoidance_constants(params), r2c, mu2c, float(a_max))


def gate_distance(params: AvoidanceParams, closing_speed: float) -> float:
    """Centre-to-surface distance beyond which no pair can be active (for cheap skipping)."""
    return params.dis_saf + closing_speed * closing_speed / (2.0 * params.a_brake)


def as_obstacle_arrays(
    positions: ArrayLike, velocities: ArrayLike, radii: ArrayLike
) -> tuple[NDArray, NDArray, NDArray]:
    """Validate and shape obstacle arrays: (M, 3), (M, 3), (M,)."""
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    v = np.asarray(velocities, dtype=float).reshape(-1, 3)
    r = np.asarray(radii, dtype=float).reshape(-1)
    if not (p.shape[0] == v.shape[0] == r.shape[0]):
        raise ValueError("obstacle positions, velocities and radii must have the same count")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(r))):
        raise ValueError("obstacle states must be finite")
    if np.any(r <= 0):
        raise ValueError("obstacle radii must be > 0")
    return p, v, r
