"""Bounded stalls: a vehicle whose offboard-loss timeout (PX4 COM_OF_LOSS_T, ArduPilot
GUID_TIMEOUT, read with PARAM_REQUEST_READ before arming) exceeds flight.max_stall is refused,
named with the parameter and its value; nothing is armed."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from live_harness import PAPER_FLIGHT, fly, paper

from gcs_ptpf.errors import StartupError
from sitl_mock.links import free_port_base

pytestmark = pytest.mark.network


def test_px4_offboard_loss_timeout_beyond_max_stall_is_refused() -> None:
    f = fly(paper(duration=2.0), mock={"params": {"COM_OF_LOSS_T": 2.5}}, expect_error=True)
    assert isinstance(f.error, StartupError), f.error
    msg = str(f.error)
    assert "vehicle 1 (system 1): COM_OF_LOSS_T = 2.5 s exceeds flight.max_stall = 1 s" in msg, msg
    assert "\n" not in msg
    for i, s in enumerate(f.status):
        assert not s["armed"] and not s["setpoints"], (i, s)


def test_ardupilot_default_guid_timeout_is_refused_and_max_stall_can_allow_it() -> None:
    mock = {"autopilot": "ardupilot", "params": {"GUID_TIMEOUT": 3.0}}  # ArduCopter's default
    f = fly(paper(duration=2.0), transport="tcp", mock=mock, expect_error=True)
    assert isinstance(f.error, StartupError), f.error
    msg = str(f.error)
    assert "GUID_TIMEOUT = 3 s exceeds flight.max_stall = 1 s" in msg and "vehicle 6 (system 6)" in msg, msg
    assert all(not s["armed"] for s in f.status)
    # the user's choice: a longer stall allowed
    f = fly(paper(duration=1.0, max_stall=3.0), transport="tcp", mock=mock)
    assert f.truth["stop_reason"] == "mission complete"
    ev = [e for e in f.runner.events if e["kind"] == "stall_params"]
    assert [e["GUID_TIMEOUT"] for e in ev] == [3.0] * 6


def test_px4_parameters_are_read_and_recorded() -> None:
    f = fly(paper(duration=1.0), mock={"params": {"COM_OBL_RC_ACT": 4.0}})
    ev = [e for e in f.runner.events if e["kind"] == "stall_params"]
    assert [(e["COM_OF_LOSS_T"], e["COM_OBL_RC_ACT"]) for e in ev] == [(1.0, 4.0)] * 6  # int32, bytewise


def test_cli_refuses_in_one_line_exit_2(tmp_path: Path) -> None:
    send = free_port_base(6)
    listen = free_port_base(6, avoid=set(range(send, send + 6)))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    mock_cmd = [sys.executable, "-m", "sitl_mock", "--mission", str(PAPER_FLIGHT), "--speedup", "2",
                "--base-listen-port", str(listen), "--base-send-port", str(send),
                "--param", "COM_OF_LOSS_T=4"]
    mock = subprocess.Popen(mock_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        time.sleep(0.5)
        cmd = [sys.executable, "-m", "gcs_ptpf.cli", "run", str(PAPER_FLIGHT), "--speedup", "2",
               "--clock", "vehicle", "--out", str(tmp_path / "o"), "--status", "none", "--no-figures",
               "--force"]
        cmd += [f"--endpoint={i + 1}=udpin:127.0.0.1:{send + i}" for i in range(6)]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    finally:
        mock.kill()
        mock.wait(10)
    assert p.returncode == 2, (p.stdout, p.stderr)
    assert "Traceback" not in p.stderr
    err = [ln for ln in p.stderr.splitlines() if ln.startswith("gcs-ptpf run: error:")]
    assert len(err) == 1 and "COM_OF_LOSS_T = 4 s exceeds flight.max_stall = 1 s" in err[0], p.stderr
