"""The benchmark's baseline (benchmarks/baseline_prototype.py, a plain numpy/scipy prototype of
the printed law) computes the same command as FormationLaw, so the speed ratio the benchmarks
print compares equal work (issue 16, item 3)."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.core.law import FormationLaw, LawConfig, ObstacleField

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from baseline_prototype import PrototypeLaw, scenario


def crowded(n: int, m: int) -> tuple[LawConfig, np.ndarray, np.ndarray, ObstacleField]:
    """bench_core's scenario squeezed so that vehicles and obstacles are within reach (both
    pushes act), without the saturation (which would hide differences in the terms)."""
    cfg, P, Q, _ = scenario(n, m)
    cfg = replace(cfg, controller=replace(cfg.controller, a_max=np.inf))
    P = P.copy()
    P[:, 0] *= 0.3  # slots 1.2 m apart: inside separation + margin
    rng = np.random.default_rng(n)
    hit = rng.choice(n, m, replace=False)
    # obstacles 0.6 m from a vehicle, closing on it: clearance 0.3 m < dis_saf
    field = ObstacleField(P[hit] + np.array([0.6, 0.0, 0.0]), Q[hit] + np.array([-1.0, 0, 0]),
                          np.full(m, 0.3))
    return cfg, P, Q, field


def run(law: FormationLaw | PrototypeLaw, P: np.ndarray, Q: np.ndarray, field: ObstacleField,
        ticks: int = 12) -> list[np.ndarray]:
    """The commands of ``ticks`` steps."""
    law.start(0.0)
    out = []
    for k in range(ticks):
        t = 0.02 * k + 0.013 * (k > 5)  # a tick of odd length: several filter sub-steps
        o = law.step(t, P, Q, field.at(t))
        out.append(o if isinstance(o, np.ndarray) else o.u)
    return out


@pytest.mark.parametrize("n", [6, 250])  # 250: the sort-and-sweep broad phase (> 200 vehicles)
@pytest.mark.parametrize("dense", [False, True])
def test_prototype_commands_match_formation_law(n: int, dense: bool) -> None:
    cfg, P, Q, field = crowded(n, 3)
    law = FormationLaw(cfg)
    ref = run(law, P, Q, field)
    last = law.step(0.3, P, Q, field.at(0.3))
    assert last.avoid_active.sum() >= 1  # the obstacle push is exercised ...
    assert np.abs(last.u_avoid).max() > 1.0  # ... and the vehicles' push
    got = run(PrototypeLaw(cfg, dense=dense), P, Q, field)
    for a, b in zip(ref, got, strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9)


def test_prototype_comparison_sees_each_avoidance_term() -> None:
    """Negative control: the same comparison fails with either push left out of the prototype."""
    cfg, P, Q, field = crowded(6, 3)
    ref = run(FormationLaw(cfg), P, Q, field)
    assert cfg.avoidance is not None
    no_vehicles = replace(cfg, avoidance=replace(cfg.avoidance, vehicles=False))
    got = run(PrototypeLaw(no_vehicles), P, Q, field)
    assert max(np.abs(a - b).max() for a, b in zip(ref, got, strict=True)) > 0.1
    empty = ObstacleField.empty()
    got = run(PrototypeLaw(cfg), P, Q, empty)
    assert max(np.abs(a - b).max() for a, b in zip(ref, got, strict=True)) > 0.1
