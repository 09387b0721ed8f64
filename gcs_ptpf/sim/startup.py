"""What ``gcs-ptpf simulate`` prints about its own time: start-up, rate and outputs, apart.

A whole run is three costs of different kinds, and one ratio over their sum describes none of
them (docs/performance.md):

- **start-up**, paid once per process before the first tick: the interpreter and the imports
  (measured from the process's start, ``/proc/self/stat``), reading the mission, setting up
  the run's arrays, and the first call of the tick kernel on no ticks (numba loading the
  compiled kernels from its cache, or compiling them when the cache is cold);
- the **rate**: simulated seconds per wall second of the ticks alone ("x real time");
- the **outputs**: metrics, trajectories and figures (matplotlib: seconds), after the ticks.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any


def process_age() -> float | None:
    """Seconds since this process started (Linux ``/proc``); None where that is not known."""
    try:
        with open("/proc/self/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")  # field 22: start time after boot
        return time.clock_gettime(time.CLOCK_BOOTTIME) - started
    except (OSError, ValueError, IndexError, AttributeError):
        return None


@dataclass
class StartUp:
    """Where the time before the first simulated tick went, in seconds."""

    #: process start to the command's ``run``: Python, the imports, parsing the arguments
    #: (None: not measurable on this system)
    before_run_s: float | None
    mission_s: float  # reading and checking the mission file
    imports_late_s: float = 0.0  # the simulator's modules, imported when first used
    setup_s: float = 0.0  # the run's law, plant and accumulators
    first_call_s: float = 0.0  # the tick kernel's first call, on no ticks
    after_ticks_s: float = 0.0  # the metrics and the record, once the ticks are done
    ablation_s: float = 0.0  # the constant-envelope run of --ablation
    backend: str = ""

    def account(self, result: Any, elapsed_s: float) -> None:
        """Take the set-up and first call from a :class:`~gcs_ptpf.sim.simulator.SimulationResult`
        whose ``simulate`` call took ``elapsed_s``."""
        self.setup_s = result.setup_seconds
        self.first_call_s = result.first_call_seconds
        self.after_ticks_s = max(0.0, elapsed_s - result.setup_seconds - result.first_call_seconds
                                 - result.wall_seconds)
        self.backend = str(result.metrics.get("backend", ""))

    @property
    def total_s(self) -> float | None:
        """Process start to the first tick (None when the process start is not known)."""
        if self.before_run_s is None:
            return None
        return self.before_run_s + self.mission_s + self.imports_late_s + self.setup_s + self.first_call_s

    def line(self) -> str:
        """``start-up 0.31 s before the first tick (...)``: one line, its parts named."""
        first = "numba's compiled kernels loaded from its cache, or compiled if it was cold" \
            if self.backend.startswith("numba") else "numpy, nothing to load"
        parts = (f"Python + imports {_s(self.before_run_s + self.imports_late_s)}"
                 if self.before_run_s is not None else "Python + imports: not measurable here",
                 f"mission {_s(self.mission_s)}", f"set-up {_s(self.setup_s)}",
                 f"first call {_s(self.first_call_s)}: {first}")
        total = self.total_s
        head = f"start-up {_s(total)} before the first tick" if total is not None else \
            f"start-up after the imports {_s(self.mission_s + self.setup_s + self.first_call_s)}"
        return f"{head} ({', '.join(parts)})"


def rate_line(result: Any, what: str, control_rate: float) -> str:
    """``rate 770x real time: 40.0 s of paper_flight simulated in 0.052 s of ticks (...)``."""
    ticks = round(result.simulated_seconds * control_rate) + 1
    factor = result.realtime_factor
    shown = "-" if factor == float("inf") else f"{factor:.0f}" if factor >= 10 else f"{factor:.1f}"
    return (f"rate {shown}x real time: {result.simulated_seconds:.1f} s of {what} simulated in "
            f"{result.wall_seconds:.3f} s of ticks ({ticks} ticks at {control_rate:g} Hz; "
            "start-up and outputs excluded)")


def outputs_line(outputs_s: float, ablation_s: float, figures: bool) -> str:
    """How long the files (and figures) took: after the ticks, in neither line above."""
    what = "files and figures" if figures else "files (no figures)"
    extra = f"; the ablation run took {_s(ablation_s)}" if ablation_s > 0 else ""
    return f"outputs: {what} written in {_s(outputs_s)} (excluded from start-up and rate{extra})"


def _s(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds:.2f} s"
