"""Leader references P_d(t) with their first two derivatives and their bounds.

The filters (12)-(13) need P_d and dP_d at the pinned agents and the bounds
``F1 = sup |dP_d|``, ``F2 = sup |ddP_d|`` per axis (our stable replacement of (14) estimates
these, see docs/equations.md). A reference therefore reports them.

- :class:`LineReference`: ``P_d(t) = start + velocity * t``, the paper's ``[0, t, 3]``.
- :class:`PathReference`: waypoints joined by straight legs whose corners are rounded by
  tangent circular arcs (fillets), flown at a cruise speed with a trapezoidal speed profile
  (accelerate from ``start_speed``, cruise, brake to a stop at the last waypoint, then hold).
  Speed is bounded by ``speed``; acceleration by ``hypot(accel, speed^2 / turn_radius)`` (the
  speed may change on an arc).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray


class Reference:
    """P_d(t), dP_d(t), ddP_d(t) for scalar or array ``t``: shape (..., 3)."""

    def position(self, t: ArrayLike) -> NDArray[np.float64]:
        raise NotImplementedError

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        raise NotImplementedError

    def acceleration(self, t: ArrayLike) -> NDArray[np.float64]:
        raise NotImplementedError

    @property
    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(F1, F2): per-axis sup |dP_d| and sup |ddP_d| over all t >= 0."""
        raise NotImplementedError


@dataclass(frozen=True)
class LineReference(Reference):
    """``P_d(t) = start + velocity * t``."""

    start: NDArray[np.float64]
    velocity_vector: NDArray[np.float64]

    @classmethod
    def create(cls, start: ArrayLike, velocity: ArrayLike) -> LineReference:
        s = np.asarray(start, dtype=float).reshape(3)
        v = np.asarray(velocity, dtype=float).reshape(3)
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(v))):
            raise ValueError("line reference start and velocity must be finite")
        return cls(s, v)

    def position(self, t: ArrayLike) -> NDArray[np.float64]:
        ts = np.asarray(t, dtype=float)[..., None]
        return self.start + ts * self.velocity_vector

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        ts = np.asarray(t, dtype=float)
        return np.broadcast_to(self.velocity_vector, (*ts.shape, 3)).copy()

    def acceleration(self, t: ArrayLike) -> NDArray[np.float64]:
        ts = np.asarray(t, dtype=float)
        return np.zeros((*ts.shape, 3))

    @property
    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return np.abs(self.velocity_vector), np.zeros(3)


@dataclass(frozen=True)
class _Segment:
    kind: str  # "line" or "arc"
    s0: float  # arc length at its start
    length: float
    p0: NDArray[np.float64]  # start point
    tangent: NDArray[np.float64]  # line direction (line) / unused (arc)
    center: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    u: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))  # center -> start, unit
    w: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))  # in-plane, 90 deg ahead
    radius: float = 0.0


@dataclass
class PathReference(Reference):
    """Waypoints with filleted corners and a trapezoidal speed profile (see module doc)."""

    waypoints: NDArray[np.float64]
    speed: float
    accel: float
    turn_radius: float = 0.0  # m; the mission default ([reference], docs/missions.md)
    start_speed: float = 0.0
    start_time: float = 0.0
    _segments: list[_Segment] = field(init=False, repr=False)
    _length: float = field(init=False, repr=False)
    _bounds: tuple[NDArray, NDArray] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        wp = np.asarray(self.waypoints, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 2:
            raise ValueError("a path needs at least two [x, y, z] waypoints")
        if not np.all(np.isfinite(wp)):
            raise ValueError("waypoints must be finite")
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"path speed must be > 0, got {self.speed}")
        if not (self.accel > 0 and math.isfinite(self.accel)):
            raise ValueError(f"path accel must be > 0, got {self.accel}")
        if not (self.turn_radius >= 0 and math.isfinite(self.turn_radius)):
            raise ValueError(f"turn_radius must be >= 0, got {self.turn_radius}")
        if not 0 <= self.start_speed <= self.speed:
            raise ValueError("start_speed must be in [0, speed]")
        if np.any(np.linalg.norm(np.diff(wp, axis=0), axis=1) < 1e-9):
            raise ValueError("consecutive waypoints must differ")
        self.waypoints = wp
        self._segments = _fillet_path(wp, self.turn_radius)
        self._length = self._segments[-1].s0 + self._segments[-1].length
        self._profile()
        self._bounds = self._sampled_bounds()

    # --- speed profile: s(t) -----------------------------------------------------------

    def _profile(self) -> None:
        v, a, v0, L = self.speed, self.accel, self.start_speed, self._length
        if v0 * v0 / (2 * a) > L:
            raise ValueError(
                f"the path is {L:.3f} m long: too short to stop from start_speed {v0} m/s at "
                f"accel {a} m/s^2 (needs {v0 * v0 / (2 * a):.3f} m)"
            )
        d_acc = (v * v - v0 * v0) / (2 * a)
        d_dec = v * v / (2 * a)
        if d_acc + d_dec > L:  # triangular profile: peak speed below cruise
            vp = math.sqrt(a * L + 0.5 * v0 * v0)
            d_acc = (vp * vp - v0 * v0) / (2 * a)
            d_dec = vp * vp / (2 * a)
            v = vp
        self._vpeak = v
        self._t_acc = (v - v0) / a
        self._t_cruise = (L - d_acc - d_dec) / v
        self._t_dec = v / a
        self._d_acc = d_acc
        self.duration = self._t_acc + self._t_cruise + self._t_dec

    def _arc_length(self, t: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        """s, ds/dt, d2s/dt2 at times t (already shifted by start_time)."""
        a, v0, v = self.accel, self.start_speed, self._vpeak
        t1 = self._t_acc
        t2 = t1 + self._t_cruise
        t3 = t2 + self._t_dec
        tc = np.clip(t, 0.0, t3)
        s = np.where(
            tc < t1,
            v0 * tc + 0.5 * a * tc * tc,
            np.where(
                tc < t2,
                self._d_acc + v * (tc - t1),
                self._d_acc + v * self._t_cruise + v * (tc - t2) - 0.5 * a * (tc - t2) ** 2,
            ),
        )
        sd = np.where(tc < t1, v0 + a * tc, np.where(tc < t2, v, v - a * (tc - t2)))
        sdd = np.where(tc < t1, a, np.where(tc < t2, 0.0, -a))
        before, after = t < 0, t >= t3
        sd = np.where(after, 0.0, np.where(before, v0, sd))
        sdd = np.where(after | before, 0.0, sdd)
        s = np.where(before, v0 * t, s)  # a moving start extends backwards along the first leg
        return s, sd, sdd

    # --- geometry: point, tangent, curvature vector at arc length s --------------------

    def _geometry(self, s: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        starts = np.array([seg.s0 for seg in self._segments])
        k = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(self._segments) - 1)
        pos = np.empty((*s.shape, 3))
        tan = np.empty((*s.shape, 3))
        curv = np.zeros((*s.shape, 3))
        for j, seg in enumerate(self._segments):
            m = k == j
            if not np.any(m):
                continue
            ds = s[m] - seg.s0
            if seg.kind == "line":
                pos[m] = seg.p0 + ds[:, None] * seg.tangent
                tan[m] = seg.tangent
            else:
                ang = ds / seg.radius
                c, sn = np.cos(ang)[:, None], np.sin(ang)[:, None]
                radial = c * seg.u + sn * seg.w  # center -> point
                pos[m] = seg.center + seg.radius * radial
                tan[m] = -sn * seg.u + c * seg.w
                curv[m] = -radial / seg.radius
        return pos, tan, curv

    def _eval(self, t: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
        ts = np.atleast_1d(np.asarray(t, dtype=float)) - self.start_time
        s, sd, sdd = self._arc_length(ts.ravel())
        pos, tan, curv = self._geometry(s)
        vel = tan * sd[:, None]
        acc = tan * sdd[:, None] + curv * (sd * sd)[:, None]
        shape = (*np.shape(t), 3)
        return pos.reshape(shape), vel.reshape(shape), acc.reshape(shape)

    def position(self, t: ArrayLike) -> NDArray[np.float64]:
        return self._eval(t)[0]

    def velocity(self, t: ArrayLike) -> NDArray[np.float64]:
        return self._eval(t)[1]

    def acceleration(self, t: ArrayLike) -> NDArray[np.float64]:
        return self._eval(t)[2]

    @property
    def length(self) -> float:
        return self._length

    @property
    def end_time(self) -> float:
        return self.start_time + self.duration

    def _sampled_bounds(self) -> tuple[NDArray, NDArray]:
        # Per-axis suprema. |dP_d| <= v_peak and |ddP_d| <= sqrt(accel^2 + (v_peak^2 / r)^2) (the
        # tangential and centripetal parts at once, when the speed changes on an arc) hold for
        # every axis the path moves on; a sample grid would miss peaks between its points.
        n = max(2000, int(self.duration * 200))
        ts = self.start_time + np.linspace(0.0, self.duration, n)
        _, vel, acc = self._eval(ts)
        centripetal = self._vpeak**2 / self.turn_radius if self.turn_radius > 0 else 0.0
        a_bound = math.hypot(self.accel, centripetal)
        moves = np.abs(vel).max(axis=0) > 0
        turns = np.abs(acc).max(axis=0) > 0
        return np.where(moves, self._vpeak, 0.0), np.where(turns, a_bound, 0.0)

    @property
    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self._bounds[0].copy(), self._bounds[1].copy()


def _fillet_path(wp: NDArray[np.float64], radius: float) -> list[_Segment]:
    """Straight legs between waypoints, each interior corner replaced by a tangent arc."""
    n = len(wp)
    legs = np.diff(wp, axis=0)
    leg_len = np.linalg.norm(legs, axis=1)
    dirs = legs / leg_len[:, None]
    cuts = np.zeros(n)  # length of each leg eaten by the fillet at waypoint k
    turns = np.zeros(n)
    for k in range(1, n - 1):
        turn = math.acos(float(np.clip(dirs[k - 1] @ dirs[k], -1.0, 1.0)))
        if turn > math.pi - 1e-6:
            raise ValueError(f"waypoint {k + 1}: the path reverses; add an intermediate waypoint")
        turns[k] = turn
        cuts[k] = radius * math.tan(turn / 2) if radius > 0 and turn > 1e-9 else 0.0
    for k in range(n - 1):
        if cuts[k] + cuts[k + 1] > leg_len[k] + 1e-9:
            raise ValueError(
                f"leg {k + 1} (waypoints {k + 1}-{k + 2}) is {leg_len[k]:.3f} m, shorter than the "
                f"{cuts[k] + cuts[k + 1]:.3f} m its turns of radius {radius} need"
            )
    segs: list[_Segment] = []
    s = 0.0
    for k in range(n - 1):
        a = wp[k] + cuts[k] * dirs[k]
        b = wp[k + 1] - cuts[k + 1] * dirs[k]
        length = float(np.linalg.norm(b - a))
        if length > 1e-12:
            segs.append(_Segment("line", s, length, a, dirs[k].copy()))
            s += length
        if cuts[k + 1] > 0:
            turn = turns[k + 1]
            bis = dirs[k + 1] - dirs[k]
            bis /= np.linalg.norm(bis)
            center = wp[k + 1] + bis * (radius / math.cos(turn / 2))
            u = (b - center) / radius
            segs.append(_Segment("arc", s, radius * turn, b, np.zeros(3), center, u, dirs[k].copy(), radius))
            s += radius * turn
    return segs
