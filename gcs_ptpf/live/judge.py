"""The flight's judge: the metrics' samples, folded in late enough to know who was lost when.

:class:`Judge` holds each tick's samples ``delay`` mission seconds before they reach the metrics
(:class:`~gcs_ptpf.metrics.MetricsAccumulator`), so that a vehicle reported lost is never scored
over the blind window between its last telemetry and its loss.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.live.supervision import VehicleHealth
from gcs_ptpf.metrics import MetricsAccumulator

#: one tick's positional arguments of MetricsAccumulator.update: t, P, Q, q1, v, rho1, rho2, P_d,
#: u, then the obstacles' positions, avoid_active, saturated, nonfinite, raw_norm (or None)
Sample = tuple[float, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray,
               NDArray | None, NDArray | None, NDArray | None, NDArray | None, NDArray | None]
_Pending = tuple[float, NDArray[np.bool_], Sample, Sample | None]


class Judge:
    """The metrics' samples, folded in ``delay`` mission seconds late.

    A vehicle whose telemetry stops is reported lost ``telemetry_timeout`` after its last
    sample; until then the loop flew it on that frozen state. Judging it over that window would
    score a position nobody measured (telemetry) or a vehicle flying blind on its last command
    (truth). Samples wait here ``delay`` (> the timeout) before they are folded in; when a
    vehicle leaves the loop, the waiting samples after its last telemetry drop it."""

    def __init__(self, acc: MetricsAccumulator, acc_truth: MetricsAccumulator | None,
                 health: list[VehicleHealth], delay: float) -> None:
        self.acc, self.acc_truth, self.health, self.delay = acc, acc_truth, health, delay
        self.pending: list[_Pending] = []
        self.was_active = np.array([h.active for h in health])

    def add(self, t: float, active: NDArray[np.bool_], args: Sample,
            args_truth: Sample | None) -> None:
        gone = np.flatnonzero(self.was_active & ~active)
        for i in gone.tolist():
            last = self.health[i].last_sample_t
            for tp, mask, _a, _b in self.pending:
                if last is None or tp > last:
                    mask[i] = False
        self.was_active = active.copy()
        self.pending.append((t, active, args, args_truth))
        while self.pending and self.pending[0][0] < t - self.delay:
            self._fold(self.pending.pop(0))

    def flush(self) -> None:
        while self.pending:
            self._fold(self.pending.pop(0))

    def _fold(self, item: _Pending) -> None:
        _t, mask, args, args_truth = item
        self.acc.update(*args, active=mask)
        if self.acc_truth is not None and args_truth is not None:
            self.acc_truth.update(*args_truth, active=mask)
