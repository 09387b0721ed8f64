"""Graph repair in the central live loop, against mock PX4 vehicles, judged from the mock's truth.

paper_flight (chain 1 <- P_d, 2 <- 1, ..., 6 <- 5) with vehicle 3 silenced at t = 15 s: it is
declared lost after telemetry_timeout; in that same tick the graph is repaired (4 hears 2, the
edges 2 -> 3 and 3 -> 4 dropped), the event and the graph history say so, the filters carry on
without a jump, and the remaining five keep their envelopes (docs/graph-repair.md).

No negative control here: in the central loop the lost vehicle's filter is the ground station's
own computation and would run on unrepaired; the repair is what keeps the central loop equal to
the distributed agents, whose followers *are* orphaned (tests/sim/test_simulate_lost.py has the
control: the same loss with the repair off fails).
"""

from __future__ import annotations

import numpy as np
import pytest
from live_harness import ProbeRunner, assert_guarantees, fly, paper

pytestmark = pytest.mark.network

SILENCED = 2  # 0-based; vehicle 3, in the middle of the chain
AT = 15.0  # mission s


@pytest.mark.slow
def test_vehicle_lost_mid_chain_is_repaired_in_the_same_tick_and_the_others_hold() -> None:
    mission = paper(duration=AT + 2.0)  # lost ~0.5 s after the silence; 1.5 s flown after
    h = 1.0 / mission.flight.rate
    f = fly(mission, hooks=[(AT, lambda r: r.mock.silence(SILENCED))])  # type: ignore[attr-defined]
    m = f.truth
    runner: ProbeRunner = f.runner
    assert m["stop_reason"] == "mission complete", m["vehicles_out"]
    out = m["vehicles_out"]
    assert [o["vehicle"] for o in out] == [SILENCED + 1], out
    lost_at = out[0]["t"]
    assert AT < lost_at < AT + 1.0
    # the repair: one event, in the tick the vehicle was declared lost
    repairs = [e for e in runner.events if e["kind"] == "graph_repair"]
    assert len(repairs) == 1, repairs
    rep = repairs[0]
    assert abs(rep["t"] - lost_at) <= h + 1e-9
    assert rep["lost"] == [3] and rep["orphaned"] == [4, 5, 6]
    assert rep["edges_added"] == [{"from": 2, "to": 4, "weight": 1.0}]
    assert rep["edges_removed"] == [{"from": 2, "to": 3}, {"from": 3, "to": 4}]
    assert rep["pinned"] == []
    # the law flies the repaired graph from the next tick on
    g = runner.law.config.graph  # type: ignore[union-attr]
    assert g.lost == (SILENCED,) and g.in_weights(3) == {1: 1.0}
    # metrics.json knows the graph in force at each time
    hist = m["graph"]
    assert [e["t"] for e in hist] == [0.0, rep["t"]]
    assert hist[0]["edges"] == [[i, i - 1, 1.0] for i in range(2, 7)] and hist[0]["pinned"] == [1]
    assert hist[1]["edges"] == [[2, 1, 1.0], [4, 2, 1.0], [5, 4, 1.0], [6, 5, 1.0]]
    assert hist[1]["lost"] == [3] and hist[1]["pinned"] == [1]
    # no jump in the followers' filter outputs across the switch: at most a tick of motion
    traj = f.result.trajectory  # type: ignore[union-attr]
    k = int(np.searchsorted(traj.t, rep["t"]))
    step = np.abs(np.diff(traj.q1[k - 3 : k + 4, 3:], axis=0)).max()
    assert step < 1.5 * h * 1.0 + 1e-3, step  # P_d moves 1 m/s: |dq1| ~ h per tick
    # the remaining five keep every guarantee, judged from the mock's truth
    others = [n for n in range(1, 7) if n != SILENCED + 1]
    assert_guarantees(m, numbers=others, settled=False)
    assert m["violations"] == 0 and m["verdict"]["envelopes_held"], m["verdict"]
    assert m["vehicles_completed"] == 5
    # and the followers were flown after the repair (judged to the end)
    assert f.vehicle_metrics(4)["samples"] == f.vehicle_metrics(1)["samples"]
