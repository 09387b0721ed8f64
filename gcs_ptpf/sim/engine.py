"""The simulator's inner loop over control ticks, as one kernel.

Per tick: the control law (:func:`~gcs_ptpf.core.law.law_kernel`, the very function the live
loop calls), the metrics (:func:`~gcs_ptpf.metrics.metrics_kernel`), the record, the transport
delay and the plant (:func:`~gcs_ptpf.plant.hold_kernel` / :func:`~gcs_ptpf.plant.step_kernel`).
The Python driver (:mod:`gcs_ptpf.sim.simulator`) tabulates everything that depends on time
alone for a chunk of ticks and calls :func:`run_ticks` once per chunk, so with numba the loop
runs compiled; without it, the same code runs as numpy, one tick at a time.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.controller import saturate_kernel
from gcs_ptpf.core.jit import kernel
from gcs_ptpf.core.law import law_kernel
from gcs_ptpf.core.obstacles import ObstacleArrays
from gcs_ptpf.core.separation import separation_kernel
from gcs_ptpf.core.setpoint import commit_kernel, law_inputs_kernel
from gcs_ptpf.metrics import metrics_kernel, oscillation_kernel
from gcs_ptpf.plant import hold_kernel, near_ground, respond_kernel, step_kernel

#: rows of the per-tick vehicle record (K, 8, N, 3)
RECORD_ROWS = ("P", "Q", "u", "q1", "v", "xi1", "xi2", "u_avoid")


@kernel
def run_ticks(
    k0: int, k1: int, every: int,
    plant: tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray],
    plant_c: NDArray,
    law: tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray,
               NDArray, NDArray, NDArray, NDArray, NDArray],
    law_c: NDArray,
    tables: tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, ObstacleArrays, NDArray,
                  NDArray, NDArray, NDArray],
    acc: tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray,
               NDArray, NDArray, NDArray, NDArray, NDArray],
    rec: tuple[NDArray, NDArray, NDArray, NDArray, NDArray],
    resp: tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray,
                NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray,
                NDArray],
    resp_c: NDArray,
    vsep: tuple[NDArray, NDArray, NDArray, NDArray, NDArray, NDArray, NDArray],
) -> None:
    """Simulate ticks ``k0 .. k1 - 1`` (tables are indexed from ``k0``), in place.

    ``plant`` = (P, Q, A, pending delay queue (d, N, 3), queue head [int], d_sub (chunk, nsub,
    N, 3)); ``plant_c`` = [control period, physics step, physics steps per tick, lag, vehicle
    a_max, ground?, has disturbance?, last tick].     ``law`` and ``law_c`` hold the law's
    arrays and scalars (see :class:`~gcs_ptpf.core.law.LawArrays`; ``law[12]`` its ``active``
    mask, (N, 1)); ``tables`` the chunk's time
    tables (the obstacles' positions per tick with the rest of the obstacles, every kind, in one
    :class:`~gcs_ptpf.core.obstacles.ObstacleArrays`); ``acc`` the metric accumulators; ``rec``
    the record arrays (written every
    ``every`` ticks when ``every > 0``). ``resp`` and ``resp_c`` drive vehicles with a response
    model (:func:`~gcs_ptpf.plant.respond_kernel`) and the setpoint modes and prediction of
    :mod:`gcs_ptpf.core.setpoint`: ``resp`` = (S, H, H's head, I, reference P, reference V,
    previous command, command ring, wP, wQ, tau, C, Dm, lim, law P, law Q, setpoint (3, N, 3),
    oscillation counts, last command (:func:`~gcs_ptpf.metrics.oscillation_kernel`));
    ``resp_c`` = [response on?, mode, predict?, leash_p, leash_v, jerk step, spool-up s, last
    settling time, the law's a_max]. The
    delay queue ``pending`` holds whole setpoints (d, 3, N, 3). ``vsep`` = (ids, groups,
    vehicle-avoidance constants, judged mask, nearest-neighbour distances, separation floats,
    separation counts): the law's vehicle avoidance and the separation metrics
    (:func:`~gcs_ptpf.core.separation.separation_kernel`).
    """
    P, Q, A, pending, head, d_sub = plant
    hc, hp, nsub_f, tau, a_veh, ground_f, has_d_f, last_f = (
        plant_c[0], plant_c[1], plant_c[2], plant_c[3], plant_c[4], plant_c[5], plant_c[6],
        plant_c[7])
    nsub = int(nsub_f)
    ground = ground_f > 0.5
    has_d = has_d_f > 0.5
    last = int(last_f)
    F, idx, w, D, b, Fb, fc, delta, gamma, K1, K2, K3, in_graph = law
    hf, v_max, ff_f, a_max, form_f, a_printed = (
        law_c[0], law_c[1], law_c[2], law_c[3], law_c[4], law_c[5])
    ac = law_c[6:12]
    feedforward = ff_f > 0.5
    avoid_form = int(form_f)
    ts, ref_tab, rho1_tab, rho2_tab, Pd_tab, obs_tab, obst, settle, wP, wQ, no_ref = tables
    (max_xi1, max_xi2, viol1, viol2, final_err, min_dist, coll, peak, sat_n, nonf_n,
     active_n, active_hist, raw_peak) = acc
    rec_t, rec_vec, rec_env, rec_obs, rec_active = rec
    v_ids, v_grp, vc, v_judged, v_near, sep_f, sep_i = vsep
    (S, Hh, rhead, Iv, Pr, Vr, u_prev, ring, wP_pred, wQ_pred, tau_pred, Cr, Dm, lim, PL, QL,
     setp, osc, u_last) = resp
    t_settle, a_law = resp_c[7], resp_c[8]
    use_resp = resp_c[0] > 0.5
    mode = int(resp_c[1])
    predict = resp_c[2] > 0.5
    leash_p, leash_v, jerk_step, spool = resp_c[3], resp_c[4], resp_c[5], resp_c[6]
    shaped = use_resp or mode > 0 or predict or np.isfinite(jerk_step)
    n = P.shape[0]
    delay = pending.shape[0]
    terms = np.empty((7, n, 3))
    u_av = np.empty((n, 3))
    zero = np.zeros((n, 3))
    for k in range(k0, k1):
        j = k - k0
        t = ts[j]
        ref = ref_tab[j] if k > 0 else no_ref  # sub-steps of [t_(k-1), t_k)
        ob = ObstacleArrays(obs_tab[j], obst.velocity, obst.radius, obst.height, obst.kind)
        if shaped:
            law_inputs_kernel(mode, P, Q, Pr, Vr, leash_p, leash_v, predict, ring, wP_pred, wQ_pred,
                              tau_pred, PL, QL)
        else:
            PL[:] = P
            QL[:] = Q
        u, norm, sat, nonf, active = law_kernel(
            F, idx, w, D, b, ref, Fb, fc, hf, PL, QL, delta, gamma, rho1_tab[j], rho2_tab[j],
            K1, K2, v_max, feedforward, a_max, avoid_form, K3, ac, ob, a_printed, terms, u_av,
            v_ids, v_grp, vc, PL, QL)
        u = u * in_graph  # (N, 1): 0 for a lost vehicle, commanded nothing (core.repair)
        if shaped:
            commit_kernel(mode, u, u_prev, jerk_step, Pr, Vr, hc, ring, setp)
        else:
            setp[2] = u
        oscillation_kernel(t, u, u_last, a_law, t_settle, osc)
        metrics_kernel(t, P, Q, F[0], terms[2], rho1_tab[j], rho2_tab[j], Pd_tab[j], u, delta,
                       gamma, settle, ob, max_xi1, max_xi2, viol1, viol2,
                       final_err, min_dist, coll, peak)
        separation_kernel(t, P, v_grp, v_judged, v_near, sep_f, sep_i)
        raw_peak[:] = np.maximum(raw_peak, norm)
        sat_n += np.where(sat, 1, 0)
        nonf_n += np.where(nonf, 1, 0)
        active_n += np.where(active, 1, 0)
        if active_hist.shape[0] > 0:
            active_hist[j] = active
        if every > 0 and k % every == 0:
            r = k // every
            rec_t[r] = t
            rec_vec[r, 0] = P
            rec_vec[r, 1] = Q
            rec_vec[r, 2] = u
            rec_vec[r, 3] = F[0]
            rec_vec[r, 4] = terms[2]
            # xi of the true states (15), as metrics_kernel judges them (in the reference
            # setpoint modes the law's terms[1], terms[4] are the reference's)
            rec_vec[r, 5] = (P - F[0] - delta) / rho1_tab[j]
            rec_vec[r, 6] = (Q - terms[2] - gamma) / rho2_tab[j]
            rec_vec[r, 7] = u_av
            rec_env[r, 0] = rho1_tab[j]
            rec_env[r, 1] = rho2_tab[j]
            rec_env[r, 2] = Pd_tab[j]
            rec_obs[r] = obs_tab[j]
            rec_active[r] = active
        if k == last:
            continue
        if delay > 0:
            h0 = head[0]
            applied = pending[h0].copy()
            pending[h0] = setp
            head[0] = (h0 + 1) % delay
        else:
            applied = setp.copy()
        if use_resp:
            for s in range(nsub):
                d = d_sub[j, s] if has_d else zero
                respond_kernel(P, Q, A, S, Hh, rhead, Iv, applied, mode, Cr, Dm, lim, spool, a_veh,
                               d, hp, t + s * hp, ground)
            continue
        uc = saturate_kernel(applied[2], a_veh)[0]
        if ground and near_ground(P, Q, A, uc, hc):
            for s in range(nsub):
                d = d_sub[j, s] if has_d else zero
                step_kernel(P, Q, A, uc, d, hp, tau, True)
        elif has_d:
            dP = np.zeros((n, 3))
            dQ = np.zeros((n, 3))
            for s in range(nsub):
                dP += wP[s] * d_sub[j, s]
                dQ += wQ[s] * d_sub[j, s]
            hold_kernel(P, Q, A, uc, hc, tau, dP, dQ)
        else:
            hold_kernel(P, Q, A, uc, hc, tau, zero, zero)
