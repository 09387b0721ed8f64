"""Every benchmark the README quotes, run 3 times: its tables with min / median / max per figure.

    .venv/bin/python benchmarks/run_all.py                    # all, 3 runs each (`make bench`)
    .venv/bin/python benchmarks/run_all.py --only simulate,prototype --runs 3
    .venv/bin/python benchmarks/run_all.py --list             # the benchmarks and their commands
    .venv/bin/python benchmarks/run_all.py --out out/bench.md # the report also in a file

numba's cache is compiled first (``python -m gcs_ptpf.core.warmup``, untimed; ``--no-warmup``
skips it). The benchmarks run one after another, round-robin (run 1 of each, then run 2 of
each, ...), so a change in the machine's load spreads over all of them instead of spoiling one. Each script
prints markdown tables; the report prints each table once with every number replaced by
``median (min-max)`` over the runs (the value alone when all runs agree), under the exact
command that printed it, the date, the machine and the load average (1 min) seen before and
after each run. The README's benchmark tables are copied from this report, so every figure
there is one this command prints.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from machine import machine  # benchmarks/machine.py (scripts run from this folder)

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PY = sys.executable


@dataclass(frozen=True)
class Bench:
    name: str
    argv: tuple[str, ...]  # after the interpreter
    what: str
    quick: tuple[str, ...] = ()  # added by --quick: a check that the tooling works, not figures


BENCHES = (
    Bench("simulate", ("benchmarks/bench_simulate.py",),
          "`gcs-ptpf simulate` as a user runs it: whole process, start-up, rate, outputs",
          ("--missions", "paper_flight")),
    Bench("prototype", ("benchmarks/baseline_prototype.py",),
          "the law's step against a plain numpy/scipy prototype of the printed law, same run",
          ("--quick", "--n", "1000")),
    Bench("core", ("benchmarks/bench_core.py",),
          "control step, live step, in-process mission rates, Monte Carlo (numba and numpy)",
          ("--quick",)),
    Bench("tlog", ("benchmarks/bench_tlog.py",), "reading .tlog files against pymavlink",
          ("--duration", "300", "--pymavlink-messages", "50000")),
    Bench("link", ("benchmarks/bench_link.py",), "one tick's MAVLink work per vehicle",
          ("--ticks", "100")),
    Bench("mock", ("benchmarks/bench_mock.py", "--quick"), "vehicles one mock process serves"),
    Bench("live", ("benchmarks/bench_live.py",), "the live loop against mock vehicles",
          ("--counts", "6,50", "--duration", "6")),
)

#: a number as the scripts print it (thousands separators, decimals, exponent); dates and times
#: of day are text, not figures
NUMBER = re.compile(r"(?<![\w.])-?(?:\d{1,3}(?:,\d{3})+|\d+)(?:\.\d+)?(?:e-?\d+)?(?![.,]?\d)")
NOT_FIGURES = re.compile(r"\d{4}-\d\d-\d\d(?: \d\d:\d\d(?::\d\d)?)?|\d\d:\d\d(?::\d\d)?|"
                         r"Python \d+\.\d+\.\d+|\w+ \d+\.\d+\.\d+")


@dataclass
class Run:
    stdout: str
    seconds: float
    load_before: float
    load_after: float
    returncode: int
    stderr: str = ""


@dataclass
class Result:
    bench: Bench
    runs: list[Run] = field(default_factory=list)


def template(line: str) -> tuple[str, list[str]]:
    """The line with its figures replaced by ``{}``, and the figures as printed."""
    keep: list[tuple[int, int]] = [m.span() for m in NOT_FIGURES.finditer(line)]

    def protected(pos: int) -> bool:
        return any(a <= pos < b for a, b in keep)

    out, nums, last = [], [], 0
    for m in NUMBER.finditer(line):
        if protected(m.start()):
            continue
        out.append(line[last:m.start()].replace("{", "{{").replace("}", "}}"))
        out.append("{}")
        nums.append(m.group())
        last = m.end()
    out.append(line[last:].replace("{", "{{").replace("}", "}}"))
    return "".join(out), nums


def _value(text: str) -> float:
    return float(text.replace(",", ""))


def _fmt(x: float, like: str) -> str:
    """``x`` printed as ``like`` was (decimals, thousands separators)."""
    if "e" in like:
        return f"{x:.3g}"
    decimals = len(like.split(".")[1]) if "." in like else 0
    s = f"{x:,.{decimals}f}" if "," in like else f"{x:.{decimals}f}"
    return s


def aggregate(outputs: list[str]) -> list[str]:
    """The lines of the first output with each figure as ``median (min-max)`` over all outputs.

    Lines are matched by their template (text without figures) and order of occurrence; a line
    that is not in every run is kept as printed, marked ``(run 1 only)``."""
    parsed = [[template(line) for line in out.splitlines()] for out in outputs]
    seen: dict[str, int] = {}
    lines = []
    for tpl, nums in parsed[0]:
        k = seen.get(tpl, 0)
        seen[tpl] = k + 1
        others = []
        for run in parsed[1:]:
            same = [n for t, n in run if t == tpl]
            if len(same) > k:
                others.append(same[k])
        if not nums:
            lines.append(tpl.format())
            continue
        if len(others) != len(parsed) - 1 or any(len(o) != len(nums) for o in others):
            lines.append(tpl.format(*nums) + "  (run 1 only)")
            continue
        cells = []
        for j, first in enumerate(nums):
            vals = [_value(first)] + [_value(o[j]) for o in others]
            med = statistics.median(vals)
            lo, hi = min(vals), max(vals)
            if _fmt(lo, first) == _fmt(hi, first):
                cells.append(_fmt(med, first))
            else:
                cells.append(f"{_fmt(med, first)} ({_fmt(lo, first)}-{_fmt(hi, first)})")
        lines.append(tpl.format(*cells))
    return lines


def run_once(b: Bench, quick: bool) -> Run:
    before = os.getloadavg()[0]
    t0 = time.perf_counter()
    argv = [PY, *b.argv, *(b.quick if quick else ())]
    p = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, check=False)
    return Run(p.stdout, time.perf_counter() - t0, before, os.getloadavg()[0], p.returncode,
               p.stderr[-3000:])


def versions() -> str:
    out = []
    for mod in ("numpy", "numba", "scipy", "pymavlink"):
        try:
            out.append(f"{mod} {__import__(mod).__version__}")
        except ImportError:
            out.append(f"{mod} not installed")
    return ", ".join(out)


def report(results: list[Result], started: str, runs: int, quick: bool = False) -> str:
    loads = [x for r in results for run in r.runs for x in (run.load_before, run.load_after)]
    head = [f"# Benchmarks, {started} UTC",
            "",
            f"Machine: {machine()}; {versions()}. {runs} runs of each benchmark, round-robin; "
            "each figure is median (min-max) over the runs, the value alone when all agree. "
            f"Load average (1 min) seen before/after the runs: {min(loads):.1f}-{max(loads):.1f}"
            + (" (a loaded machine: these figures are not quiet ones)." if max(loads) > 1.5 else "."),
            f"Command: `{' '.join(['.venv/bin/python', 'benchmarks/run_all.py', *sys.argv[1:]])}`"
            + (" (--quick: short settings, a check of the tooling, not figures to quote)"
               if quick else "")
            + "".join(f"; {k}={os.environ[k]}" for k in ("GCS_PTPF_JIT", "GCS_PTPF_JIT_MAX_N",
                                                          "NUMBA_OPT") if k in os.environ),
            ""]
    body = []
    for r in results:
        b = r.bench
        ok = [run for run in r.runs if run.returncode == 0]
        load = ", ".join(f"{run.load_before:.1f}-{run.load_after:.1f}" for run in r.runs)
        argv = " ".join([*b.argv, *(b.quick if quick else ())])
        body.append(f"## {b.name}: `.venv/bin/python {argv}`")
        body.append("")
        body.append(f"{b.what}. Runs: {len(ok)} of {len(r.runs)} succeeded, "
                    f"{statistics.median([run.seconds for run in r.runs]):.0f} s each (median); "
                    f"load average per run (before-after): {load}.")
        body.append("")
        for run in r.runs:
            if run.returncode != 0:
                body.append(f"A run failed (exit {run.returncode}): "
                            + " | ".join(run.stderr.strip().splitlines()[-3:]))
        if ok:
            body.extend(aggregate([run.stdout for run in ok]))
        body.append("")
    return "\n".join(head + body)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--only", help="comma-separated benchmark names (default: all)")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and exit")
    ap.add_argument("--no-warmup", action="store_true",
                    help="do not compile numba's cache first (a cold cache then times compilation)")
    ap.add_argument("--quick", action="store_true",
                    help="short settings: checks the tooling, its figures are not the README's")
    ap.add_argument("--out", type=Path, help="also write the report here")
    args = ap.parse_args()
    if args.list:
        for b in BENCHES:
            print(f"{b.name:10s} .venv/bin/python {' '.join(b.argv):40s} {b.what}")
        return 0
    names = [b.name for b in BENCHES]
    chosen = names if not args.only else [n.strip() for n in args.only.split(",")]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        print(f"run_all.py: error: --only: unknown benchmark(s) {', '.join(unknown)}; "
              f"choose from {', '.join(names)}", file=sys.stderr)
        return 2
    if args.runs < 1:
        print("run_all.py: error: --runs must be >= 1", file=sys.stderr)
        return 2
    started = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    if not args.no_warmup:
        # numba's cache is keyed on the kernels' source: compile once here, untimed, so that no
        # run's first call is a compilation (a cold cache costs minutes)
        print("warming up numba's cache (python -m gcs_ptpf.core.warmup) ...", file=sys.stderr,
              flush=True)
        subprocess.run([PY, "-m", "gcs_ptpf.core.warmup"], cwd=ROOT, check=False)
    results = [Result(b) for b in BENCHES if b.name in chosen]
    for k in range(args.runs):
        for r in results:
            print(f"[run {k + 1}/{args.runs}] {r.bench.name} ...", file=sys.stderr, flush=True)
            r.runs.append(run_once(r.bench, args.quick))
    text = report(results, started, args.runs, args.quick)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    return 0 if all(run.returncode == 0 for r in results for run in r.runs) else 1


if __name__ == "__main__":
    raise SystemExit(main())
