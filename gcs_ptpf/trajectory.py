"""A recorded run: the arrays the figures and ``trajectory.npz`` are made of.

The same record is filled by the simulator (true states), the live loop (received telemetry,
and the mock's ground truth when there is one) and the replay (recorded telemetry).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: per-sample (N, 3) arrays recorded
VEHICLE_FIELDS = ("P", "Q", "u", "q1", "v", "xi1", "xi2", "u_avoid")


@dataclass
class Trajectory:
    """Samples ``t`` (K,), vehicle arrays (K, N, 3), envelopes (K, 3), obstacles (K, M, 3)."""

    t: NDArray[np.float64]
    P: NDArray[np.float64]
    Q: NDArray[np.float64]
    u: NDArray[np.float64]
    q1: NDArray[np.float64]
    v: NDArray[np.float64]
    xi1: NDArray[np.float64]
    xi2: NDArray[np.float64]
    u_avoid: NDArray[np.float64]
    rho1: NDArray[np.float64]
    rho2: NDArray[np.float64]
    P_d: NDArray[np.float64]
    obstacles: NDArray[np.float64]
    avoid_active: NDArray[np.bool_]
    delta: NDArray[np.float64]
    radii: NDArray[np.float64]
    dis_saf: float = 0.0
    settling_time: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    vehicle_numbers: list[int] = field(default_factory=list)
    #: (K, N) spray on per sample and vehicle, for a mission with a [spray] field (gcs_ptpf.field)
    spray: NDArray[np.bool_] | None = None
    #: (M,) obstacle heights (cylinders > 0: ``obstacles`` holds their base centres; spheres 0,
    #: their centres); None: all spheres (gcs_ptpf.core.obstacles)
    obstacle_heights: NDArray[np.float64] | None = None

    @property
    def count(self) -> int:
        return self.P.shape[1]

    def _optional_arrays(self) -> dict[str, Any]:
        """The arrays saved only when there are any (``spray``, ``obstacle_heights``)."""
        named = {"spray": self.spray, "obstacle_heights": self.obstacle_heights}
        return {k: v for k, v in named.items() if v is not None}

    def save_npz(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            p, t=self.t, P=self.P, Q=self.Q, u=self.u, q1=self.q1, v=self.v, xi1=self.xi1,
            xi2=self.xi2, u_avoid=self.u_avoid, rho1=self.rho1, rho2=self.rho2, P_d=self.P_d,
            obstacles=self.obstacles, avoid_active=self.avoid_active, delta=self.delta,
            radii=self.radii, dis_saf=self.dis_saf, settling_time=self.settling_time,
            vehicle_numbers=np.array(self.vehicle_numbers),
            **self._optional_arrays(),
        )
        return p

    @classmethod
    def load_npz(cls, path: str | Path) -> Trajectory:
        with np.load(path) as z:
            d = {k: z[k] for k in z.files}
        return cls(**{**d, "dis_saf": float(d["dis_saf"]),
                      "vehicle_numbers": [int(x) for x in d["vehicle_numbers"]]})


class TrajectoryRecorder:
    """Preallocated, growable record of a run."""

    def __init__(self, n: int, m: int, capacity: int = 1024) -> None:
        self.n, self.m = n, m
        self._k = 0
        self._cap = max(capacity, 1)
        self._alloc(self._cap)

    def _alloc(self, cap: int) -> None:
        n, m = self.n, self.m
        old = getattr(self, "_arrays", None)
        new = {
            "t": np.zeros(cap),
            **{f: np.zeros((cap, n, 3)) for f in VEHICLE_FIELDS},
            "rho1": np.zeros((cap, 3)),
            "rho2": np.zeros((cap, 3)),
            "P_d": np.zeros((cap, 3)),
            "obstacles": np.zeros((cap, m, 3)),
            "avoid_active": np.zeros((cap, n, m), dtype=bool),
        }
        if old is not None:
            for k, a in old.items():
                new[k][: self._k] = a[: self._k]
        self._arrays = new
        self._cap = cap

    def append(self, t: float, **values: NDArray) -> None:
        if self._k == self._cap:
            self._alloc(self._cap * 2)
        k = self._k
        a = self._arrays
        a["t"][k] = t
        for name, val in values.items():
            a[name][k] = val
        self._k += 1

    def finish(self, delta: NDArray, radii: NDArray, dis_saf: float, settling_time: NDArray,
               vehicle_numbers: list[int]) -> Trajectory:
        k = self._k
        a = {name: arr[:k].copy() for name, arr in self._arrays.items()}
        return Trajectory(**a, delta=np.asarray(delta), radii=np.asarray(radii), dis_saf=dis_saf,
                          settling_time=np.asarray(settling_time), vehicle_numbers=vehicle_numbers)
