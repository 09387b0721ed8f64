"""The ``sitl-mock`` command line and the mission option."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from mock_gcs import Gcs
from pymavlink import mavutil

from gcs_ptpf.disturbance import PaperDisturbance
from gcs_ptpf.frames import Geodetic
from gcs_ptpf.plant import PlantParams
from sitl_mock import MockSwarm, free_port_base
from sitl_mock.cli import build_parser, per_vehicle, swarm_from_args

ROOT = Path(__file__).resolve().parents[2]


def test_per_vehicle_specs() -> None:
    assert per_vehicle(["0.1"], 3, 0.0, float, "x") == [0.1, 0.1, 0.1]
    assert per_vehicle(["0.1", "2:0.5"], 3, 0.0, float, "x") == [0.1, 0.1, 0.5]
    assert per_vehicle(["1:ardupilot,2:px4"], 3, "px4", str, "x") == ["px4", "ardupilot", "px4"]
    with pytest.raises(SystemExit):
        per_vehicle(["5:0.1"], 3, 0.0, float, "x")


def test_arguments_build_the_swarm() -> None:
    args = build_parser().parse_args([
        "--count", "3", "--base-listen-port", "0", "--base-send-port", str(free_port_base(3)),
        "--autopilot", "2:ardupilot", "--loss", "1:0.25", "--latency-ms", "40", "--a-max", "6",
        "--lag", "0.05", "--disturbance", "gusts", "--gust-amplitude", "0.5",
        "--rate", "ATTITUDE=25", "--param", "COM_OF_LOSS_T=0.7", "--spacing", "5",
    ])
    args.base_listen_port = None  # free ports for the test
    s = swarm_from_args(args)
    try:
        assert s.dialects == ["px4", "px4", "ardupilot"]
        assert [f.loss for f in s.faults] == [0.0, 0.25, 0.0]
        assert all(f.latency == pytest.approx(0.04) for f in s.faults)
        # the mock's own limits object (sitl_mock no longer imports gcs_ptpf.plant)
        pp = s.plant_params
        assert (pp.a_max, pp.lag, pp.ground) == (6.0, 0.05, True)
        assert [r.name for r in s.responses] == ["px4", "px4", "ardupilot"]
        assert type(s.disturbance).__name__ == "GustDisturbance"
        assert np.allclose(s.spawn[:, 0], [0, 5, 10])
        assert s.vehicles[0].params["COM_OF_LOSS_T"] == 0.7
        assert s.streams.get_interval(0, 30) == pytest.approx(0.04)
    finally:
        s.stop()


def test_mission_gives_count_spawn_origin_plant_and_disturbance() -> None:
    path = ROOT / "mission_configs" / "paper.toml"
    from gcs_ptpf.mission import load_mission

    m = load_mission(path)
    s = MockSwarm.from_mission(m)
    try:
        assert s.count == m.vehicles.count
        assert np.allclose(s.spawn, m.vehicles.spawn)
        assert s.origin == m.origin and s.sysids == list(m.vehicles.sysids)
        assert s.plant_params.ground and s.plant_params.a_max == m.vehicles.plant.a_max
        assert isinstance(s.disturbance, type(m.make_disturbance()))
    finally:
        s.stop()


def test_from_mission_against_the_loader_contract() -> None:
    """The documented Mission contract, with a stand-in object (not a file)."""
    spawn = np.array([[0.0, 0.0, 0.0], [4.0, 1.0, 0.0], [8.0, 2.0, 0.0]])
    mission = SimpleNamespace(
        origin=Geodetic(47.0, 8.0, 400.0),
        vehicles=SimpleNamespace(
            count=3, spawn=spawn, sysids=[11, 12, 13],
            plant=PlantParams(a_max=7.0, lag=0.02, ground=False),
            specs=[SimpleNamespace(autopilot=a) for a in ("auto", "ardupilot", "px4")],
        ),
        make_disturbance=lambda: PaperDisturbance(3),
    )
    s = MockSwarm.from_mission(mission)
    try:
        assert s.sysids == [11, 12, 13] and s.dialects == ["px4", "ardupilot", "px4"]
        assert s.plant_params == PlantParams(a_max=7.0, lag=0.02, ground=True)
        g = Gcs(s, 1)
        assert g.connect().get_srcSystem() == 12
        o = g.request(49, "GPS_GLOBAL_ORIGIN")
        assert o.latitude != round(47.0 * 1e7)  # vehicle 1's origin is its own spawn point
        # the paper's disturbance acts: d_z = cos(2 t + pi/8) < g never lifts a disarmed one
        s.advance(2.0)
        assert np.all(s.truth().positions[:, 2] == 0.0)
    finally:
        s.stop()


@pytest.mark.network
@pytest.mark.timeout(60)
def test_cli_process_serves_vehicles_and_obeys_control_commands(tmp_path: Path) -> None:
    listen = free_port_base(2)
    send = free_port_base(2, avoid=set(range(listen, listen + 2)))
    ctl = free_port_base(1, avoid=set(range(listen, listen + 2)) | set(range(send, send + 2)))
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_mock", "--count", "2", "--base-listen-port", str(listen),
         "--base-send-port", str(send), "--control-port", str(ctl), "--speedup", "2",
         "--duration", "600"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )
    conns = []
    try:
        for i in range(2):
            c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{send + i}")
            conns.append(c)
            hb = c.wait_heartbeat(timeout=20)
            assert hb is not None and hb.get_srcSystem() == i + 1 and hb.autopilot == 12
        ctl_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        ctl_sock.settimeout(10)
        ctl_sock.sendto(b"status", ("127.0.0.1", ctl))
        reply = ctl_sock.recvfrom(65536)[0].decode()
        assert "sys   1 px4" in reply and "sys   2 px4" in reply
        ctl_sock.sendto(b"kill 1", ("127.0.0.1", ctl))
        assert ctl_sock.recvfrom(1024)[0] == b"ok kill 1"
        time.sleep(0.3)
        while conns[1].recv_msg() is not None:  # drain what was in flight
            pass
        assert conns[1].recv_match(type="HEARTBEAT", blocking=True, timeout=2.5) is None
        assert conns[0].recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
        ctl_sock.sendto(b"quit", ("127.0.0.1", ctl))
        assert ctl_sock.recvfrom(1024)[0] == b"ok quit"
        ctl_sock.close()
        assert proc.wait(timeout=20) == 0
    finally:
        for c in conns:
            c.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out = proc.stdout.read() if proc.stdout else ""
    assert f"vehicle 0: sysid 1 px4 udp listen 127.0.0.1:{listen} -> 127.0.0.1:{send}" in out


@pytest.mark.timeout(60)
def test_cli_duration_in_simulated_time() -> None:
    t0 = time.monotonic()
    rc = subprocess.run(
        [sys.executable, "-m", "sitl_mock", "--count", "1", "--base-listen-port",
         str(free_port_base(1)), "--base-send-port", str(free_port_base(1)),
         "--speedup", "20", "--duration", "10"],
        capture_output=True, text=True, cwd=ROOT, timeout=50,
    )
    assert rc.returncode == 0, rc.stderr
    assert time.monotonic() - t0 < 45  # 10 simulated seconds at x20: well under the timeout
