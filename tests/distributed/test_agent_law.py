"""The distributed law stepper, in one process over an in-memory bus (no network, no vehicles):
the filters equal the central law's, withheld messages break that (negative control), a lost
agent is repaired around in the tick it is declared lost and rejoins; the wire and the loss
injection."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.agent.peers import LinkStats
from gcs_ptpf.agent.stepper import DistributedLaw, Keys
from gcs_ptpf.agent.transport import LocalBus, LossyBus
from gcs_ptpf.agent.wire import FILTER, STATE, decode, decode_clock, encode_clock, encode_filter, encode_state
from gcs_ptpf.core.law import FormationLaw
from gcs_ptpf.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION = load_mission(ROOT / "mission_configs" / "paper_flight.toml")
H = 1.0 / MISSION.flight.rate


class GatedBus(LocalBus):
    """Drops the messages of the agents in ``muted`` (by 1-based number in the key) and, with
    ``filters=False``, every filter message."""

    def __init__(self) -> None:
        super().__init__()
        self.muted: set[int] = set()
        self.filters = True

    def put(self, key: str, payload: bytes) -> None:
        number = int(key.split("/")[2])
        if number in self.muted or (not self.filters and key.endswith("/filter")):
            return
        super().put(key, payload)


def swarm(bus: LocalBus, **spec: float) -> list[DistributedLaw]:
    from dataclasses import replace

    d = replace(MISSION.distributed, wait=0.0, **spec)
    keys = Keys(d.prefix, "unit")
    return [DistributedLaw(MISSION.law, i, bus, keys, d, H, 1.0) for i in range(MISSION.law.count)]


def fly_filters(agents: list[DistributedLaw], ticks: int, bus: GatedBus | None = None,
                mute_at: tuple[int, int] | None = None, heartbeat: bool = True
                ) -> tuple[np.ndarray, np.ndarray]:
    """(agents' F, central F) per tick (ticks, 4, N, 3); every agent also publishes its state
    (the heartbeat the loss detection listens to)."""
    central = FormationLaw(MISSION.law)
    central.start(0.0)
    n = len(agents)
    got = np.zeros((ticks, 4, n, 3))
    want = np.zeros((ticks, 4, n, 3))
    for a in agents:
        a.prime()
    for k in range(ticks):
        if bus is not None and mute_at is not None and k == mute_at[0]:
            bus.muted.add(mute_at[1])
        t = k * H
        for i, a in enumerate(agents):
            if bus is not None and i + 1 in bus.muted:
                continue
            a.advance(t)
            if heartbeat:
                a.command_rows(t, np.arange(1), MISSION.vehicles.spawn[i : i + 1], np.zeros((1, 3)))
            got[k, :, i] = a.agent.message.data
        central.advance(t)
        want[k] = central.state.data
    return got, want


def test_filters_equal_the_central_law_and_withheld_messages_do_not() -> None:
    agents = swarm(LocalBus(), loss_timeout=1e6)  # no loss declared: the graph stays
    got, want = fly_filters(agents, 100, heartbeat=False)
    assert np.abs(got - want).max() <= 1e-12
    assert all(a.counters.exact_ticks == a.counters.ticks == 99 for a in agents)
    # negative control: the same agents with the filter messages withheld
    bus = GatedBus()
    bus.filters = False
    agents = swarm(bus, loss_timeout=1e6)
    got, want = fly_filters(agents, 100, heartbeat=False)
    assert np.abs(got - want).max() > 1e-3
    assert sum(a.counters.missing for a in agents) == 5 * 99  # every follower, every tick


def test_lost_agent_is_repaired_around_in_the_same_tick_and_rejoins() -> None:
    bus = GatedBus()
    agents = swarm(bus, loss_timeout=0.2)
    events: list[tuple[int, str, dict]] = []
    for i, a in enumerate(agents):
        a.event = lambda kind, nb=None, i=i, **info: events.append((i + 1, kind, {"nb": nb, **info}))
    got, _want = fly_filters(agents, 60, bus, mute_at=(20, 3))  # vehicle 3 silent from tick 20
    four = [(k, e) for v, k, e in events if v == 4]
    lost = next(e for k, e in four if k == "neighbour_lost")
    rep = next(e for k, e in four if k == "graph_repair")
    assert lost["nb"] == 3 and rep["t"] == lost["t"]  # re-connected in the tick it was declared lost
    assert [(e["from"], e["to"]) for e in rep["edges_added"]] == [(2, 4)]
    assert rep["in_neighbours"] == [2]
    # declared lost once its silence exceeds loss_timeout: last heard at tick 19
    assert lost["t"] == pytest.approx(19 * H + 0.2 + H, abs=H + 1e-9)
    assert agents[3].agent.in_neighbours == [1]
    # every survivor computed the same repair (the graph depends on the lost set only)
    graphs = {str(a.agent.config.graph.senders.tolist()) for i, a in enumerate(agents) if i != 2}
    assert len(graphs) == 1
    # vehicle 4 goes on from its own state: no jump at the repair (smooth filter)
    k = round(lost["t"] / H)
    step = np.abs(np.diff(got[k - 3 : k + 3, 0, 3], axis=0)).max()
    assert step < 0.1
    # vehicle 3 back: rejoins and the graph is the mission's again
    bus.muted.clear()
    for k2 in range(60, 70):
        for i, a in enumerate(agents):
            a.advance(k2 * H)
            a.command_rows(k2 * H, np.arange(1), MISSION.vehicles.spawn[i : i + 1], np.zeros((1, 3)))
    assert any(v == 4 and k == "neighbour_rejoined" for v, k, _e in events)
    assert agents[3].agent.in_neighbours == [2] and not agents[3].lost


def test_wire_refuses_malformed_and_keeps_mission_time() -> None:
    data = np.arange(12.0).reshape(4, 3)
    p = decode(encode_filter(7, 2, 0.14, 123.5, data))
    assert (p.kind, p.tick, p.agent, p.t_mission, p.t_sent) == ("filter", 7, 2, 0.14, 123.5)
    np.testing.assert_array_equal(p.data, data)
    s = decode(encode_state(3, 1, 0.06, 1.0, np.ones(3), -np.ones(3)))
    assert s.kind == "state" and FILTER.size == 128 and STATE.size == 80
    with pytest.raises(ValueError, match="bytes"):
        decode(b"\0" * 11)
    with pytest.raises(ValueError, match="non-finite"):
        decode(encode_filter(1, 0, 0.0, 0.0, np.full((4, 3), np.nan)))
    bad = bytearray(encode_filter(1, 0, 0.0, 0.0, data))
    bad[:4] = b"XXXX"
    with pytest.raises(ValueError, match="magic"):
        decode(bytes(bad))
    assert decode_clock(encode_clock("go", 4, 12.5, 0.0))[:3] == ("go", 4, 12.5)


def test_link_stats_count_lost_reordered_late() -> None:
    st = LinkStats()
    for tick in (0, 1, 2, 5, 3, 6, 6):  # 3, 4 missing; 3 arrives late; 6 twice
        st.arrived(tick, 0.001)
    assert (st.received, st.lost, st.reordered, st.duplicates) == (7, 1, 1, 1)


def test_lossy_bus_drops_the_fraction_and_delays() -> None:
    inner = LocalBus()
    got: list[float] = []
    inner.subscribe("k", lambda _k, p: got.append(time.monotonic()))
    bus = LossyBus(inner, drop=0.2, seed=1)
    for _ in range(5000):
        bus.put("k", b"x")
    assert bus.dropped == 5000 - len(got)
    assert 0.18 < bus.dropped / 5000 < 0.22
    again = LossyBus(LocalBus(), drop=0.2, seed=1)
    for _ in range(5000):
        again.put("k", b"x")
    assert again.dropped == bus.dropped  # seeded: repeatable
    got.clear()
    slow = LossyBus(inner, latency=0.05)
    t0 = time.monotonic()
    slow.put("k", b"x")
    deadline = t0 + 5.0
    while not got and time.monotonic() < deadline:
        time.sleep(0.005)
    slow.close()
    assert got and got[0] - t0 >= 0.05


def test_bad_input_is_one_line_naming_the_flag_or_field(capsys: pytest.CaptureFixture[str]) -> None:
    import tomllib

    from gcs_ptpf.cli import main
    from gcs_ptpf.errors import MissionError
    from gcs_ptpf.mission import parse_mission

    paper = str(ROOT / "mission_configs" / "paper_flight.toml")
    assert main(["agent", paper, "--vehicle", "9"]) == 2
    assert "--vehicle 9" in capsys.readouterr().err
    assert main(["agent", paper, "--vehicle", "1", "--drop", "2"]) == 2
    assert "--drop" in capsys.readouterr().err
    data = tomllib.loads(Path(paper).read_text(encoding="utf-8"))
    data["distributed"] = {"max_age": -1.0}
    with pytest.raises(MissionError, match=r"distributed\.max_age"):
        parse_mission(data)
    data["distributed"] = {"prefix": "a/*"}
    with pytest.raises(MissionError, match=r"distributed\.prefix"):
        parse_mission(data)
