"""Replay determinism: a run against the mock records a two-way .tlog (+ its sidecar); replaying
the log through the law reproduces every setpoint that was sent, bit for bit in float32.

Also the CLI: ``gcs-ptpf replay LOG --mission M --out DIR`` (metrics.json, the deviation printed)
and ``gcs-ptpf replay REAL.tlog --out DIR`` without a mission (summary.json, tracks.png).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
from pymavlink import mavutil

from gcs_ptpf.live.demo import run_demo
from gcs_ptpf.live.runner import RunResult
from gcs_ptpf.mission import Mission, load_mission
from gcs_ptpf.replay import MARKER, replay
from gcs_ptpf.tlog.reader import read_tlog

ROOT = Path(__file__).resolve().parents[1]
PAPER_FLIGHT = ROOT / "mission_configs" / "paper_flight.toml"
REAL_LOG = ROOT / "tests" / "data" / "real_arducopter_flight.tlog"
GCS = 255


@dataclass
class Recorded:
    mission: Mission
    result: RunResult
    tlog: Path
    out: Path


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    """8 s of paper_flight's mission against mock PX4 vehicles in a child process, at 2x."""
    mission = replace(load_mission(PAPER_FLIGHT), duration=8.0)
    out = tmp_path_factory.mktemp("recorded")
    result = run_demo(mission, out, 2.0, figures=False, status="none")
    assert result.tlog_path == out / "run.tlog"
    return Recorded(mission, result, out / "run.tlog", out)


def _setpoints_sent(tlog: Path) -> int:
    """SET_POSITION_TARGET_LOCAL_NED packets the ground station sent after its mission start
    marker, counted independently of the replay (pymavlink over the raw log)."""
    log = mavutil.mavlink_connection(str(tlog))
    started, count = False, 0
    while (msg := log.recv_match(type=["STATUSTEXT", "SET_POSITION_TARGET_LOCAL_NED"])) is not None:
        if msg.get_srcSystem() != GCS:
            continue
        if msg.get_type() == "STATUSTEXT":
            started = started or msg.text.encode().startswith(MARKER)
        elif started:
            count += 1
    return count


@pytest.mark.network
@pytest.mark.slow
def test_replay_reproduces_every_recorded_setpoint(recorded: Recorded) -> None:
    side_path = Path(str(recorded.tlog) + ".json")
    assert side_path.exists()
    sidecar = json.loads(side_path.read_text(encoding="utf-8"))
    log = read_tlog(recorded.tlog, gcs_sysids=(GCS,))
    r = replay(log, recorded.mission, sidecar)
    c = r.comparison
    n = recorded.mission.vehicles.count
    sent = _setpoints_sent(recorded.tlog)
    assert sent == recorded.result.ticks * n  # no vehicle was lost: one setpoint per tick each
    assert c["compared"] == sent, (c["compared"], sent)
    assert c["max_deviation"] is not None and c["max_deviation"] <= 1e-9, c
    assert len(r.ticks) == recorded.result.ticks
    assert all(v["samples"] == recorded.result.ticks for v in c["vehicles"])
    # the replay judged the same flight (from the recorded telemetry) as the live loop did
    live = recorded.result.metrics
    assert r.metrics["samples"] == live["samples"]
    assert r.metrics["max_xi1"] == pytest.approx(live["max_xi1"], rel=1e-9)


@pytest.mark.network
@pytest.mark.slow
def test_replay_with_another_law_deviates(recorded: Recorded) -> None:
    """The comparison is not vacuous: a controller gain 10 % off shows in the setpoints."""
    m = recorded.mission
    ctl = replace(m.law.controller, K2=m.law.controller.K2 * 1.1)
    other = replace(m, law=replace(m.law, controller=ctl))
    sidecar = json.loads(Path(str(recorded.tlog) + ".json").read_text(encoding="utf-8"))
    r = replay(read_tlog(recorded.tlog, gcs_sysids=(GCS,)), other, sidecar)
    assert r.comparison["max_deviation"] > 1e-3


@pytest.mark.network
@pytest.mark.slow
def test_cli_replay_with_a_mission_writes_metrics_and_prints_the_deviation(
        recorded: Recorded, tmp_path: Path) -> None:
    out = tmp_path / "replay"
    p = subprocess.run([sys.executable, "-m", "gcs_ptpf.cli", "replay", str(recorded.tlog), "--mission",
                        str(PAPER_FLIGHT), "--out", str(out), "--no-figures"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    match = re.search(r"compared (\d+) setpoints: max deviation (\S+) m/s\^2", p.stdout)
    assert match, p.stdout
    assert int(match.group(1)) == recorded.result.ticks * recorded.mission.vehicles.count
    assert float(match.group(2)) <= 1e-9
    metrics = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["replay"]["max_deviation"] <= 1e-9
    assert metrics["judged_from"] == "recorded telemetry"


def test_cli_replay_of_a_real_log_without_a_mission_summarises_it(tmp_path: Path) -> None:
    out = tmp_path / "real"
    p = subprocess.run([sys.executable, "-m", "gcs_ptpf.cli", "replay", str(REAL_LOG), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary
    png = (out / "tracks.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 1000
    assert "summary.json" in p.stdout and "tracks.png" in p.stdout
