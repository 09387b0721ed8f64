"""Closed-loop guarantees on the shipped missions (Theorem 2 and the study's numbers):
gcs_ptpf/sim/simulator.py driving the whole law over the plant.

Each mission is simulated once per session (module-scoped fixtures).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.mission import Mission, load_mission
from gcs_ptpf.sim.simulator import SimulationResult, simulate, simulate_batch

pytestmark = pytest.mark.slow

CONFIGS = Path(__file__).resolve().parents[2] / "mission_configs"
AXES = "xyz"


def _mission(name: str) -> Mission:
    return load_mission(CONFIGS / f"{name}.toml")


def _paper_law(name: str) -> Mission:
    """The paper's study with the paper's law: no vehicle-vehicle term (the paper has none; its
    unsaturated 1 kHz law with rho1_inf = 0.5 m in Y has no room for one, docs/separation.md)."""
    m = _mission(name)
    assert m.law.avoidance is not None
    return m.with_changes(law=replace(m.law, avoidance=replace(m.law.avoidance, vehicles=False)))


@pytest.fixture(scope="module")
def paper() -> Mission:
    return _paper_law("paper")


@pytest.fixture(scope="module")
def paper_run(paper: Mission) -> SimulationResult:
    return simulate(paper, record=True, record_rate=10.0)


@pytest.fixture(scope="module")
def ablation_run(paper: Mission) -> SimulationResult:
    return simulate(paper, ablation=True, record=True, record_rate=10.0)


@pytest.fixture(scope="module")
def intent_run() -> SimulationResult:
    return simulate(_paper_law("paper_intent"), record=False)


@pytest.fixture(scope="module")
def intent_blind_run() -> SimulationResult:
    return simulate(_paper_law("paper_intent"), avoidance=False, record=False)


@pytest.fixture(scope="module")
def flight() -> Mission:
    return _mission("paper_flight")


@pytest.fixture(scope="module")
def flight_run(flight: Mission) -> SimulationResult:
    return simulate(flight, record=False)


@pytest.fixture(scope="module")
def flight_blind_run(flight: Mission) -> SimulationResult:
    return simulate(flight, avoidance=False, record=False)


@pytest.fixture(scope="module")
def flight_batch(flight: Mission) -> SimulationResult:
    return simulate_batch(flight, seeds=20, duration=flight.duration)


def dist_min_clearance(m: dict) -> float:
    return float(m["distribution"]["min_clearance_to_radius"]["min"])


def _final(metrics: dict) -> np.ndarray:
    return np.array([[v["final_error"][a] for a in AXES] for v in metrics["vehicles"]], dtype=float)


def _rinf(metrics: dict) -> np.ndarray:
    return np.array([metrics["vehicles"][0]["rho_inf"][a] for a in AXES])


def _min_distance_minus_radius(metrics: dict) -> np.ndarray:
    return np.array([[o["min_distance"] - o["radius"] for o in v["obstacles"]] for v in metrics["vehicles"]])


def assert_guarantees(metrics: dict, vehicles: bool = True) -> None:
    """Theorem 2: |xi| < 1 throughout, |P - P_d - delta| < rho_inf after T, and no collision
    (with a bird; with another vehicle too when ``vehicles``)."""
    assert metrics["violations"] == 0
    assert metrics["max_xi1"] < 1 and metrics["max_xi2"] < 1
    final = _final(metrics)
    assert np.all(np.isfinite(final))
    assert np.all(final < _rinf(metrics)), final
    assert metrics["collisions"] == 0
    assert np.all(_min_distance_minus_radius(metrics) > 0)
    verdict = metrics["verdict"]
    assert verdict["envelopes_held"] and verdict["settled_within_rho_inf"]
    if vehicles:
        assert metrics["vehicle_collisions"] == 0 and verdict["collision_free"]
    assert verdict["all_finite"]


# --- the paper's study (continuous-time control) ---------------------------------------------


def test_paper_mission_keeps_every_guarantee(paper_run: SimulationResult) -> None:
    m = paper_run.metrics
    assert_guarantees(m, vehicles=False)
    assert m["samples"] == 40001 and m["t_end"] == pytest.approx(40.0)


def test_paper_study_flies_its_vehicles_through_each_other(paper_run: SimulationResult) -> None:
    # The paper's own scenario (its law has no vehicle-vehicle term): the verdict says so.
    m = paper_run.metrics
    assert m["vehicle_collisions"] > 0 and m["min_separation"] < 2 * m["vehicle_radius"]
    assert m["verdict"]["collision_free"] is False


def test_paper_mission_trajectory_stays_inside_the_envelope(paper_run: SimulationResult) -> None:
    tr = paper_run.trajectory
    assert tr is not None
    assert np.all(np.abs(tr.xi1) < 1) and np.all(np.abs(tr.xi2) < 1)
    # e1 = P - q1 - delta recomputed from the record, against rho1(t)
    e1 = tr.P - tr.q1 - tr.delta[None]
    assert np.all(np.abs(e1) < tr.rho1[:, None, :])


def test_paper_intent_dodges_both_birds(intent_run: SimulationResult) -> None:
    m = intent_run.metrics
    assert_guarantees(m, vehicles=False)
    assert m["avoidance_intervals"], "the birds cross the formation: avoidance must act"
    assert any(iv["vehicle"] == 6 and iv["obstacle"] == 1 for iv in m["avoidance_intervals"])


def test_paper_intent_without_avoidance_collides(intent_blind_run: SimulationResult) -> None:
    m = intent_blind_run.metrics
    assert m["collisions"] > 0
    gap = _min_distance_minus_radius(m)
    assert gap.min() < 0
    assert gap[5, 0] < 0  # UAV6 flies into bird 1 (the study: 0.06 m centre distance)
    assert not m["verdict"]["collision_free"] and m["collisions"] > 0
    assert m["violations"] == 0  # tracking alone still holds its envelopes


# --- flyable: 50 Hz, saturated, lagged, delayed ---------------------------------------------


def test_paper_flight_keeps_every_guarantee_within_a_max(flight_run: SimulationResult) -> None:
    m = flight_run.metrics
    # the vehicles' separation on this mission: tests/core/test_core_separation.py
    assert_guarantees(m, vehicles=False)
    peaks = np.array([v["peak_accel"] for v in m["vehicles"]])
    assert np.all(peaks <= 10.0 * (1 + 1e-12))
    assert m["verdict"]["within_a_max"]
    assert m["control_rate"] == 50.0 and m["delay_steps"] == 1


def test_paper_flight_without_avoidance_collides(flight_blind_run: SimulationResult) -> None:
    m = flight_blind_run.metrics
    assert m["collisions"] > 0
    assert _min_distance_minus_radius(m).min() < 0


def test_paper_flight_batch_of_20_random_starts_holds_the_envelopes(flight_batch: SimulationResult) -> None:
    m = flight_batch.metrics
    assert m["seeds"] == 20 and m["vehicles_per_seed"] == 6
    assert m["runs_with_violations"] == 0 and m["violations"] == 0
    assert m["runs_not_settled"] == 0
    # no bird is hit; the vehicles' separation over random starts is the Monte Carlo of
    # tests/core/test_core_separation.py (the shipped random spawn puts vehicles 0.02 m apart)
    assert m["collisions"] == 0 and dist_min_clearance(m) > 0
    dist = m["distribution"]
    assert dist["max_xi1"]["max"] < 1 and dist["max_xi2"]["max"] < 1
    assert dist["final_error_over_rho_inf"]["max"] < 1
    assert m["verdict"]["within_a_max"]


# --- Fig. 8: constant envelopes instead of the PTPF -----------------------------------------


def test_ablation_final_errors_are_larger_than_with_the_ptpf(
    paper_run: SimulationResult, ablation_run: SimulationResult
) -> None:
    assert ablation_run.metrics["violations"] == 0
    assert np.any(_final(ablation_run.metrics) > _final(paper_run.metrics))


def test_ablation_errors_after_the_settling_time_are_larger_on_every_axis(
    paper: Mission, paper_run: SimulationResult, ablation_run: SimulationResult
) -> None:
    # Compare |P - P_d - delta| over the same window t >= max T of the PTPF (23.73 s): a
    # constant rho = rho0 leaves the barrier's gain at 2 K1 / rho0 instead of 2 K1 / rinf.
    T = float(paper.law.position_envelope.settling_time.max())

    def late_error(run: SimulationResult) -> np.ndarray:
        tr = run.trajectory
        assert tr is not None
        err = np.abs(tr.P - tr.P_d[:, None, :] - tr.delta[None])
        return err[tr.t >= T].max(axis=(0, 1))  # per axis, worst vehicle

    ptpf, const = late_error(paper_run), late_error(ablation_run)
    assert np.all(const > ptpf), (const, ptpf)
    assert np.all(ptpf < paper.law.position_envelope.rho_inf)


def test_ablation_final_error_excludes_the_initial_transient(ablation_run: SimulationResult) -> None:
    # the recorded ablation errors after 23.7 s are below 0.32 m on Z for every vehicle
    assert np.all(_final(ablation_run.metrics)[:, 2] < 1.0)
