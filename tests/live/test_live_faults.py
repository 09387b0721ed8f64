"""Faults in the live loop, against mock PX4 vehicles in a child process, judged from the mock.

- a vehicle silenced mid-run is reported lost within telemetry_timeout (+ one tick) of mission
  time; the others keep their guarantees (truth, per vehicle); the run ends normally;
- a stop (stop_event, a real SIGTERM in-process, a real SIGINT to a ``gcs-ptpf run`` subprocess
  flying a ``sitl-mock`` subprocess) leaves every vehicle in Hold (AUTO.LOITER, 0x03040000);
- a vehicle with no heartbeat: a start-up error naming it (API and CLI);
- packets of a foreign system id change nothing;
- |e(0)| >= rho0 refuses to start naming vehicle and axis; ``widen_rho0`` starts and flies.

The mock runs with ``COM_OBL_RC_ACT = 4, COM_FAIL_ACT_T = 0`` where a stop is checked: a
vehicle that lost its offboard stream without being told to hold would land, so "in Hold" means
the ground station put it there.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from live_harness import (
    FAILSAFE_LANDS,
    PAPER_FLIGHT,
    PX4_HOLD,
    PX4_OFFBOARD,
    ROOT,
    ProbeRunner,
    assert_guarantees,
    fly,
    loss_window,
    paper,
    position_gap,
)
from pymavlink import mavutil

from gcs_ptpf.errors import StartupError
from gcs_ptpf.live.runner import LiveRunner
from gcs_ptpf.mission import load_mission
from sitl_mock.links import free_port_base

pytestmark = pytest.mark.network

SILENCED = 2  # 0-based index in the mock; vehicle 3


# --- telemetry loss --------------------------------------------------------------------------


@pytest.mark.slow
def test_silenced_vehicle_is_lost_in_time_and_the_others_keep_their_guarantees() -> None:
    mission = paper(duration=10.0)
    timeout = mission.flight.telemetry_timeout
    h = 1.0 / mission.flight.rate

    def silence(runner: ProbeRunner) -> tuple[float, float]:
        before = runner.mock.truth().t  # type: ignore[attr-defined]
        runner.mock.silence(SILENCED)  # type: ignore[attr-defined]
        after = runner.mock.truth().t  # type: ignore[attr-defined]
        return runner.mission_time(before), runner.mission_time(after)

    f = fly(mission, hooks=[(4.0, silence)])
    m = f.truth
    before, after = f.runner.hook_results[0]
    assert m["stop_reason"] == "mission complete"
    out = m["vehicles_out"]
    assert [o["vehicle"] for o in out] == [SILENCED + 1], out
    assert "telemetry lost" in out[0]["reason"]
    lost_at = out[0]["t"]
    # reported within telemetry_timeout + one tick of the silence (mission time), and not
    # before the telemetry really was that old
    earliest, latest = loss_window((before, after), timeout, h)
    assert earliest <= lost_at <= latest, (lost_at, before, after)
    # the others keep every guarantee, judged from the truth, vehicle by vehicle
    others = [n for n in range(1, mission.vehicles.count + 1) if n != SILENCED + 1]
    assert_guarantees(m, numbers=others, settled=False)
    # ... and the lost one is judged only while it flew (before: its frozen state, scored
    # against a formation flying on, gave max xi1 >> 1): the whole run's verdict stays clean
    lost = f.vehicle_metrics(SILENCED + 1)
    assert lost["violations"] == 0 and max(lost["max_xi1"].values()) < 1.0, lost
    assert m["violations"] == 0 and m["verdict"]["envelopes_held"], m["verdict"]
    assert m["verdict"]["vehicles_completed"] == f"5 of {mission.vehicles.count} vehicles completed"
    assert m["exit_code"] == 3 and m["vehicles_completed"] == 5
    assert out[0]["position"] is not None and len(out[0]["position"]) == 3
    assert out[0]["last_sample_t"] <= lost_at - 0.9 * timeout
    assert 0 < lost["samples"] < f.vehicle_metrics(1)["samples"]
    # the run went on to the end, the lost vehicle's commands stopped, the others' did not
    expected = round(mission.duration * mission.flight.rate) + 1
    assert m["ticks"] + m["missed_ticks"] == pytest.approx(expected, abs=2)
    # the mock's side: the silenced vehicle fell into its own failsafe (Hold), the others were
    # commanded to Hold at the end and never failsafed
    assert f.status[SILENCED]["failsafes"] == 1
    assert f.status[SILENCED]["custom_mode"] == PX4_HOLD
    for i, s in enumerate(f.status):
        if i != SILENCED:
            assert s["custom_mode"] == PX4_HOLD and s["failsafes"] == 0, (i, s["mode"])
    stop = {e["vehicle"]: e["kind"] for e in f.runner.events if e["kind"] in ("stopped", "stop_failed")}
    assert stop.pop(SILENCED + 1) == "stop_failed"  # no ACK can come back from a silent vehicle
    assert set(stop.values()) == {"stopped"}


def test_a_dead_px4_is_judged_only_while_it_flew() -> None:
    """Three sprayers, vehicle 2's autopilot dies at 3 s (it falls): the verdict of the flight
    is the other two's, clean (this once read "max xi1 12.7, envelopes_held false", the dead
    vehicle's fall scored against a formation flying on); the dead one is reported apart."""
    mission = replace(load_mission(ROOT / "mission_configs" / "field_lawnmower.toml"), duration=8.0)
    f = fly(mission, hooks=[(3.0, lambda r: r.mock.kill(1))])  # type: ignore[attr-defined]
    m = f.truth
    assert m["stop_reason"] == "mission complete" and m["exit_code"] == 3
    assert m["verdict"]["vehicles_completed"] == "2 of 3 vehicles completed"
    assert m["verdict"]["envelopes_held"] and m["violations"] == 0, m["verdict"]
    assert m["max_xi1"] < 1.0 and m["max_xi2"] < 1.0, (m["max_xi1"], m["max_xi2"])
    out = m["vehicles_out"]
    assert [o["vehicle"] for o in out] == [2] and "telemetry lost" in out[0]["reason"]
    assert 3.0 <= out[0]["t"] <= 3.0 + 0.6 and len(out[0]["position"]) == 3
    assert out[0]["last_sample_t"] < out[0]["t"]


def test_all_vehicles_out_ends_the_flight_at_once() -> None:
    """Every vehicle silenced at 2 s of a 20 s mission: the flight ends when the last is
    reported lost (not 18 s of "mission" on stale states later), "all vehicles out", exit 4."""
    mission = paper(duration=20.0)
    timeout = mission.flight.telemetry_timeout
    h = 1.0 / mission.flight.rate
    n = mission.vehicles.count

    def silence_all(runner: ProbeRunner) -> tuple[float, float]:
        before = runner.mock.truth().t  # type: ignore[attr-defined]
        runner.mock.silence(None)  # type: ignore[attr-defined]
        after = runner.mock.truth().t  # type: ignore[attr-defined]
        return runner.mission_time(before), runner.mission_time(after)

    f = fly(mission, hooks=[(2.0, silence_all)])
    m = f.truth
    before, after = f.runner.hook_results[0]
    _earliest, latest = loss_window((before, after), timeout, h)
    assert m["stop_reason"] == "all vehicles out"
    assert m["exit_code"] == 4 and m["vehicles_completed"] == 0
    assert m["verdict"]["vehicles_completed"] == f"0 of {n} vehicles completed"
    assert not m["verdict"]["all_vehicles_completed"]
    assert m["t_end"] <= latest + h, (m["t_end"], latest)  # ended with the last loss
    assert m["ticks"] + m["missed_ticks"] <= round(latest / h) + 3
    out = m["vehicles_out"]
    assert sorted(o["vehicle"] for o in out) == list(range(1, n + 1))
    for o in out:
        assert "telemetry lost" in o["reason"] and o["t"] <= latest and len(o["position"]) == 3
    # judged while they flew: up to the silence (not on 18 s of frozen states after it)
    assert all(v["samples"] <= round(latest / h) + 3 for v in m["vehicles"]), m["vehicles"]
    assert m["max_xi1"] < 1.0, [v["max_xi1"] for v in m["vehicles"]]
    assert not m["verdict"]["settled_within_rho_inf"]  # nobody flew to the settling time


# --- stopping: stop_event, SIGTERM, SIGINT ---------------------------------------------------


def _modes(runner: ProbeRunner) -> list[int]:
    return [runner.mock.vehicle_status(i)["custom_mode"]  # type: ignore[attr-defined]
            for i in range(runner.mission.vehicles.count)]


@pytest.mark.parametrize("how", ["stop_event", "sigterm"])
def test_stop_mid_flight_leaves_every_vehicle_in_hold(how: str) -> None:
    mission = paper(duration=30.0)
    stop = threading.Event()

    def do_stop(runner: ProbeRunner) -> None:
        if how == "stop_event":
            stop.set()
        else:  # a real SIGTERM to this process: the runner's handler (main thread) catches it
            os.kill(os.getpid(), signal.SIGTERM)

    options = {"stop_event": stop} if how == "stop_event" else {"install_signal_handlers": True}
    f = fly(mission, mock={"params": FAILSAFE_LANDS}, options=options,
            hooks=[(2.0, _modes), (3.0, do_stop)], linger=2.0)
    assert f.runner.hook_results[0] == [PX4_OFFBOARD] * mission.vehicles.count  # flying offboard
    m = f.truth
    assert m["t_end"] < 4.0, "the stop did not end the mission"
    assert m["stop_reason"] == ("signal SIGTERM" if how == "sigterm" else "stop requested")
    assert_guarantees(m, settled=False)
    for i, s in enumerate(f.status):  # 2 simulated seconds after the stop: still in Hold
        assert s["custom_mode"] == PX4_HOLD, (i, s["mode"])
        assert s["armed"] and s["failsafes"] == 0, (i, s)
    kinds = [e["kind"] for e in f.runner.events if e["kind"] in ("stopped", "stop_failed")]
    assert kinds == ["stopped"] * mission.vehicles.count


def _control(sock: socket.socket, port: int, line: str) -> str:
    sock.sendto(line.encode(), ("127.0.0.1", port))
    data, _ = sock.recvfrom(65536)
    return data.decode()


def _mock_status(sock: socket.socket, port: int) -> tuple[float, list[str]]:
    lines = _control(sock, port, "status").splitlines()
    t_sim = float(lines[0].split()[1].rstrip("s"))
    return t_sim, lines[1:]


@pytest.mark.slow
def test_sigint_to_gcs_ptpf_run_leaves_every_vehicle_in_hold(tmp_path: Path) -> None:
    n = 6
    send = free_port_base(n)
    listen = free_port_base(n, avoid=set(range(send, send + n)))
    ctl = free_port_base(1, avoid=set(range(send, send + n)) | set(range(listen, listen + n)))
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    mock_cmd = [sys.executable, "-m", "sitl_mock", "--mission", str(PAPER_FLIGHT), "--speedup", "2",
                "--base-listen-port", str(listen), "--base-send-port", str(send),
                "--control-port", str(ctl), "--param", "COM_OBL_RC_ACT=4", "--param", "COM_FAIL_ACT_T=0"]
    gcs_cmd = [sys.executable, "-m", "gcs_ptpf.cli", "run", str(PAPER_FLIGHT), "--speedup", "2",
               "--clock", "vehicle", "--duration", "30", "--out", str(out), "--status", "line",
               "--no-figures"]
    gcs_cmd += [f"--endpoint={i + 1}=udpin:127.0.0.1:{send + i}" for i in range(n)]
    mock = subprocess.Popen(mock_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    gcs = None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(5.0)
    try:
        deadline = time.monotonic() + 60.0  # guards only: nothing below is a timing claim
        while True:  # the mock answers once it runs
            try:
                _mock_status(sock, ctl)
                break
            except (TimeoutError, ConnectionRefusedError):
                assert mock.poll() is None, mock.stderr.read().decode() if mock.stderr else ""
                assert time.monotonic() < deadline, "sitl-mock did not start"
        gcs = subprocess.Popen(gcs_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        t_offboard = None
        while True:  # flying: every vehicle in OFFBOARD, then 2 more simulated seconds
            t_sim, lines = _mock_status(sock, ctl)
            if t_offboard is None and all(" OFFBOARD " in ln and "ARMED" in ln for ln in lines):
                t_offboard = t_sim
            if t_offboard is not None and t_sim >= t_offboard + 2.0:
                break
            assert gcs.poll() is None, gcs.communicate()
            assert time.monotonic() < deadline, f"the vehicles never all reached OFFBOARD: {lines}"
            time.sleep(0.05)
        gcs.send_signal(signal.SIGINT)
        stdout, stderr = gcs.communicate(timeout=60.0)
        assert gcs.returncode == 130, (stdout, stderr)  # a clean stop, not a completed mission
        assert "stop: signal SIGINT" in stdout, stdout
        t_exit, _ = _mock_status(sock, ctl)
        while _mock_status(sock, ctl)[0] < t_exit + 2.0:  # a failsafe would have landed them by now
            time.sleep(0.05)
        _, lines = _mock_status(sock, ctl)
        for ln in lines:  # the mock's own view: Hold, still armed in the air
            assert " HOLD " in ln and "ARMED" in ln, ln
        # ... and what the vehicles said on the wire: the last heartbeat of each is AUTO.LOITER
        last: dict[int, int] = {}
        log = mavutil.mavlink_connection(str(out / "run.tlog"))
        while (msg := log.recv_match(type="HEARTBEAT")) is not None:
            if msg.get_srcSystem() != 255:
                last[msg.get_srcSystem()] = msg.custom_mode
        assert last == dict.fromkeys(range(1, n + 1), PX4_HOLD), last
        side = json.loads((out / "run.tlog.json").read_text())
        assert [e["vehicle"] for e in side["events"] if e["kind"] == "stopped"] == list(range(1, n + 1))
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["stop_reason"] == "signal SIGINT"
        assert metrics["t_end"] < 30.0
        _control(sock, ctl, "quit")
        mock.wait(timeout=30.0)
    finally:
        sock.close()
        for p in (gcs, mock):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10.0)
        if mock.stderr:
            mock.stderr.close()


# --- no heartbeat ----------------------------------------------------------------------------


def test_vehicle_without_heartbeat_is_named_in_the_startup_error() -> None:
    mission = paper(duration=5.0, heartbeat_timeout=2.0)
    f = fly(mission, before=lambda mp: mp.kill(1), expect_error=True)
    assert isinstance(f.error, StartupError), f.error
    msg = str(f.error)
    assert "no heartbeat" in msg and "vehicle 2 (system 2" in msg, msg
    assert not any(f"vehicle {k} " in msg for k in (1, 3, 4, 5, 6)), msg
    for i, s in enumerate(f.status):  # nobody was armed or commanded
        assert not s["armed"] and not s["setpoints"], (i, s)


def test_cli_names_the_silent_vehicles(tmp_path: Path) -> None:
    mission = tmp_path / "m.toml"
    mission.write_text(PAPER_FLIGHT.read_text() + "heartbeat_timeout = 1.0\n")  # [flight] is last
    base = free_port_base(6)
    cmd = [sys.executable, "-m", "gcs_ptpf.cli", "run", str(mission), "--out", str(tmp_path / "o"),
           "--status", "none", "--no-figures"]
    cmd += [f"--endpoint={i + 1}=udpin:127.0.0.1:{base + i}" for i in range(6)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    assert "gcs-ptpf run: error: no heartbeat after 1 s from vehicle 1 (system 1" in p.stderr, p.stderr
    assert "vehicle 6 (system 6" in p.stderr


# --- foreign system ids ----------------------------------------------------------------------


FOREIGN = 77


def test_foreign_system_packets_change_nothing() -> None:
    mission = paper(duration=8.0)
    n = mission.vehicles.count
    injected = [0] * n
    leaked = [0] * n  # ground-station packets that reached the foreign sender
    seen: list[tuple[int, int] | None] = []

    def inject(runner: ProbeRunner) -> None:
        """From another system: a heartbeat that claims ArduPilot in LAND, and a position 500 m
        away, into every ground-station link's port, 40 rounds 10 ms apart (wall)."""
        conns = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{runner.mock.send_port(i)}",  # type: ignore[attr-defined]
                                            source_system=FOREIGN, source_component=1)
                 for i in range(n)]
        try:
            for k in range(40):
                for i, c in enumerate(conns):
                    c.mav.heartbeat_send(2, 3, 1 | 128, 9, 4)
                    c.mav.local_position_ned_send(10_000 + k, 400.0, -300.0, -50.0, 5.0, 5.0, 0.0)
                    injected[i] += 2
                time.sleep(0.01)
            time.sleep(0.3)  # 15 ticks at 2x: a link that answered every sender would leak here
            for i, c in enumerate(conns):
                while (msg := c.recv_match(blocking=False)) is not None:
                    leaked[i] += msg.get_type() != "BAD_DATA"
        finally:
            for c in conns:
                c.close()
        for link in runner.links:
            hb = link.heartbeat
            seen.append(None if hb is None else (hb.autopilot, hb.custom_mode))

    f = fly(mission, hooks=[(2.0, inject)])
    m = f.truth
    assert m["stop_reason"] == "mission complete" and m["vehicles_out"] == []
    # the link answers only the address its vehicle speaks from: nothing went to the intruder
    assert leaked == [0] * n, leaked
    for i, link in enumerate(f.runner.links):
        assert link.counters.foreign == injected[i] > 0, (i, link.counters)
        assert link.autopilot == "px4"
    assert seen == [(12, PX4_OFFBOARD)] * n  # right after the injection: still the real vehicle's
    # the ground station never believed the injected positions: belief == truth all along
    assert position_gap(f).max() < 0.3
    assert_guarantees(m, settled=False)
    for i, s in enumerate(f.status):  # every setpoint the vehicles got was a valid one
        assert set(s["setpoints"]) == {"accepted"}, (i, s["setpoints"])
        assert s["custom_mode"] == PX4_HOLD


def test_a_spoofer_with_the_vehicles_system_id_never_gets_a_setpoint(tmp_path: Path) -> None:
    """On udpin links, datagrams from another address carrying each vehicle's own system id
    (a heartbeat and a position 500 m away): counted spoofed, reported, not one setpoint or
    command sent to the spoofer, nothing believed."""
    mission = paper(duration=6.0)
    n = mission.vehicles.count
    sent = [0] * n
    got = [0] * n

    def spoof(runner: ProbeRunner) -> None:
        socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
        mavs = [mavutil.mavlink.MAVLink(None, srcSystem=i + 1, srcComponent=1) for i in range(n)]
        try:
            for s_ in socks:
                s_.bind(("127.0.0.1", 0))
                s_.setblocking(False)
            for k in range(40):
                for i, (s_, mv) in enumerate(zip(socks, mavs, strict=True)):
                    port = runner.mock.send_port(i)  # type: ignore[attr-defined]
                    hb = bytes(mv.heartbeat_encode(2, 12, 0x81, 6 << 16, 4).pack(mv))
                    s_.sendto(hb, ("127.0.0.1", port))
                    s_.sendto(bytes(mv.local_position_ned_encode(10_000 + k, 400.0, -300.0, -50.0, 0, 0, 0)
                                    .pack(mv)), ("127.0.0.1", port))
                    sent[i] += 2
                time.sleep(0.01)
            time.sleep(0.5)  # 25 ticks at 2x: a link following the last sender would leak here
            for i, s_ in enumerate(socks):
                while True:
                    try:
                        s_.recvfrom(65536)
                    except BlockingIOError:
                        break
                    got[i] += 1
        finally:
            for s_ in socks:
                s_.close()

    f = fly(mission, hooks=[(2.0, spoof)], tlog=tmp_path / "spoofed.tlog")
    m = f.truth
    assert got == [0] * n, got  # not one setpoint, heartbeat or command to the spoofer
    from gcs_ptpf.tlog import read_tlog

    lp = read_tlog(tmp_path / "spoofed.tlog").table("LOCAL_POSITION_NED")
    assert len(lp) > 100 and float(abs(lp["x"]).max()) < 100.0  # nor recorded: a replay is true
    assert m["stop_reason"] == "mission complete" and m["vehicles_out"] == []
    for i, link in enumerate(f.runner.links):
        assert link.counters.spoofed == sent[i] > 0, (i, link.counters)
    spoofed = [e for e in f.runner.events if e["kind"] == "spoofed"]
    assert sorted(e["vehicle"] for e in spoofed) == list(range(1, n + 1))
    assert not [e for e in f.runner.events if e["kind"] == "address_moved"]
    assert position_gap(f).max() < 0.3  # the forged positions were never believed
    for i, s_ in enumerate(f.status):
        assert s_["custom_mode"] == PX4_HOLD, (i, s_["mode"])


# --- |e(0)| >= rho0 --------------------------------------------------------------------------


def _far_spawn() -> np.ndarray:
    """The mission's spawn points with vehicle 4 put 8 m ahead along Y (rho0_y = 6 m)."""
    spawn = paper().vehicles.spawn.copy()
    spawn[3, 1] += 8.0
    return spawn


def test_initial_error_beyond_rho0_refuses_naming_vehicle_and_axis() -> None:
    f = fly(paper(duration=5.0), mock={"spawn": _far_spawn()}, expect_error=True)
    assert isinstance(f.error, StartupError), f.error
    msg = str(f.error)
    assert "vehicle 4 axis Y" in msg and "rho0 = 6.00 m" in msg, msg
    assert "--widen-rho0" in msg
    assert msg.count(" axis ") == 1, msg  # only that vehicle, only that axis
    for i, s in enumerate(f.status):
        assert not s["armed"] and not s["setpoints"], (i, s)


@pytest.mark.slow
def test_widen_rho0_starts_and_keeps_the_widened_envelope() -> None:
    mission = paper(duration=12.0)
    f = fly(mission, mock={"spawn": _far_spawn()}, options={"widen_rho0": True})
    widened = [e for e in f.runner.events if e["kind"] == "widened_rho0"]
    assert len(widened) == 1
    rho0 = widened[0]["rho0"]
    e0 = abs(_far_spawn()[3, 1])  # vehicle 4's Y error at t = 0 (q1_y(0) = 0, delta_y = 0)
    assert rho0[1] > e0 and rho0[0] == 25.0 and rho0[2] == 4.0, rho0
    m = f.truth
    assert m["stop_reason"] == "mission complete"
    assert_guarantees(m, settled=False)


def test_a_live_run_refuses_an_unbounded_acceleration_limit() -> None:
    """No unbounded value is ever sent: a mission without a finite a_max cannot fly live."""
    mission = paper(duration=1.0)
    mission = replace(mission, law=replace(mission.law, controller=replace(
        mission.law.controller, a_max=float("inf"))))
    with pytest.raises(StartupError, match=r"controller\.a_max is inf"):
        LiveRunner(mission, [])
