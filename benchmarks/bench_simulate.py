"""What `gcs-ptpf simulate` costs as a user runs it: whole process, start-up, rate, outputs.

    .venv/bin/python benchmarks/bench_simulate.py            # the shipped missions, one run each
    .venv/bin/python benchmarks/bench_simulate.py --missions paper_flight

Each mission is run as a fresh process (``gcs-ptpf simulate MISSION --no-figures``, and
paper_flight once more with its figures); the table shows the whole process's wall time (from
before the process is spawned to its exit) next to what the command printed: its start-up
(process start to the first tick: Python + imports, mission, set-up, the first call of the tick
kernel), its rate over the ticks alone ("x real time") and its outputs. The second table is
``python -X importtime`` of the modules ``simulate`` imports: which packages the start-up pays
for. benchmarks/run_all.py runs this 3 times for the README (min/median/max).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the console script a user runs (python -m gcs_ptpf.cli where it is not installed)
_SCRIPT = Path(sys.executable).with_name("gcs-ptpf")
CLI = [str(_SCRIPT)] if _SCRIPT.exists() else [sys.executable, "-m", "gcs_ptpf.cli"]
NUM = r"(\d+\.\d+)"
STARTUP = re.compile(rf"^start-up {NUM} s before the first tick \(Python \+ imports {NUM} s, "
                     rf"mission {NUM} s, set-up {NUM} s, first call {NUM} s", re.M)
RATE = re.compile(r"^rate (\d+(?:\.\d+)?)x real time: .* in (\d+\.\d+) s of ticks", re.M)
OUTPUTS = re.compile(rf"^outputs: .* written in {NUM} s", re.M)
#: packages whose import time the second table shows (absent: not imported by simulate)
PACKAGES = ("numpy", "numba", "scipy", "rich", "tomllib", "matplotlib", "shapely",
            "pymavlink", "zenoh", "gcs_ptpf.mission", "gcs_ptpf.metrics", "gcs_ptpf.sim.simulator")
#: what `simulate` imports before its first tick
SIMULATE_MODULES = "gcs_ptpf.cli, gcs_ptpf.sim.command, gcs_ptpf.sim.simulator"


def run_simulate(mission: str, figures: bool, out: Path) -> dict[str, float]:
    """One fresh ``gcs-ptpf simulate`` process: its whole wall time and its printed figures."""
    argv = [*CLI, "simulate", str(ROOT / "mission_configs" / f"{mission}.toml"), "--out", str(out)]
    if not figures:
        argv.append("--no-figures")
    t0 = time.perf_counter()
    p = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, check=False)
    whole = time.perf_counter() - t0
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    s, r, o = STARTUP.search(p.stdout), RATE.search(p.stdout), OUTPUTS.search(p.stdout)
    if not (s and r and o):
        raise SystemExit(f"{' '.join(argv)}: no start-up / rate / outputs line in:\n{p.stdout[:3000]}")
    total, imports, mis, setup, first = (float(x) for x in s.groups())
    return {"whole": whole, "startup": total, "imports": imports, "mission": mis, "setup": setup,
            "first": first, "rate": r.group(1), "ticks": float(r.group(2)),
            "outputs": float(o.group(1))}


def import_times() -> tuple[float, dict[str, float | None]]:
    """``python -X importtime``: the total of the simulate modules and each package's (ms)."""
    p = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {SIMULATE_MODULES}"],
                       capture_output=True, text=True, cwd=ROOT, check=True,
                       env=dict(os.environ, PYTHONDONTWRITEBYTECODE="1"))
    cum: dict[str, float] = {}
    for line in p.stderr.splitlines():
        parts = line.split("|")
        if len(parts) != 3 or not parts[1].strip().isdigit():
            continue
        name = parts[2].strip()
        cum.setdefault(name, int(parts[1]) / 1000.0)  # the first line of a module is its import
    total = sum(cum.get(m.strip(), 0.0) for m in SIMULATE_MODULES.split(","))
    return total, {k: cum.get(k) for k in PACKAGES}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--missions", nargs="+",
                    default=["paper", "paper_intent", "paper_flight", "field_lawnmower"])
    args = ap.parse_args()
    from machine import machine

    print(f"# simulate as a user runs it, {time.strftime('%Y-%m-%d')}, {machine()}\n")
    print("| `gcs-ptpf simulate` | whole process (s) | start-up (s) | Python + imports (s) "
          "| first call (s) | rate (x real time) | outputs (s) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        runs = [(m, False) for m in args.missions]
        if "paper_flight" in args.missions:
            runs.append(("paper_flight", True))
        for mission, figures in runs:
            r = run_simulate(mission, figures, Path(tmp) / mission)
            label = f"{mission}.toml" + ("" if figures else " --no-figures")
            print(f"| {label} | {r['whole']:.2f} | {r['startup']:.2f} | {r['imports']:.2f} | "
                  f"{r['first']:.2f} | {r['rate']} | {r['outputs']:.2f} |", flush=True)
    total, packages = import_times()
    print(f"\n| `python -X importtime -c 'import {SIMULATE_MODULES}'` | ms (cumulative) |")
    print("|---|---:|")
    print(f"| all of simulate's modules | {total:.0f} |")
    later = {"numba": "not imported here: with the first compiled twin (in the first call)",
             "rich": "not imported here: when the command runs (before the ticks)"}
    for name, ms in packages.items():
        print(f"| {name} | {later.get(name, 'not imported') if ms is None else f'{ms:.0f}'} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
