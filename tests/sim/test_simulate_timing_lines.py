"""``gcs-ptpf simulate`` prints its start-up apart from its rate, and its outputs apart from both
(issue 16, item 4). Parsed, never judged against a wall-clock limit."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from gcs_ptpf.cli import main
from gcs_ptpf.sim.startup import StartUp, process_age

ROOT = Path(__file__).resolve().parents[2]
FLIGHT = ROOT / "mission_configs" / "paper_flight.toml"
NUM = r"(\d+\.\d+)"
STARTUP = re.compile(rf"^start-up {NUM} s before the first tick \(Python \+ imports {NUM} s, "
                     rf"mission {NUM} s, set-up {NUM} s, first call {NUM} s: (.+)\)$", re.M)
RATE = re.compile(rf"^rate (\d+(?:\.\d+)?)x real time: {NUM} s of (.+) simulated in {NUM} s of "
                  r"ticks \((\d+) ticks at (\d+) Hz; start-up and outputs excluded\)$", re.M)
OUTPUTS = re.compile(rf"^outputs: files \(no figures\) written in {NUM} s \(excluded from "
                     r"start-up and rate\)$", re.M)


def test_simulate_prints_startup_rate_and_outputs_apart(tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    if process_age() is None:
        pytest.skip("no /proc/self/stat here: the start-up line has no process start")
    out = tmp_path / "run"
    assert main(["simulate", str(FLIGHT), "--out", str(out), "--duration", "0.5", "--no-figures"]) == 0
    stdout = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    s = STARTUP.search(stdout)
    assert s, stdout
    total, imports, mission, setup, first = (float(x) for x in s.groups()[:5])
    assert total == pytest.approx(imports + mission + setup + first, abs=0.021)  # rounding of 4 parts
    assert first == pytest.approx(metrics["first_call_seconds"], abs=0.006)
    assert ("numba" in s.group(6)) == metrics["backend"].startswith("numba")
    r = RATE.search(stdout)
    assert r, stdout
    factor, simulated, what, ticks_s, ticks, hz = r.groups()
    assert (float(simulated), what, int(ticks), int(hz)) == (0.5, "paper_flight", 26, 50)
    # the rate is over the ticks alone: the first call (the cache load) is not in it
    assert float(ticks_s) == pytest.approx(metrics["wall_seconds"], abs=0.0006)
    assert metrics["realtime_factor"] == pytest.approx(0.5 / metrics["wall_seconds"])
    assert float(factor) == pytest.approx(metrics["realtime_factor"], rel=0.05, abs=0.51)
    assert OUTPUTS.search(stdout), stdout
    # one of each, in that order, before the table
    assert stdout.index("start-up") < stdout.index("rate ") < stdout.index("per vehicle")


def test_startup_total_needs_the_process_start() -> None:
    age = process_age()
    assert age is None or age > 0
    known = StartUp(0.2, 0.01, 0.05, 0.01, 0.03)
    assert known.total_s == pytest.approx(0.3)
    assert known.line().startswith("start-up 0.30 s before the first tick (Python + imports 0.25 s")
    unknown = StartUp(None, 0.01, 0.05, 0.01, 0.03)
    assert unknown.total_s is None
    assert unknown.line().startswith("start-up after the imports 0.05 s")
