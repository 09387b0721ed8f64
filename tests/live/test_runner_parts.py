"""The live runner's parts on their own: the tick grid's phase lock, supervision's verdicts, a
tick's answers; and the names other modules import from gcs_ptpf.live.runner."""

from __future__ import annotations

import numpy as np
import pytest

from gcs_ptpf.live.supervision import VehicleHealth, leave_loop, stall_problem, vehicle_faults
from gcs_ptpf.live.tick_grid import PHASE_STEP, PHASE_TARGET, TickGrid


def test_the_grid_jumps_to_the_telemetry_once_then_moves_a_tenth_at_most_phase_step() -> None:
    g = TickGrid(0.02)
    # samples arrived (median) at wall 9.99 s, now wall 10.0 s = clock 5.0 at speedup 2:
    # arrived at clock 4.98; the interval's middle is close - 0.5 h = 4.99 - 0.01 -> error +0.0
    assert g.error(4.99, [], 5.0, 10.0, 2.0) is None
    err = g.error(4.99, [9.98, 9.99, 10.0], 5.0, 10.0, 2.0)
    assert err == pytest.approx(4.98 - (4.99 - PHASE_TARGET * 0.02))
    g.lock(0.007)
    assert g.locked and g.phase == pytest.approx(0.007)  # the first error: at once
    g.lock(0.001)
    assert g.phase == pytest.approx(0.007 + 0.0001)  # a tenth of it
    g.lock(1.0)
    assert g.phase == pytest.approx(0.0071 + PHASE_STEP * 0.02)  # clamped
    g.lock(None)
    assert g.phase == pytest.approx(0.0071 + PHASE_STEP * 0.02)
    assert g.close(100.0, 0.4) == pytest.approx(100.4 + g.phase)
    assert g.ticks_behind(100.0 + 3 * 0.02, 100.0) == 3 and g.ticks_behind(100.0, 100.01) == -1


def test_supervision_names_the_first_fault_of_each_vehicle_and_only_those() -> None:
    P = np.array([[0.0, 0, 5], [0, 0, 5], [0, 0, 500], [0, 0, 5]])
    age = np.array([0.1, 0.9, 0.9, 0.1])
    nonfinite = np.array([False, False, False, True])
    lo, hi = np.array([-50.0, -50, 0]), np.array([50.0, 50, 100])
    faults = vehicle_faults(P, age, nonfinite, 0.5, lo, hi)
    assert [r for r, _ in faults] == [1, 2, 3]
    assert faults[0][1] == "telemetry lost (0.90 s old > 0.5 s)"
    assert faults[1][1].startswith("telemetry lost")  # telemetry first, then the fence
    assert faults[2][1] == "non-finite command"
    assert vehicle_faults(P[[0]], age[[0]], nonfinite[[0]], 0.5, lo, hi) == []
    fenced = vehicle_faults(P, age * 0, nonfinite, 0.5, lo, hi)[0]
    assert fenced == (2, "left the geofence at [0.0, 0.0, 500.0]")
    hl = VehicleHealth()
    leave_loop(hl, "x", 3.0, np.array([1.23456, np.nan, 0.0]), 0.5)
    assert (hl.active, hl.lost_at, hl.position, hl.last_sample_t) == (False, 3.0, [1.235, None, 0.0], 2.5)


def test_stall_verdicts() -> None:
    assert stall_problem("v1", "GUID_TIMEOUT", 0.5, 1.0, 5.0, False) is None
    assert "exceeds flight.max_stall = 1 s" in str(stall_problem("v1", "GUID_TIMEOUT", 3.0, 1.0, 5.0, False))
    assert "signing" in str(stall_problem("v1", "COM_OF_LOSS_T", None, 1.0, 5.0, True))
    assert "max_stall = inf" in str(stall_problem("v1", "COM_OF_LOSS_T", None, 1.0, 5.0, False))


def test_the_runner_still_exports_what_others_import() -> None:
    from gcs_ptpf.live import runner

    for name in ("LiveRunner", "RunOptions", "RunResult", "PHASE_STEP", "exit_code", "_percentiles",
                 "atomic_write_text", "write_sidecar", "ADSB_BARO_MARGIN", "adsb_obstacle",
                 "autopilot_name", "VehicleHealth", "EXIT_ALL_OUT", "PROGRESS_EVERY"):
        assert hasattr(runner, name), name
    assert runner.exit_code("mission complete", 3, 3) == runner.EXIT_OK
    assert runner.exit_code("mission complete", 2, 3) == runner.EXIT_VEHICLES_LOST
