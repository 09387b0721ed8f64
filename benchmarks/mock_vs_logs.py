"""Replay the shared step-and-chirp SITL logs through the mock's own vehicle model.

Prints the RMS velocity error per axis (as a fraction of the recorded velocity's RMS) for the
``px4`` profile on ``px4_sih_accel_steps.tlog`` and the ``ardupilot`` profile on
``arducopter_default_accel_steps.tlog``, and writes docs/figures/mock_vs_px4.png and
docs/figures/mock_vs_ardupilot.png. See :mod:`sitl_mock.replay_check` and docs/mock.md.

    GCS_PTPF_JIT=0 .venv/bin/python benchmarks/mock_vs_logs.py [--no-anchor] [--figures DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sitl_mock.replay_check import main

if __name__ == "__main__":
    sys.exit(main())
