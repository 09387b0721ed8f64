"""Acceptance: 6 ``gcs-ptpf agent`` processes fly 6 mock vehicles (px4 response profile) over
zenoh on 127.0.0.1, judged from the mock's ground truth (issue 12, item 5).

Shortened paper_flight (DURATION mission s, real time); the kill comes
proportionally earlier than the issue's t = 15 s of a 40 s mission.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("zenoh")

from gcs_ptpf.agent.record import read_record
from gcs_ptpf.agent.swarm import run_swarm
from gcs_ptpf.core.law import FormationLaw
from gcs_ptpf.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "mission_configs" / "paper_flight.toml"
DURATION = 10.0
KILL_AT = 5.0
#: real time: seven processes share two cores here, and at 2x a 0.25 s freeze of one of them
#: is a lost vehicle (telemetry_timeout 0.5 mission s)
SPEEDUP = 1.0
pytestmark = [pytest.mark.network, pytest.mark.solo]


def central_filters(ticks: int) -> np.ndarray:
    """The central law's filter states (ticks, 4, N, 3), advanced tick by tick offline."""
    law = FormationLaw(load_mission(PAPER).law)
    law.start(0.0)
    h = 1.0 / 50.0
    out = np.zeros((ticks, *law.state.data.shape))
    for k in range(ticks):
        law.advance(k * h)
        out[k] = law.state.data
    return out


def assert_clean(metrics: dict, numbers: list[int]) -> None:
    for v in metrics["vehicles"]:
        if v["vehicle"] in numbers:
            assert v["violations"] == 0, v
            for o in v["obstacles"]:
                assert o["collision_samples"] == 0, (v["vehicle"], o)


def test_six_agents_fly_as_the_central_law(tmp_path: Path) -> None:
    # --wait 2: a tick waits up to 2 mission s for a neighbour's message (a loaded machine
    # deschedules a process for 100s of ms): "no message lost" then means none used late
    res = run_swarm(PAPER, tmp_path, duration=DURATION, speedup=SPEEDUP, figures=False,
                    agent_args=["--wait", "2.0"])
    assert res.exit_codes == dict.fromkeys(range(1, 7), 0), res.exit_codes
    m = res.metrics_truth
    assert m is not None and m["judged_from"] == "ground truth"
    assert_clean(m, list(range(1, 7)))
    assert m["violations"] == 0 and m["collisions"] == 0
    assert m["separation_violations"] == 0 and m["vehicle_collisions"] == 0, m["min_separation"]
    assert m["vehicles_completed"] == 6
    links = [ln for a in m["distributed"]["agents"] for ln in a["links"]]
    assert links and sum(ln["lost"] for ln in links if ln["kind"] == "filter") == 0
    # the filter outputs are the central law's over the whole mission
    want = central_filters(round(DURATION * 50) + 2)
    worst = 0.0
    for i in range(6):
        rec = read_record(res.folders[i + 1] / "record.bin")
        assert rec["exact"].all()
        worst = max(worst, float(np.abs(rec["F"] - want[rec["tick"], :, i]).max()))
        # the whole mission (a loop behind at the end skips its last ticks: within 0.5 s); seven
        # processes on two cores skip ticks (up to ~40 % measured in the full suite): every tick
        # recorded is exact, and at least half of them are recorded
        assert rec["tick"][-1] >= DURATION * 50 - 25 and rec["tick"].size >= 0.5 * DURATION * 50
    assert worst <= 1e-9, worst


def test_lossy_links_and_a_killed_agent(tmp_path: Path) -> None:
    # 20 % of every agent's outgoing messages dropped, the rest 50 ms late (our transport), and
    # the agent of vehicle 3 (the middle of the chain) killed outright at KILL_AT
    # a loss is declared after 1.5 s of silence here (the mission's default is 0.5 s): on two
    # cores shared by seven real-time processes one of them is descheduled for ~0.5 s at times
    # (measured on a fresh CI clone: a false loss at 2.1 s), which is the machine, not the law
    mission = tmp_path / "paper_flight.toml"
    mission.write_text(PAPER.read_text() + "\n[distributed]\nloss_timeout = 1.5\n")
    res = run_swarm(mission, tmp_path, duration=DURATION, speedup=SPEEDUP, kill={3: KILL_AT}, figures=False,
                    agent_args=["--drop", "0.2", "--latency", "0.05"])
    m = res.metrics_truth
    assert m is not None
    survivors = [1, 2, 4, 5, 6]
    assert_clean(m, survivors)
    assert m["vehicles_completed"] == 5
    assert all(res.exit_codes[v] == 0 for v in survivors), res.exit_codes
    agents = {a["vehicle"]: a for a in m["distributed"]["agents"]}
    # the loss was measured: ~20 % of the filter messages never arrived
    links = [ln for v in survivors for ln in agents[v]["links"] if ln["kind"] == "filter"]
    lost = sum(ln["lost"] for ln in links)
    total = lost + sum(ln["received"] for ln in links)
    assert 0.1 < lost / total < 0.3, (lost, total)
    for v in survivors:
        a = agents[v]
        assert a["lost"] == [3], (v, a["lost"])
        ev = a["events"]
        lost_ev = next(e for e in ev if e["kind"] == "neighbour_lost" and e.get("neighbour") == 3)
        rep = next(e for e in ev if e["kind"] == "graph_repair" and 3 in e["lost"])
        assert rep["tick"] == round(lost_ev["t"] * 50), (v, lost_ev, rep)  # within one tick
        assert lost_ev["t"] > KILL_AT
    assert agents[4]["in_neighbours"] == [2]  # vehicle 4 now hears 3's in-neighbour
    assert agents[5]["in_neighbours"] == [4]
