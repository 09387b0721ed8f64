"""Durable logs: a ``gcs-ptpf run`` killed outright (SIGKILL, no handler runs) mid-flight leaves a
.tlog that reads back up to <= 0.2 s before the kill, and the replay sidecar written before
arming; the sidecar and metrics are replaced atomically."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from live_harness import PAPER_FLIGHT

from gcs_ptpf.tlog import read_tlog
from sitl_mock.links import free_port_base

pytestmark = pytest.mark.network


def _control(sock: socket.socket, port: int, line: str) -> str:
    sock.sendto(line.encode(), ("127.0.0.1", port))
    data, _ = sock.recvfrom(65536)
    return data.decode()


def _status(sock: socket.socket, port: int) -> tuple[float, list[str]]:
    lines = _control(sock, port, "status").splitlines()
    return float(lines[0].split()[1].rstrip("s")), lines[1:]


def test_sigkill_mid_flight_leaves_a_log_that_replays_to_the_kill(tmp_path: Path) -> None:
    send = free_port_base(6)
    listen = free_port_base(6, avoid=set(range(send, send + 6)))
    ctl = free_port_base(1, avoid=set(range(send, send + 6)) | set(range(listen, listen + 6)))
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    mock_cmd = [sys.executable, "-m", "sitl_mock", "--mission", str(PAPER_FLIGHT), "--speedup", "2",
                "--base-listen-port", str(listen), "--base-send-port", str(send),
                "--control-port", str(ctl)]
    gcs_cmd = [sys.executable, "-m", "gcs_ptpf.cli", "run", str(PAPER_FLIGHT), "--speedup", "2",
               "--clock", "vehicle", "--duration", "30", "--out", str(out), "--status", "none",
               "--no-figures", "--force"]
    gcs_cmd += [f"--endpoint={i + 1}=udpin:127.0.0.1:{send + i}" for i in range(6)]
    mock = subprocess.Popen(mock_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    gcs = None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(5.0)
    try:
        deadline = time.monotonic() + 90.0  # guards only
        while True:
            try:
                _status(sock, ctl)
                break
            except (TimeoutError, ConnectionRefusedError):
                assert mock.poll() is None
                assert time.monotonic() < deadline, "sitl-mock did not start"
        gcs = subprocess.Popen(gcs_cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        t_offboard = None
        while True:
            t_sim, lines = _status(sock, ctl)
            if t_offboard is None and all(" OFFBOARD " in ln and "ARMED" in ln for ln in lines):
                t_offboard = t_sim
                # the sidecar is on disk before the flight, complete
                side = json.loads((out / "run.tlog.json").read_text())
                assert side["frames"]["offsets"] and side["rate"] == 50.0
            if t_offboard is not None and t_sim >= t_offboard + 3.0:
                break
            assert gcs.poll() is None, gcs.communicate()
            assert time.monotonic() < deadline, f"the vehicles never all reached OFFBOARD: {lines}"
            time.sleep(0.05)
        t_kill = time.time()
        gcs.send_signal(signal.SIGKILL)
        gcs.wait(timeout=30.0)
        log = read_tlog(out / "run.tlog")
        sent = log.table("SET_POSITION_TARGET_LOCAL_NED")
        received = log.table("LOCAL_POSITION_NED")
        assert len(sent) > 100 and len(received) > 100
        last_sent = float(sent.time_us.max()) * 1e-6
        last_received = float(received.time_us.max()) * 1e-6
        assert t_kill - last_sent <= 0.2, (t_kill - last_sent)
        assert t_kill - last_received <= 0.2, (t_kill - last_received)
        assert log.stats.corrupt == 0
        side = json.loads((out / "run.tlog.json").read_text())
        assert side["format"] == "gcs-ptpf run 1" and len(side["sysids"]) == 6
        assert not list(out.glob(".*.tmp"))
        _control(sock, ctl, "quit")
        mock.wait(timeout=30.0)
    finally:
        sock.close()
        for p in (gcs, mock):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10.0)
        if gcs is not None:
            gcs.communicate()


def test_cli_exits_4_when_every_vehicle_is_out(tmp_path: Path) -> None:
    """`gcs-ptpf run` whose whole swarm goes silent mid-flight: it ends the flight there, says
    so, writes the metrics of what was flown, and exits 4 (README, exit status)."""
    send = free_port_base(6)
    listen = free_port_base(6, avoid=set(range(send, send + 6)))
    ctl = free_port_base(1, avoid=set(range(send, send + 6)) | set(range(listen, listen + 6)))
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    mock = subprocess.Popen([sys.executable, "-m", "sitl_mock", "--mission", str(PAPER_FLIGHT),
                             "--speedup", "2", "--base-listen-port", str(listen), "--base-send-port",
                             str(send), "--control-port", str(ctl)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    gcs = None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(5.0)
    try:
        deadline = time.monotonic() + 90.0  # guards only
        while True:
            try:
                _status(sock, ctl)
                break
            except (TimeoutError, ConnectionRefusedError):
                assert mock.poll() is None and time.monotonic() < deadline
        cmd = [sys.executable, "-m", "gcs_ptpf.cli", "run", str(PAPER_FLIGHT), "--speedup", "2",
               "--clock", "vehicle", "--duration", "30", "--out", str(out), "--status", "none",
               "--no-figures", "--force"]
        cmd += [f"--endpoint={i + 1}=udpin:127.0.0.1:{send + i}" for i in range(6)]
        gcs = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        t_offboard = None
        while True:
            t_sim, lines = _status(sock, ctl)
            if t_offboard is None and all(" OFFBOARD " in ln for ln in lines):
                t_offboard = t_sim
            if t_offboard is not None and t_sim >= t_offboard + 1.0:
                break
            assert gcs.poll() is None, gcs.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        _control(sock, ctl, "silence all")
        stdout, stderr = gcs.communicate(timeout=90.0)
        assert gcs.returncode == 4, (stdout, stderr)
        assert "Traceback" not in stderr
        assert "stop: all vehicles out" in stdout and "0 of 6 vehicles completed" in stdout, stdout
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["stop_reason"] == "all vehicles out" and metrics["exit_code"] == 4
        assert metrics["t_end"] < 10.0  # not 30 s of "mission" on stale states
        _control(sock, ctl, "quit")
        mock.wait(timeout=30.0)
    finally:
        sock.close()
        for p in (gcs, mock):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10.0)
