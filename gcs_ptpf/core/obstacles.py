"""Obstacles: one struct of arrays for every kind, and the geometry the kernels share.

Two kinds (docs/obstacles.md):

- ``sphere``: a bird or a balloon, centre ``position`` moving at constant ``velocity``
  (``P_ob(t) = P_ob(0) + Q_ob t``, the paper's obstacles), radius ``R``;
- ``cylinder``: a static vertical cylinder (a tree, a pole, a mast) standing on the ground:
  ``position`` = its base centre (x, y, ground z), radius ``R``, ``height`` h.

The kernels see each obstacle as a *vertical capsule*: the points within ``R`` of its axis
segment ``position + w e_z``, ``0 <= w <= height``. A sphere is the capsule of height 0, so one
code path serves both kinds, and the sphere's numbers are exactly those of the printed
(4)-(8) with ``P_ob`` its centre. For a vehicle beside a cylinder (``0 < z - z_base < h``) the
nearest point of the axis is at the vehicle's height and the capsule's surface is the
cylinder's; above the top the capsule adds a rounded cap of at most ``R`` over the flat top
(conservative: a vehicle never comes closer to the real cylinder than the kernels think).

The kernels take an :class:`ObstacleArrays` (a NamedTuple of arrays: numba passes it to
nopython code as one typed argument); :class:`ObstacleField` (the mission's obstacles over
time) and :class:`Obstacles` (a snapshot) are the Python-side value objects that make them.
Adding a kind: docs/how-to-add.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gcs_ptpf.core.jit import kernel

SPHERE, CYLINDER = 0, 1
#: kind names, indexed by kind code (mission files name them)
KINDS = ("sphere", "cylinder")


class ObstacleArrays(NamedTuple):
    """The obstacles at one instant, as the kernels take them (M obstacles)."""

    position: NDArray  # (M, 3) sphere centre / cylinder base centre (x, y, ground z)
    velocity: NDArray  # (M, 3) (0 for a cylinder)
    radius: NDArray  # (M,)
    height: NDArray  # (M,) length of the axis segment above ``position`` (0: a sphere)
    kind: NDArray  # (M,) int64 kind code (SPHERE, CYLINDER)


def _col(a: ArrayLike | None, m: int, dtype: type = float) -> NDArray:
    if isinstance(a, np.ndarray) and a.dtype == dtype and a.shape == (m,) and a.flags.c_contiguous:
        return a  # the per-tick snapshot (ObstacleField.at) passes its own arrays on: no copy
    return np.zeros(m, dtype=dtype) if a is None else np.ascontiguousarray(a, dtype=dtype).reshape(m)


@dataclass(frozen=True)
class Obstacles:
    """A snapshot of obstacle states at one instant (``height``, ``kind``: spheres if None)."""

    position: NDArray[np.float64]  # (M, 3)
    velocity: NDArray[np.float64]  # (M, 3)
    radius: NDArray[np.float64]  # (M,)
    height: NDArray[np.float64] | None = None  # (M,)
    kind: NDArray[np.int64] | None = None  # (M,)

    def __post_init__(self) -> None:
        m = self.radius.shape[0]
        object.__setattr__(self, "height", _col(self.height, m))
        object.__setattr__(self, "kind", _col(self.kind, m, np.int64))

    @property
    def count(self) -> int:
        return self.radius.shape[0]

    def arrays(self) -> ObstacleArrays:
        """The kernels' form (contiguous float arrays)."""
        assert self.height is not None and self.kind is not None
        return ObstacleArrays(np.ascontiguousarray(self.position, dtype=float),
                              np.ascontiguousarray(self.velocity, dtype=float),
                              np.ascontiguousarray(self.radius, dtype=float), self.height, self.kind)

    def with_spheres(self, position: ArrayLike, velocity: ArrayLike, radius: ArrayLike) -> Obstacles:
        """These obstacles plus moving spheres (e.g. the aircraft reported by ADS-B), appended."""
        p = np.asarray(position, dtype=float).reshape(-1, 3)
        assert self.height is not None and self.kind is not None
        return Obstacles(np.vstack([self.position, p]),
                         np.vstack([self.velocity, np.asarray(velocity, dtype=float).reshape(-1, 3)]),
                         np.concatenate([self.radius, np.asarray(radius, dtype=float).reshape(-1)]),
                         np.concatenate([self.height, np.zeros(p.shape[0])]),
                         np.concatenate([self.kind, np.full(p.shape[0], SPHERE, dtype=np.int64)]))


NO_OBSTACLES = Obstacles(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))


@dataclass(frozen=True)
class ObstacleField:
    """The mission's obstacles over time: ``P_ob(t) = P_ob(0) + Q_ob t`` (cylinders: Q_ob = 0)."""

    position0: NDArray[np.float64]  # (M, 3)
    velocity: NDArray[np.float64]  # (M, 3)
    radius: NDArray[np.float64]  # (M,)
    height: NDArray[np.float64] | None = None  # (M,) 0 for a sphere
    kind: NDArray[np.int64] | None = None  # (M,)

    def __post_init__(self) -> None:
        m = self.radius.shape[0]
        object.__setattr__(self, "height", _col(self.height, m))
        object.__setattr__(self, "kind", _col(self.kind, m, np.int64))

    @classmethod
    def empty(cls) -> ObstacleField:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    @property
    def count(self) -> int:
        return self.radius.shape[0]

    @property
    def cylinders(self) -> NDArray[np.bool_]:
        """(M,) which obstacles are cylinders."""
        return self.kind == CYLINDER  # type: ignore[return-value]

    def at(self, t: float) -> Obstacles:
        return Obstacles(self.position0 + self.velocity * t, self.velocity, self.radius,
                         self.height, self.kind)

    def positions(self, t: ArrayLike) -> NDArray[np.float64]:
        """Obstacle positions (sphere centres, cylinder base centres) at times t: (..., M, 3)."""
        ts = np.asarray(t, dtype=float)[..., None, None]
        return self.position0 + self.velocity * ts

    def arrays_at(self, position: NDArray[np.float64]) -> ObstacleArrays:
        """The kernels' form with the given positions (M, 3), e.g. one row of :meth:`positions`."""
        assert self.height is not None and self.kind is not None
        return ObstacleArrays(np.ascontiguousarray(position, dtype=float),
                              np.ascontiguousarray(self.velocity, dtype=float),
                              np.ascontiguousarray(self.radius, dtype=float), self.height, self.kind)


def as_obstacle_field(
    positions: ArrayLike, velocities: ArrayLike, radii: ArrayLike,
    heights: ArrayLike | None = None, kinds: ArrayLike | None = None,
) -> ObstacleField:
    """Validated obstacles: (M, 3), (M, 3), (M,), heights (M,) >= 0 (0 for spheres), kinds (M,)."""
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    v = np.asarray(velocities, dtype=float).reshape(-1, 3)
    r = np.asarray(radii, dtype=float).reshape(-1)
    m = r.shape[0]
    h = _col(heights, m) if heights is not None else np.zeros(m)
    k = _col(kinds, m, np.int64) if kinds is not None else np.zeros(m, dtype=np.int64)
    if not (p.shape[0] == v.shape[0] == m == h.shape[0] == k.shape[0]):
        raise ValueError("obstacle positions, velocities, radii, heights and kinds must have the same count")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(r))
            and np.all(np.isfinite(h))):
        raise ValueError("obstacle states must be finite")
    if np.any(r <= 0):
        raise ValueError("obstacle radii must be > 0")
    if np.any(h < 0) or np.any((k == CYLINDER) & (h <= 0)):
        raise ValueError("cylinder heights must be > 0")
    if np.any((k == CYLINDER) & np.any(v != 0, axis=1)):
        raise ValueError("cylinders are static: their velocity must be 0")
    return ObstacleField(p, v, r, h, k)


# --- geometry kernels (numpy; numba-compatible) ------------------------------------------------


@kernel
def axis_offsets(P: NDArray, ob: ObstacleArrays) -> NDArray:
    """Each vehicle's offset (N, M, 3) from the nearest point of each obstacle's axis segment:
    ``P_i - (P_ob + w e_z)``, ``w = clip(z_i - z_ob, 0, h)`` (a sphere: ``P_i - P_ob``)."""
    n, m = P.shape[0], ob.position.shape[0]
    rel = P.reshape(n, 1, 3) - ob.position.reshape(1, m, 3)
    w = np.minimum(np.maximum(rel[:, :, 2], 0.0), ob.height.reshape(1, m))
    rel[:, :, 2] -= w
    return rel


@kernel
def axis_distance(P: NDArray, ob: ObstacleArrays) -> NDArray:
    """Distance (N, M) from each vehicle to each obstacle's axis segment (a sphere: its
    centre); the capsule's clearance is this minus the radius."""
    rel = axis_offsets(P, ob)
    return np.sqrt((rel * rel).sum(axis=2))


@kernel
def capsule_approach(
    rel: NDArray, vrel: NDArray, h: NDArray, c: NDArray
) -> tuple[NDArray, NDArray, NDArray]:
    """(5)-(7) for K pairs against a vertical axis segment: the time ``dt`` in ``[0, horizon]``
    of closest approach of the straight path ``rel + vrel s`` (``rel`` from the segment's base,
    ``vrel`` the relative velocity) to the segment ``w e_z``, ``0 <= w <= h``, the miss
    distance ``dis_min`` there, and the offset (K, 3) from the nearest axis point now.

    The squared distance to a convex set along a line is convex and C1 in ``s``; it is the
    squared distance to the base point below the base, the horizontal distance beside the
    segment and the distance to the top point above it. Its minimum on ``[0, horizon]`` is the
    best of the three quadratics' clipped minima (evaluated on the true distance). With h = 0
    the first is the sphere's (5) exactly, and wins ties."""
    k = rel.shape[0]
    H = c[1]
    eps = c[4]
    v2 = (vrel * vrel).sum(axis=1)
    vxy2 = vrel[:, 0] * vrel[:, 0] + vrel[:, 1] * vrel[:, 1]
    moving = v2 > eps
    safe_v2 = np.where(moving, v2, 1.0)
    rv = (rel * vrel).sum(axis=1)
    s_base = np.where(moving, -rv / safe_v2, 0.0)
    s_top = np.where(moving, -(rv - h * vrel[:, 2]) / safe_v2, 0.0)
    side = vxy2 > eps
    s_side = np.where(side, -(rel[:, 0] * vrel[:, 0] + rel[:, 1] * vrel[:, 1])
                      / np.where(side, vxy2, 1.0), 0.0)
    best_s = np.zeros(k)
    best_f = np.full(k, np.inf)
    for q in range(3):
        s = s_base if q == 0 else (s_side if q == 1 else s_top)
        s = np.minimum(np.maximum(s, 0.0), H)
        px = rel[:, 0] + vrel[:, 0] * s
        py = rel[:, 1] + vrel[:, 1] * s
        pz = rel[:, 2] + vrel[:, 2] * s
        pz = pz - np.minimum(np.maximum(pz, 0.0), h)
        f = px * px + py * py + pz * pz
        better = f < best_f
        best_f = np.where(better, f, best_f)
        best_s = np.where(better, s, best_s)
    now = rel.copy()
    now[:, 2] -= np.minimum(np.maximum(rel[:, 2], 0.0), h)
    return best_s, np.sqrt(best_f), now
