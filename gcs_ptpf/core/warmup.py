"""Compile (and cache on disk) the kernels the simulator, the live loop and the mock use.

``python -m gcs_ptpf.core.warmup`` runs a few ticks of every path once, so that the first
mission, test or demo does not pay numba's one-time compilation (tens of seconds). Without
numba it returns at once.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from gcs_ptpf.core.jit import ENABLED

#: the kernel groups warm_up compiles, in order (what `python -m gcs_ptpf.core.warmup` prints)
GROUPS = (
    "simulator (filters, controller, avoidance, plant), with and without avoidance",
    "formation law step and the per-agent law",
    "metrics accumulator",
    "double-integrator plant (on the ground and airborne)",
    "response plant and the live loop's setpoint shaper",
)


def warm_up(progress: Callable[[int, str], None] | None = None) -> float:
    """Run every compiled path once; returns the seconds it took. ``progress(k, group)`` is
    called before group ``k`` (0-based, of :data:`GROUPS`) starts compiling."""
    if not ENABLED:
        return 0.0

    def group(k: int) -> None:
        if progress is not None:
            progress(k, GROUPS[k])

    from gcs_ptpf.core.law import AgentLaw, FormationLaw, ObstacleField
    from gcs_ptpf.core.reference import LineReference
    from gcs_ptpf.disturbance import PaperDisturbance
    from gcs_ptpf.metrics import MetricsAccumulator
    from gcs_ptpf.mission import DEFAULT_ORIGIN
    from gcs_ptpf.plant import Plant, PlantParams
    from gcs_ptpf.sim.simulator import law_config_for, simulate
    from gcs_ptpf.warmup_mission import small_mission

    t0 = time.perf_counter()
    mission = small_mission()
    group(0)
    for avoidance in (True, False):
        simulate(mission, duration=0.1, record=True, avoidance=avoidance)
    group(1)
    cfg = law_config_for(mission)
    n = cfg.count
    law = FormationLaw(cfg)
    law.start(0.0)
    P = mission.vehicles.spawn + np.array([0.0, 0.0, 1.0])
    Q = np.zeros((n, 3))
    obs = ObstacleField(P[:1] + 0.5, np.ones((1, 3)), np.array([0.3]))
    for t in (0.0, 0.02):
        out = law.step(t, P, Q, obs.at(t))
    agent = AgentLaw(cfg, 0)
    agent.start(0.0)
    agent.step(0.02, P[0], Q[0], {}, obs.at(0.02))
    group(2)
    acc = MetricsAccumulator(cfg.delta, cfg.gamma, np.ones(3), np.ones(3), np.array([0.3]))
    acc.update(0.0, P, Q, out.q1, out.terms.v, out.rho1, out.rho2, np.zeros(3), out.u,
               obs.at(0.0).position, out.avoid_active, out.saturated, out.nonfinite, out.raw_norm)
    group(3)
    for ground in (True, False):
        plant = Plant(P, None, PlantParams(a_max=10.0, lag=0.05, ground=ground), PaperDisturbance(n))
        plant.step(np.zeros((n, 3)), 0.0, 0.001)
        plant.hold(np.zeros((n, 3)), 0.0, 0.001, 20)
    # the response plant and the setpoint modes (live loop's shaper), each compiled path once
    group(4)
    from dataclasses import replace as _replace

    from gcs_ptpf.live.setpoint import SetpointShaper
    from gcs_ptpf.plant import ResponsePlant
    from gcs_ptpf.response import PROFILES

    rp = ResponsePlant(P, [PROFILES["px4"]] * n, 0.001, 10.0, ground=True)
    rp.step(np.zeros((3, n, 3)), 2, 0.0)
    for setpoint, predict in (("position+velocity+accel", False), ("accel", True)):
        m = _replace(mission, flight=_replace(mission.flight, setpoint=setpoint, predict=predict),
                     vehicles=_replace(mission.vehicles, response=(PROFILES["px4"],) * n))
        sh = SetpointShaper(m, n, 0.02)
        rows = np.arange(n)
        sh.law_state(rows, P, Q)
        sh.commit(rows, np.zeros((n, 3)))
    _ = (LineReference, DEFAULT_ORIGIN)
    return time.perf_counter() - t0


#: seconds between "still compiling" lines
HEARTBEAT_S = 20.0


def _main() -> None:
    if not ENABLED:
        print("numba is not installed or GCS_PTPF_JIT=0: nothing to compile (numpy kernels)")
        return
    print("compiling the numba kernels once (cached on disk; the first time takes 1-3 minutes, "
          "later runs load them in seconds) ...", flush=True)
    t0 = time.perf_counter()
    last = [t0]

    def progress(k: int, name: str) -> None:
        now = time.perf_counter()
        done = f" (previous group {now - last[0]:.0f} s)" if k else ""
        last[0] = now
        print(f"  [{k + 1}/{len(GROUPS)}] {name}{done}", flush=True)

    stop = threading.Event()

    def heartbeat() -> None:  # a long group (the simulator's, ~1-4 min) is never silent
        while not stop.wait(HEARTBEAT_S):
            print(f"      ... still compiling, {time.perf_counter() - t0:.0f} s so far", flush=True)

    beat = threading.Thread(target=heartbeat, name="warmup-heartbeat", daemon=True)
    beat.start()
    try:
        total = warm_up(progress)
    finally:
        stop.set()
        beat.join()
    print(f"  done: compiled the kernels in {total:.1f} s (last group "
          f"{time.perf_counter() - last[0]:.0f} s)", flush=True)


if __name__ == "__main__":
    _main()
