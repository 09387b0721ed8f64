"""Metrics judge each vehicle only while it is in the loop; the exit status of a flight."""

from __future__ import annotations

import numpy as np

from gcs_ptpf.live.runner import (
    EXIT_ALL_OUT,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_TERMINATED,
    EXIT_VEHICLES_LOST,
    exit_code,
)
from gcs_ptpf.metrics import MetricsAccumulator


def _acc(n: int = 3) -> MetricsAccumulator:
    return MetricsAccumulator(np.zeros((n, 3)), np.zeros((n, 3)), np.full(3, 0.5), np.full(3, 1.0),
                              np.array([1.0]), a_max=10.0)


def _update(acc: MetricsAccumulator, t: float, P: np.ndarray, active: np.ndarray | None) -> None:
    n = P.shape[0]
    z = np.zeros((n, 3))
    acc.update(t, P, z, z, z, np.full(3, 2.0), np.full(3, 2.0), np.zeros(3), z,
               np.array([[50.0, 0.0, 0.0]]), np.zeros((n, 1), dtype=bool), np.zeros(n, dtype=bool),
               np.zeros(n, dtype=bool), np.zeros(n), active)


def test_a_vehicle_out_of_the_loop_is_not_scored_after() -> None:
    acc = _acc()
    P = np.zeros((3, 3))
    _update(acc, 0.0, P, None)
    P[1] = [0.0, 0.0, 0.4]  # xi1 = 0.2 while it flies
    _update(acc, 0.5, P, np.array([True, True, True]))
    P[1] = [30.0, 0.0, -5.0]  # then its frozen / abandoned state drifts far off: not judged
    for t in (1.0, 1.5, 2.0):
        _update(acc, t, P, np.array([True, False, True]))
    done = np.array([True, False, True])
    r = acc.result(done)
    assert r["violations"] == 0 and r["max_xi1"] == 0.2
    assert [v["samples"] for v in r["vehicles"]] == [5, 2, 5]
    assert r["vehicles"][1]["final_error"]["x"] is None  # lost before its settling time
    assert r["verdict"]["settled_within_rho_inf"]  # judged on the vehicles that completed
    assert r["vehicles"][1]["obstacles"][0]["min_distance"] == 50.0
    assert not acc.result(np.ones(3, dtype=bool))["verdict"]["settled_within_rho_inf"]


def test_all_masked_sample_changes_nothing() -> None:
    acc = _acc(2)
    _update(acc, 0.0, np.full((2, 3), 100.0), np.zeros(2, dtype=bool))
    r = acc.result(np.zeros(2, dtype=bool))
    assert r["violations"] == 0 and r["collisions"] == 0 and r["samples"] == 1
    assert not r["verdict"]["settled_within_rho_inf"]


def test_exit_codes() -> None:
    assert exit_code("mission complete", 6, 6) == EXIT_OK == 0
    # an operator's stop is clean but not a completed mission: 128 + the signal
    assert exit_code("signal SIGINT", 6, 6) == EXIT_INTERRUPTED == 130
    assert exit_code("stop requested", 6, 6) == EXIT_INTERRUPTED
    assert exit_code("signal SIGTERM", 2, 6) == EXIT_TERMINATED == 143
    assert exit_code("mission complete", 5, 6) == EXIT_VEHICLES_LOST == 3
    assert exit_code("all vehicles out", 0, 6) == EXIT_ALL_OUT == 4
    assert exit_code("signal SIGINT", 0, 6) == EXIT_ALL_OUT


def test_vehicle_clock_runs_on_when_every_vehicle_is_silent() -> None:
    """A slow vehicle clock slows mission time; total silence longer than stall_limit does not
    freeze it (a swarm that went silent at once must still be reported lost)."""
    from gcs_ptpf.live.clock import VehicleClock

    wall = [100.0]
    c = VehicleClock(2.0, clock=lambda: wall[0], max_extrapolation=0.05, stall_limit=1.0)
    c.observe(10_000, 100.0)
    wall[0] = 100.5  # slow or frozen clock, within the stall limit: extrapolated 0.05 s at most
    assert c.now() == 10.05
    wall[0] = 102.0  # 1 s of wall past the stall limit at 2x: 2 s more
    assert abs(c.now() - 12.05) < 1e-9
    assert abs(c.wall_at(12.05) - 102.0) < 1e-9
    c.observe(10_100, 102.0)  # a late sample never moves it back
    assert c.now() >= 12.05
