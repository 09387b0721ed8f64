"""Benchmark of the control core and the simulator (issue 2). A script, not a test.

    .venv/bin/python benchmarks/bench_core.py            # numba (if installed) and numpy
    .venv/bin/python benchmarks/bench_core.py --quick    # fewer repetitions
    .venv/bin/python benchmarks/bench_core.py --steps --backends numba --sizes 1000,10000 \
        --compare-tree /path/to/old/checkout    # the law step only, this tree vs another, one run

Measures, in one run on this machine:
1. microseconds per control step of :meth:`FormationLaw.step` (filters + controller +
   avoidance + saturation, the call the live loop makes) for N = 6, 100, 1000, 10000 vehicles
   with 2 and 20 obstacles placed inside the formation (so the avoidance path is exercised);
2. simulated seconds per wall second of ``gcs-ptpf simulate`` for each mission;
3. the batched Monte Carlo: 1000 random starts of paper_flight.toml in one run.
Each backend (numba-compiled kernels, plain numpy) runs in its own subprocess
(``GCS_PTPF_JIT=0`` for numpy); compilation is excluded (a warm-up call first).

``--steps`` times the law step only (1.), plus, at N >= 1000, the plain scipy-sparse prototype
of the printed law (benchmarks/baseline_prototype.py) on the same placement in the same
process: the ratio is the figure to quote (issue 16). ``--compare-tree DIR`` also runs the
workers with ``PYTHONPATH=DIR`` (another checkout's source: the "before" of a change), one
after the other in this run, and prints the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from machine import machine  # benchmarks/machine.py (scripts run from this folder)

ROOT = Path(__file__).resolve().parents[1]


def worker(quick: bool, steps_only: bool = False, sizes: tuple[int, ...] = (6, 100, 1000, 10000)
           ) -> dict:
    import numpy as np

    import gcs_ptpf
    from gcs_ptpf.core.jit import backend
    from gcs_ptpf.core.law import FormationLaw, ObstacleField
    from gcs_ptpf.core.topology import Graph
    from gcs_ptpf.mission import load_mission
    from gcs_ptpf.sim.simulator import simulate, simulate_batch

    out: dict = {"backend": backend(), "step_us": {}, "missions": {},
                 "source": str(Path(gcs_ptpf.__file__).parents[1])}
    base = load_mission(ROOT / "mission_configs" / "paper_flight.toml")
    rng = np.random.default_rng(0)
    for n in sizes:
        from dataclasses import replace

        cfg = replace(base.law, graph=Graph.chain(n),
                      delta=np.arange(1, n + 1)[:, None] * np.array([4.0, 0, 0]),
                      gamma=np.tile([0.0, 1.0, 0.0], (n, 1)))
        for m, veh in ((2, True), (2, False), (20, True)):
            # vehicle-vehicle avoidance on (the default) and, for the same placement, off:
            # its cost, measured in the same run (docs/separation.md)
            law = FormationLaw(cfg if veh else replace(
                cfg, avoidance=replace(cfg.avoidance, vehicles=False)))
            rng = np.random.default_rng(n * 100 + m)  # the same placement with and without
            law.start(0.0)
            P = cfg.delta + rng.uniform(0, 5, (n, 3)) + np.array([0, 0, 3.0])
            Q = rng.normal(0, 1, (n, 3))
            idx = rng.integers(0, n, m)
            field = ObstacleField(P[idx] + rng.normal(0, 1.0, (m, 3)), rng.normal(0, 1, (m, 3)),
                                  np.full(m, 0.3))
            h = 0.02
            law.step(0.0, P, Q, field.at(0.0))  # warm-up (compilation)
            reps = max(20, int((2e5 if not quick else 5e4) / n))
            # Transient: the first ticks (filters' switching functions unsaturated, birds among
            # the vehicles); steady: after 20 s of ticks (the birds have flown on).
            t0 = time.perf_counter()
            for k in range(1, reps + 1):
                law.step(k * h, P, Q, field.at(k * h))
            first = (time.perf_counter() - t0) / reps * 1e6
            start = max(reps + 1, 1000)
            for k in range(reps + 1, start):
                law.step(k * h, P, Q, field.at(k * h))
            blocks = []  # the median of 5 blocks: one machine freeze (10-170 ms) spoils one
            for b in range(5):
                t0 = time.perf_counter()
                for k in range(start + b * reps, start + (b + 1) * reps):
                    law.step(k * h, P, Q, field.at(k * h))
                blocks.append((time.perf_counter() - t0) / reps * 1e6)
            steady = float(np.median(blocks))
            out["step_us"][f"N={n},M={m}" + ("" if veh else ", no vehicle avoidance")] = \
                f"{first:.0f} / {steady:.0f}"
    if steps_only:
        from baseline_prototype import time_prototype_step  # benchmarks/ (on sys.path)

        out["prototype_us"] = {f"N={n},M=2": round(time_prototype_step(n, 2, quick=quick), 1)
                               for n in sizes if n >= 1000}
        return out
    out["shaped_step_us"] = shaped_steps(base, quick)
    for name in ("paper", "paper_intent", "paper_flight", "field_lawnmower"):
        mission = load_mission(ROOT / "mission_configs" / f"{name}.toml")
        simulate(mission, duration=0.5, record=False)  # warm-up
        res = simulate(mission, record=False, duration=10.0 if quick else None)
        out["missions"][name] = {
            "rate": mission.control_rate, "realtime_factor": round(res.realtime_factor, 1),
            "simulated_s": res.simulated_seconds, "wall_s": round(res.wall_seconds, 3)}
    seeds = 100 if quick else 1000
    simulate_batch(base, 2, duration=0.5)  # warm-up
    t0 = time.perf_counter()
    mc = simulate_batch(base, seeds)
    out["montecarlo"] = {"seeds": seeds, "wall_s": round(time.perf_counter() - t0, 2),
                         "runs_with_violations": mc.metrics["runs_with_violations"],
                         "runs_not_settled": mc.metrics["runs_not_settled"],
                         "runs_with_collisions": mc.metrics["runs_with_collisions"],
                         "max_xi1_p99": round(mc.metrics["distribution"]["max_xi1"]["p99"], 3),
                         "max_xi2_p99": round(mc.metrics["distribution"]["max_xi2"]["p99"], 3),
                         "final_error_over_rho_inf_max": round(
                             mc.metrics["distribution"]["final_error_over_rho_inf"]["max"], 3)}
    return out


def _live_tick(k, law, sh, rows, P, Q, field, h) -> None:
    """One live-loop tick's core work: filters, then every vehicle's command (and its setpoint)."""
    t = k * h
    law.advance(t)
    if sh is None:
        law.command_rows(t, rows, P, Q, field.at(t))
        return
    PL, QL = sh.law_state(rows, P, Q)
    o = law.command_rows(t, rows, PL, QL, field.at(t))
    sh.commit(rows, o.u)


def shaped_steps(base, quick: bool) -> dict:
    """The live loop's step with and without the setpoint modes / prediction (issue 9): the
    law's step alone, then + :class:`SetpointShaper` (law_state + commit), same placement."""
    from dataclasses import replace

    import numpy as np

    from gcs_ptpf.core.law import FormationLaw, ObstacleField
    from gcs_ptpf.core.topology import Graph
    from gcs_ptpf.live.setpoint import SetpointShaper
    from gcs_ptpf.response import PROFILES

    res: dict = {}
    for n in (6, 1000):
        cfg = replace(base.law, graph=Graph.chain(n),
                      delta=np.arange(1, n + 1)[:, None] * np.array([4.0, 0, 0]),
                      gamma=np.tile([0.0, 1.0, 0.0], (n, 1)))
        rng = np.random.default_rng(n)
        P = cfg.delta + rng.uniform(0, 5, (n, 3)) + np.array([0, 0, 3.0])
        Q = rng.normal(0, 1, (n, 3))
        field = ObstacleField(P[:2] + 1.0, rng.normal(0, 1, (2, 3)), np.full(2, 0.3))
        rows = np.arange(n)
        h = 0.02
        reps = max(20, int((1e5 if not quick else 2e4) / n))
        for label, setpoint, predict in (("step only", None, False),
                                         ("+ position setpoints", "position+velocity+accel", False),
                                         ("+ prediction (accel)", "accel", True)):
            m = replace(base, law=cfg, flight=replace(base.flight, setpoint=setpoint or "accel",
                                                      predict=predict),
                        vehicles=replace(base.vehicles, response=(PROFILES["px4"],) * n))
            law = FormationLaw(cfg)
            law.start(0.0)
            sh = SetpointShaper(m, n, h) if setpoint else None

            args = (law, sh, rows, P, Q, field, h)
            for k in range(1, 50):  # warm-up (compilation)
                _live_tick(k, *args)
            blocks = []
            for b in range(5):
                t0 = time.perf_counter()
                for k in range(50 + b * reps, 50 + (b + 1) * reps):
                    _live_tick(k, *args)
                blocks.append((time.perf_counter() - t0) / reps * 1e6)
            res[f"N={n}, {label}"] = round(float(np.median(blocks)), 1)
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", type=Path, help="write the results here too")
    ap.add_argument("--backends", default="numba,numpy")
    ap.add_argument("--steps", action="store_true", help="the law step only (+ the prototype)")
    ap.add_argument("--sizes", default="6,100,1000,10000", help="N of the step table")
    ap.add_argument("--compare-tree", type=Path, help="also time this source tree (PYTHONPATH)")
    args = ap.parse_args()
    sizes = tuple(int(x) for x in args.sizes.split(","))
    if args.worker:
        print(json.dumps(worker(args.quick, args.steps, sizes)))
        return 0
    results = []
    trees = [None] + ([args.compare_tree.resolve()] if args.compare_tree else [])
    for b in args.backends.split(","):
        for tree in trees:
            env = dict(os.environ, GCS_PTPF_JIT="0" if b == "numpy" else "1")
            if tree is not None:
                env["PYTHONPATH"] = str(tree)
            cmd = [sys.executable, __file__, "--worker", "--sizes", args.sizes] + \
                (["--quick"] if args.quick else []) + (["--steps"] if args.steps else [])
            p = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
            r = json.loads(p.stdout.strip().splitlines()[-1])
            if tree is not None:
                r["backend"] += f" ({tree})"
            results.append(r)
    print(f"# core benchmark, {time.strftime('%Y-%m-%d')}, {machine()}\n")
    if args.steps:
        _print_steps(results)
        if args.json:
            args.json.write_text(json.dumps({"machine": machine(), "date": time.strftime("%Y-%m-%d"),
                                             "results": results}, indent=2))
        return 0
    print("| control step (us), transient / steady | " + " | ".join(r["backend"] for r in results) + " |")
    print("|---|" + "---:|" * len(results))
    for key in results[0]["step_us"]:
        print(f"| {key} | " + " | ".join(str(r["step_us"][key]) for r in results) + " |")
    print("\n| live step (us, median of 5 blocks), M = 2 | "
          + " | ".join(r["backend"] for r in results) + " |")
    print("|---|" + "---:|" * len(results))
    for key in results[0]["shaped_step_us"]:
        print(f"| {key} | " + " | ".join(str(r["shaped_step_us"][key]) for r in results) + " |")
    print("\n| mission (control rate) | " + " | ".join(f"{r['backend']} x real time" for r in results) + " |")
    print("|---|" + "---:|" * len(results))
    for key in results[0]["missions"]:
        rate = results[0]["missions"][key]["rate"]
        print(f"| {key} ({rate:g} Hz) | " + " | ".join(str(r["missions"][key]["realtime_factor"])
                                                    for r in results) + " |")
    print("\n| Monte Carlo, paper_flight | " + " | ".join(r["backend"] for r in results) + " |")
    print("|---|" + "---:|" * len(results))
    for key in results[0]["montecarlo"]:
        print(f"| {key} | " + " | ".join(str(r["montecarlo"][key]) for r in results) + " |")
    if args.json:
        args.json.write_text(json.dumps({"machine": machine(), "date": time.strftime("%Y-%m-%d"),
                                         "results": results}, indent=2))
    return 0


def _print_steps(results: list[dict]) -> None:
    """The step table (steady medians), the prototype's and the ratios, for ``--steps``."""
    print("| control step (us), transient / steady | " + " | ".join(r["backend"] for r in results) + " |")
    print("|---|" + "---:|" * len(results))
    for key in results[0]["step_us"]:
        print(f"| {key} | " + " | ".join(str(r["step_us"].get(key)) for r in results) + " |")
    for key in results[0].get("prototype_us", {}):
        print(f"| prototype (scipy sparse), {key} | "
              + " | ".join(str(r["prototype_us"].get(key)) for r in results) + " |")
        print(f"| prototype / law, {key} | " + " | ".join(
            f"{r['prototype_us'][key] / float(r['step_us'][key].split(' / ')[1]):.2f}"
            for r in results) + " |")
    if len(results) > 1:
        steady = [{k: float(v.split(" / ")[1]) for k, v in r["step_us"].items()} for r in results]
        print("\n| step time, this tree / other tree | ratio |\n|---|---:|")
        for key in steady[0]:
            if key in steady[1]:
                print(f"| {key} | {steady[0][key] / steady[1][key]:.2f} |")


if __name__ == "__main__":
    raise SystemExit(main())
