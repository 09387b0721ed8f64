"""A vehicle lost in an offline run (``simulate --lose``), the graph repaired: gcs_ptpf/sim/losses.py.

paper_flight (chain 1 <- P_d, 2 <- 1, ..., 6 <- 5, PX4 response, reference setpoint mode) with
vehicle 3 lost at t = 15 s: the remaining five keep their envelopes and separation on the
repaired graph (4 hears 2); with the repair off (3's edges dropped, 4, 5, 6 orphaned) the same
run fails: the orphans' filters have no path to P_d (D = 0: NaN) and their envelopes break.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.cli import main
from gcs_ptpf.mission import load_mission
from gcs_ptpf.sim.losses import VehicleLoss, parse_loss
from gcs_ptpf.sim.simulator import simulate

ROOT = Path(__file__).resolve().parents[2]
FLIGHT = ROOT / "mission_configs" / "paper_flight.toml"
LOST, AT, END = 2, 15.0, 19.0  # vehicle 3 (0-based 2) at 15 s; judged 4 s after


def test_the_five_left_hold_their_envelopes_on_the_repaired_graph_and_fail_without() -> None:
    mission = load_mission(FLIGHT)
    res = simulate(mission, lose=[VehicleLoss(LOST, AT)], duration=END, record=True)
    m = res.metrics
    others = [v for v in m["vehicles"] if v["vehicle"] != LOST + 1]
    assert len(others) == 5
    for v in others:
        assert v["violations"] == 0, v
        assert max(v["max_xi1"].values()) < 1.0 and max(v["max_xi2"].values()) < 1.0, v
        assert v["samples"] == round(END * mission.control_rate) + 1
    assert m["violations"] == 0 and m["vehicle_collisions"] == 0 and m["separation_violations"] == 0
    assert m["verdict"]["envelopes_held"] and m["verdict"]["all_finite"]
    # the lost one is judged up to its loss only
    lost = next(v for v in m["vehicles"] if v["vehicle"] == LOST + 1)
    assert lost["samples"] == round(AT * mission.control_rate)
    # what happened, and the graph in force at each time
    assert m["vehicles_out"] == [{"vehicle": 3, "reason": "lost (simulated)", "t": AT}]
    rep = next(e for e in m["events"] if e["kind"] == "graph_repair")
    assert rep["t"] == AT and rep["edges_added"] == [{"from": 2, "to": 4, "weight": 1.0}]
    assert [g["t"] for g in m["graph"]] == [0.0, AT]
    assert [4, 2, 1.0] in m["graph"][1]["edges"] and m["graph"][1]["lost"] == [3]
    # the lost vehicle is commanded nothing and holds (its reference stops where it is)
    tr = res.trajectory
    assert tr is not None
    k = int(np.searchsorted(tr.t, AT))
    assert np.all(tr.u[k + 1 :, LOST] == 0.0)
    assert np.linalg.norm(tr.P[-1, LOST] - tr.P[k, LOST]) < 1.0  # the others flew on 4 m
    assert tr.P[-1, 0, 1] - tr.P[k, 0, 1] > 3.0
    # the followers' filter outputs do not jump at the switch: one tick of P_d's motion (1 m/s)
    step = np.abs(np.diff(tr.q1[k - 3 : k + 4, 3:], axis=0)).max()
    assert step <= 1.0 / mission.control_rate + 1e-6, step

    # negative control: the same loss, the graph not repaired
    with np.errstate(invalid="ignore", divide="ignore"):
        bad = simulate(mission, lose=[VehicleLoss(LOST, AT)], duration=END, record=False,
                       repair=False).metrics
    orphans = [v for v in bad["vehicles"] if v["vehicle"] in (4, 5, 6)]
    assert all(v["violations"] > 0 for v in orphans), [v["violations"] for v in orphans]
    assert not bad["verdict"]["envelopes_held"] and not bad["verdict"]["all_finite"]
    assert bad["graph_repair"].startswith("off")
    # ... while those still connected to the leader are unaffected
    assert all(v["violations"] == 0 for v in bad["vehicles"] if v["vehicle"] in (1, 2))


def test_lose_flag_writes_the_graph_history(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    main(["simulate", str(FLIGHT), "--out", str(out), "--duration", "2", "--lose", "1@1",
          "--no-figures"])
    assert "t = 1.00 s: lost 1; graph repaired: 2 pinned" in capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())
    rep = next(e for e in m["events"] if e["kind"] == "graph_repair")
    # the pinned vehicle lost: its follower takes the leader's pin
    assert rep["pinned"] == [{"vehicle": 2, "gain": 1.0}] and rep["edges_added"] == []
    assert m["graph"][1] == {"t": 1.0, "edges": [[3, 2, 1.0], [4, 3, 1.0], [5, 4, 1.0], [6, 5, 1.0]],
                             "pinned": [2], "lost": [1]}


@pytest.mark.parametrize(("text", "match"), [
    ("3", "expected VEHICLE@T"), ("x@1", "VEHICLE must be a whole number"),
    ("7@1", "vehicle 7 is not a vehicle number in 1..6"), ("2@-1", "T must be a time >= 0"),
])
def test_lose_flag_errors_name_the_flag(text: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_loss(text, 6)
    assert parse_loss("3@15", 6) == VehicleLoss(2, 15.0)


def test_losing_every_vehicle_commands_none_and_judges_none_after() -> None:
    mission = load_mission(FLIGHT)
    res = simulate(mission, lose=[VehicleLoss(i, 1.0) for i in range(6)], duration=2.0)
    tr = res.trajectory
    assert tr is not None
    k = int(np.searchsorted(tr.t, 1.0))
    assert np.all(tr.u[k + 1 :] == 0.0) and np.abs(tr.u[: k - 1]).max() > 0.1
    m = res.metrics
    assert [v["samples"] for v in m["vehicles"]] == [50] * 6
    assert not any(e["kind"] == "graph_repair" for e in m["events"])  # nothing left to repair
    assert [o["vehicle"] for o in m["vehicles_out"]] == [1, 2, 3, 4, 5, 6]
