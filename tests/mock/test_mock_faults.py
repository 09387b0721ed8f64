"""Faults on demand: loss and latency measurably drop and delay packets; silence and kill."""

from __future__ import annotations

import pytest
from mock_gcs import PX4_HOLD, Gcs, offboard_airborne

pytestmark = pytest.mark.network


def test_loss_drops_that_fraction_each_way(make_swarm) -> None:
    p = 0.3
    s = make_swarm(2, loss=[p, 0.0], seed=11)
    lossy, clean = Gcs(s, 0), Gcs(s, 1)
    lossy.connect()
    clean.connect()
    n_req = 2000
    for k in range(n_req):
        lossy.conn.mav.timesync_send(0, k + 1)
        if k % 50 == 49:
            lossy.pump(0.02)
            clean.drain()
    lossy.pump(0.5)
    clean.drain()
    link = s.vehicle(0).link
    # incoming: the mock dropped ~p of the requests
    assert link["rx_dropped_loss"] / n_req == pytest.approx(p, abs=0.04)
    # outgoing: telemetry and replies dropped with the same probability
    sent = link["tx_messages"] + link["tx_dropped_loss"]
    assert link["tx_dropped_loss"] / sent == pytest.approx(p, abs=0.03)
    # what the client saw: replies to ~(1-p)^2 of its requests
    replies = {m.ts1 for m in lossy.received("TIMESYNC")}
    assert len(replies) / n_req == pytest.approx((1 - p) ** 2, abs=0.04)
    # the clean vehicle lost nothing
    assert s.vehicle(1).link["tx_dropped_loss"] == 0
    n_lpn = len(clean.received("LOCAL_POSITION_NED"))
    t = s.sim_time
    assert n_lpn == pytest.approx(50 * t, rel=0.05)
    assert len(lossy.received("LOCAL_POSITION_NED")) == pytest.approx(50 * t * (1 - p), rel=0.1)


def test_latency_and_jitter_delay_packets_in_simulated_time(make_swarm) -> None:
    s = make_swarm(1, latency_ms=100.0, jitter_ms=20.0, seed=3)
    g = Gcs(s, 0)
    g.connect()
    delays_in, rtts = [], []
    for k in range(40):
        t_send = s.sim_time
        g.conn.mav.timesync_send(0, k + 1)
        reply = g.wait("TIMESYNC", lambda m, k=k: m.ts1 == k + 1, timeout=1.0)
        delays_in.append(reply.tc1 * 1e-9 - t_send)  # request handled after the uplink delay
        rtts.append(reply.sim_t - t_send)
    assert all(0.08 - 1e-3 <= d <= 0.12 + 1e-3 for d in delays_in)
    assert sum(delays_in) / len(delays_in) == pytest.approx(0.1, abs=0.01)
    assert min(rtts) >= 0.16 - 1e-3 and max(rtts) <= 0.25 + 0.011
    assert sum(rtts) / len(rtts) == pytest.approx(0.2, abs=0.02)
    # telemetry is late by the latency too: time_boot_ms lags the receipt time
    ages = [t - m.time_boot_ms / 1000.0 for t, m in g.log if m.get_type() == "LOCAL_POSITION_NED"]
    assert sum(ages) / len(ages) == pytest.approx(0.1, abs=0.015)


def test_silence_triggers_the_failsafe_and_resume_restores_the_link(make_swarm) -> None:
    s = make_swarm(2)
    g, other = Gcs(s, 0), Gcs(s, 1)
    other.connect()
    offboard_airborne(g)
    s.silence(0)
    n = len(g.log)
    g.stream(2.0, acc=(0, 0, 0))  # the GCS keeps streaming, but nothing gets through
    other.drain()
    assert len(g.log) == n  # not one packet from the silenced vehicle
    v = s.vehicle(0)
    assert v.silenced and v.mode == "HOLD" and v.failsafes == 1  # offboard loss in the air
    assert v.link["rx_dropped_silenced"] >= 90 and v.link["tx_dropped_silenced"] > 50
    assert len(other.received("HEARTBEAT")) >= 2  # the other vehicle was not affected
    s.resume(0)
    hb = g.wait("HEARTBEAT", timeout=1.5)
    assert hb.custom_mode == PX4_HOLD and hb.base_mode & 128  # still flying, in Hold


def test_kill_drops_the_vehicle_and_resume_reboots_it(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    offboard_airborne(g, climb=3.0)
    t_before = g.received("LOCAL_POSITION_NED")[-1].time_boot_ms
    s.kill(0)
    n = len(g.log)
    g.stream(1.5, acc=(0, 0, 0))
    assert len(g.log) == n
    assert s.vehicle(0).killed
    assert s.truth().positions[0, 2] == 0.0  # motors stopped: it fell (0.78 s from 3 m)
    s.resume(0)
    hb = g.wait("HEARTBEAT", timeout=1.5)
    assert not hb.base_mode & 128  # rebooted disarmed
    lpn = g.wait("LOCAL_POSITION_NED", timeout=0.5)
    assert lpn.time_boot_ms < t_before  # time_boot_ms restarted
    assert g.arm().result == 0  # and it works again
