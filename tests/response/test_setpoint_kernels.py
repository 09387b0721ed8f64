"""Setpoint modes and the predictor (gcs_ptpf.core.setpoint): hand-derived and exact cases."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_ptpf.core.setpoint import (
    commit_kernel,
    law_inputs_kernel,
    predictor_length,
    predictor_weights,
)
from gcs_ptpf.plant import ResponsePlant
from gcs_ptpf.response import ResponseModel


def test_predictor_weights_by_hand() -> None:
    # tau = 50 ms, h = 20 ms: the commands 1, 2, 3 ticks old still act for 20, 20, 10 ms
    wP, wQ = predictor_weights(np.full((1, 3), 0.05), 0.02, 3)
    assert wQ[:, 0, 0] == pytest.approx([0.02, 0.02, 0.01])
    assert wP[:, 0, 0] == pytest.approx([0.0002, 0.0006, 0.00045])
    assert wQ[:, 0, 0].sum() == pytest.approx(0.05)
    assert predictor_length(np.full((1, 3), 0.05), 0.02) == 4


def test_prediction_is_exact_for_a_pure_delay() -> None:
    """With a dead time of whole ticks and nothing else, the predicted state is the future one."""
    h, dead, hp = 0.02, 0.06, 0.001
    plant = ResponsePlant(np.zeros((1, 3)), [ResponseModel("d", dead_time_s=[dead] * 3)], hp, 100.0)
    tau = np.full((1, 3), dead)
    L = predictor_length(tau, h)
    wP, wQ = predictor_weights(tau, h, L)
    ring = np.zeros((L, 1, 3))
    rng = np.random.default_rng(1)
    preds, states = [], []
    for k in range(40):
        PL, QL = np.zeros((1, 3)), np.zeros((1, 3))
        law_inputs_kernel(0, plant.P.copy(), plant.Q.copy(), np.zeros((1, 3)), np.zeros((1, 3)),
                          1.0, 1.0, True, ring, wP, wQ, tau, PL, QL)
        preds.append((PL.copy(), QL.copy()))
        states.append((plant.P.copy(), plant.Q.copy()))
        u = rng.uniform(-3, 3, size=(1, 3))
        sp = np.zeros((3, 1, 3))
        commit_kernel(0, u, np.zeros((1, 3)), np.inf, np.zeros((1, 3)), np.zeros((1, 3)), h, ring, sp)
        for s in range(20):
            plant.step(sp, 0, 10.0 + k * h + s * hp)
    shift = round(dead / h)
    # negative control: without the prediction the law would see a different (older) state
    assert max(float(np.abs(states[k][0] - states[k + shift][0]).max()) for k in range(5, 40 - shift)) > 1e-3
    for k in range(5, 40 - shift):
        assert np.allclose(preds[k][0], states[k + shift][0], atol=1e-9)
        assert np.allclose(preds[k][1], states[k + shift][1], atol=1e-9)


def test_reference_integrates_the_held_command_and_stays_on_its_leash() -> None:
    h = 0.02
    Pr, Vr = np.zeros((1, 3)), np.zeros((1, 3))
    sp = np.zeros((3, 1, 3))
    for _ in range(50):  # 1 s of 1 m/s^2: v = 1, p = 0.5 (exact under the hold)
        commit_kernel(2, np.array([[1.0, 0.0, 0.0]]), np.zeros((1, 3)), np.inf, Pr, Vr, h,
                      np.zeros((0, 1, 3)), sp)
    assert Vr[0, 0] == pytest.approx(1.0) and Pr[0, 0] == pytest.approx(0.5)
    assert sp[0, 0, 0] == pytest.approx(0.5 - 1.0 * h + 0.5 * h * h)  # the last tick's start
    # the vehicle stayed at the origin: the law sees the reference pulled back to 0.3 m / 0.4 m/s
    PL, QL = np.zeros((1, 3)), np.zeros((1, 3))
    law_inputs_kernel(2, np.zeros((1, 3)), np.zeros((1, 3)), Pr, Vr, 0.3, 0.4, False,
                      np.zeros((0, 1, 3)), np.zeros((0, 1, 3)), np.zeros((0, 1, 3)), np.zeros((1, 3)),
                      PL, QL)
    assert PL[0, 0] == pytest.approx(0.3) and QL[0, 0] == pytest.approx(0.4)
    assert Pr[0, 0] == pytest.approx(0.3)


def test_jerk_limit_on_the_command() -> None:
    u_prev = np.zeros((1, 3))
    u = np.array([[3.0, 4.0, 0.0]])
    commit_kernel(0, u, u_prev, 0.5, np.zeros((1, 3)), np.zeros((1, 3)), 0.02, np.zeros((0, 1, 3)),
                  np.zeros((3, 1, 3)))
    assert np.linalg.norm(u) == pytest.approx(0.5) and u[0, 1] / u[0, 0] == pytest.approx(4 / 3)
