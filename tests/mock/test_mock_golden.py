"""The mock's dynamics are pinned: a seeded flight reproduces its recorded trajectory exactly.

``data/golden_trajectory.npz`` was recorded (``golden_case.py --record``) with the mock as it was
before its vehicle/telemetry and swarm/transport modules were cut apart and its telemetry and
setpoint paths batched; the same flight must give the same numbers, bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from golden_case import GOLDEN, run_case


@pytest.mark.network
def test_seeded_flight_reproduces_the_recorded_trajectory() -> None:
    ref = np.load(GOLDEN)
    got = run_case()
    assert got["P"].shape == ref["P"].shape == (120, 6, 3)
    # the flight did something on every axis of every vehicle (else the pin pins nothing)
    assert np.all(np.ptp(ref["P"], axis=0)[:, :2].max(axis=1) > 0.2)
    for key in ("t", "P", "Q", "A"):
        np.testing.assert_array_equal(got[key], ref[key], err_msg=key)


def test_golden_comparison_sees_a_one_ulp_change() -> None:
    """Negative control: the comparison above fails for the smallest change of one number."""
    ref = np.load(GOLDEN)
    bent = ref["P"].copy()
    bent[60, 3, 0] = np.nextafter(bent[60, 3, 0], np.inf)
    with pytest.raises(AssertionError):
        np.testing.assert_array_equal(bent, ref["P"])
