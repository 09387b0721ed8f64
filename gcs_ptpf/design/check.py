"""Pre-flight design check: does the mission's law hold on the real, sampled, saturated loop?

The paper's guarantee (Theorem 2) is continuous-time with unbounded control. A MAVLink loop
samples at 20-100 Hz, holds the command in between, and the vehicle gives ~10 m/s^2 behind an
actuator lag. This check evaluates a mission *as it will be flown* (rate, a_max, lag and delay
from the mission's ``[check]`` section or the command line) and reports:

1. per axis, the worst-case spectral radius of the linearised sampled loop over every reachable
   local gain, i.e. over ``|xi| in [0, 1)`` and the envelopes' whole sweep, with saturation
   bounding the barrier's gain (:mod:`gcs_ptpf.design.sampled_loop`);
2. the initial conditions: ``|e1(0)| < rho1(0)`` and the ``rho2(0)`` they require
   (``e2(0) = Q(0) - v(0) - gamma``, with ``v(0)`` from (18));
3. authority: the envelopes' fastest shrink against what the vehicle can do, ``|u(0)|`` and the
   peak command of a simulated flight against ``a_max``;
4. the graph (Assumption 1, Lemma 1), the room the position envelope leaves for dodging and
   the formation's spacing against ``vehicles.separation`` (docs/separation.md);
5. a closed-loop simulation of the mission as flown: violations, final errors, collisions
   (with the other vehicles too) and the predicted minimum separation between vehicles.

The verdict is "flyable" only if every check passes. See docs/sampled-design.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.envelope import barrier
from gcs_ptpf.core.setpoint import predictor_length, predictor_weights
from gcs_ptpf.design.sampled_loop import AxisLoop, Prediction, worst_case_radius
from gcs_ptpf.mission import CheckSpec, Mission
from gcs_ptpf.plant import PlantParams
from gcs_ptpf.response import ResponseModel

AXES = "XYZ"


@dataclass
class Finding:
    """One check: a name, whether it passed, and the numbers behind it."""

    name: str
    ok: bool
    detail: str
    values: dict[str, Any] = field(default_factory=dict)


@dataclass
class CheckReport:
    mission: str
    platform: CheckSpec
    axes: list[AxisLoop]
    findings: list[Finding]
    simulation: dict[str, Any] | None
    response: str = "legacy plant"
    setpoint: str = "accel"

    @property
    def flyable(self) -> bool:
        return all(f.ok for f in self.findings)

    @property
    def verdict(self) -> str:
        p = self.platform
        where = f"at {p.rate:g} Hz / {p.a_max:g} m/s^2"
        return f"flyable {where}" if self.flyable else f"not flyable {where}"

    def as_dict(self) -> dict[str, Any]:
        return {
            "mission": self.mission,
            "platform": {"rate": self.platform.rate, "a_max": self.platform.a_max,
                         "lag": self.platform.lag, "delay_steps": self.platform.delay_steps,
                         "response": self.response, "setpoint": self.setpoint},
            "verdict": self.verdict,
            "flyable": self.flyable,
            "axes": [
                {"axis": a.axis, "worst_radius": a.worst_radius, "radius_at_rho_inf": a.radius_at_zero,
                 "worst_k1": a.worst_k1, "worst_k2": a.worst_k2, "k1_range": list(a.k1_range),
                 "k2_range": list(a.k2_range), "xi1_saturation_edge": a.xi1_edge,
                 "xi2_saturation_edge": a.xi2_edge, "gain_unbounded": a.unbounded}
                for a in self.axes
            ],
            "findings": [{"name": f.name, "ok": f.ok, "detail": f.detail, **_jsonable(f.values)}
                         for f in self.findings],
            "simulation": self.simulation,
        }


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None if math.isnan(v) else ("inf" if v > 0 else "-inf")
        out[k] = v
    return out


def platform_for(mission: Mission, rate: float | None = None, a_max: float | None = None,
                 lag: float | None = None, delay_steps: int | None = None) -> CheckSpec:
    """The flight platform to check against: the mission's ``[check]``, overridden if given."""
    c = mission.check
    return replace(
        c,
        rate=c.rate if rate is None else rate,
        a_max=c.a_max if a_max is None else a_max,
        lag=c.lag if lag is None else lag,
        delay_steps=c.delay_steps if delay_steps is None else delay_steps,
    )


def as_flown(mission: Mission, platform: CheckSpec) -> Mission:
    """The mission with the platform's rate, acceleration limit, lag and delay substituted."""
    physics = max(mission.physics_rate, platform.rate)
    physics = platform.rate * max(1, round(physics / platform.rate))
    veh = replace(mission.vehicles, plant=PlantParams(a_max=platform.a_max, lag=platform.lag,
                                                      ground=mission.vehicles.plant.ground))
    ctrl = replace(mission.law.controller, a_max=min(platform.a_max, mission.law.controller.a_max))
    return replace(mission, control_rate=platform.rate, physics_rate=physics, vehicles=veh,
                   law=replace(mission.law, controller=ctrl), delay_steps=platform.delay_steps)


@dataclass(frozen=True)
class LoopModel:
    """What one axis' linearised loop sees: lag, delay in samples and the predictor, if any."""

    what: str  # "vehicle" (the law's loop runs through the vehicle) or "reference"
    lag: NDArray[np.float64]  # (3,) s
    delay: NDArray[np.int64]  # (3,) samples
    pred: list[Prediction | None]


def loop_model(mission: Mission, platform: CheckSpec) -> LoopModel:
    """The loop the law closes, per axis, from the mission's response and setpoint mode.

    Without ``[vehicles.response]``: the platform's lag and delay (``[check]``). With it, in
    ``accel`` mode the law's loop runs through the vehicle: the response's lag (worst vehicle)
    and its dead time rounded up to whole samples on top of the transport delay, with the
    predictor when ``flight.predict``. In the reference modes the law closes its loop on the
    reference the ground station integrates (an exact double integrator, no delay); how well the
    vehicle follows it is judged by the simulated flight on the response.
    """
    h = 1.0 / platform.rate
    models = mission.vehicles.response
    fl = mission.flight
    if models is None:
        lag = np.full(3, platform.lag)
        delay = np.full(3, platform.delay_steps, dtype=np.int64)
        tau = lag + delay * h
    elif fl.setpoint != "accel":
        return LoopModel("reference", np.zeros(3), np.zeros(3, dtype=np.int64), [None] * 3)
    else:
        lag = np.max([m.lag_s for m in models], axis=0)
        dead = np.max([m.dead_time_s for m in models], axis=0)
        delay = platform.delay_steps + np.ceil(dead / h - 1e-9).astype(np.int64)
        tau = np.max([m.effective_delay() for m in models], axis=0)
    preds: list[Prediction | None] = [None] * 3
    if fl.predict and tau.any():
        length = predictor_length(tau, h)
        wP, wQ = predictor_weights(tau.reshape(1, 3), h, length)
        preds = [(float(tau[k]), wP[:, 0, k], wQ[:, 0, k]) for k in range(3)]
    return LoopModel("vehicle", lag, delay, preds)


def _response_text(models: tuple[ResponseModel, ...] | None) -> str:
    if models is None:
        return "legacy plant"
    names = sorted({m.name for m in models})
    return f"response {'/'.join(names)}"


def initial_velocity_error(mission: Mission) -> NDArray[np.float64]:
    """e2(0) = Q(0) - v(0) - gamma (15) with Q(0) = 0 and v(0) from (18): (N, 3)."""
    law = mission.law
    e1 = mission.initial_errors()
    xi1 = e1 / law.position_envelope.rho0
    v = -law.controller.K1 * barrier(xi1)
    if law.controller.feedforward:
        v = v + mission.reference.velocity(0.0)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    vmax = law.controller.v_max
    if math.isfinite(vmax):
        v = v * np.minimum(1.0, vmax / np.maximum(n, 1e-300))
    return -v - law.gamma


def check_mission(
    mission: Mission,
    platform: CheckSpec | None = None,
    *,
    simulate_flight: bool = True,
    figure: Any = None,
) -> CheckReport:
    """Run every check of the module doc on ``mission`` as flown on ``platform``.

    ``figure``: a path to draw the simulated flight's vehicle separation to (a PNG)."""
    p = platform or mission.check
    law = mission.law
    ctrl = law.controller
    v_lim = min(ctrl.v_max, p.v_max)
    a_lim = min(ctrl.a_max, p.a_max)
    findings: list[Finding] = []

    # 1. Sampled loop, per axis, over the envelopes' sweep and the barrier's reachable gain.
    horizon = float(max(law.position_envelope.settling_time.max(),
                        law.velocity_envelope.settling_time.max(), 1.0)) * 1.05
    ts = np.linspace(0.0, horizon, 80)
    rho1 = law.position_envelope.rho(ts)
    rho2 = law.velocity_envelope.rho(ts)
    h = 1.0 / p.rate
    lm = loop_model(mission, p)
    axes = [
        worst_case_radius(AXES[k], float(ctrl.K1[k]), float(ctrl.K2[k]), rho1[:, k], rho2[:, k],
                          v_lim, a_lim, h, float(lm.lag[k]), int(lm.delay[k]), pred=lm.pred[k])
        for k in range(3)
    ]
    for a in axes:
        if a.unbounded:
            edge = "v" if a.xi1_edge >= 1 else "u"
            detail = (f"axis {a.axis}: no saturation bounds the barrier's gain ({edge} is not limited),"
                      f" so the sampled loop is unstable as |xi| -> 1 (radius {a.worst_radius:.3f}"
                      f" at |xi| = 0.999; {a.radius_at_zero:.3f} at xi = 0, rho = rho_inf)")
        else:
            detail = (f"axis {a.axis}: worst spectral radius {a.worst_radius:.4f} at k1 = {a.worst_k1:.3g},"
                      f" k2 = {a.worst_k2:.3g} 1/s (saturation edges |xi1| = {a.xi1_edge:.3f},"
                      f" |xi2| = {a.xi2_edge:.3f}); {a.radius_at_zero:.4f} at xi = 0, rho = rho_inf")
        k = AXES.index(a.axis)
        detail += (f"; loop through the {lm.what}: lag {lm.lag[k]:.3g} s, delay {lm.delay[k]} "
                   f"sample(s){', predicted' if lm.pred[k] is not None else ''}")
        findings.append(Finding(f"sampled loop {a.axis}", a.stable, detail,
                                {"worst_radius": a.worst_radius, "lag": float(lm.lag[k]),
                                 "delay_samples": int(lm.delay[k])}))
    if mission.vehicles.response is not None:
        axy = min(m.a_xy_max for m in mission.vehicles.response)
        findings.append(Finding(
            "tilt authority", a_lim <= 1.1 * axy,
            f"the law commands up to {a_lim:g} m/s^2; the vehicles' tilt limit allows "
            f"{axy:.3g} m/s^2 horizontally (g tan(tilt_max))", {"a_max": a_lim, "a_xy_max": axy}))

    # 2. Initial conditions.
    e1 = mission.initial_errors()
    r1 = np.abs(e1).max(axis=0) / law.position_envelope.rho0
    findings.append(Finding(
        "initial position errors", bool(np.all(r1 < 1.0)),
        "max |e1(0)| / rho1(0) per axis = " + _vec(r1), {"ratio": r1}))
    e2 = initial_velocity_error(mission)
    need = np.abs(e2).max(axis=0)
    have = law.velocity_envelope.rho0
    findings.append(Finding(
        "required rho2(0)", bool(np.all(need < have)),
        f"|e2(0)| = |v(0) + gamma| needs rho2(0) > {_vec(need)} m/s; the mission has {_vec(have)}",
        {"required": need, "configured": have}))

    # 3. Authority.
    F1, F2 = mission.reference.bounds
    dbar = mission.make_disturbance().bound
    shrink1 = np.abs(law.position_envelope.rho_dot(ts)).max(axis=0)
    shrink2 = np.abs(law.velocity_envelope.rho_dot(ts)).max(axis=0)
    need_v = float(np.linalg.norm(shrink1 + F1))
    findings.append(Finding(
        "speed authority", need_v <= v_lim,
        f"the position envelope shrinks at up to {_vec(shrink1)} m/s and the reference moves at up "
        f"to {_vec(F1)} m/s: |need| = {need_v:.2f} m/s against v_max = {v_lim:g} m/s",
        {"needed": need_v, "v_max": v_lim}))
    need_a = float(np.linalg.norm(shrink2 + F2 + dbar))
    findings.append(Finding(
        "acceleration authority", need_a < p.a_max,
        f"velocity envelope shrink {_vec(shrink2)} + reference accel {_vec(F2)} + disturbance "
        f"{_vec(dbar)}: |need| = {need_a:.2f} m/s^2 against a_max = {p.a_max:g}",
        {"needed": need_a, "a_max": p.a_max}))
    u0 = float(np.max(np.linalg.norm(ctrl.K2 * barrier(e2 / have), axis=1)))
    findings.append(Finding(
        "initial command", u0 <= p.a_max,
        f"|u(0)| = |K2 r2(xi2(0))| up to {u0:.2f} m/s^2 against a_max = {p.a_max:g}",
        {"u0": u0}))

    # 4. Graph and dodging room.
    lem = law.graph.lemma1() if law.graph.count <= 2000 else None
    if lem is not None:
        printed = "holds" if lem.holds else "fails for this digraph (the printed lemma is not general)"
        findings.append(Finding(
            "graph (Assumption 1, Lemma 1)", lem.holds_corrected,
            f"every vehicle reachable from a pinned one; theta in [{lem.theta.min():.3g}, "
            f"{lem.theta.max():.3g}]; printed Lemma 1: lambda_min(Q) = {lem.lambda_min_Q:.3g}, "
            f"{printed}; with P = diag(zeta/theta): {lem.lambda_min_Q_qu:.3g}",
            {"lambda_min_Q": lem.lambda_min_Q, "lambda_min_Q_corrected": lem.lambda_min_Q_qu}))
    if mission.obstacles.count and law.avoidance is not None:
        room = float(law.position_envelope.rho_inf.min() - mission.obstacles.radius.max())
        findings.append(Finding(
            "room to dodge", room > 0,
            f"min rho1_inf - max obstacle radius = {room:.2f} m: the envelope (which the bounded "
            "repulsion never overrides) must leave room to clear a bird crossing a slot",
            {"room": room}))

    findings.append(formation_spacing(mission))
    if law.avoidance is not None:
        findings.extend(cylinder_room(mission))

    # 5. Closed-loop simulation as flown.
    sim = None
    if simulate_flight:
        from gcs_ptpf.sim.simulator import simulate

        res = simulate(as_flown(mission, p), record=figure is not None)
        m = res.metrics
        raw_peak = float(m.get("raw_peak_accel") or m["peak_accel"])
        sim = {
            "violations": m["violations"], "collisions": m["collisions"],
            "max_xi1": m["max_xi1"], "max_xi2": m["max_xi2"], "peak_accel": m["peak_accel"],
            "raw_peak_accel": raw_peak, "verdict": m["verdict"],
            "saturated_samples": int(sum(v["saturated_samples"] for v in m["vehicles"])),
            "saturated_fraction": m.get("saturated_fraction"),
            "min_separation": m["min_separation"], "min_separation_pair": m["min_separation_pair"],
            "min_separation_t": m["min_separation_t"],
            "separation_violations": m["separation_violations"],
            "vehicle_collisions": m["vehicle_collisions"],
            "chatter_rms_jerk": m.get("chatter_rms_jerk"),
        }
        v = m["verdict"]
        findings.append(Finding(
            "simulated flight", bool(v["envelopes_held"] and v["settled_within_rho_inf"]
                                     and v["collision_free"] and v["all_finite"]
                                     and v.get("not_oscillating", True)),
            f"{m['violations']} envelope violations, {m['collisions']} collision samples "
            f"(+ {m['vehicle_collisions']} vehicle-vehicle), max xi1 = "
            f"{m['max_xi1']:.3f}, max xi2 = {m['max_xi2']:.3f}, settled within rho_inf: "
            f"{v['settled_within_rho_inf']}, saturated after settling: "
            f"{_pct(m.get('saturated_fraction'))} (on {_response_text(mission.vehicles.response)},"
            f" {mission.flight.setpoint} setpoints)", sim))
        # The vehicle pushes are a separately bounded term (avoidance.vehicle_cap) that the
        # saturation may clip by design; the law's own command must fit a_max.
        av = law.avoidance
        push = av.vehicle_cap if av is not None and av.vehicles else 0.0
        findings.append(Finding(
            "predicted peak command", raw_peak <= (p.a_max + push) * 1.0001,
            f"peak |u| before saturation in the simulated flight = {raw_peak:.2f} m/s^2 against "
            f"a_max = {p.a_max:g}" + (f" + the vehicle push bound {push:g}" if push else "")
            + f" ({sim['saturated_samples']} saturated samples)", {"peak": raw_peak}))
        findings.append(predicted_separation(mission, m))
        if figure is not None and res.trajectory is not None:
            from gcs_ptpf.figures import vehicle_separation

            fig = vehicle_separation(res.trajectory, separation=mission.vehicles.separation,
                                     vehicle_radius=mission.vehicles.radius,
                                     airborne_height=mission.vehicles.airborne_height,
                                     title=f"{mission.name}, design check")
            fig.savefig(figure, dpi=110)
    return CheckReport(mission.name, p, axes, findings, sim, _response_text(mission.vehicles.response),
                       mission.flight.setpoint)


def formation_spacing(mission: Mission) -> Finding:
    """The settled formation against ``vehicles.separation``: the closest two slots, and whether
    the envelopes (``rho1_inf`` on every axis) guarantee the separation once settled."""
    d = mission.law.delta
    sep = mission.vehicles.separation
    n = d.shape[0]
    if n < 2:
        return Finding("formation spacing", True, "one vehicle", {})
    gaps = np.linalg.norm(d[:, None] - d[None], axis=2) + np.diag(np.full(n, np.inf))
    i, j = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
    g = float(gaps[i, j])
    worst = g - 2.0 * float(np.linalg.norm(mission.law.position_envelope.rho_inf))
    nums = [s.number for s in mission.vehicles.specs]
    held = ("the envelopes guarantee it once settled" if worst >= sep else
            f"once settled the envelopes allow {max(worst, 0.0):.2f} m; the simulated flight "
            "decides")
    av = mission.law.avoidance
    if av is not None and av.vehicles and g <= sep + av.vehicle_margin:
        held += (f"; slots within separation + avoidance.vehicle_margin = "
                 f"{sep + av.vehicle_margin:g} m: the vehicle push can act on the settled formation")
    return Finding(
        "formation spacing", g >= sep,
        f"closest slots: vehicles {nums[min(i, j)]} and {nums[max(i, j)]}, {g:.2f} m apart "
        f"against vehicles.separation = {sep:g} m ({held})",
        {"min_slot_distance": g, "separation": sep, "guaranteed_after_settling": worst >= sep})


def cylinder_room(mission: Mission, samples: int = 2000) -> list[Finding]:
    """Per static cylinder (pole, tree, mast): where the slots' reference paths ``P_d(t) + delta_i``
    pass within its radius at a height below its top (+ R: the kernels' rounded cap,
    docs/obstacles.md), a vehicle must leave its slot by ``R - s`` (``s``: the path's
    horizontal distance from the axis) to go round it; passes when that is less than the
    horizontal position envelope ``min(rho1_x, rho1_y)`` at that time (Theorem 2 then lets the
    vehicle dodge without violating it). One finding per cylinder a path crosses."""
    obs = mission.obstacles
    cyl = np.flatnonzero(obs.cylinders)
    if cyl.size == 0:
        return []
    law = mission.law
    ts = np.linspace(0.0, mission.duration, samples)
    slots = law.reference.position(ts)[:, None, :] + law.delta[None]  # (T, N, 3)
    rho_xy = law.position_envelope.rho(ts)[:, :2].min(axis=1)  # (T,)
    nums = [s.number for s in mission.vehicles.specs]
    out = []
    assert obs.height is not None
    for b in cyl:
        c, R, h = obs.position0[b], float(obs.radius[b]), float(obs.height[b])
        s_xy = np.hypot(slots[..., 0] - c[0], slots[..., 1] - c[1])
        level = (slots[..., 2] >= c[2] - R) & (slots[..., 2] <= c[2] + h + R)
        need = np.where(level, R - s_xy, -np.inf)  # (T, N)
        if not np.any(need > 0):
            continue
        k, i = np.unravel_index(int(np.argmax(need - rho_xy[:, None])), need.shape)
        margin = float(rho_xy[k] - need[k, i])
        out.append(Finding(
            f"room round cylinder {b + 1}", margin > 0,
            f"vehicle {nums[i]}'s slot passes {s_xy[k, i]:.2f} m from the axis of cylinder "
            f"{b + 1} (R = {R:g} m, h = {h:g} m) at t = {ts[k]:.1f} s: it must leave its slot by "
            f"{need[k, i]:.2f} m against the horizontal envelope rho1 = {rho_xy[k]:.2f} m",
            {"needed": float(need[k, i]), "rho1": float(rho_xy[k]), "t": float(ts[k]),
             "vehicle": nums[i]}))
    return out


def predicted_separation(mission: Mission, m: dict[str, Any]) -> Finding:
    """The simulated flight's minimum vehicle-vehicle distance against ``vehicles.separation``."""
    sep = mission.vehicles.separation
    ms = m.get("min_separation")
    if ms is None:
        return Finding("predicted separation", True, "no two vehicles airborne together", {})
    a, b = m["min_separation_pair"]
    on = mission.law.avoidance is not None and mission.law.avoidance.vehicles
    return Finding(
        "predicted separation", ms >= sep,
        f"min centre distance in the simulated flight {ms:.2f} m (vehicles {a} and {b} at "
        f"t = {m['min_separation_t']:.2f} s) against vehicles.separation = {sep:g} m; "
        f"{m['separation_violations']} samples x pairs below it, {m['vehicle_collisions']} below "
        f"2 radius = {2 * mission.vehicles.radius:g} m (vehicle avoidance "
        f"{'on' if on else 'off'})",
        {"min_separation": ms, "separation": sep,
         "separation_violations": m["separation_violations"],
         "vehicle_collisions": m["vehicle_collisions"]})


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f} %"


def _vec(a: NDArray[np.float64]) -> str:
    return "[" + ", ".join(f"{x:.3g}" for x in np.asarray(a).ravel()) + "]"


def format_report(report: CheckReport) -> str:
    """Plain-text report (the command renders it with rich when on a terminal)."""
    p = report.platform
    lines = [f"design check: {report.mission} as flown at {p.rate:g} Hz, |u| <= {p.a_max:g} m/s^2,"
             f" lag {p.lag:g} s, delay {p.delay_steps} sample(s), {report.response}, "
             f"{report.setpoint} setpoints"]
    for f in report.findings:
        lines.append(f"  [{'ok' if f.ok else 'FAIL'}] {f.name}: {f.detail}")
    lines.append(f"verdict: {report.verdict}")
    return "\n".join(lines)
