"""Bounded disturbance models d_i(t) for the dynamics (1) / (43), vectorised over vehicles.

A disturbance is a deterministic function of time, so the simulator can evaluate it for a
whole control interval at once and the mock vehicles and the simulator see the same values.
Every model reports its per-axis bound ``d_bar`` (Assumption 2), which the design check uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray


class Disturbance:
    """Base class: ``d(t)`` returns (..., N, 3) for a scalar or an array of times."""

    count: int

    def __call__(self, t: ArrayLike) -> NDArray[np.float64]:
        raise NotImplementedError

    @property
    def bound(self) -> NDArray[np.float64]:
        """Per-axis bound d_bar (3,) with |d_i,p(t)| <= d_bar_p for all i, t (Assumption 2)."""
        raise NotImplementedError


@dataclass
class NoDisturbance(Disturbance):
    """d_i(t) = 0."""

    count: int

    def __call__(self, t: ArrayLike) -> NDArray[np.float64]:
        ts = np.asarray(t, dtype=float)
        return np.zeros((*ts.shape, self.count, 3))

    @property
    def bound(self) -> NDArray[np.float64]:
        return np.zeros(3)


@dataclass
class PaperDisturbance(Disturbance):
    """The paper's study (43): d_i = [sin(i t), sin(3t) cos(t), cos(i t + pi/8)].

    ``i`` is the 1-based vehicle number; ``indices`` lets a subset of vehicles (one mock vehicle,
    one distributed agent) keep its own number. ``scale`` multiplies the whole vector.
    """

    count: int
    scale: float = 1.0
    indices: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        if self.indices is None:
            self.indices = np.arange(1, self.count + 1, dtype=float)
        else:
            self.indices = np.asarray(self.indices, dtype=float)
            if self.indices.shape != (self.count,):
                raise ValueError("indices must have one entry per vehicle")

    def __call__(self, t: ArrayLike) -> NDArray[np.float64]:
        ts = np.asarray(t, dtype=float)[..., None]
        it = ts * self.indices
        d = np.empty((*it.shape, 3))
        d[..., 0] = np.sin(it)
        d[..., 1] = np.sin(3.0 * ts) * np.cos(ts)
        d[..., 2] = np.cos(it + np.pi / 8.0)
        if self.scale != 1.0:
            d *= self.scale
        return d

    @property
    def bound(self) -> NDArray[np.float64]:
        # max |sin 3t cos t| = 0.7698...; 1 is the paper's bound and safe.
        return np.full(3, abs(self.scale))


@dataclass
class GustDisturbance(Disturbance):
    """Bounded random gusts: a seeded sum of ``modes`` sinusoids per vehicle and axis.

    Each component is ``amplitude * sum_k w_k sin(omega_k t + phi_k)`` with weights summing to one,
    so ``|d| <= amplitude`` per axis whatever the seed; frequencies are drawn log-uniformly in
    ``[f_min, f_max]`` Hz. A deterministic function of time: a rerun with the same seed repeats it.
    """

    count: int
    amplitude: ArrayLike = 1.0
    seed: int = 0
    modes: int = 4
    f_min: float = 0.05
    f_max: float = 2.0
    _omega: NDArray[np.float64] = field(init=False, repr=False)
    _phase: NDArray[np.float64] = field(init=False, repr=False)
    _weight: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.modes < 1:
            raise ValueError("gust modes must be >= 1")
        if not (0 < self.f_min <= self.f_max):
            raise ValueError("gust frequencies need 0 < f_min <= f_max")
        amp = np.broadcast_to(np.asarray(self.amplitude, dtype=float), (3,))
        if np.any(amp < 0) or not np.all(np.isfinite(amp)):
            raise ValueError("gust amplitude must be finite and >= 0")
        self._amp = amp.copy()
        rng = np.random.default_rng(self.seed)
        shape = (self.count, 3, self.modes)
        f = np.exp(rng.uniform(np.log(self.f_min), np.log(self.f_max), size=shape))
        self._omega = 2.0 * np.pi * f
        self._phase = rng.uniform(0.0, 2.0 * np.pi, size=shape)
        w = rng.uniform(0.2, 1.0, size=shape)
        self._weight = w / w.sum(axis=-1, keepdims=True)

    def __call__(self, t: ArrayLike) -> NDArray[np.float64]:
        ts = np.asarray(t, dtype=float)[..., None, None, None]
        s = np.sin(self._omega * ts + self._phase)
        return np.einsum("...nak,nak->...na", s, self._weight) * self._amp

    @property
    def bound(self) -> NDArray[np.float64]:
        return self._amp.copy()


def make_disturbance(kind: str, count: int, **params: object) -> Disturbance:
    """Build a disturbance model by name: ``none``, ``paper`` or ``gusts``."""
    if kind == "none":
        return NoDisturbance(count)
    if kind == "paper":
        return PaperDisturbance(count, **params)  # type: ignore[arg-type]
    if kind == "gusts":
        return GustDisturbance(count, **params)  # type: ignore[arg-type]
    raise ValueError(f"unknown disturbance kind {kind!r}: expected 'none', 'paper' or 'gusts'")
