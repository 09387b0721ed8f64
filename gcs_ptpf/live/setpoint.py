"""The live loop's setpoint modes and prediction: the simulator's kernels, per vehicle group.

The live loop answers vehicles in groups as their samples arrive; :class:`SetpointShaper` keeps
each vehicle's reference state, last command and command history, and runs
:func:`~gcs_ptpf.core.setpoint.law_inputs_kernel` / :func:`~gcs_ptpf.core.setpoint.commit_kernel`
(the very kernels :func:`gcs_ptpf.sim.engine.run_ticks` runs) on the rows of a group.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.jit import choose
from gcs_ptpf.core.setpoint import commit_kernel, law_inputs_kernel, predictor_length, predictor_weights
from gcs_ptpf.mission import Mission
from gcs_ptpf.response import SETPOINT_MODES, TYPE_MASKS


class SetpointShaper:
    """Per vehicle: what the law acts on, and the setpoint (position, velocity, accel) to send."""

    def __init__(self, mission: Mission, n: int, h: float) -> None:
        fl = mission.flight
        self.mode = SETPOINT_MODES.index(fl.setpoint)
        self.type_mask = TYPE_MASKS[fl.setpoint]
        self.h = float(h)
        models = mission.vehicles.response
        if models is not None:
            tau = np.stack([models[i % len(models)].effective_delay() for i in range(n)])
        else:
            tau = np.full((n, 3), mission.vehicles.plant.lag)
        self.predict = bool(fl.predict and tau.any())
        length = predictor_length(tau, self.h) if self.predict else 0
        self.wP, self.wQ = predictor_weights(tau, self.h, length)
        self.tau = np.ascontiguousarray(tau)
        self.leash_p, self.leash_v = fl.leash_m, fl.leash_m_s
        self.jerk_step = fl.jerk_max * self.h
        self.Pr = np.zeros((n, 3))
        self.Vr = np.zeros((n, 3))
        self.u_prev = np.zeros((n, 3))
        self.ring = np.zeros((length, n, 3))
        self.started = np.zeros(n, dtype=bool)

    @property
    def shaped(self) -> bool:
        """Anything between the measured state and the law, or the law and the wire?"""
        return self.mode > 0 or self.predict or math.isfinite(self.jerk_step)

    def law_state(self, rows: NDArray[np.int64], P: NDArray[np.float64], Q: NDArray[np.float64]
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The state the law acts on for ``rows`` (P, Q measured, mission ENU)."""
        if not self.shaped:
            return P, Q
        new = rows[~self.started[rows]]
        if new.size:  # the reference starts on the vehicle, at rest relative to it
            k = np.searchsorted(rows, new)
            self.Pr[new], self.Vr[new] = P[k], Q[k]
            self.started[new] = True
        Pr, Vr = self.Pr[rows], self.Vr[rows]
        PL, QL = np.empty_like(P), np.empty_like(Q)
        ring = np.ascontiguousarray(self.ring[:, rows])
        choose(law_inputs_kernel, rows.size)(
            self.mode, np.ascontiguousarray(P), np.ascontiguousarray(Q), Pr, Vr, self.leash_p,
            self.leash_v, self.predict, ring, np.ascontiguousarray(self.wP[:, rows]),
            np.ascontiguousarray(self.wQ[:, rows]), np.ascontiguousarray(self.tau[rows]), PL, QL)
        self.Pr[rows], self.Vr[rows] = Pr, Vr
        return PL, QL

    def commit(self, rows: NDArray[np.int64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        """The setpoint (3, len(rows), 3) for the law's commands ``u`` of ``rows``; advances them."""
        setp = np.zeros((3, rows.size, 3))
        if not self.shaped:
            setp[2] = u
            return setp
        uu = np.array(u, dtype=float)
        Pr, Vr, up = self.Pr[rows], self.Vr[rows], self.u_prev[rows]
        ring = np.ascontiguousarray(self.ring[:, rows])
        choose(commit_kernel, rows.size)(self.mode, uu, up, self.jerk_step, Pr, Vr, self.h, ring, setp)
        self.Pr[rows], self.Vr[rows], self.u_prev[rows] = Pr, Vr, up
        self.ring[:, rows] = ring
        return setp
