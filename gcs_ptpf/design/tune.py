"""A tuner: propose gains and envelopes that pass the design check for a rate and an a_max.

Search space (same gains on every axis): ``v_max``, ``K1 = v_max * {0.5 .. 1.5}`` (bounding the
outer barrier's gain growth by ``cosh^2(v_max / 2K1)``), ``K2 = a_max * {0.4 .. 1}``, and the
velocity envelope's ``rho2_inf``. For each position precision ``rho1_inf`` (tightest first) the
candidates are screened with the linearised sampled loop (:mod:`gcs_ptpf.design.sampled_loop`),
the most robust (largest gain margin) are checked in full, simulation included, and the first
that passes is proposed. The mission's start, reference, graph and position settling times are
kept.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from gcs_ptpf.core.envelope import Envelope, barrier
from gcs_ptpf.design.check import CheckReport, check_mission, initial_velocity_error, loop_model
from gcs_ptpf.design.sampled_loop import gain_margin, worst_case_radius
from gcs_ptpf.mission import CheckSpec, Mission


@dataclass
class Proposal:
    mission: Mission
    report: CheckReport
    gain_margin: float
    tried: int

    def toml(self) -> str:
        """The changed sections, ready to paste into the mission file."""
        law = self.mission.law
        c, pe, ve = law.controller, law.position_envelope, law.velocity_envelope

        def v(a: np.ndarray) -> str:
            return "[" + ", ".join(f"{float(x):.4g}" for x in a) + "]"

        return "\n".join([
            "[envelope.position]", f"rho0 = {v(pe.rho0)}", f"rho_inf = {v(pe.rho_inf)}",
            f"l = {v(pe.l)}", f"settling_time = {v(pe.settling_time)}", "",
            "[envelope.velocity]", f"rho0 = {v(ve.rho0)}", f"rho_inf = {v(ve.rho_inf)}",
            f"l = {v(ve.l)}", f"settling_time = {v(ve.settling_time)}", "",
            "[controller]", f"K1 = {v(c.K1)}", f"K2 = {v(c.K2)}", f"v_max = {c.v_max:.4g}",
            f"a_max = {c.a_max:.4g}", "",
        ])


def _with(mission: Mission, rho1_inf: float, K1: float, K2: float, v_max: float, a_max: float,
          rho2_inf: float) -> Mission:
    """The mission with these gains and envelopes; settling times follow from v_max (see below)."""
    law = mission.law
    pe = law.position_envelope
    rinf = np.minimum(np.full(3, rho1_inf), pe.rho0 * 0.5)
    # One settling time for all axes: the shortest with which no envelope shrinks faster than a
    # vehicle can follow while tracking the reference, |rho_dot + F1| <= 0.8 v_max.
    T = _settling_time(pe.rho0 - rinf, mission.reference.bounds[0], 0.8 * v_max)
    pos = Envelope.create(pe.rho0, rinf, 0.01, T)
    ctrl = replace(law.controller, K1=np.full(3, K1), K2=np.full(3, K2), v_max=v_max, a_max=a_max)
    trial = replace(mission, law=replace(law, position_envelope=pos, controller=ctrl))
    need = np.abs(initial_velocity_error(trial)).max(axis=0)
    rho2_0 = np.maximum(need * 2.0, rho2_inf + 1.0)
    vel = Envelope.create(rho2_0, np.full(3, rho2_inf), 0.01, np.full(3, 3.0))
    return replace(trial, law=replace(trial.law, velocity_envelope=vel))


def _settling_time(gap: np.ndarray, F1: np.ndarray, budget: float, l: float = 0.01) -> float:
    """Shortest T with |gap / T (1 + l T) + F1| <= budget (the PTPF's fastest shrink, at t = 0)."""
    lo, hi = 0.5, 1e4
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        ok = np.linalg.norm(gap / mid * (1 + l * mid) + F1) <= budget
        lo, hi = (lo, mid) if ok else (mid, hi)
    return hi


def _stable(K1: float, K2: float, r1: np.ndarray, r2: np.ndarray, v_max: float, a_max: float,
            platform: CheckSpec, scale: float = 1.0, mission: Mission | None = None) -> bool:
    h = 1.0 / platform.rate
    lm = loop_model(mission, platform) if mission is not None else None
    for k in range(3):
        lag = platform.lag if lm is None else float(lm.lag[k])
        delay = platform.delay_steps if lm is None else int(lm.delay[k])
        pred = None if lm is None else lm.pred[k]
        ax = worst_case_radius("-", K1 * scale, K2 * scale, r1[:, k], r2[:, k], v_max * scale,
                               a_max * scale, h, lag, delay, points=6, pred=pred)
        if ax.unbounded or ax.worst_radius >= 1.0:
            return False
    return True


def tune(
    mission: Mission,
    platform: CheckSpec,
    *,
    precisions: tuple[float, ...] = (0.5, 0.75, 1.0, 1.5, 2.0),
    v_max_options: tuple[float, ...] = (2.0, 2.5, 3.0),
    verify: int = 3,
    margin: float = 1.5,
) -> Proposal | None:
    """The tightest-precision design that passes :func:`check_mission` on ``platform``.

    Candidates must stay stable with every gain multiplied by ``margin``; among those the best
    disturbance rejection (``k1 k2`` at ``rho_inf``) is verified first.
    """
    a_max = platform.a_max
    tried = 0
    for rho1_inf in precisions:
        good = []
        for v_max, k1f, k2f, rho2_inf in itertools.product(
            v_max_options, (0.5, 0.75, 1.0, 1.25, 1.5), (0.4, 0.5, 0.6, 0.8, 1.0),
            (1.0, 1.5, 2.0, 3.0, 4.0, 5.0),
        ):
            K1, K2 = v_max * k1f, a_max * k2f
            m = _with(mission, rho1_inf, K1, K2, v_max, a_max, rho2_inf)
            law = m.law
            if law.position_envelope.settling_time.max() > 0.75 * mission.duration:
                continue
            ts = np.linspace(0.0, float(law.position_envelope.settling_time.max()) * 1.05, 12)
            r1 = law.position_envelope.rho(ts)
            r2 = law.velocity_envelope.rho(ts)
            e2 = initial_velocity_error(m)
            u0 = np.linalg.norm(K2 * barrier(e2 / law.velocity_envelope.rho0), axis=1).max()
            if u0 <= 0.9 * a_max and _stable(K1, K2, r1, r2, v_max, a_max, platform, margin, mission):
                good.append((4 * K1 * K2 / (rho1_inf * rho2_inf), m, (K1, K2, r1, r2, v_max)))
        good.sort(key=lambda x: -x[0])
        for _score, m, (K1, K2, r1, r2, v_max) in good[:verify]:
            tried += 1
            report = check_mission(m, platform)
            if report.flyable:
                h = 1.0 / platform.rate
                lm = loop_model(m, platform)
                gm = min(gain_margin(K1, K2, r1[:, k], r2[:, k], v_max, a_max, h, float(lm.lag[k]),
                                     int(lm.delay[k]), points=6, pred=lm.pred[k]) for k in range(3))
                return Proposal(m, report, gm, tried)
    return None


def reachable(mission: Mission, platform: CheckSpec) -> str:
    """When nothing passes: what is reachable wider, and whether the vehicle is what limits it.

    Tries coarser precisions on the mission's response, then the requested ones on an ideal
    vehicle (no dead time, lag, drag or jerk limit): if the latter passes, the vehicle's response
    (e.g. ArduCopter's PSC_JERK_XY or ANGLE_MAX, PX4's MPC_* gains) is what to change.
    """
    from gcs_ptpf.response import PROFILES
    from gcs_ptpf.vehicle_options import with_response

    lines = []
    wider = tune(mission, platform, precisions=(2.5, 3.0, 4.0), verify=2)
    if wider is not None:
        rho = float(wider.mission.law.position_envelope.rho_inf.min())
        lines.append(f"reachable on this response: rho1_inf = {rho:g} m")
    if mission.vehicles.response is not None:
        ideal = tune(with_response(mission, PROFILES["ideal"]), platform, verify=2)
        if ideal is not None:
            rho = float(ideal.mission.law.position_envelope.rho_inf.min())
            r = mission.vehicles.response[0]
            lines.append(f"an ideal vehicle reaches rho1_inf = {rho:g} m: the response limits it "
                         f"(dead time {r.dead_time_s.tolist()} s, lag {r.lag_s.tolist()} s, jerk "
                         f"limit {r.jerk_max:g} m/s^3, tilt {r.tilt_max_deg:g} deg); raise the "
                         "autopilot's jerk/tilt limits or use position setpoints (flight.setpoint)")
    return "; ".join(lines) if lines else "nothing in the search space passes, even wider"


def describe(p: Proposal | None, platform: CheckSpec, mission: Mission | None = None) -> str:
    if p is None:
        more = f"; {reachable(mission, platform)}" if mission is not None else ""
        return (f"no design in the search space passes the check at {platform.rate:g} Hz / "
                f"{platform.a_max:g} m/s^2; lower the rate demand, raise a_max, or widen rho_inf"
                + more)
    rho = float(p.mission.law.position_envelope.rho_inf.min())
    return (f"proposal (rho1_inf = {rho:g} m, gain margin {p.gain_margin:.2f}, "
            f"{p.tried} candidate(s) simulated): {p.report.verdict}\n\n{p.toml()}")
