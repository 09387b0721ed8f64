"""The latest LOCAL_POSITION_NED of every vehicle, as arrays written the moment each arrives.

The loop asks many times a tick "which vehicles have a fresh sample?" and "their states and
ages?", for a few vehicles at a time (it answers each as its sample comes in). Asking every
link object each time cost ~20-70 us per question at N = 50; a row write per sample (the
link's ``on_local``) and array slices per question cost a few.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.mavlink.link import LocalState


class LatestStates:
    """Row ``i``: vehicle ``i``'s latest sample in its own NED frame (see module doc)."""

    def __init__(self, n: int) -> None:
        self.seq = np.zeros(n, dtype=np.int64)  # samples received (0: none yet)
        self.time_boot = np.zeros(n)  # s, the vehicle's clock
        self.received = np.full(n, math.nan)  # local monotonic s
        self.position = np.zeros((n, 3))
        self.velocity = np.zeros((n, 3))

    def update(self, i: int, s: LocalState) -> None:
        self.seq[i] = s.seq
        self.time_boot[i] = s.time_boot_ms * 1e-3
        self.received[i] = s.received
        self.position[i] = s.position
        self.velocity[i] = s.velocity

    def fresh(self, seen: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Per vehicle: a sample newer than sequence number ``seen``."""
        return self.seq > seen

    def ages(self, rows: NDArray[np.int64], t_shared: float | None, now: float,
             speedup: float) -> NDArray[np.float64]:
        """Ages [mission s] of the rows' samples: on the vehicles' shared clock at ``t_shared``,
        else by local receive time at ``now`` (x ``speedup``); inf without a sample."""
        if t_shared is not None:
            age = t_shared - self.time_boot[rows]
        else:
            age = (now - self.received[rows]) * speedup
        return np.where(self.seq[rows] > 0, age, math.inf)
