"""The distributed mode over eclipse-zenoh reproduces the vectorised law (loopback only)."""

from __future__ import annotations

import socket

import numpy as np
import pytest

zenoh = pytest.importorskip("zenoh")

from pathlib import Path  # noqa: E402

from gcs_ptpf.core.filters import FilterMessage  # noqa: E402
from gcs_ptpf.core.law import AgentLaw, FormationLaw, StateMessage  # noqa: E402
from gcs_ptpf.distributed import (  # noqa: E402
    STATE_WIRE,
    WIRE,
    ZenohAgent,
    decode,
    decode_state,
    encode,
    encode_state,
    loopback_config,
)
from gcs_ptpf.mission import load_mission  # noqa: E402
from gcs_ptpf.plant import Plant  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_wire_round_trip_and_refusals() -> None:
    msg = FilterMessage(np.arange(12.0).reshape(4, 3) / 7)
    tick, agent, back = decode(encode(42, 3, msg))
    assert (tick, agent) == (42, 3)
    np.testing.assert_array_equal(back.data, msg.data)
    assert len(encode(-1, 0, msg)) == WIRE.size == 108
    with pytest.raises(ValueError, match="108 bytes"):
        decode(b"\0" * 10)
    bad = FilterMessage(np.full((4, 3), np.nan))
    with pytest.raises(ValueError, match="non-finite"):
        decode(encode(1, 0, bad))
    st = StateMessage(np.array([1.0, 2, 3]), np.array([-1.0, 0.5, 0]))
    tick, agent, back_st = decode_state(encode_state(7, 2, st))
    assert (tick, agent) == (7, 2) and len(encode_state(7, 2, st)) == STATE_WIRE.size == 60
    np.testing.assert_array_equal(back_st.position, st.position)
    np.testing.assert_array_equal(back_st.velocity, st.velocity)
    with pytest.raises(ValueError, match="60 bytes"):
        decode_state(b"\0" * 10)


@pytest.mark.network
def test_agents_on_two_zenoh_sessions_match_the_vectorised_law() -> None:
    # paper_flight's 6-agent chain, split over two peer sessions linked by TCP on 127.0.0.1:
    # agents 1-3 on A, 4-6 on B, so the 3 -> 4 hop crosses the network.
    mission = load_mission(ROOT / "mission_configs" / "paper_flight.toml")
    cfg = mission.law
    port = free_tcp_port()
    a = zenoh.open(loopback_config(listen_port=port))
    b = zenoh.open(loopback_config(connect_ports=(port,)))
    prefix = f"ptpf-test-{port}"
    agents = [ZenohAgent(AgentLaw(cfg, i), a if i < 3 else b, prefix=prefix, timeout=5.0)
              for i in range(cfg.count)]
    try:
        ref = FormationLaw(cfg)
        ref.start(0.0)
        plant = Plant(mission.vehicles.spawn, None, mission.vehicles.plant, mission.make_disturbance())
        import time

        time.sleep(0.5)  # let the sessions connect and the subscriptions propagate
        for ag in agents:
            ag.start(0.0)
        h = 1.0 / mission.control_rate
        worst = 0.0
        lags = []
        for k in range(150):
            t = k * h
            obs = mission.obstacles.at(t)
            want = ref.step(t, plant.P, plant.Q, obs)
            got = np.zeros((cfg.count, 3))
            for i, ag in enumerate(agents):  # each publishes its state as its sample comes in
                ag.publish_state(k, plant.P[i], plant.Q[i])
            for i, ag in enumerate(agents):
                out, lag = ag.step(k, t, plant.P[i], plant.Q[i], obs)
                got[i] = out.u[0]
                lags.append(lag)
            worst = max(worst, float(np.abs(got - want.u).max()))
            plant.hold(want.u, t, 1.0 / mission.physics_rate, mission.control_substeps)
        assert max(lags) == 0, "every tick used the neighbours' previous-tick messages"
        assert worst <= 1e-12, worst
        assert all(ag.dropped == 0 for ag in agents)
    finally:
        for ag in agents:
            ag.close()
        b.close()
        a.close()
