"""One tick's answers: the law's output gathered group by group, and the setpoints sent.

Within a tick the loop answers the vehicles in groups, as their samples arrive
(:meth:`gcs_ptpf.live.runner.LiveRunner._dispatch`); :class:`TickAnswers` gathers each group's
rows into the tick's whole :class:`~gcs_ptpf.core.law.LawOutput` (for the metrics and the
record), and :func:`send_setpoints` puts one group's setpoints on the wire, in each vehicle's
local NED frame, never a non-finite or unrepresentable one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.controller import ControlTerms
from gcs_ptpf.core.law import LawOutput
from gcs_ptpf.frames import VehicleFrames
from gcs_ptpf.live.setpoint import SetpointShaper
from gcs_ptpf.live.supervision import VehicleHealth
from gcs_ptpf.mavlink.link import VehicleLink

F32_MAX = float(np.finfo(np.float32).max)


class TickAnswers:
    """The states used and the law's output of one tick, for ``n`` vehicles and ``m`` obstacles,
    filled row by row (:meth:`fill`); ``q1``, ``q2`` are the filters' states of the tick."""

    def __init__(self, n: int, m: int, q1: NDArray, q2: NDArray) -> None:
        self.P = np.zeros((n, 3))
        self.Q = np.zeros((n, 3))
        self.u = np.zeros((n, 3))
        self.terms = np.zeros((7, n, 3))
        self.u_avoid = np.zeros((n, 3))
        self.avoid_active = np.zeros((n, m), dtype=bool)
        self.nonfinite = np.zeros(n, dtype=bool)
        self.saturated = np.zeros(n, dtype=bool)
        self.raw_norm = np.zeros(n)
        self.q1, self.q2 = q1, q2
        self.rho1: NDArray | None = None
        self.rho2: NDArray | None = None

    def fill(self, rows: NDArray[np.int64], P: NDArray, Q: NDArray, o: LawOutput, u: NDArray) -> None:
        """Rows ``rows`` answered: their states, the law's output ``o`` and the command ``u``
        (the setpoint's acceleration when sent, the law's ``u`` when only recorded)."""
        self.P[rows], self.Q[rows], self.u[rows], self.u_avoid[rows] = P, Q, u, o.u_avoid
        self.terms[:, rows] = o.terms.data
        self.avoid_active[rows], self.nonfinite[rows] = o.avoid_active, o.nonfinite
        self.saturated[rows], self.raw_norm[rows] = o.saturated, o.raw_norm
        self.rho1, self.rho2 = o.rho1, o.rho2

    def output(self, t: float) -> LawOutput:
        """The tick's whole output (every row filled)."""
        assert self.rho1 is not None and self.rho2 is not None
        return LawOutput(t, self.u, ControlTerms(self.terms), self.rho1, self.rho2, self.q1, self.q2,
                         self.u_avoid, self.avoid_active, self.nonfinite, self.saturated, self.raw_norm)


def send_setpoints(links: list[VehicleLink], health: list[VehicleHealth], frames: VehicleFrames,
                   shaper: SetpointShaper, t: float, rows: NDArray[np.int64], setp: NDArray) -> None:
    """One setpoint to each still-active vehicle of ``rows``: ``setp`` (3, k, 3) = position,
    velocity, acceleration in mission ENU; the mission's setpoint mode says which are sent."""
    ms = round(t * 1000.0)
    ned = frames.rows_vector_to_local(rows, setp[2])
    if shaper.mode == 0:
        # finite and representable as float32 on the wire (|x| <= FLT_MAX; NaN fails too)
        finite = np.asarray((np.abs(ned) <= F32_MAX).all(axis=1)).tolist()
        values = ned.tolist()  # Python floats, once for the batch
        for r, i in enumerate(rows.tolist()):
            if health[i].active and finite[r]:
                ax, ay, az = values[r]
                links[i].send_accel_setpoint(ms, (ax, ay, az))
        return
    pos = frames.rows_position_to_local(rows, setp[0])
    vel = frames.rows_vector_to_local(rows, setp[1])
    allv = np.concatenate([pos, vel, ned], axis=1)
    finite = (np.abs(allv) <= F32_MAX).all(axis=1).tolist()
    values = allv.tolist()
    mask = shaper.type_mask
    for r, i in enumerate(rows.tolist()):
        if health[i].active and finite[r]:
            x = values[r]
            links[i].send_setpoint(ms, mask, (x[0], x[1], x[2]), (x[3], x[4], x[5]),
                                   (x[6], x[7], x[8]))
